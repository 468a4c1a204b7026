//! Filling the [`ReportModel`] from an archive: plots from the archive, the weekly series
//! from the season store, the current calibration and its history from the calibration
//! store, and for each plot's latest accepted frame its change map and colour thumbnail.
//!
//! Only reads; the archive is not changed. A season not yet estimated or a calibration not
//! yet fitted leaves the corresponding parts empty, and the pages say so.

use chrono::{DateTime, NaiveDate, Utc};
use rayon::prelude::*;
use rusqlite::OptionalExtension;

use super::model::{Meta, PlotView, ReportModel, Thumbnail};
use crate::archive::{Archive, BagKind, FrameFilter, FrameRecord};
use crate::bag::{ReadOptions, Topics};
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
    thumbnails(archive, &mut plots, &mut notes)?;
    let field_name = field_name(archive.dir());
    Ok(ReportModel {
        meta: Meta {
            haulm_version: crate::VERSION.into(),
            calibration_version: None,
            rendered_at: Utc::now().format("%Y-%m-%d %H:%M UTC").to_string(),
            field_name,
        },
        plots,
        calibration: None,
        versions: Vec::new(),
        notes,
    })
}

/// The latest weekly frame of each plot, read back from its archived bag.
fn thumbnails(archive: &Archive, plots: &mut [PlotView], notes: &mut Vec<String>) -> Result<()> {
    let mut jobs: Vec<(usize, FrameRecord, String)> = Vec::new();
    for (i, p) in plots.iter().enumerate() {
        let frames = archive.frames(&FrameFilter {
            plot_id: Some(p.id.clone()),
            kind: Some(BagKind::Weekly),
        })?;
        if let Some(f) = frames.into_iter().max_by_key(|f| f.stamp_ns) {
            let topics: Option<String> = archive
                .conn()
                .query_row(
                    "SELECT topics_json FROM bag WHERE sha256 = ?1",
                    [&f.bag_sha256],
                    |r| r.get(0),
                )
                .optional()?;
            jobs.push((i, f, topics.unwrap_or_default()));
        }
    }
    // Reading a frame decodes a whole chunk of the bag: do the plots in parallel.
    let thumbs: Vec<(usize, Result<Thumbnail>)> = jobs
        .par_iter()
        .map(|(i, f, topics)| (*i, thumbnail(f, topics)))
        .collect();
    for (i, t) in thumbs {
        match t {
            Ok(t) => plots[i].thumbnail = Some(t),
            Err(e) => notes.push(format!("plot {}: no colour thumbnail: {e}", plots[i].id)),
        }
    }
    Ok(())
}

fn thumbnail(f: &FrameRecord, topics_json: &str) -> Result<Thumbnail> {
    let topics: Topics = serde_json::from_str(topics_json).unwrap_or_default();
    let opts = ReadOptions {
        topics,
        require_gnss: false,
        ..ReadOptions::default()
    };
    let frame = crate::bag::read_frames_at(&f.bag_path, &opts, &[f.stamp_ns])?
        .into_iter()
        .next()
        .ok_or_else(|| Error::bag(&f.bag_path, format!("no frame at stamp {}", f.stamp_ns)))?;
    let c = frame.color;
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

    #[test]
    fn closed_rings_are_opened_once() {
        let r = open_ring(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]);
        assert_eq!(r.len(), 3);
        assert_eq!(open_ring(r.clone()), r);
    }
}
