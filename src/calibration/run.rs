//! One `calibrate` against the archive: samples → change clouds → search → fit → version.
//!
//! # Method
//!
//! 1. Load the stored samples; drop the ones the user excludes (each with its reason).
//! 2. Assign train/test: `--test-date D` holds out the samples of date D, `--test-from D`
//!    those on or after D; without either, the sheet's `split` column decides and samples
//!    without one train.
//! 3. Per sample, in parallel: the before bag's first frame and the after bag's frame nearest
//!    to it (GNSS, for a robot that moved; the first one otherwise) go through the pipeline up
//!    to the change cloud, once ([`super::measure`]). A sample whose pipeline fails is
//!    excluded with the pipeline's reason, and the run says so.
//! 4. The search, the fit and the test ([`super::model`]); the footprint of every sample under
//!    the chosen segmentation; one transaction stores the version, its sample rows and the
//!    footprints.
//!
//! # Failure modes
//!
//! An unknown `--exclude` id, fewer than 3 training samples, equal volumes, a falling line:
//! [`Error::Calibration`], nothing stored.

use std::path::PathBuf;
use std::time::Instant;

use chrono::NaiveDate;
use rayon::prelude::*;
use rusqlite::params;
use serde::{Deserialize, Serialize};

use super::measure::{self, SampleCloud};
use super::model::{self, Observation, Role};
use super::search::{self, SearchParams};
use super::store::{self, Footprint, StoredSample};
use super::{CalibrationVersion, Excluded};
use crate::archive::Archive;
use crate::bag::read::{ReadOptions, read_frames_at};
use crate::frame::{GeoPosition, Heading};
use crate::pipeline::{self, PipelineParams};
use crate::{Error, Result};

/// Which samples are held out for testing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TestRule {
    /// The sheet's `split` column (missing = train).
    #[default]
    Sheet,
    /// The samples of this date.
    Date(NaiveDate),
    /// The samples on or after this date.
    From(NaiveDate),
}

impl TestRule {
    fn role(&self, s: &StoredSample) -> Role {
        match self {
            TestRule::Sheet => s.split.unwrap_or(Role::Train),
            TestRule::Date(d) if s.date == *d => Role::Test,
            TestRule::From(d) if s.date >= *d => Role::Test,
            _ => Role::Train,
        }
    }
}

/// What `calibrate` is asked to do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CalibrateOptions {
    /// The train/test rule.
    pub test: TestRule,
    /// Samples to leave out, with the user's reasons.
    pub exclude: Vec<Excluded>,
    /// The pipeline the sample volumes are measured with.
    pub pipeline: PipelineParams,
    /// The search grid.
    pub search: SearchParams,
}

/// Wall time of the parts of a calibrate, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Samples whose pipeline ran.
    pub samples: usize,
    /// Reading frames and running the pipeline to the change clouds.
    pub pipeline_s: f64,
    /// The volume table and the LOOCV search.
    pub search_s: f64,
    /// Everything, storage included.
    pub total_s: f64,
}

/// A footprint: ground-frame ring, area (m²), field-frame ring when the pose is known.
type Ring = (Vec<[f64; 2]>, f64, Option<Vec<[f64; 2]>>);

/// A frame's GNSS pose, for the footprint in the field frame.
#[derive(Debug, Clone, Copy)]
struct Pose {
    position: Option<GeoPosition>,
    heading: Option<Heading>,
}

/// The stamps (frame order) and field positions of a bag's frames.
fn bag_frames(archive: &Archive, sha: &str) -> Result<Vec<(i64, Option<[f64; 2]>)>> {
    let mut st = archive.conn().prepare_cached(
        "SELECT stamp_ns, east_m, north_m FROM frame WHERE bag_sha256 = ?1 ORDER BY frame_index",
    )?;
    let rows = st
        .query_map(params![sha], |r| {
            let e: Option<f64> = r.get(1)?;
            let n: Option<f64> = r.get(2)?;
            Ok((r.get(0)?, e.zip(n).map(|(e, n)| [e, n])))
        })?
        .collect::<rusqlite::Result<_>>()?;
    Ok(rows)
}

/// The before bag's first frame and the after bag's frame closest to it.
fn pick_stamps(archive: &Archive, s: &StoredSample) -> Result<(i64, i64)> {
    let before = bag_frames(archive, &s.before_bag_sha256)?;
    let after = bag_frames(archive, &s.after_bag_sha256)?;
    let no_frames = |sha: &str| {
        Error::bag(
            archive.bag_path(sha),
            format!("sample {}: the bag holds no frames", s.sample_id),
        )
    };
    let &(b_stamp, b_en) = before
        .first()
        .ok_or_else(|| no_frames(&s.before_bag_sha256))?;
    let first_after = after
        .first()
        .ok_or_else(|| no_frames(&s.after_bag_sha256))?
        .0;
    let a_stamp = match b_en {
        Some(b) => after
            .iter()
            .filter_map(|&(st, en)| en.map(|a| (st, (a[0] - b[0]).hypot(a[1] - b[1]))))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map_or(first_after, |x| x.0),
        None => first_after,
    };
    Ok((b_stamp, a_stamp))
}

