//! `haulm samples`: import the technicians' destructive-sample sheets, list what is stored.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::{Context, Outcome};
use crate::archive::Archive;
use crate::calibration::import::import_sheet;
use crate::calibration::store;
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
    let mut archive = Archive::open_existing(&ctx.archive_dir)?;
    let r = import_sheet(&mut archive, file, &|m| ctx.detail(m))?;
    if json {
        let out = serde_json::json!({
            "file": file.display().to_string(),
            "added": r.added,
            "unchanged": r.unchanged,
            "bags_ingested": r.bags_ingested,
        });
        println!("{out}");
    } else {
        println!(
            "{}: {} samples added, {} unchanged, {} bags ingested",
            file.display(),
            r.added,
            r.unchanged,
            r.bags_ingested
        );
    }
    Ok(Outcome::Success)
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
