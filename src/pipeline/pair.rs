//! A sample pair (before/after a destructive sample) through the pipeline: the change cloud
//! with every source the frames carry ([`pair_change`]: static robot parts masked, the GNSS
//! guess, texture, ICP under the prior, what each view could see), then segmentation and
//! volumes ([`run_pair`]). `haulm volume` and the calibration's samples take the same path,
//! so a moving pair is registered the same way wherever it is measured.

use super::texture::TextureReport;
use super::{
    AlignMask, ChangeCloud, ChangeDetail, Frame, GroundReport, IcpReport, MaskParams,
    PipelineParams, PixelMask, Prepared, Result, SampleMask, Segmentation, StageTimes, Volumes,
    change_inner, cloud, ground, guess, mask, segment, timing, volumes,
};

/// A sample pair's change cloud and what it was made from ([`pair_change`]).
#[derive(Debug, Clone)]
pub struct PairChange {
    /// The change cloud (after's ground frame).
    pub change: ChangeCloud,
    /// Alignment QA.
    pub icp: IcpReport,
    /// "Before", prepared (levelled on its ground).
    pub before: Prepared,
    /// "After", prepared.
    pub after: Prepared,
    /// Resampled point counts and the texture registration.
    pub detail: ChangeDetail,
    /// Pixels left out as static robot parts ([`mask`]).
    pub static_mask_px: usize,
    /// What the initial transform came from ([`guess`]).
    pub guess_note: String,
}

/// Sections 3.1–3.2.3 on a sample pair, the centre ignored (3.2.1). *Decision*: the report
/// starts its ICP at the identity; here static robot parts are masked first ([`mask`]), the
/// frames' GNSS gives the initial transform and a prior ([`guess`]), texture measures the
/// horizontal shift ([`super::texture`]), then ICP under that prior, and the subtraction
/// tests what each view could see ([`super::visibility`]). A pair without GNSS, texture or
/// parameters for them is the report's. Adds each stage's wall time to `times` (the
/// per-frame stages summed over both frames, which run in parallel, then "prepare (wall,
/// both frames)").
pub fn pair_change(
    before: &Frame,
    after: &Frame,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<PairChange> {
    p.validate()?;
    let t0 = timing::Mark::now();
    let (guess, mut guess_note) = guess::pair_guess(before, after, p.texture.pairs);
    // Static robot parts are observable only where the camera moved ([`mask::wanted`]).
    let moved = guess::moved(&guess);
    let depth = mask::ground_depth(after).unwrap_or(f64::NAN);
    let (on, why) = mask::wanted(&p.mask, moved, depth, after.intrinsics.fx);
    guess_note.push_str("; ");
    guess_note.push_str(&why);
    let statics = on
        .then(|| {
            let mp = MaskParams {
                detect_static: Some(true),
                ..p.mask.clone()
            };
            mask::static_pixels(&[before, after], &mp)
        })
        .flatten();
    let t_mask = t0.ms();
    let (mut tb, mut ta) = (StageTimes::new(), StageTimes::new());
    // Both grounds first: one rigid mount, so a frame whose plane its soil cannot fix is
    // levelled as the other ([`ground::reconcile`]).
    let fit = |frame: &Frame, t: &mut StageTimes| -> Result<_> {
        let (cloud, stats) = t.time("cloud", || {
            cloud::back_project_masked(frame, &p.cloud, statics.as_ref())
        })?;
        let ground = t.time("ground", || ground::fit_ground(&cloud, &p.ground));
        Ok((cloud, stats, ground))
    };
    let (b, a) = rayon::join(|| fit(before, &mut tb), || fit(after, &mut ta));
    let ((mut cb, sb, gb), (mut ca, sa, ga)) = (b?, a?);
    let (gb, ga) = ground::reconcile(gb, ga, &p.ground)?;
    rayon::join(
        || tb.time("level", || cb.transform(&gb.isometry())),
        || ta.time("level", || ca.transform(&ga.isometry())),
    );
    let b = Prepared {
        cloud: cb,
        ground: gb,
        stats: sb,
        baseline_m: before.intrinsics.baseline_m,
    };
    let a = Prepared {
        cloud: ca,
        ground: ga,
        stats: sa,
        baseline_m: after.intrinsics.baseline_m,
    };
    times.absorb(&tb);
    times.absorb(&ta);
    times.add("mask", t_mask);
    times.since("prepare (wall, both frames)", t0);
    let mask = match p.align.sample_mask {
        SampleMask::Changed => AlignMask::ExcludeChanged,
        SampleMask::Centre => AlignMask::ExcludeCentre {
            radius_m: p.align.sample_centre_radius_m,
        },
    };
    let (change, icp, detail) =
        change_inner(&b, &a, None, Some((before, after)), &guess, mask, p, times)?;
    Ok(PairChange {
        change,
        icp,
        before: b,
        after: a,
        detail,
        static_mask_px: statics.as_ref().map_or(0, PixelMask::count),
        guess_note,
    })
}

/// A sample pair through the whole pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct PairResult {
    /// The change cloud (after's ground frame).
    pub change: ChangeCloud,
    /// The segmented plant.
    pub segmentation: Segmentation,
    /// Its volumes.
    pub volumes: Volumes,
    /// Alignment QA.
    pub icp: IcpReport,
    /// Ground QA of "before".
    pub ground_before: GroundReport,
    /// Ground QA of "after".
    pub ground_after: GroundReport,
    /// Point counts.
    pub counts: super::Counts,
    /// The texture registration, when it ran.
    pub texture: Option<TextureReport>,
    /// Pixels left out as static robot parts ([`mask`]).
    pub static_mask_px: usize,
    /// What the initial transform came from ([`guess`]).
    pub guess_note: String,
}

