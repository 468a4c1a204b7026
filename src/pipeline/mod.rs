//! The report's pipeline, sections 3.1–3.4: two frames in, a change cloud and its volume out.
//!
//! ```text
//!  Frame ─cloud (Eq. 1–3, 4–6)─► Cloud ─ground (3.1.1)─► Prepared      (per frame: prepare)
//!  Prepared before, after ─align (3.2.1)─► resample (3.2.2) ─► subtract (3.2.3) ─► ChangeCloud
//!  ChangeCloud ─segment (3.3)─► Segmentation ─volume (3.4)─► Volumes
//! ```
//!
//! Pure: frames and parameters in; clouds, numbers and QA out; no I/O. Deterministic: the
//! same inputs and parameters give bit-identical outputs for any thread count (parallel work
//! is collected in a fixed order; every float sum runs sequentially in that order).
//!
//! Two uses:
//! - **sample pairs** ([`run_pair`]): before/after a destructive sample, aligned from the
//!   identity (plus the coarse search for a moving robot), what changed between them
//!   ignored ([`align::changed`]; the report's centre 1.5 m is `[align] sample_mask`);
//! - **season pairs**: [`prepare`] once per frame, then [`change_between`] with an initial
//!   transform from GNSS and [`AlignMask::SoilOnly`] — or, for many scans against one
//!   reference, [`FixedFrame::new`] once and [`change_against`] per scan (the reference's
//!   voxels, k-d tree, normals and grid keys are built once; the same results); the caller
//!   restricts the change cloud to its plot ([`ChangeCloud::retain_xy`]) and calls
//!   [`segment`] / [`volumes`].

pub mod align;
pub mod cloud;
pub mod colour;
pub mod ground;
pub mod guess;
pub mod hull;
pub mod keys;
pub mod mask;
pub mod observe;
mod pair;
pub mod ply;
pub mod resample;
pub(crate) mod rng;
pub mod segment;
pub mod subtract;
// The analytic test scene of `haulm bench`, the benches and the tests; not part of the
// library's API (public only because the benches are a separate crate).
#[doc(hidden)]
pub mod synthetic;
pub mod texture;
pub mod timing;
pub mod visibility;
pub mod volume;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

pub use align::{AlignMask, AlignParams, IcpReport, SampleMask};
pub use cloud::{Cloud, CloudParams, CloudStats};
pub use ground::{BandMeasure, GroundParams, GroundReport, Plane};
pub use mask::{MaskParams, PixelMask};
pub use observe::{Observability, PosePrior, Source};
pub use pair::{PairChange, PairResult, pair_change, run_pair, run_pair_full, run_pair_timed};
pub use resample::{ColumnRule, GridCloud, ResampleParams};
pub use segment::{Clusters, SegmentParams, Segmentation, cluster, segment, segment_clusters};
pub use subtract::{ChangeCloud, SubtractParams};
pub use timing::StageTimes;
pub use volume::{VolumeParams, Volumes, convex_hull_volume_l, sum_of_columns_l, volumes};

use crate::frame::Frame;
use crate::{Error, Result};

/// Every stage's parameters; `Default` is the report's pipeline.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineParams {
    /// Back-projection (3.1).
    pub cloud: CloudParams,
    /// Ground plane (3.1.1).
    pub ground: GroundParams,
    /// Alignment (3.2.1).
    pub align: AlignParams,
    /// Resampling (3.2.2).
    pub resample: ResampleParams,
    /// Subtraction (3.2.3).
    pub subtract: SubtractParams,
    /// Segmentation (3.3).
    pub segment: SegmentParams,
    /// Volume (3.4).
    pub volume: VolumeParams,
    /// Static robot parts in view (not in the report).
    pub mask: MaskParams,
    /// Texture registration of the ground-projected images (not in the report).
    pub texture: texture::TextureParams,
}

