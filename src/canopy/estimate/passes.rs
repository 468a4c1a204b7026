//! A plot's frames against its reference, prepared once: in one pass
//! ([`estimate_plots`]), or in the season's two ([`FirstPass`]), where the weeks GNSS placed
//! wait for the reference's corrected fix before their change cloud is made.

use rayon::prelude::*;

use super::{
    ChangeEngine, DryMatterModel, EstimateContext, FrameJob, FrameOutcome, PlotWork, ReferenceFix,
    Registration, Rejection, Steps, below, registration, step, undeferred,
};
use crate::frame::Frame;
use crate::pipeline::PixelMask;

/// Estimate all frames of all plots: plot by plot (so only one prepared reference is held at
/// a time, which bounds memory), the plot's frames in parallel (rayon). The reference is
/// prepared once per plot. Results come back in input order, whatever the thread count.
pub fn estimate_plots<E: ChangeEngine, M: DryMatterModel>(
    work: &[PlotWork],
    cx: &EstimateContext<'_, E, M>,
) -> Vec<Vec<FrameOutcome>> {
    work.iter()
        .map(|plot| {
            let reference = load_reference(plot, cx);
            estimate_jobs(plot, &plot.frames, reference.as_ref(), cx)
        })
        .collect()
}

/// What the season decides between a plot's two passes ([`FirstPass`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fixing {
    /// The reference fix's correction the held weeks are registered with (`None`: the raw
    /// fixes).
    pub fix: Option<ReferenceFix>,
    /// Weeks estimated before to register again with it.
    pub again: Vec<FrameJob>,
}

/// A plot's frames through both passes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlotOutcomes {
    /// Per frame of the plot's work, in its order.
    pub outcomes: Vec<FrameOutcome>,
    /// Per frame: whether GNSS placed it and it waited for the second pass.
    pub held: Vec<bool>,
    /// What was decided between the passes.
    pub fixing: Fixing,
    /// The outcomes of `fixing.again`, in its order.
    pub again: Vec<FrameOutcome>,
}

/// One plot's first pass over its reference, prepared once ([`FirstPass::of`]). Every
/// frame is registered in parallel; a frame GNSS placed in x or y (fused registration
/// only) is held there, prepared and without its change cloud, and every other frame is
/// estimated. The caller then decides from [`FirstPass::seen`] (`None` for the held frames:
/// GNSS placement measures nothing of the reference's fix) the reference's correction and
/// the weeks done before to register again ([`Fixing`]), and [`FirstPass::finish`]
/// estimates the held frames with that correction and those weeks again. Each change cloud
/// is made once; the outcomes are those of estimating every frame with the raw fixes and
/// then the GNSS-placed ones again with the correction.
pub struct FirstPass<'p, P> {
    plot: &'p PlotWork,
    reference: LoadedReference<P>,
    passes: Vec<Pass<P>>,
}

/// A plot's reference, loaded and prepared for its scans ([`PlotReference::load`]), or why
/// it could not be.
pub struct PlotReference<P>(LoadedReference<P>);

impl<P: Send + Sync> PlotReference<P> {
    /// Load and prepare `plot`'s reference, and what its scans share of it
    /// ([`ChangeEngine::ready_reference`]). The season loads the next plot's while the
    /// current plot's frames are estimated, so neither core waits for it.
    pub fn load<E: ChangeEngine<Prepared = P>, M: DryMatterModel>(
        plot: &PlotWork,
        cx: &EstimateContext<'_, E, M>,
    ) -> Self {
        PlotReference(load_reference(plot, cx))
    }
}

impl<'p, P: Send + Sync> FirstPass<'p, P> {
    /// The first pass of `plot`'s frames.
    pub fn of<E: ChangeEngine<Prepared = P>, M: DryMatterModel>(
        plot: &'p PlotWork,
        cx: &EstimateContext<'_, E, M>,
    ) -> Self {
        Self::with(plot, PlotReference::load(plot, cx), cx)
    }

    /// The first pass of `plot`'s frames against its `reference`, loaded before.
    pub fn with<E: ChangeEngine<Prepared = P>, M: DryMatterModel>(
        plot: &'p PlotWork,
        reference: PlotReference<P>,
        cx: &EstimateContext<'_, E, M>,
    ) -> Self {
        let reference = reference.0;
        let defer = cx.params.registration == Registration::Fused;
        let passes = plot
            .frames
            .par_iter()
            .map(|job| {
                let out = first_pass(plot, job, reference.as_ref(), cx, defer);
                if matches!(out, Pass::Done(_)) {
                    (cx.tick)();
                }
                out
            })
            .collect();
        FirstPass {
            plot,
            reference,
            passes,
        }
    }

