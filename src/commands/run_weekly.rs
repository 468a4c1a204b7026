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
//! So `haulm -q run-weekly` is silent on a quiet week and speaks up when a plot is flagged
//! or something failed. `--json` prints one JSON object on stdout instead of the summary
//! (failures still go to stderr too). Exit 0 when everything went well; 3 when the job
//! ran but a bag failed to ingest or a frame estimated in this run was rejected; 1 when it
//! could not run at all. Running it twice on the same bags changes nothing: the bags are
//! archived already and every frame has its estimate.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::Args;

use super::ingest::{collect_bags, ingest_file};
use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome, Verbosity};
use crate::Result;
use crate::archive::{Archive, BagKind};
use crate::calibration::calibration_in_force;
use crate::season::due::{estimate_due, summary_lines};
use crate::season::estimate::DryMatterModel as _;
use crate::season::job::season_rows;
use crate::season::{Flag, SeasonParams, SeasonRow};

/// Arguments of `haulm run-weekly`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct RunWeeklyArgs {
    /// The new weekly bags (`.mcap`, `.db3`, rosbag2 folders), or directories searched
    /// recursively for them.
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

/// Run `haulm run-weekly`.
pub fn run(ctx: &Context, args: RunWeeklyArgs) -> Result<Outcome> {
    let mut archive = Archive::open(&ctx.archive_dir)?;
    // routine lines (stdout unless -q), flag lines (stdout always), failures (stderr always)
    let mut lines: Vec<String> = Vec::new();
    let mut failures: Vec<String> = Vec::new();

    // 1. Ingest.
    let bags = collect_bags(&args.paths, archive.dir());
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

    // 2. Estimate.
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

    // 3. Flags of the latest week.
    let version = calibration_in_force(&archive)?.map(|c| c.version());
    let rows = season_rows(&archive, version.as_deref(), &SeasonParams::default(), None)?;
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

    // 4. Reports.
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
