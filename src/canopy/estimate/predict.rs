//! Dry matter, the last step of an estimate: the plot's volume through the calibration
//! (module docs of [`super`], step 5).

use serde::{Deserialize, Serialize};

use super::plot::PlotVolume;
use super::{EstimateParams, Rejection};

/// A calibration's prediction for a plot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DmPrediction {
    /// Dry matter, g.
    pub dm_g: f64,
    /// Lower end of the 95 % prediction interval, g.
    pub low_g: f64,
    /// Upper end, g.
    pub high_g: f64,
    /// Whether the volume lies outside the calibration's range.
    pub extrapolated: bool,
}

/// Volume → dry matter, versioned. The production implementation wraps
/// `crate::calibration`.
pub trait DryMatterModel: Sync {
    /// The version recorded with each estimate.
    fn version(&self) -> String;
    /// Dry matter of `plants` plants whose summed columns volume is `volume_l` litres.
    ///
    /// # Errors
    /// When the calibration cannot be applied (e.g. a non-finite volume).
    fn predict(&self, volume_l: f64, plants: f64) -> crate::Result<DmPrediction>;
}

/// Step 5: the plot volume scaled to the net area, with the plants that area holds,
/// through `model`.
pub(super) fn predict<M: DryMatterModel>(
    model: &M,
    volume: &PlotVolume,
    params: &EstimateParams,
) -> Result<DmPrediction, Rejection> {
    model
        .predict(
            volume.plot_volume_l,
            params.plants_per_m2_or_default() * volume.net_area_m2,
        )
        .map_err(|e| Rejection::Calibration {
            message: e.to_string(),
        })
}
