//! Filling the [`ReportModel`] from an archive: plots from the archive, the weekly series
//! from the season store, the current calibration and its history from the calibration
//! store, and for each plot's latest accepted frame its change map and colour thumbnail.
//!
//! Only reads; the archive is not changed. A season not yet estimated or a calibration not
//! yet fitted leaves the corresponding parts empty, and the pages say so.

use std::collections::BTreeMap;

use chrono::{DateTime, NaiveDate, Utc};
use rayon::prelude::*;
use rusqlite::OptionalExtension;

use super::model::{
    CalibrationView, Candidate, FitPoint, FitView, Meta, PlotView, ReportModel, Thumbnail,
    VersionView,
};
use crate::archive::{Archive, BagKind, FrameFilter, FrameRecord};
use crate::bag::{ReadOptions, Topics};
use crate::calibration::{self, CalibrationVersion, Role};
use crate::{Error, Result};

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
    let versions = calibration::store::versions(archive.conn())?;
    let current = versions
        .iter()
        .rev()
        .find(|v| v.current)
        .or(versions.last());
    let method = current
        .map(|c| c.calibration.params.volume_method.as_str().to_string())
        .unwrap_or_default();
    for s in calibration::store::samples(archive.conn())? {
        if let Some(p) = plots.iter_mut().find(|p| p.id == s.plot_id)
            && !p.samplings.contains(&s.date)
        {
            p.samplings.push(s.date);
        }
    }
    // The weekly series, their volumes and QA, and the change maps join here once the
    // season module is on main (pending/report-load.rs).
    let _ = &method;
    thumbnails(archive, &mut plots, &mut notes)?;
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

/// How to read a frame's bag again: the topics it was ingested with (`{}` or unknown: the
/// defaults), GNSS not required (the frame's pose is in the archive).
fn read_options(archive: &Archive, f: &FrameRecord) -> ReadOptions {
    let topics_json: Option<String> = archive
        .conn()
        .query_row(
            "SELECT topics_json FROM bag WHERE sha256 = ?1",
            [&f.bag_sha256],
            |r| r.get(0),
        )
        .optional()
        .ok()
        .flatten();
    ReadOptions {
        topics: topics_json
            .as_deref()
            .and_then(|j| serde_json::from_str::<Topics>(j).ok())
            .unwrap_or_default(),
        require_gnss: false,
        ..ReadOptions::default()
    }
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
    let dry: BTreeMap<String, f64> = calibration::store::samples(archive.conn())?
        .into_iter()
        .map(|s| (s.sample_id, s.dry_weight_g))
        .collect();
    let mut st = archive.conn().prepare(
        "SELECT sample_id, reason, volume_l, predicted_g FROM calibration_sample \
         WHERE version = ?1 AND role = 'excluded' ORDER BY sample_id",
    )?;
    let excluded: Vec<FitPoint> = st
        .query_map([v.version], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, Option<String>>(1)?,
                r.get::<_, Option<f64>>(2)?,
                r.get::<_, Option<f64>>(3)?,
            ))
        })?
        .collect::<rusqlite::Result<Vec<_>>>()?
        .into_iter()
        .map(|(id, reason, vol, pred)| FitPoint {
            observed_g: dry.get(&id).copied().unwrap_or(f64::NAN),
            sample_id: id,
            volume_l: vol.unwrap_or(f64::NAN),
            predicted_g: pred,
            test: false,
            excluded: Some(reason.unwrap_or_else(|| "excluded".into())),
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
            let opts = read_options(archive, &f);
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
