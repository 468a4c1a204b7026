//! The season against the archive: which frames still need an estimate, estimating them,
//! storing the outcomes, and reading the season table back.
//!
//! # Method
//!
//! - **Plan**: for every plot, its current reference and its weekly frames; a frame is
//!   *done* when it has a row for (frame, current reference, parameter fingerprint,
//!   calibration version). A second run with nothing new does nothing; a new calibration
//!   version, new parameters or a new reference makes every affected frame due again (the
//!   old rows stay).
//! - **Estimate**: plot by plot, frames in parallel, in two passes over the plot's
//!   reference prepared once ([`FirstPass`]), then one transaction per plot, so a killed
//!   run keeps the plots it finished. With the fused registration, the first pass holds
//!   this run's weeks GNSS placed along the row before their change cloud is made; the
//!   plot's weeks whose texture or geometry fixed x and y (the rows done before and this
//!   run's) correct the reference's fix ([`reference_fix`]); the second pass estimates the
//!   held weeks with it, and registers again the weeks done before under another
//!   correction. Their rows carry the correction in `georef`, and the newest row of a frame
//!   is the one in force, so estimating the weeks as they come gives the rows a full
//!   recompute gives.
//! - **Read**: the rows of one provenance → [`season_table`].
//!
//! # Failure modes
//!
//! Archive errors (no plots, no field frame, SQLite) are errors; frames that cannot be
//! estimated are stored as rejected with their reason.

use std::collections::{BTreeMap, HashSet};

use serde::Serialize;

use super::engine::PipelineEngine;
use super::estimate::{
    DryMatterModel, EstimateContext, FirstPass, Fixing, FrameJob, FrameOutcome, PlotReference,
    PlotWork, ReferenceFix, Registration, RowAxis, SampledArea, reference_fix,
};
use super::statics::DriveMasks;
use super::store::{self, EstimateRecord, Provenance};
use super::{SeasonParams, SeasonRow, season_table};
use crate::archive::{Archive, BagKind, FrameFilter, FrameRecord};
use crate::bag::read::{BagReader, ReadOptions};
use crate::frame::Frame;
use crate::pipeline::PipelineParams;
use crate::{Error, Result};

/// What an estimate run used: stored as the provenance's parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunParams<'a> {
    /// The pipeline (segmentation from the calibration in force).
    pub pipeline: &'a PipelineParams,
    /// The season.
    pub season: &'a SeasonParams,
}

/// The work an estimate run has to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Per plot with something to do.
    pub work: Vec<PlotWork>,
    /// Frames already estimated under this provenance.
    pub already_done: usize,
}

impl Plan {
    /// Frames to estimate.
    pub fn frames(&self) -> usize {
        self.work.iter().map(|w| w.frames.len()).sum()
    }
}

fn job(r: &FrameRecord) -> FrameJob {
    FrameJob {
        frame_id: r.id,
        stamp_ns: r.stamp_ns,
        bag_path: r.bag_path.clone(),
        valid_depth_fraction: Some(r.valid_depth_fraction),
    }
}

/// Largest spread of a plot's good headings about their axis for it to count as the row
/// direction, radians (5°: a robot driving the rows holds them to about a degree; more
/// spread means the plot is driven in several directions).
const MAX_ROW_SPREAD_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// The row direction from the good track headings of `frames` (every week and the
/// reference: a robot drives the rows, in either direction).
fn axis_of<'a>(frames: impl IntoIterator<Item = &'a FrameRecord>) -> Option<RowAxis> {
    let good: Vec<f64> = frames
        .into_iter()
        .filter(|f| f.heading_quality == "good")
        .filter_map(|f| f.heading_rad)
        .collect();
    RowAxis::from_headings(&good, MAX_ROW_SPREAD_RAD)
}

/// Whether a side of `ring` runs along `axis_rad` (either way, within the row spread).
fn has_side_along(ring: &[[f64; 2]], axis_rad: f64) -> bool {
    ring.windows(2).any(|w| {
        let (dx, dy) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
        if dx.hypot(dy) < 1e-6 {
            return false;
        }
        // Axial difference, folded into [0, π/2].
        let d = (dy.atan2(dx) - axis_rad).rem_euclid(std::f64::consts::PI);
        d.min(std::f64::consts::PI - d) <= MAX_ROW_SPREAD_RAD
    })
}

