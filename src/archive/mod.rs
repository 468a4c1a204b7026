//! The season archive: one SQLite database plus a content-addressed store of the bags.
//!
//! # Layout
//!
//! ```text
//! <dir>/haulm.sqlite        the database (WAL: also haulm.sqlite-wal, -shm while open)
//! <dir>/bags/<sha256>.mcap  every ingested bag, byte for byte
//! <dir>/bags/tmp/*.part     copies being written (or left by a killed process)
//! ```
//!
//! The schema is in `schema/*.sql` ([`migrate`]); every table is STRICT and every column
//! carries its unit in its name. The field's local metric frame ([`LocalFrame`]) is fixed at
//! the first plots import and stored in `field`; positions (`east_m`, `north_m`) and plot rings
//! are in it.
//!
//! # Opening
//!
//! [`Archive::open`] creates the directory and database on first use (so a cron job needs no
//! separate `init`) and migrates an older archive; one made by a newer haulm is refused. Every
//! connection sets `journal_mode=WAL` (readers never block the writer), `synchronous=FULL`
//! (a committed bag survives a power cut, so its stored copy is never orphaned),
//! `foreign_keys=ON` and a 60 s `busy_timeout`: concurrent writers queue instead of failing with
//! "database is locked". Write transactions are short and `IMMEDIATE` (see [`ingest`]).
//!
//! # Failure modes
//!
//! Temporary copies left by killed processes are cleaned (or finished) on open
//! ([`store::clean_stale`]). A database that is not a haulm archive, or is too new, gives an
//! [`Error::Archive`] naming it.

pub mod ingest;
pub mod migrate;
pub mod plots;
pub mod runs;
pub mod status;
pub mod store;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use crate::geo::LocalFrame;
use crate::{Error, Result};

pub use ingest::IngestReport;

/// The database file's name inside the archive directory.
pub const DB_NAME: &str = "haulm.sqlite";

/// How long a writer waits for another before giving up. Ingest transactions hold the lock
/// for the row inserts of one bag only (milliseconds to a second), so this is generous.
const BUSY_TIMEOUT: Duration = Duration::from_secs(60);

/// An open archive.
#[derive(Debug)]
pub struct Archive {
    dir: PathBuf,
    conn: Connection,
    // The run begun by this handle, recorded on the rows it writes.
    run: std::cell::Cell<Option<i64>>,
}

/// What kind of drive a bag is.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize, PartialOrd, Ord, Hash)]
#[serde(rename_all = "lowercase")]
pub enum BagKind {
    /// A weekly monitoring drive.
    Weekly,
    /// A bare-soil reference drive (after planting, before emergence).
    Reference,
    /// A before/after pair around destructive sampling (calibration).
    Sample,
}

impl BagKind {
    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            BagKind::Weekly => "weekly",
            BagKind::Reference => "reference",
            BagKind::Sample => "sample",
        }
    }
}

impl std::fmt::Display for BagKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for BagKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "weekly" => Ok(BagKind::Weekly),
            "reference" => Ok(BagKind::Reference),
            "sample" => Ok(BagKind::Sample),
            _ => Err(Error::Other(format!(
                "unknown bag kind {s:?} (weekly, reference or sample)"
            ))),
        }
    }
}

/// A plot as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plot {
    /// The plot id from the GeoJSON property.
    pub id: String,
    /// A name for people.
    pub name: String,
    /// `[lon, lat]` degrees, closed ring.
    pub polygon_wgs84: Vec<[f64; 2]>,
    /// `[east, north]` metres in the field frame, closed ring.
    pub polygon_local: Vec<[f64; 2]>,
    /// Area, m².
    pub area_m2: f64,
    /// Free-form role (`plot` unless the file says otherwise).
    pub role: String,
    /// Area centroid in the field frame, metres.
    pub centroid_local: [f64; 2],
}

/// A frame as stored (its pixels stay in the bag).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameRecord {
    /// Row id.
    pub id: i64,
    /// The bag it is in.
    pub bag_sha256: String,
    /// `<archive>/bags/<sha256>.mcap`.
    pub bag_path: PathBuf,
    /// The bag's kind.
    pub kind: BagKind,
    /// 0-based index of the frame in its bag (reader order).
    pub frame_index: i64,
    /// Image `header.stamp`, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Camera latitude, degrees (NaN: no fix at this frame).
    pub lat_deg: f64,
    /// Camera longitude, degrees (NaN: no fix).
    pub lon_deg: f64,
    /// Camera ellipsoidal height, metres (NaN: no fix).
    pub alt_m: f64,
    /// Direction of travel, radians CCW from east.
    pub heading_rad: Option<f64>,
    /// Its one-sigma uncertainty, radians.
    pub heading_sigma_rad: Option<f64>,
    /// `good`, `poor` or `unknown`.
    pub heading_quality: String,
    /// The plot under the camera, if any.
    pub plot_id: Option<String>,
    /// Fraction of depth pixels with a valid depth.
    pub valid_depth_fraction: f64,
}