impl PipelineParams {
    /// Reject parameters no stage can run with (checked once, before any work).
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::Pipeline(format!("invalid parameter: {what}")));
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(self.cloud.min_depth_m) && self.cloud.max_depth_m > self.cloud.min_depth_m) {
            return bad("cloud: need 0 < min_depth_m < max_depth_m");
        }
        let g = &self.ground;
        match (g.band_min_m, g.band_max_m) {
            (None, None) => {
                let [lo, hi] = g.band_search_m;
                if !(pos(g.band_half_width_m) && lo.is_finite() && hi > lo) {
                    return bad("ground: need band_half_width_m > 0 and band_search_m [lo < hi]");
                }
            }
            (Some(lo), Some(hi)) if lo.is_finite() && hi > lo => {}
            _ => return bad("ground: set both band_min_m < band_max_m, or neither"),
        }
        if !pos(g.inlier_m) || g.iterations == 0 || g.score_points == 0 {
            return bad("ground: inlier_m, iterations and score_points must be positive");
        }
        let a = &self.align;
        if !pos(a.voxel_m) || !pos(a.max_correspondence_m) || a.coarse_search_m < 0.0 {
            return bad("align: voxel_m and max_correspondence_m must be positive");
        }
        if !pos(self.resample.delta_m) {
            return bad("resample: delta_m must be positive");
        }
        if !pos(self.subtract.link_radius_m) || !pos(self.subtract.visibility_tolerance_m) {
            return bad("subtract: link_radius_m and visibility_tolerance_m must be positive");
        }
        let s = &self.segment;
        if !s.dexgr_th.is_finite()
            || s.cluster_radius_cells.is_nan()
            || s.cluster_radius_cells < 0.0
            || s.hull_margin_m < 0.0
        {
            return bad("segment: dexgr_th finite, cluster_radius_cells and hull_margin_m ≥ 0");
        }
        Ok(())
    }
}

/// A frame made ready for differencing: its cloud in its own ground frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// The cloud, ground frame (z up, origin on the ground under the camera).
    pub cloud: Cloud,
    /// The ground fit and camera → ground transform.
    pub ground: GroundReport,
    /// What back-projection kept.
    pub stats: CloudStats,
    /// The frame's stereo baseline where its bag gives one (the shadows of
    /// [`resample::Eye`]).
    pub baseline_m: Option<f64>,
}

impl Prepared {
    /// The camera's optical centre in the ground frame.
    pub fn camera_in_ground(&self) -> nalgebra::Point3<f64> {
        self.ground.isometry() * nalgebra::Point3::origin()
    }

    /// Where this frame's camera saw its cloud from once the cloud is moved onto a grid by
    /// `to_grid`, for the shadow rule of the gap filling ([`resample::Eye`]).
    pub fn eye(&self, to_grid: &nalgebra::Isometry3<f64>, parallax_m: f64) -> resample::Eye {
        let c = to_grid * self.camera_in_ground();
        resample::Eye {
            centre: [c.x, c.y, c.z],
            baseline_m: self.baseline_m.unwrap_or(0.0),
            parallax_m,
        }
    }

    /// The same frame levelled with `ground` (another frame's of the same mount) instead of
    /// its own: the cloud moved from this ground frame to that one, not back-projected again.
    pub fn levelled_as(&self, ground: &GroundReport) -> Prepared {
        let mut cloud = self.cloud.clone();
        cloud.transform(&(ground.isometry() * self.ground.isometry().inverse()));
        Prepared {
            cloud,
            ground: GroundReport {
                levelled_as_other: Some("levelled as the other frame of its mount".into()),
                ..ground.clone()
            },
            stats: self.stats,
            baseline_m: self.baseline_m,
        }
    }
}

/// Sections 3.1–3.1.1: back-project, colour, fit the ground, move to the ground frame.
pub fn prepare(frame: &Frame, p: &PipelineParams) -> Result<Prepared> {
    prepare_masked(frame, None, p)
}

/// [`prepare`] without the pixels `mask` marks (static robot parts, [`mask`]).
pub fn prepare_masked(
    frame: &Frame,
    mask: Option<&PixelMask>,
    p: &PipelineParams,
) -> Result<Prepared> {
    prepare_timed(frame, mask, p, &mut StageTimes::new())
}

