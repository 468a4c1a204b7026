//! Season estimates in the archive: the `season_estimate` table of `schema/0003_season.sql`
//! (registered in [`crate::archive::migrate::MIGRATIONS`]).
//!
//! Rows are only ever inserted. The key (frame, reference, parameter fingerprint,
//! calibration version) makes a second `haulm estimate` a no-op and a new calibration
//! version a full recompute, while the old rows stay.
//!
//! # Failure modes
//!
//! SQLite errors come back as [`crate::Error::Sqlite`]; a row whose outcome JSON cannot be
//! read back (a newer haulm wrote it) is an [`crate::Error::Other`] naming the row.

use std::collections::HashSet;

use rusqlite::{OptionalExtension, params};
use serde::Serialize;
use sha2::{Digest, Sha256};

use super::change_map::{self, DzRaster};
use super::estimate::reference_fix::WeekAlignment;
use super::estimate::{FrameEstimate, FrameOutcome, SampledArea};
use super::weekly::FrameValue;
use crate::archive::Archive;

/// What produced a batch of estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct Provenance {
    /// SHA-256 (first 16 hex digits) of haulm's version and `params_json`: a frame is
    /// estimated again when either changed (a release that changes what is measured
    /// raises the version).
    pub params_fingerprint: String,
    /// Pipeline and season parameters, JSON.
    pub params_json: String,
    /// The calibration version.
    pub calibration_version: String,
    /// `crate::VERSION`.
    pub haulm_version: String,
    /// The archive run that made the rows, if any.
    pub run_id: Option<i64>,
}

impl Provenance {
    /// Provenance for these parameters (any serialisable set: the pipeline's and the
    /// season's together) and calibration version.
    ///
    /// # Errors
    /// When the parameters do not serialise (cannot happen for plain structs).
    pub fn new(params: &impl Serialize, calibration_version: &str) -> crate::Result<Self> {
        let params_json = serde_json::to_string(params)
            .map_err(|e| crate::Error::Other(format!("parameters: {e}")))?;
        Ok(Provenance {
            params_fingerprint: fingerprint(&format!("haulm {}\n{params_json}", crate::VERSION)),
            params_json,
            calibration_version: calibration_version.to_string(),
            haulm_version: crate::VERSION.to_string(),
            run_id: None,
        })
    }
}

/// The first 16 hex digits of SHA-256.
pub fn fingerprint(text: &str) -> String {
    let digest = Sha256::digest(text.as_bytes());
    digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// One estimate to store.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRecord {
    /// The frame.
    pub frame_id: i64,
    /// The plot's reference at the time (None: it had none).
    pub reference_frame_id: Option<i64>,
    /// The plot.
    pub plot_id: String,
    /// The frame's stamp, ns.
    pub stamp_ns: i64,
    /// What became of it.
    pub outcome: FrameOutcome,
    /// The reference-fix correction it was registered with
    /// ([`crate::canopy::estimate::ReferenceFix::tag`]; `""`:
    /// the raw fixes).
    pub georef: String,
}

