//! The season as one OGC GeoPackage 1.3 (`haulm export --format gpkg`), for QGIS and
//! any other GDAL-based GIS.
//!
//! # Layers
//!
//! All in WGS84 lon/lat (EPSG:4326), as the GeoJSON export; every layer is created even
//! when it has no feature, so a project file made early in the season keeps working.
//!
//! - `plots` (polygons): each plot with its latest values and flag, the same attributes
//!   as the GeoJSON export ([`super::export::geojson`]).
//! - `plot_weeks` (polygons): one feature per plot and week, with `date` and `date_end`
//!   (`DATE` columns: the next week's date of that plot, or a week on) so QGIS's temporal
//!   controller plays the season, and the week's volume, dry matter, growth, flag and QA.
//! - `samples` (polygons): one feature per destructive sample with its weights; the
//!   geometry is the removed area calibrate measured, NULL before calibrate or when the
//!   sample scan had no GNSS pose.
//! - `frames` (points): every archived frame at the camera's GNSS position (NULL without a
//!   fix), with its stamp, bag, plot and whether the season accepted or rejected it.
//! - `scouting_points` (points): the plots on watch or alert, at the point and with the
//!   words the report's stress section gives a scout.
//!
//! # Writing
//!
//! The file is written beside `--out` under a temporary name and renamed over it only
//! once complete, so a failure leaves the old file (or none), never half of one.
//! Geometries are GeoPackage binary blobs ([`crate::geo::gpkg`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use chrono::{DateTime, Duration};
use rusqlite::types::Value as Sql;
use rusqlite::{Connection, params};
use serde::Serialize;
use serde_json::Value;

use super::export::{ccw_closed, properties};
use super::model::{Interval, ReportModel};
use crate::archive::{Archive, FrameFilter, FrameRecord};
use crate::calibration::store::{Footprint, StoredSample};
use crate::geo::LocalFrame;
use crate::geo::gpkg::Geometry;
use crate::season::store::FrameStatus;
use crate::{Error, Result};

/// The SRS every layer is written in: WGS84 longitude/latitude.
pub const SRS_ID: i32 = 4326;
/// `PRAGMA application_id` of a GeoPackage: ASCII "GPKG".
pub const APPLICATION_ID: i32 = 0x4750_4B47;
/// `PRAGMA user_version` of GeoPackage 1.3.0.
pub const USER_VERSION: i32 = 10300;

/// EPSG:4326 as OGC WKT, as GDAL writes it into `gpkg_spatial_ref_sys`.
const WGS84_WKT: &str = "GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\",SPHEROID[\"WGS 84\",6378137,\
298.257223563,AUTHORITY[\"EPSG\",\"7030\"]],AUTHORITY[\"EPSG\",\"6326\"]],PRIMEM[\"Greenwich\",0,\
AUTHORITY[\"EPSG\",\"8901\"]],UNIT[\"degree\",0.0174532925199433,AUTHORITY[\"EPSG\",\"9122\"]],\
AXIS[\"Latitude\",NORTH],AXIS[\"Longitude\",EAST],AUTHORITY[\"EPSG\",\"4326\"]]";

/// The tables every GeoPackage with features has (GeoPackage 1.3, §1.1.2, §1.1.3, §2.1.5).
const CORE_TABLES: &str = "
CREATE TABLE gpkg_spatial_ref_sys (
    srs_name TEXT NOT NULL,
    srs_id INTEGER PRIMARY KEY,
    organization TEXT NOT NULL,
    organization_coordsys_id INTEGER NOT NULL,
    definition TEXT NOT NULL,
    description TEXT
);
CREATE TABLE gpkg_contents (
    table_name TEXT NOT NULL PRIMARY KEY,
    data_type TEXT NOT NULL,
    identifier TEXT UNIQUE,
    description TEXT DEFAULT '',
    last_change DATETIME NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
    min_x DOUBLE, min_y DOUBLE, max_x DOUBLE, max_y DOUBLE,
    srs_id INTEGER,
    CONSTRAINT fk_gc_r_srs_id FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys(srs_id)
);
CREATE TABLE gpkg_geometry_columns (
    table_name TEXT NOT NULL,
    column_name TEXT NOT NULL,
    geometry_type_name TEXT NOT NULL,
    srs_id INTEGER NOT NULL,
    z TINYINT NOT NULL,
    m TINYINT NOT NULL,
    CONSTRAINT pk_geom_cols PRIMARY KEY (table_name, column_name),
    CONSTRAINT uk_gc_table_name UNIQUE (table_name),
    CONSTRAINT fk_gc_tn FOREIGN KEY (table_name) REFERENCES gpkg_contents(table_name),
    CONSTRAINT fk_gc_srs FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys(srs_id)
);
";