/// [`prepare_masked`], adding the wall time of its stages (cloud, ground, level) to `times`.
pub fn prepare_timed(
    frame: &Frame,
    mask: Option<&PixelMask>,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<Prepared> {
    let (mut cloud, stats) = times.time("cloud", || {
        cloud::back_project_masked(frame, &p.cloud, mask)
    })?;
    let ground = times.time("ground", || ground::fit_ground(&cloud, &p.ground))?;
    times.time("level", || cloud.transform(&ground.isometry()));
    Ok(Prepared {
        cloud,
        ground,
        stats,
        baseline_m: frame.intrinsics.baseline_m,
    })
}

/// [`prepare_masked`], except that the frame is levelled with `fallback`, the camera → ground
/// transform of another frame from the same mount (e.g. the plot's bare-soil reference),
/// where its own ground fit fails — the fit's error then comes back beside it — or where its
/// soil fixes the tilt worse than `fallback`'s ([`ground::fit_ground_like`]: not an error). For a frame whose soil
/// the plane fit cannot find (a senescent canopy's soil-coloured leaves, ridges taking the
/// band off any plane): the mount is rigid and the robot drives the same beds, so the
/// borrowed levelling is off by the difference of the two drives' attitude, a few
/// centimetres and a degree or two, which a registration that refines height and tilt on
/// the soil takes out. The frame is back-projected once either way.
///
/// # Errors
/// When the frame has no points to back-project.
pub fn prepare_levelled_or_as(
    frame: &Frame,
    mask: Option<&PixelMask>,
    fallback: &GroundReport,
    p: &PipelineParams,
) -> Result<(Prepared, Option<Error>)> {
    let (mut cloud, stats) = cloud::back_project_masked(frame, &p.cloud, mask)?;
    let (ground, failed) = match ground::fit_ground_like(&cloud, fallback, &p.ground) {
        Ok(g) => (g, None),
        Err(e) => (fallback.clone(), Some(e)),
    };
    cloud.transform(&ground.isometry());
    let prepared = Prepared {
        cloud,
        ground,
        stats,
        baseline_m: frame.intrinsics.baseline_m,
    };
    Ok((prepared, failed))
}

/// Point counts along a pair's pipeline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Points of the "before" cloud.
    pub before_points: usize,
    /// Points of the "after" cloud.
    pub after_points: usize,
    /// "Before" pixels without valid depth.
    pub before_invalid_depth: usize,
    /// "After" pixels without valid depth.
    pub after_invalid_depth: usize,
    /// "Before" points on the δ grid (after the column rule and the other cloud's limits).
    pub before_resampled: usize,
    /// "After" points on the δ grid.
    pub after_resampled: usize,
    /// Linked points: the change cloud.
    pub change_points: usize,
    /// Points above the ΔExGR threshold.
    pub thresholded_points: usize,
    /// Segmented points.
    pub segmented_points: usize,
}

/// What is known of where "before" lies on "after" before geometry: the initial transform,
/// a prior per axis centred on it ([`observe`]), and whether to measure the horizontal shift
/// from texture first ([`texture`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guess {
    /// before-ground → after-ground.
    pub init: Isometry3<f64>,
    /// What GNSS, heading and the ground planes say, per axis.
    pub prior: PosePrior,
    /// Correlate the ground-projected images before ICP.
    pub texture: bool,
}

impl Guess {
    /// The guess with a GNSS horizontal prior pivoting on `before`'s camera, the point the
    /// fixes observe ([`PosePrior`]); other priors as they are.
    pub fn gnss_at_camera(&self, before: &Prepared) -> Guess {
        let mut g = *self;
        if self.prior.axes[..2]
            .iter()
            .any(|a| a.source == Source::Gnss)
        {
            let c = before.camera_in_ground();
            g.prior.pivot_m = [c.x, c.y, c.z];
        }
        g
    }

    /// The guess with the mount's tilt prior ([`observe::MOUNT_TILT_SIGMA_DEG`]) when either
    /// frame was levelled as the other, and the prior has the ground planes' tilt.
    pub fn mount_tilt_for(&self, before: &Prepared, after: &Prepared) -> Guess {
        let mut g = *self;
        let as_other =
            before.ground.levelled_as_other.is_some() || after.ground.levelled_as_other.is_some();
        if as_other && self.prior.axes[3].source == Source::Ground {
            g.prior = g.prior.with_mount_tilt();
        }
        g
    }

