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
use crate::calibration::measure::segment_params;
use crate::calibration::search::Selection;
use crate::calibration::stand::StandFit;
use crate::calibration::{self, CalibrationVersion};
use crate::pipeline::PipelineParams;
use crate::season::SeasonParams;
use crate::season::engine::PipelineEngine;
use crate::season::estimate::{DmPrediction, DryMatterModel, EstimateParams, SampledArea};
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
    /// How season pairs are registered: `fused` (GNSS, heading and soil geometry, each
    /// where it observes; the default) or `icp-gated` (the earlier ICP-only method with
    /// trust gates and a GNSS fallback, for comparison).
    #[arg(long, value_name = "METHOD", default_value = "fused", value_parser = ["fused", "icp-gated"])]
    pub registration: String,
}

/// The calibration in force: the model, and the pipeline its volumes were measured with.
pub struct CalibrationInForce {
    /// Volume → dry matter.
    pub model: Box<dyn DryMatterModel>,
    /// The version's pipeline parameters with the segmentation its plot model was fitted
    /// with: the stand model's (the report's segmentation by default), or, for a version
    /// without one, the removal search's choice.
    pub pipeline: PipelineParams,
    /// Which model converts plots, in words (for the summary).
    pub model_note: String,
}

impl DryMatterModel for CalibrationInForce {
    fn version(&self) -> String {
        self.model.version()
    }
    fn predict(&self, volume_l: f64, plants: f64) -> Result<DmPrediction> {
        self.model.predict(volume_l, plants)
    }
}

fn prediction(p: calibration::Prediction) -> DmPrediction {
    DmPrediction {
        dm_g: p.dm_g,
        low_g: p.low_g,
        high_g: p.high_g,
        extrapolated: p.extrapolated,
    }
}

/// A stored version's stand ratio ([`calibration::stand`]): litres of standing canopy → g.
struct StandModel {
    version: i64,
    fit: StandFit,
}

impl DryMatterModel for StandModel {
    fn version(&self) -> String {
        format!("v{}", self.version)
    }
    fn predict(&self, volume_l: f64, plants: f64) -> Result<DmPrediction> {
        self.fit.predict(volume_l, plants).map(prediction)
    }
}

/// A stored version's removal line applied per plant ([`calibration::apply`]): the fallback
/// for versions without a stand model.
struct RemovalModel(CalibrationVersion);

impl DryMatterModel for RemovalModel {
    fn version(&self) -> String {
        format!("v{}", self.0.version)
    }
    fn predict(&self, volume_l: f64, plants: f64) -> Result<DmPrediction> {
        calibration::predict_plot(&self.0, volume_l, plants).map(prediction)
    }
}

/// The current calibration version of the archive as the season applies it: its stand
/// ratio when it has one, else its removal line per plant (with the segmentation it chose),
/// on the pipeline parameters the version's volumes were measured with.
pub fn calibration_in_force(archive: &Archive) -> Result<Option<CalibrationInForce>> {
    let Some(version) = calibration::current(archive)? else {
        return Ok(None);
    };
    let mut pipeline: PipelineParams =
        serde_json::from_value(version.pipeline.clone()).map_err(|e| {
            Error::Calibration(format!(
                "calibration version {}: its pipeline parameters are unreadable: {e}",
                version.version
            ))
        })?;
    if let Some(stand) = &version.stand
        && let Some(fit) = &stand.fit
    {
        pipeline.segment = stand.segment.clone();
        let model_note = format!(
            "stand ratio {:.3} ± {:.3} g/L on {} samples",
            fit.ratio_g_per_l, fit.se_ratio_g_per_l, fit.n
        );
        return Ok(Some(CalibrationInForce {
            model: Box::new(StandModel {
                version: version.version,
                fit: fit.clone(),
            }),
            pipeline,
            model_note,
        }));
    }
    let why = version
        .stand
        .as_ref()
        .and_then(|s| s.reason.clone())
        .unwrap_or_else(|| "the version predates stand models".into());
    let chosen = version.calibration.params;
    pipeline.segment = segment_params(
        &pipeline.segment,
        chosen.exgr_th,
        &Selection {
            c_th: chosen.c_th,
            small_clusters: chosen.small_clusters,
        },
    );
    Ok(Some(CalibrationInForce {
        model: Box::new(RemovalModel(version)),
        pipeline,
        model_note: format!(
            "no stand model ({why}): the removal line is applied per plant, which \
             over-predicts closed canopies"
        ),
    }))
}

/// The sampled areas per plot, masked from their sampling date (midnight UTC) on: each cut's
/// cell ([`calibration::stand::cell`]: the area its plants owned at the field's planting
/// density, round its footprint, within the plot), the same area the stand model related the
/// sample's dry matter to. A footprint without a field-frame ring (its sample bag had no
/// GNSS pose) cannot be placed in the plot and is reported, not silently dropped.
pub fn sampled_footprints(archive: &Archive) -> Result<BTreeMap<String, Vec<SampledArea>>> {
    let plants = calibration::store::plants_cut(archive)?;
    let polygons: BTreeMap<String, Vec<[f64; 2]>> = archive
        .plots()?
        .into_iter()
        .map(|p| (p.id, p.polygon_local))
        .collect();
    let density = EstimateParams::default().plants_per_m2;
    let mut out: BTreeMap<String, Vec<SampledArea>> = BTreeMap::new();
    for f in calibration::footprints(archive, None)? {
        let Some(ring) = f.ring_local else {
            eprintln!(
                "warning: sample {} of plot {} has no georeferenced footprint; it is not \
                 masked from the plot's series",
                f.sample_id, f.plot_id
            );
            continue;
        };
        let n = plants.get(&f.sample_id).copied().unwrap_or(1);
        let area = polygons
            .get(&f.plot_id)
            .and_then(|plot| calibration::stand::cell(&ring, n, density, plot))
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
/// Used by `estimate` and `run-weekly`.
///
/// # Errors
/// No calibration yet; archive errors.
pub fn estimate_due(
    ctx: &Context,
    archive: &Archive,
    plot: Option<&str>,
) -> Result<EstimateSummary> {
    estimate_due_with(ctx, archive, plot, &SeasonParams::default())
}

/// [`estimate_due`] with season parameters of the caller's.
pub fn estimate_due_with(
    ctx: &Context,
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
    ctx.info(format!("calibration {}: {}", cal.version(), cal.model_note));
    let pipeline = cal.pipeline.clone();
    pipeline.validate()?;
    let season = season.clone();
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
    let archive = Archive::open_existing(&ctx.archive_dir)?;
    let mut season = SeasonParams::default();
    if args.registration == "icp-gated" {
        season.estimate.registration = crate::season::estimate::Registration::IcpGated;
    }
    let s = estimate_due_with(ctx, &archive, args.plot.as_deref(), &season)?;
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