/// A column's GeoPackage data type (§1.1.1.1.3, Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Col {
    /// UTF-8 text.
    Text,
    /// 64-bit float.
    Real,
    /// 64-bit integer.
    Integer,
    /// ISO-8601 date text, `YYYY-MM-DD`.
    Date,
    /// ISO-8601 UTC timestamp text, `YYYY-MM-DDTHH:MM:SS.SSSZ`.
    DateTime,
}

impl Col {
    fn sql(self) -> &'static str {
        match self {
            Col::Text => "TEXT",
            Col::Real => "DOUBLE",
            Col::Integer => "INTEGER",
            Col::Date => "DATE",
            Col::DateTime => "DATETIME",
        }
    }
}

/// One feature: its geometry (`None`: NULL) and one value per column.
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    /// The geometry; invalid ones are written as NULL too.
    pub geometry: Option<Geometry>,
    /// The attribute values, in the layer's column order.
    pub values: Vec<Sql>,
}

/// One features table.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    /// Table name (also the `gpkg_contents` identifier).
    pub name: &'static str,
    /// One line for `gpkg_contents.description`.
    pub description: &'static str,
    /// `POINT` or `POLYGON`.
    pub geometry_type: &'static str,
    /// Attribute columns after `fid` and `geom`.
    pub columns: Vec<(&'static str, Col)>,
    /// The features.
    pub features: Vec<Feature>,
}

/// What the export wrote: features per layer, in layer order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Written {
    /// The GeoPackage.
    pub path: PathBuf,
    /// `(layer, feature count)`.
    pub layers: Vec<(String, usize)>,
}

fn text(s: impl Into<String>) -> Sql {
    Sql::Text(s.into())
}

fn real(v: Option<f64>) -> Sql {
    v.filter(|x| x.is_finite()).map_or(Sql::Null, Sql::Real)
}

fn int(v: Option<i64>) -> Sql {
    v.map_or(Sql::Null, Sql::Integer)
}

fn opt_text(v: Option<impl Into<String>>) -> Sql {
    v.map_or(Sql::Null, text)
}

fn date(d: chrono::NaiveDate) -> Sql {
    text(d.format("%Y-%m-%d").to_string())
}

/// A polygon from an open or closed `[lon, lat]` ring (`None` under three positions).
fn polygon(ring: &[[f64; 2]]) -> Option<Geometry> {
    (ring.len() >= 3).then(|| Geometry::Polygon(vec![ccw_closed(ring)]))
}

/// The `plots` columns: exactly the GeoJSON export's properties, typed.
const PLOT_COLUMNS: [(&str, Col); 17] = [
    ("plot_id", Col::Text),
    ("name", Col::Text),
    ("role", Col::Text),
    ("area_m2", Col::Real),
    ("flag", Col::Text),
    ("flag_since", Col::Date),
    ("reason", Col::Text),
    ("date", Col::Date),
    ("days_after_reference", Col::Integer),
    ("dm_g_m2", Col::Real),
    ("dm_low_g_m2", Col::Real),
    ("dm_high_g_m2", Col::Real),
    ("growth_rate_g_m2_day", Col::Real),
    ("growth_delta_g_m2_day", Col::Real),
    ("canopy_volume_l", Col::Real),
    ("qa", Col::Text),
    ("calibration_version", Col::Integer),
];

/// A GeoJSON property value in a column of type `col`.
fn from_json(v: Option<&Value>, col: Col) -> Sql {
    match v {
        Some(Value::String(s)) => text(s.as_str()),
        Some(Value::Bool(b)) => Sql::Integer(i64::from(*b)),
        Some(Value::Number(n)) => match col {
            Col::Integer => n.as_i64().map_or_else(|| real(n.as_f64()), Sql::Integer),
            _ => real(n.as_f64()),
        },
        _ => Sql::Null,
    }
}

