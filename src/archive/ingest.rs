//! Ingest: one bag → its stored copy plus one `bag` row and its `frame` rows, all or nothing.
//!
//! # Method
//!
//! 1. SHA-256 the file. Archived already (under any name) → report "already archived", change
//!    nothing (re-store the copy if someone deleted it).
//! 2. Stream its frames (the bag reader decodes one at a time; only a few numbers per frame
//!    are kept, so memory stays flat whatever the bag's size). Each frame's GNSS position is
//!    projected into the field frame and assigned to the plot containing it ([`PlotIndex`]).
//!    Meanwhile a second thread copies the bag into the store's temp directory, re-hashing it
//!    ([`store::stage`]); the two read the same bytes, so the disk reads them once.
//! 3. Refuse a bag that failed to decode, has no frames, or (weekly and reference drives)
//!    has none over a plot; its temporary copy is removed.
//! 4. One `IMMEDIATE` transaction: re-check the hash (a concurrent ingest of the same bag may
//!    have won), insert the bag and its frames, and for a reference drive set each plot's
//!    best frame as its current reference (superseding, not deleting, the previous one).
//!    Commit, then rename the copy to `bags/<sha256>.mcap`.
//!
//! The slow steps (hashing, decoding, copying) run outside any transaction, so concurrent
//! ingests only serialise on the inserts. A kill at any point leaves either nothing of the bag
//! (before the commit) or all of it (after; a copy not yet renamed is finished at next open).
//!
//! # Reference frame choice
//!
//! Section 5 of the report proposes a bare-soil reference per plot; the pipeline wants the
//! reference to cover the plot and have good depth. Among a plot's frames in the reference
//! drive, those whose valid-depth fraction is within [`REFERENCE_DEPTH_SLACK`] of the best are
//! candidates, and the one whose camera position is closest to the plot's centroid wins.

use std::collections::BTreeMap;
use std::path::Path;

use rusqlite::{OptionalExtension, TransactionBehavior, params};
use serde::Serialize;

use super::plots::PlotIndex;
use super::{Archive, BagKind, now_utc, store};
use crate::frame::{Frame, GeoPosition, Heading, HeadingQuality};
use crate::{Error, Result};

/// Frames whose valid-depth fraction is within this of a plot's best are equally good
/// reference candidates (then the most central wins). 0.05 = five percentage points: depth
/// dropouts of a few percent are matcher noise, not a worse view.
pub const REFERENCE_DEPTH_SLACK: f64 = 0.05;

/// What ingest keeps of a frame (the pixels stay in the stored bag).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Image stamp, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Camera position, if the bag had fixes.
    pub position: Option<GeoPosition>,
    /// Direction of travel, if known.
    pub heading: Option<Heading>,
    /// Fraction of depth pixels with a valid depth.
    pub valid_depth_fraction: f64,
}

impl FrameMeta {
    /// The metadata of a decoded frame.
    pub fn of(frame: &Frame) -> Self {
        FrameMeta {
            stamp_ns: frame.stamp_ns,
            position: frame.position,
            heading: frame.heading,
            valid_depth_fraction: frame.depth.valid_fraction(),
        }
    }
}

/// What ingesting one bag did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct IngestReport {
    /// The bag's SHA-256.
    pub sha256: String,
    /// It was archived before (this call changed nothing).
    pub already_archived: bool,
    /// Frames added.
    pub frames: usize,
    /// Frames added per plot id.
    pub frames_per_plot: BTreeMap<String, usize>,
    /// Frames added over no plot.
    pub unassigned: usize,
    /// Plots whose current reference this bag set (reference drives).
    pub references_set: Vec<String>,
    /// The kind the bag is archived as (for an already archived bag, the kind it was first
    /// ingested as, which a later ingest does not change).
    pub kind: Option<BagKind>,
}

struct Row {
    meta: FrameMeta,
    en: Option<[f64; 2]>,
    plot: Option<String>,
}

fn quality_str(q: HeadingQuality) -> &'static str {
    match q {
        HeadingQuality::Good => "good",
        HeadingQuality::Poor => "poor",
        HeadingQuality::Unknown => "unknown",
    }
}

