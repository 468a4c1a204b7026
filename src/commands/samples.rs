//! `haulm samples`: import the technicians' destructive-sample sheets, list what is stored.

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::{Context, Outcome};
use crate::archive::ingest::FrameMeta;
use crate::archive::{Archive, BagKind};
use crate::bag::read::{ReadOptions, for_each_frame};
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
    /// [,plants]; scan paths relative to the sheet. The named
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

fn import(ctx: &Context, file: &std::path::Path, json: bool) -> Result<Outcome> {
    // 1. The sheet on its own: fields, duplicates, bag files.
    let rows = samples::read(file)?;
    let mut archive = Archive::open_existing(&ctx.archive_dir)?;

    // 2. Against the archive, before anything is written: plots, stored ids. The bags'
    //    hashes are needed to compare a re-imported row with the stored one.
    let mut sha: BTreeMap<PathBuf, String> = BTreeMap::new();
    for r in &rows {
        for p in [&r.before_scan, &r.after_scan] {
            if !sha.contains_key(p) {
                let (h, _) = crate::archive::store::sha256_file(p)?;
                sha.insert(p.clone(), h);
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
    let errors = store::conflicts(&archive, &new, col(REQUIRED[0]), col(REQUIRED[1]))?;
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
            let rep = ingest_sample_bag(&mut archive, path)?;
            ctx.detail(format!(
                "ingested {} ({} frames)",
                path.display(),
                rep.frames
            ));
            ingested += 1;
        }
        let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        let counts = store::import_samples(
            &mut archive,
            &new,
            &file.display().to_string(),
            Some(run_id),
            &now,
        )?;
        Ok((counts, ingested))
    })();
    let outcome = if result.is_ok() { "success" } else { "error" };
    archive.finish_run(run_id, outcome)?;
    let (counts, bags) = result?;
    if json {
        let out = serde_json::json!({
            "file": file.display().to_string(),
            "added": counts.added,
            "unchanged": counts.unchanged,
            "bags_ingested": bags,
        });
        println!("{out}");
    } else {
        println!(
            "{}: {} samples added, {} unchanged, {} bags ingested",
            file.display(),
            counts.added,
            counts.unchanged,
            bags
        );
    }
    Ok(Outcome::Success)
}

/// Ingest a sample bag. Sample drives may lack GNSS (the robot often stands still while the
/// plants are cut), so frames without a fix are kept rather than refused.
fn ingest_sample_bag(
    archive: &mut Archive,
    path: &std::path::Path,
) -> Result<crate::archive::IngestReport> {
    let opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    let topics = serde_json::to_string(&opts.topics)
        .map_err(|e| Error::Other(format!("cannot record the topics: {e}")))?;
    archive.ingest_with(path, BagKind::Sample, &topics, |sink| {
        for_each_frame(path, &opts, |f| sink(FrameMeta::of(&f))).map(|_| ())
    })
}

fn list(ctx: &Context, json: bool) -> Result<Outcome> {
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let all = store::samples(&archive)?;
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
