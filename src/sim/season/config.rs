//! What season to simulate: the configuration, its parts and their defaults, and the check
//! that refuses a bad one before anything is written.

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use crate::bag::write::ColorEncoding;
use crate::frame::DepthEncoding;
use crate::geo::LocalFrame;
use crate::sim::field::FieldLayout;
use crate::sim::plant::{BlightKind, GrowthParams};
use crate::sim::{CAMERA_HEIGHT_M, default_origin};
use crate::{Error, Result};

/// What season to simulate. The default is the demo season; every option beyond it is off
/// (or at the demo's value) by default, and [`crate::sim::preset`] names the validation variants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of everything random. Default 1.
    pub seed: u64,
    /// Number of monitored plots (`P01`, …). Default 6.
    pub plots: usize,
    /// Number of weekly drives. Default 10.
    pub weeks: usize,
    /// Destructive samples on each sampling date. Default 3.
    pub samples_per_date: usize,
    /// Field layout (row azimuth and ridge height live there).
    pub layout: FieldLayout,
    /// Growth curves.
    pub growth: GrowthParams,
    /// Planting date. Default 2021-05-03.
    pub planting_date: NaiveDate,
    /// Bare-soil reference drive. Default 2021-05-17 (before emergence).
    pub reference_date: NaiveDate,
    /// First weekly drive. Default 2021-06-22, so with 10 weeks the sampling dates are the
    /// report's 11 and 16 August 2021.
    pub first_week: NaiveDate,
    /// WGS84 origin of the field.
    pub origin: LocalFrame,
    /// Plots that catch (browning) blight at ~40 % of the season, when `blight_kinds` is
    /// empty. Default 1.
    pub blighted_plots: usize,
    /// Blight kinds, one blighted plot each, with onsets spread from ~25 % to ~65 % of the
    /// season in this order; when non-empty it replaces `blighted_plots`. Default empty
    /// (the demo's one browning plot).
    pub blight_kinds: Vec<BlightKind>,
    /// Stereo noise and missing depth on. Default true.
    pub noise: bool,
    /// Nominal camera height above the mean soil level, metres (the GNSS antenna is taken
    /// to sit on the camera, so the fixes' altitude follows). Default
    /// [`CAMERA_HEIGHT_M`] = 1.7 (report §2.1); real rigs range 1.1–2.0 m.
    pub camera_height_m: f64,
    /// Colour encoding in the bags. Default `bgr8`, what the S21 driver publishes.
    pub color_encoding: BagColor,
    /// Depth encoding in the bags: `32FC1` metres (default, the S21 driver's) or `16UC1`
    /// millimetres on the 16-bit depth topic (what Kinect-style drivers publish as
    /// `mono16`; haulm reads both the same).
    pub depth_encoding: DepthEncoding,
    /// GNSS noise model.
    pub gnss: GnssNoise,
    /// How the robot drives and stops.
    pub drive: DriveParams,
    /// Where, when and how the destructive samples are cut and reported.
    pub sampling: SamplingParams,
    /// A static part of the robot (frame member and wheel) in the bottom of every image.
    /// Default false. See [`crate::sim::RobotPart`].
    pub robot_part: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        let d = |y, m, dd| NaiveDate::from_ymd_opt(y, m, dd).unwrap_or_default();
        SimConfig {
            seed: 1,
            plots: 6,
            weeks: 10,
            samples_per_date: 3,
            layout: FieldLayout::default(),
            growth: GrowthParams::default(),
            planting_date: d(2021, 5, 3),
            reference_date: d(2021, 5, 17),
            first_week: d(2021, 6, 22),
            origin: default_origin(),
            blighted_plots: 1,
            blight_kinds: Vec::new(),
            noise: true,
            camera_height_m: CAMERA_HEIGHT_M,
            color_encoding: BagColor::Bgr8,
            depth_encoding: DepthEncoding::Float32Metres,
            gnss: GnssNoise::default(),
            drive: DriveParams::default(),
            sampling: SamplingParams::default(),
            robot_part: false,
        }
    }
}

/// Colour encoding of the simulated bags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BagColor {
    /// `bgr8`, the MultiSense driver's default.
    #[default]
    Bgr8,
    /// `rgb8`, what other drivers and tools write.
    Rgb8,
}

impl BagColor {
    pub(super) fn encoding(self) -> ColorEncoding {
        match self {
            BagColor::Bgr8 => ColorEncoding::Bgr8,
            BagColor::Rgb8 => ColorEncoding::Rgb8,
        }
    }
}

/// The GNSS error process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GnssModel {
    /// Independent noise per fix (σ 1.2 cm with status 2, in a tenth of the seconds σ 2.5 cm
    /// with status 0): the demo's.
    #[default]
    White,
    /// A first-order Gauss–Markov process per axis, `x_{k+1} = φ·x_k + √(1−φ²)·σ·w_k`,
    /// `φ = exp(−Δt/τ)`: the slowly wandering error of an RTK fix (multipath, atmosphere).
    GaussMarkov,
}

/// GNSS noise. Not from the report (it has no GNSS); RTK receivers on field robots hold
/// ~1–2 cm with errors correlated over tens of seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssNoise {
    /// The process. Default `white` (the demo's).
    pub model: GnssModel,
    /// Gauss–Markov: stationary σ per horizontal axis, metres (the vertical is twice it);
    /// the NavSatFix covariance reports exactly this. Default 0.015 (RTK fixed).
    pub sigma_m: f64,
    /// Gauss–Markov: correlation time τ, seconds. Default 30.
    pub tau_s: f64,
}

impl Default for GnssNoise {
    fn default() -> Self {
        GnssNoise {
            model: GnssModel::White,
            sigma_m: 0.015,
            tau_s: 30.0,
        }
    }
}

