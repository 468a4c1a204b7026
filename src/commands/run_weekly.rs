//! `haulm run-weekly PATH...`: what cron runs after each drive — ingest the new bags,
//! estimate every due frame, render the reports, and print a one-screen summary fit for an
//! e-mail (which plots moved to watch or alert this week).
//!
//! Output, made for cron (which mails whatever is printed):
//!
//! - stdout: the summary (ingest, estimate, reports: routine lines, which `-q` silences)
//!   and the plots on watch or alert in the latest week, which are always printed — that
//!   is the message the job exists for;
//! - stderr: every failure (`error: …`: a bag that did not ingest, an estimate or report
//!   that failed, rejected frames), always printed.
//!
//! Sample sheets (`.csv`, `.xlsx`, `.xls`, `.ods`) may be among the paths, or in the
//! directories given (a CSV there counts as a sheet when its header has the sample columns):
//! their samples are imported before the estimate, and when the archive's samples then
//! differ from those the current calibration was made from, the calibration is refitted
//! with the options of the last `calibrate` and the season recomputed with the new version.
//! The summary then gives the old and the new plot model and the largest change of any
//! plot's latest dry matter; the old version and its numbers stay in the archive.
//!
//! So `haulm -q run-weekly` is silent on a quiet week and speaks up when a plot is flagged
//! or something failed. `--json` prints one JSON object on stdout instead of the summary
//! (failures still go to stderr too). Exit 0 when everything went well; 3 when the job
//! ran but a bag failed to ingest or a frame estimated in this run was rejected; 1 when it
//! could not run at all. Running it twice on the same bags changes nothing: the bags are
//! archived already and every frame has its estimate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::Args;

use super::ingest::{collect_bags, ingest_file};
use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome, Verbosity};
use crate::Result;
use crate::archive::{Archive, BagKind};
use crate::calibration::import::{SheetImport, import_sheet};
use crate::calibration::{self, calibration_in_force, refit};
use crate::season::due::{estimate_due, summary_lines};
use crate::season::estimate::DryMatterModel as _;
use crate::season::job::season_rows;
use crate::season::{Flag, SeasonParams, SeasonRow};

/// Arguments of `haulm run-weekly`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct RunWeeklyArgs {
    /// The new weekly bags (`.mcap`, `.db3`, rosbag2 folders) and sample sheets (`.csv`,
    /// `.xlsx`, `.xls`, `.ods`), or directories searched recursively for them.
    #[arg(required = true, value_name = "PATH")]
    pub paths: Vec<PathBuf>,
    /// Where the reports go [default: <archive>/reports].
    #[arg(long, value_name = "DIR")]
    pub reports: Option<PathBuf>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Plots whose latest week is flagged, with whether the flag is new this week.
pub fn flag_changes(rows: &[SeasonRow]) -> Vec<(&SeasonRow, Flag, bool)> {
    let mut by_plot: BTreeMap<&str, Vec<&SeasonRow>> = BTreeMap::new();
    for r in rows {
        by_plot.entry(&r.plot_id).or_default().push(r);
    }
    let mut out = Vec::new();
    for series in by_plot.values() {
        let Some(last) = series.last() else { continue };
        let prev = series
            .len()
            .checked_sub(2)
            .map_or(Flag::None, |i| series[i].flag);
        if last.flag >= Flag::Watch {
            out.push((*last, prev, last.flag > prev));
        }
    }
    // Alerts first, new ones first.
    out.sort_by(|a, b| {
        b.0.flag
            .cmp(&a.0.flag)
            .then(b.2.cmp(&a.2))
            .then(a.0.plot_id.cmp(&b.0.plot_id))
    });
    out
}

/// Whether `path` names a sample sheet by its extension.
fn is_sheet_file(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
        ["csv", "xlsx", "xls", "ods"]
            .iter()
            .any(|x| e.eq_ignore_ascii_case(x))
    })
}

/// Sheets under `dir` (recursively, sorted, not inside the archive): files with a sheet's
/// extension whose header names the sample columns, so other CSVs (exports, logs) are
/// passed over rather than failed.
fn sheets_under(dir: &Path, archive: Option<&Path>, out: &mut Vec<PathBuf>) {
    if archive.is_some() && std::fs::canonicalize(dir).ok().as_deref() == archive {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut found: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    found.sort();
    for path in found {
        if path.is_dir() {
            sheets_under(&path, archive, out);
        } else if is_sheet_file(&path)
            && calibration::samples::header(&path).is_ok_and(|h| {
                calibration::samples::REQUIRED
                    .iter()
                    .all(|c| h.iter().any(|x| x.eq_ignore_ascii_case(c)))
            })
        {
            out.push(path);
        }
    }
}

/// The paths split into bag paths and sheets: a file named with a sheet's extension is a
/// sheet (its errors are reported); directories are searched for both.
fn split_inputs(paths: &[PathBuf], archive_dir: &Path) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let archive = std::fs::canonicalize(archive_dir).ok();
    let (mut bags, mut sheets) = (Vec::new(), Vec::new());
    for p in paths {
        if p.is_file() && is_sheet_file(p) {
            sheets.push(p.clone());
            continue;
        }
        if p.is_dir() && !crate::bag::rosbag2::is_bag_folder(p) {
            sheets_under(p, archive.as_deref(), &mut sheets);
        }
        bags.push(p.clone());
    }
    (bags, sheets)
}