/// Insert a batch in one transaction; rows whose key exists are left alone. An accepted
/// row's change map goes into `season_change_map` with it. Returns the rows inserted.
///
/// # Errors
/// SQLite errors.
pub fn insert(
    archive: &Archive,
    prov: &Provenance,
    rows: &[EstimateRecord],
) -> crate::Result<usize> {
    let tx = archive.conn().unchecked_transaction()?;
    let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let mut n = 0;
    {
        let mut stmt = tx.prepare_cached(
            "INSERT OR IGNORE INTO season_estimate (frame_id, reference_frame_id, plot_id, \
             stamp_ns, params_fingerprint, params_json, calibration_version, haulm_version, \
             created_at_utc, run_id, status, reason, volume_l, observed_area_m2, net_area_m2, dm_g, \
             dm_low_g, dm_high_g, extrapolated, alignment, alignment_note, icp_fitness, \
             icp_rmse_m, icp_points, icp_converged, icp_correction_m, outcome_json, georef) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, \
             ?18, ?19, ?20, ?21, ?22, ?23, ?24, ?25, ?26, ?27, ?28)",
        )?;
        let mut map_stmt = tx.prepare_cached(
            "INSERT INTO season_change_map (estimate_id, x0_mm, y0_mm, cell_mm, nx, ny, \
             encoding, dz, transform_json) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        )?;
        for r in rows {
            let json = serde_json::to_string(&r.outcome)
                .map_err(|e| crate::Error::Other(format!("frame {}: {e}", r.frame_id)))?;
            // A rejected row leaves every measured column NULL.
            let (status, reason, est) = match &r.outcome {
                FrameOutcome::Accepted(e) => ("accepted", e.alignment.note.clone(), Some(e)),
                FrameOutcome::Rejected(why) => ("rejected", why.reason(), None),
            };
            let finite = |v: f64| v.is_finite().then_some(v);
            let num = |f: fn(&FrameEstimate) -> f64| est.map(f).and_then(finite);
            let icp = est.and_then(|e| e.alignment.icp);
            let inserted = stmt.execute(params![
                r.frame_id,
                r.reference_frame_id,
                r.plot_id,
                r.stamp_ns,
                prov.params_fingerprint,
                prov.params_json,
                prov.calibration_version,
                prov.haulm_version,
                now,
                prov.run_id,
                status,
                reason,
                num(|e| e.volume_l),
                num(|e| e.observed_area_m2),
                num(|e| e.net_area_m2),
                num(|e| e.dm_g),
                num(|e| e.dm_low_g),
                num(|e| e.dm_high_g),
                est.map(|e| e.extrapolated),
                est.map(|e| e.alignment.method.as_str()),
                est.map(|e| e.alignment.note.as_str()),
                icp.map(|q| q.fitness).and_then(finite),
                icp.map(|q| q.inlier_rmse_m).and_then(finite),
                icp.map(|q| q.points_used as i64),
                icp.map(|q| q.converged),
                num(|e| e.alignment.correction_m),
                json,
                r.georef,
            ])?;
            if inserted == 1
                && let Some(e) = est
                && let Some(m) = &e.change_map
            {
                let transform = e
                    .alignment
                    .transform
                    .map(|t| serde_json::to_string(&t))
                    .transpose()
                    .map_err(|err| crate::Error::Other(format!("frame {}: {err}", r.frame_id)))?;
                map_stmt.execute(params![
                    tx.last_insert_rowid(),
                    m.x0_mm,
                    m.y0_mm,
                    m.cell_mm,
                    m.nx as i64,
                    m.ny as i64,
                    change_map::ENCODING,
                    m.encode()?,
                    transform,
                ])?;
            }
            n += inserted;
        }
    }
    tx.commit()?;
    Ok(n)
}

/// The (frame, reference) pairs already estimated under this provenance.
///
/// # Errors
/// SQLite errors.
pub fn done(archive: &Archive, prov: &Provenance) -> crate::Result<HashSet<(i64, Option<i64>)>> {
    let mut stmt = archive.conn().prepare_cached(
        "SELECT frame_id, reference_frame_id FROM season_estimate \
         WHERE params_fingerprint = ?1 AND calibration_version = ?2",
    )?;
    let rows = stmt.query_map(
        params![prov.params_fingerprint, prov.calibration_version],
        |r| Ok((r.get::<_, i64>(0)?, r.get::<_, Option<i64>>(1)?)),
    )?;
    Ok(rows.collect::<Result<_, _>>()?)
}

/// One frame's newest row against a reference, as the reference fix reads it back.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredWeek {
    /// The frame.
    pub frame_id: i64,
    /// Its stamp, ns.
    pub stamp_ns: i64,
    /// Its alignment, when it was accepted.
    pub alignment: Option<WeekAlignment>,
    /// The reference-fix correction it was registered with (`""`: the raw fixes).
    pub georef: String,
}