    /// Per frame, its outcome; `None` for a frame held for the second pass.
    pub fn seen(&self) -> Vec<Option<&FrameOutcome>> {
        self.passes
            .iter()
            .map(|p| match p {
                Pass::Done(o) => Some(o),
                Pass::Held(_) => None,
            })
            .collect()
    }

    /// The held frames estimated with `fixing`'s correction, and its weeks done before
    /// estimated again with it.
    pub fn finish<E: ChangeEngine<Prepared = P>, M: DryMatterModel>(
        self,
        fixing: Fixing,
        cx: &EstimateContext<'_, E, M>,
    ) -> PlotOutcomes {
        let fixed = PlotWork {
            reference_fix: fixing.fix,
            ..self.plot.clone()
        };
        let reference = self.reference.as_ref();
        let held: Vec<bool> = self
            .passes
            .iter()
            .map(|p| matches!(p, Pass::Held(_)))
            .collect();
        let (outcomes, again) = rayon::join(
            || {
                self.passes
                    .into_par_iter()
                    .map(|p| match p {
                        Pass::Done(o) => o,
                        Pass::Held(h) => {
                            let out = finish_held(&fixed, h, reference, cx);
                            (cx.tick)();
                            out
                        }
                    })
                    .collect::<Vec<_>>()
            },
            || estimate_jobs(&fixed, &fixing.again, reference, cx),
        );
        PlotOutcomes {
            outcomes,
            held,
            fixing,
            again,
        }
    }
}

/// A plot's reference, loaded and prepared (or why it could not be).
type LoadedReference<P> = Option<Result<(Frame, P), Rejection>>;

fn load_reference<E: ChangeEngine, M: DryMatterModel>(
    plot: &PlotWork,
    cx: &EstimateContext<'_, E, M>,
) -> LoadedReference<E::Prepared> {
    plot.reference.as_ref().map(|r| {
        let frame = (cx.load)(r).map_err(|e| Rejection::Unreadable {
            message: format!("reference: {e}"),
        })?;
        let prepared = cx
            .engine
            .prepare(&frame, cx.not_field.get(&r.bag_path))
            .map_err(|e| Rejection::Pipeline {
                message: format!("reference: {e}"),
            })?;
        cx.engine.ready_reference(&prepared);
        Ok::<_, Rejection>((frame, prepared))
    })
}

/// `jobs` of `plot`, estimated in parallel against its loaded reference.
fn estimate_jobs<E: ChangeEngine, M: DryMatterModel>(
    plot: &PlotWork,
    jobs: &[FrameJob],
    reference: Option<&Result<(Frame, E::Prepared), Rejection>>,
    cx: &EstimateContext<'_, E, M>,
) -> Vec<FrameOutcome> {
    jobs.par_iter()
        .map(|job| {
            let out = match first_pass(plot, job, reference, cx, false) {
                Pass::Done(o) => o,
                Pass::Held(h) => finish_held(plot, h, reference, cx),
            };
            (cx.tick)();
            out
        })
        .collect()
}

/// A frame after the first pass.
// A plot's few dozen frames: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum Pass<P> {
    /// Estimated (or rejected).
    Done(FrameOutcome),
    /// Registered by GNSS in x or y: held for the reference's correction.
    Held(Held<P>),
}

/// A frame held between the passes: its stamp and georeference (the images dropped) and
/// its prepared cloud.
struct Held<P> {
    job: FrameJob,
    frame: Frame,
    prepared: P,
    /// Why its own ground fit failed, when it was levelled as the reference.
    own_ground: Option<String>,
}

fn first_pass<E: ChangeEngine, M: DryMatterModel>(
    plot: &PlotWork,
    job: &FrameJob,
    reference: Option<&Result<(Frame, E::Prepared), Rejection>>,
    cx: &EstimateContext<'_, E, M>,
    defer: bool,
) -> Pass<E::Prepared> {
    let ref_prep = match reference {
        None => return Pass::Done(FrameOutcome::Rejected(Rejection::NoReference)),
        Some(Err(r)) => return Pass::Done(FrameOutcome::Rejected(r.clone())),
        Some(Ok((_, p))) => p,
    };
    let min = cx.params.min_valid_depth_fraction;
    if let Some(fraction) = job.valid_depth_fraction
        && below(fraction, min)
    {
        return Pass::Done(FrameOutcome::Rejected(Rejection::LowValidDepth {
            fraction,
            min,
        }));
    }
    let frame = match (cx.load)(job) {
        Ok(f) => f,
        Err(e) => {
            return Pass::Done(FrameOutcome::Rejected(Rejection::Unreadable {
                message: e.to_string(),
            }));
        }
    };
    let fraction = frame.depth.valid_fraction();
    if below(fraction, min) {
        return Pass::Done(FrameOutcome::Rejected(Rejection::LowValidDepth {
            fraction,
            min,
        }));
    }
    // A frame whose own ground fit fails is levelled as its reference was and estimated as
    // usual; the registration refines height and tilt on the soil from there (their prior
    // is the ground planes' loose σ). What comes of it is weak: it fills the plot-week, with
    // a wider interval and its QA saying why, rather than leaving a hole in the series.
    let not_field = cx.not_field.get(&job.bag_path);
    let (prepared, own_ground) = match cx.engine.prepare_or_like(&frame, not_field, ref_prep) {
        Ok((p, own)) => (p, own.map(|e| e.to_string())),
        Err(e) => {
            return Pass::Done(FrameOutcome::Rejected(Rejection::Pipeline {
                message: e.to_string(),
            }));
        }
    };
    let held = Held {
        job: job.clone(),
        frame: frame.without_images(),
        prepared,
        own_ground,
    };
    match estimate_held(plot, &held, reference, cx, defer) {
        Some(o) => Pass::Done(o),
        None => Pass::Held(held),
    }
}