/// What a refit changed: the versions, their plot models, and the largest change of a
/// plot's latest dry matter that both versions estimated.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RefitChange {
    /// The version replaced (`None`: the first calibration).
    pub previous: Option<String>,
    /// The new current version.
    pub current: String,
    /// The replaced version's plot model, in words.
    pub previous_model: Option<String>,
    /// The new one's.
    pub current_model: String,
    /// The plot, date, old and new g/m² of the largest change.
    pub largest_change: Option<(String, String, f64, f64)>,
}

/// The largest |new − old| g/m² over the plots, each at its latest week both tables have.
fn largest_change(old: &[SeasonRow], new: &[SeasonRow]) -> Option<(String, String, f64, f64)> {
    let mut latest: BTreeMap<&str, (chrono::NaiveDate, f64, f64)> = BTreeMap::new();
    for n in new.iter().filter(|r| r.dm_g_m2.is_finite()) {
        let Some(o) = old
            .iter()
            .find(|o| o.plot_id == n.plot_id && o.date == n.date && o.dm_g_m2.is_finite())
        else {
            continue;
        };
        let e = latest
            .entry(&n.plot_id)
            .or_insert((n.date, o.dm_g_m2, n.dm_g_m2));
        if n.date >= e.0 {
            *e = (n.date, o.dm_g_m2, n.dm_g_m2);
        }
    }
    latest
        .into_iter()
        .max_by(|a, b| (a.1.2 - a.1.1).abs().total_cmp(&(b.1.2 - b.1.1).abs()))
        .map(|(id, (d, o, n))| (id.to_string(), d.to_string(), o, n))
}

/// The sheets imported (with their paths) and, when there was a refit, what it changed
/// with the previous version's season table.
type SamplesOutcome = (
    Vec<(String, SheetImport)>,
    Option<(RefitChange, Vec<SeasonRow>)>,
);

/// Import `sheets`, and refit when the archive's samples then differ from the current
/// version's. Failures go to `failures`; the imports come back for the summary.
fn samples_and_refit(
    ctx: &Context,
    archive: &mut Archive,
    sheets: &[PathBuf],
    failures: &mut Vec<String>,
) -> Result<SamplesOutcome> {
    let mut imports = Vec::new();
    for sh in sheets {
        match import_sheet(archive, sh, &|m| ctx.detail(m)) {
            Ok(r) => imports.push((sh.display().to_string(), r)),
            Err(e) => failures.push(format!("sample sheet failed: {e}")),
        }
    }
    let stored = calibration::store::samples(archive)?;
    let current = calibration::current(archive)?;
    if !refit::training_changed(current.as_ref(), &stored) {
        return Ok((imports, None));
    }
    // The previous version's table, to say what the refit changed once the season is
    // recomputed.
    let old_rows = match &current {
        Some(v) => season_rows(
            archive,
            Some(&format!("v{}", v.version)),
            &SeasonParams::default(),
            None,
        )?,
        None => Vec::new(),
    };
    let opts = refit::options_from_runs(&archive.runs_of("calibrate")?, &stored);
    let params = serde_json::to_string(&opts)
        .map_err(|e| crate::Error::Other(format!("cannot record the options: {e}")))?;
    let run_id = archive.begin_run("calibrate", &params)?;
    let detail = |m: &str| ctx.detail(m);
    let result = calibration::run::calibrate(archive, &opts, &detail);
    archive.finish_run(run_id, if result.is_ok() { "success" } else { "error" })?;
    match result {
        Ok((v, _)) => {
            let change = RefitChange {
                previous: current.as_ref().map(|c| format!("v{}", c.version)),
                current: format!("v{}", v.version),
                previous_model: current.as_ref().map(refit::model_line),
                current_model: refit::model_line(&v),
                largest_change: None,
            };
            Ok((imports, Some((change, old_rows))))
        }
        Err(e) => {
            failures.push(format!("refit failed, the calibration in force stays: {e}"));
            Ok((imports, None))
        }
    }
}

