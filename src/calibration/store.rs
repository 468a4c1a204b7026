//! Samples, calibration versions and sample footprints in the archive (`schema/0002`).
//!
//! The public functions take the [`Archive`]; each write is one transaction: a sample sheet
//! is inserted whole or not at all, and a version, its sample rows and the footprints it
//! measured are one transaction too. The `*_in` helpers take the connection (or a
//! transaction, which derefs to one) and stay private.
//!
//! The newest version is the current one: a refit adds a version and so becomes current,
//! older versions stay, and estimates keep pointing at the version they used.

use chrono::NaiveDate;
use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use super::model::{Calibration, Role};
use super::ols::LinearFit;
use super::samples::{RowError, SampleRow};
use super::search::SearchParams;
use super::{CalibrationVersion, Excluded};
use crate::archive::Archive;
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
    /// Plants cut (1 when the sheet gave no count).
    pub plants: u32,
    /// Whether the sheet gave `plants` (otherwise calibrate infers it from the footprint).
    pub plants_in_sheet: bool,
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
    /// Whether the sheet has a `plants` column.
    pub plants_in_sheet: bool,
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
            plants: self.row.plants,
            plants_in_sheet: self.plants_in_sheet,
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
     before_bag_sha256, after_bag_sha256, split, note, plants, plants_in_sheet FROM sample";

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
        plants: r.get(9)?,
        plants_in_sheet: r.get(10)?,
    })
}

/// Every stored sample, by date then id.
fn samples_in(conn: &Connection) -> Result<Vec<StoredSample>> {
    let mut st = conn.prepare_cached(&format!("{SAMPLE_SELECT} ORDER BY date, sample_id"))?;
    let rows = st
        .query_map([], sample_from_row)?
        .collect::<rusqlite::Result<_>>()?;
    Ok(rows)
}

/// One stored sample.
fn sample_in(conn: &Connection, id: &str) -> Result<Option<StoredSample>> {
    let mut st = conn.prepare_cached(&format!("{SAMPLE_SELECT} WHERE sample_id = ?1"))?;
    Ok(st.query_row([id], sample_from_row).optional()?)
}

/// Rows that conflict with what is stored: an id already stored with different values, or a
/// plot the archive does not know. `plot_col`/`id_col` are the sheet's 1-based columns.
fn conflicts_in(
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
        if let Some(old) = sample_in(conn, &n.row.sample_id)?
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
fn insert_samples_in(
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
         imported_at_utc, run_id, plants, plants_in_sheet) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, \
         ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
    )?;
    for n in new {
        if let Some(old) = sample_in(conn, &n.row.sample_id)? {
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
            r.plants,
            n.plants_in_sheet,
        ])?;
        counts.added += 1;
    }
    Ok(counts)
}