    /// `init` and nothing else: the report's ICP.
    pub fn at(init: Isometry3<f64>) -> Self {
        Guess {
            init,
            prior: PosePrior::none(),
            texture: false,
        }
    }
}

/// What [`change_between`] gives besides the change cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct ChangeDetail {
    /// Resampled point counts (before, after).
    pub resampled: (usize, usize),
    /// The texture registration, when it ran.
    pub texture: Option<texture::TextureReport>,
}

/// Both clouds on the δ grid: column arrays (the fast path) or grid clouds (the general one).
enum Resampled<'a> {
    Columns(resample::ColumnGrid<'a>, resample::ColumnGrid<'a>),
    Grids(GridCloud, GridCloud),
}

/// A fixed ("after") frame made ready once for many [`change_against`] calls — a season
/// plot's reference against each of its weekly scans: its alignment voxels (k-d tree,
/// normals, footprint, height raster) and its δ-grid keys, none of which depend on the
/// moving frame. The results are those of [`change_between`], bit for bit.
pub struct FixedFrame {
    voxels: align::FixedVoxels,
    keys: Option<resample::KeyedCloud>,
    delta_m: f64,
    mask: AlignMask,
    /// Its soil texture raster, made at the first pair that asks for it (most season pairs
    /// do; a reference whose scans all skip the texture never pays for it).
    texture: std::sync::OnceLock<Option<texture::Raster>>,
    texture_params: texture::TextureParams,
}

impl FixedFrame {
    /// Index `after` for alignments under `mask` with parameters `p`.
    pub fn new(after: &Prepared, mask: AlignMask, p: &PipelineParams) -> Self {
        let (voxels, keys) = rayon::join(
            || align::FixedVoxels::new(&after.cloud, mask, &p.align),
            || resample::key_cloud(&after.cloud, None, p.resample.delta_m),
        );
        FixedFrame {
            voxels,
            keys,
            delta_m: p.resample.delta_m,
            mask,
            texture: std::sync::OnceLock::new(),
            texture_params: p.texture.clone(),
        }
    }
    /// The mask it was built for.
    pub fn mask(&self) -> AlignMask {
        self.mask
    }

    /// Make its soil texture raster now, for the season's texture registration (`after`
    /// and `p` as it was built with; nothing when the season registers without texture).
    pub fn ready_texture(&self, after: &Prepared, p: &PipelineParams) {
        if p.texture.season {
            self.texture_raster(after, p);
        }
    }

    /// Its soil texture raster (made at first use; inner `None`: no soil texture in view),
    /// when it was built with `p`'s texture parameters.
    fn texture_raster(
        &self,
        after: &Prepared,
        p: &PipelineParams,
    ) -> Option<Option<&texture::Raster>> {
        (self.texture_params == p.texture).then(|| {
            self.texture
                .get_or_init(|| texture::fixed_raster(&after.cloud, &p.texture))
                .as_ref()
        })
    }
}

/// Sections 3.2.1–3.2.3: align `before` onto `after`, indexed once as `fixed` (built from
/// this `after` with the same mask and parameters), from `init_after_from_before`; resample
/// both to the δ grid, subtract. The same as [`change_between`].
pub fn change_against(
    before: &Prepared,
    after: &Prepared,
    fixed: &FixedFrame,
    init_after_from_before: &Isometry3<f64>,
    p: &PipelineParams,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    let guess = Guess::at(*init_after_from_before);
    change_against_guided(before, after, fixed, &guess, p)
}

/// [`change_against`] from a [`Guess`]: texture first if asked, then ICP under its prior.
pub fn change_against_guided(
    before: &Prepared,
    after: &Prepared,
    fixed: &FixedFrame,
    guess: &Guess,
    p: &PipelineParams,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    change_against_timed(before, after, fixed, guess, p, &mut StageTimes::new())
}

/// [`change_against_guided`], adding the wall time of its stages (texture, align, resample,
/// subtract) to `times`.
pub fn change_against_timed(
    before: &Prepared,
    after: &Prepared,
    fixed: &FixedFrame,
    guess: &Guess,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    change_inner(
        before,
        after,
        Some(fixed),
        None,
        guess,
        fixed.mask,
        p,
        times,
    )
}