fn finish_held<E: ChangeEngine, M: DryMatterModel>(
    plot: &PlotWork,
    held: Held<E::Prepared>,
    reference: Option<&Result<(Frame, E::Prepared), Rejection>>,
    cx: &EstimateContext<'_, E, M>,
) -> FrameOutcome {
    undeferred(estimate_held(plot, &held, reference, cx, false))
}

/// The estimate of a prepared frame (`None`: deferred, with `defer`).
fn estimate_held<E: ChangeEngine, M: DryMatterModel>(
    plot: &PlotWork,
    held: &Held<E::Prepared>,
    reference: Option<&Result<(Frame, E::Prepared), Rejection>>,
    cx: &EstimateContext<'_, E, M>,
    defer: bool,
) -> Option<FrameOutcome> {
    let Some(Ok((ref_frame, ref_prep))) = reference else {
        return Some(FrameOutcome::Rejected(Rejection::NoReference));
    };
    let steps = Steps {
        engine: cx.engine,
        model: cx.model,
        params: cx.params,
        field: cx.field,
    };
    let (frame, prepared) = (&held.frame, &held.prepared);
    let pair = |scan| registration::FramePair {
        scan_frame: frame,
        scan,
        reference_frame: ref_frame,
        reference: ref_prep,
    };
    let outcome = step(&steps, plot, &pair(prepared), defer)?;
    let out = match (&held.own_ground, outcome) {
        // Its own plane put the soil off the reference's: the plane found something else
        // (late in the season, brown leaves in the soil band). Levelled as the reference,
        // the frame is estimated again, and is weak if that holds.
        (None, FrameOutcome::Rejected(first @ Rejection::SoilOffset { .. })) => {
            let like = cx.engine.relevel_like(prepared, ref_prep);
            match step(&steps, plot, &pair(&like), defer)? {
                FrameOutcome::Accepted(mut e) => {
                    e.weak = Some(format!(
                        "levelled on the reference's ground: with its own plane, {}",
                        first.reason()
                    ));
                    FrameOutcome::Accepted(e)
                }
                FrameOutcome::Rejected(r) => FrameOutcome::Rejected(Rejection::Pipeline {
                    message: format!(
                        "{}; levelled on the reference's ground instead: {}",
                        first.reason(),
                        r.reason()
                    ),
                }),
            }
        }
        (None, o) => o,
        (Some(own), FrameOutcome::Accepted(mut e)) => {
            e.weak = Some(format!(
                "levelled on the reference's ground, its own failed ({own})"
            ));
            FrameOutcome::Accepted(e)
        }
        (Some(own), FrameOutcome::Rejected(r)) => FrameOutcome::Rejected(Rejection::Pipeline {
            message: format!(
                "{own}; levelled on the reference's ground instead: {}",
                r.reason()
            ),
        }),
    };
    let not_field = cx.not_field.get(&held.job.bag_path);
    // The robot's static parts its drive showed were left out of both clouds: say so, as
    // they are pixels of the view the plot was not observed through.
    let ref_mask = plot
        .reference
        .as_ref()
        .and_then(|r| cx.not_field.get(&r.bag_path));
    Some(match out {
        FrameOutcome::Accepted(mut e) if not_field.is_some() || ref_mask.is_some() => {
            let px = |m: Option<&PixelMask>| m.map_or(0, PixelMask::count);
            e.alignment.note.push_str(&format!(
                "; static robot parts left out: {} px of the scan, {} of the reference (seen \
                 unchanged across their drives)",
                px(not_field),
                px(ref_mask)
            ));
            FrameOutcome::Accepted(e)
        }
        o => o,
    })
}
