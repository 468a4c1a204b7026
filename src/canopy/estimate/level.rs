//! The soil level, the second step of an estimate: both clouds stand on their own
//! ground-plane fit (section 3.1.1), which a canopy hiding most of the soil, or ridges, can
//! bias by centimetres — a bias every plant column would carry. Soil seen in both clouds
//! measures it; it is subtracted, or the frame rejected when it is implausibly large.

use super::qa::AlignmentQa;
use super::{ChangeColumns, EstimateParams, Rejection};

/// Bin of the soil-level histogram, metres: a few times the depth noise's σ/√n at a bin.
pub(super) const SOIL_BIN_M: f64 = 0.005;

/// The soil level of a change cloud: the Δz where the soil-labelled columns pile up.
///
/// "Soil" columns (ΔExGR ≈ 0, not segmented) are mostly soil seen in both clouds, but
/// shadowed leaves with a soil-like colour join them late in the season, when they can
/// outnumber the visible soil; their Δz spreads over the canopy's heights, while the soil's
/// sits in one narrow peak. So the level is the peak of a 5 mm histogram over
/// ±`max_soil_offset_m`, refined as the median of the columns within ±2 bins of it. Returns
/// (level, columns in the peak window); the level is `NaN` when that window holds fewer
/// than `min_soil_columns`.
fn soil_level(c: &ChangeColumns, params: &EstimateParams) -> (f64, usize) {
    let half = params.max_soil_offset_m;
    let bins = (2.0 * half / SOIL_BIN_M).ceil().max(1.0) as usize;
    let mut hist = vec![0usize; bins];
    let bin_of = |d: f64| -> Option<usize> {
        let b = ((d + half) / SOIL_BIN_M).floor();
        (b >= 0.0 && (b as usize) < bins).then_some(b as usize)
    };
    for (&d, &s) in c.dz.iter().zip(&c.soil) {
        if s && d.is_finite()
            && let Some(b) = bin_of(d)
        {
            hist[b] += 1;
        }
    }
    // The peak; ties to the bin nearest zero (deterministic).
    let centre = bins / 2;
    let Some(peak) = (0..bins).max_by(|&a, &b| {
        hist[a]
            .cmp(&hist[b])
            .then(centre.abs_diff(b).cmp(&centre.abs_diff(a)))
    }) else {
        return (f64::NAN, 0);
    };
    let lo = -half + (peak as f64 - 2.0) * SOIL_BIN_M;
    let hi = -half + (peak as f64 + 3.0) * SOIL_BIN_M;
    let mut near: Vec<f64> =
        c.dz.iter()
            .zip(&c.soil)
            .filter(|&(&d, &s)| s && d >= lo && d < hi)
            .map(|(&d, _)| d)
            .collect();
    let n = near.len();
    if n < params.min_soil_columns {
        return (f64::NAN, n);
    }
    let mid = n / 2;
    let (_, m, _) = near.select_nth_unstable_by(mid, f64::total_cmp);
    (*m, n)
}

/// The soil level of a frame pair, as measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SoilLevel {
    /// Δz of the soil, metres (`NaN`: too little soil in view to measure it).
    pub offset_m: f64,
    /// Soil columns in the peak window.
    pub columns: usize,
}

impl SoilLevel {
    /// What the plant columns are corrected by: the level, or nothing when unmeasured.
    pub fn correction(&self) -> f64 {
        if self.offset_m.is_finite() {
            self.offset_m
        } else {
            0.0
        }
    }
}

/// Step 2: measure the soil level; reject a level beyond `max_soil_offset_m` (a ground plane
/// fitted to something else) and record it, or why it could not be measured, in `qa`.
pub(super) fn level(
    columns: &ChangeColumns,
    params: &EstimateParams,
    qa: &mut AlignmentQa,
) -> Result<SoilLevel, Rejection> {
    let (soil_offset, soil_columns) = soil_level(columns, params);
    qa.soil_columns = soil_columns;
    if soil_offset.is_finite() && soil_offset.abs() >= params.max_soil_offset_m - SOIL_BIN_M {
        return Err(Rejection::SoilOffset {
            offset_m: soil_offset.abs(),
            max_m: params.max_soil_offset_m,
        });
    }
    qa.soil_offset_m = soil_offset;
    if soil_offset.is_nan() {
        let note = format!(
            "too little soil in view to check the soil level ({} of {} columns)",
            qa.soil_columns, params.min_soil_columns
        );
        qa.note = if qa.note.is_empty() {
            note
        } else {
            format!("{}; {note}", qa.note)
        };
    }
    Ok(SoilLevel {
        offset_m: soil_offset,
        columns: soil_columns,
    })
}
