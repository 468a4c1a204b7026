//! What an accepted estimate records about how it was made: the ICP's figures, the
//! alignment method and its notes. The words stored in the archive (`icp`, `gnss`, `track`,
//! `rows`) are the enums' serialised names; [`AlignMethod::as_str`] is the same text for
//! the store's `alignment` column.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::ChangeColumns;
use super::reference_fix::{GnssResidual, ReferenceFix};
use crate::pipeline::observe::Observability;

/// How the ICP went, as the pipeline reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IcpQa {
    /// Fraction of moving soil points with a fixed neighbour within the ICP's distance.
    pub fitness: f64,
    /// RMSE of the inlier pairs, metres.
    pub inlier_rmse_m: f64,
    /// Soil points the ICP used.
    pub points_used: usize,
    /// Whether it converged within its iteration budget.
    pub converged: bool,
}

/// How an accepted estimate's transform was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlignMethod {
    /// Geometry refined the GNSS guess (under its prior with the fused registration).
    Icp,
    /// Geometry could not run or was not trusted: GNSS position and heading alone.
    Gnss,
}

impl AlignMethod {
    /// The word stored in the archive's `alignment` column.
    pub fn as_str(self) -> &'static str {
        match self {
            AlignMethod::Icp => "icp",
            AlignMethod::Gnss => "gnss",
        }
    }
}

impl std::fmt::Display for AlignMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Comparing with the stored word (`method == "gnss"`), as callers that read the text do.
impl PartialEq<&str> for AlignMethod {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

/// Where the yaw of the initial transform came from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeadingSource {
    /// Not recorded (an estimate stored before the source was; serialised as `""`).
    #[default]
    #[serde(rename = "")]
    Unset,
    /// The GNSS track.
    #[serde(rename = "track")]
    Track,
    /// The plot's row direction, the track choosing the branch.
    #[serde(rename = "rows")]
    Rows,
}

/// Alignment QA of an accepted estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentQa {
    /// How the transform was found.
    pub method: AlignMethod,
    /// What fixed each axis, and why the GNSS alone was used if it was.
    pub note: String,
    /// The ICP's figures, if it ran.
    pub icp: Option<IcpQa>,
    /// How far the ICP moved the GNSS guess, metres (`NaN` without ICP).
    pub correction_m: f64,
    /// The soil level (Δz where the soil columns pile up), metres, subtracted from the plant
    /// columns (`NaN` when too little soil was visible to measure it; then nothing is
    /// subtracted).
    pub soil_offset_m: f64,
    /// Soil columns in its ±10 mm window.
    pub soil_columns: usize,
    /// What fixed each axis (the fused registration).
    #[serde(default)]
    pub observability: Option<Observability>,
    /// The transform used, reference_from_scan, row-major homogeneous.
    #[serde(default)]
    pub transform: Option<[[f64; 4]; 4]>,
    /// Where the heading came from.
    #[serde(default)]
    pub heading_from: HeadingSource,
    /// The scan's and the reference's camera → ground transforms (what the transform
    /// relates), row-major homogeneous.
    #[serde(default)]
    pub grounds: Option<[[[f64; 4]; 4]; 2]>,
    /// What this week measured of its fix against the reference's, when its texture or
    /// geometry fixed x and y ([`super::reference_fix`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gnss_residual: Option<GnssResidual>,
    /// The correction of the reference's fix this week was registered with (`None`: the
    /// raw fixes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_fix: Option<ReferenceFix>,
    /// What the texture registration said (its shift, σ, peak and why it was or was not
    /// used), when it ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<crate::pipeline::texture::TextureReport>,
}

impl AlignmentQa {
    /// Geometry refined `init` into `c`'s transform (the soil level, heading source and
    /// ground fits are filled in by the caller).
    pub(super) fn registered(c: &ChangeColumns, init: &Isometry3<f64>, note: String) -> Self {
        AlignmentQa {
            method: AlignMethod::Icp,
            note,
            icp: c.icp,
            correction_m: (c.reference_from_scan.translation.vector - init.translation.vector)
                .norm(),
            soil_offset_m: f64::NAN,
            soil_columns: 0,
            observability: c.observability.clone(),
            texture: c.texture.clone(),
            transform: Some(crate::pipeline::align::to_rows(&c.reference_from_scan)),
            heading_from: HeadingSource::Unset,
            grounds: None,
            gnss_residual: None,
            reference_fix: None,
        }
    }

    /// The GNSS transform `init` used as it is, saying why, with the ICP's figures if it ran.
    pub(super) fn gnss_only(init: &Isometry3<f64>, note: String, icp: Option<IcpQa>) -> Self {
        AlignmentQa {
            method: AlignMethod::Gnss,
            note,
            icp,
            correction_m: f64::NAN,
            soil_offset_m: f64::NAN,
            soil_columns: 0,
            observability: None,
            texture: None,
            transform: Some(crate::pipeline::align::to_rows(init)),
            heading_from: HeadingSource::Unset,
            grounds: None,
            gnss_residual: None,
            reference_fix: None,
        }
    }
}
