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

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use chrono::NaiveDate;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cache;
use super::measure::{self, SampleCloud};
use super::model::{self, Observation, Role};
use super::search::{self, SearchParams};
use super::stand::{
    ShareMethod, ShareSource, StandCalibration, StandParams, StandSample, cell_in_field,
    owned_area_m2,
};
use super::store::{self, Footprint, StoredSample};
use super::{CalibrationVersion, Excluded};
use crate::archive::Archive;
use crate::bag::read::{ReadOptions, read_frames_at};
use crate::canopy::engine::PipelineEngine;
use crate::canopy::estimate::{
    ChangeEngine, DmPrediction, DryMatterModel, EstimateParams, FrameOutcome, PlotWork,
    SampledArea, estimate_prepared,
};
use crate::canopy::{self, PlantSpacing};
use crate::frame::{Frame, GeoPosition, Heading};
use crate::geo::polygon;
use crate::pipeline::{self, PipelineParams};
use crate::{Error, Result};

/// How many times a search on an edge of the grid is widened (one step each).
const MAX_WIDENINGS: usize = 2;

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

/// What `calibrate` is asked to do. Recorded as the calibrate run's parameters, so a refit
/// can repeat the user's last choice ([`super::refit`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CalibrateOptions {
    /// The train/test rule.
    pub test: TestRule,
    /// Samples to leave out, with the user's reasons.
    pub exclude: Vec<Excluded>,
    /// The pipeline the sample volumes are measured with.
    pub pipeline: PipelineParams,
    /// The search grid.
    pub search: SearchParams,
    /// The stand model's measurement and the field's plant spacing.
    pub stand: StandParams,
}

/// Wall time of the parts of a calibrate, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Samples whose pipeline ran.
    pub samples: usize,
    /// Change clouds computed by this run (the others came from the archive's cache,
    /// [`super::cache`]).
    pub change_clouds_computed: usize,
    /// Change clouds found in the cache.
    pub change_clouds_cached: usize,
    /// Reading frames and running the pipeline to the change clouds.
    pub pipeline_s: f64,
    /// The volume table and the LOOCV search.
    pub search_s: f64,
    /// Measuring the samples' canopy shares for the stand model.
    pub stand_s: f64,
    /// Everything, storage included.
    pub total_s: f64,
}

/// A footprint: ground-frame ring, area (m²), field-frame ring when the pose is known.
type Ring = (Vec<[f64; 2]>, f64, Option<Vec<[f64; 2]>>);

/// What a sample's cut tells the stand model besides its footprint.
#[derive(Debug, Clone)]
struct Cut {
    /// Plants cut: the sheet's count, or inferred from the footprint.
    plants: u32,
    /// Whether `plants` was inferred.
    plants_inferred: bool,
    /// Its share from its own pair, or why there is none.
    pair: std::result::Result<canopy::PairShare, String>,
}

/// The samples the stand model measures, in the version's order.
struct StandInputs<'a> {
    used: &'a [&'a StoredSample],
    obs: &'a [Observation],
    befores: &'a [(i64, PathBuf)],
    rings: &'a [Ring],
    cuts: &'a [Cut],
    spacing: PlantSpacing,
}

/// A frame's GNSS pose, for the footprint in the field frame.
#[derive(Debug, Clone, Copy)]
struct Pose {
    position: Option<GeoPosition>,
    heading: Option<Heading>,
}

