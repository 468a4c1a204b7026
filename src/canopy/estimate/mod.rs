//! One weekly frame against its plot's bare-soil reference: QA gates, alignment with a
//! graceful fallback, restriction to the plot polygon, columns volume, dry matter.
//!
//! # Method
//!
//! 1. **Gates before any work**: the plot must have a reference; the frame needs enough
//!    valid depth ([`EstimateParams::min_valid_depth_fraction`]) and a GNSS position and
//!    heading (the initial transform, [`super::register`]).
//! 2. **Registration** (section 3.2.1, fused with what else is known): moving = scan,
//!    fixed = reference, from the GNSS transform. Each source is used where it observes
//!    (`crate::pipeline::observe`): the two RTK fixes give x and y (σ the fixes' combined
//!    covariance), the heading gives yaw — the track's when it is good, else the plot's row
//!    direction (the circular mean of the good headings over the plot, modulo 180°) with the
//!    branch the track points to, never the bearing of a turn — and the levelled ground
//!    planes give z, roll and pitch loosely. Point-to-plane ICP on *soil points only* (the
//!    canopy changes every week, the soil does not) then minimises the MAP cost, so it
//!    refines height, tilt and, on ridges, the cross-row position and yaw, while along the
//!    ridges, where soil geometry is blind, the GNSS holds. A frame is rejected only when no
//!    source fixed an axis the volume depends on, and the reason names it. When the ICP
//!    cannot run at all (no soil in view under a closed canopy) the GNSS transform is used
//!    alone if the GNSS is good enough for it (`alignment = "gnss"`). The weeks whose
//!    texture or geometry fixed x and y measure the reference's own fix error; with two
//!    drives or more, the weeks GNSS placed are registered again from the reference fix
//!    corrected by them ([`reference_fix`], run by the season job).
//!    [`Registration::IcpGated`] is the earlier method, kept for comparison: ICP alone,
//!    trusted through gates, with a GNSS fallback.
//! 3. **Plot restriction**: the plot polygon (ENU) is mapped into the reference's ground
//!    frame, where the change cloud lives; columns outside it, or inside a footprint sampled
//!    on or before the frame's date, are dropped.
//! 4. **Volume** (section 3.4, sum of columns): V = Σ δ²·Δz over the segmented columns in the
//!    plot — the same quantity, computed the same way, as the calibration's sample volumes.
//!    The plot's volume is not V scaled by area, because the share of the 3 mm grid a frame
//!    fills depends on the view: at 1.7 m a pixel covers about one 3 mm cell, bare soil
//!    fills only ~70 % of the grid (Eq. 7–9 rounding leaves gaps), canopy nearer the camera
//!    more, a plot seen off the nadir less than a plant straight below. So the *observed
//!    area* is geometric — the 5 cm cells holding at least one linked column in the plot,
//!    each with the share of it inside the plot (and outside sampled footprints) — and the
//!    canopy's density is each such cell's mean Δz over its linked columns (0 for soil),
//!    weighted by that area; times the net area, it is the plot's volume, whatever the fill.
//!    The stand model's shares are measured the same way (`crate::calibration::stand`). The
//!    density is taken by row-phase strata ([`strata`]): each place between one row and
//!    the next weighs as much as the plot holds of it, however unevenly the frame saw the
//!    plot across its rows. Too little of the plot in view
//!    ([`EstimateParams::min_plot_coverage`]) rejects the frame.
//! 5. **Dry matter**: the volume density scaled to the plot's net area, with the plants that
//!    area holds (report section 2: 0.75 m × 0.33 m), goes through the current calibration
//!    (its stand ratio, `crate::calibration::stand`), which gives g per plot and its
//!    interval; per m² divides by the net area.
//!
//! # Frames and units
//!
//! Change-cloud xy in the reference's ground frame (metres), Δz metres (scan − reference,
//! positive = plant above the reference soil), volumes in litres, dry matter in g and g/m².
//!
//! # Failure modes
//!
//! Nothing here returns an error for a bad frame: every failure becomes a [`Rejection`] with
//! its reason in words, stored like an estimate. Errors are for the caller's I/O.

mod level;
mod passes;
mod plot;
mod predict;
mod qa;
pub mod reference_fix;
mod registration;
mod strata;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::change_map::DzRaster;
use crate::frame::Frame;
use crate::geo::LocalFrame;
use crate::pipeline::PixelMask;
use crate::pipeline::observe::{Observability, PosePrior};
use crate::pipeline::texture::TextureReport;

pub use passes::{FirstPass, Fixing, PlotOutcomes, PlotReference, estimate_plots};
pub use plot::net_area_m2;
pub use predict::{DmPrediction, DryMatterModel};
pub use qa::{AlignMethod, AlignmentQa, HeadingSource, IcpQa};
pub use reference_fix::ReferenceFix;
pub use registration::RowAxis;

/// How a season pair is registered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Registration {
    /// GNSS, heading and soil geometry fused by what each observes (the default).
    Fused,
    /// ICP alone from the GNSS guess, distrusted through the `*_icp_*` gates, with a GNSS
    /// fallback (the method before the fused one; for comparison).
    IcpGated,
}

/// Per-frame QA gates and the alignment fallback. The report gives none of these (its
/// pairs were all usable); each default says where it comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimateParams {
    /// The registration method. Default [`Registration::Fused`].
    pub registration: Registration,
    /// Smallest fraction of pixels with valid depth. Default 0.5: below half the image the
    /// S21's matcher has failed (glare, rain on the lens, motion blur), not the canopy.
    pub min_valid_depth_fraction: f64,
    /// Smallest ICP fitness (fraction of soil points matched) to trust the ICP. Default 0.5.
    pub min_icp_fitness: f64,
    /// Largest ICP inlier RMSE to trust it, metres. Default 0.02: twice the S21's depth
    /// noise at 1.7 m (~3–10 mm).
    pub max_icp_rmse_m: f64,
    /// Fewest soil points the ICP must have used, on the 27 mm averaging grid (section
    /// 3.2.1). Default 300 (about 0.2 m² of visible soil).
    pub min_icp_soil_points: usize,
    /// Largest translation the ICP may add to the GNSS guess before it is distrusted,
    /// metres, whatever the GNSS claims. Default 0.5 (a third of the 1.5 m-wide view: beyond
    /// that ICP on weakly textured soil has usually slid along a row).
    pub max_icp_correction_m: f64,
    /// The ICP may move the GNSS guess by at most this many combined GNSS one-sigmas
    /// (`√(σ_scan² + σ_ref²)`, from the fixes' covariances), but never less than
    /// [`EstimateParams::min_icp_correction_gate_m`] nor more than `max_icp_correction_m`.
    /// Default 5: a correction far beyond what an RTK fix allows is the ICP sliding a plant
    /// spacing (0.33 m) along the rows on the little soil a closed canopy leaves, not the
    /// GNSS being wrong.
    pub icp_correction_sigmas: f64,
    /// Floor of that GNSS-derived gate, metres. Default 0.05 (the heading's lever arm and
    /// the mount's play make a few centimetres plausible even with a perfect fix).
    pub min_icp_correction_gate_m: f64,
    /// Largest tilt (roll/pitch) the ICP may add, degrees. Default 10: both clouds are
    /// levelled on their own ground plane (section 3.1.1); over ridged soil seen from two
    /// places the two planes differ by a few degrees (3.5° seen on synthetic ridges), which the
    /// ICP rightly removes, but a larger tilt is the ICP fitting a patch that is not flat
    /// soil (seen: 22° on a simulated scan whose best soil was a sampled gap), and it would
    /// tip every canopy column.
    pub max_icp_tilt_deg: f64,
    /// Largest yaw the ICP may add to the GNSS heading, degrees. Default 5 (an RTK heading
    /// from the driven track is good to about a degree).
    pub max_icp_yaw_deg: f64,
    /// Largest GNSS horizontal one-sigma for falling back to the GNSS transform, metres.
    /// Default 0.05 (RTK fix; a metre-class fix would put the plot edge in the wrong place).
    pub max_gnss_sigma_m: f64,
    /// Smallest fraction of the plot's net area in view and linked. Default 0.15.
    pub min_plot_coverage: f64,
    /// Yaw of the camera's image-up direction from the direction of travel, radians.
    /// Default 0 (the S21 on Robotti looks along the direction of travel; see `geo`).
    pub mount_yaw_rad: f64,
    /// Plants per m². Default (`None`): the field's plant spacing, stored with it (the
    /// report's section 2 spacing, 0.75 m rows × 0.33 m, = 4.04, unless set at `haulm plots
    /// import`); an estimate run records the value it used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plants_per_m2: Option<f64>,
    /// Row spacing, metres: the period of the row-phase strata (`row_strata`). Default
    /// (`None`): the field's, as for `plants_per_m2`, else the report's 0.75 m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub row_spacing_m: Option<f64>,
    /// Take a plot's canopy density by row-phase strata: each stratum (a place between one
    /// row and the next) weighed by the plot's area in it, not by how much of it the frame
    /// observed (`strata`; a low camera sees the furrow under it whole and the outer row's
    /// flank on its stereo side hardly at all). Default true.
    pub row_strata: bool,
    /// Cell of the observed-area occupancy grid, metres. Default 0.05 (well above the 3 mm
    /// grid's gaps, well below a plot's size).
    pub coverage_cell_m: f64,
    /// Soil columns (soil in both clouds) needed to measure and correct the soil level.
    /// Default 5000 (≈ 0.05 m² of visible soil on the 3 mm grid).
    pub min_soil_columns: usize,
    /// Largest soil-level difference between scan and reference that is corrected rather
    /// than rejected, metres. Default 0.10 (more means a ground plane fitted to something
    /// other than the soil).
    pub max_soil_offset_m: f64,
    /// Whether the GNSS fallback also accepts a scan whose heading is only `poor` (the
    /// robot stood still for the whole bag, so its heading comes from one side of the stop).
    /// Default false for weekly scans, which are driven; the calibration's canopy shares set
    /// it, because a destructive sample is scanned standing still and its footprint was
    /// placed in the field with that same heading.
    pub fallback_accepts_poor_heading: bool,
    /// A linked column counts towards the plot's canopy cover when it stands more than this
    /// above the soil level, metres. Default 0.02: the free-space tests' tolerance (depth
    /// noise and the 3 mm columns, [`crate::pipeline::SubtractParams`]), so a bare column
    /// reads as soil whatever its noise, and a leaf lying on the soil is all it misses.
    pub cover_height_m: f64,
}

