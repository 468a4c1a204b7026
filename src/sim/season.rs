//! A simulated season: weekly serpentine drives, destructive samples, and everything they
//! produce in a season directory.
//!
//! # Method
//!
//! - **Calendar.** Planting, a bare-soil reference drive before emergence, then one drive a
//!   week. Destructive sampling on two dates five days apart late in the season (as the
//!   report's 11 and 16 August): the first stationary (train), the second with the robot
//!   moving between the before and after frames (test). One plot catches blight from an
//!   onset week on.
//! - **A drive.** The robot follows each bed's centre line (serpentine: heading flips between
//!   beds, with a U-turn on the headland), stops over each plot, and captures one to three
//!   frames while standing. Stops are off by a few cm along and across the bed; the camera
//!   is ~1.7 m up with roll/pitch/yaw jitter of ~0.5–1°. GNSS fixes at 10 Hz cover the whole
//!   drive with RTK-like noise (σ ≈ 1.2 cm, status 2, now and then 0 with σ ≈ 2.5 cm) so the
//!   heading can be derived from the track before and after each stop. The GNSS antenna is
//!   taken to sit on the camera.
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
use super::plant::{GrowthParams, PlantState, PlantTraits, Wind};
use super::render::{CameraPose, Scene, Sensor, ortho_top, render};
use super::rng::Rng;
use super::truth::{
    BlightTruth, DriveTruth, FrameTruth, PlotTruth, PlotWeekTruth, SampleTruth, Truth, WeekTruth,
};
use super::{CAMERA_HEIGHT_M, TRUTH_CLOSING_M, default_origin, scene_leaves, sim_intrinsics};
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
/// Leaves of plants farther than this from the camera (horizontally) cannot be in view.
const VIEW_RADIUS_M: f64 = 2.3;

/// What season to simulate. The default is the demo season.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of everything random. Default 1.
    pub seed: u64,
    /// Number of plots. Default 6.
    pub plots: usize,
    /// Number of weekly drives. Default 10.
    pub weeks: usize,
    /// Destructive samples on each of the two sampling dates. Default 3.
    pub samples_per_date: usize,
    /// Field layout.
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
    /// Plots that catch blight. Default 1.
    pub blighted_plots: usize,
    /// Stereo noise and missing depth on. Default true.
    pub noise: bool,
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
            noise: true,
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
fn stop_pose(rng: &mut Rng, x: f64, y: f64, heading: f64) -> (CameraPose, f64, f64) {
    let roll = rng.gauss(0.0, 0.010);
    let pitch = rng.gauss(0.0, 0.010);
    let pose = CameraPose::looking_down(
        x,
        y,
        CAMERA_HEIGHT_M + rng.gauss(0.0, 0.015),
        heading + rng.gauss(0.0, 0.010),
        roll,
        pitch,
    );
    (pose, roll, pitch)
}

/// A serpentine drive over all plots, `frames(plot)` captures at each.
fn plan_drive(
    layout: &FieldLayout,
    plots: &[PlotGeom],
    rng: &mut Rng,
    frames_per_plot: &dyn Fn(&mut Rng) -> usize,
    exposure: f32,
) -> (Track, Vec<Capture>) {
    let beds = plots.iter().map(|p| p.bed).max().map_or(0, |b| b + 1);
    let u_lo = layout.headland_m - 1.5;
    let u_hi = layout.headland_m + layout.row_length_m() + 1.5;
    let mut track = Track::default();
    let mut caps = Vec::new();
    for bed in 0..beds {
        let v = layout.bed_centre_v(bed as i32);
        let outbound = bed.is_multiple_of(2);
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
            // RTK-guided robots hold the line to ~1 cm and stop within a few cm.
            let x = p.centre_uv[0] + rng.gauss(0.0, 0.04);
            let y = v + rng.gauss(0.0, 0.01);
            track.go_to(x, y, SPEED_MPS);
            track.wait(0.6);
            let (pose, roll, pitch) = stop_pose(rng, x, y, heading);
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
            track.wait(0.9 * n as f64 + 0.6);
        }
        track.go_to(u_end, v + rng.gauss(0.0, 0.02), SPEED_MPS);
    }
    track.wait(1.0);
    (track, caps)
}