/// The plot's row direction: from its own frames' good headings; else the field's, for a
/// plot with a side along it. The first plot after a turn and the last of a bed may never
/// see a good heading of their own, but a trial's plots are laid out along the rows they
/// share, which the polygon confirms.
fn row_axis(
    frames: &[FrameRecord],
    reference: Option<&FrameRecord>,
    field: Option<&RowAxis>,
    ring: &[[f64; 2]],
) -> Option<RowAxis> {
    axis_of(frames.iter().chain(reference))
        .or_else(|| field.filter(|f| has_side_along(ring, f.axis_rad)).copied())
}

/// The frames of `plot_filter` (all plots if `None`) with no row under `prov`.
/// `sampled` gives each plot's sampled footprints.
///
/// # Errors
/// Archive errors; an unknown plot id.
pub fn plan(
    archive: &Archive,
    prov: &Provenance,
    plot_filter: Option<&str>,
    sampled: &BTreeMap<String, Vec<SampledArea>>,
) -> Result<Plan> {
    let done: HashSet<(i64, Option<i64>)> = store::done(archive, prov)?;
    let plots = archive.plots()?;
    if let Some(id) = plot_filter
        && !plots.iter().any(|p| p.id == id)
    {
        return Err(Error::Archive {
            path: archive.db_path(),
            reason: format!("no plot {id:?} (see `haulm status`)"),
        });
    }
    // Every plot's weekly frames and reference, read once: the field's rows come from all
    // of them, the work from the plots asked for.
    let mut per_plot = Vec::with_capacity(plots.len());
    for plot in &plots {
        let reference = archive.current_reference(&plot.id)?;
        let frames = archive.frames(&FrameFilter {
            plot_id: Some(plot.id.clone()),
            kind: Some(BagKind::Weekly),
        })?;
        per_plot.push((plot, reference, frames));
    }
    let field_axis = axis_of(
        per_plot
            .iter()
            .flat_map(|(_, reference, frames)| frames.iter().chain(reference)),
    );
    let mut work = Vec::new();
    let mut already_done = 0;
    for (plot, reference, frames) in per_plot
        .iter()
        .filter(|(p, _, _)| plot_filter.is_none_or(|id| p.id == id))
    {
        let ref_id = reference.as_ref().map(|r| r.id);
        let todo: Vec<FrameJob> = frames
            .iter()
            .filter(|f| {
                let d = done.contains(&(f.id, ref_id));
                already_done += usize::from(d);
                !d
            })
            .map(job)
            .collect();
        if todo.is_empty() {
            continue;
        }
        work.push(PlotWork {
            plot_id: plot.id.clone(),
            polygon_en: plot.polygon_local.clone(),
            reference: reference.as_ref().map(job),
            frames: todo,
            sampled: sampled.get(&plot.id).cloned().unwrap_or_default(),
            row_axis: row_axis(
                frames,
                reference.as_ref(),
                field_axis.as_ref(),
                &plot.polygon_local,
            ),
            reference_fix: None,
        });
    }
    Ok(Plan { work, already_done })
}

/// Read one frame of an archived bag with the topics it was ingested with.
///
/// # Errors
/// The bag's errors (naming the file).
pub fn load_frame(archive: &Archive, job: &FrameJob) -> Result<Frame> {
    archive.read_frame(&job.bag_path, job.stamp_ns)
}

fn read_options(archive: &Archive, job: &FrameJob) -> Result<ReadOptions> {
    let sha = job
        .bag_path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    Ok(ReadOptions {
        topics: archive.bag_topics(sha)?,
        ..ReadOptions::default()
    })
}

/// What estimates are made with: the pipeline, the calibration, the season parameters and
/// the provenance recorded with every row.
#[derive(Clone, Copy)]
pub struct Estimator<'a, M> {
    /// The pipeline.
    pub engine: &'a PipelineEngine,
    /// The calibration in force.
    pub model: &'a M,
    /// Season parameters.
    pub params: &'a SeasonParams,
    /// What the rows record.
    pub prov: &'a Provenance,
}

/// What an estimate run did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EstimateSummary {
    /// The calibration version used.
    pub calibration_version: String,
    /// The parameter fingerprint.
    pub params_fingerprint: String,
    /// Frames estimated now.
    pub estimated: usize,
    /// Of which accepted.
    pub accepted: usize,
    /// Of which rejected.
    pub rejected: usize,
    /// Accepted with the GNSS fallback alignment.
    pub gnss_aligned: usize,
    /// Frames skipped because they were done already.
    pub already_done: usize,
    /// Rejections by reason.
    pub rejections: BTreeMap<String, usize>,
    /// Weeks registered again from a reference fix their plot's weeks corrected (new ones
    /// and ones done before whose correction changed).
    pub refixed: usize,
    /// Drives (bags) this run read whose frames show static robot parts, left out of their
    /// scans and references ([`super::statics`]).
    pub masked_drives: usize,
}

