//! Plot import (GeoJSON → `plot` rows) and frame → plot assignment.
//!
//! # Method
//!
//! The first import fixes the field's local ENU frame at the centre of the plots' lon/lat
//! extent (height 0: the frame is only used for east/north). Every ring is projected into it
//! and validated there in metres (closed, simple, non-zero area; [`crate::geo::polygon`]).
//! A plot whose centre is more than [`MAX_FIELD_RADIUS_M`] from the field origin is refused:
//! it is another field, or the file is in (lat, lon) order.
//!
//! Re-importing the same polygons is a no-op. A changed polygon for an existing id is refused
//! unless `replace`; then the plot is updated, every archived frame is re-assigned, and a
//! current reference whose frame left its plot is superseded (the plot then has none). Name and
//! role changes are applied without `replace` (they move no frame). The whole import is one
//! transaction: one bad feature imports nothing.
//!
//! A position belongs to the plot whose ring contains it; where rings touch or overlap, to the
//! one it is deepest inside (largest distance to the boundary), so a shared edge is not a tie.

use std::path::Path;

use rusqlite::{OptionalExtension, TransactionBehavior, params};
use serde::Serialize;

use super::{Archive, Plot, now_utc};
use crate::geo::LocalFrame;
use crate::geo::geojson::{self, PlotFeature};
use crate::geo::polygon::{self, Point};
use crate::{Error, Result};

/// Plots farther than this from the field origin are refused (m). A potato trial field is a
/// few hundred metres across; 20 km leaves room for a farm's fields under one origin while a
/// swapped lon/lat lands thousands of kilometres away.
pub const MAX_FIELD_RADIUS_M: f64 = 20_000.0;

/// Two rings whose vertices differ by less than this (degrees, ~0.1 mm) are the same polygon:
/// a GIS re-saving a file may round the last digit.
const SAME_VERTEX_DEG: f64 = 1e-9;

/// Options of a plots import.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// The feature property holding the plot id.
    pub id_property: String,
    /// Allow changing the polygon of an existing plot.
    pub replace: bool,
    /// The field's plant spacing to store with it (`None`: keep the stored one, the report's
    /// 0.33 m × 0.75 m for a new field).
    pub spacing: Option<crate::geo::PlantSpacing>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            id_property: geojson::DEFAULT_ID_PROPERTY.to_string(),
            replace: false,
            spacing: None,
        }
    }
}

/// What an import did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ImportReport {
    /// New plots.
    pub added: Vec<String>,
    /// Plots already archived exactly as in the file.
    pub unchanged: Vec<String>,
    /// Plots whose name or role changed.
    pub renamed: Vec<String>,
    /// Plots whose polygon was replaced (`--replace`).
    pub replaced: Vec<String>,
    /// Whether this import fixed the field frame.
    pub field_created: bool,
    /// Frames whose plot changed because a polygon was replaced.
    pub frames_reassigned: usize,
    /// Current references superseded because their frame left their plot.
    pub references_dropped: usize,
}

/// Plot rings in the field frame, for assigning positions to plots.
#[derive(Debug, Clone)]
pub struct PlotIndex {
    plots: Vec<(String, Vec<Point>, [f64; 4])>,
}

impl PlotIndex {
    /// Index these plots' local rings.
    pub fn new(plots: &[Plot]) -> Self {
        let plots = plots
            .iter()
            .map(|p| {
                let mut bb = [
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ];
                for q in &p.polygon_local {
                    bb = [
                        bb[0].min(q[0]),
                        bb[1].min(q[1]),
                        bb[2].max(q[0]),
                        bb[3].max(q[1]),
                    ];
                }
                (p.id.clone(), p.polygon_local.clone(), bb)
            })
            .collect();
        PlotIndex { plots }
    }

    /// Whether there are no plots.
    pub fn is_empty(&self) -> bool {
        self.plots.is_empty()
    }

