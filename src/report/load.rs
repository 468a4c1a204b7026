//! Filling the [`ReportModel`] from an archive: plots from the archive, the weekly series
//! from the season store, the current calibration and its history from the calibration
//! store, for each plot's latest accepted frame the change map its estimate stored, and the
//! latest frame's colour thumbnail (the only bag read: pixels, no algorithm).
//!
//! Only reads; the archive is not changed. A season not yet estimated or a calibration not
//! yet fitted leaves the corresponding parts empty, and the pages say so.

use std::collections::BTreeMap;

use chrono::{DateTime, NaiveDate, Utc};
use rayon::prelude::*;

use super::model::{
    CalibrationView, Candidate, ChangeMap, FitPoint, FitView, Interval, Meta, PlotView, Qa,
    Rejection, ReportModel, Thumbnail, VersionView, WeekView,
};
use crate::archive::{Archive, BagKind, FrameFilter, FrameRecord};
use crate::bag::ReadOptions;
use crate::calibration::{self, CalibrationVersion, Role};
use crate::season::store::EstimateRow;
use crate::season::{self, SeasonParams, WeekKey};
use crate::stats::finite_median as median;
use crate::{Error, Result};

/// Two-sided 95 % normal quantile: growth uncertainties are stored as one sigma.
const Z95: f64 = 1.959_963_984_540_054;

/// Thumbnails are stored at most this wide (the page shows them at 360 px).
const THUMB_WIDTH: u32 = 480;

/// The UTC date of a stamp in ns.
pub fn stamp_date(ns: i64) -> NaiveDate {
    DateTime::from_timestamp(ns.div_euclid(1_000_000_000), 0)
        .map(|t| t.date_naive())
        .unwrap_or_default()
}