/// Estimate every due frame and store the outcomes (one transaction per plot).
///
/// The rows are identical whatever the thread count: each frame's outcome depends only on
/// its inputs, and rows are written in plan order. `pool` runs the frames on a given rayon
/// pool (tests compare thread counts); `None` uses the global one (`--threads`).
///
/// # Errors
/// Archive errors while storing.
pub fn run_estimates<M: DryMatterModel>(
    archive: &Archive,
    plan: &Plan,
    with: &Estimator<'_, M>,
    tick: &(dyn Fn() + Sync),
    pool: Option<&rayon::ThreadPool>,
) -> Result<EstimateSummary> {
    let Estimator {
        engine,
        model,
        params,
        prov,
    } = *with;
    let field = archive.field_frame()?.ok_or_else(|| Error::Archive {
        path: archive.db_path(),
        reason: "no field frame yet: import plots first (`haulm plots import`)".into(),
    })?;
    let mut summary = EstimateSummary {
        calibration_version: prov.calibration_version.clone(),
        params_fingerprint: prov.params_fingerprint.clone(),
        already_done: plan.already_done,
        ..Default::default()
    };
    // The archive's connection is not Sync: gather the read options per bag up front.
    let mut opts: BTreeMap<std::path::PathBuf, ReadOptions> = BTreeMap::new();
    for w in &plan.work {
        for j in w.frames.iter().chain(w.reference.iter()) {
            if !opts.contains_key(&j.bag_path) {
                opts.insert(j.bag_path.clone(), read_options(archive, j)?);
            }
        }
    }
    // Each drive's GNSS track read once for all its frames (and its robot mask's).
    let reader = BagReader::default();
    let load = |j: &FrameJob| -> Result<Frame> {
        let o = opts.get(&j.bag_path).cloned().unwrap_or_default();
        reader
            .read_frames_at(&j.bag_path, &o, &[j.stamp_ns])?
            .pop()
            .ok_or_else(|| Error::bag(&j.bag_path, format!("no frame at stamp {}", j.stamp_ns)))
    };
    let masks = DriveMasks::of_archive(archive, &engine.params.mask)?;
    let bags_of = |w: &PlotWork| -> Vec<std::path::PathBuf> {
        w.frames
            .iter()
            .chain(w.reference.iter())
            .map(|j| j.bag_path.clone())
            .collect()
    };
    let planned: Vec<std::path::PathBuf> = plan.work.iter().flat_map(bags_of).collect();
    masks.find(planned.iter().map(|b| b.as_path()), &reader);
    // The next plot's reference is loaded while this plot's frames are estimated.
    let mut next: Option<PlotReference<_>> = None;
    for (k, plot) in plan.work.iter().enumerate() {
        let cx = EstimateContext {
            engine,
            model,
            params: &params.estimate,
            field: &field,
            load: &load,
            not_field: &masks,
            tick,
        };
        let ref_id = plot.reference.as_ref().map(|r| r.frame_id);
        let fused = params.estimate.registration == Registration::Fused;
        let reference = next.take();
        let (first, ahead) = on_pool(pool, || {
            let reference = reference.unwrap_or_else(|| PlotReference::load(plot, &cx));
            rayon::join(
                || FirstPass::with(plot, reference, &cx),
                || plan.work.get(k + 1).map(|p| PlotReference::load(p, &cx)),
            )
        });
        next = ahead;
        let fixing = match ref_id.filter(|_| fused) {
            Some(rid) => {
                let (fix, again) = reference_fix_work(archive, prov, plot, rid, &first.seen())?;
                // The weeks done before that a correction re-registers: their drives' masks.
                masks.find(again.iter().map(|j| j.bag_path.as_path()), &reader);
                Fixing { fix, again }
            }
            None => Fixing::default(),
        };
        let done = on_pool(pool, || first.finish(fixing, &cx));
        let tag = ReferenceFix::tag(done.fixing.fix.as_ref());
        let georefs: Vec<String> = done
            .held
            .iter()
            .zip(&done.outcomes)
            .map(|(&held, o)| {
                let rejected = matches!(o, FrameOutcome::Rejected(_));
                georef_of(held, rejected, done.fixing.fix.as_ref())
            })
            .collect();
        summary.refixed += done.again.len()
            + if done.fixing.fix.is_some() {
                done.held.iter().filter(|&&h| h).count()
            } else {
                0
            };
        let outcomes = done.outcomes;
        let again: Vec<(FrameJob, FrameOutcome, String)> = done
            .fixing
            .again
            .into_iter()
            .zip(done.again)
            .map(|(j, o)| (j, o, tag.clone()))
            .collect();
        let record = |j: &FrameJob, outcome: FrameOutcome, georef: String| EstimateRecord {
            frame_id: j.frame_id,
            reference_frame_id: ref_id,
            plot_id: plot.plot_id.clone(),
            stamp_ns: j.stamp_ns,
            outcome,
            georef,
        };
        let mut rows: Vec<EstimateRecord> = plot
            .frames
            .iter()
            .zip(outcomes)
            .zip(georefs)
            .map(|((j, outcome), georef)| {
                summary.estimated += 1;
                match &outcome {
                    FrameOutcome::Accepted(e) => {
                        summary.accepted += 1;
                        summary.gnss_aligned += usize::from(e.alignment.method == "gnss");
                    }
                    FrameOutcome::Rejected(r) => {
                        summary.rejected += 1;
                        *summary.rejections.entry(rejection_kind(r)).or_insert(0) += 1;
                    }
                }
                record(j, outcome, georef)
            })
            .collect();
        for (j, outcome, tag) in again {
            rows.push(record(&j, outcome, tag));
        }
        store::insert(archive, prov, &rows)?;
    }
    summary.masked_drives = masks.found().count();
    Ok(summary)
}