    /// The plot containing `p` (east, north metres), deepest-inside on overlaps.
    pub fn locate(&self, p: Point) -> Option<&str> {
        let mut best: Option<(&str, f64)> = None;
        for (id, ring, bb) in &self.plots {
            if p[0] < bb[0] || p[0] > bb[2] || p[1] < bb[1] || p[1] > bb[3] {
                continue;
            }
            if polygon::contains(ring, p) {
                let depth = polygon::distance_to_boundary(ring, p);
                if best.is_none_or(|(_, d)| depth > d) {
                    best = Some((id, depth));
                }
            }
        }
        best.map(|(id, _)| id)
    }

    /// The plot whose boundary is nearest to `p`, and that distance in metres.
    pub fn nearest(&self, p: Point) -> Option<(&str, f64)> {
        self.plots
            .iter()
            .map(|(id, ring, _)| (id.as_str(), polygon::distance_to_boundary(ring, p)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }
}

fn same_ring(a: &[Point], b: &[Point]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            (p[0] - q[0]).abs() <= SAME_VERTEX_DEG && (p[1] - q[1]).abs() <= SAME_VERTEX_DEG
        })
}

/// The field origin for a first import: the centre of the plots' lon/lat extent.
fn field_origin(features: &[PlotFeature]) -> LocalFrame {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in features.iter().flat_map(|f| &f.ring_lon_lat) {
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    LocalFrame::new(0.5 * (lo[1] + hi[1]), 0.5 * (lo[0] + hi[0]), 0.0)
}

impl Archive {
    /// Import the plots of a GeoJSON file (see the module docs for the rules).
    pub fn import_plots(&mut self, path: &Path, opts: &ImportOptions) -> Result<ImportReport> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let features = geojson::parse_plots(path, &text, &opts.id_property)?;
        if let Some(sp) = &opts.spacing {
            sp.validate()?;
        }
        let report = self.import_plot_features(path, &features, opts.replace)?;
        if let Some(sp) = &opts.spacing {
            self.set_plant_spacing(sp)?;
        }
        Ok(report)
    }

    /// Store the field's plant spacing; returns the one it replaced. The field must exist
    /// (plots imported): the spacing belongs to it.
    ///
    /// # Errors
    /// A spacing that is not a length; no field yet; SQLite errors.
    pub fn set_plant_spacing(
        &mut self,
        spacing: &crate::geo::PlantSpacing,
    ) -> Result<crate::geo::PlantSpacing> {
        spacing.validate()?;
        let old = self.plant_spacing()?;
        let n = self.conn_mut().execute(
            "UPDATE field SET plant_in_row_m = ?1, row_spacing_m = ?2 WHERE id = 1",
            params![spacing.in_row_m, spacing.between_rows_m],
        )?;
        if n == 0 {
            return Err(Error::Archive {
                path: self.db_path(),
                reason: "no field yet: import plots first (`haulm plots import`)".into(),
            });
        }
        Ok(old)
    }

    /// Import already-parsed plot features; `path` names the source in errors.
    pub fn import_plot_features(
        &mut self,
        path: &Path,
        features: &[PlotFeature],
        replace: bool,
    ) -> Result<ImportReport> {
        let existing_frame = self.field_frame()?;
        let existing: Vec<Plot> = self.plots()?;
        let mut report = ImportReport::default();
        let frame = match existing_frame {
            Some(f) => f,
            None => {
                report.field_created = true;
                field_origin(features)
            }
        };
        // Project and validate everything before touching the database.
        struct Ready<'a> {
            f: &'a PlotFeature,
            local: Vec<Point>,
            area_m2: f64,
            centroid: Point,
        }
        let mut ready = Vec::with_capacity(features.len());
        for (i, f) in features.iter().enumerate() {
            let bad =
                |msg: String| Error::input(path, format!("feature {i} (plot {:?}): {msg}", f.id));
            let local: Vec<Point> = f
                .ring_lon_lat
                .iter()
                .map(|p| frame.to_en(p[1], p[0]))
                .collect();
            polygon::validate_ring(&local).map_err(bad)?;
            let centroid = polygon::centroid(&local);
            let r = centroid[0].hypot(centroid[1]);
            if r > MAX_FIELD_RADIUS_M {
                return Err(bad(format!(
                    "lies {:.0} km from the field origin ({:.6}°N, {:.6}°E); another field, \
                     or positions in (lat, lon) order? GeoJSON is (lon, lat)",
                    r / 1000.0,
                    frame.lat0_deg,
                    frame.lon0_deg
                )));
            }
            ready.push(Ready {
                area_m2: polygon::area(&local),
                f,
                local,
                centroid,
            });
        }
        for r in &ready {
            let old = existing.iter().find(|p| p.id == r.f.id);
            if let Some(old) = old
                && !same_ring(&old.polygon_wgs84, &r.f.ring_lon_lat)
                && !replace
            {
                return Err(Error::input(
                    path,
                    format!(
                        "plot {:?}: its polygon differs from the archived one; use --replace \
                         to change it (its frames are then re-assigned)",
                        r.f.id
                    ),
                ));
            }
        }

        let now = now_utc();
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        if report.field_created {
            // Another process may have fixed the frame since we looked: then start over.
            let raced: Option<i64> = tx
                .query_row("SELECT id FROM field WHERE id = 1", [], |r| r.get(0))
                .optional()?;
            if raced.is_some() {
                drop(tx);
                return self.import_plot_features(path, features, replace);
            }
            tx.execute(
                "INSERT INTO field (id, origin_lat_deg, origin_lon_deg, origin_alt_m, \
                 created_at_utc) VALUES (1, ?1, ?2, ?3, ?4)",
                params![frame.lat0_deg, frame.lon0_deg, frame.alt0_m, now],
            )?;
        }
        for r in &ready {
            let geometry = geojson::polygon_geometry(&r.f.ring_lon_lat);
            let local_json = serde_json::to_string(&r.local)
                .map_err(|e| Error::Other(format!("cannot encode a ring: {e}")))?;
            match existing.iter().find(|p| p.id == r.f.id) {
                None => {
                    tx.execute(
                        "INSERT INTO plot (id, name, role, polygon_wgs84_geojson, \
                         polygon_local_json, area_m2, centroid_east_m, centroid_north_m, \
                         imported_at_utc) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                        params![
                            r.f.id,
                            r.f.name,
                            r.f.role,
                            geometry,
                            local_json,
                            r.area_m2,
                            r.centroid[0],
                            r.centroid[1],
                            now
                        ],
                    )?;
                    report.added.push(r.f.id.clone());
                }
                Some(old) if !same_ring(&old.polygon_wgs84, &r.f.ring_lon_lat) => {
                    tx.execute(
                        "UPDATE plot SET name = ?2, role = ?3, polygon_wgs84_geojson = ?4, \
                         polygon_local_json = ?5, area_m2 = ?6, centroid_east_m = ?7, \
                         centroid_north_m = ?8, imported_at_utc = ?9 WHERE id = ?1",
                        params![
                            r.f.id,
                            r.f.name,
                            r.f.role,
                            geometry,
                            local_json,
                            r.area_m2,
                            r.centroid[0],
                            r.centroid[1],
                            now
                        ],
                    )?;
                    report.replaced.push(r.f.id.clone());
                }
                Some(old) if old.name != r.f.name || old.role != r.f.role => {
                    tx.execute(
                        "UPDATE plot SET name = ?2, role = ?3 WHERE id = ?1",
                        params![r.f.id, r.f.name, r.f.role],
                    )?;
                    report.renamed.push(r.f.id.clone());
                }
                Some(_) => report.unchanged.push(r.f.id.clone()),
            }
        }
        if !report.replaced.is_empty() {
            report.frames_reassigned = reassign_frames(&tx)?;
            // A reference whose frame no longer lies in its plot cannot stand for it.
            report.references_dropped = tx.execute(
                "UPDATE reference SET superseded_at_utc = ?1 WHERE superseded_at_utc IS NULL \
                 AND plot_id IS NOT (SELECT f.plot_id FROM frame f WHERE f.id = frame_id)",
                [&now],
            )?;
        }
        tx.commit()?;
        Ok(report)
    }
}

