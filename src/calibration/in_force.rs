//! The calibration in force as the season applies it: the current version's stand ratio
//! when it has one, else its removal line per plant, each behind the season's
//! [`DryMatterModel`], with the pipeline parameters its volumes were measured with.

use crate::archive::Archive;
use crate::calibration::measure::segment_params;
use crate::calibration::search::Selection;
use crate::calibration::stand::StandFit;
use crate::calibration::{self, CalibrationVersion};
use crate::canopy::estimate::{DmPrediction, DryMatterModel};
use crate::pipeline::PipelineParams;
use crate::{Error, Result};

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
    /// Why the model may not apply as fitted, for the user to act on (e.g. refit).
    pub warning: Option<String>,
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
///
/// # Errors
/// Archive errors; a version whose pipeline parameters do not parse.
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
        let warning = (stand.density != super::stand::DENSITY).then(|| {
            format!(
                "warning: calibration version {} was fitted on canopy shares measured as \
                 Σ δ²·Δz per area, which carries the share of the grid each frame fills; this \
                 haulm measures plots per linked column, so its plots read about 10–20 % high \
                 with that version. Run `haulm calibrate` to refit it on the same samples",
                version.version
            )
        });
        return Ok(Some(CalibrationInForce {
            model: Box::new(StandModel {
                version: version.version,
                fit: fit.clone(),
            }),
            pipeline,
            model_note,
            warning,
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
        warning: None,
    }))
}