impl EstimateParams {
    /// Plants per m² in use: the given density, else the report's spacing's.
    pub fn plants_per_m2_or_default(&self) -> f64 {
        self.plants_per_m2
            .unwrap_or_else(|| crate::canopy::PlantSpacing::default().plants_per_m2())
    }
}

impl Default for EstimateParams {
    fn default() -> Self {
        EstimateParams {
            registration: Registration::Fused,
            min_valid_depth_fraction: 0.5,
            min_icp_fitness: 0.5,
            max_icp_rmse_m: 0.02,
            min_icp_soil_points: 300,
            max_icp_correction_m: 0.5,
            icp_correction_sigmas: 5.0,
            min_icp_correction_gate_m: 0.05,
            max_icp_tilt_deg: 10.0,
            max_icp_yaw_deg: 5.0,
            max_gnss_sigma_m: 0.05,
            min_plot_coverage: 0.15,
            mount_yaw_rad: 0.0,
            plants_per_m2: None,
            row_spacing_m: None,
            row_strata: true,
            coverage_cell_m: 0.05,
            min_soil_columns: 5000,
            max_soil_offset_m: 0.10,
            fallback_accepts_poor_heading: false,
            cover_height_m: super::COVER_HEIGHT_M,
        }
    }
}

/// Why a frame did not enter the series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Rejection {
    /// The plot has no bare-soil reference.
    NoReference,
    /// Too little valid depth.
    LowValidDepth {
        /// Measured fraction.
        fraction: f64,
        /// The gate.
        min: f64,
    },
    /// No GNSS position or no heading: no initial transform.
    NoGeoreference {
        /// What was missing.
        what: String,
    },
    /// Neither the ICP nor the GNSS fallback could be trusted.
    AlignmentFailed {
        /// The ICP's figures and the GNSS state, in words.
        detail: String,
    },
    /// The soil of scan and reference lie at different heights after levelling: a ground
    /// plane was fitted to something else than the soil.
    SoilOffset {
        /// The measured offset's size, m.
        offset_m: f64,
        /// The gate, m.
        max_m: f64,
    },
    /// Too little of the plot in view.
    PlotNotInView {
        /// Observed fraction of the net area.
        coverage: f64,
        /// The gate.
        min: f64,
    },
    /// The pipeline could not run on this frame (e.g. no ground plane).
    Pipeline {
        /// Its message.
        message: String,
    },
    /// The calibration could not convert the volume.
    Calibration {
        /// Its message.
        message: String,
    },
    /// The frame could not be loaded from its bag.
    Unreadable {
        /// The message.
        message: String,
    },
}

impl Rejection {
    /// The reason in words, as stored and printed.
    pub fn reason(&self) -> String {
        match self {
            Rejection::NoReference => "the plot has no bare-soil reference scan".into(),
            Rejection::LowValidDepth { fraction, min } => format!(
                "only {:.0} % of pixels have valid depth (needs {:.0} %)",
                100.0 * fraction,
                100.0 * min
            ),
            Rejection::NoGeoreference { what } => {
                format!("no initial alignment: the frame has no {what}")
            }
            Rejection::AlignmentFailed { detail } => format!("alignment failed: {detail}"),
            Rejection::SoilOffset { offset_m, max_m } => format!(
                "alignment failed: the soil of scan and reference differs by {:.0} mm or more in \
                 height (max {:.0}): a ground plane was fitted to something else",
                1e3 * offset_m,
                1e3 * max_m
            ),
            Rejection::PlotNotInView { coverage, min } => format!(
                "only {:.0} % of the plot is in view and linked (needs {:.0} %)",
                100.0 * coverage,
                100.0 * min
            ),
            Rejection::Pipeline { message } => format!("pipeline: {message}"),
            Rejection::Calibration { message } => format!("calibration: {message}"),
            Rejection::Unreadable { message } => format!("cannot read the frame: {message}"),
        }
    }
}

/// A change cloud in the reference's ground frame, as the season needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChangeColumns {
    /// Grid step δ, metres (section 3.2.2).
    pub cell_m: f64,
    /// Column centres, reference ground frame, metres.
    pub xy: Vec<[f64; 2]>,
    /// Δz = scan − reference, metres.
    pub dz: Vec<f64>,
    /// Whether the segmentation (section 3.3) kept the column as plant.
    pub plant: Vec<bool>,
    /// Whether the column is soil in both clouds (its Δz measures how well the two ground
    /// levels agree).
    pub soil: Vec<bool>,
    /// The transform used: reference_from_scan.
    pub reference_from_scan: Isometry3<f64>,
    /// The ICP's figures (`None` when the ICP was not run).
    pub icp: Option<IcpQa>,
    /// What fixed each axis (`None` when the registration did not report it).
    pub observability: Option<Observability>,
    /// The scan's and the reference's camera → ground transforms (their ground-plane fits),
    /// row-major homogeneous, when the engine has them.
    pub grounds: Option<[[[f64; 4]; 4]; 2]>,
    /// What the texture registration said, when it ran.
    pub texture: Option<TextureReport>,
}