impl Archive {
    /// Ingest one bag read by the bag reader (see the module docs).
    pub fn ingest(
        &mut self,
        path: &Path,
        kind: BagKind,
        opts: &crate::bag::read::ReadOptions,
    ) -> Result<IngestReport> {
        let topics = serde_json::to_string(&opts.topics).unwrap_or_else(|_| "{}".into());
        let read = |sink: &mut dyn FnMut(FrameMeta) -> Result<()>| {
            crate::bag::read::for_each_frame(path, opts, |frame| sink(FrameMeta::of(&frame)))
                .map(|_| ())
        };
        match crate::bag::rosbag2::resolve(path)? {
            crate::bag::rosbag2::BagPath::Sqlite { bag, files } => {
                let tmp_dir = self.tmp_dir();
                std::fs::create_dir_all(&tmp_dir).map_err(|e| Error::io(&tmp_dir, e))?;
                let mcap = tmp_dir.join(format!("converted-{}.mcap", std::process::id()));
                let converted = crate::bag::convert::sqlite_to_mcap(&bag, &files, &mcap)
                    .and_then(|_| self.ingest_stored_as(&mcap, path, kind, &topics, read));
                let _ = std::fs::remove_file(&mcap);
                converted
            }
            // a rosbag2 folder holding one MCAP file stores that file
            crate::bag::rosbag2::BagPath::Mcap(file) => {
                self.ingest_stored_as(&file, path, kind, &topics, read)
            }
        }
    }

    /// Ingest one bag whose frames `read` feeds to the sink it is given, in bag order.
    /// `topics_json` records the topics they came from. Errors from `read` (naming the
    /// file) abort the bag with nothing stored.
    pub fn ingest_with<F>(
        &mut self,
        path: &Path,
        kind: BagKind,
        topics_json: &str,
        read: F,
    ) -> Result<IngestReport>
    where
        F: FnOnce(&mut dyn FnMut(FrameMeta) -> Result<()>) -> Result<()>,
    {
        self.ingest_stored_as(path, path, kind, topics_json, read)
    }