/// Sample mode: [`pair_change`], then segmentation and volumes (sections 3.3–3.4).
pub fn run_pair(before: &Frame, after: &Frame, p: &PipelineParams) -> Result<PairResult> {
    run_pair_full(before, after, p).map(|r| r.0)
}

/// [`run_pair`], also returning both prepared frames (for dumps).
pub fn run_pair_full(
    before: &Frame,
    after: &Frame,
    p: &PipelineParams,
) -> Result<(PairResult, Prepared, Prepared)> {
    run_pair_timed(before, after, p, &mut StageTimes::new())
}

/// [`run_pair_full`], adding the wall time of every stage to `times` ([`pair_change`]'s,
/// then segment, volume and "total").
pub fn run_pair_timed(
    before: &Frame,
    after: &Frame,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<(PairResult, Prepared, Prepared)> {
    let t0 = timing::Mark::now();
    let pc = pair_change(before, after, p, times)?;
    let segmentation = times.time("segment", || segment(&pc.change, &p.segment));
    let volumes = times.time("volume", || volumes(&pc.change, &segmentation, &p.volume));
    times.since("total", t0);
    let (b, a) = (pc.before, pc.after);
    let counts = super::Counts {
        before_points: b.stats.points,
        after_points: a.stats.points,
        before_invalid_depth: b.stats.invalid_depth,
        after_invalid_depth: a.stats.invalid_depth,
        before_resampled: pc.detail.resampled.0,
        after_resampled: pc.detail.resampled.1,
        change_points: pc.change.len(),
        thresholded_points: segmentation.thresholded,
        segmented_points: segmentation.selected.len(),
    };
    let result = PairResult {
        change: pc.change,
        segmentation,
        volumes,
        icp: pc.icp,
        ground_before: b.ground.clone(),
        ground_after: a.ground.clone(),
        counts,
        texture: pc.detail.texture,
        static_mask_px: pc.static_mask_px,
        guess_note: pc.guess_note,
    };
    Ok((result, b, a))
}
