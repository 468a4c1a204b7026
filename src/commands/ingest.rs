//! `haulm ingest [--reference] PATH...`: archive bags, files or directories (recursively:
//! `*.mcap` files, `*.db3` files, and rosbag2 bag folders, each one bag however many
//! storage files it holds). Each bag is one transaction; a failed bag is named on stderr, leaves nothing
//! behind, and the others go on (exit 3 at the end if any failed, 1 if all did).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

use super::bag_opts::BagOptions;
use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::{Archive, BagKind, IngestReport};
use crate::bag::{ReadOptions, Topics};
use crate::{Error, Result};

/// Arguments of `haulm ingest`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct IngestArgs {
    /// Bags (`.mcap`, `.db3`, rosbag2 bag folders), or directories searched recursively
    /// for them.
    #[arg(required = true, value_name = "PATH")]
    pub paths: Vec<PathBuf>,
    /// These are bare-soil reference drives: each plot's best frame (most valid depth,
    /// closest to the plot centre) becomes its current reference (older ones are kept).
    #[arg(long)]
    pub reference: bool,
    /// Print the summary as JSON on stdout (failures still go to stderr).
    #[arg(long)]
    pub json: bool,
    /// Topics and intrinsics source of the bags.
    #[command(flatten)]
    pub bag: BagOptions,
}

/// Every bag under `paths` (files as given, directories recursively, sorted), skipping
/// the archive's own store: `*.mcap` and `*.db3` files, and rosbag2 bag folders (a folder
/// with `metadata.yaml`, or with `*.db3` files, is one bag and is not searched further).
/// Paths that do not exist come back as errors.
pub fn collect_bags(paths: &[PathBuf], archive_dir: &Path) -> Vec<Result<PathBuf>> {
    let store = std::fs::canonicalize(archive_dir.join("bags")).ok();
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() && crate::bag::rosbag2::is_bag_folder(p) {
            out.push(Ok(p.clone()));
        } else if p.is_dir() {
            let mut found = Vec::new();
            walk(p, store.as_deref(), &mut found, &mut out);
            found.sort();
            out.extend(found.into_iter().map(Ok));
        } else if p.exists() {
            out.push(Ok(p.clone()));
        } else {
            out.push(Err(Error::io(
                p,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
            )));
        }
    }
    out
}

fn walk(
    dir: &Path,
    skip: Option<&Path>,
    found: &mut Vec<PathBuf>,
    errs: &mut Vec<Result<PathBuf>>,
) {
    if skip.is_some() && std::fs::canonicalize(dir).ok().as_deref() == skip {
        return;
    }
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return errs.push(Err(Error::io(dir, e))),
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(ft) = entry.file_type() else { continue };
        if ft.is_dir() && crate::bag::rosbag2::is_bag_folder(&path) {
            found.push(path);
        } else if ft.is_dir() {
            walk(&path, skip, found, errs);
        } else if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap") || e.eq_ignore_ascii_case("db3"))
        {
            found.push(path);
        }
    }
}

/// Ingest one bag with the default bag reader options.
pub fn ingest_file(archive: &mut Archive, path: &Path, kind: BagKind) -> Result<IngestReport> {
    archive.ingest(path, kind, &ReadOptions::default())
}

/// What ingesting a set of paths did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct IngestSummary {
    /// Bags added.
    pub new: usize,
    /// Bags that were archived already.
    pub already_archived: usize,
    /// Bags (or paths) that failed, each named on stderr.
    pub failed: usize,
    /// Frames added.
    pub frames: usize,
    /// Frames added over no plot.
    pub unassigned: usize,
    /// Frames added per plot.
    pub frames_per_plot: BTreeMap<String, usize>,
}

impl IngestSummary {
    /// The one-line summary printed at the end.
    pub fn line(&self) -> String {
        format!(
            "ingest: {} new, {} already archived, {} failed; {} frames ({} over no plot)",
            self.new, self.already_archived, self.failed, self.frames, self.unassigned
        )
    }

    /// The run-log outcome: `ok` or `N of M failed`.
    pub fn outcome(&self) -> String {
        if self.failed == 0 {
            "ok".to_string()
        } else {
            format!(
                "{} of {} failed",
                self.failed,
                self.new + self.already_archived + self.failed
            )
        }
    }
}

/// Ingest every bag under `paths` into `archive`, one transaction each, with a progress bar;
/// name each failure on stderr and go on. For `haulm ingest` and the weekly job.
pub fn ingest_paths(
    ctx: &Context,
    archive: &mut Archive,
    paths: &[PathBuf],
    kind: BagKind,
    opts: &ReadOptions,
) -> IngestSummary {
    let bags = collect_bags(paths, archive.dir());
    if bags.is_empty() {
        ctx.info("ingest: no bags (*.mcap, *.db3, rosbag2 folders) under the given paths");
    }
    let bar = ctx.progress(bags.len() as u64, "ingest");
    let mut sum = IngestSummary::default();
    for bag in bags {
        let result = bag.and_then(|p| archive.ingest(&p, kind, opts).map(|r| (p, r)));
        match result {
            Ok((p, r)) if r.already_archived => {
                sum.already_archived += 1;
                let note = match r.kind {
                    Some(k) if k != kind => format!(" (as {k}; not re-marked as {kind})"),
                    _ => String::new(),
                };
                bar.suspend(|| ctx.info(format!("{}: already archived{note}", p.display())));
            }
            Ok((p, r)) => {
                sum.new += 1;
                sum.frames += r.frames;
                sum.unassigned += r.unassigned;
                for (k, v) in &r.frames_per_plot {
                    *sum.frames_per_plot.entry(k.clone()).or_insert(0) += v;
                }
                bar.suspend(|| {
                    ctx.detail(format!(
                        "{}: {} frames, {} over no plot{}",
                        p.display(),
                        r.frames,
                        r.unassigned,
                        if r.references_set.is_empty() {
                            String::new()
                        } else {
                            format!("; reference for {}", r.references_set.join(", "))
                        }
                    ))
                });
            }
            Err(e) => {
                sum.failed += 1;
                bar.suspend(|| eprintln!("error: {e}"));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    sum
}

/// Run `haulm ingest`.
pub fn run(ctx: &Context, args: IngestArgs) -> Result<Outcome> {
    let mut archive = Archive::open(&ctx.archive_dir)?;
    let kind = if args.reference {
        BagKind::Reference
    } else {
        BagKind::Weekly
    };
    let opts = args.bag.read_options(Topics::default());
    let params = serde_json::json!({
        "paths": args.paths, "kind": kind.as_str(), "topics": opts.topics,
        "intrinsics": format!("{:?}", opts.intrinsics),
    });
    let run = archive.begin_run("ingest", &params.to_string())?;
    let sum = ingest_paths(ctx, &mut archive, &args.paths, kind, &opts);
    archive.finish_run(run, &sum.outcome())?;
    if args.json {
        let s = serde_json::to_string(&sum)
            .map_err(|e| Error::Other(format!("cannot print JSON: {e}")))?;
        println!("{s}");
    } else {
        ctx.info(sum.line());
        for (plot, n) in &sum.frames_per_plot {
            ctx.info(format!("  {plot}: {n} frames"));
        }
    }
    Ok(if sum.failed == 0 {
        Outcome::Success
    } else if sum.new + sum.already_archived == 0 {
        Outcome::AllFailed
    } else {
        Outcome::SomeFailed
    })
}