/// Calibrate on the archive's samples and store the new version.
///
/// # Errors
/// See the module docs; pipeline failures of single samples are not errors (they are
/// excluded with their reason), storage errors are.
pub fn calibrate(
    archive: &mut Archive,
    opts: &CalibrateOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(CalibrationVersion, Timing)> {
    let t0 = Instant::now();
    opts.pipeline.validate()?;
    opts.search.validate()?;
    let all = store::samples(archive.conn())?;
    for e in &opts.exclude {
        if !all.iter().any(|s| s.sample_id == e.sample_id) {
            return Err(Error::Calibration(format!(
                "--exclude {}: no such sample in the archive",
                e.sample_id
            )));
        }
    }
    let mut excluded = opts.exclude.clone();
    let kept: Vec<&StoredSample> = all
        .iter()
        .filter(|s| !opts.exclude.iter().any(|e| e.sample_id == s.sample_id))
        .collect();

    // The pipeline, once per sample. Reading the archive is serial (one connection); the
    // frames are then read and processed in parallel.
    let jobs: Vec<Result<(i64, i64, PathBuf, PathBuf)>> = kept
        .iter()
        .map(|s| {
            let (b, a) = pick_stamps(archive, s)?;
            Ok((
                b,
                a,
                archive.bag_path(&s.before_bag_sha256),
                archive.bag_path(&s.after_bag_sha256),
            ))
        })
        .collect();
    let read_opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let outcomes: Vec<Result<(SampleCloud, Pose)>> = jobs
        .into_par_iter()
        .zip(kept.par_iter())
        .map(|(job, s)| {
            let (b, a, bp, ap) = job?;
            let before = read_frames_at(&bp, &read_opts, &[b])?.pop();
            let after = read_frames_at(&ap, &read_opts, &[a])?.pop();
            let (Some(before), Some(after)) = (before, after) else {
                return Err(Error::Calibration(format!(
                    "sample {}: a frame is missing from its bags",
                    s.sample_id
                )));
            };
            let cloud = measure::change_cloud(&before, &after, &opts.pipeline)?;
            progress(&format!(
                "sample {}: {} change points, ICP RMSE {:.1} mm",
                s.sample_id,
                cloud.change.len(),
                cloud.icp_rmse_m * 1e3
            ));
            Ok((
                cloud,
                Pose {
                    position: after.position,
                    heading: after.heading,
                },
            ))
        })
        .collect();
    let mut used: Vec<&StoredSample> = Vec::new();
    let mut clouds: Vec<SampleCloud> = Vec::new();
    let mut poses: Vec<Pose> = Vec::new();
    for (s, r) in kept.iter().zip(outcomes) {
        match r {
            Ok((c, p)) => {
                used.push(s);
                clouds.push(c);
                poses.push(p);
            }
            Err(e) => excluded.push(Excluded {
                sample_id: s.sample_id.clone(),
                reason: format!("pipeline failed: {e}"),
            }),
        }
    }
    let t_pipeline = t0.elapsed().as_secs_f64();

    let t = Instant::now();
    let obs: Vec<Observation> = used
        .iter()
        .map(|s| Observation {
            sample_id: s.sample_id.clone(),
            date: s.date,
            dry_g: s.dry_weight_g,
            role: opts.test.role(s),
        })
        .collect();
    let table = search::measure(
        &opts.search,
        clouds.len(),
        measure::source(&clouds, &opts.pipeline, &opts.search),
    )?;
    let unsegmented: Vec<f64> = clouds.iter().map(|c| c.unsegmented_l).collect();
    let cal = model::calibrate(&obs, &table, &unsegmented, &opts.search)?;
    let t_search = t.elapsed().as_secs_f64();

    // Footprints under the report's segmentation (section 3.3 defaults), not the chosen
    // candidate: LOOCV may pick a permissive ΔExGR_th/C_th that scores well on volume but
    // keeps change points all over the frame, and the footprint must outline the cut plants.
    let field = archive.field_frame()?;
    let chosen = opts.pipeline.segment.clone();
    let rings: Vec<Ring> = clouds
        .par_iter()
        .zip(poses.par_iter())
        .map(|(c, pose)| {
            let seg = pipeline::segment(&c.change, &chosen);
            let (ring, area) = measure::footprint(&c.change, &seg);
            let local = measure::ring_in_field(&ring, pose.position, pose.heading, field.as_ref());
            (ring, area, local)
        })
        .collect();

    let pipeline_json = serde_json::to_value(&opts.pipeline)
        .map_err(|e| Error::Calibration(format!("cannot record the pipeline parameters: {e}")))?;
    let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let run_id = archive.current_run();
    let tx = archive.conn_mut().transaction()?;
    let version = store::insert_version(
        &tx,
        cal,
        excluded,
        opts.search.clone(),
        pipeline_json,
        run_id,
        &now,
    )?;
    for (s, (ring, area, local)) in used.iter().zip(rings) {
        store::upsert_footprint(
            &tx,
            &Footprint {
                sample_id: s.sample_id.clone(),
                plot_id: s.plot_id.clone(),
                date: s.date,
                area_m2: area,
                ring_local: local,
                ring_ground: ring,
                version: version.version,
            },
            &now,
        )?;
    }
    tx.commit()?;
    let timing = Timing {
        samples: clouds.len(),
        pipeline_s: t_pipeline,
        search_s: t_search,
        total_s: t0.elapsed().as_secs_f64(),
    };
    Ok((version, timing))
}
