//! Samples, calibration versions and sample footprints in the archive (`schema/0002`).
//!
//! Functions take a `rusqlite::Connection` (a `Transaction` derefs to one) so that callers
//! choose the transaction: a sample sheet is inserted in one transaction or not at all, and a
//! version, its sample rows and the footprints it measured are one transaction too.
//!
//! The newest version is the current one: a refit adds a version and so becomes current,
//! older versions stay, and estimates keep pointing at the version they used.

use chrono::NaiveDate;
use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use super::model::{Calibration, Role};
use super::samples::{RowError, SampleRow};
use super::search::SearchParams;
use super::{CalibrationVersion, Excluded};
use crate::{Error, Result};

/// A sample as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredSample {
    /// The technician's id.
    pub sample_id: String,
    /// The plot it was cut from.
    pub plot_id: String,
    /// Sampling date.
    pub date: NaiveDate,
    /// Fresh weight, g.
    pub fresh_weight_g: f64,
    /// Oven-dry weight, g.
    pub dry_weight_g: f64,
    /// The before bag.
    pub before_bag_sha256: String,
    /// The after bag.
    pub after_bag_sha256: String,
    /// A fixed split from the sheet.
    pub split: Option<Role>,
    /// Free text.
    pub note: Option<String>,
}

/// A sheet row ready to store: the row and its bags' hashes.
#[derive(Debug, Clone)]
pub struct NewSample<'a> {
    /// The validated row.
    pub row: &'a SampleRow,
    /// SHA-256 of the before bag (archived).
    pub before_sha256: String,
    /// SHA-256 of the after bag (archived).
    pub after_sha256: String,
}

impl NewSample<'_> {
    fn as_stored(&self) -> StoredSample {
        StoredSample {
            sample_id: self.row.sample_id.clone(),
            plot_id: self.row.plot_id.clone(),
            date: self.row.date,
            fresh_weight_g: self.row.fresh_weight_g,
            dry_weight_g: self.row.dry_weight_g,
            before_bag_sha256: self.before_sha256.clone(),
            after_bag_sha256: self.after_sha256.clone(),
            split: self.row.split,
            note: self.row.note.clone(),
        }
    }
}

/// What storing a sheet did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SampleCounts {
    /// New samples.
    pub added: usize,
    /// Samples already stored with the same values (re-import).
    pub unchanged: usize,
}

fn role_sql(r: Option<Role>) -> Option<&'static str> {
    r.map(Role::as_str)
}

fn role_from(s: Option<String>) -> Option<Role> {
    match s.as_deref() {
        Some("train") => Some(Role::Train),
        Some("test") => Some(Role::Test),
        _ => None,
    }
}

fn bad_data(what: &str, e: impl std::fmt::Display) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(
        0,
        rusqlite::types::Type::Text,
        format!("{what}: {e}").into(),
    )
}

const SAMPLE_SELECT: &str = "SELECT sample_id, plot_id, date, fresh_weight_g, dry_weight_g, \
     before_bag_sha256, after_bag_sha256, split, note FROM sample";

fn sample_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<StoredSample> {
    let date: String = r.get(2)?;
    Ok(StoredSample {
        sample_id: r.get(0)?,
        plot_id: r.get(1)?,
        date: NaiveDate::parse_from_str(&date, "%Y-%m-%d").map_err(|e| bad_data("date", e))?,
        fresh_weight_g: r.get(3)?,
        dry_weight_g: r.get(4)?,
        before_bag_sha256: r.get(5)?,
        after_bag_sha256: r.get(6)?,
        split: role_from(r.get(7)?),
        note: r.get(8)?,
    })
}

/// Every stored sample, by date then id.
pub fn samples(conn: &Connection) -> Result<Vec<StoredSample>> {
    let mut st = conn.prepare_cached(&format!("{SAMPLE_SELECT} ORDER BY date, sample_id"))?;
    let rows = st
        .query_map([], sample_from_row)?
        .collect::<rusqlite::Result<_>>()?;
    Ok(rows)
}

/// One stored sample.
pub fn sample(conn: &Connection, id: &str) -> Result<Option<StoredSample>> {
    let mut st = conn.prepare_cached(&format!("{SAMPLE_SELECT} WHERE sample_id = ?1"))?;
    Ok(st.query_row([id], sample_from_row).optional()?)
}

