//! The season directory's files: bags in stamp order, `plots.geojson` and the sample
//! sheets.

use std::path::Path;

use super::config::SamplingParams;
use super::plots::{ROLE_SAMPLING, polygon};
use super::world::World;
use crate::bag::Topics;
use crate::bag::write::{BagWriter, ColorEncoding, Fix};
use crate::frame::Frame;
use crate::sim::truth::SampleTruth;
use crate::{Error, Result};

/// Write one bag: every fix and frame in stamp order.
pub(super) fn write_bag(
    path: &Path,
    frames: &[Frame],
    fixes: &[(i64, Fix)],
    color: ColorEncoding,
) -> Result<u64> {
    let mut w = BagWriter::create(path, &Topics::default())?;
    let mut fi = 0;
    for f in frames {
        while fi < fixes.len() && fixes[fi].0 <= f.stamp_ns {
            w.write_fix(fixes[fi].0, &fixes[fi].1)?;
            fi += 1;
        }
        w.write_frame(f, color)?;
    }
    for (t, fx) in &fixes[fi..] {
        w.write_fix(*t, fx)?;
    }
    w.finish()?;
    Ok(std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len())
}

pub(super) fn create_dir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
}

/// The technicians' sheet for `samples` (scan paths relative to `samples/`), with or
/// without the optional `plants` column.
pub(super) fn samples_sheet(samples: &[SampleTruth], plants_column: bool) -> String {
    let mut csv = String::from(
        "sample_id,plot_id,date,fresh_weight_g,dry_weight_g,before_scan,after_scan,split",
    );
    csv.push_str(if plants_column { ",plants\n" } else { "\n" });
    for t in samples {
        csv.push_str(&format!(
            "{},{},{},{:.1},{:.1},{},{},{}",
            t.sample_id,
            t.plot_id,
            t.date,
            t.removed_fresh_g,
            t.removed_dm_g,
            t.before_scan.trim_start_matches("samples/"),
            t.after_scan.trim_start_matches("samples/"),
            t.split,
        ));
        if plants_column {
            csv.push_str(&format!(",{}", t.plants_removed));
        }
        csv.push('\n');
    }
    csv
}

/// Write `samples/samples.csv` and, with [`SamplingParams::per_date_sheets`], one sheet per
/// date; return the samples' dates in order, each once.
pub(super) fn write_sheets(
    sample_dir: &Path,
    samples: &[SampleTruth],
    sampling: &SamplingParams,
) -> Result<Vec<String>> {
    let plants_col = sampling.plants_column;
    let csv_path = sample_dir.join("samples.csv");
    std::fs::write(&csv_path, samples_sheet(samples, plants_col))
        .map_err(|e| Error::io(&csv_path, e))?;
    let mut sheet_dates: Vec<String> = samples.iter().map(|s| s.date.clone()).collect();
    sheet_dates.dedup();
    if sampling.per_date_sheets {
        for date in &sheet_dates {
            let mine: Vec<SampleTruth> = samples
                .iter()
                .filter(|s| s.date == *date)
                .cloned()
                .collect();
            let path = sample_dir.join(format!("samples-{date}.csv"));
            std::fs::write(&path, samples_sheet(&mine, plants_col))
                .map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(sheet_dates)
}

pub(super) fn write_geojson(path: &Path, world: &World) -> Result<()> {
    let features: Vec<serde_json::Value> = world
        .plots
        .iter()
        .map(|p| {
            let (_, mut ll) = polygon(world, p);
            ll.push(ll[0]);
            // Monitored plots carry only their id (haulm's default role); sampling plots say
            // what they are.
            let props = if p.index < world.monitored {
                serde_json::json!({ "plot_id": world.plot_name(p.index) })
            } else {
                serde_json::json!({ "plot_id": world.plot_name(p.index), "role": ROLE_SAMPLING })
            };
            serde_json::json!({
                "type": "Feature",
                "properties": props,
                "geometry": { "type": "Polygon", "coordinates": [ll] },
            })
        })
        .collect();
    let fc = serde_json::json!({ "type": "FeatureCollection", "features": features });
    let text = serde_json::to_string_pretty(&fc).map_err(|e| Error::Other(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