/// The plots with their latest values and flag.
pub fn plots_layer(model: &ReportModel) -> Layer {
    let features = model
        .plots
        .iter()
        .map(|p| {
            let props = properties(model, p);
            Feature {
                geometry: polygon(&p.polygon_wgs84),
                values: PLOT_COLUMNS
                    .iter()
                    .map(|&(name, col)| from_json(props.get(name), col))
                    .collect(),
            }
        })
        .collect();
    Layer {
        name: "plots",
        description: "plots with their latest values and flag",
        geometry_type: "POLYGON",
        columns: PLOT_COLUMNS.to_vec(),
        features,
    }
}

/// One feature per plot-week, dated for QGIS's temporal controller.
pub fn plot_weeks_layer(model: &ReportModel) -> Layer {
    let bounds = |i: Option<Interval>| {
        (
            real(i.map(|v| v.value)),
            real(i.and_then(|v| v.lower)),
            real(i.and_then(|v| v.upper)),
        )
    };
    let mut features = Vec::new();
    for p in &model.plots {
        for (k, w) in p.weeks.iter().enumerate() {
            // A week holds until the plot's next scan, so the map never blinks between
            // weeks; the last one holds for a week.
            let end = p
                .weeks
                .get(k + 1)
                .map_or(w.date + Duration::days(7), |n| n.date);
            let (dm, dm_lo, dm_hi) = bounds(w.dm_g_m2);
            let (vol, vol_lo, vol_hi) = bounds(w.volume_l);
            features.push(Feature {
                geometry: polygon(&p.polygon_wgs84),
                values: vec![
                    text(p.id.as_str()),
                    date(w.date),
                    date(end),
                    int(w.days_after_reference),
                    dm,
                    dm_lo,
                    dm_hi,
                    real(w.growth_rate.map(|g| g.value)),
                    real(w.growth_delta.map(|g| g.value)),
                    vol,
                    vol_lo,
                    vol_hi,
                    text(w.flag.as_str()),
                    text(w.reason.as_str()),
                    text(w.method.as_str()),
                    int(w.calibration_version),
                    text(w.qa.badge().as_str()),
                    Sql::Integer(i64::from(w.qa.frames_used)),
                    Sql::Integer(i64::from(w.qa.frames_rejected)),
                    real(w.qa.valid_depth_fraction),
                    real(w.qa.icp_fitness),
                ],
            });
        }
    }
    Layer {
        name: "plot_weeks",
        description: "one feature per plot and week: the season for the temporal controller",
        geometry_type: "POLYGON",
        columns: vec![
            ("plot_id", Col::Text),
            ("date", Col::Date),
            ("date_end", Col::Date),
            ("days_after_reference", Col::Integer),
            ("dm_g_m2", Col::Real),
            ("dm_low_g_m2", Col::Real),
            ("dm_high_g_m2", Col::Real),
            ("growth_rate_g_m2_day", Col::Real),
            ("growth_delta_g_m2_day", Col::Real),
            ("canopy_volume_l", Col::Real),
            ("canopy_volume_low_l", Col::Real),
            ("canopy_volume_high_l", Col::Real),
            ("flag", Col::Text),
            ("reason", Col::Text),
            ("method", Col::Text),
            ("calibration_version", Col::Integer),
            ("qa", Col::Text),
            ("frames_used", Col::Integer),
            ("frames_rejected", Col::Integer),
            ("valid_depth_fraction", Col::Real),
            ("icp_fitness", Col::Real),
        ],
        features,
    }
}