/// Re-assign every positioned frame to the plots now in `plot`; returns how many changed.
fn reassign_frames(tx: &rusqlite::Transaction<'_>) -> Result<usize> {
    let plots: Vec<Plot> = {
        let mut st = tx.prepare("SELECT id, polygon_local_json FROM plot")?;
        let rows = st.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))?;
        let mut out = Vec::new();
        for row in rows {
            let (id, local) = row?;
            let polygon_local: Vec<Point> = serde_json::from_str(&local)
                .map_err(|e| Error::Other(format!("plot {id:?}: corrupt local ring: {e}")))?;
            out.push(Plot {
                id,
                name: String::new(),
                polygon_wgs84: Vec::new(),
                polygon_local,
                area_m2: 0.0,
                role: String::new(),
                centroid_local: [0.0; 2],
            });
        }
        out
    };
    let index = PlotIndex::new(&plots);
    let frames: Vec<(i64, f64, f64, Option<String>)> = {
        let mut st =
            tx.prepare("SELECT id, east_m, north_m, plot_id FROM frame WHERE east_m IS NOT NULL")?;
        st.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))?
            .collect::<rusqlite::Result<_>>()?
    };
    let mut upd = tx.prepare("UPDATE frame SET plot_id = ?2 WHERE id = ?1")?;
    let mut changed = 0;
    for (id, e, n, old) in frames {
        let new = index.locate([e, n]);
        if new != old.as_deref() {
            upd.execute(params![id, new])?;
            changed += 1;
        }
    }
    Ok(changed)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A `w`×`h` m rectangle with its south-west corner `(e, n)` m from (55.0 N, 11.0 E).
    pub(crate) fn rect(id: &str, e: f64, n: f64, w: f64, h: f64) -> PlotFeature {
        let f = LocalFrame::new(55.0, 11.0, 0.0);
        let corners = [[e, n], [e + w, n], [e + w, n + h], [e, n + h], [e, n]];
        PlotFeature {
            id: id.into(),
            name: format!("plot {id}"),
            role: "plot".into(),
            ring_lon_lat: corners
                .iter()
                .map(|c| {
                    let (lat, lon, _) = f.to_wgs84(c[0], c[1], 0.0);
                    [lon, lat]
                })
                .collect(),
        }
    }

    #[test]
    fn import_projects_areas_and_is_idempotent() {
        let d = tempfile::tempdir().unwrap();
        let mut a = Archive::open(d.path()).unwrap();
        let feats = vec![
            rect("A", 0.0, 0.0, 10.0, 3.0),
            rect("B", 12.0, 0.0, 10.0, 3.0),
        ];
        let r = a
            .import_plot_features(Path::new("p.geojson"), &feats, false)
            .unwrap();
        assert!(r.field_created);
        assert_eq!(r.added, ["A", "B"]);
        let plots = a.plots().unwrap();
        // Projected back through the field frame, 30 m² each to well under a cm².
        for p in &plots {
            assert!((p.area_m2 - 30.0).abs() < 1e-3, "{}: {}", p.id, p.area_m2);
        }
        let dx = plots[1].centroid_local[0] - plots[0].centroid_local[0];
        assert!((dx - 12.0).abs() < 1e-3, "{dx}");
        let r = a
            .import_plot_features(Path::new("p.geojson"), &feats, false)
            .unwrap();
        assert_eq!(r.unchanged, ["A", "B"]);
        assert!(r.added.is_empty() && !r.field_created);
        // The field origin sits in the middle of the extent (11 m east, 1.5 m north of 55/11).
        let f = a.field_frame().unwrap().unwrap();
        let o = LocalFrame::new(55.0, 11.0, 0.0).to_en(f.lat0_deg, f.lon0_deg);
        assert!(
            (o[0] - 11.0).abs() < 1e-3 && (o[1] - 1.5).abs() < 1e-3,
            "{o:?}"
        );
    }

    #[test]
    fn changed_polygon_needs_replace_and_reassigns_frames() {
        let d = tempfile::tempdir().unwrap();
        let mut a = Archive::open(d.path()).unwrap();
        let p = Path::new("p.geojson");
        a.import_plot_features(p, &[rect("A", 0.0, 0.0, 10.0, 3.0)], false)
            .unwrap();
        let moved = [rect("A", 0.0, 0.0, 20.0, 3.0)];
        let e = a
            .import_plot_features(p, &moved, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--replace") && e.contains("\"A\""), "{e}");
        assert_eq!(a.plot("A").unwrap().unwrap().area_m2.round(), 30.0);
        let r = a.import_plot_features(p, &moved, true).unwrap();
        assert_eq!(r.replaced, ["A"]);
        assert!((a.plot("A").unwrap().unwrap().area_m2 - 60.0).abs() < 1e-3);
        // A name change alone goes through without --replace.
        let mut renamed = moved.clone();
        renamed[0].name = "Robert'); DROP TABLE plot;--".into();
        let r = a.import_plot_features(p, &renamed, false).unwrap();
        assert_eq!(r.renamed, ["A"]);
        assert_eq!(
            a.plot("A").unwrap().unwrap().name,
            "Robert'); DROP TABLE plot;--"
        );
    }

    #[test]
    fn invalid_and_far_plots_import_nothing() {
        let d = tempfile::tempdir().unwrap();
        let mut a = Archive::open(d.path()).unwrap();
        let p = Path::new("bad.geojson");
        let mut bow = rect("X", 0.0, 0.0, 5.0, 5.0);
        bow.ring_lon_lat.swap(1, 2);
        let e = a
            .import_plot_features(p, &[rect("A", 0.0, 0.0, 5.0, 5.0), bow], false)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.geojson: feature 1 (plot \"X\")"), "{e}");
        assert!(e.contains("intersects itself"), "{e}");
        assert!(a.plots().unwrap().is_empty());
        assert!(a.field_frame().unwrap().is_none());
        a.import_plot_features(p, &[rect("A", 0.0, 0.0, 5.0, 5.0)], false)
            .unwrap();
        // The same file in (lat, lon) order: every value is in range, but it lands far away.
        let mut swapped = rect("S", 30.0, 0.0, 5.0, 5.0);
        for q in &mut swapped.ring_lon_lat {
            q.swap(0, 1);
        }
        let e = a
            .import_plot_features(p, &[swapped], false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("(lat, lon)"), "{e}");
        assert_eq!(a.plots().unwrap().len(), 1);
    }

    #[test]
    fn locate_prefers_the_deeper_plot_on_a_shared_edge() {
        let plot = |id: &str, e: f64| Plot {
            id: id.into(),
            name: id.into(),
            polygon_wgs84: vec![],
            polygon_local: vec![
                [e, 0.0],
                [e + 10.0, 0.0],
                [e + 10.0, 4.0],
                [e, 4.0],
                [e, 0.0],
            ],
            area_m2: 40.0,
            role: "plot".into(),
            centroid_local: [e + 5.0, 2.0],
        };
        let idx = PlotIndex::new(&[plot("A", 0.0), plot("B", 10.0)]);
        assert_eq!(idx.locate([5.0, 2.0]), Some("A"));
        assert_eq!(idx.locate([10.5, 2.0]), Some("B"));
        assert_eq!(idx.locate([9.99, 2.0]), Some("A"));
        assert_eq!(idx.locate([25.0, 2.0]), None);
        let (id, dist) = idx.nearest([25.0, 2.0]).unwrap();
        assert_eq!(id, "B");
        assert!((dist - 5.0).abs() < 1e-12);
    }
}
