//! What `haulm status` shows: plots and their references, bags and frames per day, unassigned
//! frames and the last runs. Plain data (serialisable for `--json`); printing is the command's.

use serde::Serialize;

use super::Archive;
use super::runs::RunRecord;
use crate::Result;
use crate::geo::LocalFrame;

/// A plot's line in the status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlotStatus {
    /// Plot id.
    pub id: String,
    /// Name.
    pub name: String,
    /// Role.
    pub role: String,
    /// Area, m².
    pub area_m2: f64,
    /// Frames over this plot, all kinds.
    pub frames: i64,
    /// The current reference, if any.
    pub reference: Option<ReferenceStatus>,
}

/// A plot's current reference.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReferenceStatus {
    /// The frame's row id.
    pub frame_id: i64,
    /// Its bag.
    pub bag_sha256: String,
    /// Its stamp, ns.
    pub stamp_ns: i64,
    /// Camera distance from the plot centroid, m.
    pub distance_m: f64,
    /// Current since (RFC 3339 UTC).
    pub since_utc: String,
    /// How many references the plot has had (this one included).
    pub history: i64,
}

/// Bags and frames recorded on one UTC day.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DayStatus {
    /// `YYYY-MM-DD` (UTC) of the frames' stamps.
    pub date: String,
    /// Bags with frames that day, per kind (`weekly`, ...), as `kind: count`.
    pub bags: std::collections::BTreeMap<String, i64>,
    /// Frames that day.
    pub frames: i64,
    /// Of which over no plot.
    pub unassigned: i64,
}

/// The whole status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// The archive directory.
    pub archive: String,
    /// Schema version (`PRAGMA user_version`).
    pub schema_version: i64,
    /// The field frame, once plots exist.
    pub field: Option<LocalFrame>,
    /// Every plot.
    pub plots: Vec<PlotStatus>,
    /// Plot ids without a current reference.
    pub plots_without_reference: Vec<String>,
    /// Bags archived.
    pub bags: i64,
    /// Bytes in the store.
    pub stored_bytes: i64,
    /// Frames archived.
    pub frames: i64,
    /// Frames over no plot.
    pub unassigned_frames: i64,
    /// Per day, oldest first.
    pub days: Vec<DayStatus>,
    /// The last runs, newest first.
    pub runs: Vec<RunRecord>,
}

impl Archive {
    /// Gather the status, with the last `runs` runs.
    pub fn status(&self, runs: usize) -> Result<Status> {
        let c = self.conn();
        let one = |sql: &str| c.query_row(sql, [], |r| r.get::<_, i64>(0));
        let mut plots = Vec::new();
        {
            let mut st = c.prepare(
                "SELECT p.id, p.name, p.role, p.area_m2, \
                   (SELECT count(*) FROM frame f WHERE f.plot_id = p.id), \
                   r.frame_id, f.bag_sha256, f.stamp_ns, r.distance_m, r.since_utc, \
                   (SELECT count(*) FROM reference h WHERE h.plot_id = p.id) \
                 FROM plot p \
                 LEFT JOIN reference r ON r.plot_id = p.id AND r.superseded_at_utc IS NULL \
                 LEFT JOIN frame f ON f.id = r.frame_id ORDER BY p.id",
            )?;
            let rows = st.query_map([], |r| {
                let frame_id: Option<i64> = r.get(5)?;
                let reference = match frame_id {
                    Some(frame_id) => Some(ReferenceStatus {
                        frame_id,
                        bag_sha256: r.get(6)?,
                        stamp_ns: r.get(7)?,
                        distance_m: r.get(8)?,
                        since_utc: r.get(9)?,
                        history: r.get(10)?,
                    }),
                    None => None,
                };
                Ok(PlotStatus {
                    id: r.get(0)?,
                    name: r.get(1)?,
                    role: r.get(2)?,
                    area_m2: r.get(3)?,
                    frames: r.get(4)?,
                    reference,
                })
            })?;
            for row in rows {
                plots.push(row?);
            }
        }
        let plots_without_reference = plots
            .iter()
            .filter(|p| p.reference.is_none())
            .map(|p| p.id.clone())
            .collect();
        let mut days: Vec<DayStatus> = Vec::new();
        {
            let mut st = c.prepare(
                "SELECT date(f.stamp_ns / 1000000000, 'unixepoch') AS day, b.kind, \
                   count(DISTINCT f.bag_sha256), count(*), \
                   sum(f.plot_id IS NULL) \
                 FROM frame f JOIN bag b ON b.sha256 = f.bag_sha256 \
                 GROUP BY day, b.kind ORDER BY day, b.kind",
            )?;
            let rows = st.query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, i64>(3)?,
                    r.get::<_, i64>(4)?,
                ))
            })?;
            for row in rows {
                let (date, kind, bags, frames, unassigned) = row?;
                if days.last().is_none_or(|d| d.date != date) {
                    days.push(DayStatus {
                        date,
                        bags: Default::default(),
                        frames: 0,
                        unassigned: 0,
                    });
                }
                if let Some(d) = days.last_mut() {
                    d.bags.insert(kind, bags);
                    d.frames += frames;
                    d.unassigned += unassigned;
                }
            }
        }
        Ok(Status {
            archive: self.dir().display().to_string(),
            schema_version: one("PRAGMA user_version")?,
            field: self.field_frame()?,
            plots,
            plots_without_reference,
            bags: one("SELECT count(*) FROM bag")?,
            stored_bytes: one("SELECT coalesce(sum(size_bytes), 0) FROM bag")?,
            frames: one("SELECT count(*) FROM frame")?,
            unassigned_frames: one("SELECT count(*) FROM frame WHERE plot_id IS NULL")?,
            days,
            runs: self.last_runs(runs)?,
        })
    }
}
