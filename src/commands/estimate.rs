//! `haulm estimate [--plot ID] [--json]`: estimate dry matter for every weekly frame that has
//! no estimate under the current calibration version and parameters (issue 6).
//!
//! Incremental: a second run with nothing new does nothing. A new calibration version (or
//! new parameters, or a new reference) makes every affected frame due again; the old rows
//! stay, traceable. Frames run in parallel (rayon, `--threads`); each plot's reference is
//! prepared once. Exit 1 when any frame estimated by this run was rejected (each reason is
//! counted in the summary and stored with the frame).

use std::collections::BTreeMap;

use clap::Args;

use super::init::ARCHIVE_NOTE;
use super::{Context, Outcome};
use crate::archive::Archive;
use crate::pipeline::{PipelineParams, SegmentParams};
use crate::season::SeasonParams;
use crate::season::engine::PipelineEngine;
use crate::season::estimate::{DmPrediction, DryMatterModel, SampledArea};
use crate::season::job::{self, EstimateSummary, RunParams};
use crate::season::store::Provenance;
use crate::{Error, Result};

/// Arguments of `haulm estimate`.
#[derive(Debug, Args)]
#[command(after_help = ARCHIVE_NOTE)]
pub struct EstimateArgs {
    /// Only this plot.
    #[arg(long, value_name = "ID")]
    pub plot: Option<String>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The calibration in force: the model, and the segmentation its volumes were measured with.
pub struct CalibrationInForce {
    /// Volume → dry matter.
    pub model: Box<dyn DryMatterModel>,
    /// ΔExGR_th, C_th, small clusters, as the calibration chose them.
    pub segment: SegmentParams,
}

impl DryMatterModel for CalibrationInForce {
    fn version(&self) -> String {
        self.model.version()
    }
    fn predict(&self, volume_l: f64, plants: f64) -> Result<DmPrediction> {
        self.model.predict(volume_l, plants)
    }
}

/// The current calibration version of the archive.
///
/// TEMPORARY until the calibration module lands on main: it then becomes
/// `crate::calibration::current(archive)` mapped onto [`CalibrationInForce`] (its
/// `predict_plot` and chosen `Candidate`).
pub fn calibration_in_force(archive: &Archive) -> Result<Option<CalibrationInForce>> {
    let _ = archive;
    Ok(None)
}

/// The sampled footprints per plot, masked from their sampling date on.
///
/// TEMPORARY until the calibration module lands on main: it then becomes
/// `crate::calibration::footprints(archive)` grouped by plot.
pub fn sampled_footprints(archive: &Archive) -> Result<BTreeMap<String, Vec<SampledArea>>> {
    let _ = archive;
    Ok(BTreeMap::new())
}

/// Estimate every due frame of the archive (or of one plot) with the calibration in force.
/// Used by `estimate` and `run-weekly`.
///
/// # Errors
/// No calibration yet; archive errors.
pub fn estimate_due(
    ctx: &Context,
    archive: &Archive,
    plot: Option<&str>,
) -> Result<EstimateSummary> {
    let cal = calibration_in_force(archive)?.ok_or_else(|| Error::Archive {
        path: archive.db_path(),
        reason: "no calibration yet: import destructive samples (`haulm samples import`) and \
                 run `haulm calibrate` first"
            .into(),
    })?;
    let pipeline = PipelineParams {
        segment: cal.segment.clone(),
        ..PipelineParams::default()
    };
    pipeline.validate()?;
    let season = SeasonParams::default();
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
        let sampled = sampled_footprints(archive)?;
        let plan = job::plan(archive, &prov, plot, &sampled)?;
        let bar = ctx.progress(plan.frames() as u64, "estimate");
        let tick = || bar.inc(1);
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
            &tick,
            None,
        );
        bar.finish_and_clear();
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
    for (kind, n) in &s.rejections {
        out.push(format!("  rejected, {}: {n}", kind.replace('_', " ")));
    }
    out
}

/// Run `haulm estimate`.
pub fn run(ctx: &Context, args: EstimateArgs) -> Result<Outcome> {
    let archive = Archive::open(&ctx.archive_dir)?;
    let s = estimate_due(ctx, &archive, args.plot.as_deref())?;
    if args.json {
        let text = serde_json::to_string_pretty(&s)
            .map_err(|e| Error::Other(format!("cannot encode the summary: {e}")))?;
        println!("{text}");
    } else {
        for line in summary_lines(&s) {
            ctx.info(line);
        }
    }
    Ok(if s.rejected == 0 {
        Outcome::Success
    } else {
        Outcome::SomeFailed
    })
}