/// One feature per sample; the footprint (field frame) placed through `field`.
pub fn samples_layer(
    samples: &[StoredSample],
    footprints: &[Footprint],
    field: Option<&LocalFrame>,
) -> Layer {
    let by_id: BTreeMap<&str, &Footprint> = footprints
        .iter()
        .map(|f| (f.sample_id.as_str(), f))
        .collect();
    let features = samples
        .iter()
        .map(|s| {
            let fp = by_id.get(s.sample_id.as_str());
            let ring: Option<Vec<[f64; 2]>> = fp
                .and_then(|f| f.ring_local.as_ref())
                .zip(field)
                .map(|(ring, lf)| {
                    ring.iter()
                        .map(|c| {
                            let (lat, lon, _) = lf.to_wgs84(c[0], c[1], 0.0);
                            [lon, lat]
                        })
                        .collect()
                });
            Feature {
                geometry: ring.as_deref().and_then(polygon),
                values: vec![
                    text(s.sample_id.as_str()),
                    text(s.plot_id.as_str()),
                    date(s.date),
                    real(Some(s.fresh_weight_g)),
                    real(Some(s.dry_weight_g)),
                    Sql::Integer(i64::from(s.plants)),
                    opt_text(s.split.map(|r| r.as_str())),
                    opt_text(s.note.as_deref()),
                    real(fp.map(|f| f.area_m2)),
                    int(fp.map(|f| f.version)),
                ],
            }
        })
        .collect();
    Layer {
        name: "samples",
        description: "destructive samples; geometry: the removed area calibrate measured",
        geometry_type: "POLYGON",
        columns: vec![
            ("sample_id", Col::Text),
            ("plot_id", Col::Text),
            ("date", Col::Date),
            ("fresh_weight_g", Col::Real),
            ("dry_weight_g", Col::Real),
            ("plants", Col::Integer),
            ("split", Col::Text),
            ("note", Col::Text),
            ("footprint_area_m2", Col::Real),
            ("footprint_calibration_version", Col::Integer),
        ],
        features,
    }
}

/// Every frame at its camera position, with the season's verdict on it.
pub fn frames_layer(frames: &[FrameRecord], statuses: &[FrameStatus]) -> Layer {
    let by_id: BTreeMap<i64, &FrameStatus> = statuses.iter().map(|s| (s.frame_id, s)).collect();
    let features = frames
        .iter()
        .map(|f| {
            let t = DateTime::from_timestamp(
                f.stamp_ns.div_euclid(1_000_000_000),
                f.stamp_ns.rem_euclid(1_000_000_000) as u32,
            );
            let st = by_id.get(&f.id);
            let status = match st {
                Some(s) if s.accepted => "accepted",
                Some(_) => "rejected",
                None => "not estimated",
            };
            Feature {
                geometry: Some(Geometry::Point([f.lon_deg, f.lat_deg])),
                values: vec![
                    Sql::Integer(f.id),
                    text(f.bag_sha256.as_str()),
                    text(f.kind.as_str()),
                    Sql::Integer(f.frame_index),
                    Sql::Integer(f.stamp_ns),
                    opt_text(t.map(|t| t.format("%Y-%m-%dT%H:%M:%S%.3fZ").to_string())),
                    opt_text(t.map(|t| t.format("%Y-%m-%d").to_string())),
                    opt_text(f.plot_id.as_deref()),
                    text(status),
                    opt_text(st.map(|s| s.reason.as_str())),
                    real(Some(f.alt_m)),
                    real(f.heading_rad),
                    text(f.heading_quality.as_str()),
                    real(Some(f.valid_depth_fraction)),
                ],
            }
        })
        .collect();
    Layer {
        name: "frames",
        description: "archived frames at the camera's GNSS position",
        geometry_type: "POINT",
        columns: vec![
            ("frame_id", Col::Integer),
            ("bag_sha256", Col::Text),
            ("bag_kind", Col::Text),
            ("frame_index", Col::Integer),
            ("stamp_ns", Col::Integer),
            ("time", Col::DateTime),
            ("date", Col::Date),
            ("plot_id", Col::Text),
            ("status", Col::Text),
            ("reason", Col::Text),
            ("alt_m", Col::Real),
            ("heading_rad_ccw_from_east", Col::Real),
            ("heading_quality", Col::Text),
            ("valid_depth_fraction", Col::Real),
        ],
        features,
    }
}

/// The plots on watch or alert (alerts first), where and what the report asks a scout
/// to look at.
pub fn scouting_layer(model: &ReportModel) -> Layer {
    let features = model
        .flagged()
        .into_iter()
        .map(|p| {
            let start_in = p.change_map.as_ref().and_then(super::weakest_quarter);
            Feature {
                geometry: super::pages::centroid(&p.polygon_wgs84).map(Geometry::Point),
                values: vec![
                    text(p.id.as_str()),
                    text(p.name.as_str()),
                    text(p.flag().as_str()),
                    opt_text(p.flagged_since().map(|d| d.format("%Y-%m-%d").to_string())),
                    opt_text(p.weeks.last().map(|w| w.reason.as_str())),
                    text(start_in.unwrap_or("whole plot")),
                    opt_text(
                        p.weeks
                            .last()
                            .map(|w| w.date.format("%Y-%m-%d").to_string()),
                    ),
                ],
            }
        })
        .collect();
    Layer {
        name: "scouting_points",
        description: "plots on watch or alert: where to scout",
        geometry_type: "POINT",
        columns: vec![
            ("plot_id", Col::Text),
            ("name", Col::Text),
            ("flag", Col::Text),
            ("flag_since", Col::Date),
            ("reason", Col::Text),
            ("start_in", Col::Text),
            ("date", Col::Date),
        ],
        features,
    }
}

