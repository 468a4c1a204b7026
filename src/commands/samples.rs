//! `haulm samples`: import the technicians' destructive-sample sheets, list what is stored.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::{Context, Outcome};
use crate::archive::{Archive, BagKind};
use crate::bag::read::ReadOptions;
use crate::bag::rosbag2::{self, BagPath};
use crate::calibration::samples::{self, REQUIRED};
use crate::calibration::store::{self, NewSample};
use crate::{Error, Result};

/// Arguments of `haulm samples`.
#[derive(Debug, Args)]
pub struct SamplesArgs {
    /// What to do.
    #[command(subcommand)]
    pub action: SamplesAction,
}

/// `haulm samples import|list`.
#[derive(Debug, Subcommand)]
pub enum SamplesAction {
    /// Import a sample sheet (CSV with `,` `;` or tab, or .xlsx/.xls/.ods): sample_id,
    /// plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan[,split][,note]
    /// [,plants]; scan paths relative to the sheet, each an `.mcap`, a `.db3` or a rosbag2
    /// bag folder (stored as MCAP, as ingest does). The named
    /// bags are ingested (kind `sample`) if not archived yet. A sheet with any error imports
    /// nothing; re-importing the same rows changes nothing.
    Import {
        /// The sheet: CSV, .xlsx, .xls or .ods.
        file: PathBuf,
        /// Print the result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// List the stored samples.
    List {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Run `haulm samples`.
pub fn run(ctx: &Context, args: SamplesArgs) -> Result<Outcome> {
    match args.action {
        SamplesAction::Import { file, json } => import(ctx, &file, json),
        SamplesAction::List { json } => list(ctx, json),
    }
}

/// What importing one sheet did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct SheetImport {
    /// The sheet.
    pub file: String,
    /// Samples new to the archive.
    pub added: usize,
    /// Rows already stored with the same values.
    pub unchanged: usize,
    /// Bags the sheet named that were not archived yet.
    pub bags_ingested: usize,
}

fn import(ctx: &Context, file: &std::path::Path, json: bool) -> Result<Outcome> {
    let mut archive = Archive::open_existing(&ctx.archive_dir)?;
    let r = import_sheet(ctx, &mut archive, file)?;
    if json {
        let out = serde_json::to_string(&r)
            .map_err(|e| Error::Other(format!("cannot write JSON: {e}")))?;
        println!("{out}");
    } else {
        println!(
            "{}: {} samples added, {} unchanged, {} bags ingested",
            r.file, r.added, r.unchanged, r.bags_ingested
        );
    }
    Ok(Outcome::Success)
}

/// Import one sheet into `archive`: all its rows or, on any error, nothing (the error names
/// the file and each bad line). Used by `samples import` and `run-weekly`.
///
/// # Errors
/// The sheet's errors, conflicts with stored samples, bags that do not read, storage.
pub fn import_sheet(
    ctx: &Context,
    archive: &mut Archive,
    file: &std::path::Path,
) -> Result<SheetImport> {
    // 1. The sheet on its own: fields, duplicates, bag files.
    let rows = samples::read(file)?;

    // 2. Against the archive, before anything is written: plots, stored ids. The bags'
    //    hashes are needed to compare a re-imported row with the stored one.
    let mut sha: BTreeMap<PathBuf, String> = BTreeMap::new();
    for r in &rows {
        for p in [&r.before_scan, &r.after_scan] {
            if !sha.contains_key(p) {
                sha.insert(p.clone(), stored_sha256(&archive, p)?);
            }
        }
    }
    let header = samples::header(file)?;
    let col = |n: &str| samples::column_in(&header, n);
    let plants_in_sheet = col("plants") > 0;
    let new: Vec<NewSample<'_>> = rows
        .iter()
        .map(|r| NewSample {
            row: r,
            before_sha256: sha[&r.before_scan].clone(),
            after_sha256: sha[&r.after_scan].clone(),
            plants_in_sheet,
        })
        .collect();
    let errors = store::conflicts(archive.conn(), &new, col(REQUIRED[0]), col(REQUIRED[1]))?;
    if !errors.is_empty() {
        return Err(Error::input(file, samples::format_errors(&errors)));
    }

    // 3. The bags (each atomic in the archive; an already archived bag is a no-op), then every
    //    row in one transaction.
    let params = serde_json::json!({ "file": file.display().to_string() }).to_string();
    let run_id = archive.begin_run("samples import", &params)?;
    let result = (|| -> Result<(store::SampleCounts, usize)> {
        let mut ingested = 0;
        for (path, expected) in &sha {
            if archive.has_bag(expected)? {
                continue;
            }
            let rep = ingest_sample_bag(archive, path)?;
            ctx.detail(format!(
                "ingested {} ({} frames)",
                path.display(),
                rep.frames
            ));
            ingested += 1;
        }
        let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        let tx = archive.conn_mut().transaction()?;
        let counts =
            store::insert_samples(&tx, &new, &file.display().to_string(), Some(run_id), &now)?;
        tx.commit()?;
        Ok((counts, ingested))
    })();
    let outcome = if result.is_ok() { "success" } else { "error" };
    archive.finish_run(run_id, outcome)?;
    let (counts, bags) = result?;
    Ok(SheetImport {
        file: file.display().to_string(),
        added: counts.added,
        unchanged: counts.unchanged,
        bags_ingested: bags,
    })
}

/// The SHA-256 the archive stores the bag at `path` under: the file's own for MCAP, its
/// MCAP conversion's for a rosbag2 sqlite3 bag (the conversion is deterministic, so a
/// re-imported sheet finds its bags stored).
fn stored_sha256(archive: &Archive, path: &std::path::Path) -> Result<String> {
    match rosbag2::resolve(path)? {
        BagPath::Mcap(file) => Ok(crate::archive::store::sha256_file(&file)?.0),
        BagPath::Sqlite { bag, files } => {
            let dir = archive.tmp_dir();
            std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            let mcap = dir.join(format!("hash-{}.mcap", std::process::id()));
            let sha = crate::bag::convert::sqlite_to_mcap(&bag, &files, &mcap)
                .and_then(|_| crate::archive::store::sha256_file(&mcap));
            let _ = std::fs::remove_file(&mcap);
            Ok(sha?.0)
        }
    }
}

/// Ingest a sample bag through ingest's own path (MCAP as is, sqlite3 converted). Sample
/// drives may lack GNSS (the robot often stands still while the plants are cut), so frames
/// without a fix are kept rather than refused.
fn ingest_sample_bag(
    archive: &mut Archive,
    path: &std::path::Path,
) -> Result<crate::archive::IngestReport> {
    let opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    archive.ingest(path, BagKind::Sample, &opts)
}

fn list(ctx: &Context, json: bool) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let all = store::samples(archive.conn())?;
    if json {
        let s = serde_json::to_string_pretty(&all)
            .map_err(|e| Error::Other(format!("cannot write JSON: {e}")))?;
        println!("{s}");
        return Ok(Outcome::Success);
    }
    if all.is_empty() {
        ctx.info("no samples; import a sheet with `haulm samples import FILE.csv`");
        return Ok(Outcome::Success);
    }
    println!(
        "{:<12} {:<10} {:<10} {:>9} {:>9}  {:<5}  note",
        "sample", "plot", "date", "fresh_g", "dry_g", "split"
    );
    for s in &all {
        println!(
            "{:<12} {:<10} {:<10} {:>9.1} {:>9.1}  {:<5}  {}",
            s.sample_id,
            s.plot_id,
            s.date,
            s.fresh_weight_g,
            s.dry_weight_g,
            s.split.map_or("-", |r| r.as_str()),
            s.note.as_deref().unwrap_or("")
        );
    }
    Ok(Outcome::Success)
}
