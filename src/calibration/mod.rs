//! Destructive-sample calibration: volume → dry matter, searched, fitted and versioned
//! (report section 4).
//!
//! Technicians cut plants between a *before* and an *after* scan, dry and weigh them. The
//! pipeline's removed volume of each sample is related to its dry matter by a line
//! `DM = a + b·V` (§4.2); the segmentation hyper-parameters ΔExGR_th and C_th, the volume
//! method and the small-cluster rule are chosen by leave-one-out cross-validation (§4.1,
//! figure 9). Every successful fit is a new [`CalibrationVersion`]; the newest is current.
//!
//! | module | what |
//! |---|---|
//! | [`stats`] | Student-t quantiles (prediction intervals) |
//! | [`ols`] | the line, standard errors, R², RMSE, 95 % prediction intervals |
//! | [`loocv`] | closed-form leave-one-out residuals through the hat matrix |
//! | [`search`] | the candidate grid, the volume table, LOOCV scores, the choice |
//! | [`model`] | search + fit + test + the unsegmented comparison (figures 9–11) |
//! | [`apply`] | the removal line applied to a plot (intercept per plant; the fallback) |
//! | [`stand`] | the stand ratio: dry matter per litre of standing canopy, for plots |
//! | [`samples`] | the technicians' CSV, validated with line and column |
//! | [`store`] | samples, footprints and versions in the archive's SQLite |
//!
//! The pure parts (`stats` … `apply`, and parsing in `samples`) do no I/O; `store` and the
//! commands do.
//!
//! # Units
//!
//! Volumes in litres, weights in grams, slope g/L.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod apply;
pub mod cache;
pub mod import;
pub mod in_force;
pub mod loocv;
pub mod measure;
pub mod model;
pub mod ols;
pub mod refit;
pub mod run;
pub mod samples;
pub mod search;
pub mod stand;
pub mod stats;
pub mod store;

use serde::{Deserialize, Serialize};

pub use apply::{Prediction, predict_plot};
pub use in_force::{CalibrationInForce, calibration_in_force};
pub use model::{Calibration, Observation, Role};
pub use search::{Candidate, SearchParams, VolumeMethod};
pub use store::{current, footprints};

/// A sample left out of a calibration, and why (never silently dropped).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Excluded {
    /// The sample id.
    pub sample_id: String,
    /// The technician's or haulm's reason.
    pub reason: String,
}

/// One stored calibration: what was fitted, on what, by which haulm, when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationVersion {
    /// 1, 2, 3, … in the order they were made.
    pub version: i64,
    /// When it was made, RFC 3339 UTC.
    pub created_at: String,
    /// The haulm that made it.
    pub haulm_version: String,
    /// Whether it is the version estimates use now.
    pub current: bool,
    /// The fit itself.
    #[serde(flatten)]
    pub calibration: Calibration,
    /// Samples left out, with their reasons.
    pub excluded: Vec<Excluded>,
    /// The search grid used.
    pub search: SearchParams,
    /// The pipeline parameters the sample volumes were measured with.
    pub pipeline: serde_json::Value,
    /// The stand model plots are converted with (`None` in versions made before it existed).
    #[serde(default)]
    pub stand: Option<stand::StandCalibration>,
}