/// The before bag's first frame and the after bag's frame closest to it.
fn pick_stamps(archive: &Archive, s: &StoredSample) -> Result<(i64, i64)> {
    let before = archive.bag_frame_positions(&s.before_bag_sha256)?;
    let after = archive.bag_frame_positions(&s.after_bag_sha256)?;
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
    // The field's spacing unless the parameters give one; the version records which.
    let stand_params = StandParams {
        spacing: Some(opts.stand.spacing_or(archive.plant_spacing()?)),
        ..opts.stand
    };
    let opts = &CalibrateOptions {
        stand: stand_params,
        ..opts.clone()
    };
    stand_params.spacing_or_default().validate()?;
    let all = store::samples(archive)?;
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
    // Change clouds computed before with the same bags, frames and parameters.
    let params_key = cache::params_key(&opts.pipeline)?;
    let keys: Vec<Option<String>> = jobs
        .iter()
        .zip(&kept)
        .map(|(j, s)| {
            j.as_ref().ok().map(|(b, a, ..)| {
                cache::key(
                    &params_key,
                    (&s.before_bag_sha256, *b),
                    (&s.after_bag_sha256, *a),
                )
            })
        })
        .collect();
    let stamps: Vec<Option<(i64, i64)>> = jobs
        .iter()
        .map(|j| j.as_ref().ok().map(|(b, a, ..)| (*b, *a)))
        .collect();
    let mut cached: Vec<Option<cache::Cached>> = Vec::with_capacity(keys.len());
    for k in &keys {
        cached.push(match k {
            Some(k) => cache::get(archive, k)?,
            None => None,
        });
    }
    let before_of: Vec<Option<(i64, PathBuf)>> = jobs
        .iter()
        .map(|j| j.as_ref().ok().map(|(b, _, bp, _)| (*b, bp.clone())))
        .collect();
    let read_opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let outcomes: Vec<Result<(SampleCloud, Pose, bool)>> = jobs
        .into_par_iter()
        .zip(kept.par_iter())
        .zip(cached.into_par_iter())
        .map(|((job, s), hit)| {
            let (b, a, bp, ap) = job?;
            if let Some(c) = hit {
                progress(&format!(
                    "sample {}: {} change points (cached), ICP RMSE {:.1} mm",
                    s.sample_id,
                    c.cloud.change.len(),
                    c.cloud.icp_rmse_m * 1e3
                ));
                let pose = Pose {
                    position: c.pose.0,
                    heading: c.pose.1,
                };
                return Ok((c.cloud, pose, false));
            }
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
                true,
            ))
        })
        .collect();
    // The new ones into the cache (a failure to store is not the calibration's failure).
    let (mut computed, mut hits) = (0, 0);
    for (((r, k), s), st) in outcomes.iter().zip(&keys).zip(&kept).zip(&stamps) {
        match (r, k, st) {
            (Ok((c, pose, true)), Some(k), Some(stamps)) => {
                computed += 1;
                let entry = cache::Cached {
                    cloud: c.clone(),
                    pose: (pose.position, pose.heading),
                };
                if let Err(e) = cache::put(
                    archive,
                    k,
                    &params_key,
                    (&s.before_bag_sha256, stamps.0),
                    (&s.after_bag_sha256, stamps.1),
                    &entry,
                ) {
                    progress(&format!(
                        "sample {}: change cloud not cached: {e}",
                        s.sample_id
                    ));
                }
            }
            (Ok((_, _, true)), ..) => computed += 1,
            (Ok((_, _, false)), ..) => hits += 1,
            (Err(_), ..) => {}
        }
    }
    let mut used: Vec<&StoredSample> = Vec::new();
    let mut clouds: Vec<SampleCloud> = Vec::new();
    let mut poses: Vec<Pose> = Vec::new();
    let mut befores: Vec<(i64, PathBuf)> = Vec::new();
    for ((s, r), b) in kept.iter().zip(outcomes).zip(before_of) {
        match (r, b) {
            (Ok((c, p, _)), Some(b)) => {
                used.push(s);
                clouds.push(c);
                poses.push(p);
                befores.push(b);
            }
            (Ok(_), None) => unreachable!("a sample whose stamps failed has no cloud"),
            (Err(e), _) => excluded.push(Excluded {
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
    let unsegmented: Vec<f64> = clouds.iter().map(|c| c.unsegmented_l).collect();
    // A choice on an edge of the grid (ΔExGR_th or C_th) is searched again on a grid one
    // step wider there, until it is inside or the widening reaches its limit; what is left on
    // an edge is stated with the version.
    let mut grid = opts.search.clone();
    let mut widened = Vec::new();
    let mut table = search::measure(
        &grid,
        clouds.len(),
        measure::source(&clouds, &opts.pipeline, &grid),
    )?;
    let mut cal = loop {
        let cal = model::calibrate(&obs, &table, &unsegmented, &grid)?;
        match grid.widened(&cal.params) {
            Some(wider) if widened.len() < MAX_WIDENINGS => {
                let note = if wider.c_th != grid.c_th {
                    format!(
                        "C_th = {:.0} was on the grid's edge; searched again with C_th up to \
                         {:.0}{}",
                        cal.params.c_th,
                        wider.c_th.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                        if wider.exgr_th != grid.exgr_th {
                            format!(" and ΔExGR_th {:?}", wider.exgr_th)
                        } else {
                            String::new()
                        }
                    )
                } else {
                    format!(
                        "ΔExGR_th = {} was on the grid's edge; searched again with {:?}",
                        cal.params.exgr_th, wider.exgr_th
                    )
                };
                progress(&note);
                widened.push(note);
                table = if wider.c_th != grid.c_th {
                    // New selections for every threshold: the whole grid is measured again.
                    search::measure(
                        &wider,
                        clouds.len(),
                        measure::source(&clouds, &opts.pipeline, &wider),
                    )?
                } else {
                    // Only the new threshold is measured; the others are on the table already.
                    let new_only = SearchParams {
                        exgr_th: wider
                            .exgr_th
                            .iter()
                            .copied()
                            .filter(|e| !grid.exgr_th.contains(e))
                            .collect(),
                        ..wider.clone()
                    };
                    let more = search::measure(
                        &new_only,
                        clouds.len(),
                        measure::source(&clouds, &opts.pipeline, &new_only),
                    )?;
                    table.joined(&more, &wider.exgr_th)?
                };
                grid = wider;
            }
            _ => break cal,
        }
    };
    cal.widened = widened;
    let t_search = t.elapsed().as_secs_f64();

    // Footprints under the report's segmentation (section 3.3 defaults), not the chosen
    // candidate: LOOCV may pick a permissive ΔExGR_th/C_th that scores well on volume but
    // keeps change points all over the frame, and the footprint must outline the cut plants.
    // The same segmentation gives each sample's plants count when the sheet has none, and
    // its share from its own pair (the stand model's fallback without a reference).
    let field = archive.field_frame()?;
    let chosen = opts.pipeline.segment.clone();
    let spacing = opts.stand.spacing_or_default();
    let (rings, cuts): (Vec<Ring>, Vec<Cut>) = clouds
        .par_iter()
        .zip(poses.par_iter())
        .zip(used.par_iter())
        .map(|((c, pose), s)| {
            let seg = pipeline::segment(&c.change, &chosen);
            let (ring, area) = measure::footprint(&c.change, &seg);
            let local = measure::ring_in_field(&ring, pose.position, pose.heading, field.as_ref());
            let (plants, plants_inferred) = if s.plants_in_sheet {
                (s.plants, false)
            } else {
                (canopy::infer_plants(&ring, &spacing), true)
            };
            let pair = match canopy::plant_cell(&ring, plants, &spacing) {
                Some(cell) => canopy::pair_share(&c.change, &seg, &c.top, &cell),
                None => {
                    Err("the cut left no footprint (no segmented change of 5 cm or more)".into())
                }
            };
            let cut = Cut {
                plants,
                plants_inferred,
                pair,
            };
            ((ring, area, local), cut)
        })
        .unzip();

    let t = Instant::now();
    let stand = measure_stand(
        archive,
        &StandInputs {
            used: &used,
            obs: &obs,
            befores: &befores,
            rings: &rings,
            cuts: &cuts,
            spacing,
        },
        opts,
        progress,
    )?;
    let t_stand = t.elapsed().as_secs_f64();

    let pipeline_json = serde_json::to_value(&opts.pipeline)
        .map_err(|e| Error::Calibration(format!("cannot record the pipeline parameters: {e}")))?;
    let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let run_id = archive.current_run();
    let footprints = used
        .iter()
        .zip(rings)
        .map(|(s, (ring, area, local))| Footprint {
            sample_id: s.sample_id.clone(),
            plot_id: s.plot_id.clone(),
            date: s.date,
            area_m2: area,
            ring_local: local,
            ring_ground: ring,
            // Set to the new version's number when stored.
            version: 0,
        })
        .collect();
    let version = store::save_version(
        archive,
        store::NewVersion {
            calibration: cal,
            excluded,
            search: grid,
            pipeline: pipeline_json,
            stand: Some(stand),
            run_id,
        },
        footprints,
        &now,
    )?;
    let timing = Timing {
        samples: clouds.len(),
        change_clouds_computed: computed,
        change_clouds_cached: hits,
        pipeline_s: t_pipeline,
        search_s: t_search,
        stand_s: t_stand,
        total_s: t0.elapsed().as_secs_f64(),
    };
    Ok((version, timing))
}

/// The pipeline as the season runs it, without a calibration: dry matter = litres.
struct Litres;

impl DryMatterModel for Litres {
    fn version(&self) -> String {
        "litres".into()
    }
    fn predict(&self, volume_l: f64, _plants: f64) -> Result<DmPrediction> {
        Ok(DmPrediction {
            dm_g: volume_l,
            low_g: volume_l,
            high_g: volume_l,
            extrapolated: false,
        })
    }
}

/// The stand model ([`super::stand`]): each sample's canopy share — its before scan against
/// its plot's bare-soil reference through the season's estimate, over the cut plants' cell
/// (the planting-grid cell of its plants round their footprint, [`cell_in_field`], clipped to
/// the plot, less gaps cut on earlier dates) — and the ratio
/// fitted on the training shares. A sample without a field-frame
/// footprint, or whose plot has no reference, or whose estimate is rejected, has no share
/// and says why. Plots are processed in parallel, each reference prepared once.
fn measure_stand(
    archive: &Archive,
    inputs: &StandInputs<'_>,
    opts: &CalibrateOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<StandCalibration> {
    let StandInputs {
        used,
        obs,
        befores,
        rings,
        cuts,
        spacing,
    } = inputs;
    let segment = opts.pipeline.segment.clone();
    let engine = PipelineEngine {
        params: opts.pipeline.clone(),
    };
    let field = archive.field_frame()?;
    let polygons: BTreeMap<String, Vec<[f64; 2]>> = archive
        .plots()?
        .into_iter()
        .map(|p| (p.id, p.polygon_local))
        .collect();
    let mut by_plot: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, s) in used.iter().enumerate() {
        by_plot.entry(s.plot_id.as_str()).or_default().push(i);
    }
    // The archive's connection is not shared between threads: references are read first.
    let mut references: Vec<Option<Result<Frame>>> = Vec::new();
    for plot in by_plot.keys() {
        references.push(
            archive
                .current_reference(plot)?
                .map(|r| archive.read_frame(&r.bag_path, r.stamp_ns)),
        );
    }
    let read_opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let estimate_params = EstimateParams {
        fallback_accepts_poor_heading: true,
        plants_per_m2: Some(spacing.plants_per_m2()),
        row_spacing_m: Some(spacing.between_rows_m),
        ..EstimateParams::default()
    };
    let plots: Vec<(&str, &Vec<usize>)> = by_plot.iter().map(|(p, m)| (*p, m)).collect();
    let shares: Vec<Vec<(usize, std::result::Result<f64, String>)>> = plots
        .par_iter()
        .zip(references.par_iter())
        .map(|((plot, members), reference)| {
            let all_fail = |why: String| members.iter().map(|&i| (i, Err(why.clone()))).collect();
            let Some(field) = field.as_ref() else {
                return all_fail("the archive has no field frame".into());
            };
            let Some(reference) = reference else {
                return all_fail(format!("plot {plot} has no bare-soil reference"));
            };
            let loaded = reference.as_ref().map_err(|e| e.to_string()).and_then(|f| {
                engine
                    .prepare(f, None)
                    .map(|p| (f, p))
                    .map_err(|e| e.to_string())
            });
            let (ref_frame, ref_prep) = match loaded {
                Ok(x) => x,
                Err(e) => return all_fail(format!("its plot's reference: {e}")),
            };
            members
                .iter()
                .map(|&i| {
                    let Some(ring) = rings[i].2.as_ref() else {
                        return (
                            i,
                            Err("its footprint has no field position (no GNSS)".into()),
                        );
                    };
                    let Some(polygon) = polygons.get(*plot) else {
                        return (i, Err(format!("plot {plot} has no polygon")));
                    };
                    // The cut plants' cell: the area they owned on the planting grid,
                    // centred on their footprint, within the plot.
                    let plants = cuts[i].plants;
                    let owned_m2 = owned_area_m2(plants, spacing.plants_per_m2());
                    let Some(cell) = cell_in_field(&rings[i].0, ring, plants, spacing, polygon)
                    else {
                        return (i, Err("its footprint lies outside its plot".into()));
                    };
                    // Gaps cut on earlier dates are not these plants' canopy.
                    let sampled: Vec<SampledArea> = members
                        .iter()
                        .filter(|&&j| used[j].date < used[i].date)
                        .filter_map(|&j| rings[j].2.as_ref())
                        .filter_map(|r| polygon::clip_to_convex(r, &cell))
                        .filter(|r| !r.is_empty())
                        .map(|polygon_en| SampledArea {
                            from_stamp_ns: i64::MIN,
                            polygon_en,
                        })
                        .collect();
                    // Read again rather than kept from the change-cloud pass: holding every
                    // sample's frame (~4 MB each) for the whole search would grow with the
                    // number of samples; one more indexed read per sample is cheap.
                    let (stamp, path) = &befores[i];
                    let frame = match read_frames_at(path, &read_opts, &[*stamp]) {
                        Ok(mut f) => match f.pop() {
                            Some(f) => f,
                            None => return (i, Err("its before frame is missing".into())),
                        },
                        Err(e) => return (i, Err(e.to_string())),
                    };
                    let prep = match engine.prepare(&frame, None) {
                        Ok(p) => p,
                        Err(e) => return (i, Err(e.to_string())),
                    };
                    let work = PlotWork {
                        plot_id: (*plot).to_string(),
                        polygon_en: cell,
                        reference: None,
                        frames: vec![],
                        sampled,
                        row_axis: None,
                        reference_fix: None,
                    };
                    let out = estimate_prepared(
                        &engine,
                        &Litres,
                        &estimate_params,
                        field,
                        &work,
                        &frame,
                        &prep,
                        ref_frame,
                        &ref_prep,
                    );
                    let share = match out {
                        // The canopy's density over the cell's observed part (as a plot's,
                        // per linked column), times the area the plants owned.
                        FrameOutcome::Accepted(e)
                            if e.observed_area_m2 > 0.0 && e.net_area_m2 > 0.0 =>
                        {
                            let v = e.plot_volume_l / e.net_area_m2 * owned_m2;
                            let note = &e.alignment.note;
                            progress(&format!(
                                "sample {}: canopy share {v:.2} L ({:.2} L over {:.3} m² seen \
                                 of a {:.3} m² cell, {:.0} % of it on the grid; aligned by \
                                 {}{}{}; ICP moved GNSS by {:.0} mm; soil offset {:.1} mm)",
                                used[i].sample_id,
                                e.volume_l,
                                e.observed_area_m2,
                                e.net_area_m2,
                                1e2 * e.linked_area_m2 / e.observed_area_m2,
                                e.alignment.method,
                                if note.is_empty() { "" } else { ": " },
                                note,
                                1e3 * e.alignment.correction_m,
                                1e3 * e.alignment.soil_offset_m
                            ));
                            Ok(v)
                        }
                        FrameOutcome::Accepted(_) => Err("nothing of its cell in view".into()),
                        FrameOutcome::Rejected(r) => Err(r.reason()),
                    };
                    (i, share)
                })
                .collect()
        })
        .collect();
    let mut samples: Vec<StandSample> = used
        .iter()
        .zip(obs.iter())
        .zip(cuts.iter())
        .map(|((s, o), c)| StandSample {
            sample_id: s.sample_id.clone(),
            role: o.role,
            dry_g: s.dry_weight_g,
            share_l: None,
            note: String::new(),
            predicted_g: None,
            method: None,
            reference_share_l: None,
            pair_share_l: c.pair.as_ref().ok().map(|p| p.share_l),
            plants: c.plants,
            plants_inferred: c.plants_inferred,
            screened: false,
        })
        .collect();
    // The plot's reference where there is one (the measurement plots get); the sample's own
    // pair otherwise.
    for (i, share) in shares.into_iter().flatten() {
        let reference = match share {
            Ok(v) if v > 0.0 => Ok(v),
            Ok(v) => Err(format!("no canopy measured over the footprint ({v:.3} L)")),
            Err(why) => Err(why),
        };
        let x = &mut samples[i];
        x.reference_share_l = reference.as_ref().ok().copied();
        let pair = match opts.stand.share {
            ShareSource::Reference => Err("shares are measured against references only".into()),
            _ => cuts[i].pair.clone(),
        };
        let reference = match opts.stand.share {
            ShareSource::Pair => Err("shares are measured from the samples' pairs".into()),
            _ => reference,
        };
        match (reference, &pair) {
            (Ok(v), _) => {
                x.share_l = Some(v);
                x.method = Some(ShareMethod::Reference);
            }
            (Err(why), Ok(p)) if p.share_l > 0.0 => {
                x.share_l = Some(p.share_l);
                x.method = Some(ShareMethod::Pair);
                x.note = why;
                progress(&format!(
                    "sample {}: canopy share {:.2} L from its own pair ({:.0} mm over the \
                     exposed soil, {:.0} % of it on the grid, the cell's top {:.0} mm lower, \
                     {:.0} % cover of {:.3} m² for {} plant{}{}; no reference share: {})",
                    x.sample_id,
                    p.share_l,
                    1e3 * p.mean_height_m,
                    1e2 * p.fill,
                    1e3 * p.top_drop_m,
                    1e2 * p.cover,
                    p.owned_m2,
                    x.plants,
                    if x.plants == 1 { "" } else { "s" },
                    if x.plants_inferred {
                        ", inferred from the footprint"
                    } else {
                        ""
                    },
                    x.note
                ));
            }
            (Err(why), Ok(p)) => {
                x.note = format!(
                    "{why}; its own pair measured no canopy ({:.3} L)",
                    p.share_l
                )
            }
            (Err(why), Err(pair)) => x.note = format!("{why}; from its own pair: {pair}"),
        }
    }
    Ok(StandCalibration::new(segment, opts.stand, samples))
}