/// [`change_between`] from a [`Guess`].
pub fn change_between_guided(
    before: &Prepared,
    after: &Prepared,
    guess: &Guess,
    mask: AlignMask,
    p: &PipelineParams,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    change_inner(
        before,
        after,
        None,
        None,
        guess,
        mask,
        p,
        &mut StageTimes::new(),
    )
}

/// [`change_between_guided`] for frames from two viewpoints: `frames` (before, after) are
/// the frames `before` and `after` were prepared from, and their depth images decide what
/// each view could see ([`visibility`], as [`run_pair`] does).
pub fn change_between_seen(
    before: &Prepared,
    after: &Prepared,
    frames: (&Frame, &Frame),
    guess: &Guess,
    mask: AlignMask,
    p: &PipelineParams,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    change_inner(
        before,
        after,
        None,
        Some(frames),
        guess,
        mask,
        p,
        &mut StageTimes::new(),
    )
}

/// Sections 3.2.1–3.2.3: align `before` onto `after` from `init_after_from_before`, resample
/// both to the δ grid, subtract. The change cloud is in `after`'s ground frame.
pub fn change_between(
    before: &Prepared,
    after: &Prepared,
    init_after_from_before: &Isometry3<f64>,
    mask: AlignMask,
    p: &PipelineParams,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    let guess = Guess::at(*init_after_from_before);
    change_between_guided(before, after, &guess, mask, p)
}

/// The texture's horizontal shift fused into the guess (information adds, per axis).
fn with_texture(
    guess: &Guess,
    before: &Prepared,
    after: &Prepared,
    fixed: Option<&FixedFrame>,
    p: &PipelineParams,
) -> (Guess, texture::TextureReport) {
    let xy = guess.prior.axes[0].sigma.max(guess.prior.axes[1].sigma);
    let window = (3.0 * xy).min(p.align.coarse_search_m);
    // The fixed frame's raster once, when it was built for these texture parameters.
    let tr = match fixed.and_then(|f| f.texture_raster(after, p)) {
        Some(rf) => texture::register_onto(&before.cloud, rf, &guess.init, window, &p.texture),
        None => texture::register(&before.cloud, &after.cloud, &guess.init, window, &p.texture),
    };
    let mut g = *guess;
    if tr.accepted {
        let info = guess.prior.information();
        let mut shift = [0.0; 2];
        // The share of each axis's information that still looks at the pivot (the GNSS's
        // camera); the texture's looks at the ground.
        let mut kept = [1.0; 2];
        for k in 0..2 {
            let s = tr.sigma_m[k];
            if !s.is_finite() {
                continue;
            }
            let m = 1.0 / (s * s);
            let w = m / (info[k] + m);
            kept[k] = 1.0 - w;
            shift[k] = w * tr.shift_m[k];
            g.prior.axes[k] = observe::AxisPrior {
                sigma: (1.0 / (info[k] + m)).sqrt(),
                source: if m >= info[k] {
                    Source::Texture
                } else {
                    guess.prior.axes[k].source
                },
            };
        }
        g.init = nalgebra::Translation3::new(shift[0], shift[1], 0.0) * guess.init;
        // Fused, the horizontal prior pins a point between the camera and the texture's
        // ground, nearer the source with more information (exact for the rotation held; the
        // two sources' disagreement, information on the tilt, is left out). The texture's
        // point is where its overlap lies: a yaw the ICP then finds turns about it, as the
        // shift it measured at the initial yaw holds there and not under the camera.
        let share = 0.5 * (kept[0] + kept[1]);
        let seen = match tr.centroid_m {
            [x, y] if x.is_finite() && y.is_finite() => {
                guess.init.inverse() * nalgebra::Point3::new(x, y, 0.0)
            }
            _ => nalgebra::Point3::origin(),
        };
        let (pv, sv) = (guess.prior.pivot_m, seen.coords);
        g.prior.pivot_m = std::array::from_fn(|k| share * pv[k] + (1.0 - share) * sv[k]);
    }
    (g, tr)
}