/// The difference/volume pipeline as the season uses it. The production implementation
/// wraps `crate::pipeline`; tests use analytic scenes.
pub trait ChangeEngine: Sync {
    /// A frame prepared once (cloud, ground plane, colour indices, soil mask).
    type Prepared: Send + Sync;
    /// Prepare a frame (sections 3.1–3.1.1), leaving out the pixels `not_field` marks (the
    /// static robot parts its drive shows, [`crate::pipeline::mask::drive_stamps`]).
    ///
    /// # Errors
    /// When the frame cannot be prepared (no ground plane, no points).
    fn prepare(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
    ) -> crate::Result<Self::Prepared>;
    /// [`Self::prepare`]; a frame whose own ground fit fails is levelled as `like` was (the
    /// same mount's camera → ground transform), with the fit's error beside it.
    ///
    /// # Errors
    /// When the frame cannot be prepared even so (no points).
    fn prepare_or_like(
        &self,
        frame: &Frame,
        not_field: Option<&PixelMask>,
        like: &Self::Prepared,
    ) -> crate::Result<(Self::Prepared, Option<crate::Error>)>;
    /// `prepared` levelled as `like` was instead of on its own ground (for a frame whose own
    /// plane put its soil off the reference's).
    fn relevel_like(&self, prepared: &Self::Prepared, like: &Self::Prepared) -> Self::Prepared;
    /// The change cloud of `scan` against `reference`, starting from `init`
    /// (reference_from_scan); with `refine`, ICP on soil points only refines it.
    ///
    /// # Errors
    /// When the pipeline cannot produce a change cloud.
    fn change(
        &self,
        scan: &Self::Prepared,
        reference: &Self::Prepared,
        init: &Isometry3<f64>,
        refine: bool,
    ) -> crate::Result<ChangeColumns>;
    /// The change cloud of `scan` against `reference` registered from `init` under `prior`
    /// (what GNSS, heading and the ground planes say per axis). The default ignores the
    /// prior: ICP alone, as [`ChangeEngine::change`] with `refine`.
    ///
    /// # Errors
    /// When the pipeline cannot produce a change cloud.
    fn register(
        &self,
        scan: &Self::Prepared,
        reference: &Self::Prepared,
        init: &Isometry3<f64>,
        prior: &PosePrior,
    ) -> crate::Result<ChangeColumns> {
        let _ = prior;
        self.change(scan, reference, init, true)
    }
    /// Make now what every scan compared with `reference` shares of it (an index built on
    /// first use), so that no scan waits for another to build it. The default has none.
    fn ready_reference(&self, reference: &Self::Prepared) {
        let _ = reference;
    }
    /// [`ChangeEngine::register`]'s registration, its change cloud left for
    /// [`ChangeEngine::change_at`]: the season defers the change cloud of a week GNSS placed
    /// until it knows whether the reference's fix is corrected. The default registers and
    /// subtracts in one step.
    ///
    /// # Errors
    /// As [`ChangeEngine::register`].
    fn locate(
        &self,
        scan: &Self::Prepared,
        reference: &Self::Prepared,
        init: &Isometry3<f64>,
        prior: &PosePrior,
    ) -> crate::Result<Located> {
        self.register(scan, reference, init, prior)
            .map(Located::complete)
    }
    /// The change cloud at a pose [`ChangeEngine::locate`] found for the same frames: what
    /// [`ChangeEngine::register`] returns.
    ///
    /// # Errors
    /// When the pipeline cannot produce a change cloud.
    fn change_at(
        &self,
        scan: &Self::Prepared,
        reference: &Self::Prepared,
        located: Located,
    ) -> crate::Result<ChangeColumns> {
        let _ = (scan, reference);
        Ok(located.found)
    }
}

/// A registration whose change cloud may not be computed yet ([`ChangeEngine::locate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    /// What the registration found (transform, ICP figures, observability, grounds,
    /// texture). Its change arrays (`xy`, `dz`, `plant`, `soil`) are empty until
    /// [`ChangeEngine::change_at`], unless the engine made them with the registration.
    pub found: ChangeColumns,
    /// The engine's own record of the pose, to compute the change cloud at.
    pub pose: Option<crate::pipeline::IcpReport>,
}

impl Located {
    /// A registration made with its change cloud.
    pub fn complete(columns: ChangeColumns) -> Located {
        Located {
            found: columns,
            pose: None,
        }
    }
}

/// An area sampled destructively: masked from the given date on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampledArea {
    /// Masked from this stamp on (ns since the Unix epoch; the sampling date's midnight).
    pub from_stamp_ns: i64,
    /// The footprint, ENU metres.
    pub polygon_en: Vec<[f64; 2]>,
}

/// A frame to estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameJob {
    /// The archive's frame id.
    pub frame_id: i64,
    /// Its stamp, ns.
    pub stamp_ns: i64,
    /// The archived bag it is in.
    pub bag_path: PathBuf,
    /// Valid depth fraction known from ingest, to reject without loading.
    pub valid_depth_fraction: Option<f64>,
}

/// One plot's work: its polygon, reference and weekly frames.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotWork {
    /// The plot.
    pub plot_id: String,
    /// Its polygon, ENU metres.
    pub polygon_en: Vec<[f64; 2]>,
    /// Its current bare-soil reference frame.
    pub reference: Option<FrameJob>,
    /// Weekly frames to estimate.
    pub frames: Vec<FrameJob>,
    /// Sampled footprints.
    pub sampled: Vec<SampledArea>,
    /// The plot's row direction in ENU, radians CCW from east modulo π, and the spread of
    /// the good track headings about it (σ, radians); `None` when too few good headings.
    pub row_axis: Option<RowAxis>,
    /// The reference fix's correction from the plot's weeks, for the weeks GNSS placed
    /// ([`reference_fix`]; `None`: the raw fixes).
    pub reference_fix: Option<ReferenceFix>,
}

/// An accepted frame estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEstimate {
    /// Plant volume summed over the linked columns in the plot (Σ δ²·Δz), litres.
    pub volume_l: f64,
    /// Linked columns in the plot × δ², m² (what `volume_l` was summed over).
    pub linked_area_m2: f64,
    /// Volume scaled to the plot's net area, litres (what the calibration converted).
    pub plot_volume_l: f64,
    /// Observed (linked, in-plot) area, m².
    pub observed_area_m2: f64,
    /// Share of the linked in-plot columns standing more than
    /// [`EstimateParams::cover_height_m`] above the soil: the canopy's cover of the plot,
    /// 0..1. Gaps opening in a closed canopy lower it (defoliation); the flags compare it
    /// with the field's (`None` when read from a row written before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_cover: Option<f64>,
    /// Net plot area at this date, m².
    pub net_area_m2: f64,
    /// Dry matter of the net plot, g, with its 95 % interval.
    pub dm_g: f64,
    /// Lower end, g.
    pub dm_low_g: f64,
    /// Upper end, g.
    pub dm_high_g: f64,
    /// Whether the calibration extrapolated.
    pub extrapolated: bool,
    /// Alignment QA.
    pub alignment: AlignmentQa,
    /// Why the estimate is weak, when it is: it entered the series, with a wider interval
    /// and its QA saying so (`None`: a full-quality estimate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weak: Option<String>,
    /// The Δz raster the volume was summed from, in the field frame (stored in its own
    /// table, not in the outcome JSON; `None` when read back from JSON or not griddable).
    #[serde(skip)]
    pub change_map: Option<DzRaster>,
}

impl FrameEstimate {
    /// g/m² of net area.
    pub fn dm_g_m2(&self) -> f64 {
        self.dm_g / self.net_area_m2
    }
}

/// What became of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
// One outcome per frame, stored and serialised, never in a hot loop: boxing the accepted
// estimate would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum FrameOutcome {
    /// Entered the series.
    Accepted(FrameEstimate),
    /// Did not, with the reason.
    Rejected(Rejection),
}

/// `v < min`, NaN counting as failing the gate.
fn below(v: f64, min: f64) -> bool {
    v.is_nan() || v < min
}

/// `v > max`, NaN counting as failing the gate.
fn above(v: f64, max: f64) -> bool {
    v.is_nan() || v > max
}

/// Estimate one prepared frame against its prepared reference.
#[allow(clippy::too_many_arguments)]
pub fn estimate_prepared<E: ChangeEngine, M: DryMatterModel>(
    engine: &E,
    model: &M,
    params: &EstimateParams,
    field: &LocalFrame,
    plot: &PlotWork,
    scan_frame: &Frame,
    scan: &E::Prepared,
    reference_frame: &Frame,
    reference: &E::Prepared,
) -> FrameOutcome {
    let pair = registration::FramePair {
        scan_frame,
        scan,
        reference_frame,
        reference,
    };
    let cx = Steps {
        engine,
        model,
        params,
        field,
    };
    undeferred(step(&cx, plot, &pair, false))
}

/// The outcome of a step run without deferral, which always has one (`None` cannot come
/// back; it is a rejection rather than a panic).
fn undeferred(outcome: Option<FrameOutcome>) -> FrameOutcome {
    outcome.unwrap_or_else(|| {
        FrameOutcome::Rejected(Rejection::Pipeline {
            message: "registration deferred where no deferral was asked for".into(),
        })
    })
}

/// What the estimate's steps run with.
struct Steps<'a, E, M> {
    engine: &'a E,
    model: &'a M,
    params: &'a EstimateParams,
    field: &'a LocalFrame,
}

/// [`estimate_prepared`]; with `defer`, `None` for a pair GNSS placed along or across the
/// row, before its change cloud is made.
fn step<E: ChangeEngine, M: DryMatterModel>(
    cx: &Steps<'_, E, M>,
    plot: &PlotWork,
    pair: &registration::FramePair<'_, E::Prepared>,
    defer: bool,
) -> Option<FrameOutcome> {
    match estimate_inner(cx, plot, pair, defer) {
        Ok(Some(e)) => Some(FrameOutcome::Accepted(e)),
        Ok(None) => None,
        Err(r) => Some(FrameOutcome::Rejected(r)),
    }
}