    /// [`Self::ingest_with`], storing the file `stored` for the bag the user named `path`
    /// (the same file, or its MCAP conversion): `stored` is hashed and copied, `path` is
    /// what errors and the bag's original name and path say.
    fn ingest_stored_as<F>(
        &mut self,
        stored: &Path,
        path: &Path,
        kind: BagKind,
        topics_json: &str,
        read: F,
    ) -> Result<IngestReport>
    where
        F: FnOnce(&mut dyn FnMut(FrameMeta) -> Result<()>) -> Result<()>,
    {
        let (sha, size) = store::sha256_file(stored)?;
        if self.has_bag(&sha)? {
            self.restore_copy_if_missing(stored, &sha)?;
            return self.already(sha);
        }
        let field = self.field_frame()?;
        let plots = self.plots()?;
        if field.is_none() && kind != BagKind::Sample {
            return Err(Error::bag(
                path,
                "the archive has no plots yet, so no frame can be placed; run `haulm plots \
                 import FILE.geojson` first",
            ));
        }
        let index = PlotIndex::new(&plots);

        // Decode the frames and copy the bag into the store at the same time: both stream
        // the same file (one read from disk, then the page cache), on two cores.
        let tmp_dir = self.tmp_dir();
        let mut rows: Vec<Row> = Vec::new();
        let (staged, decoded) = std::thread::scope(|s| {
            let copier = s.spawn(|| store::stage(&tmp_dir, stored, &sha));
            let decoded = read(&mut |meta: FrameMeta| {
                let en = match (field, meta.position) {
                    (Some(f), Some(p)) if p.lat_deg.is_finite() && p.lon_deg.is_finite() => {
                        Some(f.to_en(p.lat_deg, p.lon_deg))
                    }
                    _ => None,
                };
                let plot = en.and_then(|p| index.locate(p)).map(str::to_string);
                rows.push(Row { meta, en, plot });
                Ok(())
            });
            let staged = copier
                .join()
                .unwrap_or_else(|_| Err(Error::bag(path, "copying into the store panicked")));
            (staged, decoded)
        });
        // A decoding error names the bag's problem; report it before any copy error. Either
        // way the staged copy (if any) is removed when dropped.
        decoded?;
        let staged = staged?;
        check_frames(path, kind, &rows, &index)?;

        let run_id = self.current_run();
        let original_name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let original_path = std::fs::canonicalize(path)
            .unwrap_or_else(|_| path.to_path_buf())
            .to_string_lossy()
            .into_owned();
        let now = now_utc();

        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let raced = tx
            .query_row("SELECT 1 FROM bag WHERE sha256 = ?1", [&sha], |_| Ok(()))
            .optional()?
            .is_some();
        if raced {
            // Another process archived the same bytes while we read them: theirs stands.
            drop(tx);
            drop(staged);
            return self.already(sha);
        }
        tx.execute(
            "INSERT INTO bag (sha256, size_bytes, original_name, original_path, kind, \
             topics_json, frame_count, first_stamp_ns, last_stamp_ns, ingested_at_utc, run_id) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
            params![
                sha,
                size as i64,
                original_name,
                original_path,
                kind.as_str(),
                topics_json,
                rows.len() as i64,
                rows.iter().map(|r| r.meta.stamp_ns).min(),
                rows.iter().map(|r| r.meta.stamp_ns).max(),
                now,
                run_id
            ],
        )?;
        let mut ids = Vec::with_capacity(rows.len());
        {
            let mut ins = tx.prepare_cached(
                "INSERT INTO frame (bag_sha256, frame_index, stamp_ns, lat_deg, lon_deg, alt_m, \
                 horizontal_sigma_m, east_m, north_m, heading_rad, heading_sigma_rad, \
                 heading_quality, plot_id, valid_depth_fraction) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            )?;
            for (i, r) in rows.iter().enumerate() {
                let p = r.meta.position;
                let h = r.meta.heading;
                let finite = |v: f64| v.is_finite().then_some(v);
                ins.execute(params![
                    sha,
                    i as i64,
                    r.meta.stamp_ns,
                    p.map(|p| p.lat_deg),
                    p.map(|p| p.lon_deg),
                    p.and_then(|p| finite(p.alt_m)),
                    p.and_then(|p| finite(p.horizontal_sigma_m)),
                    r.en.map(|e| e[0]),
                    r.en.map(|e| e[1]),
                    h.and_then(|h| finite(h.yaw_rad)),
                    h.and_then(|h| finite(h.sigma_rad)),
                    quality_str(h.map_or(HeadingQuality::Unknown, |h| h.quality)),
                    r.plot,
                    r.meta.valid_depth_fraction.clamp(0.0, 1.0),
                ])?;
                ids.push(tx.last_insert_rowid());
            }
        }
        let mut references_set = Vec::new();
        if kind == BagKind::Reference {
            let mut sup = tx.prepare_cached(
                "UPDATE reference SET superseded_at_utc = ?2 \
                 WHERE plot_id = ?1 AND superseded_at_utc IS NULL",
            )?;
            let mut ins = tx.prepare_cached(
                "INSERT INTO reference (plot_id, frame_id, distance_m, since_utc, run_id) \
                 VALUES (?1, ?2, ?3, ?4, ?5)",
            )?;
            for (plot, (i, dist)) in choose_references(&rows, &plots) {
                sup.execute(params![plot, now])?;
                ins.execute(params![plot, ids[i], dist, now, run_id])?;
                references_set.push(plot);
            }
        }
        tx.commit()?;
        staged.commit(&self.bag_path(&sha))?;

        let (frames_per_plot, unassigned) =
            super::count_by_plot(rows.iter().map(|r| r.plot.as_deref()));
        Ok(IngestReport {
            sha256: sha,
            already_archived: false,
            frames: rows.len(),
            frames_per_plot,
            unassigned,
            references_set,
            kind: Some(kind),
        })
    }

    fn restore_copy_if_missing(&self, path: &Path, sha: &str) -> Result<()> {
        let dest = self.bag_path(sha);
        if !dest.exists() {
            store::stage(&self.tmp_dir(), path, sha)?.commit(&dest)?;
        }
        Ok(())
    }
}

impl Archive {
    fn already(&self, sha256: String) -> Result<IngestReport> {
        let kind: String =
            self.conn()
                .query_row("SELECT kind FROM bag WHERE sha256 = ?1", [&sha256], |r| {
                    r.get(0)
                })?;
        Ok(IngestReport {
            sha256,
            already_archived: true,
            kind: Some(kind.parse()?),
            ..IngestReport::default()
        })
    }
}

/// Refuse bags that would add nothing usable.
fn check_frames(path: &Path, kind: BagKind, rows: &[Row], index: &PlotIndex) -> Result<()> {
    if rows.is_empty() {
        return Err(Error::bag(
            path,
            "no frames (no colour + depth image pairs)",
        ));
    }
    if kind == BagKind::Sample || rows.iter().any(|r| r.plot.is_some()) {
        return Ok(());
    }
    let Some(first) = rows.iter().find_map(|r| r.en) else {
        return Err(Error::bag(
            path,
            format!(
                "none of its {} frames has a GNSS position (no fixes on the fix topic?), so \
                 none can be placed on a plot",
                rows.len()
            ),
        ));
    };
    let nearest = index
        .nearest(first)
        .map(|(id, d)| format!("; its first position is {d:.1} m from the nearest plot, {id:?}"))
        .unwrap_or_default();
    Err(Error::bag(
        path,
        format!(
            "all {} frames are outside every plot{nearest} (another field, or plots in \
             (lat, lon) order?)",
            rows.len()
        ),
    ))
}

/// Per plot, the index of its best reference frame in `rows` and that frame's distance to the
/// plot's centroid (m).
fn choose_references(rows: &[Row], plots: &[super::Plot]) -> BTreeMap<String, (usize, f64)> {
    let mut best_depth: BTreeMap<&str, f64> = BTreeMap::new();
    for r in rows {
        if let Some(p) = r.plot.as_deref() {
            let b = best_depth.entry(p).or_insert(0.0);
            *b = b.max(r.meta.valid_depth_fraction);
        }
    }
    let mut out: BTreeMap<String, (usize, f64, f64)> = BTreeMap::new();
    for (i, r) in rows.iter().enumerate() {
        let (Some(p), Some(en)) = (r.plot.as_deref(), r.en) else {
            continue;
        };
        if r.meta.valid_depth_fraction < best_depth[p] - REFERENCE_DEPTH_SLACK {
            continue;
        }
        let Some(plot) = plots.iter().find(|q| q.id == p) else {
            continue;
        };
        let d = (en[0] - plot.centroid_local[0]).hypot(en[1] - plot.centroid_local[1]);
        let better = match out.get(p) {
            None => true,
            Some(&(_, bd, bv)) => d < bd || (d == bd && r.meta.valid_depth_fraction > bv),
        };
        if better {
            out.insert(p.to_string(), (i, d, r.meta.valid_depth_fraction));
        }
    }
    out.into_iter().map(|(k, (i, d, _))| (k, (i, d))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::FrameFilter;
    use crate::archive::plots::tests::rect;
    use crate::geo::LocalFrame;

    fn meta(e: f64, n: f64, stamp_ns: i64, valid: f64) -> FrameMeta {
        let (lat, lon, alt) = LocalFrame::new(55.0, 11.0, 0.0).to_wgs84(e, n, 0.0);
        FrameMeta {
            stamp_ns,
            position: Some(GeoPosition {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: alt + 40.0,
                horizontal_sigma_m: 0.02,
            }),
            heading: Some(Heading {
                yaw_rad: 0.0,
                sigma_rad: 0.01,
                quality: HeadingQuality::Good,
            }),
            valid_depth_fraction: valid,
        }
    }

    fn setup() -> (tempfile::TempDir, Archive) {
        let d = tempfile::tempdir().unwrap();
        let mut a = Archive::open(&d.path().join("arch")).unwrap();
        a.import_plot_features(
            Path::new("p.geojson"),
            &[
                rect("A", 0.0, 0.0, 10.0, 4.0),
                rect("B", 12.0, 0.0, 10.0, 4.0),
            ],
            false,
        )
        .unwrap();
        (d, a)
    }

    fn bag_file(d: &Path, name: &str, content: &str) -> std::path::PathBuf {
        let p = d.join(name);
        std::fs::write(&p, content).unwrap();
        p
    }

    fn feed(
        metas: Vec<FrameMeta>,
    ) -> impl FnOnce(&mut dyn FnMut(FrameMeta) -> Result<()>) -> Result<()> {
        move |sink| metas.into_iter().try_for_each(sink)
    }

    #[test]
    fn frames_are_assigned_in_metres_and_the_bag_is_stored() {
        let (d, mut a) = setup();
        let bag = bag_file(d.path(), "w1.mcap", "week one");
        let metas = vec![
            meta(2.0, 2.0, 1, 0.9),
            meta(9.9, 2.0, 2, 0.9),
            meta(11.0, 2.0, 3, 0.9), // the gap between A and B
            meta(15.0, 3.9, 4, 0.9),
            FrameMeta {
                position: None,
                ..meta(0.0, 0.0, 5, 0.8)
            },
        ];
        let r = a
            .ingest_with(&bag, BagKind::Weekly, "{}", feed(metas))
            .unwrap();
        assert!(!r.already_archived);
        assert_eq!(r.frames, 5);
        assert_eq!(
            r.frames_per_plot,
            BTreeMap::from([("A".into(), 2), ("B".into(), 1)])
        );
        assert_eq!(r.unassigned, 2);
        assert_eq!(
            std::fs::read_to_string(a.bag_path(&r.sha256)).unwrap(),
            "week one"
        );
        let fa = a
            .frames(&FrameFilter {
                plot_id: Some("A".into()),
                kind: None,
            })
            .unwrap();
        assert_eq!(fa.iter().map(|f| f.stamp_ns).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(fa[0].bag_path, a.bag_path(&r.sha256));
        assert_eq!(fa[0].heading_quality, "good");
        assert!((fa[0].alt_m - 40.0).abs() < 1e-6);
        let all = a.frames(&FrameFilter::default()).unwrap();
        assert!(all[4].lat_deg.is_nan() && all[4].plot_id.is_none());
        let weekly = a.frames(&FrameFilter {
            plot_id: None,
            kind: Some(BagKind::Reference),
        });
        assert!(weekly.unwrap().is_empty());

        // Same bytes under another name: nothing added.
        let again = bag_file(d.path(), "copy.mcap", "week one");
        let r2 = a
            .ingest_with(&again, BagKind::Weekly, "{}", |_| {
                panic!("must not be read")
            })
            .unwrap();
        assert!(r2.already_archived);
        assert_eq!(r2.sha256, r.sha256);
        assert_eq!(a.frames(&FrameFilter::default()).unwrap().len(), 5);
    }

    fn counts(a: &Archive) -> (i64, i64, usize) {
        let q = |s: &str| a.conn().query_row(s, [], |r| r.get::<_, i64>(0)).unwrap();
        let stored = std::fs::read_dir(a.dir().join("bags"))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().is_file())
            .count()
            + std::fs::read_dir(a.dir().join("bags/tmp")).unwrap().count();
        (
            q("SELECT count(*) FROM bag"),
            q("SELECT count(*) FROM frame"),
            stored,
        )
    }

    #[test]
    fn failed_bags_leave_nothing() {
        let (d, mut a) = setup();
        let bag = bag_file(d.path(), "bad.mcap", "x");
        let e = a
            .ingest_with(&bag, BagKind::Weekly, "{}", |sink| {
                sink(meta(2.0, 2.0, 1, 0.9))?;
                Err(Error::bag("bad.mcap", "truncated at byte 123"))
            })
            .unwrap_err()
            .to_string();
        assert_eq!(e, "bad.mcap: truncated at byte 123");
        assert_eq!(counts(&a), (0, 0, 0));
        let e = a
            .ingest_with(
                &bag,
                BagKind::Weekly,
                "{}",
                feed(vec![meta(500.0, 500.0, 1, 0.9)]),
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("outside every plot") && e.contains("\"B\""),
            "{e}"
        );
        let e = a
            .ingest_with(&bag, BagKind::Weekly, "{}", feed(vec![]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no frames"), "{e}");
        let e = a
            .ingest_with(
                &bag,
                BagKind::Weekly,
                "{}",
                feed(vec![FrameMeta {
                    position: None,
                    ..meta(0.0, 0.0, 1, 0.9)
                }]),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("GNSS"), "{e}");
        assert_eq!(counts(&a), (0, 0, 0));
        // A sample bag over no plot is kept (calibration pairs need not lie in a plot).
        a.ingest_with(
            &bag,
            BagKind::Sample,
            "{}",
            feed(vec![meta(500.0, 500.0, 1, 0.9)]),
        )
        .unwrap();
        assert_eq!(counts(&a), (1, 1, 1));
    }

    #[test]
    fn reference_drive_picks_central_well_measured_frames_and_keeps_history() {
        let (d, mut a) = setup();
        let r1 = bag_file(d.path(), "ref1.mcap", "ref one");
        // Plot A centre is (5, 2). The most central frame has poor depth; the next is chosen.
        let metas = vec![
            meta(5.0, 2.0, 1, 0.60),
            meta(6.0, 2.0, 2, 0.97),
            meta(8.0, 2.0, 3, 0.99),
            meta(17.0, 2.0, 4, 0.95),
        ];
        let rep = a
            .ingest_with(&r1, BagKind::Reference, "{}", feed(metas))
            .unwrap();
        assert_eq!(rep.references_set, ["A", "B"]);
        let ra = a.current_reference("A").unwrap().unwrap();
        assert_eq!(ra.stamp_ns, 2);
        assert_eq!(ra.kind, BagKind::Reference);
        assert_eq!(a.current_reference("B").unwrap().unwrap().stamp_ns, 4);
        // A second reference drive supersedes A only; history stays.
        let r2 = bag_file(d.path(), "ref2.mcap", "ref two");
        a.ingest_with(
            &r2,
            BagKind::Reference,
            "{}",
            feed(vec![meta(5.1, 2.0, 10, 0.98)]),
        )
        .unwrap();
        assert_eq!(a.current_reference("A").unwrap().unwrap().stamp_ns, 10);
        assert_eq!(a.current_reference("B").unwrap().unwrap().stamp_ns, 4);
        let hist: i64 = a
            .conn()
            .query_row(
                "SELECT count(*) FROM reference WHERE plot_id = 'A'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(hist, 2);
        assert!(a.current_reference("nope").unwrap().is_none());
        // Shrinking A so that its reference frame (east 5.1) falls outside drops the
        // reference; frames are re-assigned.
        let r = a
            .import_plot_features(
                Path::new("p.geojson"),
                &[rect("A", 0.0, 0.0, 4.0, 4.0)],
                true,
            )
            .unwrap();
        assert_eq!(r.references_dropped, 1);
        assert!(r.frames_reassigned >= 3, "{}", r.frames_reassigned);
        assert!(a.current_reference("A").unwrap().is_none());
        assert_eq!(a.current_reference("B").unwrap().unwrap().stamp_ns, 4);
        let in_a = a
            .frames(&FrameFilter {
                plot_id: Some("A".into()),
                kind: None,
            })
            .unwrap();
        assert!(in_a.is_empty(), "{in_a:?}");
    }

    #[test]
    fn ingest_without_plots_is_refused_with_the_remedy() {
        let d = tempfile::tempdir().unwrap();
        let mut a = Archive::open(d.path()).unwrap();
        let bag = bag_file(d.path(), "w.mcap", "w");
        let e = a
            .ingest_with(
                &bag,
                BagKind::Weekly,
                "{}",
                feed(vec![meta(1.0, 1.0, 1, 1.0)]),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("plots import"), "{e}");
    }
}
