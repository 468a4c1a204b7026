//! The season: weekly dry matter per plot against its bare-soil reference, growth rates and
//! deceleration flags (the report's section 5, turned into a system).
//!
//! # Method
//!
//! Each weekly frame of a plot is the "before" (moving) cloud and the plot's bare-soil
//! reference the "after" (fixed) cloud of the report's difference/volume pipeline (sections
//! 3.1–3.4): the change cloud's columns above the reference soil, restricted to the plot
//! polygon less its sampled footprints, give the plant volume of the observed part of the
//! plot; the current calibration turns it into dry matter with an interval.
//!
//! | step | module | what |
//! |---|---|---|
//! | initial transform | [`register`] | GNSS position + heading of scan and reference → scan→reference |
//! | one frame | [`estimate`] | QA gates, polygon restriction, columns volume, calibration, rejection reasons |
//! | one week | [`weekly`] | several frames → median, spread, 95 % interval |
//! | growth | [`growth`] | rate and delta with exact uncertainty propagation |
//! | flags | [`flags`] | `none` / `watch` / `alert` with a reason in words |
//! | change map | [`change_map`] | the Δz raster an accepted estimate measured, compressed for the archive |
//! | storage | [`store`] | the `season_estimate` and `season_change_map` tables |
//!
//! # Frames and units
//!
//! ENU metres for plot polygons; a frame's ground frame (x right, y along travel, z up;
//! see [`crate::geo`]) for clouds. Dry matter in g per plot and g/m² of net plot area; growth
//! in g/m²/day; times as days since the Unix epoch.

pub mod due;
pub mod flags;
pub mod growth;
pub mod job;
mod opening;
pub mod statics;
pub mod store;
pub mod weekly;

// The measurement of one frame against its reference lives below the calibration, which
// measures canopy shares with it too; the season's paths to it stay.
pub use crate::canopy::{change_map, engine, estimate, register};

use serde::{Deserialize, Serialize};

pub use estimate::{EstimateParams, Rejection};
pub use flags::{Flag, FlagDecision, FlagParams};
pub use growth::Growth;
pub use weekly::{FrameValue, WeekKey, WeeklyParams, WeeklyValue};

/// All season parameters; recorded with every estimate run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeasonParams {
    /// Per-frame QA gates and alignment fallback ([`estimate`]).
    pub estimate: EstimateParams,
    /// Weekly aggregation ([`weekly`]).
    pub weekly: WeeklyParams,
    /// The flag rule ([`flags`]).
    pub flags: FlagParams,
}

/// One row of the season table: a plot-week with its growth and flag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeasonRow {
    /// The plot.
    pub plot_id: String,
    /// The UTC date of the week's median frame.
    pub date: chrono::NaiveDate,
    /// The ISO week, e.g. `2026-W23`.
    pub week: String,
    /// Dry matter of the net plot, g.
    pub dm_g: f64,
    /// Dry matter, g/m².
    pub dm_g_m2: f64,
    /// 95 % interval, g/m².
    pub dm_low_g_m2: f64,
    /// 95 % interval, g/m².
    pub dm_high_g_m2: f64,
    /// Growth rate since the previous scan, g/m²/day (`null` for the first).
    pub growth_rate_g_m2_day: Option<f64>,
    /// Its random one-sigma uncertainty.
    pub growth_rate_sigma_g_m2_day: Option<f64>,
    /// Change of the growth rate since the previous scan, g/m²/day.
    pub growth_delta_g_m2_day: Option<f64>,
    /// Its random one-sigma uncertainty.
    pub growth_delta_sigma_g_m2_day: Option<f64>,
    /// The flag.
    pub flag: Flag,
    /// Why.
    pub reason: String,
    /// Accepted frames that week.
    pub frames_used: usize,
    /// Rejected frames that week.
    pub frames_rejected: usize,
    /// Net plot area, m².
    pub net_area_m2: f64,
    /// The value rests on weak frames only (levelled on the reference's ground): its
    /// interval is wider and its QA says so.
    #[serde(default)]
    pub weak: bool,
    /// The canopy's cover of the plot that week, 0..1 (`None`: not measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_cover: Option<f64>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// From frame values to the season table: weekly aggregation, growth, flags. Rows are
/// ordered by plot, then week. Pure and deterministic.
pub fn season_table(frames: &[FrameValue], params: &SeasonParams) -> Vec<SeasonRow> {
    let weeks = weekly::aggregate(frames, &params.weekly);
    // Split into per-plot series (aggregate orders by plot then week).
    let mut plots: Vec<&[WeeklyValue]> = Vec::new();
    let mut start = 0;
    for i in 1..=weeks.len() {
        if i == weeks.len() || weeks[i].plot_id != weeks[start].plot_id {
            plots.push(&weeks[start..i]);
            start = i;
        }
    }
    let decisions = flags::flag_field(&plots, &params.flags);
    let mut rows = Vec::with_capacity(weeks.len());
    for (series, decs) in plots.iter().zip(decisions) {
        let g = growth::growth(series);
        for ((w, g), d) in series.iter().zip(g).zip(decs) {
            rows.push(SeasonRow {
                plot_id: w.plot_id.clone(),
                date: w.date,
                week: w.week.to_string(),
                dm_g: w.dm_g(),
                dm_g_m2: w.dm_g_m2,
                dm_low_g_m2: w.low_g_m2,
                dm_high_g_m2: w.high_g_m2,
                growth_rate_g_m2_day: finite(g.rate_g_m2_day),
                growth_rate_sigma_g_m2_day: finite(g.rate_sigma_g_m2_day),
                growth_delta_g_m2_day: finite(g.delta_g_m2_day),
                growth_delta_sigma_g_m2_day: finite(g.delta_sigma_g_m2_day),
                flag: d.flag,
                reason: d.reason,
                frames_used: w.frames_used,
                frames_rejected: w.frames_rejected,
                net_area_m2: w.net_area_m2,
                weak: w.weak,
                canopy_cover: w.canopy_cover,
            });
        }
    }
    rows
}

/// Each value's rank among the values present (1 = the largest; ties share a rank), `None`
/// where there is no value: how a plot compares with the field on one date.
pub fn ranks_descending(values: &[Option<f64>]) -> Vec<Option<usize>> {
    values
        .iter()
        .map(|v| {
            let v = (*v)?;
            Some(1 + values.iter().flatten().filter(|&&o| o > v).count())
        })
        .collect()
}