/// Every layer of the export: the model's plots and weeks, and the archive's samples and
/// frames, read through their stores.
pub fn layers(archive: &Archive, model: &ReportModel) -> Result<Vec<Layer>> {
    let samples = crate::calibration::store::samples(archive)?;
    let footprints = crate::calibration::store::footprints(archive, None)?;
    let field = archive.field_frame()?;
    let frames = archive.frames(&FrameFilter::default())?;
    let statuses = match crate::season::store::latest_fingerprint(archive, None)? {
        Some((fp, cal)) => crate::season::store::frame_statuses(archive, &fp, &cal)?,
        None => Vec::new(),
    };
    Ok(vec![
        plots_layer(model),
        plot_weeks_layer(model),
        samples_layer(&samples, &footprints, field.as_ref()),
        frames_layer(&frames, &statuses),
        scouting_layer(model),
    ])
}

/// Write `archive`'s season (its report `model`) as the GeoPackage `path`.
pub fn export(archive: &Archive, model: &ReportModel, path: &Path) -> Result<Written> {
    let layers = layers(archive, model)?;
    write(path, &layers)?;
    Ok(Written {
        path: path.to_path_buf(),
        layers: layers
            .iter()
            .map(|l| (l.name.to_string(), l.features.len()))
            .collect(),
    })
}

/// Removes the temporary file (and a journal SQLite may have left) unless disarmed.
struct TmpFile(Option<PathBuf>);

impl Drop for TmpFile {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(&p);
            let mut j = p.into_os_string();
            j.push("-journal");
            let _ = std::fs::remove_file(j);
        }
    }
}

/// Write `layers` as a GeoPackage at `path`, replacing it atomically.
///
/// # Errors
/// I/O and SQLite failures, naming `path`; the old file, if any, is left as it was.
pub fn write(path: &Path, layers: &[Layer]) -> Result<()> {
    let bad = |reason: &str| Error::io(path, std::io::Error::other(reason.to_string()));
    let name = path
        .file_name()
        .ok_or_else(|| bad("not a file name"))?
        .to_string_lossy()
        .into_owned();
    if path.is_dir() {
        return Err(bad("is a directory"));
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    // Same directory, so the rename cannot cross file systems.
    let tmp = dir.join(format!(".{name}.{}.part", std::process::id()));
    let mut guard = TmpFile(Some(tmp.clone()));
    // a copy left by a killed export of this pid
    if let Err(e) = std::fs::remove_file(&tmp)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        return Err(Error::io(&tmp, e));
    }
    let sql = |e: rusqlite::Error| bad(&format!("writing the GeoPackage: {e}"));
    let mut conn = Connection::open(&tmp).map_err(sql)?;
    fill(&mut conn, layers).map_err(sql)?;
    conn.close().map_err(|(_, e)| sql(e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    guard.0 = None;
    Ok(())
}

/// `"name"`, quoted for SQL (names here are constants, but quoting keeps any legal).
fn ident(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\""))
}

