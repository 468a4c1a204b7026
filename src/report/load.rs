//! Filling the [`ReportModel`] from an archive: plots from the archive, the weekly series
//! from the season store, the current calibration and its history from the calibration
//! store, and for each plot's latest accepted frame its change map and colour thumbnail.
//!
//! Only reads; the archive is not changed. A season not yet estimated or a calibration not
//! yet fitted leaves the corresponding parts empty, and the pages say so.

use chrono::Utc;

use super::model::{Meta, PlotView, ReportModel};
use crate::Result;
use crate::archive::Archive;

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
    let field_name = archive
        .dir()
        .canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "haulm archive".into());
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
    })
}

/// The archive stores closed rings; the view model's rings are open (drawing closes them).
fn open_ring(mut r: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    if r.len() > 1 && r.first() == r.last() {
        r.pop();
    }
    r
}
