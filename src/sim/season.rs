//! A simulated season: weekly serpentine drives, destructive samples, and everything they
//! produce in a season directory.
//!
//! # Method
//!
//! - **Calendar.** Planting, a bare-soil reference drive before emergence, then one drive a
//!   week. Destructive sampling on two dates five days apart late in the season (as the
//!   report's 11 and 16 August): the first stationary (train), the second with the robot
//!   moving between the before and after frames (test). One plot catches blight from an
//!   onset week on. Options ([`SamplingParams`]): samples on dedicated sampling plots
//!   (`X01`…, never in a drive), any number of dates spread over the season (alternately
//!   train/stationary and test/moving), a sheet per date, no `plants` column, larger moves;
//!   and ([`SimConfig::blight_kinds`]) several blighted plots, each with its own kind and
//!   onset.
//! - **A drive.** The robot follows each bed's centre line (serpentine: heading flips between
//!   beds, with a U-turn on the headland), stops over each plot, and captures one to three
//!   frames while standing. Stops are off by a few cm along and across the bed; the camera
//!   is ~1.7 m up with roll/pitch/yaw jitter of ~0.5–1°. GNSS fixes at 10 Hz cover the whole
//!   drive with RTK-like noise (σ ≈ 1.2 cm, status 2, now and then 0 with σ ≈ 2.5 cm) so the
//!   heading can be derived from the track before and after each stop (the bags carry no
//!   heading topic). The GNSS antenna is taken to sit on the camera. Options
//!   ([`DriveParams`], [`GnssNoise`]): accelerating and decelerating legs between stops,
//!   longer standing, each frame at its own stop off the plot centre, short headlands (the
//!   U-turn right beside the first and last plot of a bed), and Gauss–Markov GNSS errors
//!   with an honest covariance.
//! - **Frames** of a drive render in parallel; each has its own wind and noise seed.
//! - **Truth**: see [`super::truth`].
//!
//! # Failure modes
//!
//! Only I/O: a directory or bag that cannot be written gives [`crate::Error::Io`] or
//! [`crate::Error::Bag`] naming the file.

use std::path::{Path, PathBuf};

use chrono::{Duration, NaiveDate, NaiveTime};
use nalgebra::Matrix3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::field::{FieldLayout, PlantSite, PlotGeom, Soil};
use super::plant::{BlightKind, GrowthParams, PlantState, PlantTraits, Wind};
use super::render::{CameraPose, Scene, Sensor, ortho_top, render};
use super::rng::Rng;
use super::truth::{
    BlightTruth, DriveTruth, FrameTruth, PlotTruth, PlotWeekTruth, SampleTruth, Truth, WeekTruth,
};
use super::{
    CAMERA_HEIGHT_M, RobotPart, TRUTH_CLOSING_M, default_origin, scene_leaves, sim_intrinsics,
};
use crate::bag::Topics;
use crate::bag::write::{BagWriter, ColorEncoding, Fix};
use crate::frame::{DepthEncoding, Frame, Intrinsics};
use crate::geo::LocalFrame;
use crate::{Error, Result};

/// Truth grid for plot canopy volumes, metres (plots are ~1.5 m²; samples use the finer
/// [`super::TRUTH_CELL_M`]).
const PLOT_TRUTH_CELL_M: f64 = 0.002;
/// Robot speed along a bed, m/s.
const SPEED_MPS: f64 = 0.6;
/// Robot speed in headland turns, m/s.
const TURN_SPEED_MPS: f64 = 0.4;
/// GNSS fix interval, s (10 Hz).
const FIX_DT_S: f64 = 0.1;
/// Sampling interval of accelerating and decelerating legs of a track, s.
const TRACK_DT_S: f64 = 0.05;
/// Leaves of plants farther than this from the camera (horizontally) cannot be in view.
const VIEW_RADIUS_M: f64 = 2.3;

/// What season to simulate. The default is the demo season; every option beyond it is off
/// (or at the demo's value) by default, and [`super::preset`] names the validation variants.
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
    /// Default false. See [`super::RobotPart`].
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
    fn encoding(self) -> ColorEncoding {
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
    /// the days after weekly drives spread from ~30 % to ~90 % of the season, alternately
    /// `train` (stationary) and `test` (moving).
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

/// What [`simulate_season`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSummary {
    /// The season directory.
    pub out: PathBuf,
    /// Bags written (reference, weeks, samples).
    pub bags: usize,
    /// Frames rendered.
    pub frames: usize,
    /// Destructive samples.
    pub samples: usize,
    /// Bytes of bags written.
    pub bag_bytes: u64,
    /// The truth that was written to `truth.json`.
    pub truth: Truth,
}

/// What rendering a drive gives: bag bytes, frame count, frame truths, plot truths.
type DriveOutput = (u64, usize, Vec<FrameTruth>, Vec<PlotWeekTruth>);

/// The id of plot `i`: `P01`, `P02`, …
pub fn plot_id(i: usize) -> String {
    format!("P{:02}", i + 1)
}

/// The id of sampling plot `i`: `X01`, `X02`, …
pub fn sampling_plot_id(i: usize) -> String {
    format!("X{:02}", i + 1)
}

/// The robot's track: waypoints with times (s from the drive start), plus captures.
#[derive(Debug, Clone, Default)]
struct Track {
    /// (t, x, y) in the field frame; consecutive equal points are a stop.
    pts: Vec<(f64, f64, f64)>,
}

impl Track {
    fn end_time(&self) -> f64 {
        self.pts.last().map_or(0.0, |p| p.0)
    }
    fn last(&self) -> (f64, f64) {
        self.pts.last().map_or((0.0, 0.0), |p| (p.1, p.2))
    }
    fn go_to(&mut self, x: f64, y: f64, speed: f64) {
        let (t, x0, y0) = *self.pts.last().unwrap_or(&(0.0, x, y));
        let d = ((x - x0).powi(2) + (y - y0).powi(2)).sqrt();
        self.pts.push((t + d / speed, x, y));
    }
    /// Drive from rest to rest: accelerate at `accel`, cruise at `speed`, decelerate (a
    /// triangle profile when the leg is short); `accel <= 0` is [`Self::go_to`].
    fn drive_to(&mut self, x: f64, y: f64, speed: f64, accel: f64) {
        if accel <= 0.0 {
            return self.go_to(x, y, speed);
        }
        let (t0, x0, y0) = *self.pts.last().unwrap_or(&(0.0, x, y));
        let d = ((x - x0).powi(2) + (y - y0).powi(2)).sqrt();
        if d < 1e-9 {
            return self.go_to(x, y, speed);
        }
        // Peak speed and the times of the three phases.
        let v = speed.min((accel * d).sqrt());
        let ta = v / accel;
        let tc = (d - v * ta) / v;
        let total = 2.0 * ta + tc;
        let s_at = |t: f64| {
            if t < ta {
                0.5 * accel * t * t
            } else if t < ta + tc {
                0.5 * v * ta + v * (t - ta)
            } else {
                let r = (total - t).max(0.0);
                d - 0.5 * accel * r * r
            }
        };
        let n = (total / TRACK_DT_S).ceil().max(1.0) as usize;
        for k in 1..=n {
            let t = total * k as f64 / n as f64;
            let f = (s_at(t) / d).clamp(0.0, 1.0);
            self.pts
                .push((t0 + t, x0 + f * (x - x0), y0 + f * (y - y0)));
        }
    }
    fn wait(&mut self, s: f64) {
        let (t, x, y) = *self.pts.last().unwrap_or(&(0.0, 0.0, 0.0));
        self.pts.push((t + s, x, y));
    }
    fn at(&self, t: f64) -> (f64, f64) {
        let i = self.pts.partition_point(|p| p.0 <= t);
        if i == 0 {
            return self.pts.first().map_or((0.0, 0.0), |p| (p.1, p.2));
        }
        if i >= self.pts.len() {
            return self.last();
        }
        let (a, b) = (self.pts[i - 1], self.pts[i]);
        let f = if b.0 > a.0 {
            (t - a.0) / (b.0 - a.0)
        } else {
            0.0
        };
        (a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2))
    }
}

/// One capture in a drive.
#[derive(Debug, Clone)]
struct Capture {
    t_s: f64,
    plot: Option<usize>,
    pose: CameraPose,
    roll: f64,
    pitch: f64,
    exposure: f32,
    seed: u64,
}