fn fill(conn: &mut Connection, layers: &[Layer]) -> rusqlite::Result<()> {
    conn.pragma_update(None, "application_id", APPLICATION_ID)?;
    conn.pragma_update(None, "user_version", USER_VERSION)?;
    let tx = conn.transaction()?;
    tx.execute_batch(CORE_TABLES)?;
    let mut srs = tx.prepare(
        "INSERT INTO gpkg_spatial_ref_sys (srs_name, srs_id, organization, \
         organization_coordsys_id, definition, description) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
    )?;
    // -1 and 0 are required in every GeoPackage (§1.1.2.1.2).
    srs.execute(params![
        "Undefined cartesian SRS",
        -1,
        "NONE",
        -1,
        "undefined",
        "undefined cartesian coordinate reference system"
    ])?;
    srs.execute(params![
        "Undefined geographic SRS",
        0,
        "NONE",
        0,
        "undefined",
        "undefined geographic coordinate reference system"
    ])?;
    srs.execute(params![
        "WGS 84 geodetic",
        SRS_ID,
        "EPSG",
        SRS_ID,
        WGS84_WKT,
        "longitude/latitude coordinates in decimal degrees on the WGS 84 spheroid"
    ])?;
    drop(srs);
    for layer in layers {
        let cols: String = layer
            .columns
            .iter()
            .map(|(n, c)| format!(", {} {}", ident(n), c.sql()))
            .collect();
        tx.execute_batch(&format!(
            "CREATE TABLE {} (fid INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, geom {}{cols});",
            ident(layer.name),
            layer.geometry_type
        ))?;
        let marks: String = (0..layer.columns.len()).map(|_| ", ?").collect();
        let names: String = layer
            .columns
            .iter()
            .map(|(n, _)| format!(", {}", ident(n)))
            .collect();
        let mut ins = tx.prepare(&format!(
            "INSERT INTO {} (geom{names}) VALUES (?{marks})",
            ident(layer.name)
        ))?;
        let mut extent: Option<[f64; 4]> = None;
        for f in &layer.features {
            let blob = f.geometry.as_ref().and_then(|g| g.to_blob(SRS_ID));
            if blob.is_some()
                && let Some([x0, x1, y0, y1]) = f.geometry.as_ref().and_then(Geometry::envelope)
            {
                let [a0, a1, b0, b1] = extent.unwrap_or([x0, x1, y0, y1]);
                extent = Some([a0.min(x0), a1.max(x1), b0.min(y0), b1.max(y1)]);
            }
            let geom = blob.map_or(Sql::Null, Sql::Blob);
            ins.execute(rusqlite::params_from_iter(
                std::iter::once(&geom).chain(&f.values),
            ))?;
        }
        drop(ins);
        let [x0, x1, y0, y1] = extent.map_or([None; 4], |e| e.map(Some));
        tx.execute(
            "INSERT INTO gpkg_contents (table_name, data_type, identifier, description, \
             min_x, min_y, max_x, max_y, srs_id) VALUES (?1, 'features', ?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![layer.name, layer.description, x0, y0, x1, y1, SRS_ID],
        )?;
        tx.execute(
            "INSERT INTO gpkg_geometry_columns (table_name, column_name, geometry_type_name, \
             srs_id, z, m) VALUES (?1, 'geom', ?2, ?3, 0, 0)",
            params![layer.name, layer.geometry_type, SRS_ID],
        )?;
    }
    tx.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_columns_are_the_geojson_properties() {
        let m = crate::report::tests::model();
        let props = properties(&m, &m.plots[0]);
        let mut keys: Vec<&str> = props.keys().map(String::as_str).collect();
        let mut cols: Vec<&str> = PLOT_COLUMNS.iter().map(|c| c.0).collect();
        keys.sort_unstable();
        cols.sort_unstable();
        assert_eq!(keys, cols, "a GeoJSON property missing from the GeoPackage");
    }

    #[test]
    fn every_feature_has_a_value_per_column() {
        let m = crate::report::tests::model();
        for l in [plots_layer(&m), plot_weeks_layer(&m), scouting_layer(&m)] {
            assert!(!l.features.is_empty(), "{}", l.name);
            for f in &l.features {
                assert_eq!(f.values.len(), l.columns.len(), "{}", l.name);
            }
        }
        let weeks: usize = m.plots.iter().map(|p| p.weeks.len()).sum();
        assert_eq!(plot_weeks_layer(&m).features.len(), weeks);
        assert_eq!(scouting_layer(&m).features.len(), m.flagged().len());
    }

    #[test]
    fn a_week_lasts_until_the_next() {
        let m = crate::report::tests::model();
        let l = plot_weeks_layer(&m);
        let p = &m.plots[0];
        let (d, e) = (&l.features[0].values[1], &l.features[0].values[2]);
        assert_eq!(d, &date(p.weeks[0].date));
        assert_eq!(e, &date(p.weeks[1].date));
        let last = &l.features[p.weeks.len() - 1].values[2];
        assert_eq!(
            last,
            &date(p.weeks[p.weeks.len() - 1].date + Duration::days(7))
        );
    }

    fn read_back(path: &Path) -> Connection {
        Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).expect("open")
    }

    #[test]
    fn written_file_is_a_geopackage_with_every_layer_and_replaces_the_old_one() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("season.gpkg");
        std::fs::write(&path, b"an old export").expect("old");
        let m = crate::report::tests::model();
        let empty = frames_layer(&[], &[]);
        write(&path, &[plots_layer(&m), empty]).expect("write");
        let c = read_back(&path);
        let pragma = |p: &str| -> i64 {
            c.query_row(&format!("PRAGMA {p}"), [], |r| r.get(0))
                .expect(p)
        };
        assert_eq!(pragma("application_id"), 0x4750_4B47);
        assert_eq!(pragma("user_version"), 10300);
        let n = |sql: &str| -> i64 { c.query_row(sql, [], |r| r.get(0)).expect(sql) };
        assert_eq!(n("SELECT count(*) FROM plots"), m.plots.len() as i64);
        assert_eq!(n("SELECT count(*) FROM frames"), 0);
        assert_eq!(
            n("SELECT count(*) FROM gpkg_contents WHERE table_name IN ('plots', 'frames')"),
            2,
            "empty layers are listed too"
        );
        assert_eq!(
            n("SELECT count(*) FROM gpkg_spatial_ref_sys WHERE srs_id IN (-1, 0, 4326)"),
            3
        );
        let blob: Vec<u8> = c
            .query_row("SELECT geom FROM plots ORDER BY fid LIMIT 1", [], |r| {
                r.get(0)
            })
            .expect("geom");
        assert_eq!(&blob[..4], b"GP\x00\x03");
        let (min_x, max_y): (f64, f64) = c
            .query_row(
                "SELECT min_x, max_y FROM gpkg_contents WHERE table_name = 'plots'",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .expect("extent");
        let lon_min = m
            .plots
            .iter()
            .flat_map(|p| &p.polygon_wgs84)
            .map(|c| c[0])
            .fold(f64::INFINITY, f64::min);
        let lat_max = m
            .plots
            .iter()
            .flat_map(|p| &p.polygon_wgs84)
            .map(|c| c[1])
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!((min_x, max_y), (lon_min, lat_max));
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("dir")
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(left.len(), 1, "no temporary file left: {left:?}");
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("season.gpkg");
        std::fs::write(&path, b"an old export").expect("old");
        let m = crate::report::tests::model();
        // The same table twice: the second CREATE fails halfway through the write.
        let e = write(&path, &[plots_layer(&m), plots_layer(&m)]).expect_err("fails");
        let msg = e.to_string();
        assert!(
            msg.contains("season.gpkg") && msg.contains("already exists"),
            "{msg}"
        );
        assert_eq!(std::fs::read(&path).expect("old"), b"an old export");
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 1);
    }

    #[test]
    fn frames_without_a_fix_get_no_geometry_and_statuses_are_named() {
        let f = |id: i64, lat: f64| FrameRecord {
            id,
            bag_sha256: "a".repeat(64),
            bag_path: PathBuf::new(),
            kind: crate::archive::BagKind::Weekly,
            frame_index: id,
            stamp_ns: 1_623_000_000_123_000_000,
            lat_deg: lat,
            lon_deg: 9.5,
            alt_m: 40.0,
            heading_rad: None,
            heading_sigma_rad: None,
            heading_quality: "unknown".into(),
            plot_id: Some("P1".into()),
            valid_depth_fraction: 0.9,
        };
        let st = [FrameStatus {
            frame_id: 2,
            accepted: false,
            reason: "too little valid depth".into(),
        }];
        let l = frames_layer(&[f(1, f64::NAN), f(2, 56.2)], &st);
        assert_eq!(
            l.features[0]
                .geometry
                .as_ref()
                .and_then(|g| g.to_blob(SRS_ID)),
            None
        );
        assert!(
            l.features[1]
                .geometry
                .as_ref()
                .and_then(|g| g.to_blob(SRS_ID))
                .is_some()
        );
        let col = |name: &str| l.columns.iter().position(|c| c.0 == name).expect(name);
        assert_eq!(l.features[0].values[col("status")], text("not estimated"));
        assert_eq!(l.features[1].values[col("status")], text("rejected"));
        assert_eq!(
            l.features[1].values[col("time")],
            text("2021-06-06T17:20:00.123Z")
        );
    }
}