/// The newest row of each frame of `plot_id` estimated against `reference_frame_id` under
/// `prov`, in frame order: what a run needs to know of the weeks already done (their
/// reference-fix residuals, and which were GNSS-placed with which correction).
///
/// # Errors
/// SQLite errors; an accepted row whose alignment this haulm cannot read, naming the row.
pub fn latest_weeks(
    archive: &Archive,
    prov: &Provenance,
    plot_id: &str,
    reference_frame_id: i64,
) -> crate::Result<Vec<StoredWeek>> {
    let mut stmt = archive.conn().prepare_cached(
        "SELECT id, frame_id, stamp_ns, status, json_extract(outcome_json, '$.alignment'), \
         georef FROM season_estimate s \
         WHERE plot_id = ?1 AND reference_frame_id = ?2 AND params_fingerprint = ?3 \
         AND calibration_version = ?4 \
         AND id = (SELECT max(id) FROM season_estimate t WHERE t.frame_id = s.frame_id \
                   AND t.reference_frame_id = ?2 AND t.params_fingerprint = ?3 \
                   AND t.calibration_version = ?4) \
         ORDER BY frame_id",
    )?;
    let rows = stmt.query_map(
        params![
            plot_id,
            reference_frame_id,
            prov.params_fingerprint,
            prov.calibration_version
        ],
        |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, Option<String>>(4)?,
                r.get::<_, String>(5)?,
            ))
        },
    )?;
    let mut out = Vec::new();
    for row in rows {
        let (id, frame_id, stamp_ns, status, alignment, georef) = row?;
        let alignment = match (status.as_str(), alignment) {
            ("accepted", Some(json)) => Some(serde_json::from_str(&json).map_err(|e| {
                crate::Error::Other(format!(
                    "season_estimate row {id}: alignment unreadable: {e}"
                ))
            })?),
            _ => None,
        };
        out.push(StoredWeek {
            frame_id,
            stamp_ns,
            alignment,
            georef,
        });
    }
    Ok(out)
}

/// The season's frame values under one provenance: for each frame its latest row (a newer
/// reference supersedes an older one), ordered by plot and stamp. Net areas are recomputed
/// by the caller's `net_area` (sampled footprints may have arrived since).
///
/// # Errors
/// SQLite errors.
pub fn frame_values(
    archive: &Archive,
    params_fingerprint: &str,
    calibration_version: &str,
) -> crate::Result<Vec<FrameValue>> {
    let mut stmt = archive.conn().prepare_cached(
        "SELECT plot_id, stamp_ns, status, dm_g, dm_low_g, dm_high_g, net_area_m2, \
         json_extract(outcome_json, '$.weak') IS NOT NULL, \
         json_extract(outcome_json, '$.canopy_cover') \
         FROM season_estimate s WHERE params_fingerprint = ?1 AND calibration_version = ?2 \
         AND id = (SELECT max(id) FROM season_estimate t WHERE t.frame_id = s.frame_id \
                   AND t.params_fingerprint = ?1 AND t.calibration_version = ?2) \
         ORDER BY plot_id, stamp_ns, frame_id",
    )?;
    let rows = stmt.query_map(params![params_fingerprint, calibration_version], |r| {
        let accepted = r.get::<_, String>(2)? == "accepted";
        let area = r.get::<_, Option<f64>>(6)?.unwrap_or(f64::NAN);
        let per_m2 = |v: Option<f64>| v.map_or(f64::NAN, |g| g / area);
        Ok(FrameValue {
            plot_id: r.get(0)?,
            stamp_ns: r.get(1)?,
            accepted,
            dm_g_m2: per_m2(r.get(3)?),
            low_g_m2: per_m2(r.get(4)?),
            high_g_m2: per_m2(r.get(5)?),
            net_area_m2: area,
            weak: accepted && r.get::<_, bool>(7)?,
            canopy_cover: r.get::<_, Option<f64>>(8)?.filter(|_| accepted),
        })
    })?;
    Ok(rows.collect::<Result<_, _>>()?)
}