/// Which frames [`Archive::frames`] returns (all when fields are `None`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FrameFilter {
    /// Only frames over this plot.
    pub plot_id: Option<String>,
    /// Only frames of bags of this kind.
    pub kind: Option<BagKind>,
}

/// Now, as stored in `*_utc` columns (RFC 3339, milliseconds, `Z`).
pub(crate) fn now_utc() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

const FRAME_SELECT: &str = "SELECT f.id, f.bag_sha256, b.kind, f.frame_index, f.stamp_ns, \
     f.lat_deg, f.lon_deg, f.alt_m, f.heading_rad, f.heading_sigma_rad, f.heading_quality, \
     f.plot_id, f.valid_depth_fraction FROM frame f JOIN bag b ON b.sha256 = f.bag_sha256";

impl Archive {
    /// Open the archive in `dir`, which must exist: for the commands that only read
    /// (`status`, `season`, `report`, `export`, `calibrations`, …), where a mistyped
    /// `--archive` must be an error, not an empty season in a new archive.
    pub fn open_existing(dir: &Path) -> Result<Archive> {
        if !dir.join(DB_NAME).is_file() {
            return Err(Error::Archive {
                path: dir.to_path_buf(),
                reason: if dir.exists() {
                    format!(
                        "no archive here (no {DB_NAME}); create one with `haulm init` or `haulm plots import`"
                    )
                } else {
                    "no such archive (the directory does not exist); check --archive / \
                     $HAULM_ARCHIVE, or create one with `haulm init`"
                        .to_string()
                },
            });
        }
        Self::open(dir)
    }