/// Camera pose for a stop at (x, y) facing `heading` (field yaw), with mounting and terrain
/// jitter.
fn stop_pose(rng: &mut Rng, x: f64, y: f64, heading: f64, camera_h: f64) -> (CameraPose, f64, f64) {
    let roll = rng.gauss(0.0, 0.010);
    let pitch = rng.gauss(0.0, 0.010);
    let pose = CameraPose::looking_down(
        x,
        y,
        camera_h + rng.gauss(0.0, 0.015),
        heading + rng.gauss(0.0, 0.010),
        roll,
        pitch,
    );
    (pose, roll, pitch)
}

/// A serpentine drive over `plots` (their beds only), `frames(plot)` captures at each.
fn plan_drive(
    layout: &FieldLayout,
    drive: &DriveParams,
    camera_h: f64,
    plots: &[PlotGeom],
    rng: &mut Rng,
    frames_per_plot: &dyn Fn(&mut Rng) -> usize,
    exposure: f32,
) -> (Track, Vec<Capture>) {
    let mut beds: Vec<usize> = plots.iter().map(|p| p.bed).collect();
    beds.sort_unstable();
    beds.dedup();
    let run_out = drive.turn_run_out_m;
    let u_lo = layout.headland_m - run_out;
    let u_hi = layout.headland_m + layout.row_length_m() + run_out;
    let accel = drive.accel_mps2;
    let mut track = Track::default();
    let mut caps = Vec::new();
    for (pass, &bed) in beds.iter().enumerate() {
        let v = layout.bed_centre_v(bed as i32);
        let outbound = pass.is_multiple_of(2);
        let (u_start, u_end) = if outbound { (u_lo, u_hi) } else { (u_hi, u_lo) };
        let heading = if outbound { 0.0 } else { std::f64::consts::PI };
        if track.pts.is_empty() {
            track.pts.push((0.0, u_start, v));
            track.wait(2.0);
        } else {
            // U-turn on the headland from the previous bed's end.
            let (x0, y0) = track.last();
            let (cx, cy) = (x0, 0.5 * (y0 + v));
            let r = 0.5 * (v - y0);
            let sgn = if outbound { -1.0 } else { 1.0 }; // bulge beyond the bed end
            for k in 1..=12 {
                let a = std::f64::consts::PI * k as f64 / 12.0;
                track.go_to(cx - sgn * r * a.sin(), cy - r * a.cos(), TURN_SPEED_MPS);
            }
            track.go_to(u_start, v, SPEED_MPS);
        }
        let mut mine: Vec<&PlotGeom> = plots.iter().filter(|p| p.bed == bed).collect();
        mine.sort_by(|a, b| a.centre_uv[0].total_cmp(&b.centre_uv[0]));
        if !outbound {
            mine.reverse();
        }
        for p in mine {
            if drive.frame_offset_max_m > 0.0 {
                // Stop and go: one stop per frame, along the row around the plot centre,
                // in the order the robot reaches them.
                let n = frames_per_plot(rng);
                let m = drive.frame_offset_max_m;
                let mut offs: Vec<f64> = (0..n).map(|_| rng.uniform(-m, m)).collect();
                offs.sort_by(|a, b| (a * heading.cos()).total_cmp(&(b * heading.cos())));
                for off in offs {
                    let x = p.centre_uv[0] + off;
                    let y = v + rng.gauss(0.0, 0.01);
                    track.drive_to(x, y, SPEED_MPS, accel);
                    track.wait(drive.settle_s);
                    let (pose, roll, pitch) = stop_pose(rng, x, y, heading, camera_h);
                    caps.push(Capture {
                        t_s: track.end_time() + rng.uniform(0.0, 0.3),
                        plot: Some(p.index),
                        pose,
                        roll,
                        pitch,
                        exposure: exposure * (1.0 + rng.gauss(0.0, 0.02)) as f32,
                        seed: rng.next_u64(),
                    });
                    track.wait(0.9 + drive.linger_s);
                }
                continue;
            }
            // RTK-guided robots hold the line to ~1 cm and stop within a few cm.
            let x = p.centre_uv[0] + rng.gauss(0.0, 0.04);
            let y = v + rng.gauss(0.0, 0.01);
            track.drive_to(x, y, SPEED_MPS, accel);
            track.wait(drive.settle_s);
            let (pose, roll, pitch) = stop_pose(rng, x, y, heading, camera_h);
            let n = frames_per_plot(rng);
            for j in 0..n {
                // Standing still, the camera only vibrates.
                let pc = pose.position();
                let hd = pose.heading();
                let (r2, p2) = (
                    roll + rng.gauss(0.0, 0.0005),
                    pitch + rng.gauss(0.0, 0.0005),
                );
                let jpose = CameraPose::looking_down(
                    pc.x + rng.gauss(0.0, 0.0007),
                    pc.y + rng.gauss(0.0, 0.0007),
                    pc.z + rng.gauss(0.0, 0.0005),
                    hd + rng.gauss(0.0, 0.0005),
                    r2,
                    p2,
                );
                caps.push(Capture {
                    t_s: track.end_time() + 0.9 * j as f64 + rng.uniform(0.0, 0.3),
                    plot: Some(p.index),
                    pose: jpose,
                    roll: r2,
                    pitch: p2,
                    exposure: exposure * (1.0 + rng.gauss(0.0, 0.02)) as f32,
                    seed: rng.next_u64(),
                });
            }
            track.wait(0.9 * n as f64 + drive.linger_s);
        }
        track.drive_to(u_end, v + rng.gauss(0.0, 0.02), SPEED_MPS, accel);
    }
    track.wait(1.0);
    (track, caps)
}

/// A first-order Gauss–Markov series of `n` values `dt` apart: stationary σ `sigma`,
/// correlation time `tau` (autocorrelation `exp(−lag/τ)`), started in its stationary
/// distribution.
pub fn gauss_markov(rng: &mut Rng, n: usize, dt: f64, sigma: f64, tau: f64) -> Vec<f64> {
    let phi = (-dt / tau.max(1e-9)).exp();
    let q = (1.0 - phi * phi).sqrt() * sigma;
    let mut x = rng.gauss(0.0, sigma);
    (0..n)
        .map(|_| {
            let out = x;
            x = phi * x + q * rng.normal();
            out
        })
        .collect()
}

/// GNSS fixes along a track, 10 Hz, with the noise of `gnss`, the antenna on a camera
/// `camera_h` above the mean soil.
fn fixes(
    track: &Track,
    layout: &FieldLayout,
    origin: &LocalFrame,
    t0_ns: i64,
    gnss: &GnssNoise,
    camera_h: f64,
    rng: &mut Rng,
) -> Vec<(i64, Fix)> {
    let n = (track.end_time() / FIX_DT_S).floor() as usize + 1;
    let stamp = |i: usize| t0_ns + ((i as f64 * FIX_DT_S) * 1e9).round() as i64;
    let fix = |t: f64, de: f64, dn: f64, du: f64, status: i8, sigma: f64| {
        let (x, y) = track.at(t);
        let en = layout.field_to_en(x, y);
        let (lat, lon, alt) = origin.to_wgs84(en[0] + de, en[1] + dn, camera_h + du);
        let s2 = sigma * sigma;
        Fix {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            status,
            covariance: [s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, 4.0 * s2],
            covariance_type: 2,
        }
    };
    if gnss.model == GnssModel::GaussMarkov {
        let (sg, tau) = (gnss.sigma_m, gnss.tau_s);
        let e = gauss_markov(rng, n, FIX_DT_S, sg, tau);
        let nn = gauss_markov(rng, n, FIX_DT_S, sg, tau);
        let u = gauss_markov(rng, n, FIX_DT_S, 2.0 * sg, tau);
        return (0..n)
            .map(|i| {
                let t = i as f64 * FIX_DT_S;
                (stamp(i), fix(t, e[i], nn[i], u[i], 2, sg))
            })
            .collect();
    }
    let mut status = 2i8;
    (0..n)
        .map(|i| {
            let t = i as f64 * FIX_DT_S;
            // Status changes at most once a second: RTK fixed (2), sometimes plain (0).
            if i % 10 == 0 {
                status = if rng.unit() < 0.9 { 2 } else { 0 };
            }
            let sigma = if status == 2 { 0.012 } else { 0.025 };
            let de = rng.gauss(0.0, sigma);
            let dn = rng.gauss(0.0, sigma);
            let du = rng.gauss(0.0, 2.0 * sigma);
            (stamp(i), fix(t, de, dn, du, status, sigma))
        })
        .collect()
}

