//! `haulm run-weekly PATH...`: what cron runs after each drive — ingest the new bags,
//! estimate every due frame, render the reports, and print a one-screen summary fit for an
//! e-mail (which plots moved to watch or alert this week).
//!
//! The summary goes to stdout (with `-q`, only when something failed). Exit 0 when
//! everything went well; 1 when any bag failed to ingest or any frame estimated
//! in this run was rejected (all named in the summary). Running it twice on the same bags
//! changes nothing: the bags are archived already and every frame has its estimate.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::Args;

use super::estimate::{calibration_in_force, estimate_due, summary_lines};
use super::ingest::{collect_bags, ingest_file};
use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome, Verbosity};
use crate::Result;
use crate::archive::{Archive, BagKind};
use crate::season::estimate::DryMatterModel as _;
use crate::season::job::season_rows;
use crate::season::{Flag, SeasonParams, SeasonRow};

/// Arguments of `haulm run-weekly`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct RunWeeklyArgs {
    /// The new weekly bags, or directories searched recursively for `*.mcap`.
    #[arg(required = true, value_name = "PATH")]
    pub paths: Vec<PathBuf>,
    /// Where the reports go [default: <archive>/reports].
    #[arg(long, value_name = "DIR")]
    pub reports: Option<PathBuf>,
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
    let mut failed = false;
    let mut lines: Vec<String> = Vec::new();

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
    for e in &bad {
        lines.push(format!("  failed: {e}"));
    }
    failed |= !bad.is_empty();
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
    match estimate_due(ctx, &archive, None) {
        Ok(s) => {
            failed |= s.rejected > 0;
            lines.extend(summary_lines(&s));
        }
        Err(e) => {
            failed = true;
            lines.push(format!("estimate failed: {e}"));
        }
    }

    // 3. Flags of the latest week.
    let version = calibration_in_force(&archive)?.map(|c| c.version());
    let rows = season_rows(&archive, version.as_deref(), &SeasonParams::default(), None)?;
    let changes = flag_changes(&rows);
    if changes.is_empty() {
        lines.push("flags: no plot on watch or alert".into());
    } else {
        lines.push("flags:".into());
        for (r, prev, is_new) in &changes {
            lines.push(format!(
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
    lines.push(render_reports(&archive, &reports).unwrap_or_else(|e| {
        failed = true;
        format!("reports failed: {e}")
    }));

    // The summary is the job's result (cron mails stdout); `-q` silences it only when all
    // went well.
    if failed || ctx.verbosity != Verbosity::Quiet {
        for l in &lines {
            println!("{l}");
        }
    }
    Ok(if failed {
        Outcome::SomeFailed
    } else {
        Outcome::Success
    })
}

/// Render the HTML reports.
fn render_reports(archive: &Archive, out: &std::path::Path) -> Result<String> {
    let s = crate::report::render_all(archive, out)?;
    Ok(format!("reports: {}", s.index.display()))
}
