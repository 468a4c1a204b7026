//! The robot's drives: a serpentine track over the beds with its stops and captures, and
//! the season's drives (the reference and the weeks) planned from one random stream.

use chrono::{Duration, NaiveDate, NaiveTime};

use super::config::{DriveParams, SimConfig};
use super::gnss::fixes;
use crate::bag::write::Fix;
use crate::sim::field::{FieldLayout, PlotGeom};
use crate::sim::render::CameraPose;
use crate::sim::rng::Rng;

/// Robot speed along a bed, m/s.
pub(super) const SPEED_MPS: f64 = 0.6;
/// Robot speed in headland turns, m/s.
const TURN_SPEED_MPS: f64 = 0.4;
/// Sampling interval of accelerating and decelerating legs of a track, s.
const TRACK_DT_S: f64 = 0.05;

/// The robot's track: waypoints with times (s from the drive start), plus captures.
#[derive(Debug, Clone, Default)]
pub(super) struct Track {
    /// (t, x, y) in the field frame; consecutive equal points are a stop.
    pub(super) pts: Vec<(f64, f64, f64)>,
}

impl Track {
    pub(super) fn end_time(&self) -> f64 {
        self.pts.last().map_or(0.0, |p| p.0)
    }
    pub(super) fn last(&self) -> (f64, f64) {
        self.pts.last().map_or((0.0, 0.0), |p| (p.1, p.2))
    }
    pub(super) fn go_to(&mut self, x: f64, y: f64, speed: f64) {
        let (t, x0, y0) = *self.pts.last().unwrap_or(&(0.0, x, y));
        let d = ((x - x0).powi(2) + (y - y0).powi(2)).sqrt();
        self.pts.push((t + d / speed, x, y));
    }
    /// Drive from rest to rest: accelerate at `accel`, cruise at `speed`, decelerate (a
    /// triangle profile when the leg is short); `accel <= 0` is [`Self::go_to`].
    pub(super) fn drive_to(&mut self, x: f64, y: f64, speed: f64, accel: f64) {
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
    pub(super) fn wait(&mut self, s: f64) {
        let (t, x, y) = *self.pts.last().unwrap_or(&(0.0, 0.0, 0.0));
        self.pts.push((t + s, x, y));
    }
    pub(super) fn at(&self, t: f64) -> (f64, f64) {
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
pub(super) struct Capture {
    pub(super) t_s: f64,
    pub(super) plot: Option<usize>,
    pub(super) pose: CameraPose,
    pub(super) roll: f64,
    pub(super) pitch: f64,
    pub(super) exposure: f32,
    pub(super) seed: u64,
}

/// Camera pose for a stop at (x, y) facing `heading` (field yaw), with mounting and terrain
/// jitter.
pub(super) fn stop_pose(
    rng: &mut Rng,
    x: f64,
    y: f64,
    heading: f64,
    camera_h: f64,
) -> (CameraPose, f64, f64) {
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
pub(super) fn plan_drive(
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

pub(super) fn drive_start_ns(date: NaiveDate, rng: &mut Rng) -> i64 {
    let t = NaiveTime::from_hms_opt(9, 0, 0).unwrap_or_default();
    let dt = date
        .and_time(t)
        .and_utc()
        .timestamp_nanos_opt()
        .unwrap_or(0);
    dt + (rng.uniform(0.0, 3600.0) * 1e9) as i64
}

/// One drive of the season, planned: its date, bag name, captures, start stamp, fixes and
/// exposure.
pub(super) struct DrivePlan {
    pub(super) date: NaiveDate,
    pub(super) name: String,
    pub(super) caps: Vec<Capture>,
    pub(super) t0_ns: i64,
    pub(super) fixes: Vec<(i64, Fix)>,
    pub(super) exposure: f64,
}

/// The reference drive and the weekly ones over the `monitored` plots, in date order, each
/// drawn from `rng` in turn.
pub(super) fn plan_drives(
    cfg: &SimConfig,
    monitored: &[PlotGeom],
    rng: &mut Rng,
) -> Vec<DrivePlan> {
    let layout = &cfg.layout;
    let cam_h = cfg.camera_height_m;
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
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
            monitored,
            rng,
            per_plot,
            exposure as f32,
        );
        let t0_ns = drive_start_ns(date, rng);
        let fixes = fixes(&track, layout, &cfg.origin, t0_ns, &cfg.gnss, cam_h, rng);
        drives.push(DrivePlan {
            date,
            name,
            caps,
            t0_ns,
            fixes,
            exposure,
        });
    }
    drives
}