/// The season's static world: layout, plants, soil.
struct World<'a> {
    cfg: &'a SimConfig,
    plots: Vec<PlotGeom>,
    sites: Vec<PlantSite>,
    traits: Vec<PlantTraits>,
    soil: Soil,
    k: Intrinsics,
    /// Monitored plots: `plots[..monitored]`; the rest are sampling plots.
    monitored: usize,
    /// Day (after planting) of blight onset and its kind, per plot.
    blight: Vec<Option<(f64, BlightKind)>>,
    /// The robot part in view, if any.
    robot: Option<RobotPart>,
}

impl World<'_> {
    /// Id of plot `i`: `P01`… for monitored plots, `X01`… for sampling plots.
    fn plot_name(&self, i: usize) -> String {
        if i < self.monitored {
            plot_id(i)
        } else {
            sampling_plot_id(i - self.monitored)
        }
    }

    fn day(&self, date: NaiveDate) -> f64 {
        (date - self.cfg.planting_date).num_days() as f64
    }

    /// Plant states on `date`; `removed[i]` plants are gone.
    fn states(&self, date: NaiveDate, removed: &[bool]) -> Vec<PlantState> {
        let d = self.day(date);
        self.sites
            .iter()
            .zip(&self.traits)
            .zip(removed)
            .map(|((s, t), &gone)| {
                if gone || d < EMERGENCE_DAY {
                    PlantState::healthy(0.0)
                } else {
                    match s.plot.and_then(|p| self.blight[p]) {
                        Some((bd, kind)) => {
                            PlantState::on_day_with(&self.cfg.growth, t, d, Some(bd), kind)
                        }
                        None => PlantState::on_day(&self.cfg.growth, t, d, None),
                    }
                }
            })
            .collect()
    }

    /// Leaves of plants near (x, y).
    fn leaves_near(
        &self,
        states: &[PlantState],
        x: f64,
        y: f64,
        radius: f64,
        wind: Option<&Wind>,
    ) -> Vec<super::plant::Leaf> {
        let (sites, sts): (Vec<PlantSite>, Vec<PlantState>) = self
            .sites
            .iter()
            .zip(states)
            .filter(|(s, _)| (s.u - x).abs() < radius && (s.v - y).abs() < radius)
            .map(|(s, st)| (*s, *st))
            .unzip();
        scene_leaves(
            &self.cfg.growth,
            self.cfg.seed,
            &self.soil,
            &sites,
            &sts,
            wind,
        )
    }

    fn render_capture(&self, states: &[PlantState], c: &Capture, t0_ns: i64) -> Frame {
        let p = c.pose.position();
        let wind = self.cfg.noise.then_some(Wind {
            seed: c.seed ^ 0x00D1,
            sigma_m: 0.004,
            sigma_rad: 0.05,
        });
        let leaves = self.leaves_near(states, p.x, p.y, VIEW_RADIUS_M, wind.as_ref());
        let sensor = Sensor {
            exposure: c.exposure,
            white_balance: [
                1.0 + 0.03 * (((c.seed >> 8) & 0xff) as f32 / 255.0 - 0.5),
                1.0,
                1.0 + 0.03 * (((c.seed >> 16) & 0xff) as f32 / 255.0 - 0.5),
            ],
            ..if self.cfg.noise {
                Sensor::default()
            } else {
                Sensor::ideal()
            }
        };
        let mut r = render(
            &Scene {
                soil: &self.soil,
                leaves,
            },
            &c.pose,
            &self.k,
            &sensor,
            c.seed,
        );
        if let Some(part) = &self.robot {
            part.paint(&mut r.color, &mut r.depth, &self.k, sensor.baseline_m);
        }
        Frame {
            stamp_ns: t0_ns + (c.t_s * 1e9).round() as i64,
            color: r.color,
            depth: r.depth,
            intrinsics: self.k,
            depth_encoding: self.cfg.depth_encoding,
            position: None,
            heading: None,
        }
    }

    fn frame_truth(&self, c: &Capture, t0_ns: i64) -> FrameTruth {
        let layout = &self.cfg.layout;
        let p = c.pose.position();
        let en = layout.field_to_en(p.x, p.y);
        let (lat, lon, alt) = self.cfg.origin.to_wgs84(en[0], en[1], p.z);
        let (s, co) = layout.row_azimuth_rad.sin_cos();
        let enu_from_field = Matrix3::new(co, -s, 0.0, s, co, 0.0, 0.0, 0.0, 1.0);
        let r = enu_from_field
            * c.pose
                .world_from_camera
                .rotation
                .to_rotation_matrix()
                .matrix();
        FrameTruth {
            stamp_ns: t0_ns + (c.t_s * 1e9).round() as i64,
            plot_id: c.plot.map(|i| self.plot_name(i)),
            east_m: en[0],
            north_m: en[1],
            up_m: p.z,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            yaw_rad: layout.field_yaw_to_enu(c.pose.heading()),
            roll_rad: c.roll,
            pitch_rad: c.pitch,
            enu_from_camera: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
        }
    }
}

/// Plants emerge about three weeks after planting; before that there is nothing above the
/// soil.
const EMERGENCE_DAY: f64 = 20.0;

fn drive_start_ns(date: NaiveDate, rng: &mut Rng) -> i64 {
    let t = NaiveTime::from_hms_opt(9, 0, 0).unwrap_or_default();
    let dt = date
        .and_time(t)
        .and_utc()
        .timestamp_nanos_opt()
        .unwrap_or(0);
    dt + (rng.uniform(0.0, 3600.0) * 1e9) as i64
}

/// Write one bag: every fix and frame in stamp order.
fn write_bag(
    path: &Path,
    frames: &[Frame],
    fixes: &[(i64, Fix)],
    color: ColorEncoding,
) -> Result<u64> {
    let mut w = BagWriter::create(path, &Topics::default())?;
    let mut fi = 0;
    for f in frames {
        while fi < fixes.len() && fixes[fi].0 <= f.stamp_ns {
            w.write_fix(fixes[fi].0, &fixes[fi].1)?;
            fi += 1;
        }
        w.write_frame(f, color)?;
    }
    for (t, fx) in &fixes[fi..] {
        w.write_fix(*t, fx)?;
    }
    w.finish()?;
    Ok(std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len())
}

fn create_dir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
}