/// The `georef` a week of this run is stored under. A week GNSS placed (`held`) is
/// registered with the correction when there is one. Without one, a rejected week's row
/// says it was GNSS-placed (its outcome cannot), so that a correction found later registers
/// it again, as a full recompute would; an accepted one's alignment says so itself.
fn georef_of(held: bool, rejected: bool, fix: Option<&ReferenceFix>) -> String {
    match (held, rejected, fix) {
        (false, _, _) => String::new(),
        (true, true, None) => ReferenceFix::UNCORRECTED_GNSS_PLACED.to_string(),
        (true, _, fix) => ReferenceFix::tag(fix),
    }
}

/// `f` on `pool`, else on the global one.
fn on_pool<R: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// The plot's reference-fix correction from its weeks' residuals (the rows done before
/// and this run's first registrations, in frame order; `None` for the weeks GNSS placed,
/// which measure nothing of it), and the weeks done before to register again with it:
/// those that GNSS placed, or that were registered again, with another correction (a
/// re-registration that was rejected included, as a full recompute would register it
/// again too). Nothing is re-registered without a correction: a week done with one keeps
/// it (a correction only appears as drives arrive).
fn reference_fix_work(
    archive: &Archive,
    prov: &Provenance,
    plot: &PlotWork,
    reference_frame_id: i64,
    outcomes: &[Option<&FrameOutcome>],
) -> Result<(Option<ReferenceFix>, Vec<FrameJob>)> {
    // This run's weeks as the reference fix reads them, once.
    let weeks: Vec<Option<reference_fix::WeekAlignment>> = outcomes
        .iter()
        .map(|o| match o {
            Some(FrameOutcome::Accepted(e)) => Some(reference_fix::WeekAlignment::of(&e.alignment)),
            _ => None,
        })
        .collect();
    let new_ids: HashSet<i64> = plot.frames.iter().map(|j| j.frame_id).collect();
    let stored: Vec<store::StoredWeek> =
        store::latest_weeks(archive, prov, &plot.plot_id, reference_frame_id)?
            .into_iter()
            .filter(|s| !new_ids.contains(&s.frame_id))
            .collect();
    // In frame order, whichever run made them: the sums do not depend on the runs.
    let mut residuals: Vec<(i64, i64, reference_fix::GnssResidual)> = stored
        .iter()
        .map(|s| (s.frame_id, s.stamp_ns, s.alignment.as_ref()))
        .chain(
            plot.frames
                .iter()
                .zip(&weeks)
                .map(|(j, w)| (j.frame_id, j.stamp_ns, w.as_ref())),
        )
        .filter_map(|(id, stamp, w)| Some((id, reference_fix::drive_of(stamp), w?.gnss_residual?)))
        .collect();
    residuals.sort_by_key(|r| r.0);
    let list: Vec<(i64, reference_fix::GnssResidual)> =
        residuals.iter().map(|r| (r.1, r.2)).collect();
    let Some(fix) = reference_fix::estimate(&list) else {
        return Ok((None, Vec::new()));
    };
    // A week registered again before (whatever became of it) or placed by GNSS, whose
    // correction is not this one.
    let tag = ReferenceFix::tag(Some(&fix));
    let mut redo_done = Vec::new();
    for s in &stored {
        let placed =
            !s.georef.is_empty() || s.alignment.as_ref().is_some_and(|a| a.placed_by_gnss());
        if placed && s.georef != tag {
            let rec = archive.frame(s.frame_id)?.ok_or_else(|| Error::Archive {
                path: archive.db_path(),
                reason: format!("frame {} of a stored estimate is gone", s.frame_id),
            })?;
            redo_done.push(job(&rec));
        }
    }
    Ok((Some(fix), redo_done))
}