    /// Open the archive in `dir`, creating it (directory, database, store) on first use and
    /// migrating it to this haulm's schema; clean temporary copies left by killed processes.
    /// Only the commands that add to an archive (`init`, `plots import`, `ingest`,
    /// `run-weekly`) create one; the others use [`Self::open_existing`].
    pub fn open(dir: &Path) -> Result<Archive> {
        let bags = dir.join("bags");
        std::fs::create_dir_all(bags.join("tmp")).map_err(|e| Error::io(&bags, e))?;
        let db = dir.join(DB_NAME);
        let mut conn = Connection::open(&db).map_err(|e| Error::Archive {
            path: db.clone(),
            reason: format!("cannot open the database: {e}"),
        })?;
        let not_archive = |e: rusqlite::Error| Error::Archive {
            path: db.clone(),
            reason: format!("not a usable SQLite database: {e}"),
        };
        conn.busy_timeout(BUSY_TIMEOUT).map_err(not_archive)?;
        let mode: String = conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(not_archive)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(Error::Archive {
                path: db,
                reason: format!(
                    "cannot use WAL mode (got {mode}); is it on a network file system?"
                ),
            });
        }
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(not_archive)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(not_archive)?;
        migrate::migrate(&mut conn, &db)?;
        let archive = Archive {
            dir: dir.to_path_buf(),
            conn,
            run: std::cell::Cell::new(None),
        };
        archive.clean_stale()?;
        Ok(archive)
    }

    /// Finish or remove the temporary copies that killed ingests left behind.
    pub fn clean_stale(&self) -> Result<store::Cleaned> {
        store::clean_stale(
            &self.tmp_dir(),
            |sha| self.has_bag(sha),
            |sha| self.bag_path(sha),
        )
    }

    /// The run begun with [`Archive::begin_run`] and not yet finished, if any.
    pub fn current_run(&self) -> Option<i64> {
        self.run.get()
    }

    /// The archive directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The database file.
    pub fn db_path(&self) -> PathBuf {
        self.dir.join(DB_NAME)
    }

    /// The connection (for other modules' queries).
    pub(crate) fn conn(&self) -> &rusqlite::Connection {
        &self.conn
    }

    /// The connection, mutably (for transactions).
    pub(crate) fn conn_mut(&mut self) -> &mut rusqlite::Connection {
        &mut self.conn
    }

    /// Where the stored copy of a bag lives: `<dir>/bags/<sha256>.mcap`.
    pub fn bag_path(&self, sha256: &str) -> PathBuf {
        self.dir.join("bags").join(format!("{sha256}.mcap"))
    }

    pub(crate) fn tmp_dir(&self) -> PathBuf {
        self.dir.join("bags").join("tmp")
    }

    /// Whether the bag with this SHA-256 is archived.
    pub fn has_bag(&self, sha256: &str) -> Result<bool> {
        Ok(self
            .conn
            .query_row("SELECT 1 FROM bag WHERE sha256 = ?1", [sha256], |_| Ok(()))
            .optional()?
            .is_some())
    }

    /// The topics a bag was ingested with (the defaults when it recorded none, `{}`, or
    /// the bag is unknown: such a bag was read with them).
    ///
    /// # Errors
    /// SQLite errors.
    pub fn bag_topics(&self, sha256: &str) -> Result<crate::bag::Topics> {
        let json: Option<String> = self
            .conn
            .query_row(
                "SELECT topics_json FROM bag WHERE sha256 = ?1",
                [sha256],
                |r| r.get(0),
            )
            .optional()?;
        Ok(json
            .as_deref()
            .and_then(|j| serde_json::from_str(j).ok())
            .unwrap_or_default())
    }

    /// The frame at `stamp_ns` of the archived bag `bag_path`, read with the topics the bag
    /// was ingested with.
    ///
    /// # Errors
    /// The bag's errors (naming the file); no frame at that stamp.
    pub fn read_frame(&self, bag_path: &Path, stamp_ns: i64) -> Result<crate::frame::Frame> {
        let sha = bag_path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let opts = crate::bag::read::ReadOptions {
            topics: self.bag_topics(sha)?,
            ..Default::default()
        };
        crate::bag::read::read_frames_at(bag_path, &opts, &[stamp_ns])?
            .pop()
            .ok_or_else(|| Error::bag(bag_path, format!("no frame at stamp {stamp_ns}")))
    }

    /// The stamps (frame order) and field positions (`[east, north]` m, `None` without a
    /// fix) of a bag's frames.
    ///
    /// # Errors
    /// SQLite errors.
    pub fn bag_frame_positions(&self, sha256: &str) -> Result<Vec<(i64, Option<[f64; 2]>)>> {
        let mut st = self.conn.prepare_cached(
            "SELECT stamp_ns, east_m, north_m FROM frame WHERE bag_sha256 = ?1 \
             ORDER BY frame_index",
        )?;
        let rows = st
            .query_map([sha256], |r| {
                let e: Option<f64> = r.get(1)?;
                let n: Option<f64> = r.get(2)?;
                Ok((r.get(0)?, e.zip(n).map(|(e, n)| [e, n])))
            })?
            .collect::<rusqlite::Result<_>>()?;
        Ok(rows)
    }

    /// The field's local metric frame, once plots have been imported.
    pub fn field_frame(&self) -> Result<Option<LocalFrame>> {
        Ok(self
            .conn
            .query_row(
                "SELECT origin_lat_deg, origin_lon_deg, origin_alt_m FROM field WHERE id = 1",
                [],
                |r| Ok(LocalFrame::new(r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()?)
    }

    /// The field's plant spacing; the report's (section 2) before plots are imported.
    pub fn plant_spacing(&self) -> Result<crate::geo::PlantSpacing> {
        Ok(self
            .conn
            .query_row(
                "SELECT plant_in_row_m, row_spacing_m FROM field WHERE id = 1",
                [],
                |r| {
                    Ok(crate::geo::PlantSpacing {
                        in_row_m: r.get(0)?,
                        between_rows_m: r.get(1)?,
                    })
                },
            )
            .optional()?
            .unwrap_or_default())
    }

    /// Every plot, by id.
    pub fn plots(&self) -> Result<Vec<Plot>> {
        let mut st = self.conn.prepare_cached(
            "SELECT id, name, role, polygon_wgs84_geojson, polygon_local_json, area_m2, \
             centroid_east_m, centroid_north_m FROM plot ORDER BY id",
        )?;
        let rows = st.query_map([], plot_row)?;
        rows.map(|r| r?.into_plot(&self.db_path())).collect()
    }

    /// One plot.
    pub fn plot(&self, id: &str) -> Result<Option<Plot>> {
        let mut st = self.conn.prepare_cached(
            "SELECT id, name, role, polygon_wgs84_geojson, polygon_local_json, area_m2, \
             centroid_east_m, centroid_north_m FROM plot WHERE id = ?1",
        )?;
        match st.query_row([id], plot_row).optional()? {
            Some(raw) => Ok(Some(raw.into_plot(&self.db_path())?)),
            None => Ok(None),
        }
    }

    /// Frames matching `filter`, in time order.
    pub fn frames(&self, filter: &FrameFilter) -> Result<Vec<FrameRecord>> {
        let sql = format!(
            "{FRAME_SELECT} WHERE (?1 IS NULL OR f.plot_id = ?1) AND (?2 IS NULL OR b.kind = ?2) \
             ORDER BY f.stamp_ns, f.bag_sha256, f.frame_index"
        );
        let mut st = self.conn.prepare_cached(&sql)?;
        let rows = st.query_map(
            params![filter.plot_id, filter.kind.map(BagKind::as_str)],
            |r| self.frame_row(r),
        )?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// One frame by row id.
    pub fn frame(&self, id: i64) -> Result<Option<FrameRecord>> {
        let sql = format!("{FRAME_SELECT} WHERE f.id = ?1");
        let mut st = self.conn.prepare_cached(&sql)?;
        Ok(st.query_row([id], |r| self.frame_row(r)).optional()?)
    }

    /// The plot's current bare-soil reference frame.
    pub fn current_reference(&self, plot_id: &str) -> Result<Option<FrameRecord>> {
        let id: Option<i64> = self
            .conn
            .query_row(
                "SELECT frame_id FROM reference WHERE plot_id = ?1 AND superseded_at_utc IS NULL",
                [plot_id],
                |r| r.get(0),
            )
            .optional()?;
        match id {
            Some(id) => self.frame(id),
            None => Ok(None),
        }
    }

    fn frame_row(&self, r: &rusqlite::Row<'_>) -> rusqlite::Result<FrameRecord> {
        let sha: String = r.get(1)?;
        let kind: String = r.get(2)?;
        let kind = kind.parse::<BagKind>().map_err(|e| {
            rusqlite::Error::FromSqlConversionFailure(2, rusqlite::types::Type::Text, e.into())
        })?;
        let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
        Ok(FrameRecord {
            id: r.get(0)?,
            bag_path: self.bag_path(&sha),
            bag_sha256: sha,
            kind,
            frame_index: r.get(3)?,
            stamp_ns: r.get(4)?,
            lat_deg: nan(r.get(5)?),
            lon_deg: nan(r.get(6)?),
            alt_m: nan(r.get(7)?),
            heading_rad: r.get(8)?,
            heading_sigma_rad: r.get(9)?,
            heading_quality: r.get(10)?,
            plot_id: r.get(11)?,
            valid_depth_fraction: r.get(12)?,
        })
    }
}

struct PlotRow {
    id: String,
    name: String,
    role: String,
    wgs84: String,
    local: String,
    area_m2: f64,
    centroid: [f64; 2],
}

fn plot_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<PlotRow> {
    Ok(PlotRow {
        id: r.get(0)?,
        name: r.get(1)?,
        role: r.get(2)?,
        wgs84: r.get(3)?,
        local: r.get(4)?,
        area_m2: r.get(5)?,
        centroid: [r.get(6)?, r.get(7)?],
    })
}

impl PlotRow {
    fn into_plot(self, db: &Path) -> Result<Plot> {
        let corrupt = |what: &str| Error::Archive {
            path: db.to_path_buf(),
            reason: format!("plot {:?}: {what} is not a valid ring", self.id),
        };
        let polygon_wgs84 = crate::geo::geojson::ring_of_geometry(&self.wgs84)
            .ok_or_else(|| corrupt("polygon_wgs84_geojson"))?;
        let polygon_local: Vec<[f64; 2]> =
            serde_json::from_str(&self.local).map_err(|_| corrupt("polygon_local_json"))?;
        Ok(Plot {
            id: self.id,
            name: self.name,
            polygon_wgs84,
            polygon_local,
            area_m2: self.area_m2,
            role: self.role,
            centroid_local: self.centroid,
        })
    }
}

/// Frames per plot of a set of frames (a summary helper).
pub fn count_by_plot<'a>(
    plot_ids: impl IntoIterator<Item = Option<&'a str>>,
) -> (BTreeMap<String, usize>, usize) {
    let mut per = BTreeMap::new();
    let mut unassigned = 0;
    for p in plot_ids {
        match p {
            Some(id) => *per.entry(id.to_string()).or_insert(0) += 1,
            None => unassigned += 1,
        }
    }
    (per, unassigned)
}