#[allow(clippy::too_many_arguments)]
fn change_inner(
    before: &Prepared,
    after: &Prepared,
    fixed: Option<&FixedFrame>,
    frames: Option<(&Frame, &Frame)>,
    guess: &Guess,
    mask: AlignMask,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<(ChangeCloud, IcpReport, ChangeDetail)> {
    let (icp, texture) = locate_inner(before, after, fixed, guess, mask, p, times)?;
    let (change, resampled) = change_at_inner(before, after, fixed, frames, &icp, p, times);
    Ok((change, icp, ChangeDetail { resampled, texture }))
}

/// The registration of [`change_against_guided`] alone (texture, then ICP under the
/// prior), without the change cloud: for a caller that decides from the registration
/// whether the change cloud at this pose is wanted. [`change_at_located`] then gives the
/// change cloud [`change_against_guided`] would have, bit for bit.
pub fn locate_against(
    before: &Prepared,
    after: &Prepared,
    fixed: &FixedFrame,
    guess: &Guess,
    p: &PipelineParams,
) -> Result<(IcpReport, Option<texture::TextureReport>)> {
    locate_inner(
        before,
        after,
        Some(fixed),
        guess,
        fixed.mask,
        p,
        &mut StageTimes::new(),
    )
}

/// The change cloud of `before` against `after` (indexed as `fixed`) at the pose `icp`
/// that [`locate_against`] found: resample, subtract.
pub fn change_at_located(
    before: &Prepared,
    after: &Prepared,
    fixed: &FixedFrame,
    icp: &IcpReport,
    p: &PipelineParams,
) -> ChangeCloud {
    change_at_inner(
        before,
        after,
        Some(fixed),
        None,
        icp,
        p,
        &mut StageTimes::new(),
    )
    .0
}

/// Texture then ICP from `guess` (sections 3.2.1, and the texture registration).
fn locate_inner(
    before: &Prepared,
    after: &Prepared,
    fixed: Option<&FixedFrame>,
    guess: &Guess,
    mask: AlignMask,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> Result<(IcpReport, Option<texture::TextureReport>)> {
    let guess = &guess.gnss_at_camera(before).mount_tilt_for(before, after);
    let (guess, texture) = times.time("texture", || {
        if guess.texture {
            let (g, tr) = with_texture(guess, before, after, fixed, p);
            (g, Some(tr))
        } else {
            (*guess, None)
        }
    });
    let icp = times.time("align", || match fixed {
        Some(f) => align::align_onto(
            &before.cloud,
            &f.voxels,
            &guess.init,
            &guess.prior,
            mask,
            &p.align,
        ),
        None => align::align(
            &before.cloud,
            &after.cloud,
            &guess.init,
            &guess.prior,
            mask,
            &p.align,
        ),
    })?;
    Ok((icp, texture))
}

/// Sections 3.2.2–3.2.3 at the registered pose `icp`: resample both clouds to the δ grid,
/// subtract; the change cloud and the resampled point counts.
fn change_at_inner(
    before: &Prepared,
    after: &Prepared,
    fixed: Option<&FixedFrame>,
    frames: Option<(&Frame, &Frame)>,
    icp: &IcpReport,
    p: &PipelineParams,
    times: &mut StageTimes,
) -> (ChangeCloud, (usize, usize)) {
    let t = timing::Mark::now();
    let d = p.resample.delta_m;
    let m = icp.isometry().to_homogeneous();
    // The fixed frame's keys, when built for this δ.
    let cached = fixed.filter(|f| f.delta_m == d).map(|f| f.keys.as_ref());
    let (kb, ka_own) = rayon::join(
        || resample::key_cloud(&before.cloud, Some(&m), d),
        || match cached {
            Some(_) => None,
            None => resample::key_cloud(&after.cloud, None, d),
        },
    );
    let ka = cached.unwrap_or(ka_own.as_ref());
    // Each camera's centre on the grid, for the shadows its rays leave, and how far apart
    // the two are where "after" holds the same standing canopy: a sample pair, the one
    // caller that gives the frames. A season pair's bare-soil reference casts no canopy
    // shadows to disagree with.
    let to_grid = icp.isometry();
    let parallax_m = match frames {
        Some(_) => (to_grid * before.camera_in_ground() - after.camera_in_ground()).norm(),
        None => 0.0,
    };
    let eye_b = Some(before.eye(&to_grid, parallax_m));
    let eye_a = Some(after.eye(&nalgebra::Isometry3::identity(), parallax_m));
    // The column arrays of both clouds where they apply (every real frame), subtracted
    // directly; otherwise the grid clouds of the general path. The same change cloud.
    let columns = match (&kb, ka) {
        (Some(kb), Some(ka)) => match rayon::join(
            || resample::column_grid(&before.cloud, kb, ka.xy_bounds(), &p.resample, eye_b),
            || resample::column_grid(&after.cloud, ka, kb.xy_bounds(), &p.resample, eye_a),
        ) {
            (Some(gb), Some(ga)) => Some((gb, ga)),
            _ => None,
        },
        _ => None,
    };
    drop((kb, ka_own));
    let grids = match columns {
        Some((gb, ga)) => Resampled::Columns(gb, ga),
        None => {
            let (kb, ka) = rayon::join(
                || resample::grid_keys(&before.cloud, Some(&m), d),
                || resample::grid_keys(&after.cloud, None, d),
            );
            let (lim_before, lim_after) = (resample::key_bounds(&kb), resample::key_bounds(&ka));
            let (gb, ga) = rayon::join(
                || resample::resample_keys(&before.cloud, &kb, lim_after, &p.resample),
                || resample::resample_keys(&after.cloud, &ka, lim_before, &p.resample),
            );
            Resampled::Grids(gb, ga)
        }
    };
    times.since("resample", t);

    // Two viewpoints: what each could see decides what changed ([`visibility`]).
    let vis = frames
        .filter(|_| p.subtract.visibility)
        .map(|(fb, fa)| visibility::Visibility {
            before: visibility::View::new(fb, &(icp.isometry() * before.ground.isometry())),
            after: visibility::View::new(fa, &after.ground.isometry()),
            tolerance_m: p.subtract.visibility_tolerance_m,
        });
    let (change, resampled) = times.time("subtract", || match &grids {
        Resampled::Columns(gb, ga) => (
            subtract::subtract_columns_seen(gb, ga, &p.subtract, vis.as_ref()),
            (gb.len(), ga.len()),
        ),
        Resampled::Grids(gb, ga) => (
            subtract::subtract(gb, ga, &p.subtract),
            (gb.len(), ga.len()),
        ),
    });
    (change, resampled)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_report() {
        let p = PipelineParams::default();
        // 3.1.1's 1.6–1.8 m around the 1.7 m mount, found in the data (ground.rs tests).
        assert_eq!((p.ground.band_min_m, p.ground.band_max_m), (None, None));
        assert_eq!(p.ground.band_half_width_m, 0.1);
        assert_eq!(p.ground.soil_exgr_below, 0.0); // 3.1.1, Eq. 6
        assert_eq!(p.align.voxel_m, 0.027); // 3.2.1
        assert_eq!(2.0 * p.align.sample_centre_radius_m, 1.5); // 3.2.1
        assert_eq!(p.resample.delta_m, 0.003); // 3.2.2
        assert_eq!(p.subtract.link_radius_m, 0.003); // 3.2.3
        assert_eq!(p.segment.dexgr_th, 0.1); // 4.1
        assert_eq!(p.segment.c_th, 282); // 4.1
        assert!((p.segment.cluster_radius_cells * 3.0 - 27f64.sqrt()).abs() < 1e-12); // 3.3
        assert!(p.segment.include_small); // 4.2
        assert!(p.validate().is_ok());
    }

    #[test]
    fn params_round_trip_toml_and_reject_unknown_keys() {
        let p = PipelineParams::default();
        let s = toml::to_string(&p).unwrap();
        let back: PipelineParams = toml::from_str(&s).unwrap();
        assert_eq!(back, p);
        let partial: PipelineParams = toml::from_str("[segment]\nc_th = 10\n").unwrap();
        assert_eq!(partial.segment.c_th, 10);
        assert_eq!(partial.ground, GroundParams::default());
        assert!(toml::from_str::<PipelineParams>("[segment]\ncth = 10\n").is_err());
        assert!(toml::from_str::<PipelineParams>("[segmnt]\n").is_err());
    }
}
#[cfg(test)]
mod scene_tests;