fn rejection_kind(r: &super::estimate::Rejection) -> String {
    serde_json::to_value(r)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_string))
        .unwrap_or_else(|| "other".into())
}

/// The season table of one provenance (`None`: the latest estimates of `calibration`, or of
/// any calibration), optionally one plot.
///
/// # Errors
/// SQLite errors.
pub fn season_rows(
    archive: &Archive,
    calibration_version: Option<&str>,
    params: &SeasonParams,
    plot_filter: Option<&str>,
) -> Result<Vec<SeasonRow>> {
    let Some((fp, cal)) = store::latest_fingerprint(archive, calibration_version)? else {
        return Ok(Vec::new());
    };
    let frames = store::frame_values(archive, &fp, &cal)?;
    // Flags compare plots with the field, so the whole field is computed before filtering.
    let mut rows = season_table(&frames, params);
    if let Some(id) = plot_filter {
        rows.retain(|r| r.plot_id == id);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gnss_placed_weeks_row_names_its_correction_or_that_it_had_none() {
        let fix = ReferenceFix {
            offset_m: [0.01, -0.02],
            sigma_m: 0.008,
            drives: 3,
        };
        let tag = ReferenceFix::tag(Some(&fix));
        // Weeks texture or geometry placed keep the raw fixes, whatever the correction.
        assert_eq!(georef_of(false, false, Some(&fix)), "");
        assert_eq!(georef_of(false, true, None), "");
        // GNSS-placed weeks take the correction, accepted or not.
        assert_eq!(georef_of(true, false, Some(&fix)), tag);
        assert_eq!(georef_of(true, true, Some(&fix)), tag);
        // Without one: an accepted week's alignment says it was GNSS-placed; a rejected
        // week's row must, and a later correction's tag differs from it.
        assert_eq!(georef_of(true, false, None), "");
        let marked = georef_of(true, true, None);
        assert!(!marked.is_empty() && marked != tag);
    }

    /// A 1 × 1.5 m plot turned to `deg`, as the simulator and a trial lay them out.
    fn plot_ring(deg: f64) -> Vec<[f64; 2]> {
        let (c, s) = (deg.to_radians().cos(), deg.to_radians().sin());
        [[0.0, 0.0], [1.0, 0.0], [1.0, 1.5], [0.0, 1.5], [0.0, 0.0]]
            .iter()
            .map(|[x, y]| [c * x - s * y, s * x + c * y])
            .collect()
    }

    #[test]
    fn a_plot_without_good_headings_takes_the_field_rows_its_sides_run_along() {
        let field = RowAxis {
            axis_rad: 31.5_f64.to_radians(),
            sigma_rad: 0.01,
            headings: 40,
        };
        // Either side may be the one along the rows (plots are often wider than long).
        for deg in [31.5, 31.5 + 90.0, 31.5 - 180.0, 34.0] {
            let got = row_axis(&[], None, Some(&field), &plot_ring(deg));
            assert_eq!(got, Some(field), "plot at {deg}°");
        }
        // A plot laid out at another angle is not assumed to share the field's rows.
        assert_eq!(row_axis(&[], None, Some(&field), &plot_ring(50.0)), None);
        assert_eq!(row_axis(&[], None, None, &plot_ring(31.5)), None);
    }
}
