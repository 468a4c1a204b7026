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
//! # Modules
//!
//! | module | job |
//! |---|---|
//! | `config` | [`SimConfig`] and its parts, with their defaults; [`validate`] |
//! | `world` | the static world (layout, plants, soil, blight plan) and its state on a day: plant states, a rendered capture, its true pose |
//! | `drive` | the robot's track, stops and captures; the season's drives planned in date order |
//! | `gnss` | the fixes along a track: white or Gauss–Markov noise |
//! | `samples` | sampling dates, which plants are cut when, each sample's bags and truth |
//! | `plots` | plot ids, roles and polygons; a plot's truth on a day |
//! | `files` | the bags in stamp order, `plots.geojson`, the sample sheets |
//!
//! The world, the samples' plan and the drives draw from one stream, in that order; each
//! frame and sample then renders from a seed of its own, so a seed gives the same bags
//! whatever the thread count.
//!
//! # Failure modes
//!
//! Only I/O: a directory or bag that cannot be written gives [`crate::Error::Io`] or
//! [`crate::Error::Bag`] naming the file.

mod config;
mod drive;
mod files;
mod gnss;
mod plots;
mod samples;
mod world;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use chrono::{Duration, NaiveDate};
use rayon::prelude::*;

use super::rng::Rng;
use super::truth::{
    BlightTruth, DriveTruth, FrameTruth, PlotWeekTruth, SampleTruth, Truth, WeekTruth,
};
use crate::Result;
use crate::frame::Frame;
use drive::plan_drives;
use files::{create_dir, write_bag, write_geojson, write_sheets};
use plots::{plot_truth, plot_truths};
use samples::{plan_samples, render_sample, sampling_dates};
use world::{build_world, onset_date};

pub use config::{
    BagColor, DriveParams, GnssModel, GnssNoise, SamplingParams, SimConfig, validate,
};
pub use gnss::gauss_markov;
pub use plots::{ROLE_MONITORED, ROLE_SAMPLING, plot_id, sampling_plot_id};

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
    let drives = plan_drives(cfg, &monitored, &mut rng);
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
    let sheet_dates = write_sheets(&sample_dir, &samples, &cfg.sampling)?;

    let truth = Truth {
        version: 1,
        seed: cfg.seed,
        origin: cfg.origin,
        row_azimuth_rad: layout.row_azimuth_rad,
        planting_date: cfg.planting_date.to_string(),
        camera: world.k,
        plots: plot_truths(&world, &blight_plan),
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