/// The named steps: register → level → restrict to the plot → plot volume → predict
/// (`None`: deferred by the registration, see [`step`]).
fn estimate_inner<E: ChangeEngine, M: DryMatterModel>(
    cx: &Steps<'_, E, M>,
    plot: &PlotWork,
    pair: &registration::FramePair<'_, E::Prepared>,
    defer: bool,
) -> Result<Option<FrameEstimate>, Rejection> {
    let Steps {
        engine,
        model,
        params,
        field,
    } = *cx;
    let Some(registration::Registered {
        columns,
        mut alignment,
        reference_pose,
    }) = registration::register(
        engine,
        params,
        field,
        plot.row_axis.as_ref(),
        plot.reference_fix.as_ref(),
        pair,
        defer,
    )?
    else {
        return Ok(None);
    };
    let soil = level::level(&columns, params, &mut alignment)?;
    let region = plot::PlotRegion::in_reference(plot, &reference_pose, pair.scan_frame.stamp_ns);
    // The rows in the reference's ground frame (x right, y along its travel): the plot's
    // row axis, else that travel; their spacing the field's.
    let rows = params.row_strata.then(|| {
        let d = plot
            .row_axis
            .map_or(0.0, |a| a.axis_rad - reference_pose.yaw_rad);
        strata::Rows {
            direction: [-d.sin(), d.cos()],
            spacing_m: params
                .row_spacing_m
                .unwrap_or(crate::canopy::PlantSpacing::default().between_rows_m),
        }
    });
    let volume = plot::plot_volume(&region, &columns, soil.correction(), params, rows)?;
    let p = predict::predict(model, &volume, params)?;
    let change_map = DzRaster::of_plot(
        &plot.polygon_en,
        &reference_pose,
        &columns.xy,
        &columns.dz,
        soil.correction(),
    );
    Ok(Some(FrameEstimate {
        change_map,
        volume_l: volume.volume_l,
        linked_area_m2: volume.linked_area_m2,
        plot_volume_l: volume.plot_volume_l,
        observed_area_m2: volume.observed_area_m2,
        canopy_cover: Some(volume.canopy_cover),
        net_area_m2: volume.net_area_m2,
        dm_g: p.dm_g,
        dm_low_g: p.low_g,
        dm_high_g: p.high_g,
        extrapolated: p.extrapolated,
        alignment,
        weak: None,
    }))
}

/// The pixels of a bag's frames that are not the field (static robot parts), by bag.
pub trait NotField: Sync {
    /// The mask of `bag`'s frames; `None` when nothing is to be left out.
    fn get(&self, bag: &Path) -> Option<&PixelMask>;
}

/// Masks given up front (a bag without an entry has none).
impl NotField for BTreeMap<PathBuf, PixelMask> {
    fn get(&self, bag: &Path) -> Option<&PixelMask> {
        BTreeMap::get(self, bag)
    }
}

