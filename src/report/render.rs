//! Rendering a report model into a directory: pages, charts and images, each written
//! beside and renamed so an open browser never reads half a file.

use std::path::{Path, PathBuf};

use chrono::NaiveDate;
use rayon::prelude::*;

use super::html::file_stem;
use super::model::{self, Flag, ReportModel};
use super::pages::{calibration::calibration_page, index::index_page, plot::plot_page};
use super::{charts, font, load, map};
use crate::{Error, Result};

/// What [`render`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSummary {
    /// The field page.
    pub index: PathBuf,
    /// Every HTML page written (index, calibration, one per plot).
    pub pages: Vec<PathBuf>,
    /// Every image written.
    pub images: Vec<PathBuf>,
    /// Plots on `watch` or `alert`, alerts first: (id, flag).
    pub flagged: Vec<(String, Flag)>,
    /// The model's notes (what could not be loaded).
    pub notes: Vec<String>,
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    // Write beside, then rename: a browser open on the old page never sees half a file.
    let tmp = path.with_extension("tmp~");
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// The first date of the season (earliest week or sampling of any plot): the charts'
/// common time origin, so every plot's charts share an axis.
pub(crate) fn season_origin(m: &ReportModel) -> NaiveDate {
    m.plots
        .iter()
        .flat_map(|p| {
            p.weeks
                .iter()
                .map(|w| w.date)
                .chain(p.samplings.iter().copied())
        })
        .min()
        .unwrap_or_default()
}

/// One distinct file stem per plot (ids are unique in the archive, but two ids may
/// sanitise alike; [`file_stem`] hashes those apart, and a counter settles the rest).
pub(crate) fn stems(m: &ReportModel) -> Vec<String> {
    let mut seen = std::collections::HashSet::new();
    m.plots
        .iter()
        .map(|p| {
            let base = file_stem(&p.id);
            let mut s = base.clone();
            let mut k = 2;
            while !seen.insert(s.clone()) {
                s = format!("{base}-{k}");
                k += 1;
            }
            s
        })
        .collect()
}

/// Load the archive's season and render every page into `out_dir`: what `haulm report` and
/// `haulm run-weekly` call.
pub fn render_all(archive: &crate::archive::Archive, out_dir: &Path) -> Result<RenderSummary> {
    let model = load::load(archive)?;
    render(&model, out_dir)
}

/// Files to write: path and bytes.
type Files = Vec<(PathBuf, Vec<u8>)>;

/// Render every page and image of `model` into `out_dir`.
pub fn render(model: &ReportModel, out_dir: &Path) -> Result<RenderSummary> {
    font::ensure_registered()?;
    let stems = stems(model);
    let origin = season_origin(model);
    let median = model.field_median();
    let img = out_dir.join("img");
    let mut images = Vec::new();
    let mut pages = Vec::new();

    let put = |path: PathBuf, bytes: &[u8], list: &mut Vec<PathBuf>| -> Result<()> {
        write(&path, bytes)?;
        list.push(path);
        Ok(())
    };

    put(
        img.join("field-map.png"),
        &map::field_map(&model.plots)?,
        &mut images,
    )?;
    // Plot charts are independent: draw them on all cores.
    let per_plot: Vec<Result<Files>> = model
        .plots
        .par_iter()
        .zip(stems.par_iter())
        .map(|(p, stem)| {
            let mut v = vec![
                (
                    img.join(format!("{stem}-dm.png")),
                    charts::dry_matter(p, &median, origin)?,
                ),
                (
                    img.join(format!("{stem}-growth.png")),
                    charts::growth_rate(p, origin)?,
                ),
            ];
            if let Some(cm) = &p.change_map {
                v.push((
                    img.join(format!("{stem}-change.png")),
                    map::change_map(p, cm)?,
                ));
            }
            if let Some(t) = &p.thumbnail {
                v.push((img.join(format!("{stem}-thumb.png")), thumbnail_png(t)?));
            }
            Ok(v)
        })
        .collect();
    for r in per_plot {
        for (path, bytes) in r? {
            put(path, &bytes, &mut images)?;
        }
    }
    if let Some(c) = &model.calibration {
        put(
            img.join("calibration-rmse.png"),
            &charts::loocv_rmse(c)?,
            &mut images,
        )?;
        put(
            img.join("calibration-volume.png"),
            &charts::volume_vs_observed(&c.segmented)?,
            &mut images,
        )?;
        put(
            img.join("calibration-predicted.png"),
            &charts::predicted_vs_observed(&c.segmented)?,
            &mut images,
        )?;
        if let Some(u) = &c.unsegmented {
            put(
                img.join("calibration-unsegmented-volume.png"),
                &charts::volume_vs_observed(u)?,
                &mut images,
            )?;
            put(
                img.join("calibration-unsegmented-predicted.png"),
                &charts::predicted_vs_observed(u)?,
                &mut images,
            )?;
        }
    }
    let index = out_dir.join("index.html");
    put(
        index.clone(),
        index_page(model, &stems).as_bytes(),
        &mut pages,
    )?;
    put(
        out_dir.join("calibration.html"),
        calibration_page(model).as_bytes(),
        &mut pages,
    )?;
    for (p, stem) in model.plots.iter().zip(&stems) {
        put(
            out_dir.join("plots").join(format!("{stem}.html")),
            plot_page(model, p, stem).as_bytes(),
            &mut pages,
        )?;
    }
    write(&out_dir.join("fonts-LICENSE.txt"), font::LICENSE.as_bytes())?;
    Ok(RenderSummary {
        index,
        pages,
        images,
        flagged: model
            .flagged()
            .into_iter()
            .map(|p| (p.id.clone(), p.flag()))
            .collect(),
        notes: model.notes.clone(),
    })
}

/// The thumbnail as PNG, at most 480 px wide (a full S21 frame is 1024 wide).
fn thumbnail_png(t: &model::Thumbnail) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(t.width, t.height, t.rgb.clone()).ok_or_else(|| {
        Error::Other(format!(
            "thumbnail: {} bytes is not a {}×{} RGB image",
            t.rgb.len(),
            t.width,
            t.height
        ))
    })?;
    let img = if t.width > 480 {
        let h = (f64::from(t.height) * 480.0 / f64::from(t.width))
            .round()
            .max(1.0) as u32;
        image::imageops::resize(&img, 480, h, image::imageops::FilterType::Triangle)
    } else {
        img
    };
    charts::encode_png(img.width(), img.height(), img.as_raw(), "thumbnail")
}