/// The most recent provenance used for estimates with this calibration version, if any
/// (what `haulm season` shows by default).
///
/// # Errors
/// SQLite errors.
pub fn latest_fingerprint(
    archive: &Archive,
    calibration_version: Option<&str>,
) -> crate::Result<Option<(String, String)>> {
    let mut stmt = archive.conn().prepare_cached(
        "SELECT params_fingerprint, calibration_version FROM season_estimate \
         WHERE ?1 IS NULL OR calibration_version = ?1 ORDER BY id DESC LIMIT 1",
    )?;
    let mut rows = stmt.query(params![calibration_version])?;
    Ok(match rows.next()? {
        Some(r) => Some((r.get(0)?, r.get(1)?)),
        None => None,
    })
}

/// One stored estimate as a report needs it: its figures and QA, not the outcome JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRow {
    /// The plot.
    pub plot_id: String,
    /// The frame's stamp, ns.
    pub stamp_ns: i64,
    /// Accepted (else rejected).
    pub accepted: bool,
    /// The rejection reason, or the alignment note of an accepted row.
    pub reason: String,
    /// Plant volume in the plot, litres.
    pub volume_l: Option<f64>,
    /// ICP fitness, if it ran.
    pub icp_fitness: Option<f64>,
    /// ICP inlier RMSE, metres.
    pub icp_rmse_m: Option<f64>,
    /// The frame's valid depth fraction (from ingest).
    pub valid_depth_fraction: f64,
    /// Why an accepted estimate is weak (`None`: full quality, or rejected).
    pub weak: Option<String>,
    /// The frame.
    pub frame_id: i64,
    /// Its reference.
    pub reference_frame_id: Option<i64>,
}

/// The latest row of each frame under one provenance, by plot and stamp.
///
/// # Errors
/// SQLite errors.
pub fn estimate_rows(
    archive: &Archive,
    params_fingerprint: &str,
    calibration_version: &str,
) -> crate::Result<Vec<EstimateRow>> {
    let mut st = archive.conn().prepare_cached(
        "SELECT s.plot_id, s.stamp_ns, s.status, s.reason, s.volume_l, s.icp_fitness, \
         s.icp_rmse_m, f.valid_depth_fraction, s.frame_id, s.reference_frame_id, \
         json_extract(s.outcome_json, '$.weak') \
         FROM season_estimate s JOIN frame f ON f.id = s.frame_id \
         WHERE s.params_fingerprint = ?1 AND s.calibration_version = ?2 \
         AND s.id = (SELECT max(id) FROM season_estimate t WHERE t.frame_id = s.frame_id \
                     AND t.params_fingerprint = ?1 AND t.calibration_version = ?2) \
         ORDER BY s.plot_id, s.stamp_ns, s.frame_id",
    )?;
    let rows = st.query_map(params![params_fingerprint, calibration_version], |r| {
        Ok(EstimateRow {
            plot_id: r.get(0)?,
            stamp_ns: r.get(1)?,
            accepted: r.get::<_, String>(2)? == "accepted",
            reason: r.get(3)?,
            volume_l: r.get(4)?,
            icp_fitness: r.get(5)?,
            icp_rmse_m: r.get(6)?,
            valid_depth_fraction: r.get(7)?,
            frame_id: r.get(8)?,
            reference_frame_id: r.get(9)?,
            weak: r.get(10)?,
        })
    })?;
    Ok(rows.collect::<Result<_, _>>()?)
}

/// A plot's latest accepted estimate and the change map stored with it.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredChangeMap {
    /// The plot.
    pub plot_id: String,
    /// The estimate's frame.
    pub frame_id: i64,
    /// Its stamp, ns.
    pub stamp_ns: i64,
    /// The raster (`None`: the row was written before change maps were stored, or its
    /// polygon could not be gridded).
    pub raster: Option<DzRaster>,
    /// reference_from_scan the change was measured at, row-major homogeneous.
    pub transform: Option<[[f64; 4]; 4]>,
}