/// How the robot drives the beds and stops to capture. Defaults are the demo's drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveParams {
    /// Acceleration and deceleration between stops, m/s²; 0 = speed changes instantly (the
    /// demo). Field robots manage ~0.2–0.5 m/s².
    pub accel_mps2: f64,
    /// Standing time at a stop before the first capture, s. Default 0.6.
    pub settle_s: f64,
    /// Standing time after the last capture at a stop, s. Default 0.6.
    pub linger_s: f64,
    /// When above 0, each frame of a plot-week is captured at a stop of its own, at a
    /// uniform along-row offset within ±this from the plot centre, metres; 0 = one stop at
    /// the plot centre (±4 cm) for all the week's frames (the demo).
    pub frame_offset_max_m: f64,
    /// How far the robot drives beyond the bed's outermost plant before its U-turn onto the
    /// next bed, metres. Default 1.5 (the demo: straight track well before the first and
    /// after the last plot); ~0.2 gives short headlands where the first plot after a turn
    /// and the last of a bed are on or beside the curved part of the track.
    pub turn_run_out_m: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        DriveParams {
            accel_mps2: 0.0,
            settle_s: 0.6,
            linger_s: 0.6,
            frame_offset_max_m: 0.0,
            turn_run_out_m: 1.5,
        }
    }
}

/// Destructive sampling. Defaults are the demo's: samples cut in the monitored plots on the
/// report's two dates, one sheet with the `plants` column.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingParams {
    /// Dedicated sampling plots `X01`, `X02`, … laid out after the monitored plots (in the
    /// same beds, then beds of their own), never stopped at in the reference or weekly
    /// drives, marked `"role": "sampling"` in `plots.geojson`; every sample is cut there.
    /// 0 = samples are cut in the monitored plots (the demo). Trials usually have 2–4.
    pub sampling_plots: usize,
    /// Sampling dates. 2 (default) = the report's design: one date at ~70 % of the season,
    /// stationary (`train`), and five days later moving (`test`). Otherwise the dates are
    /// the days after weekly drives spread from ~30 % to ~90 % of the season (at least two
    /// days apart when the season is shorter than that), alternately `train` (stationary)
    /// and `test` (moving).
    pub dates: usize,
    /// Also write one sheet per date, `samples/samples-<date>.csv`, besides the combined
    /// `samples/samples.csv`. Default false.
    pub per_date_sheets: bool,
    /// Write the optional `plants` column (plants cut per sample). Default true; false gives
    /// the report's columns only (the reader then takes 1 plant a sample).
    pub plants_column: bool,
    /// Moving samples: the largest along-row move between the before and after frames,
    /// metres; the move is uniform in [0.3, 1]·this with a random sign. `None` (default) =
    /// the demo's 0.15–0.30 m (one plant) or 0.12–0.22 m (two). With two plants and moves
    /// beyond ~0.35 m part of the cut canopy leaves one of the two views.
    pub move_max_m: Option<f64>,
}

impl Default for SamplingParams {
    fn default() -> Self {
        SamplingParams {
            sampling_plots: 0,
            dates: 2,
            per_date_sheets: false,
            plants_column: true,
            move_max_m: None,
        }
    }
}

/// Check a configuration before anything is written.
///
/// # Errors
/// [`Error::Other`] naming the first bad value.
pub fn validate(cfg: &SimConfig) -> Result<()> {
    let bad = |m: String| Err(Error::Other(format!("simulate: {m}")));
    if cfg.plots == 0 {
        return bad("--plots must be at least 1".into());
    }
    if cfg.weeks == 0 {
        return bad("--weeks must be at least 1".into());
    }
    if !(0.8..=2.5).contains(&cfg.camera_height_m) {
        return bad(format!(
            "camera_height_m {} is outside 0.8–2.5 m (the S21 cannot match stereo much \
             nearer, and 2.5 m sees beyond the simulated beds)",
            cfg.camera_height_m
        ));
    }
    let l = &cfg.layout;
    if !(0.0..=0.3).contains(&l.ridge_height_m) {
        return bad(format!(
            "layout.ridge_height_m {} is outside 0–0.3 m",
            l.ridge_height_m
        ));
    }
    if !l.row_azimuth_rad.is_finite() {
        return bad("layout.row_azimuth_rad is not a number".into());
    }
    let d = &cfg.drive;
    if !(0.0..=0.45).contains(&d.frame_offset_max_m) {
        return bad(format!(
            "drive.frame_offset_max_m {} is outside 0–0.45 m (the plot is ~1 m long)",
            d.frame_offset_max_m
        ));
    }
    if !(0.0..=l.headland_m).contains(&d.turn_run_out_m) {
        return bad(format!(
            "drive.turn_run_out_m {} is outside 0–layout.headland_m ({})",
            d.turn_run_out_m, l.headland_m
        ));
    }
    if !(d.accel_mps2 >= 0.0 && d.settle_s >= 0.0 && d.linger_s >= 0.0) {
        return bad("drive.accel_mps2, settle_s and linger_s must be ≥ 0".into());
    }
    if cfg.gnss.model == GnssModel::GaussMarkov
        && !(cfg.gnss.sigma_m >= 0.0 && cfg.gnss.tau_s > 0.0)
    {
        return bad("gnss.sigma_m must be ≥ 0 and gnss.tau_s > 0".into());
    }
    if cfg.sampling.dates == 0 && cfg.samples_per_date > 0 {
        return bad("sampling.dates must be at least 1 when there are samples".into());
    }
    if let Some(m) = cfg.sampling.move_max_m
        && !(0.0..=0.8).contains(&m)
    {
        return bad(format!("sampling.move_max_m {m} is outside 0–0.8 m"));
    }
    Ok(())
}