/// Rows that conflict with what is stored: an id already stored with different values, or a
/// plot the archive does not know. `plot_col`/`id_col` are the sheet's 1-based columns.
pub fn conflicts(
    conn: &Connection,
    new: &[NewSample<'_>],
    id_col: usize,
    plot_col: usize,
) -> Result<Vec<RowError>> {
    let mut errors = Vec::new();
    let mut plot_known = conn.prepare_cached("SELECT 1 FROM plot WHERE id = ?1")?;
    for n in new {
        if plot_known
            .query_row([&n.row.plot_id], |_| Ok(()))
            .optional()?
            .is_none()
        {
            errors.push(RowError {
                line: n.row.line,
                column: Some((plot_col, "plot_id".into())),
                reason: format!(
                    "unknown plot {:?}; import the plots (`haulm plots import`) first",
                    n.row.plot_id
                ),
            });
        }
        if let Some(old) = sample(conn, &n.row.sample_id)?
            && old != n.as_stored()
        {
            errors.push(RowError {
                line: n.row.line,
                column: Some((id_col, "sample_id".into())),
                reason: format!(
                    "sample {} is already archived with different values (date {}, dry {} g, \
                     fresh {} g); give the new sample another id",
                    old.sample_id, old.date, old.dry_weight_g, old.fresh_weight_g
                ),
            });
        }
    }
    Ok(errors)
}

/// Store the samples not yet stored (callers check [`conflicts`] first, in the same
/// transaction).
pub fn insert_samples(
    conn: &Connection,
    new: &[NewSample<'_>],
    source_csv: &str,
    run_id: Option<i64>,
    now_utc: &str,
) -> Result<SampleCounts> {
    let mut counts = SampleCounts::default();
    let mut ins = conn.prepare_cached(
        "INSERT INTO sample (sample_id, plot_id, date, fresh_weight_g, dry_weight_g, \
         before_bag_sha256, after_bag_sha256, split, note, source_csv, source_line, \
         imported_at_utc, run_id) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
    )?;
    for n in new {
        if let Some(old) = sample(conn, &n.row.sample_id)? {
            if old == n.as_stored() {
                counts.unchanged += 1;
                continue;
            }
            return Err(Error::Calibration(format!(
                "sample {} is already stored with different values",
                old.sample_id
            )));
        }
        let r = n.row;
        ins.execute(params![
            r.sample_id,
            r.plot_id,
            r.date.format("%Y-%m-%d").to_string(),
            r.fresh_weight_g,
            r.dry_weight_g,
            n.before_sha256,
            n.after_sha256,
            role_sql(r.split),
            r.note,
            source_csv,
            r.line as i64,
            now_utc,
            run_id,
        ])?;
        counts.added += 1;
    }
    Ok(counts)
}

/// Add `cal` as the next version (and so the current one), with its sample rows. Returns the
/// stored version.
#[allow(clippy::too_many_arguments)]
pub fn insert_version(
    conn: &Connection,
    cal: Calibration,
    excluded: Vec<Excluded>,
    search: SearchParams,
    pipeline: serde_json::Value,
    run_id: Option<i64>,
    now_utc: &str,
) -> Result<CalibrationVersion> {
    let next: i64 = conn.query_row(
        "SELECT coalesce(max(version), 0) + 1 FROM calibration_version",
        [],
        |r| r.get(0),
    )?;
    let v = CalibrationVersion {
        version: next,
        created_at: now_utc.to_string(),
        haulm_version: crate::VERSION.to_string(),
        current: true,
        calibration: cal,
        excluded,
        search,
        pipeline,
    };
    let detail = serde_json::to_string(&v)
        .map_err(|e| Error::Calibration(format!("cannot serialise the version: {e}")))?;
    let c = &v.calibration;
    let f = &c.fit;
    conn.execute(
        "INSERT INTO calibration_version (version, created_at_utc, haulm_version, exgr_th, c_th, \
         volume_method, small_clusters, slope_g_per_l, intercept_g, se_slope_g_per_l, \
         se_intercept_g, sigma_g, n_train, volume_mean_l, sxx_l2, volume_min_l, volume_max_l, \
         loocv_rmse_g, train_r2, train_rmse_g, n_test, test_r2, test_rmse_g, detail_json, run_id) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, \
         ?19, ?20, ?21, ?22, ?23, ?24, ?25)",
        params![
            v.version,
            v.created_at,
            v.haulm_version,
            c.params.exgr_th,
            c.params.c_th,
            c.params.volume_method.as_str(),
            c.params.small_clusters,
            f.slope,
            f.intercept,
            f.se_slope,
            f.se_intercept,
            f.sigma,
            f.n as i64,
            f.x_mean,
            f.sxx,
            f.x_min,
            f.x_max,
            c.loocv_rmse_g,
            c.train.r2,
            c.train.rmse_g,
            c.test.n as i64,
            c.test.r2,
            c.test.rmse_g,
            detail,
            run_id,
        ],
    )?;
    let mut ins = conn.prepare_cached(
        "INSERT INTO calibration_sample (version, sample_id, role, reason, volume_l, \
         predicted_g, low_g, high_g) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
    )?;
    for s in &c.samples {
        ins.execute(params![
            v.version,
            s.sample_id,
            s.role.as_str(),
            None::<String>,
            s.volume_l,
            s.predicted_g,
            s.low_g,
            s.high_g
        ])?;
    }
    for e in &v.excluded {
        ins.execute(params![
            v.version,
            e.sample_id,
            "excluded",
            e.reason,
            None::<f64>,
            None::<f64>,
            None::<f64>,
            None::<f64>
        ])?;
    }
    Ok(v)
}

fn version_from_json(version: i64, json: &str, newest: i64) -> Result<CalibrationVersion> {
    let mut v: CalibrationVersion = serde_json::from_str(json).map_err(|e| {
        Error::Calibration(format!("calibration version {version} is unreadable: {e}"))
    })?;
    v.current = version == newest;
    Ok(v)
}

/// Every version, oldest first; the newest has `current = true`.
pub fn versions(conn: &Connection) -> Result<Vec<CalibrationVersion>> {
    let mut st = conn
        .prepare_cached("SELECT version, detail_json FROM calibration_version ORDER BY version")?;
    let rows: Vec<(i64, String)> = st
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
        .collect::<rusqlite::Result<_>>()?;
    let newest = rows.last().map_or(0, |r| r.0);
    rows.iter()
        .map(|(v, j)| version_from_json(*v, j, newest))
        .collect()
}

/// One version by number.
pub fn version(conn: &Connection, number: i64) -> Result<Option<CalibrationVersion>> {
    let newest: i64 = conn.query_row(
        "SELECT coalesce(max(version), 0) FROM calibration_version",
        [],
        |r| r.get(0),
    )?;
    let json: Option<String> = conn
        .query_row(
            "SELECT detail_json FROM calibration_version WHERE version = ?1",
            [number],
            |r| r.get(0),
        )
        .optional()?;
    json.map(|j| version_from_json(number, &j, newest))
        .transpose()
}

/// The current (newest) version, if any calibration has been made.
pub fn current_in(conn: &Connection) -> Result<Option<CalibrationVersion>> {
    let newest: Option<i64> =
        conn.query_row("SELECT max(version) FROM calibration_version", [], |r| {
            r.get(0)
        })?;
    match newest {
        Some(n) => version(conn, n),
        None => Ok(None),
    }
}

/// The current calibration version of `archive`, if any calibration has been made — what
/// season estimates apply (with [`super::predict_plot`]) and record the number of.
pub fn current(archive: &crate::archive::Archive) -> Result<Option<CalibrationVersion>> {
    current_in(archive.conn())
}

/// The area a sample's removal left bare.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Footprint {
    /// The sample.
    pub sample_id: String,
    /// Its plot.
    pub plot_id: String,
    /// Its date: the plot's series is masked from then on.
    pub date: NaiveDate,
    /// Area of the convex ring, m².
    pub area_m2: f64,
    /// The ring in the field frame `[east_m, north_m]`, closed (`None`: no GNSS pose).
    pub ring_local: Option<Vec<[f64; 2]>>,
    /// The ring in the sample's ground frame `[x_m, y_m]`, closed.
    pub ring_ground: Vec<[f64; 2]>,
    /// The calibration version whose segmentation measured it.
    pub version: i64,
}

/// Store (or replace, for a later version) a sample's footprint.
pub fn upsert_footprint(conn: &Connection, f: &Footprint, now_utc: &str) -> Result<()> {
    let json = |v: &Vec<[f64; 2]>| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    conn.execute(
        "INSERT INTO sample_footprint (sample_id, plot_id, date, area_m2, ring_local_json, \
         ring_ground_json, version, computed_at_utc) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8) \
         ON CONFLICT (sample_id) DO UPDATE SET plot_id = excluded.plot_id, date = excluded.date, \
         area_m2 = excluded.area_m2, ring_local_json = excluded.ring_local_json, \
         ring_ground_json = excluded.ring_ground_json, version = excluded.version, \
         computed_at_utc = excluded.computed_at_utc",
        params![
            f.sample_id,
            f.plot_id,
            f.date.format("%Y-%m-%d").to_string(),
            f.area_m2,
            f.ring_local.as_ref().map(json),
            json(&f.ring_ground),
            f.version,
            now_utc
        ],
    )?;
    Ok(())
}

/// The sampled footprints, of one plot or all, by date.
pub fn footprints(conn: &Connection, plot_id: Option<&str>) -> Result<Vec<Footprint>> {
    let mut st = conn.prepare_cached(
        "SELECT sample_id, plot_id, date, area_m2, ring_local_json, ring_ground_json, version \
         FROM sample_footprint WHERE ?1 IS NULL OR plot_id = ?1 ORDER BY date, sample_id",
    )?;
    let rows = st
        .query_map([plot_id], |r| {
            let date: String = r.get(2)?;
            let local: Option<String> = r.get(4)?;
            let ground: String = r.get(5)?;
            Ok(Footprint {
                sample_id: r.get(0)?,
                plot_id: r.get(1)?,
                date: NaiveDate::parse_from_str(&date, "%Y-%m-%d")
                    .map_err(|e| bad_data("date", e))?,
                area_m2: r.get(3)?,
                ring_local: local
                    .map(|j| serde_json::from_str(&j))
                    .transpose()
                    .map_err(|e| bad_data("ring_local_json", e))?,
                ring_ground: serde_json::from_str(&ground)
                    .map_err(|e| bad_data("ring_ground_json", e))?,
                version: r.get(6)?,
            })
        })?
        .collect::<rusqlite::Result<_>>()?;
    Ok(rows)
}
