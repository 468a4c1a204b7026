//! Importing a destructive-sample sheet: check it on its own and against the archive, then
//! ingest the bags it names and store every row — all of it or, on any error, nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::samples::{self, REQUIRED};
use super::store::{self, NewSample};
use crate::archive::ingest::FrameMeta;
use crate::archive::{Archive, BagKind};
use crate::bag::read::{ReadOptions, for_each_frame};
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

/// Ingest a sample bag. Sample drives may lack GNSS (the robot often stands still while the
/// plants are cut), so frames without a fix are kept rather than refused.
fn ingest_sample_bag(archive: &mut Archive, path: &Path) -> Result<crate::archive::IngestReport> {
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