/// Run `haulm run-weekly`.
pub fn run(ctx: &Context, args: RunWeeklyArgs) -> Result<Outcome> {
    let mut archive = Archive::open(&ctx.archive_dir)?;
    // routine lines (stdout unless -q), flag lines (stdout always), failures (stderr always)
    let mut lines: Vec<String> = Vec::new();
    let mut failures: Vec<String> = Vec::new();

    // 1. Ingest.
    let (bag_paths, sheets) = split_inputs(&args.paths, archive.dir());
    let bags = collect_bags(&bag_paths, archive.dir());
    let (mut new, mut already, mut bad) = (0usize, 0usize, Vec::new());
    let mut frames = 0usize;
    let run = archive.begin_run(
        "run-weekly",
        &serde_json::json!({ "paths": args.paths }).to_string(),
    )?;
    for bag in bags {
        match bag.and_then(|p| ingest_file(&mut archive, &p, BagKind::Weekly)) {
            Ok(r) if r.already_archived => already += 1,
            Ok(r) => {
                new += 1;
                frames += r.frames;
            }
            Err(e) => bad.push(e.to_string()),
        }
    }
    lines.push(format!(
        "ingest: {new} new bags ({frames} frames), {already} already archived, {} failed",
        bad.len()
    ));
    failures.extend(bad.iter().map(|e| format!("ingest failed: {e}")));
    // The ingest run is this job's run; estimate records its own.
    archive.finish_run(
        run,
        &if bad.is_empty() {
            "ok".to_string()
        } else {
            format!("{} bags failed", bad.len())
        },
    )?;

    // 2. Samples, and a refit when they changed the training set.
    let (imports, refit) = samples_and_refit(ctx, &mut archive, &sheets, &mut failures)?;
    if !imports.is_empty() {
        let added: usize = imports.iter().map(|(_, r)| r.added).sum();
        lines.push(format!(
            "samples: {} sheets, {added} samples added, {} unchanged",
            imports.len(),
            imports.iter().map(|(_, r)| r.unchanged).sum::<usize>()
        ));
    }

    // 3. Estimate.
    let mut estimate = None;
    match estimate_due(ctx, &archive, None) {
        Ok(s) => {
            if s.rejected > 0 {
                failures.push(format!(
                    "estimate: {} frames rejected this run (see `haulm season -v`)",
                    s.rejected
                ));
            }
            lines.extend(summary_lines(&s));
            estimate = Some(s);
        }
        Err(e) => failures.push(format!("estimate failed: {e}")),
    }

    // 4. Flags of the latest week, and what a refit changed.
    let version = calibration_in_force(&archive)?.map(|c| c.version());
    let rows = season_rows(&archive, version.as_deref(), &SeasonParams::default(), None)?;
    let refit = refit.map(|(mut c, old_rows)| {
        c.largest_change = largest_change(&old_rows, &rows);
        lines.push(format!(
            "calibration: refitted, {} → {} now in force",
            c.previous.as_deref().unwrap_or("none"),
            c.current
        ));
        if let Some(m) = &c.previous_model {
            lines.push(format!("  was {m}"));
        }
        lines.push(format!("  now {}", c.current_model));
        if let Some((plot, date, o, n)) = &c.largest_change {
            lines.push(format!(
                "  largest change of a plot's latest dry matter: {plot} on {date}, \
                 {o:.1} → {n:.1} g/m² ({:+.1})",
                n - o
            ));
        }
        c
    });
    let changes = flag_changes(&rows);
    let mut flag_lines = Vec::new();
    if changes.is_empty() {
        lines.push("flags: no plot on watch or alert".into());
    } else {
        flag_lines.push("flags:".to_string());
        for (r, prev, is_new) in &changes {
            flag_lines.push(format!(
                "  {:<10} {:<5} {} ({}{}): {}",
                r.plot_id,
                r.flag,
                r.week,
                if *is_new { "new, was " } else { "still; was " },
                prev,
                r.reason
            ));
        }
    }

    // 5. Reports.
    let reports = args
        .reports
        .clone()
        .unwrap_or_else(|| archive.dir().join("reports"));
    let report_index = match crate::report::render_all(&archive, &reports) {
        Ok(s) => {
            lines.push(format!("reports: {}", s.index.display()));
            Some(s.index)
        }
        Err(e) => {
            failures.push(format!("reports failed: {e}"));
            None
        }
    };

    for f in &failures {
        eprintln!("error: {f}");
    }
    if args.json {
        let flags: Vec<serde_json::Value> = changes
            .iter()
            .map(|(r, prev, is_new)| {
                serde_json::json!({
                    "plot_id": r.plot_id, "flag": r.flag, "week": r.week, "date": r.date,
                    "new": is_new, "previous": prev, "reason": r.reason,
                })
            })
            .collect();
        let js = serde_json::json!({
            "ingest": { "new": new, "already_archived": already, "failed": bad.len(),
                        "frames": frames, "errors": bad },
            "samples": imports.iter().map(|(file, r)| serde_json::json!({
                "file": file, "added": r.added, "unchanged": r.unchanged,
                "bags_ingested": r.bags_ingested,
            })).collect::<Vec<_>>(),
            "calibration_refit": refit,
            "estimate": estimate,
            "flags": flags,
            "reports": report_index,
            "failures": failures,
        });
        println!("{js}");
    } else {
        if ctx.verbosity != Verbosity::Quiet {
            for l in &lines {
                println!("{l}");
            }
        }
        for l in &flag_lines {
            println!("{l}");
        }
    }
    Ok(if failures.is_empty() {
        Outcome::Success
    } else {
        Outcome::SomeFailed
    })
}