/// Everything [`estimate_plots`] needs besides the work list.
pub struct EstimateContext<'a, E, M> {
    /// The pipeline.
    pub engine: &'a E,
    /// The calibration.
    pub model: &'a M,
    /// The gates.
    pub params: &'a EstimateParams,
    /// The field's local frame (plot polygons are in it).
    pub field: &'a LocalFrame,
    /// Loads a frame from its bag.
    pub load: &'a (dyn Fn(&FrameJob) -> crate::Result<Frame> + Sync),
    /// Per bag, the pixels that are not the field: the static robot parts its drive shows
    /// ([`crate::pipeline::mask::drive_stamps`]).
    pub not_field: &'a dyn NotField,
    /// Called once per finished frame (progress bars).
    pub tick: &'a (dyn Fn() + Sync),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopy::register;
    use crate::frame::{
        ColorImage, DepthEncoding, DepthImage, GeoPosition, Heading, HeadingQuality, Intrinsics,
    };
    use crate::geo::GroundPose;
    use crate::pipeline::observe::Source;
    use std::collections::HashMap;
    use std::sync::Mutex;

    /// An analytic field seen by an ideal stereo camera: flat soil, and a plant "box" of
    /// known height over a known ENU rectangle. The engine knows every frame's *true* pose;
    /// the frame's GNSS may be wrong, and the ICP (when `icp_ok`) recovers the truth.
    struct Scene {
        truth: HashMap<i64, GroundPose>,
        /// Plant rectangle in ENU [e0, n0, e1, n1] and its height, m (per stamp: growth).
        plants: HashMap<i64, ([f64; 4], f64)>,
        icp: Option<IcpQa>,
        icp_errors: bool,
        /// Added to every Δz: a scan ground plane fitted too low (positive) or high.
        soil_bias_m: f64,
        /// A tilt (about x, radians) the ICP adds to the true transform.
        icp_tilt_rad: f64,
        calls: Mutex<usize>,
        /// What the mock's registration reports as observed (`None`: nothing).
        observability: Option<Observability>,
        /// Stamps whose own preparation fails as a ground fit does.
        no_ground: Vec<i64>,
        /// Frames whose own plane puts their soil this far off the reference's (levelled as
        /// the reference, [`LIKE`] set in the prepared stamp, they are right).
        off_ground: HashMap<i64, f64>,
        /// Stamps whose registration GNSS placed in x and y (their observability says so).
        gnss_placed: Vec<i64>,
        /// Change clouds made.
        clouds: Mutex<usize>,
    }

    /// The bit [`ChangeEngine::relevel_like`] sets in the mock's prepared stamp.
    const LIKE: i64 = 1 << 62;

    /// Half the view, m (a 3 m × 1.6 m footprint: the S21 at 1.7 m).
    const HALF_X: f64 = 1.5;
    const HALF_Y: f64 = 0.8;
    const CELL: f64 = 0.01;

    impl ChangeEngine for Scene {
        type Prepared = i64;
        fn prepare(&self, frame: &Frame, _not_field: Option<&PixelMask>) -> crate::Result<i64> {
            *self.calls.lock().unwrap() += 1;
            Ok(frame.stamp_ns)
        }
        fn prepare_or_like(
            &self,
            frame: &Frame,
            _not_field: Option<&PixelMask>,
            _like: &i64,
        ) -> crate::Result<(i64, Option<crate::Error>)> {
            let failed = self.no_ground.contains(&frame.stamp_ns).then(|| {
                crate::Error::Pipeline(
                    "ground: plane fits only 14 % of 80000 band soil points".into(),
                )
            });
            Ok((self.prepare(frame, None)?, failed))
        }
        fn relevel_like(&self, prepared: &i64, _like: &i64) -> i64 {
            prepared | LIKE
        }
        fn change(
            &self,
            scan: &i64,
            reference: &i64,
            init: &Isometry3<f64>,
            refine: bool,
        ) -> crate::Result<ChangeColumns> {
            let found = self.pose(scan, reference, init, refine)?;
            self.change_at(scan, reference, Located::complete(found))
        }
        fn locate(
            &self,
            scan: &i64,
            reference: &i64,
            init: &Isometry3<f64>,
            _prior: &PosePrior,
        ) -> crate::Result<Located> {
            self.pose(scan, reference, init, true)
                .map(Located::complete)
        }
        /// The change arrays at the located transform (what the mock's `locate` leaves
        /// empty).
        fn change_at(
            &self,
            scan: &i64,
            _reference: &i64,
            located: Located,
        ) -> crate::Result<ChangeColumns> {
            *self.clouds.lock().unwrap() += 1;
            let mut c = located.found;
            let (levelled_like, scan) = (scan & LIKE != 0, &(scan & !LIKE));
            let off = if levelled_like {
                0.0
            } else {
                self.off_ground.get(scan).copied().unwrap_or(0.0)
            };
            let ts = self.truth[scan];
            let scan_from_reference = c.reference_from_scan.inverse();
            let (rect, h) = self.plants.get(scan).copied().unwrap_or(([0.0; 4], 0.0));
            let (nx, ny) = ((HALF_X / CELL) as i32, (HALF_Y / CELL) as i32);
            for i in -nx..nx {
                for j in -ny..ny {
                    let q = [(i as f64 + 0.5) * CELL, (j as f64 + 0.5) * CELL];
                    // The scan point that lands here under the transform used...
                    let p = scan_from_reference * nalgebra::Point3::new(q[0], q[1], 0.0);
                    if p.x.abs() > HALF_X || p.y.abs() > HALF_Y {
                        continue; // outside the scan's view: no link
                    }
                    // ...and where it truly is.
                    let [e, n] = ts.to_en(p.x, p.y);
                    let inside = e >= rect[0] && e < rect[2] && n >= rect[1] && n < rect[3];
                    let dz = if inside { h } else { 0.0 } + self.soil_bias_m + off;
                    c.xy.push(q);
                    c.dz.push(dz);
                    c.plant.push(inside);
                    c.soil.push(!inside);
                }
            }
            Ok(c)
        }
    }

    impl Scene {
        /// The mock's registration: the truth when the ICP works, else `init`; the change
        /// arrays empty.
        fn pose(
            &self,
            scan: &i64,
            reference: &i64,
            init: &Isometry3<f64>,
            refine: bool,
        ) -> crate::Result<ChangeColumns> {
            if refine && self.icp_errors {
                return Err(crate::Error::Pipeline("3 soil points, 50 needed".into()));
            }
            let plain = scan & !LIKE;
            let (ts, tr) = (self.truth[&plain], self.truth[reference]);
            let used = if refine && self.icp.is_some() {
                register::reference_from_scan(&ts, &tr)
                    * nalgebra::UnitQuaternion::from_euler_angles(self.icp_tilt_rad, 0.0, 0.0)
            } else {
                *init
            };
            let observability = if !refine {
                None
            } else if self.gnss_placed.contains(&plain) {
                let mut o = self.observability.clone();
                if let Some(o) = &mut o {
                    for a in &mut o.axes[..2] {
                        a.sigma = 0.02;
                        a.source = Source::Gnss;
                    }
                }
                o
            } else {
                self.observability.clone()
            };
            Ok(ChangeColumns {
                observability,
                grounds: None,
                texture: None,
                cell_m: CELL,
                xy: vec![],
                dz: vec![],
                plant: vec![],
                soil: vec![],
                reference_from_scan: used,
                icp: if refine { self.icp } else { None },
            })
        }
    }

    /// 40 g per litre, plus 1 g per plant; ±10 % interval.
    struct Linear;
    impl DryMatterModel for Linear {
        fn version(&self) -> String {
            "test-1".into()
        }
        fn predict(&self, volume_l: f64, plants: f64) -> crate::Result<DmPrediction> {
            let dm = 40.0 * volume_l + plants;
            Ok(DmPrediction {
                dm_g: dm,
                low_g: 0.9 * dm,
                high_g: 1.1 * dm,
                extrapolated: false,
            })
        }
    }

    fn field() -> LocalFrame {
        LocalFrame::new(55.3264, 11.3916, 40.0)
    }

    /// A 4×4 frame at `pose` (its GNSS), all depth valid unless `valid` says otherwise.
    fn frame(
        stamp_ns: i64,
        pose: &GroundPose,
        quality: HeadingQuality,
        sigma: f64,
        valid: usize,
    ) -> Frame {
        let (lat, lon, _) = field().to_wgs84(pose.east_m, pose.north_m, 0.0);
        let mut metres = vec![1.7f32; 16];
        for m in metres.iter_mut().skip(valid) {
            *m = f32::NAN;
        }
        Frame {
            stamp_ns,
            color: ColorImage {
                width: 4,
                height: 4,
                rgb: vec![90; 48],
            },
            depth: DepthImage {
                width: 4,
                height: 4,
                metres,
            },
            intrinsics: Intrinsics::report_s21(),
            depth_encoding: DepthEncoding::Float32Metres,
            position: Some(GeoPosition {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: 40.0,
                horizontal_sigma_m: sigma,
            }),
            heading: Some(Heading {
                yaw_rad: pose.yaw_rad,
                sigma_rad: 0.01,
                quality,
            }),
        }
    }

    const REF: i64 = 1_000;
    const WEEK: i64 = 2_000;

    /// The plot: 1.4 m east–west × 2.0 m north–south centred at (100, 50); cameras over its
    /// centre heading east (so the plot is 1.4 m along the view's 1.6 m y, 2.0 m across its
    /// 3 m x).
    fn setup(icp: Option<IcpQa>, gnss_error_m: f64) -> (Scene, PlotWork, Frame, Frame) {
        let truth_ref = GroundPose {
            east_m: 100.0,
            north_m: 50.0,
            yaw_rad: 0.0,
        };
        let truth_scan = GroundPose {
            east_m: 100.2,
            north_m: 49.9,
            yaw_rad: 0.02,
        };
        let scene = Scene {
            truth: [(REF, truth_ref), (WEEK, truth_scan)].into(),
            // 0.5 m × 0.4 m of plants, 0.25 m tall → 50 L.
            plants: [(WEEK, ([99.5, 49.8, 100.0, 50.2], 0.25))].into(),
            icp,
            icp_errors: false,
            soil_bias_m: 0.0,
            icp_tilt_rad: 0.0,
            calls: Mutex::new(0),
            observability: None,
            no_ground: vec![],
            off_ground: HashMap::new(),
            gnss_placed: vec![],
            clouds: Mutex::new(0),
        };
        let plot = PlotWork {
            plot_id: "P1".into(),
            polygon_en: vec![[99.3, 49.0], [100.7, 49.0], [100.7, 51.0], [99.3, 51.0]],
            reference: None,
            frames: vec![],
            sampled: vec![],
            row_axis: None,
            reference_fix: None,
        };
        let gnss_scan = GroundPose {
            east_m: truth_scan.east_m + gnss_error_m,
            ..truth_scan
        };
        let f_ref = frame(REF, &truth_ref, HeadingQuality::Good, 0.02, 16);
        let f_scan = frame(WEEK, &gnss_scan, HeadingQuality::Good, 0.02, 16);
        (scene, plot, f_scan, f_ref)
    }

    fn good_icp() -> Option<IcpQa> {
        Some(IcpQa {
            fitness: 0.9,
            inlier_rmse_m: 0.004,
            points_used: 2000,
            converged: true,
        })
    }

    fn run(scene: &Scene, plot: &PlotWork, scan: &Frame, reference: &Frame) -> FrameOutcome {
        run_with(scene, plot, scan, reference, &EstimateParams::default())
    }

    fn run_with(
        scene: &Scene,
        plot: &PlotWork,
        scan: &Frame,
        reference: &Frame,
        params: &EstimateParams,
    ) -> FrameOutcome {
        estimate_prepared(
            scene,
            &Linear,
            params,
            &field(),
            plot,
            scan,
            &scan.stamp_ns,
            reference,
            &reference.stamp_ns,
        )
    }

    /// The earlier registration: ICP alone, gated, with the GNSS fallback.
    fn run_gated(scene: &Scene, plot: &PlotWork, scan: &Frame, reference: &Frame) -> FrameOutcome {
        // The scenes hold single boxes, not rows: the density is the plain mean over the
        // observed area, which the tests work out.
        let p = EstimateParams {
            registration: Registration::IcpGated,
            row_strata: false,
            ..EstimateParams::default()
        };
        run_with(scene, plot, scan, reference, &p)
    }

    /// `plot` with the reference and the frames `weeks` (in that order), each loaded from
    /// `frames` by its stamp, estimated on `scene` with the default parameters.
    fn estimate_weeks(
        scene: &Scene,
        plot: &mut PlotWork,
        frames: &HashMap<i64, Frame>,
        weeks: &[i64],
    ) -> Vec<Vec<FrameOutcome>> {
        let job = |stamp: i64| FrameJob {
            frame_id: stamp,
            stamp_ns: stamp,
            bag_path: "x.mcap".into(),
            valid_depth_fraction: Some(0.9),
        };
        plot.reference = Some(job(REF));
        plot.frames = weeks.iter().map(|&w| job(w)).collect();
        in_context(scene, frames, |cx, _| {
            estimate_plots(std::slice::from_ref(plot), cx)
        })
    }

    fn accepted(o: FrameOutcome) -> FrameEstimate {
        match o {
            FrameOutcome::Accepted(e) => e,
            FrameOutcome::Rejected(r) => panic!("rejected: {}", r.reason()),
        }
    }

    /// A weak estimate of the scene's 50 L box, levelled as its reference for `why`.
    fn weak_box(o: &FrameOutcome, why: &str) -> FrameEstimate {
        let weak = accepted(o.clone());
        assert!(
            (weak.volume_l - 50.0).abs() < 1.0,
            "volume {}",
            weak.volume_l
        );
        let said = weak.weak.as_deref().expect("a weak estimate");
        assert!(
            said.contains("reference's ground") && said.contains(why),
            "{said}"
        );
        weak
    }

    #[test]
    fn icp_aligned_volume_matches_the_scene() {
        // The GNSS is 0.15 m off; the ICP recovers the truth, so the volume is exact up to
        // the 1 cm grid's edge cells (±1 cell on a 0.5 × 0.4 m box: ~4.5 %, here well under).
        let (scene, plot, mut scan, reference) = setup(good_icp(), 0.15);
        // A fix claiming σ = 20 mm cannot be 0.15 m off: the ICP is distrusted.
        let e = accepted(run_gated(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "gnss");
        assert!(
            e.alignment
                .note
                .contains("moved the GNSS guess 0.15 m (max 0.14 for GNSS σ 28 mm)"),
            "{}",
            e.alignment.note
        );
        // One claiming 50 mm can.
        if let Some(p) = scan.position.as_mut() {
            p.horizontal_sigma_m = 0.05;
        }
        let e = accepted(run_gated(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "icp");
        assert!((e.volume_l - 50.0).abs() < 1.0, "volume {}", e.volume_l);
        assert!((e.alignment.correction_m - 0.15).abs() < 1e-6);
        // The plot (2.8 m²) lies inside the reference's view, but its westmost 0.1 m is
        // outside the scan's (which sits 0.2 m further east): observed ≈ 2.6 m².
        assert!((e.net_area_m2 - 2.8).abs() < 1e-9);
        assert!(
            (e.observed_area_m2 - 2.6).abs() < 0.05,
            "{}",
            e.observed_area_m2
        );
        // On the gap-free 1 cm grid the linked area is the geometric area (less the partial
        // 5 cm cells along the scan's slanted view edge).
        assert!((e.linked_area_m2 - e.observed_area_m2).abs() < 0.06);
        // The canopy covers the box's 0.2 m² of the linked area, to its edge cells (a 1 cm
        // ring around the 1.8 m perimeter is 0.018 m², 0.007 of cover).
        let cover = e.canopy_cover.unwrap();
        assert!((cover - 0.2 / e.linked_area_m2).abs() < 0.007, "{cover}");
        let plot_l = e.volume_l / e.observed_area_m2 * 2.8;
        assert!((e.plot_volume_l - plot_l).abs() < 1e-9);
        let want = 40.0 * plot_l + 2.8 / (0.75 * 0.33);
        assert!((e.dm_g - want).abs() < 1e-6);
        assert!((e.dm_low_g - 0.9 * want).abs() < 1e-6);
        assert!((e.dm_g_m2() - want / 2.8).abs() < 1e-9);
    }

    /// An observability whose axes in `free` nothing fixed (the rest: geometry).
    fn observed(free: &[&str]) -> Observability {
        use crate::pipeline::observe::{AXES, AxisObservation};
        let axes = std::array::from_fn(|k| AxisObservation {
            sigma_prior: 0.02,
            sigma_geometry: if free.contains(&AXES[k]) {
                f64::INFINITY
            } else {
                0.002
            },
            sigma: if free.contains(&AXES[k]) { 0.5 } else { 0.002 },
            source: if free.contains(&AXES[k]) {
                Source::None
            } else {
                Source::Geometry
            },
            moved_sigmas: 0.0,
        });
        Observability {
            axes,
            residual_m: 0.003,
            effective_points: 100.0,
            unconstrained: free.iter().map(|s| s.to_string()).collect(),
            ground_sigma_m: None,
            overruled: vec![],
        }
    }

    #[test]
    fn fused_registration_accepts_what_the_gates_distrusted_and_says_what_fixed_it() {
        // The GNSS claims σ 20 mm but the ICP moves it 0.15 m: the gated method falls back
        // to the GNSS; the fused one takes the registration, which fixed every axis.
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.15);
        scene.observability = Some(observed(&[]));
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "icp");
        assert!((e.volume_l - 50.0).abs() < 1.0, "volume {}", e.volume_l);
        assert!(
            e.alignment.note.contains("x: geometry 2 mm"),
            "{}",
            e.alignment.note
        );
        assert_eq!(e.alignment.heading_from, HeadingSource::Track);
        let t = e.alignment.transform.expect("the transform is kept");
        assert!(
            (t[0][3] - 0.1).abs() < 1e-9 && (t[1][3] - 0.2).abs() < 1e-9,
            "{t:?}"
        );
    }

    #[test]
    fn fused_registration_rejects_only_what_no_source_fixed_and_names_it() {
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.0);
        scene.observability = Some(observed(&["y", "yaw"]));
        match run(&scene, &plot, &scan, &reference) {
            FrameOutcome::Rejected(r @ Rejection::AlignmentFailed { .. }) => {
                let why = r.reason();
                assert!(why.contains("no source fixed y, yaw"), "{why}");
                assert!(why.contains("y: none"), "{why}");
            }
            o => panic!("{o:?}"),
        }
        // No soil for the ICP at all (closed canopy): GNSS and heading alone, when good.
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.0);
        scene.icp_errors = true;
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "gnss");
        assert!(
            e.alignment.note.contains("could not run"),
            "{}",
            e.alignment.note
        );
        assert!((e.volume_l - 50.0).abs() < 1.0);
    }

    /// Geometry fixed every axis but x and y, which the GNSS prior placed (a closed canopy).
    fn placed_by_gnss() -> Observability {
        let mut o = observed(&[]);
        for a in &mut o.axes[..2] {
            a.sigma = 0.02;
            a.source = Source::Gnss;
        }
        o
    }

    #[test]
    fn a_week_fixed_by_geometry_measures_the_fixes_difference() {
        // The scan's fix is 0.15 m east of the truth; geometry found the truth.
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.15);
        scene.observability = Some(observed(&[]));
        let e = accepted(run(&scene, &plot, &scan, &reference));
        let r = e
            .alignment
            .gnss_residual
            .expect("x and y fixed by geometry");
        // e_ref − e_scan in the reference's ground frame (heading east: y east, x south),
        // the prior's 1 % pull (σ 2 mm of 20 mm) taken out.
        assert!((r.offset_m[1] + 0.15).abs() < 0.005, "{r:?}");
        assert!(r.offset_m[0].abs() < 0.005, "{r:?}");
        assert!(r.fix_sigma_m > 0.0 && r.sigma_m[0] < 0.003, "{r:?}");
        assert!(e.alignment.reference_fix.is_none());
        // Placed by GNSS, a week measures nothing.
        scene.observability = Some(placed_by_gnss());
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert!(e.alignment.gnss_residual.is_none());
        assert!(reference_fix::WeekAlignment::of(&e.alignment).placed_by_gnss());
    }

    #[test]
    fn a_week_placed_by_gnss_takes_the_reference_fix_the_weeks_corrected() {
        // The reference's fix is 50 mm east of its truth; the scan's is right; no ICP, so
        // the registration is the GNSS placement.
        let (mut scene, mut plot, scan, _) = setup(None, 0.0);
        scene.observability = Some(placed_by_gnss());
        let truth_ref = scene.truth[&REF];
        let off = GroundPose {
            east_m: truth_ref.east_m + 0.05,
            ..truth_ref
        };
        let reference = frame(REF, &off, HeadingQuality::Good, 0.02, 16);
        let want = register::reference_from_scan(&scene.truth[&WEEK], &truth_ref);
        let y = |o: FrameOutcome| accepted(o).alignment.transform.unwrap()[1][3];
        let raw = y(run(&scene, &plot, &scan, &reference));
        assert!((raw - want.translation.y + 0.05).abs() < 1e-6, "{raw}");
        // The weeks measured e_ref = +50 mm along the reference's y (east).
        plot.reference_fix = Some(ReferenceFix {
            offset_m: [0.0, 0.05],
            sigma_m: 0.007,
            drives: 4,
        });
        let e = accepted(run(&scene, &plot, &scan, &reference));
        let t = e.alignment.transform.unwrap();
        assert!((t[1][3] - want.translation.y).abs() < 1e-6, "{t:?}");
        assert!((t[0][3] - want.translation.x).abs() < 1e-6, "{t:?}");
        assert!(
            e.alignment
                .note
                .contains("reference's fix moved by (+0, +50) mm"),
            "{}",
            e.alignment.note
        );
        assert_eq!(e.alignment.reference_fix, plot.reference_fix);
        assert!(e.alignment.gnss_residual.is_none());
    }

    #[test]
    fn a_poor_heading_takes_the_rows_on_the_branch_the_track_points_to() {
        let rows = RowAxis::from_headings(&[0.02, 0.02 + std::f64::consts::PI, 0.019, 0.021], 0.1)
            .expect("an axis");
        assert!((rows.branch_near(0.3) - 0.02).abs() < 1e-3);
        assert!(
            (rows.branch_near(2.0) - (0.02 + std::f64::consts::PI - std::f64::consts::TAU)).abs()
                < 1e-3
                || (rows.branch_near(2.0) - (0.02 + std::f64::consts::PI)).abs() < 1e-3
        );
        assert!(
            RowAxis::from_headings(&[0.0, 1.0, 2.0], 0.1).is_none(),
            "no common axis"
        );
        // The scan's heading comes from a turn: 80° off. With the plot's rows it is right.
        let (mut scene, mut plot, mut scan, reference) = setup(good_icp(), 0.0);
        scene.observability = Some(observed(&[]));
        if let Some(h) = scan.heading.as_mut() {
            h.yaw_rad += 80f64.to_radians();
            h.quality = HeadingQuality::Poor;
        }
        plot.row_axis = Some(RowAxis {
            axis_rad: 0.02,
            sigma_rad: 0.01,
            headings: 10,
        });
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.heading_from, HeadingSource::Rows);
        assert!((e.volume_l - 50.0).abs() < 1.0, "volume {}", e.volume_l);
    }

    #[test]
    fn plants_outside_the_plot_do_not_count() {
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.0);
        // Move the plants north of the plot's north edge (still in both views).
        scene.plants.insert(WEEK, ([99.5, 51.1, 100.0, 51.4], 0.25));
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert_eq!(e.volume_l, 0.0);
    }

    #[test]
    fn sampled_footprint_is_masked_from_its_date_and_reduces_the_area() {
        let (scene, mut plot, scan, reference) = setup(good_icp(), 0.0);
        // Sampled: the west half of the plant box (0.25 m × 0.4 m), before this frame.
        plot.sampled.push(SampledArea {
            from_stamp_ns: WEEK - 1,
            polygon_en: vec![[99.5, 49.8], [99.75, 49.8], [99.75, 50.2], [99.5, 50.2]],
        });
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert!((e.volume_l - 25.0).abs() < 0.7, "{}", e.volume_l);
        assert!((e.net_area_m2 - (2.8 - 0.1)).abs() < 1e-9);
        // Sampled after the frame: no effect.
        plot.sampled[0].from_stamp_ns = WEEK + 1;
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert!((e.volume_l - 50.0).abs() < 1.0);
        assert!((e.net_area_m2 - 2.8).abs() < 1e-9);
    }

    #[test]
    fn poor_icp_falls_back_to_good_gnss_and_says_so() {
        let poor = Some(IcpQa {
            fitness: 0.2,
            inlier_rmse_m: 0.004,
            points_used: 40,
            converged: true,
        });
        let (scene, plot, scan, reference) = setup(poor, 0.0);
        let e = accepted(run_gated(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "gnss");
        assert!(
            e.alignment.note.contains("40 soil points"),
            "{}",
            e.alignment.note
        );
        assert!(
            e.alignment.note.contains("fitness 0.20"),
            "{}",
            e.alignment.note
        );
        assert_eq!(e.alignment.icp.unwrap().points_used, 40);
        // The GNSS is exact here, so the fallback's volume is right too.
        assert!((e.volume_l - 50.0).abs() < 1.0);
    }

    #[test]
    fn failed_icp_with_poor_gnss_is_rejected_with_both_reasons() {
        let (mut scene, plot, mut scan, reference) = setup(good_icp(), 0.0);
        scene.icp_errors = true;
        if let Some(h) = scan.heading.as_mut() {
            h.quality = HeadingQuality::Poor;
        }
        match run_gated(&scene, &plot, &scan, &reference) {
            FrameOutcome::Rejected(r @ Rejection::AlignmentFailed { .. }) => {
                let why = r.reason();
                assert!(why.contains("3 soil points"), "{why}");
                assert!(why.contains("GNSS is not good enough"), "{why}");
            }
            o => panic!("{o:?}"),
        }
        // An ICP that slid 0.6 m along a row is distrusted too.
        let (scene, plot, scan, reference) = setup(good_icp(), 0.6);
        let e = accepted(run_gated(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "gnss");
        assert!(
            e.alignment.note.contains("moved the GNSS guess 0.60 m"),
            "{}",
            e.alignment.note
        );
    }

    #[test]
    fn an_icp_that_tilts_or_turns_the_levelled_scan_is_distrusted() {
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.0);
        scene.icp_tilt_rad = 0.4;
        let e = accepted(run_gated(&scene, &plot, &scan, &reference));
        assert_eq!(e.alignment.method, "gnss");
        assert!(
            e.alignment
                .note
                .contains("tilted the levelled scan 22.9° (max 10.0)"),
            "{}",
            e.alignment.note
        );
        assert!((e.volume_l - 50.0).abs() < 1.0, "volume {}", e.volume_l);
        // A few degrees (ridges seen from two places) are the ICP's to correct.
        scene.icp_tilt_rad = 0.05;
        assert_eq!(
            accepted(run_gated(&scene, &plot, &scan, &reference))
                .alignment
                .method,
            "icp"
        );
    }

    #[test]
    fn a_biased_ground_plane_is_measured_on_the_soil_and_removed() {
        let (mut scene, plot, scan, reference) = setup(good_icp(), 0.0);
        scene.soil_bias_m = 0.04;
        let e = accepted(run(&scene, &plot, &scan, &reference));
        assert!((e.alignment.soil_offset_m - 0.04).abs() < 1e-12);
        assert!(e.alignment.soil_columns > 20_000);
        assert!((e.volume_l - 50.0).abs() < 1.0, "{}", e.volume_l);
        // At the edge of the plausible range: rejected with the figure.
        scene.soil_bias_m = 0.098;
        match run(&scene, &plot, &scan, &reference) {
            FrameOutcome::Rejected(r) => {
                assert!(
                    r.reason().contains("soil of scan and reference"),
                    "{}",
                    r.reason()
                )
            }
            o => panic!("{o:?}"),
        }
        // Too little soil to measure: nothing subtracted, and the note says so.
        scene.soil_bias_m = 0.0;
        let params = EstimateParams {
            min_soil_columns: 10_000_000,
            ..EstimateParams::default()
        };
        let e = accepted(run_with(&scene, &plot, &scan, &reference, &params));
        assert!(e.alignment.soil_offset_m.is_nan());
        assert!(
            e.alignment.note.contains("too little soil"),
            "{}",
            e.alignment.note
        );
    }

    #[test]
    fn gates_reject_with_reasons() {
        let (scene, plot, mut scan, reference) = setup(good_icp(), 0.0);
        scan.position = None;
        match run(&scene, &plot, &scan, &reference) {
            FrameOutcome::Rejected(r) => assert!(r.reason().contains("GNSS position")),
            o => panic!("{o:?}"),
        }
        let (scene, mut plot, scan, reference) = setup(good_icp(), 0.0);
        // Plot moved 3 m north: out of view.
        for v in plot.polygon_en.iter_mut() {
            v[1] += 3.0;
        }
        match run(&scene, &plot, &scan, &reference) {
            FrameOutcome::Rejected(Rejection::PlotNotInView { coverage, .. }) => {
                assert_eq!(coverage, 0.0)
            }
            o => panic!("{o:?}"),
        }
    }

    #[test]
    fn a_frame_whose_own_plane_puts_its_soil_off_is_levelled_as_its_reference_and_weak() {
        // The week's own plane puts its soil 98 mm off the reference's (brown leaves in the
        // soil band): rejected on its own levelling, measured on the reference's.
        let (scene, mut plot, scan, reference) = setup(good_icp(), 0.05);
        let scene = Scene {
            off_ground: [(WEEK, 0.098)].into(),
            ..scene
        };
        let frames: HashMap<i64, Frame> = [(REF, reference), (WEEK, scan)].into();
        let out = estimate_weeks(&scene, &mut plot, &frames, &[WEEK]);
        weak_box(&out[0][0], "fitted to something else");
        // Off on the reference's levelling too: rejected, naming both.
        let (biased, _, _, _) = setup(good_icp(), 0.05);
        let biased = Scene {
            soil_bias_m: 0.098,
            ..biased
        };
        let out = estimate_weeks(&biased, &mut plot, &frames, &[WEEK]);
        let FrameOutcome::Rejected(r) = &out[0][0] else {
            panic!("{:?}", out[0][0])
        };
        assert!(r.reason().contains("instead"), "{}", r.reason());
    }

    #[test]
    fn a_frame_whose_ground_fit_fails_is_levelled_as_its_reference_and_marked_weak() {
        let (scene, mut plot, scan, reference) = setup(good_icp(), 0.05);
        let mut strong = scan.clone();
        strong.stamp_ns = WEEK + 1;
        let scene = Scene {
            no_ground: vec![WEEK],
            truth: [(REF, scene.truth[&REF]), (WEEK, scene.truth[&WEEK])]
                .into_iter()
                .chain([(WEEK + 1, scene.truth[&WEEK])])
                .collect(),
            plants: [(WEEK, scene.plants[&WEEK]), (WEEK + 1, scene.plants[&WEEK])].into(),
            ..scene
        };
        let frames: HashMap<i64, Frame> =
            [(REF, reference), (WEEK, scan), (WEEK + 1, strong)].into();
        let out = estimate_weeks(&scene, &mut plot, &frames, &[WEEK, WEEK + 1]);
        // The frame without a ground of its own is measured all the same (the mock's
        // levelling is exact, so its volume is the box's 50 L) and says why it is weak.
        let weak = weak_box(&out[0][0], "plane fits only 14 %");
        // A frame that fitted its own ground is full quality.
        assert_eq!(accepted(out[0][1].clone()).weak, None);
        // The weak mark survives the outcome's JSON (the archive stores it there).
        let json = serde_json::to_string(&out[0][0]).unwrap();
        let back: FrameOutcome = serde_json::from_str(&json).unwrap();
        assert_eq!(accepted(back).weak.as_deref(), weak.weak.as_deref());
    }

    /// Six weekly copies of `scan` (stamps `WEEK + k`, plants growing 5 cm a week, week 3
    /// below the valid-depth gate) as `plot`'s frames, and `reference` as its reference; the
    /// frames by stamp, for a loader.
    fn six_weeks(
        scene: &mut Scene,
        plot: &mut PlotWork,
        scan: &Frame,
        reference: &Frame,
    ) -> HashMap<i64, Frame> {
        let mut frames: HashMap<i64, Frame> = [(REF, reference.clone())].into();
        for k in 0..6 {
            let stamp = WEEK + k;
            let mut f = scan.clone();
            f.stamp_ns = stamp;
            frames.insert(stamp, f);
            scene.truth.insert(stamp, scene.truth[&WEEK]);
            scene
                .plants
                .insert(stamp, ([99.5, 49.8, 100.0, 50.2], 0.05 * (k + 1) as f64));
            plot.frames.push(FrameJob {
                frame_id: stamp,
                stamp_ns: stamp,
                bag_path: "x.mcap".into(),
                valid_depth_fraction: Some(if k == 3 { 0.1 } else { 0.9 }),
            });
        }
        plot.reference = Some(FrameJob {
            frame_id: REF,
            stamp_ns: REF,
            bag_path: "r.mcap".into(),
            valid_depth_fraction: Some(1.0),
        });
        frames
    }

    #[test]
    fn estimate_plots_prepares_each_reference_once_and_is_thread_count_independent() {
        let (mut scene, mut plot, scan, reference) = setup(good_icp(), 0.05);
        let frames = six_weeks(&mut scene, &mut plot, &scan, &reference);
        let no_ref = PlotWork {
            plot_id: "P2".into(),
            reference: None,
            ..plot.clone()
        };
        let work = [plot, no_ref];
        let one = in_context(&scene, &frames, |cx, ticks| {
            let run_on = |threads| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| estimate_plots(&work, cx))
            };
            let one = run_on(1);
            // 1 reference + 5 frames prepared (the low-depth one is rejected before loading).
            assert_eq!(*scene.calls.lock().unwrap(), 6);
            assert_eq!(one, run_on(2));
            assert_eq!(*ticks.lock().unwrap(), 24);
            one
        });
        let volumes: Vec<f64> = one[0]
            .iter()
            .map(|o| match o {
                FrameOutcome::Accepted(e) => e.volume_l,
                FrameOutcome::Rejected(_) => f64::NAN,
            })
            .collect();
        for (k, v) in volumes.iter().enumerate() {
            if k == 3 {
                assert!(v.is_nan());
            } else {
                assert!((v - 10.0 * (k + 1) as f64).abs() < 0.3, "frame {k}: {v}");
            }
        }
        assert!(matches!(
            one[0][3],
            FrameOutcome::Rejected(Rejection::LowValidDepth { .. })
        ));
        assert!(
            one[1]
                .iter()
                .all(|o| *o == FrameOutcome::Rejected(Rejection::NoReference))
        );
    }

    /// The season's two passes: the weeks GNSS placed are held without a change cloud
    /// while the others are estimated; given a correction they are estimated with it.
    /// Every frame's outcome is what one pass with the raw fixes gives, the held ones'
    /// what one pass with the correction gives, each change cloud is made once, and one
    /// or two threads give the same.
    #[test]
    fn two_passes_hold_the_gnss_placed_weeks_and_make_each_change_cloud_once() {
        // No ICP: the registration is the GNSS placement, which the correction moves.
        let (mut scene, mut plot, scan, reference) = setup(None, 0.03);
        scene.observability = Some(observed(&[]));
        let frames = six_weeks(&mut scene, &mut plot, &scan, &reference);
        // Weeks 1 and 4 GNSS placed; week 3 is rejected before it is loaded.
        scene.gnss_placed = vec![WEEK + 1, WEEK + 4];
        in_context(&scene, &frames, |cx, ticks| {
            let fix = ReferenceFix {
                offset_m: [0.004, -0.012],
                sigma_m: 0.009,
                drives: 3,
            };
            let passes = |threads| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| {
                        let first = FirstPass::of(&plot, cx);
                        let held: Vec<bool> = first.seen().iter().map(Option::is_none).collect();
                        let fixing = Fixing {
                            fix: Some(fix),
                            again: vec![plot.frames[1].clone()],
                        };
                        (held, first.finish(fixing, cx))
                    })
            };
            let clouds = |scene: &Scene| std::mem::take(&mut *scene.clouds.lock().unwrap());
            let (seen, two) = passes(1);
            // 5 weeks loaded: 5 change clouds, and one more for the week estimated again.
            assert_eq!(clouds(&scene), 6);
            assert_eq!(*ticks.lock().unwrap(), 7);
            assert_eq!(two.held, [false, true, false, false, true, false]);
            for (k, h) in seen.iter().enumerate() {
                assert_eq!(*h, two.held[k], "week {k}");
            }
            let raw = estimate_plots(std::slice::from_ref(&plot), cx).remove(0);
            let fixed_work = PlotWork {
                reference_fix: Some(fix),
                ..plot.clone()
            };
            let fixed = estimate_plots(std::slice::from_ref(&fixed_work), cx).remove(0);
            clouds(&scene);
            for k in 0..6 {
                let want = if two.held[k] { &fixed[k] } else { &raw[k] };
                assert_eq!(&two.outcomes[k], want, "week {k}");
            }
            assert_eq!(two.again, [fixed[1].clone()]);
            // The correction moved the held weeks' registration, not the others'.
            let t = |o: &FrameOutcome| accepted(o.clone()).alignment.transform.unwrap();
            assert_ne!(t(&two.outcomes[1]), t(&raw[1]));
            assert_eq!(
                accepted(two.outcomes[1].clone()).alignment.reference_fix,
                Some(fix)
            );
            assert_eq!(two, passes(2).1);
        });
    }

    /// `frames` (by stamp) as the loader of a context on `scene` with the default gates;
    /// `f` runs in it and sees the count of finished frames.
    fn in_context<R>(
        scene: &Scene,
        frames: &HashMap<i64, Frame>,
        f: impl FnOnce(&EstimateContext<'_, Scene, Linear>, &Mutex<usize>) -> R,
    ) -> R {
        let load = |j: &FrameJob| -> crate::Result<Frame> {
            frames
                .get(&j.stamp_ns)
                .cloned()
                .ok_or_else(|| crate::Error::bag(&j.bag_path, "no such frame"))
        };
        let ticks = Mutex::new(0usize);
        let tick = || *ticks.lock().unwrap() += 1;
        let params = EstimateParams::default();
        let field = field();
        let cx = EstimateContext {
            engine: scene,
            model: &Linear,
            params: &params,
            field: &field,
            load: &load,
            not_field: &BTreeMap::<PathBuf, PixelMask>::new(),
            tick: &tick,
        };
        f(&cx, &ticks)
    }
}