/// The whole report model of `archive`, rendered "now".
pub fn load(archive: &Archive) -> Result<ReportModel> {
    let plots = archive
        .plots()?
        .into_iter()
        .map(|p| PlotView {
            id: p.id,
            name: p.name,
            role: p.role,
            polygon_local: open_ring(p.polygon_local),
            polygon_wgs84: open_ring(p.polygon_wgs84),
            area_m2: p.area_m2,
            weeks: Vec::new(),
            samplings: Vec::new(),
            change_map: None,
            thumbnail: None,
        })
        .collect();
    let mut plots: Vec<PlotView> = plots;
    let mut notes = Vec::new();
    let versions = calibration::store::versions(archive)?;
    let current = versions
        .iter()
        .rev()
        .find(|v| v.current)
        .or(versions.last());
    let method = current
        .map(|c| c.calibration.params.volume_method.as_str().to_string())
        .unwrap_or_default();
    for s in calibration::store::samples(archive)? {
        if let Some(p) = plots.iter_mut().find(|p| p.id == s.plot_id)
            && !p.samplings.contains(&s.date)
        {
            p.samplings.push(s.date);
        }
    }
    let provenance = season::store::latest_fingerprint(archive, None)?;
    if let Some((fp, cal)) = &provenance {
        series(archive, &mut plots, &method, fp, cal)?;
    }
    thumbnails(archive, &mut plots, &mut notes)?;
    if let Some((fp, cal)) = &provenance {
        change_maps(archive, fp, cal, &mut plots, &mut notes)?;
    }
    let calibration = match current {
        Some(c) => Some(calibration_view(archive, c)?),
        None => None,
    };
    let versions = versions.iter().rev().map(version_view).collect();
    let field_name = field_name(archive.dir());
    Ok(ReportModel {
        meta: Meta {
            haulm_version: crate::VERSION.into(),
            calibration_version: current.map(|c| c.version),
            rendered_at: Utc::now().format("%Y-%m-%d %H:%M UTC").to_string(),
            field_name,
        },
        plots,
        calibration,
        versions,
        notes,
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// An interval of ±1.96 σ around `v`, or the bare value without σ.
fn normal95(v: Option<f64>, sigma: Option<f64>) -> Option<Interval> {
    let v = v?;
    Some(match sigma.filter(|s| s.is_finite()) {
        Some(s) => Interval::new(v, v - Z95 * s, v + Z95 * s),
        None => Interval::bare(v),
    })
}

/// The calibration number in the season store's text (`"3"` or `"v3"`).
fn version_number(s: &str) -> Option<i64> {
    s.trim().trim_start_matches(['v', 'V']).parse().ok()
}

/// Fill every plot's weekly series (the season table of the latest estimates, as `haulm
/// season` shows it) with volumes and QA from the stored estimates of provenance
/// (`fp`, `cal`).
fn series(
    archive: &Archive,
    plots: &mut [PlotView],
    method: &str,
    fp: &str,
    cal: &str,
) -> Result<()> {
    let frames = season::store::frame_values(archive, fp, cal)?;
    let table = season::season_table(&frames, &SeasonParams::default());
    let mut by_week: BTreeMap<(String, String), Vec<EstimateRow>> = BTreeMap::new();
    for r in season::store::estimate_rows(archive, fp, cal)? {
        let week = WeekKey::of_stamp(r.stamp_ns).to_string();
        by_week
            .entry((r.plot_id.clone(), week))
            .or_default()
            .push(r);
    }
    let cal_version = version_number(cal);
    for p in plots.iter_mut() {
        let reference_date = archive
            .current_reference(&p.id)?
            .map(|f| stamp_date(f.stamp_ns));
        for row in table.iter().filter(|r| r.plot_id == p.id) {
            let est = by_week
                .get(&(row.plot_id.clone(), row.week.clone()))
                .map(Vec::as_slice)
                .unwrap_or(&[]);
            let acc: Vec<&EstimateRow> = est.iter().filter(|e| e.accepted).collect();
            let vols: Vec<f64> = acc.iter().filter_map(|e| e.volume_l).collect();
            let volume_l = median(vols.iter().copied()).map(|m| {
                let lo = vols.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = vols.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                Interval::new(m, lo, hi)
            });
            let mut rejections: BTreeMap<&str, u32> = BTreeMap::new();
            for e in est.iter().filter(|e| !e.accepted) {
                *rejections.entry(e.reason.as_str()).or_default() += 1;
            }
            let dm = (row.frames_used > 0)
                .then(|| finite(row.dm_g_m2))
                .flatten()
                .map(
                    |v| match (finite(row.dm_low_g_m2), finite(row.dm_high_g_m2)) {
                        (Some(l), Some(h)) => Interval::new(v, l, h),
                        _ => Interval::bare(v),
                    },
                );
            p.weeks.push(WeekView {
                date: row.date,
                days_after_reference: reference_date.map(|r| (row.date - r).num_days()),
                dm_g_m2: dm,
                volume_l,
                growth_rate: normal95(row.growth_rate_g_m2_day, row.growth_rate_sigma_g_m2_day),
                growth_delta: normal95(row.growth_delta_g_m2_day, row.growth_delta_sigma_g_m2_day),
                canopy_cover: row.canopy_cover,
                flag: row.flag,
                reason: row.reason.clone(),
                method: method.to_string(),
                calibration_version: cal_version,
                qa: Qa {
                    frames_used: u32::try_from(row.frames_used).unwrap_or(u32::MAX),
                    frames_rejected: u32::try_from(row.frames_rejected).unwrap_or(u32::MAX),
                    rejections: rejections
                        .into_iter()
                        .map(|(reason, count)| Rejection {
                            reason: reason.to_string(),
                            count,
                        })
                        .collect(),
                    valid_depth_fraction: median(est.iter().map(|e| e.valid_depth_fraction)),
                    icp_fitness: median(acc.iter().filter_map(|e| e.icp_fitness)),
                    icp_rmse_m: median(acc.iter().filter_map(|e| e.icp_rmse_m)),
                    weak: row
                        .weak
                        .then(|| acc.iter().find_map(|e| e.weak.clone()))
                        .flatten(),
                },
            });
        }
    }
    Ok(())
}

/// Each plot's latest change map: the Δz raster stored with its latest accepted estimate
/// (what that estimate measured, at the transform it used). A plot whose estimate has no
/// stored map (estimated before maps were stored) gets a note.
fn change_maps(
    archive: &Archive,
    fp: &str,
    cal: &str,
    plots: &mut [PlotView],
    notes: &mut Vec<String>,
) -> Result<()> {
    for m in season::store::latest_change_maps(archive, fp, cal)? {
        let Some(p) = plots.iter_mut().find(|p| p.id == m.plot_id) else {
            continue;
        };
        match &m.raster {
            Some(r) => p.change_map = Some(ChangeMap::from_raster(stamp_date(m.stamp_ns), r)),
            None => notes.push(format!(
                "plot {}: no change map: the estimate of frame {} was stored without one \
                 (made by an older haulm, or its polygon could not be gridded)",
                p.id, m.frame_id
            )),
        }
    }
    Ok(())
}

/// How to read a frame's bag again: the topics it was ingested with, GNSS not required
/// (the frame's pose is in the archive).
fn read_options(archive: &Archive, f: &FrameRecord) -> Result<ReadOptions> {
    Ok(ReadOptions {
        topics: archive.bag_topics(&f.bag_sha256)?,
        require_gnss: false,
        ..ReadOptions::default()
    })
}

/// One archived frame, read back from its bag.
fn read_frame(f: &FrameRecord, opts: &ReadOptions) -> Result<crate::frame::Frame> {
    crate::bag::read_frames_at(&f.bag_path, opts, &[f.stamp_ns])?
        .into_iter()
        .next()
        .ok_or_else(|| Error::bag(&f.bag_path, format!("no frame at stamp {}", f.stamp_ns)))
}

fn version_view(v: &CalibrationVersion) -> VersionView {
    let c = &v.calibration;
    VersionView {
        version: v.version,
        created: v.created_at.clone(),
        n_samples: u32::try_from(c.samples.len()).unwrap_or(u32::MAX),
        method: c.params.volume_method.as_str().to_string(),
        delta_exgr_th: c.params.exgr_th,
        c_th: c.params.c_th,
        slope_g_per_l: c.fit.slope,
        intercept_g: c.fit.intercept,
        r2: c.test.r2.or(c.train.r2),
        rmse_g: c.test.rmse_g.or(c.train.rmse_g),
        current: v.current,
    }
}

/// The current calibration: figure 9's candidates, figure 10's and 11's fits. Excluded
/// samples are drawn where their volume was measured (from `calibration_sample`).
fn calibration_view(archive: &Archive, v: &CalibrationVersion) -> Result<CalibrationView> {
    let c = &v.calibration;
    let candidates = c
        .candidates
        .iter()
        .filter_map(|s| {
            Some(Candidate {
                delta_exgr_th: s.candidate.exgr_th,
                c_th: s.candidate.c_th,
                method: s.candidate.volume_method.as_str().to_string(),
                small_clusters: s.candidate.small_clusters,
                loocv_rmse_g: s.loocv_rmse_g?,
            })
        })
        .collect();
    let dry: BTreeMap<String, f64> = calibration::store::samples(archive)?
        .into_iter()
        .map(|s| (s.sample_id, s.dry_weight_g))
        .collect();
    let excluded: Vec<FitPoint> = calibration::store::excluded_samples(archive, v.version)?
        .into_iter()
        .map(|e| FitPoint {
            observed_g: dry.get(&e.sample_id).copied().unwrap_or(f64::NAN),
            sample_id: e.sample_id,
            volume_l: e.volume_l.unwrap_or(f64::NAN),
            predicted_g: e.predicted_g,
            test: false,
            excluded: Some(e.reason.unwrap_or_else(|| "excluded".into())),
        })
        .collect();
    let point = |id: &str, vol: f64, obs: f64, pred: f64, role: Role| FitPoint {
        sample_id: id.to_string(),
        volume_l: vol,
        observed_g: obs,
        predicted_g: Some(pred),
        test: role == Role::Test,
        excluded: None,
    };
    let mut seg_points: Vec<FitPoint> = c
        .samples
        .iter()
        .map(|s| point(&s.sample_id, s.volume_l, s.dry_g, s.predicted_g, s.role))
        .collect();
    seg_points.extend(excluded);
    let segmented = FitView {
        slope_g_per_l: c.fit.slope,
        intercept_g: c.fit.intercept,
        points: seg_points,
        train_r2: c.train.r2,
        train_rmse_g: c.train.rmse_g,
        test_r2: c.test.r2,
        test_rmse_g: c.test.rmse_g,
    };
    let unsegmented = c.unsegmented.fit.as_ref().map(|f| FitView {
        slope_g_per_l: f.slope,
        intercept_g: f.intercept,
        points: c
            .samples
            .iter()
            .map(|s| {
                let v = s.unsegmented_volume_l;
                point(&s.sample_id, v, s.dry_g, f.predict(v), s.role)
            })
            .collect(),
        train_r2: c.unsegmented.train.r2,
        train_rmse_g: c.unsegmented.train.rmse_g,
        test_r2: c.unsegmented.test.r2,
        test_rmse_g: c.unsegmented.test.rmse_g,
    });
    Ok(CalibrationView {
        current: version_view(v),
        candidates,
        segmented,
        unsegmented,
        stand: v.stand.clone(),
        grid_edge: c.grid_edge.clone(),
        widened: c.widened.clone(),
    })
}

/// The latest weekly frame of each plot, read back from its archived bag.
fn thumbnails(archive: &Archive, plots: &mut [PlotView], notes: &mut Vec<String>) -> Result<()> {
    let mut jobs: Vec<(usize, FrameRecord, ReadOptions)> = Vec::new();
    for (i, p) in plots.iter().enumerate() {
        let frames = archive.frames(&FrameFilter {
            plot_id: Some(p.id.clone()),
            kind: Some(BagKind::Weekly),
        })?;
        if let Some(f) = frames.into_iter().max_by_key(|f| f.stamp_ns) {
            let opts = read_options(archive, &f)?;
            jobs.push((i, f, opts));
        }
    }
    // Reading a frame decodes a whole chunk of the bag: do the plots in parallel.
    let thumbs: Vec<(usize, Result<Thumbnail>)> = jobs
        .par_iter()
        .map(|(i, f, opts)| (*i, thumbnail(f, opts)))
        .collect();
    for (i, t) in thumbs {
        match t {
            Ok(t) => plots[i].thumbnail = Some(t),
            Err(e) => notes.push(format!("plot {}: no colour thumbnail: {e}", plots[i].id)),
        }
    }
    Ok(())
}

fn thumbnail(f: &FrameRecord, opts: &ReadOptions) -> Result<Thumbnail> {
    let c = read_frame(f, opts)?.color;
    let img = image::RgbImage::from_raw(c.width, c.height, c.rgb)
        .ok_or_else(|| Error::bag(&f.bag_path, "colour image size does not match its pixels"))?;
    let img = if img.width() > THUMB_WIDTH {
        let h = (f64::from(img.height()) * f64::from(THUMB_WIDTH) / f64::from(img.width()))
            .round()
            .max(1.0) as u32;
        image::imageops::resize(&img, THUMB_WIDTH, h, image::imageops::FilterType::Triangle)
    } else {
        img
    };
    Ok(Thumbnail {
        date: stamp_date(f.stamp_ns),
        width: img.width(),
        height: img.height(),
        rgb: img.into_raw(),
    })
}

/// A title for the pages: the archive directory's name, with its parent's when the name
/// alone says nothing (`haulm-demo/archive`, not `archive`).
fn field_name(dir: &std::path::Path) -> String {
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let name = |p: &std::path::Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
    match name(&dir) {
        Some(n) if n == "archive" || n == "haulm-archive" => match dir.parent().and_then(name) {
            Some(parent) => format!("{parent}/{n}"),
            None => n,
        },
        Some(n) => n,
        None => "haulm archive".into(),
    }
}

/// The archive stores closed rings; the view model's rings are open (drawing closes them).
fn open_ring(mut r: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    if r.len() > 1 && r.first() == r.last() {
        r.pop();
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_numbers_from_the_season_store() {
        assert_eq!(version_number("3"), Some(3));
        assert_eq!(version_number("v12"), Some(12));
        assert_eq!(version_number("none"), None);
    }

    #[test]
    fn growth_intervals_are_95_percent() {
        let i = normal95(Some(2.0), Some(0.5)).expect("interval");
        assert!((i.lower.expect("l") - (2.0 - 0.98)).abs() < 1e-3);
        assert!((i.upper.expect("u") - (2.0 + 0.98)).abs() < 1e-3);
        assert_eq!(normal95(Some(2.0), None), Some(Interval::bare(2.0)));
        assert_eq!(normal95(None, Some(1.0)), None);
    }

    #[test]
    fn field_names_say_something() {
        let d = tempfile::tempdir().expect("tmp");
        let a = d.path().join("trial-7").join("archive");
        std::fs::create_dir_all(&a).expect("mkdir");
        assert_eq!(field_name(&a), "trial-7/archive");
        let b = d.path().join("foulum-2026");
        std::fs::create_dir_all(&b).expect("mkdir");
        assert_eq!(field_name(&b), "foulum-2026");
    }

    #[test]
    fn dates_of_stamps_are_utc() {
        // 2021-06-22 23:30 UTC
        let ns = 1_624_404_600_000_000_000;
        assert_eq!(
            stamp_date(ns),
            NaiveDate::from_ymd_opt(2021, 6, 22).expect("d")
        );
    }
}