/// Add `cal` as the next version (and so the current one), with its sample rows. Returns the
/// stored version.
#[allow(clippy::too_many_arguments)]
fn insert_version_in(
    conn: &Connection,
    cal: Calibration,
    excluded: Vec<Excluded>,
    search: SearchParams,
    pipeline: serde_json::Value,
    stand: Option<super::stand::StandCalibration>,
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
        stand,
    };
    let detail = serde_json::to_string(&v)
        .map_err(|e| Error::Calibration(format!("cannot serialise the version: {e}")))?;
    let c = &v.calibration;
    let f = &c.fit;
    conn.execute(
        "INSERT INTO calibration_version (version, created_at_utc, haulm_version, exgr_th, c_th, \
         volume_method, small_clusters, slope_g_per_l, intercept_g, se_slope_g_per_l, \
         se_intercept_g, sigma_g, n_train, volume_mean_l, sxx_l2, volume_min_l, volume_max_l, \
         loocv_rmse_g, train_r2, train_rmse_g, n_test, test_r2, test_rmse_g, detail_json, run_id, \
         through_origin) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, \
         ?19, ?20, ?21, ?22, ?23, ?24, ?25, ?26)",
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
            f.through_origin,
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

/// The columns that hold the line exactly (JSON text round-trips a float only to the last
/// unit or so; SQLite REAL is the f64 itself, and predictions must be bit-for-bit the same).
const FIT_COLUMNS: &str = "version, detail_json, slope_g_per_l, intercept_g, se_slope_g_per_l, \
     se_intercept_g, sigma_g, n_train, volume_mean_l, sxx_l2, volume_min_l, volume_max_l, \
     through_origin FROM calibration_version";

fn version_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<(i64, String, LinearFit)> {
    let n: i64 = r.get(7)?;
    Ok((
        r.get(0)?,
        r.get(1)?,
        LinearFit {
            n: usize::try_from(n).map_err(|e| bad_data("n_train", e))?,
            slope: r.get(2)?,
            intercept: r.get(3)?,
            se_slope: r.get(4)?,
            se_intercept: r.get(5)?,
            sigma: r.get(6)?,
            x_mean: r.get(8)?,
            sxx: r.get(9)?,
            x_min: r.get(10)?,
            x_max: r.get(11)?,
            through_origin: r.get(12)?,
        },
    ))
}

fn assemble(
    (version, json, fit): (i64, String, LinearFit),
    newest: i64,
) -> Result<CalibrationVersion> {
    let mut v: CalibrationVersion = serde_json::from_str(&json).map_err(|e| {
        Error::Calibration(format!("calibration version {version} is unreadable: {e}"))
    })?;
    v.calibration.fit = fit;
    v.current = version == newest;
    Ok(v)
}

fn newest(conn: &Connection) -> Result<Option<i64>> {
    Ok(
        conn.query_row("SELECT max(version) FROM calibration_version", [], |r| {
            r.get(0)
        })?,
    )
}

/// Every version, oldest first; the newest has `current = true`.
fn versions_in(conn: &Connection) -> Result<Vec<CalibrationVersion>> {
    let mut st = conn.prepare_cached(&format!("SELECT {FIT_COLUMNS} ORDER BY version"))?;
    let rows: Vec<(i64, String, LinearFit)> = st
        .query_map([], version_from_row)?
        .collect::<rusqlite::Result<_>>()?;
    let newest = rows.last().map_or(0, |r| r.0);
    rows.into_iter().map(|r| assemble(r, newest)).collect()
}

/// One version by number.
fn version_in(conn: &Connection, number: i64) -> Result<Option<CalibrationVersion>> {
    let newest = newest(conn)?.unwrap_or(0);
    let mut st = conn.prepare_cached(&format!("SELECT {FIT_COLUMNS} WHERE version = ?1"))?;
    let row = st.query_row([number], version_from_row).optional()?;
    row.map(|r| assemble(r, newest)).transpose()
}

/// The current (newest) version, if any calibration has been made.
fn current_in(conn: &Connection) -> Result<Option<CalibrationVersion>> {
    match newest(conn)? {
        Some(n) => version_in(conn, n),
        None => Ok(None),
    }
}

/// The current calibration version of `archive`, if any calibration has been made — what
/// season estimates apply (with [`super::predict_plot`]) and record the number of.
pub fn current(archive: &Archive) -> Result<Option<CalibrationVersion>> {
    current_in(archive.conn())
}

/// Plants each sample cut, as the current calibration sized its cell: the count it inferred
/// from the footprint when the sheet gave none, else the sheet's. The season masks the same
/// cells from the plots' series.
fn plants_cut_in(conn: &Connection) -> Result<std::collections::BTreeMap<String, u32>> {
    let mut out: std::collections::BTreeMap<String, u32> = samples_in(conn)?
        .into_iter()
        .map(|s| (s.sample_id, s.plants))
        .collect();
    if let Some(stand) = current_in(conn)?.and_then(|v| v.stand) {
        for s in stand
            .samples
            .iter()
            .filter(|s| s.plants_inferred && s.plants > 0)
        {
            out.insert(s.sample_id.clone(), s.plants);
        }
    }
    Ok(out)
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
fn upsert_footprint_in(conn: &Connection, f: &Footprint, now_utc: &str) -> Result<()> {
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
fn footprints_in(conn: &Connection, plot_id: Option<&str>) -> Result<Vec<Footprint>> {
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

/// Every stored sample, by date then id.
///
/// # Errors
/// SQLite errors; a row that does not parse.
pub fn samples(archive: &Archive) -> Result<Vec<StoredSample>> {
    samples_in(archive.conn())
}

/// Rows of a sheet that conflict with what is stored: an id already stored with different
/// values, or a plot the archive does not know. `id_col`/`plot_col` are the sheet's 1-based
/// columns.
///
/// # Errors
/// SQLite errors.
pub fn conflicts(
    archive: &Archive,
    new: &[NewSample<'_>],
    id_col: usize,
    plot_col: usize,
) -> Result<Vec<RowError>> {
    conflicts_in(archive.conn(), new, id_col, plot_col)
}

/// Store the samples not yet stored, in one transaction (callers check [`conflicts`]
/// first).
///
/// # Errors
/// SQLite errors; a sample stored meanwhile with different values (nothing is stored).
pub fn import_samples(
    archive: &mut Archive,
    new: &[NewSample<'_>],
    source_csv: &str,
    run_id: Option<i64>,
    now_utc: &str,
) -> Result<SampleCounts> {
    let tx = archive.conn_mut().transaction()?;
    let counts = insert_samples_in(&tx, new, source_csv, run_id, now_utc)?;
    tx.commit()?;
    Ok(counts)
}

/// A fitted calibration to store as the next version, with what it was made from.
pub struct NewVersion {
    /// The fit.
    pub calibration: Calibration,
    /// Samples left out, with the reason.
    pub excluded: Vec<Excluded>,
    /// The hyper-parameter grid searched.
    pub search: SearchParams,
    /// The pipeline parameters, JSON.
    pub pipeline: serde_json::Value,
    /// The stand calibration, if made.
    pub stand: Option<super::stand::StandCalibration>,
    /// The archive run.
    pub run_id: Option<i64>,
}

/// Add `new` as the next (and so current) version with its sample rows, and store the
/// footprints it measured (their `version` set to the new number), in one transaction.
///
/// # Errors
/// SQLite errors (nothing is stored).
pub fn save_version(
    archive: &mut Archive,
    new: NewVersion,
    footprints: Vec<Footprint>,
    now_utc: &str,
) -> Result<CalibrationVersion> {
    let tx = archive.conn_mut().transaction()?;
    let v = insert_version_in(
        &tx,
        new.calibration,
        new.excluded,
        new.search,
        new.pipeline,
        new.stand,
        new.run_id,
        now_utc,
    )?;
    for mut f in footprints {
        f.version = v.version;
        upsert_footprint_in(&tx, &f, now_utc)?;
    }
    tx.commit()?;
    Ok(v)
}

/// Every version, oldest first; the newest has `current = true`.
///
/// # Errors
/// SQLite errors; an unreadable version.
pub fn versions(archive: &Archive) -> Result<Vec<CalibrationVersion>> {
    versions_in(archive.conn())
}

/// Plants each sample cut, as the current calibration sized its cell (see
/// `plants_cut_in`).
///
/// # Errors
/// SQLite errors.
pub fn plants_cut(archive: &Archive) -> Result<std::collections::BTreeMap<String, u32>> {
    plants_cut_in(archive.conn())
}

/// The sampled footprints, of one plot or all, by date.
///
/// # Errors
/// SQLite errors; a ring that does not parse.
pub fn footprints(archive: &Archive, plot_id: Option<&str>) -> Result<Vec<Footprint>> {
    footprints_in(archive.conn(), plot_id)
}

/// A sample a version left out, as stored with it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcludedSample {
    /// The sample.
    pub sample_id: String,
    /// Why, if recorded.
    pub reason: Option<String>,
    /// Its measured volume, litres, if it got that far.
    pub volume_l: Option<f64>,
    /// The fit's prediction for it, g.
    pub predicted_g: Option<f64>,
}

/// The samples version `version` excluded, by id.
///
/// # Errors
/// SQLite errors.
pub fn excluded_samples(archive: &Archive, version: i64) -> Result<Vec<ExcludedSample>> {
    let mut st = archive.conn().prepare_cached(
        "SELECT sample_id, reason, volume_l, predicted_g FROM calibration_sample \
         WHERE version = ?1 AND role = 'excluded' ORDER BY sample_id",
    )?;
    let rows = st
        .query_map([version], |r| {
            Ok(ExcludedSample {
                sample_id: r.get(0)?,
                reason: r.get(1)?,
                volume_l: r.get(2)?,
                predicted_g: r.get(3)?,
            })
        })?
        .collect::<rusqlite::Result<_>>()?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::model::{Observation, calibrate};
    use crate::calibration::search::{SampleVolumes, Selection, measure};
    use std::path::{Path, PathBuf};

    fn db() -> Connection {
        let mut c = Connection::open_in_memory().unwrap();
        c.pragma_update(None, "foreign_keys", "ON").unwrap();
        crate::archive::migrate::migrate(&mut c, Path::new(":memory:")).unwrap();
        c.execute_batch(
            "INSERT INTO plot VALUES ('P1', 'one', 'plot', '{}', '[]', 10.0, 0, 0, 'now');
             INSERT INTO bag (sha256, size_bytes, original_name, original_path, kind, \
                topics_json, frame_count, ingested_at_utc) VALUES \
                ('aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa', 1, 'b', 'b', \
                 'sample', '{}', 1, 'now'), \
                ('bbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbb', 1, 'a', 'a', \
                 'sample', '{}', 1, 'now');",
        )
        .unwrap();
        c
    }

    fn row(id: &str, plot: &str, dry: f64, line: usize) -> SampleRow {
        SampleRow {
            line,
            sample_id: id.into(),
            plot_id: plot.into(),
            date: NaiveDate::from_ymd_opt(2021, 8, 11).unwrap(),
            fresh_weight_g: 500.0,
            dry_weight_g: dry,
            before_scan: PathBuf::from("b.mcap"),
            after_scan: PathBuf::from("a.mcap"),
            split: None,
            plants: 1,
            note: Some("x".into()),
        }
    }

    fn new(r: &SampleRow) -> NewSample<'_> {
        NewSample {
            row: r,
            before_sha256: "a".repeat(64),
            after_sha256: "b".repeat(64),
            plants_in_sheet: true,
        }
    }

    #[test]
    fn samples_insert_once_and_conflicts_are_named() {
        let c = db();
        let rows = [row("S1", "P1", 50.0, 2), row("S2", "P1", 60.0, 3)];
        let new_rows: Vec<_> = rows.iter().map(new).collect();
        assert!(conflicts_in(&c, &new_rows, 1, 2).unwrap().is_empty());
        let n = insert_samples_in(&c, &new_rows, "s.csv", None, "now").unwrap();
        assert_eq!((n.added, n.unchanged), (2, 0));
        let again = insert_samples_in(&c, &new_rows, "s.csv", None, "now").unwrap();
        assert_eq!((again.added, again.unchanged), (0, 2));
        assert_eq!(samples_in(&c).unwrap().len(), 2);
        assert_eq!(sample_in(&c, "S2").unwrap().unwrap().dry_weight_g, 60.0);

        let changed = row("S1", "P1", 51.0, 7);
        let unknown = row("S9", "P404", 5.0, 8);
        let e = conflicts_in(&c, &[new(&changed), new(&unknown)], 1, 2).unwrap();
        let shown: Vec<String> = e.iter().map(|e| e.to_string()).collect();
        assert_eq!(shown.len(), 2, "{shown:?}");
        assert!(shown[0].starts_with("line 7, column 1 (sample_id): sample S1 is already"));
        assert!(shown[1].starts_with("line 8, column 2 (plot_id): unknown plot \"P404\""));
        assert!(insert_samples_in(&c, &[new(&changed)], "s.csv", None, "now").is_err());
    }

    fn a_calibration(c: &Connection, offset: f64) -> Calibration {
        let rows: Vec<SampleRow> = (0..5)
            .map(|i| {
                row(
                    &format!("S{i}"),
                    "P1",
                    10.0 + 20.0 * i as f64 + offset,
                    i + 2,
                )
            })
            .collect();
        let new_rows: Vec<_> = rows.iter().map(new).collect();
        insert_samples_in(c, &new_rows, "s.csv", None, "now").unwrap();
        let obs: Vec<Observation> = rows
            .iter()
            .map(|r| Observation {
                sample_id: r.sample_id.clone(),
                date: r.date,
                dry_g: r.dry_weight_g,
                role: if r.line < 6 { Role::Train } else { Role::Test },
            })
            .collect();
        let p = SearchParams {
            exgr_th: vec![0.1],
            c_th: vec![100.0],
            ..SearchParams::default()
        };
        let table = measure(&p, 5, |i, _, s: &[Selection]| {
            let v = 0.2 + 0.35 * i as f64 + 0.01 * (i % 2) as f64;
            vec![
                SampleVolumes {
                    sum_of_columns_l: v,
                    convex_hull_l: 2.0 * v
                };
                s.len()
            ]
        })
        .unwrap();
        calibrate(&obs, &table, &[0.3, 0.6, 1.0, 1.2, 1.6], &p).unwrap()
    }

    #[test]
    fn versions_are_added_never_overwritten_and_the_newest_is_current() {
        let c = db();
        assert!(current_in(&c).unwrap().is_none());
        let cal = a_calibration(&c, 0.0);
        let excluded = vec![Excluded {
            sample_id: "S4".into(),
            reason: "lab spilled it".into(),
        }];
        let v1 = insert_version_in(
            &c,
            cal.clone(),
            vec![],
            SearchParams::default(),
            serde_json::json!({"k": 1}),
            None,
            None,
            "t1",
        )
        .unwrap();
        assert_eq!(v1.version, 1);
        let mut cal2 = cal.clone();
        cal2.samples.retain(|s| s.sample_id != "S4");
        // a line through the origin keeps that it is one
        cal2.fit.through_origin = true;
        let v2 = insert_version_in(
            &c,
            cal2,
            excluded.clone(),
            SearchParams::default(),
            serde_json::json!({"k": 2}),
            None,
            None,
            "t2",
        )
        .unwrap();
        assert_eq!(v2.version, 2);
        let all = versions_in(&c).unwrap();
        assert_eq!(all.len(), 2);
        assert!(!all[0].current && all[1].current);
        // Round trip: the line is stored to the bit; the rest through JSON to ~1 ulp.
        assert_eq!(all[0].calibration.fit, cal.fit);
        assert!(!all[0].calibration.fit.through_origin && all[1].calibration.fit.through_origin);
        assert_eq!(all[0].calibration.params, cal.params);
        assert_eq!(all[0].calibration.candidates.len(), cal.candidates.len());
        let (a, b) = (&all[0].calibration.samples[4], &cal.samples[4]);
        assert!((a.volume_l - b.volume_l).abs() < 1e-12 && a.sample_id == b.sample_id);
        assert_eq!(all[1].excluded, excluded);
        let cur = current_in(&c).unwrap().unwrap();
        assert_eq!(cur.version, 2);
        assert_eq!(version_in(&c, 1).unwrap().unwrap().pipeline["k"], 1);
        assert!(version_in(&c, 3).unwrap().is_none());
        let (role, reason): (String, String) = c
            .query_row(
                "SELECT role, reason FROM calibration_sample WHERE version = 2 AND sample_id = 'S4'",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .unwrap();
        assert_eq!(
            (role.as_str(), reason.as_str()),
            ("excluded", "lab spilled it")
        );
        let slope: f64 = c
            .query_row(
                "SELECT slope_g_per_l FROM calibration_version WHERE version = 1",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(slope, cal.fit.slope);
    }

    #[test]
    fn footprints_are_replaced_by_later_versions() {
        let c = db();
        let cal = a_calibration(&c, 0.0);
        for t in ["t1", "t2"] {
            insert_version_in(
                &c,
                cal.clone(),
                vec![],
                SearchParams::default(),
                serde_json::Value::Null,
                None,
                None,
                t,
            )
            .unwrap();
        }
        let mut f = Footprint {
            sample_id: "S1".into(),
            plot_id: "P1".into(),
            date: NaiveDate::from_ymd_opt(2021, 8, 11).unwrap(),
            area_m2: 0.12,
            ring_local: None,
            ring_ground: vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]],
            version: 1,
        };
        upsert_footprint_in(&c, &f, "now").unwrap();
        f.version = 2;
        f.area_m2 = 0.2;
        f.ring_local = Some(vec![[5.0, 5.0], [6.0, 5.0], [5.0, 6.0], [5.0, 5.0]]);
        upsert_footprint_in(&c, &f, "now").unwrap();
        let got = footprints_in(&c, Some("P1")).unwrap();
        assert_eq!(got, vec![f]);
        assert!(footprints_in(&c, Some("P2")).unwrap().is_empty());
        assert_eq!(footprints_in(&c, None).unwrap().len(), 1);
    }
}