/// Per plot (by id), its latest accepted frame under one provenance with its change map.
///
/// # Errors
/// SQLite errors; a stored raster that does not decode is an error naming its row.
pub fn latest_change_maps(
    archive: &Archive,
    params_fingerprint: &str,
    calibration_version: &str,
) -> crate::Result<Vec<StoredChangeMap>> {
    // The latest accepted row of the latest frame per plot, by stamp then frame id (the
    // order the series uses), among each frame's latest rows.
    let mut st = archive.conn().prepare_cached(
        "SELECT s.plot_id, s.frame_id, s.stamp_ns, s.id FROM season_estimate s \
         WHERE s.params_fingerprint = ?1 AND s.calibration_version = ?2 \
         AND s.status = 'accepted' AND s.reference_frame_id IS NOT NULL \
         AND s.id = (SELECT max(id) FROM season_estimate t WHERE t.frame_id = s.frame_id \
                     AND t.params_fingerprint = ?1 AND t.calibration_version = ?2) \
         ORDER BY s.plot_id, s.stamp_ns, s.frame_id",
    )?;
    let rows = st
        .query_map(params![params_fingerprint, calibration_version], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
            ))
        })?
        .collect::<Result<Vec<_>, _>>()?;
    let mut latest: std::collections::BTreeMap<String, (i64, i64, i64)> = Default::default();
    for (plot, frame, stamp, id) in rows {
        latest.insert(plot, (frame, stamp, id));
    }
    let mut map_st = archive.conn().prepare_cached(
        "SELECT x0_mm, y0_mm, cell_mm, nx, ny, encoding, dz, transform_json \
         FROM season_change_map WHERE estimate_id = ?1",
    )?;
    let mut out = Vec::with_capacity(latest.len());
    for (plot_id, (frame_id, stamp_ns, id)) in latest {
        let row = map_st
            .query_row([id], |r| {
                Ok((
                    [r.get::<_, i64>(0)?, r.get(1)?, r.get(2)?],
                    r.get::<_, i64>(3)?,
                    r.get::<_, i64>(4)?,
                    r.get::<_, String>(5)?,
                    r.get::<_, Vec<u8>>(6)?,
                    r.get::<_, Option<String>>(7)?,
                ))
            })
            .optional()?;
        let (raster, transform) = match row {
            None => (None, None),
            Some((geom, nx, ny, encoding, blob, transform)) => {
                let bad = |why: String| crate::Error::Archive {
                    path: archive.db_path(),
                    reason: format!("season_change_map row {id}: {why}"),
                };
                let dim = |v: i64| usize::try_from(v).map_err(|_| bad(format!("size {v}")));
                let raster = DzRaster::decode(geom, dim(nx)?, dim(ny)?, &encoding, &blob)
                    .map_err(|e| bad(e.to_string()))?;
                let transform = transform
                    .map(|t| serde_json::from_str(&t))
                    .transpose()
                    .map_err(|e| bad(format!("transform: {e}")))?;
                (Some(raster), transform)
            }
        };
        out.push(StoredChangeMap {
            plot_id,
            frame_id,
            stamp_ns,
            raster,
            transform,
        });
    }
    Ok(out)
}

/// How the latest estimate of one frame ended, under one provenance.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FrameStatus {
    /// The frame's row id.
    pub frame_id: i64,
    /// Whether it entered the season (else a quality gate rejected it).
    pub accepted: bool,
    /// The row's words: why it was rejected, or an accepted frame's alignment note
    /// (mostly empty).
    pub reason: String,
}