/// Simulate a season into `out`: `plots.geojson`, `bags/`, `samples/`, `truth.json`.
///
/// # Errors
/// A file or directory under `out` cannot be written.
pub fn simulate_season(out: &Path, cfg: &SimConfig) -> Result<SimSummary> {
    simulate_season_with(out, cfg, &|_| {})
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

/// Blighted plots with their onset week (index into the weekly drives) and kind.
fn plan_blight(cfg: &SimConfig, rng: &mut Rng) -> Vec<(usize, usize, BlightKind)> {
    let onset_week = ((0.4 * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
    let mut order: Vec<usize> = (0..cfg.plots).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let cap = |n: usize| n.min(cfg.plots.saturating_sub(1).max(1).min(cfg.plots));
    if cfg.blight_kinds.is_empty() {
        let n = cap(cfg.blighted_plots).min(order.len());
        return order[..n]
            .iter()
            .map(|&p| (p, onset_week, BlightKind::Browning))
            .collect();
    }
    let n = cap(cfg.blight_kinds.len()).min(order.len());
    (0..n)
        .map(|i| {
            let f = if n > 1 {
                0.25 + 0.4 * i as f64 / (n - 1) as f64
            } else {
                0.4
            };
            let w = ((f * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
            (order[i], w, cfg.blight_kinds[i])
        })
        .collect()
}

/// The sampling dates (see [`SamplingParams::dates`]).
fn sampling_dates(cfg: &SimConfig, week_date: &dyn Fn(usize) -> NaiveDate) -> Vec<NaiveDate> {
    let last = cfg.weeks.saturating_sub(1);
    let k = cfg.sampling.dates;
    if k == 2 {
        let w = ((0.7 * cfg.weeks as f64).round() as usize).min(last);
        return vec![
            week_date(w) + Duration::days(1),
            week_date(w) + Duration::days(6),
        ];
    }
    (0..k)
        .map(|i| {
            let f = if k > 1 {
                0.3 + 0.6 * i as f64 / (k - 1) as f64
            } else {
                0.7
            };
            week_date(((f * cfg.weeks as f64).round() as usize).min(last)) + Duration::days(1)
        })
        .collect()
}

/// The season's world for `cfg` with its blight plan (drawn from `rng`).
fn build_world<'a>(
    cfg: &'a SimConfig,
    rng: &mut Rng,
) -> (World<'a>, Vec<(usize, usize, BlightKind)>) {
    let layout = &cfg.layout;
    let all = cfg.plots + cfg.sampling.sampling_plots;
    let plots = layout.plots(all);
    let sites = layout.plants(all);
    let traits: Vec<PlantTraits> = sites
        .iter()
        .map(|s| PlantTraits::draw(&cfg.growth, cfg.seed, s.id))
        .collect();
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    let blighted = plan_blight(cfg, rng);
    let mut blight = vec![None; all];
    for &(p, w, kind) in &blighted {
        let onset = week_date(w) - Duration::days(4);
        blight[p] = Some(((onset - cfg.planting_date).num_days() as f64, kind));
    }
    let extent = layout.extent(all);
    let soil = Soil::new(layout, extent, cfg.seed ^ 0x501_u64);
    let k = sim_intrinsics();
    let world = World {
        cfg,
        plots,
        sites,
        traits,
        soil,
        k,
        monitored: cfg.plots,
        blight,
        robot: cfg
            .robot_part
            .then(|| RobotPart::for_camera(&k, cfg.camera_height_m)),
    };
    (world, blighted)
}

/// [`simulate_season`], calling `progress(what)` after each bag.
///
/// # Errors
/// As [`simulate_season`], and a configuration [`validate`] refuses.
pub fn simulate_season_with(
    out: &Path,
    cfg: &SimConfig,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<SimSummary> {
    validate(cfg)?;
    let layout = &cfg.layout;
    let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    let (world, blight_plan) = build_world(cfg, &mut rng);
    let blighted: Vec<usize> = blight_plan.iter().map(|b| b.0).collect();
    let monitored = world.plots[..cfg.plots].to_vec();
    let cam_h = cfg.camera_height_m;
    let color = cfg.color_encoding.encoding();
    let bags = out.join("bags");
    let sample_dir = out.join("samples");
    let sample_bags = sample_dir.join("bags");
    for d in [out, &bags, &sample_dir, &sample_bags] {
        create_dir(d)?;
    }
    write_geojson(&out.join("plots.geojson"), &world)?;

    // Sampling plan: which plants are cut when.
    let dates = sampling_dates(cfg, &week_date);
    let plan = plan_samples(&world, &blighted, &dates, &mut rng);
    let removed_by = |date: NaiveDate| -> Vec<bool> {
        let mut gone = vec![false; world.sites.len()];
        for s in plan.iter().filter(|s| s.date < date) {
            for &i in &s.plants {
                gone[i] = true;
            }
        }
        gone
    };

    // Drives: the reference and the weeks, planned sequentially (one RNG), rendered and
    // written in parallel. They stop at the monitored plots only.
    struct DrivePlan {
        date: NaiveDate,
        name: String,
        caps: Vec<Capture>,
        t0_ns: i64,
        fixes: Vec<(i64, Fix)>,
        exposure: f64,
    }
    let mut drives = Vec::new();
    for w in 0..=cfg.weeks {
        let (date, name) = if w == 0 {
            (
                cfg.reference_date,
                format!("bags/reference_{}.mcap", cfg.reference_date),
            )
        } else {
            let d = week_date(w - 1);
            (d, format!("bags/week_{d}.mcap"))
        };
        let exposure = if w == 0 { 1.0 } else { rng.uniform(0.8, 1.2) };
        let per_plot: &dyn Fn(&mut Rng) -> usize = if w == 0 {
            &|r| 1 + r.below(2)
        } else {
            &|r| 1 + r.below(3)
        };
        let (track, caps) = plan_drive(
            layout,
            &cfg.drive,
            cam_h,
            &monitored,
            &mut rng,
            per_plot,
            exposure as f32,
        );
        let t0_ns = drive_start_ns(date, &mut rng);
        let fixes = fixes(
            &track,
            layout,
            &cfg.origin,
            t0_ns,
            &cfg.gnss,
            cam_h,
            &mut rng,
        );
        drives.push(DrivePlan {
            date,
            name,
            caps,
            t0_ns,
            fixes,
            exposure,
        });
    }
    let drive_results: Vec<Result<DriveOutput>> = drives
        .par_iter()
        .map(|d| {
            let states = world.states(d.date, &removed_by(d.date));
            let frames: Vec<Frame> = d
                .caps
                .par_iter()
                .map(|c| world.render_capture(&states, c, d.t0_ns))
                .collect();
            let bytes = write_bag(&out.join(&d.name), &frames, &d.fixes, color)?;
            let ft = d
                .caps
                .iter()
                .map(|c| world.frame_truth(c, d.t0_ns))
                .collect();
            let pt = plot_truth(&world, &states);
            progress(&d.name);
            Ok((bytes, frames.len(), ft, pt))
        })
        .collect();
    let mut bag_bytes = 0;
    let mut n_frames = 0;
    let mut reference = None;
    let mut weeks = Vec::new();
    for (w, (d, r)) in drives.iter().zip(drive_results).enumerate() {
        let (bytes, nf, frames, plots_t) = r?;
        bag_bytes += bytes;
        n_frames += nf;
        let drive = DriveTruth {
            date: d.date.to_string(),
            bag: d.name.clone(),
            frames,
        };
        if w == 0 {
            reference = Some(drive);
        } else {
            weeks.push(WeekTruth {
                index: w - 1,
                date: drive.date,
                day_after_planting: (d.date - cfg.planting_date).num_days(),
                bag: drive.bag,
                exposure: d.exposure,
                plots: plots_t,
                frames: drive.frames,
            });
        }
    }

    // Samples, in order (a sample's scene lacks the plants cut before it).
    let sample_results: Vec<Result<(SampleTruth, u64)>> = plan
        .par_iter()
        .enumerate()
        .map(|(i, s)| {
            let mut gone = removed_by(s.date);
            for earlier in plan[..i].iter().filter(|e| e.date == s.date) {
                for &p in &earlier.plants {
                    gone[p] = true;
                }
            }
            let r = render_sample(&world, s, &gone, &out.join("samples"))?;
            progress(&s.id);
            Ok(r)
        })
        .collect();
    let mut samples = Vec::new();
    for r in sample_results {
        let (t, bytes) = r?;
        bag_bytes += bytes;
        n_frames += 2;
        samples.push(t);
    }
    let plants_col = cfg.sampling.plants_column;
    let csv_path = sample_dir.join("samples.csv");
    std::fs::write(&csv_path, samples_sheet(&samples, plants_col))
        .map_err(|e| Error::io(&csv_path, e))?;
    let mut sheet_dates: Vec<String> = samples.iter().map(|s| s.date.clone()).collect();
    sheet_dates.dedup();
    if cfg.sampling.per_date_sheets {
        for date in &sheet_dates {
            let mine: Vec<SampleTruth> = samples
                .iter()
                .filter(|s| s.date == *date)
                .cloned()
                .collect();
            let path = sample_dir.join(format!("samples-{date}.csv"));
            std::fs::write(&path, samples_sheet(&mine, plants_col))
                .map_err(|e| Error::io(&path, e))?;
        }
    }

    let truth = Truth {
        version: 1,
        seed: cfg.seed,
        origin: cfg.origin,
        row_azimuth_rad: layout.row_azimuth_rad,
        planting_date: cfg.planting_date.to_string(),
        camera: world.k,
        plots: world
            .plots
            .iter()
            .map(|p| {
                let (en, ll) = polygon(&world, p);
                let b = blight_plan.iter().find(|b| b.0 == p.index);
                PlotTruth {
                    plot_id: world.plot_name(p.index),
                    bed: p.bed,
                    area_m2: plot_area(p),
                    plants: world
                        .sites
                        .iter()
                        .filter(|s| s.plot == Some(p.index))
                        .count(),
                    polygon_en: en,
                    polygon_lonlat: ll,
                    blight_onset: b.map(|b| onset_date(cfg, b.1).to_string()),
                    role: if p.index < world.monitored {
                        ROLE_MONITORED.to_string()
                    } else {
                        ROLE_SAMPLING.to_string()
                    },
                    blight_kind: b.map(|b| b.2),
                }
            })
            .collect(),
        blight: blight_plan
            .iter()
            .map(|&(p, w, kind)| BlightTruth {
                plot_id: plot_id(p),
                onset_date: onset_date(cfg, w).to_string(),
                onset_week: w,
                kind,
            })
            .collect(),
        reference: reference.unwrap_or(DriveTruth {
            date: cfg.reference_date.to_string(),
            bag: String::new(),
            frames: Vec::new(),
        }),
        weeks,
        samples,
        camera_height_m: cam_h,
        sampling_dates: dates.iter().map(|d| d.to_string()).collect(),
        sample_sheets: if cfg.sampling.per_date_sheets {
            sheet_dates
                .iter()
                .map(|d| format!("samples/samples-{d}.csv"))
                .collect()
        } else {
            Vec::new()
        },
        gnss: cfg.gnss,
        robot_part: world.robot.clone(),
    };
    truth.save(&out.join("truth.json"))?;
    Ok(SimSummary {
        out: out.to_path_buf(),
        bags: 1 + cfg.weeks + 2 * plan.len(),
        frames: n_frames,
        samples: plan.len(),
        bag_bytes,
        truth,
    })
}

/// `role` of a monitored plot in `plots.geojson` and the truth (haulm's default role).
pub const ROLE_MONITORED: &str = "plot";
/// `role` of a sampling plot.
pub const ROLE_SAMPLING: &str = "sampling";

/// The day blight starts on a plot whose first blighted drive is week `w`: four days
/// before it.
fn onset_date(cfg: &SimConfig, w: usize) -> NaiveDate {
    cfg.first_week + Duration::days(7 * w as i64) - Duration::days(4)
}

/// The technicians' sheet for `samples` (scan paths relative to `samples/`), with or
/// without the optional `plants` column.
fn samples_sheet(samples: &[SampleTruth], plants_column: bool) -> String {
    let mut csv = String::from(
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split",
    );
    csv.push_str(if plants_column { ",plants\n" } else { "\n" });
    for t in samples {
        csv.push_str(&format!(
            "{},{},{},{:.1},{:.1},{},{},{}",
            t.sample_id,
            t.plot_id,
            t.date,
            t.removed_fresh_g,
            t.removed_dm_g,
            t.before_scan.trim_start_matches("samples/"),
            t.after_scan.trim_start_matches("samples/"),
            t.split,
        ));
        if plants_column {
            csv.push_str(&format!(",{}", t.plants_removed));
        }
        csv.push('\n');
    }
    csv
}

fn plot_area(p: &PlotGeom) -> f64 {
    let [u0, v0] = p.corners_uv[0];
    let [u1, v1] = p.corners_uv[2];
    (u1 - u0) * (v1 - v0)
}

type Ring = (Vec<[f64; 2]>, Vec<[f64; 2]>);

fn polygon(world: &World, p: &PlotGeom) -> Ring {
    let layout = &world.cfg.layout;
    let en: Vec<[f64; 2]> = p
        .corners_uv
        .iter()
        .map(|c| layout.field_to_en(c[0], c[1]))
        .collect();
    let ll = en
        .iter()
        .map(|e| {
            let (lat, lon, _) = world.cfg.origin.to_wgs84(e[0], e[1], 0.0);
            [lon, lat]
        })
        .collect();
    (en, ll)
}

fn write_geojson(path: &Path, world: &World) -> Result<()> {
    let features: Vec<serde_json::Value> = world
        .plots
        .iter()
        .map(|p| {
            let (_, mut ll) = polygon(world, p);
            ll.push(ll[0]);
            // Monitored plots carry only their id (haulm's default role); sampling plots say
            // what they are.
            let props = if p.index < world.monitored {
                serde_json::json!({ "plot_id": world.plot_name(p.index) })
            } else {
                serde_json::json!({ "plot_id": world.plot_name(p.index), "role": ROLE_SAMPLING })
            };
            serde_json::json!({
                "type": "Feature",
                "properties": props,
                "geometry": { "type": "Polygon", "coordinates": [ll] },
            })
        })
        .collect();
    let fc = serde_json::json!({ "type": "FeatureCollection", "features": features });
    let text = serde_json::to_string_pretty(&fc).map_err(|e| Error::Other(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Per monitored plot that day: DM of its standing plants, and the canopy columns volume,
/// height and cover.
fn plot_truth(world: &World, states: &[PlantState]) -> Vec<PlotWeekTruth> {
    world.plots[..world.monitored]
        .iter()
        .map(|p| {
            let [u0, v0] = p.corners_uv[0];
            let [u1, v1] = p.corners_uv[2];
            let mine: Vec<(&PlantSite, &PlantState)> = world
                .sites
                .iter()
                .zip(states)
                .filter(|(s, st)| s.plot == Some(p.index) && st.dm_g > 0.0)
                .collect();
            let dm: f64 = mine.iter().map(|(_, st)| st.dm_g).sum();
            let n = mine.len().max(1) as f64;
            let planted = world
                .sites
                .iter()
                .filter(|s| s.plot == Some(p.index))
                .count()
                .max(1) as f64;
            let net_area_m2 = plot_area(p) * mine.len() as f64 / planted;
            let leaves = world.leaves_near(states, p.centre_uv[0], p.centre_uv[1], 1.6, None);
            let top = ortho_top(
                &Scene {
                    soil: &world.soil,
                    leaves,
                },
                [u0, u1, v0, v1],
                PLOT_TRUTH_CELL_M,
            )
            .closed(TRUTH_CLOSING_M);
            let (canopy_height_m, canopy_cover) = canopy_height_and_cover(&top);
            PlotWeekTruth {
                plot_id: plot_id(p.index),
                canopy_height_m,
                canopy_cover,
                dm_g: dm,
                dm_g_m2: if net_area_m2 > 0.0 {
                    dm / net_area_m2
                } else {
                    0.0
                },
                net_area_m2,
                canopy_volume_l: top.volume_l(|_, _| true),
                plants: mine.len(),
                senescence: mine.iter().map(|(_, s)| s.senescence).sum::<f64>() / n,
                blight: mine.iter().map(|(_, s)| s.blight).sum::<f64>() / n,
            }
        })
        .collect()
}

/// Canopy height above the soil below which a cell counts as bare, metres: above the
/// clods' ±5 mm.
const COVER_MIN_M: f64 = 0.02;

/// The 95th percentile of the canopy height above the soil over the cells the canopy
/// covers, metres, and the share of cells covered (height above [`COVER_MIN_M`]); 0, 0
/// for bare soil.
fn canopy_height_and_cover(top: &super::render::OrthoTop) -> (f64, f64) {
    let mut h: Vec<f64> = top
        .top
        .iter()
        .zip(&top.soil)
        .map(|(t, s)| t - s)
        .filter(|&d| d > COVER_MIN_M)
        .collect();
    let cover = h.len() as f64 / top.top.len().max(1) as f64;
    if h.is_empty() {
        return (0.0, 0.0);
    }
    let k = ((0.95 * h.len() as f64) as usize).min(h.len() - 1);
    let (_, v, _) = h.select_nth_unstable_by(k, f64::total_cmp);
    (*v, cover)
}

/// A planned destructive sample.
#[derive(Debug, Clone)]
struct SamplePlan {
    id: String,
    plot: usize,
    date: NaiveDate,
    moving: bool,
    split: &'static str,
    /// Indices into `World::sites`, adjacent in one row.
    plants: Vec<usize>,
    rng_seed: u64,
}

fn plan_samples(
    world: &World,
    blighted: &[usize],
    dates: &[NaiveDate],
    rng: &mut Rng,
) -> Vec<SamplePlan> {
    let cfg = world.cfg;
    // Dedicated sampling plots if there are any; otherwise healthy monitored plots first (a
    // blighted plot is kept intact for its series). Round robin.
    let mut pool: Vec<usize> = if world.plots.len() > world.monitored {
        (world.monitored..world.plots.len()).collect()
    } else {
        (0..cfg.plots).filter(|p| !blighted.contains(p)).collect()
    };
    if pool.is_empty() {
        pool = (0..cfg.plots).collect();
    }
    let mut taken = vec![false; world.sites.len()];
    let mut out = Vec::new();
    let mut next = rng.below(pool.len());
    for (di, &date) in dates.iter().enumerate() {
        for _ in 0..cfg.samples_per_date {
            // Find a plot with a free plant, starting at the round-robin position.
            let mut chosen = None;
            for k in 0..pool.len() {
                let p = pool[(next + k) % pool.len()];
                let free: Vec<usize> = world
                    .sites
                    .iter()
                    .enumerate()
                    .filter(|(i, s)| s.plot == Some(p) && !taken[*i])
                    .map(|(i, _)| i)
                    .collect();
                if !free.is_empty() {
                    next = (next + k + 1) % pool.len();
                    chosen = Some((p, free));
                    break;
                }
            }
            let Some((p, free)) = chosen else { break };
            let first = free[rng.below(free.len())];
            let mut plants = vec![first];
            if rng.unit() < 0.5 {
                // A second plant next to it in the same row, if still standing.
                let s = world.sites[first];
                if let Some(j) = free.iter().copied().find(|&j| {
                    let o = world.sites[j];
                    o.v == s.v && ((o.u - s.u).abs() - cfg.layout.plant_spacing_m).abs() < 1e-6
                }) {
                    plants.push(j);
                }
            }
            for &i in &plants {
                taken[i] = true;
            }
            out.push(SamplePlan {
                id: format!("S{:02}", out.len() + 1),
                plot: p,
                date,
                moving: di % 2 == 1,
                split: if di % 2 == 0 { "train" } else { "test" },
                plants,
                rng_seed: rng.next_u64(),
            });
        }
    }
    out
}

/// Render and write a sample's before/after bags; return its truth and bytes written.
fn render_sample(
    world: &World,
    s: &SamplePlan,
    gone: &[bool],
    dir: &Path,
) -> Result<(SampleTruth, u64)> {
    let cfg = world.cfg;
    let layout = &cfg.layout;
    let mut rng = Rng::new(s.rng_seed);
    let states = world.states(s.date, gone);
    let mut after_gone = gone.to_vec();
    for &i in &s.plants {
        after_gone[i] = true;
    }
    let after_states = world.states(s.date, &after_gone);
    let n = s.plants.len() as f64;
    let u_c = s.plants.iter().map(|&i| world.sites[i].u).sum::<f64>() / n;
    let v_c = world.sites[s.plants[0]].v;
    let bed = world.plots[s.plot].bed;
    let heading = if bed.is_multiple_of(2) {
        0.0
    } else {
        std::f64::consts::PI
    };
    let fwd = heading.cos();
    // Before bag: approach 2.5 m along the bed, stop over the plants, capture.
    let mut tb = Track::default();
    let (x0, y0) = (u_c + rng.gauss(0.0, 0.03), v_c + rng.gauss(0.0, 0.02));
    let accel = cfg.drive.accel_mps2;
    let cam_h = cfg.camera_height_m;
    tb.pts.push((0.0, x0 - 2.5 * fwd, y0));
    tb.drive_to(x0, y0, SPEED_MPS, accel);
    tb.wait(1.0);
    let (pose_b, roll_b, pitch_b) = stop_pose(&mut rng, x0, y0, heading, cam_h);
    let cap_b = Capture {
        t_s: tb.end_time(),
        plot: Some(s.plot),
        pose: pose_b,
        roll: roll_b,
        pitch: pitch_b,
        exposure: rng.uniform(0.85, 1.15) as f32,
        seed: rng.next_u64(),
    };
    tb.wait(1.5);
    // After bag: the robot stood while the plants were cut (moving date: it then moves on
    // tens of cm and stops again), captures, and drives off 2.5 m.
    let mut ta = Track::default();
    ta.pts.push((0.0, x0, y0));
    ta.wait(1.5);
    let (x1, y1, pose_a, roll_a, pitch_a) = if s.moving {
        let reach = match cfg.sampling.move_max_m {
            Some(m) => (0.3 * m, m),
            None if s.plants.len() > 1 => (0.12, 0.22),
            None => (0.15, 0.3),
        };
        let step = rng.uniform(reach.0, reach.1) * if rng.unit() < 0.5 { 1.0 } else { -1.0 };
        let (x1, y1) = (x0 + step, y0 + rng.gauss(0.0, 0.02));
        ta.drive_to(x1, y1, 0.3, accel);
        ta.wait(1.0);
        let (p, r, pi) = stop_pose(&mut rng, x1, y1, heading, cam_h);
        (x1, y1, p, r, pi)
    } else {
        let pc = pose_b.position();
        let p = CameraPose::looking_down(
            pc.x + rng.gauss(0.0, 0.001),
            pc.y + rng.gauss(0.0, 0.001),
            pc.z + rng.gauss(0.0, 0.0005),
            pose_b.heading() + rng.gauss(0.0, 0.0005),
            roll_b,
            pitch_b,
        );
        (x0, y0, p, roll_b, pitch_b)
    };
    let cap_a = Capture {
        t_s: ta.end_time(),
        plot: Some(s.plot),
        pose: pose_a,
        roll: roll_a,
        pitch: pitch_a,
        exposure: cap_b.exposure * (1.0 + rng.gauss(0.0, 0.03)) as f32,
        seed: rng.next_u64(),
    };
    ta.wait(1.0);
    ta.drive_to(x1 + 2.5 * fwd, y1, SPEED_MPS, accel);
    let t0b = drive_start_ns(s.date, &mut rng);
    let t0a = t0b + ((tb.end_time() + 90.0) * 1e9) as i64;
    let fb = world.render_capture(&states, &cap_b, t0b);
    let fa = world.render_capture(&after_states, &cap_a, t0a);
    let fixes_b = fixes(&tb, layout, &cfg.origin, t0b, &cfg.gnss, cam_h, &mut rng);
    let fixes_a = fixes(&ta, layout, &cfg.origin, t0a, &cfg.gnss, cam_h, &mut rng);
    let color = cfg.color_encoding.encoding();
    let name_b = format!("bags/{}_before.mcap", s.id);
    let name_a = format!("bags/{}_after.mcap", s.id);
    let bytes = write_bag(
        &dir.join(&name_b),
        std::slice::from_ref(&fb),
        &fixes_b,
        color,
    )? + write_bag(
        &dir.join(&name_a),
        std::slice::from_ref(&fa),
        &fixes_a,
        color,
    )?;
    // Truth: still scene, before minus after over the cut plants' footprint.
    let nominal_b = world.leaves_near(&states, u_c, v_c, 1.2, None);
    let nominal_a = world.leaves_near(&after_states, u_c, v_c, 1.2, None);
    let cut: Vec<u32> = s.plants.iter().map(|&i| world.sites[i].id).collect();
    let mut fp = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for l in nominal_b.iter().filter(|l| cut.contains(&l.plant)) {
        fp = [
            fp[0].min(l.centre.x - l.a),
            fp[1].max(l.centre.x + l.a),
            fp[2].min(l.centre.y - l.a),
            fp[3].max(l.centre.y + l.a),
        ];
    }
    let removed_volume_l = if fp[0].is_finite() {
        let b = [fp[0] - 0.02, fp[1] + 0.02, fp[2] - 0.02, fp[3] + 0.02];
        let top_b = ortho_top(
            &Scene {
                soil: &world.soil,
                leaves: nominal_b,
            },
            b,
            super::TRUTH_CELL_M,
        )
        .closed(TRUTH_CLOSING_M);
        let top_a = ortho_top(
            &Scene {
                soil: &world.soil,
                leaves: nominal_a,
            },
            b,
            super::TRUTH_CELL_M,
        )
        .closed(TRUTH_CLOSING_M);
        top_b.difference_l(&top_a)
    } else {
        0.0
    };
    let removed_dm_g: f64 = s.plants.iter().map(|&i| states[i].dm_g).sum();
    let removed_fresh_g: f64 = s
        .plants
        .iter()
        .map(|&i| states[i].dm_g / super::dry_matter_content(&mut rng))
        .sum();
    let truth = SampleTruth {
        sample_id: s.id.clone(),
        plot_id: world.plot_name(s.plot),
        date: s.date.to_string(),
        split: s.split.to_string(),
        moving: s.moving,
        plants_removed: s.plants.len(),
        removed_dm_g,
        removed_fresh_g,
        removed_volume_l,
        before_scan: format!("samples/{name_b}"),
        after_scan: format!("samples/{name_a}"),
        before: world.frame_truth(&cap_b, t0b),
        after: world.frame_truth(&cap_a, t0a),
    };
    Ok((truth, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Errors (east, north, up) of each fix against the track, and each fix's reported σ.
    fn fix_errors(track: &Track, fx: &[(i64, Fix)], cfg: &SimConfig) -> Vec<([f64; 3], f64)> {
        let t0 = fx[0].0;
        fx.iter()
            .map(|(t, f)| {
                let (x, y) = track.at((t - t0) as f64 * 1e-9);
                let en = cfg.layout.field_to_en(x, y);
                let got = cfg.origin.to_enu(f.lat_deg, f.lon_deg, f.alt_m);
                (
                    [got[0] - en[0], got[1] - en[1], got[2] - cfg.camera_height_m],
                    f.covariance[0].sqrt(),
                )
            })
            .collect()
    }

    fn autocorrelation(x: &[f64], lag: usize) -> f64 {
        let n = x.len() - lag;
        let m = x.iter().sum::<f64>() / x.len() as f64;
        let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64;
        (0..n).map(|i| (x[i] - m) * (x[i + lag] - m)).sum::<f64>() / n as f64 / var
    }

    /// A long back-and-forth drive along a 20 m bed.
    fn long_track() -> Track {
        let mut t = Track::default();
        t.pts.push((0.0, 0.0, 0.75));
        for k in 0..300 {
            let x = if k % 2 == 0 { 20.0 } else { 0.0 };
            t.go_to(x, 0.75, SPEED_MPS);
            t.wait(5.0);
        }
        t
    }

    #[test]
    fn gauss_markov_fixes_have_the_configured_sigma_and_correlation_time() {
        let cfg = SimConfig {
            gnss: GnssNoise {
                model: GnssModel::GaussMarkov,
                sigma_m: 0.015,
                tau_s: 30.0,
            },
            ..SimConfig::default()
        };
        let track = long_track();
        // ~11,500 s of drive: ~190 correlation times per axis, so σ is known to ~5 %.
        assert!(track.end_time() > 10_000.0, "{}", track.end_time());
        let mut rng = Rng::new(42);
        let fx = fixes(
            &track,
            &cfg.layout,
            &cfg.origin,
            0,
            &cfg.gnss,
            1.7,
            &mut rng,
        );
        let err = fix_errors(&track, &fx, &cfg);
        for axis in 0..2 {
            let e: Vec<f64> = err.iter().map(|(e, _)| e[axis]).collect();
            let sd = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
            assert!((sd - 0.015).abs() < 0.0015, "axis {axis}: σ {sd}");
            // exp(−lag/τ): 0.1 s → 0.9967, 30 s → 0.368, 150 s → 0.0067.
            let r1 = autocorrelation(&e, 1);
            let r30 = autocorrelation(&e, 300);
            let r150 = autocorrelation(&e, 1500);
            assert!(r1 > 0.99, "axis {axis}: lag 0.1 s {r1}");
            assert!(
                (r30 - (-1f64).exp()).abs() < 0.1,
                "axis {axis}: lag 30 s {r30}"
            );
            assert!(r150.abs() < 0.12, "axis {axis}: lag 150 s {r150}");
        }
        let up: Vec<f64> = err.iter().map(|(e, _)| e[2]).collect();
        let sd_up = (up.iter().map(|v| v * v).sum::<f64>() / up.len() as f64).sqrt();
        assert!((sd_up - 0.03).abs() < 0.004, "vertical σ {sd_up}");
        // The covariance tells the truth: every fix reports σ = 1.5 cm, status RTK.
        assert!(err.iter().all(|(_, s)| (s - 0.015).abs() < 1e-12));
        assert!(fx.iter().all(|(_, f)| f.status == 2));

        // The demo's white noise: no correlation from one fix to the next.
        let white = SimConfig::default();
        let fx = fixes(
            &track,
            &white.layout,
            &white.origin,
            0,
            &white.gnss,
            1.7,
            &mut rng,
        );
        let e: Vec<f64> = fix_errors(&track, &fx, &white)
            .iter()
            .map(|(e, _)| e[0])
            .collect();
        assert!(autocorrelation(&e, 1).abs() < 0.05);
    }

    /// A drive over six plots with `drive`.
    fn stop_and_go_drive(drive: DriveParams) -> (FieldLayout, Vec<PlotGeom>, Track, Vec<Capture>) {
        let layout = FieldLayout::default();
        let plots = layout.plots(6);
        let mut rng = Rng::new(7);
        let (track, caps) = plan_drive(
            &layout,
            &drive,
            1.7,
            &plots,
            &mut rng,
            &|r| 1 + r.below(3),
            1.0,
        );
        (layout, plots, track, caps)
    }

    #[test]
    fn stop_and_go_frames_stand_still_within_the_offset_of_plot_centres() {
        let drive = DriveParams {
            accel_mps2: 0.3,
            settle_s: 2.0,
            linger_s: 0.5,
            frame_offset_max_m: 0.35,
            turn_run_out_m: 0.25,
        };
        let (layout, plots, track, caps) = stop_and_go_drive(drive);
        assert!(caps.len() >= 6);
        let mut off_max: f64 = 0.0;
        for c in &caps {
            let p = &plots[c.plot.expect("plot")];
            let pos = c.pose.position();
            let along = pos.x - p.centre_uv[0];
            off_max = off_max.max(along.abs());
            assert!(
                along.abs() <= 0.35 + 1e-9,
                "frame {along} m from the plot centre"
            );
            assert!((pos.y - layout.bed_centre_v(p.bed as i32)).abs() < 0.05);
            // Standing: the track does not move from 2 s before the capture to after it.
            let (a, b) = (track.at(c.t_s - 1.9), track.at(c.t_s + 0.3));
            let (x, y) = track.at(c.t_s);
            for q in [a, b] {
                assert!((q.0 - x).hypot(q.1 - y) < 1e-9, "moving at a capture");
            }
            assert!((x - pos.x).hypot(y - pos.y) < 1e-9);
        }
        assert!(off_max > 0.2, "offsets reach only {off_max} m");
        // Speed and acceleration stay within the robot's: ≤ 0.6 m/s, and along the rows
        // (the U-turns are driven at a constant 0.4 m/s) speed changes at 0.3 m/s², never
        // in a jump (an instant stop would read 0.6/0.05 = 12 m/s²).
        let dt = 0.05;
        let in_rows = |p: (f64, f64)| {
            p.0 > layout.headland_m && p.0 < layout.headland_m + layout.row_length_m()
        };
        let mut v_prev: Option<f64> = None;
        let mut t = 0.0;
        let mut accel_max: f64 = 0.0;
        while t + dt < track.end_time() {
            let (a, b) = (track.at(t), track.at(t + dt));
            let v = (b.0 - a.0).hypot(b.1 - a.1) / dt;
            assert!(v <= SPEED_MPS + 1e-6, "speed {v} at {t}");
            if in_rows(a) && in_rows(b) {
                if let Some(vp) = v_prev {
                    accel_max = accel_max.max((v - vp).abs() / dt);
                }
                v_prev = Some(v);
            } else {
                v_prev = None;
            }
            t += dt;
        }
        assert!(
            (0.15..0.66).contains(&accel_max),
            "largest speed change {accel_max} m/s²"
        );
    }

    /// Path length of the track from `t` back to where it was `back_m` metres of path
    /// earlier; returns that point.
    fn point_back(track: &Track, t: f64, back_m: f64) -> (f64, f64) {
        let (mut s, mut tt) = (0.0, t);
        let mut q = track.at(t);
        while s < back_m && tt > 0.0 {
            tt -= 0.02;
            let p = track.at(tt);
            s += (p.0 - q.0).hypot(p.1 - q.1);
            q = p;
        }
        q
    }

    #[test]
    fn short_headlands_put_the_turn_inside_the_heading_baseline_of_the_first_plot() {
        // The bag reader takes the arrival direction from up to 2 m of track before a stop.
        for (run_out, curved) in [(1.5, false), (0.25, true)] {
            let drive = DriveParams {
                turn_run_out_m: run_out,
                ..DriveParams::default()
            };
            let (layout, plots, track, caps) = stop_and_go_drive(drive);
            // The first capture in bed 1 (the return bed) comes right after the U-turn.
            let c = caps
                .iter()
                .find(|c| plots[c.plot.expect("plot")].bed == 1)
                .expect("bed 1");
            let q = point_back(&track, c.t_s, 2.0);
            let off = (q.1 - layout.bed_centre_v(1)).abs();
            if curved {
                assert!(
                    off > 0.1,
                    "run-out {run_out}: 2 m back only {off} m off the line"
                );
            } else {
                assert!(
                    off < 0.05,
                    "run-out {run_out}: 2 m back {off} m off the line"
                );
            }
        }
    }

    #[test]
    fn blight_kinds_act_as_their_names_say() {
        let cfg = SimConfig {
            plots: 4,
            weeks: 12,
            blight_kinds: vec![
                BlightKind::Browning,
                BlightKind::Wilting,
                BlightKind::Defoliation,
            ],
            ..SimConfig::default()
        };
        let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
        let (world, plan) = build_world(&cfg, &mut rng);
        assert_eq!(plan.len(), 3);
        let weeks: Vec<usize> = plan.iter().map(|b| b.1).collect();
        assert!(weeks.windows(2).all(|w| w[0] < w[1]), "onsets {weeks:?}");
        let healthy = (0..4)
            .find(|p| plan.iter().all(|b| b.0 != *p))
            .expect("healthy");
        let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
        let none = vec![false; world.sites.len()];
        let at = |w: usize| plot_truth(&world, &world.states(week_date(w), &none));
        for &(p, w, kind) in &plan {
            let (before, after) = (at(w - 1), at((w + 2).min(cfg.weeks - 1)));
            let (b, a) = (&before[p], &after[p]);
            let (hb, ha) = (&before[healthy], &after[healthy]);
            eprintln!(
                "{kind:?} week {w}: height {:.3} → {:.3} m (healthy {:.3} → {:.3}), cover {:.3} → \
                 {:.3} (healthy {:.3} → {:.3}), dm {:.0} → {:.0} g (healthy {:.0} → {:.0})",
                b.canopy_height_m,
                a.canopy_height_m,
                hb.canopy_height_m,
                ha.canopy_height_m,
                b.canopy_cover,
                a.canopy_cover,
                hb.canopy_cover,
                ha.canopy_cover,
                b.dm_g,
                a.dm_g,
                hb.dm_g,
                ha.dm_g
            );
            // A healthy plot keeps its canopy height and cover over the same weeks.
            assert!(ha.canopy_height_m > 0.95 * hb.canopy_height_m);
            assert!(ha.canopy_cover > 0.97 * hb.canopy_cover);
            // Blight of every kind costs dry matter against the healthy plot.
            assert!(a.dm_g / b.dm_g < 0.9 * ha.dm_g / hb.dm_g, "{kind:?}: DM");
            match kind {
                BlightKind::Wilting => {
                    assert!(
                        a.canopy_height_m < 0.8 * b.canopy_height_m,
                        "wilting height"
                    );
                }
                BlightKind::Defoliation => {
                    assert!(a.canopy_cover < b.canopy_cover - 0.2, "defoliation cover");
                    assert!(
                        a.canopy_height_m > 0.9 * b.canopy_height_m,
                        "defoliation height"
                    );
                }
                BlightKind::Browning => {
                    assert!(
                        a.canopy_height_m > 0.9 * b.canopy_height_m,
                        "browning height"
                    );
                    assert!(a.blight > 0.5);
                }
            }
        }
    }

    #[test]
    fn the_camera_height_sets_the_soil_depth_and_the_gnss_altitude() {
        for h in [1.1, 2.0] {
            let cfg = SimConfig {
                plots: 1,
                camera_height_m: h,
                ..SimConfig::default()
            };
            let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
            let (world, _) = build_world(&cfg, &mut rng);
            let (track, caps) = plan_drive(
                &cfg.layout,
                &cfg.drive,
                h,
                &world.plots,
                &mut rng,
                &|_| 1,
                1.0,
            );
            let none = vec![false; world.sites.len()];
            let bare = world.states(cfg.reference_date, &none);
            let f = world.render_capture(&bare, &caps[0], 0);
            let mut d: Vec<f32> = f
                .depth
                .metres
                .iter()
                .copied()
                .filter(|z| z.is_finite())
                .collect();
            assert!(d.len() > 300_000, "{} valid", d.len());
            let k = d.len() / 2;
            let (_, med, _) = d.select_nth_unstable_by(k, f32::total_cmp);
            // Ridges stand ±8 cm around the mean soil the height is measured from.
            assert!(
                (*med as f64 - h).abs() < 0.03,
                "camera {h} m: soil median {med} m"
            );
            let t = world.frame_truth(&caps[0], 0);
            assert!((t.up_m - h).abs() < 0.06, "truth up {}", t.up_m);
            let fx = fixes(&track, &cfg.layout, &cfg.origin, 0, &cfg.gnss, h, &mut rng);
            let mean_up = fx
                .iter()
                .map(|(_, f)| cfg.origin.to_enu(f.lat_deg, f.lon_deg, f.alt_m)[2])
                .sum::<f64>()
                / fx.len() as f64;
            assert!((mean_up - h).abs() < 0.01, "GNSS up {mean_up}");
        }
    }

    #[test]
    fn samples_on_sampling_plots_cut_one_or_two_adjacent_plants_there_only() {
        let cfg = SimConfig {
            plots: 3,
            weeks: 12,
            samples_per_date: 3,
            sampling: SamplingParams {
                sampling_plots: 4,
                dates: 4,
                ..SamplingParams::default()
            },
            ..SimConfig::default()
        };
        let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
        let (world, blight) = build_world(&cfg, &mut rng);
        assert_eq!(world.plots.len(), 7);
        let blighted: Vec<usize> = blight.iter().map(|b| b.0).collect();
        assert!(blighted.iter().all(|&p| p < 3));
        let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
        let dates = sampling_dates(&cfg, &week_date);
        assert_eq!(dates.len(), 4);
        assert!(
            dates.windows(2).all(|d| (d[1] - d[0]).num_days() >= 14),
            "{dates:?}"
        );
        let plan = plan_samples(&world, &blighted, &dates, &mut rng);
        assert_eq!(plan.len(), 12);
        let mut twos = 0;
        for s in &plan {
            assert!(s.plot >= 3, "{} cut in a monitored plot", s.id);
            assert!(world.plot_name(s.plot).starts_with('X'));
            assert!((1..=2).contains(&s.plants.len()));
            for &i in &s.plants {
                assert_eq!(world.sites[i].plot, Some(s.plot));
            }
            if let [a, b] = s.plants[..] {
                twos += 1;
                let (a, b) = (world.sites[a], world.sites[b]);
                assert_eq!(a.v, b.v, "same row");
                assert!(((a.u - b.u).abs() - cfg.layout.plant_spacing_m).abs() < 1e-9);
            }
        }
        assert!(twos > 0 && twos < plan.len(), "{twos} two-plant samples");
        // No drive stops at a sampling plot.
        let monitored = world.plots[..3].to_vec();
        let (_, caps) = plan_drive(
            &cfg.layout,
            &cfg.drive,
            1.7,
            &monitored,
            &mut rng,
            &|r| 1 + r.below(2),
            1.0,
        );
        assert!(caps.iter().all(|c| c.plot.is_some_and(|p| p < 3)));
        // The sheet without the plants column is what the sample reader accepts.
        let truths: Vec<SampleTruth> = plan
            .iter()
            .map(|s| SampleTruth {
                sample_id: s.id.clone(),
                plot_id: world.plot_name(s.plot),
                date: s.date.to_string(),
                split: s.split.to_string(),
                moving: s.moving,
                plants_removed: s.plants.len(),
                removed_dm_g: 60.0,
                removed_fresh_g: 500.0,
                removed_volume_l: 1.0,
                before_scan: format!("samples/bags/{}_before.mcap", s.id),
                after_scan: format!("samples/bags/{}_after.mcap", s.id),
                before: world.frame_truth(&caps[0], 0),
                after: world.frame_truth(&caps[0], 0),
            })
            .collect();
        let sheet = samples_sheet(&truths, false);
        assert!(sheet.starts_with(
            "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split\n"
        ));
        let rows = crate::calibration::samples::parse(&sheet, Path::new("/s"))
            .unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(rows.len(), 12);
        assert!(
            rows.iter()
                .all(|r| r.plants == 1 && r.plot_id.starts_with('X'))
        );
        let with =
            crate::calibration::samples::parse(&samples_sheet(&truths, true), Path::new("/s"))
                .unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(
            with.iter().map(|r| r.plants as usize).collect::<Vec<_>>(),
            plan.iter().map(|s| s.plants.len()).collect::<Vec<_>>()
        );
    }
}
