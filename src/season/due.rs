//! Estimating every due frame of an archive with the calibration in force: what `haulm
//! estimate`, `run-weekly` and `demo` run.

use std::collections::BTreeMap;

use super::SeasonParams;
use super::job::{self, EstimateSummary, RunParams};
use super::store::Provenance;
use crate::archive::Archive;
use crate::calibration::{self, calibration_in_force};
use crate::canopy::engine::PipelineEngine;
use crate::canopy::estimate::{DryMatterModel, SampledArea};
use crate::{Error, Result};

/// Where an estimate run reports while it works (the CLI prints and draws a bar).
pub trait Report {
    /// A routine line.
    fn info(&self, line: &str);
    /// A warning line (always shown).
    fn warn(&self, line: &str);
    /// Progress over `n` frames: the returned function is called once per finished frame;
    /// dropping it ends the progress display.
    fn frames(&self, n: u64, what: &str) -> Box<dyn Fn() + Sync + '_>;
}

/// The sampled areas per plot, masked from their sampling date (midnight UTC) on: each cut's
/// cell ([`calibration::stand::cell_in_field`]: the planting-grid cell its plants owned, round
/// its footprint, within the plot), the same area the stand model related the
/// sample's dry matter to. A footprint without a field-frame ring (its sample bag had no
/// GNSS pose) cannot be placed in the plot and is reported through `warn`, not silently
/// dropped.
///
/// # Errors
/// Archive errors; a sampling date out of range.
pub fn sampled_footprints(
    archive: &Archive,
    warn: &dyn Fn(&str),
) -> Result<BTreeMap<String, Vec<SampledArea>>> {
    let plants = calibration::store::plants_cut(archive)?;
    let polygons: BTreeMap<String, Vec<[f64; 2]>> = archive
        .plots()?
        .into_iter()
        .map(|p| (p.id, p.polygon_local))
        .collect();
    // The spacing the calibration in force inferred the plants counts with, else the
    // field's: a sample's cell is the one its stand share was measured over.
    let field_spacing = archive.plant_spacing()?;
    let spacing = calibration::store::current(archive)?
        .and_then(|v| v.stand)
        .map_or(field_spacing, |s| s.params.spacing_or(field_spacing));
    let mut out: BTreeMap<String, Vec<SampledArea>> = BTreeMap::new();
    for f in calibration::footprints(archive, None)? {
        let Some(ring) = f.ring_local else {
            warn(&format!(
                "warning: sample {} of plot {} has no georeferenced footprint; it is not \
                 masked from the plot's series",
                f.sample_id, f.plot_id
            ));
            continue;
        };
        let n = plants.get(&f.sample_id).copied().unwrap_or(1);
        let area = polygons
            .get(&f.plot_id)
            .and_then(|plot| {
                calibration::stand::cell_in_field(&f.ring_ground, &ring, n, &spacing, plot)
            })
            .unwrap_or(ring);
        let midnight = f
            .date
            .and_hms_opt(0, 0, 0)
            .and_then(|t| t.and_utc().timestamp_nanos_opt())
            .ok_or_else(|| Error::Other(format!("sample {}: date out of range", f.sample_id)))?;
        out.entry(f.plot_id).or_default().push(SampledArea {
            from_stamp_ns: midnight,
            polygon_en: area,
        });
    }
    Ok(out)
}

/// Estimate every due frame of the archive (or of one plot) with the calibration in force.
/// Used by `estimate`, `run-weekly` and `demo`.
///
/// # Errors
/// No calibration yet; archive errors.
pub fn estimate_due(
    report: &dyn Report,
    archive: &Archive,
    plot: Option<&str>,
) -> Result<EstimateSummary> {
    estimate_due_with(report, archive, plot, &SeasonParams::default())
}

/// [`estimate_due`] with season parameters of the caller's.
///
/// # Errors
/// No calibration yet; archive errors.
pub fn estimate_due_with(
    report: &dyn Report,
    archive: &Archive,
    plot: Option<&str>,
    season: &SeasonParams,
) -> Result<EstimateSummary> {
    let cal = calibration_in_force(archive)?.ok_or_else(|| Error::Archive {
        path: archive.db_path(),
        reason: "no calibration yet: import destructive samples (`haulm samples import`) and \
                 run `haulm calibrate` first"
            .into(),
    })?;
    report.info(&format!(
        "calibration {}: {}",
        cal.version(),
        cal.model_note
    ));
    if let Some(w) = &cal.warning {
        report.warn(w);
    }
    let pipeline = cal.pipeline.clone();
    pipeline.validate()?;
    let mut season = season.clone();
    // The field's plant spacing sets the plants per m² and the row spacing unless the
    // parameters give them; the provenance records the values, so a changed spacing
    // re-estimates the season.
    if season.estimate.plants_per_m2.is_none() || season.estimate.row_spacing_m.is_none() {
        let spacing = archive.plant_spacing()?;
        let e = &mut season.estimate;
        e.plants_per_m2 = e.plants_per_m2.or(Some(spacing.plants_per_m2()));
        e.row_spacing_m = e.row_spacing_m.or(Some(spacing.between_rows_m));
    }
    let mut prov = Provenance::new(
        &RunParams {
            pipeline: &pipeline,
            season: &season,
        },
        &cal.version(),
    )?;
    let run = archive.begin_run(
        "estimate",
        &serde_json::json!({
            "plot": plot,
            "calibration_version": prov.calibration_version,
            "params_fingerprint": prov.params_fingerprint,
        })
        .to_string(),
    )?;
    prov.run_id = Some(run);
    let result = (|| {
        let sampled = sampled_footprints(archive, &|w| report.warn(w))?;
        let plan = job::plan(archive, &prov, plot, &sampled)?;
        let tick = report.frames(plan.frames() as u64, "estimate");
        let engine = PipelineEngine { params: pipeline };
        let summary = job::run_estimates(
            archive,
            &plan,
            &job::Estimator {
                engine: &engine,
                model: &cal,
                params: &season,
                prov: &prov,
            },
            &*tick,
            None,
        );
        drop(tick);
        summary
    })();
    let outcome = match &result {
        Ok(s) if s.rejected == 0 => "ok".to_string(),
        Ok(s) => format!("{} of {} frames rejected", s.rejected, s.estimated),
        Err(e) => format!("error: {e}"),
    };
    archive.finish_run(run, &outcome)?;
    result
}

/// The summary in words (a few lines).
pub fn summary_lines(s: &EstimateSummary) -> Vec<String> {
    let mut out = vec![format!(
        "estimate: {} frames estimated ({} accepted, {} rejected), {} already done; \
         calibration {}, parameters {}",
        s.estimated,
        s.accepted,
        s.rejected,
        s.already_done,
        s.calibration_version,
        s.params_fingerprint
    )];
    if s.gnss_aligned > 0 {
        out.push(format!(
            "  {} accepted on GNSS alignment alone (too little soil for the ICP; see `haulm \
             season -v`)",
            s.gnss_aligned
        ));
    }
    if s.refixed > 0 {
        out.push(format!(
            "  {} weeks placed along the row by GNSS registered again from their reference's \
             fix corrected by the plot's other weeks",
            s.refixed
        ));
    }
    if s.masked_drives > 0 {
        out.push(format!(
            "  {} drives show static robot parts (unchanged across frames metres apart), left \
             out of their frames",
            s.masked_drives
        ));
    }
    for (kind, n) in &s.rejections {
        out.push(format!("  rejected, {}: {n}", kind.replace('_', " ")));
    }
    out
}