/// The status of every frame estimated under one provenance (its latest row, as in
/// [`estimate_rows`]), by frame id. Frames never estimated (references, sample drives,
/// frames over no plot) are absent.
///
/// # Errors
/// SQLite errors.
pub fn frame_statuses(
    archive: &Archive,
    params_fingerprint: &str,
    calibration_version: &str,
) -> crate::Result<Vec<FrameStatus>> {
    let mut stmt = archive.conn().prepare_cached(
        "SELECT frame_id, status, reason FROM season_estimate s \
         WHERE params_fingerprint = ?1 AND calibration_version = ?2 \
         AND id = (SELECT max(id) FROM season_estimate t WHERE t.frame_id = s.frame_id \
                   AND t.params_fingerprint = ?1 AND t.calibration_version = ?2) \
         ORDER BY frame_id",
    )?;
    let rows = stmt.query_map(params![params_fingerprint, calibration_version], |r| {
        Ok(FrameStatus {
            frame_id: r.get(0)?,
            accepted: r.get::<_, String>(1)? == "accepted",
            reason: r.get(2)?,
        })
    })?;
    Ok(rows.collect::<Result<_, _>>()?)
}

/// Net-area bookkeeping shared with `estimate`: re-exported for callers of the store.
pub fn net_area_m2(polygon_en: &[[f64; 2]], sampled: &[SampledArea], stamp_ns: i64) -> f64 {
    super::estimate::net_area_m2(polygon_en, sampled, stamp_ns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::season::estimate::{
        AlignMethod, AlignmentQa, FrameEstimate, HeadingSource, IcpQa, Rejection,
    };

    /// An archive with one plot `P1` and frames 1–9 behind the estimates (the bundled
    /// SQLite enforces foreign keys).
    fn db() -> (tempfile::TempDir, Archive) {
        let dir = tempfile::tempdir().unwrap();
        let a = Archive::open(dir.path()).unwrap();
        let c = a.conn();
        let sha = "a".repeat(64);
        c.execute_batch(&format!(
            "INSERT INTO plot VALUES ('P1', 'P1', 'plot', '{{}}', '[]', 6.0, 0, 0, 'now');
             INSERT INTO bag VALUES ('{sha}', 1, 'b', 'b', 'weekly', '{{}}', 9, 1, 9, 'now', NULL);"
        ))
        .unwrap();
        for i in 1..=9 {
            c.execute(
                "INSERT INTO frame (id, bag_sha256, frame_index, stamp_ns, heading_quality, \
                 plot_id, valid_depth_fraction) VALUES (?1, ?2, ?1, ?1, 'good', 'P1', 0.9)",
                rusqlite::params![i, sha],
            )
            .unwrap();
        }
        (dir, a)
    }

    fn accepted(dm_g: f64) -> FrameOutcome {
        FrameOutcome::Accepted(FrameEstimate {
            volume_l: 2.0,
            linked_area_m2: 2.0,
            plot_volume_l: 6.0,
            observed_area_m2: 3.0,
            canopy_cover: Some(0.8),
            net_area_m2: 6.0,
            dm_g,
            dm_low_g: dm_g - 60.0,
            dm_high_g: dm_g + 60.0,
            extrapolated: false,
            weak: None,
            alignment: AlignmentQa {
                method: AlignMethod::Icp,
                note: String::new(),
                icp: Some(IcpQa {
                    fitness: 0.9,
                    inlier_rmse_m: 0.004,
                    points_used: 1200,
                    converged: true,
                }),
                correction_m: 0.03,
                soil_offset_m: 0.001,
                soil_columns: 40_000,
                observability: None,
                transform: None,
                heading_from: HeadingSource::Unset,
                grounds: None,
                gnss_residual: None,
                reference_fix: None,
                texture: None,
            },
            change_map: None,
        })
    }

    fn rec(
        frame_id: i64,
        reference: Option<i64>,
        stamp_ns: i64,
        outcome: FrameOutcome,
    ) -> EstimateRecord {
        EstimateRecord {
            frame_id,
            reference_frame_id: reference,
            plot_id: "P1".into(),
            stamp_ns,
            outcome,
            georef: String::new(),
        }
    }

    #[test]
    fn stored_weeks_read_back_with_nan_figures_and_the_newest_correction_wins() {
        use crate::canopy::estimate::ReferenceFix;
        let (_d, c) = db();
        let p = Provenance::new(&"x", "cal-1").unwrap();
        // A GNSS-alone week: its correction and fitness are NaN, stored as JSON null.
        let mut gnss = accepted(500.0);
        if let FrameOutcome::Accepted(e) = &mut gnss {
            e.alignment.method = AlignMethod::Gnss;
            e.alignment.correction_m = f64::NAN;
            e.alignment.soil_offset_m = f64::NAN;
            e.alignment.icp = None;
        }
        let fix = ReferenceFix {
            offset_m: [0.01, -0.04],
            sigma_m: 0.007,
            drives: 3,
        };
        let mut refixed = gnss.clone();
        if let FrameOutcome::Accepted(e) = &mut refixed {
            e.alignment.reference_fix = Some(fix);
        }
        let mut again = rec(2, Some(1), 20, refixed);
        again.georef = ReferenceFix::tag(Some(&fix));
        let rows = [
            rec(2, Some(1), 20, gnss),
            rec(3, Some(1), 30, accepted(400.0)),
            again,
        ];
        assert_eq!(
            insert(&c, &p, &rows).unwrap(),
            3,
            "the corrected row is a new row"
        );
        let weeks = latest_weeks(&c, &p, "P1", 1).unwrap();
        assert_eq!(weeks.len(), 2);
        let a = weeks[0].alignment.as_ref().unwrap();
        assert!(a.placed_by_gnss(), "{a:?}");
        assert_eq!(weeks[0].georef, ReferenceFix::tag(Some(&fix)));
        assert_eq!(weeks[1].georef, "");
        assert!(!weeks[1].alignment.as_ref().unwrap().placed_by_gnss());
    }

    #[test]
    fn frame_statuses_take_the_latest_row_per_frame_with_its_reason() {
        let (_d, c) = db();
        let p = Provenance::new(&"x", "cal-1").unwrap();
        let rejected = || FrameOutcome::Rejected(Rejection::NoReference);
        insert(
            &c,
            &p,
            &[rec(1, None, 100, rejected()), rec(2, None, 200, rejected())],
        )
        .unwrap();
        insert(&c, &p, &[rec(1, Some(5), 100, accepted(600.0))]).unwrap();
        let other = Provenance::new(&"y", "cal-1").unwrap();
        insert(&c, &other, &[rec(3, None, 300, rejected())]).unwrap();
        let v = frame_statuses(&c, &p.params_fingerprint, "cal-1").unwrap();
        assert_eq!(v.len(), 2, "{v:?}");
        assert_eq!((v[0].frame_id, v[0].accepted), (1, true));
        assert_eq!((v[1].frame_id, v[1].accepted), (2, false));
        assert!(v[1].reason.contains("no bare-soil reference"), "{v:?}");
    }

    #[test]
    fn insert_is_idempotent_and_calibration_versions_coexist() {
        let (_d, c) = db();
        let p1 = Provenance::new(&("params", 1), "cal-1").unwrap();
        let rows = vec![
            rec(1, Some(9), 100, accepted(600.0)),
            rec(2, None, 200, FrameOutcome::Rejected(Rejection::NoReference)),
        ];
        assert_eq!(insert(&c, &p1, &rows).unwrap(), 2);
        assert_eq!(
            insert(&c, &p1, &rows).unwrap(),
            0,
            "second run does nothing"
        );
        let done = done(&c, &p1).unwrap();
        assert!(done.contains(&(1, Some(9))) && done.contains(&(2, None)));
        let p2 = Provenance::new(&("params", 1), "cal-2").unwrap();
        assert_eq!(p1.params_fingerprint, p2.params_fingerprint);
        assert!(super::done(&c, &p2).unwrap().is_empty());
        assert_eq!(insert(&c, &p2, &rows[..1]).unwrap(), 1);
        let total: i64 = c
            .conn()
            .query_row("SELECT count(*) FROM season_estimate", [], |r| r.get(0))
            .unwrap();
        assert_eq!(total, 3, "old estimates stay");
        let reason: String = c
            .conn()
            .query_row(
                "SELECT reason FROM season_estimate WHERE frame_id = 2",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert!(reason.contains("no bare-soil reference"), "{reason}");
    }

    #[test]
    fn frame_values_take_the_latest_row_per_frame() {
        let (_d, c) = db();
        let p = Provenance::new(&"x", "cal-1").unwrap();
        insert(
            &c,
            &p,
            &[rec(
                1,
                None,
                100,
                FrameOutcome::Rejected(Rejection::NoReference),
            )],
        )
        .unwrap();
        insert(&c, &p, &[rec(1, Some(5), 100, accepted(600.0))]).unwrap();
        let v = frame_values(&c, &p.params_fingerprint, "cal-1").unwrap();
        assert_eq!(v.len(), 1);
        assert!(v[0].accepted);
        assert!((v[0].dm_g_m2 - 100.0).abs() < 1e-12);
        assert!((v[0].low_g_m2 - 90.0).abs() < 1e-12);
        assert_eq!(
            latest_fingerprint(&c, None).unwrap(),
            Some((p.params_fingerprint.clone(), "cal-1".into()))
        );
        assert_eq!(latest_fingerprint(&c, Some("cal-9")).unwrap(), None);
    }

    #[test]
    fn change_maps_are_stored_with_their_estimate() {
        let (_d, a) = db();
        let p = Provenance::new(&"x", "cal-1").unwrap();
        let raster = DzRaster::from_columns(
            &[[0.0, 0.0], [0.025, 0.011]],
            &[0.1, -0.004],
            0.01,
            [0.0, 0.03, 0.0, 0.02],
        )
        .unwrap();
        let with_map = |dm: f64| match accepted(dm) {
            FrameOutcome::Accepted(mut e) => {
                e.change_map = Some(raster.clone());
                e.alignment.transform = Some([
                    [1.0, 0.0, 0.0, 0.5],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                    [0.0, 0.0, 0.0, 1.0],
                ]);
                FrameOutcome::Accepted(e)
            }
            o => o,
        };
        // Frame 1 has a map; frame 2 (later) was written without one; frame 3 (latest) is
        // rejected and so is not the plot's latest accepted frame.
        let rows = [
            rec(1, Some(9), 100, with_map(600.0)),
            rec(2, Some(9), 200, accepted(600.0)),
            rec(
                3,
                Some(9),
                300,
                FrameOutcome::Rejected(Rejection::NoReference),
            ),
        ];
        insert(&a, &p, &rows).unwrap();
        let maps = latest_change_maps(&a, &p.params_fingerprint, "cal-1").unwrap();
        assert_eq!(maps.len(), 1);
        assert_eq!((maps[0].frame_id, maps[0].raster.as_ref()), (2, None));
        // A later run under the same provenance does not duplicate a map.
        assert_eq!(insert(&a, &p, &rows[..1]).unwrap(), 0);
        let p2 = Provenance::new(&"x", "cal-2").unwrap();
        insert(&a, &p2, &rows[..1]).unwrap();
        let maps = latest_change_maps(&a, &p2.params_fingerprint, "cal-2").unwrap();
        assert_eq!(maps[0].raster.as_ref(), Some(&raster));
        assert_eq!(maps[0].transform.map(|t| t[0][3]), Some(0.5));
        assert_eq!(maps[0].stamp_ns, 100);
    }

    #[test]
    fn fingerprint_is_stable_and_short() {
        assert_eq!(fingerprint("abc"), "ba7816bf8f01cfea");
        assert_ne!(fingerprint("abc"), fingerprint("abd"));
    }
}