/// GNSS fixes along a track, 10 Hz, RTK-like.
fn fixes(
    track: &Track,
    layout: &FieldLayout,
    origin: &LocalFrame,
    t0_ns: i64,
    rng: &mut Rng,
) -> Vec<(i64, Fix)> {
    let n = (track.end_time() / FIX_DT_S).floor() as usize + 1;
    let mut status = 2i8;
    (0..n)
        .map(|i| {
            let t = i as f64 * FIX_DT_S;
            // Status changes at most once a second: RTK fixed (2), sometimes plain (0).
            if i % 10 == 0 {
                status = if rng.unit() < 0.9 { 2 } else { 0 };
            }
            let sigma = if status == 2 { 0.012 } else { 0.025 };
            let (x, y) = track.at(t);
            let en = layout.field_to_en(x, y);
            let (lat, lon, alt) = origin.to_wgs84(
                en[0] + rng.gauss(0.0, sigma),
                en[1] + rng.gauss(0.0, sigma),
                CAMERA_HEIGHT_M + rng.gauss(0.0, 2.0 * sigma),
            );
            let s2 = sigma * sigma;
            (
                t0_ns + (t * 1e9).round() as i64,
                Fix {
                    lat_deg: lat,
                    lon_deg: lon,
                    alt_m: alt,
                    status,
                    covariance: [s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, 4.0 * s2],
                    covariance_type: 2,
                },
            )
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
    /// Day (after planting) of blight onset per plot.
    blight_day: Vec<Option<f64>>,
}

impl World<'_> {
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
                    let bd = s.plot.and_then(|p| self.blight_day[p]);
                    PlantState::on_day(&self.cfg.growth, t, d, bd)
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
        let r = render(
            &Scene {
                soil: &self.soil,
                leaves,
            },
            &c.pose,
            &self.k,
            &sensor,
            c.seed,
        );
        Frame {
            stamp_ns: t0_ns + (c.t_s * 1e9).round() as i64,
            color: r.color,
            depth: r.depth,
            intrinsics: self.k,
            depth_encoding: DepthEncoding::Float32Metres,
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
            plot_id: c.plot.map(plot_id),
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
fn write_bag(path: &Path, frames: &[Frame], fixes: &[(i64, Fix)]) -> Result<u64> {
    let mut w = BagWriter::create(path, &Topics::default())?;
    let mut fi = 0;
    for f in frames {
        while fi < fixes.len() && fixes[fi].0 <= f.stamp_ns {
            w.write_fix(fixes[fi].0, &fixes[fi].1)?;
            fi += 1;
        }
        w.write_frame(f, ColorEncoding::Bgr8)?;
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

/// [`simulate_season`], calling `progress(what)` after each bag.
///
/// # Errors
/// As [`simulate_season`].
pub fn simulate_season_with(
    out: &Path,
    cfg: &SimConfig,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<SimSummary> {
    if cfg.plots == 0 {
        return Err(Error::Other("simulate: --plots must be at least 1".into()));
    }
    let layout = &cfg.layout;
    let plots = layout.plots(cfg.plots);
    let sites = layout.plants(cfg.plots);
    let traits: Vec<PlantTraits> = sites
        .iter()
        .map(|s| PlantTraits::draw(&cfg.growth, cfg.seed, s.id))
        .collect();
    let mut rng = Rng::fork(cfg.seed, &[0x5EA5]);
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    // Blight: plots drawn at random, onset a few days before week ~40 % of the season.
    let onset_week = ((0.4 * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
    let mut order: Vec<usize> = (0..cfg.plots).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let n_blight = cfg
        .blighted_plots
        .min(cfg.plots.saturating_sub(1).max(1).min(cfg.plots));
    let blighted: Vec<usize> = order[..n_blight.min(order.len())].to_vec();
    let onset_date = week_date(onset_week) - Duration::days(4);
    let mut blight_day = vec![None; cfg.plots];
    for &p in &blighted {
        blight_day[p] = Some((onset_date - cfg.planting_date).num_days() as f64);
    }
    let extent = layout.extent(cfg.plots);
    let soil = Soil::new(layout, extent, cfg.seed ^ 0x501_u64);
    let world = World {
        cfg,
        plots: plots.clone(),
        sites,
        traits,
        soil,
        k: sim_intrinsics(),
        blight_day,
    };
    let bags = out.join("bags");
    let sample_dir = out.join("samples");
    let sample_bags = sample_dir.join("bags");
    for d in [out, &bags, &sample_dir, &sample_bags] {
        create_dir(d)?;
    }
    write_geojson(&out.join("plots.geojson"), &world)?;

    // Sampling plan: which plants are cut when.
    let sample_week = ((0.7 * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
    let sample_dates = [
        week_date(sample_week) + Duration::days(1),
        week_date(sample_week) + Duration::days(6),
    ];
    let plan = plan_samples(&world, &blighted, &sample_dates, &mut rng);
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
    // written in parallel.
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
        let (track, caps) = plan_drive(layout, &plots, &mut rng, per_plot, exposure as f32);
        let t0_ns = drive_start_ns(date, &mut rng);
        let fixes = fixes(&track, layout, &cfg.origin, t0_ns, &mut rng);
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
            let bytes = write_bag(&out.join(&d.name), &frames, &d.fixes)?;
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
    let mut samples = Vec::new();
    let mut csv = String::from(
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split,plants\n",
    );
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
    for r in sample_results {
        let (t, bytes) = r?;
        bag_bytes += bytes;
        n_frames += 2;
        csv.push_str(&format!(
            "{},{},{},{:.1},{:.1},{},{},{},{}\n",
            t.sample_id,
            t.plot_id,
            t.date,
            t.removed_fresh_g,
            t.removed_dm_g,
            t.before_scan.trim_start_matches("samples/"),
            t.after_scan.trim_start_matches("samples/"),
            t.split,
            t.plants_removed
        ));
        samples.push(t);
    }
    let csv_path = sample_dir.join("samples.csv");
    std::fs::write(&csv_path, csv).map_err(|e| Error::io(&csv_path, e))?;

    let truth = Truth {
        version: 1,
        seed: cfg.seed,
        origin: cfg.origin,
        row_azimuth_rad: layout.row_azimuth_rad,
        planting_date: cfg.planting_date.to_string(),
        camera: world.k,
        plots: plots
            .iter()
            .map(|p| {
                let (en, ll) = polygon(&world, p);
                PlotTruth {
                    plot_id: plot_id(p.index),
                    bed: p.bed,
                    area_m2: plot_area(p),
                    plants: world
                        .sites
                        .iter()
                        .filter(|s| s.plot == Some(p.index))
                        .count(),
                    polygon_en: en,
                    polygon_lonlat: ll,
                    blight_onset: blighted.contains(&p.index).then(|| onset_date.to_string()),
                }
            })
            .collect(),
        blight: blighted
            .iter()
            .map(|&p| BlightTruth {
                plot_id: plot_id(p),
                onset_date: onset_date.to_string(),
                onset_week,
            })
            .collect(),
        reference: reference.unwrap_or(DriveTruth {
            date: cfg.reference_date.to_string(),
            bag: String::new(),
            frames: Vec::new(),
        }),
        weeks,
        samples,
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
            serde_json::json!({
                "type": "Feature",
                "properties": { "plot_id": plot_id(p.index) },
                "geometry": { "type": "Polygon", "coordinates": [ll] },
            })
        })
        .collect();
    let fc = serde_json::json!({ "type": "FeatureCollection", "features": features });
    let text = serde_json::to_string_pretty(&fc).map_err(|e| Error::Other(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Per plot that day: DM of its standing plants, and the canopy columns volume.
fn plot_truth(world: &World, states: &[PlantState]) -> Vec<PlotWeekTruth> {
    world
        .plots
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
            PlotWeekTruth {
                plot_id: plot_id(p.index),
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
    dates: &[NaiveDate; 2],
    rng: &mut Rng,
) -> Vec<SamplePlan> {
    let cfg = world.cfg;
    // Healthy plots first (a blighted plot is kept intact for its series), round robin.
    let mut pool: Vec<usize> = (0..cfg.plots).filter(|p| !blighted.contains(p)).collect();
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
                moving: di == 1,
                split: if di == 0 { "train" } else { "test" },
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
    tb.pts.push((0.0, x0 - 2.5 * fwd, y0));
    tb.go_to(x0, y0, SPEED_MPS);
    tb.wait(1.0);
    let (pose_b, roll_b, pitch_b) = stop_pose(&mut rng, x0, y0, heading);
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
        let reach = if s.plants.len() > 1 {
            (0.12, 0.22)
        } else {
            (0.15, 0.3)
        };
        let step = rng.uniform(reach.0, reach.1) * if rng.unit() < 0.5 { 1.0 } else { -1.0 };
        let (x1, y1) = (x0 + step, y0 + rng.gauss(0.0, 0.02));
        ta.go_to(x1, y1, 0.3);
        ta.wait(1.0);
        let (p, r, pi) = stop_pose(&mut rng, x1, y1, heading);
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
    ta.go_to(x1 + 2.5 * fwd, y1, SPEED_MPS);
    let t0b = drive_start_ns(s.date, &mut rng);
    let t0a = t0b + ((tb.end_time() + 90.0) * 1e9) as i64;
    let fb = world.render_capture(&states, &cap_b, t0b);
    let fa = world.render_capture(&after_states, &cap_a, t0a);
    let fixes_b = fixes(&tb, layout, &cfg.origin, t0b, &mut rng);
    let fixes_a = fixes(&ta, layout, &cfg.origin, t0a, &mut rng);
    let name_b = format!("bags/{}_before.mcap", s.id);
    let name_a = format!("bags/{}_after.mcap", s.id);
    let bytes = write_bag(&dir.join(&name_b), std::slice::from_ref(&fb), &fixes_b)?
        + write_bag(&dir.join(&name_a), std::slice::from_ref(&fa), &fixes_a)?;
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
        plot_id: plot_id(s.plot),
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
