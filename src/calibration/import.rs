//! Importing a destructive-sample sheet: check it on its own and against the archive, then
//! ingest the bags it names and store every row — all of it or, on any error, nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::samples::{self, REQUIRED};
use super::store::{self, NewSample};
use crate::archive::{Archive, BagKind};
use crate::bag::read::ReadOptions;
use crate::bag::rosbag2::{self, BagPath};
use crate::{Error, Result};

/// What importing a sheet did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SheetImport {
    /// New samples.
    pub added: usize,
    /// Samples already stored with the same values.
    pub unchanged: usize,
    /// Sample bags ingested now (the others were archived already).
    pub bags_ingested: usize,
}

/// Import the sheet `file` into `archive`; `detail` hears each bag ingested.
///
/// # Errors
/// The sheet's errors (all rows named, nothing stored), a bag's, the archive's.
pub fn import_sheet(
    archive: &mut Archive,
    file: &Path,
    detail: &dyn Fn(&str),
) -> Result<SheetImport> {
    // 1. The sheet on its own: fields, duplicates, bag files.
    let rows = samples::read(file)?;

    // 2. Against the archive, before anything is written: plots, stored ids. The bags'
    //    hashes are needed to compare a re-imported row with the stored one.
    let mut sha: BTreeMap<PathBuf, String> = BTreeMap::new();
    for r in &rows {
        for p in [&r.before_scan, &r.after_scan] {
            if !sha.contains_key(p) {
                sha.insert(p.clone(), stored_sha256(archive, p)?);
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
    let errors = store::conflicts(archive, &new, col(REQUIRED[0]), col(REQUIRED[1]))?;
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
            detail(&format!(
                "ingested {} ({} frames)",
                path.display(),
                rep.frames
            ));
            ingested += 1;
        }
        let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        let counts = store::import_samples(
            archive,
            &new,
            &file.display().to_string(),
            Some(run_id),
            &now,
        )?;
        Ok((counts, ingested))
    })();
    let outcome = if result.is_ok() { "success" } else { "error" };
    archive.finish_run(run_id, outcome)?;
    let (counts, bags_ingested) = result?;
    Ok(SheetImport {
        added: counts.added,
        unchanged: counts.unchanged,
        bags_ingested,
    })
}

/// The SHA-256 the archive stores the bag at `path` under: the file's own for MCAP, its
/// MCAP conversion's for a rosbag2 sqlite3 bag (the conversion is deterministic, so a
/// re-imported sheet finds its bags stored).
fn stored_sha256(archive: &Archive, path: &Path) -> Result<String> {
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
fn ingest_sample_bag(archive: &mut Archive, path: &Path) -> Result<crate::archive::IngestReport> {
    let opts = ReadOptions {
        require_gnss: false,
        ..ReadOptions::default()
    };
    archive.ingest(path, BagKind::Sample, &opts)
}
