//! The view model the report pages, charts and exports are rendered from.
//!
//! Everything here is plain data, filled once from the archive by [`load`] (or by hand in
//! tests), so rendering never touches SQL and every page can be tested on a hand-made season.
//!
//! Units follow the season module: dry matter in g/m² of the plot's (sample-reduced) area,
//! growth rate in g/m²/day between consecutive weekly estimates, its delta in g/m²/day from
//! the previous week, canopy volume in litres; plot geometry in the archive's local ENU
//! frame (metres) and in WGS84 (lon, lat, degrees) for GeoJSON.

use chrono::NaiveDate;
use serde::Serialize;

/// A plot's deceleration flag: the season's own, drawn as it decided it.
pub use crate::season::Flag;

/// A data-quality badge for one plot-week, from its QA figures (see [`Qa::badge`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Badge {
    /// Enough valid depth, well aligned, no frame rejected.
    Good,
    /// Usable, but one figure is marginal or a frame was rejected.
    Fair,
    /// The value rests on a weak frame only (levelled on its reference's ground): a wider
    /// interval, and the reason beside it.
    Weak,
    /// No frame passed, or depth/alignment is poor: read the number with care.
    Poor,
}

impl Badge {
    /// The word used in tables, CSV and GeoJSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Badge::Good => "good",
            Badge::Fair => "fair",
            Badge::Weak => "weak",
            Badge::Poor => "poor",
        }
    }
}

/// Valid-depth fraction below which a week's QA is `poor` (stereo dropouts over more than
/// half of the image leave too little canopy to sum).
pub const QA_POOR_VALID_DEPTH: f64 = 0.5;
/// Valid-depth fraction below which a week's QA is only `fair`.
pub const QA_FAIR_VALID_DEPTH: f64 = 0.8;
/// ICP fitness (fraction of moving soil points with a partner within the correspondence
/// distance, report 3.2.1) below which alignment is `poor`.
pub const QA_POOR_FITNESS: f64 = 0.3;
/// ICP fitness below which alignment is only `fair`.
pub const QA_FAIR_FITNESS: f64 = 0.6;

/// Why frames of one plot-week were rejected, and how many.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejection {
    /// The reason in words, as the season module stored it.
    pub reason: String,
    /// How many frames of the week were rejected for it.
    pub count: u32,
}

/// Quality figures of one plot-week (medians over the frames used).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Qa {
    /// Frames whose estimate entered the week's value.
    pub frames_used: u32,
    /// Frames rejected by a quality gate.
    pub frames_rejected: u32,
    /// The rejection reasons with counts.
    pub rejections: Vec<Rejection>,
    /// Fraction of the image with valid depth, 0–1.
    pub valid_depth_fraction: Option<f64>,
    /// ICP fitness against the reference (soil points), 0–1.
    pub icp_fitness: Option<f64>,
    /// ICP inlier RMSE, metres.
    pub icp_rmse_m: Option<f64>,
    /// Why the week's value is weak, when it rests on weak frames only.
    pub weak: Option<String>,
}

impl Qa {
    /// The badge: `poor` when no frame passed or a figure is below its poor threshold,
    /// `weak` when the value rests on weak frames only, `fair` when a figure is marginal or
    /// any frame was rejected, else `good`.
    pub fn badge(&self) -> Badge {
        let vd = self.valid_depth_fraction;
        let fit = self.icp_fitness;
        if self.frames_used == 0
            || vd.is_some_and(|v| v < QA_POOR_VALID_DEPTH)
            || fit.is_some_and(|f| f < QA_POOR_FITNESS)
        {
            Badge::Poor
        } else if self.weak.is_some() {
            Badge::Weak
        } else if self.frames_rejected > 0
            || vd.is_some_and(|v| v < QA_FAIR_VALID_DEPTH)
            || fit.is_some_and(|f| f < QA_FAIR_FITNESS)
        {
            Badge::Fair
        } else {
            Badge::Good
        }
    }
}

/// A value with its interval (lower ≤ value ≤ upper when all are known).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Interval {
    /// The estimate.
    pub value: f64,
    /// Lower bound of the interval.
    pub lower: Option<f64>,
    /// Upper bound of the interval.
    pub upper: Option<f64>,
}

impl Interval {
    /// A value with bounds.
    pub fn new(value: f64, lower: f64, upper: f64) -> Self {
        Interval {
            value,
            lower: Some(lower),
            upper: Some(upper),
        }
    }
    /// A value without a known interval.
    pub fn bare(value: f64) -> Self {
        Interval {
            value,
            lower: None,
            upper: None,
        }
    }
}

/// One plot in one week.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WeekView {
    /// The date of the week's scans (the first scan's date when several).
    pub date: NaiveDate,
    /// Days after the plot's bare-soil reference scan.
    pub days_after_reference: Option<i64>,
    /// Dry matter, g/m², with its interval; `None` when no frame passed QA.
    pub dm_g_m2: Option<Interval>,
    /// Canopy (change) volume over the plot, litres, with its spread.
    pub volume_l: Option<Interval>,
    /// Growth rate to this week from the previous one, g/m²/day.
    pub growth_rate: Option<Interval>,
    /// Change of the growth rate from the previous week, g/m²/day.
    pub growth_delta: Option<Interval>,
    /// The canopy's cover of the plot, 0..1 (median of the week's frames).
    pub canopy_cover: Option<f64>,
    /// The deceleration flag.
    pub flag: Flag,
    /// Why flagged, in words (empty for `none`).
    pub reason: String,
    /// The volume method of the calibration used (e.g. `columns`).
    pub method: String,
    /// The calibration version that converted volume to dry matter.
    pub calibration_version: Option<i64>,
    /// Quality figures.
    pub qa: Qa,
}

/// A top-down Δz raster of one plot: the latest change map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChangeMap {
    /// The week it belongs to.
    pub date: NaiveDate,
    /// West edge (local ENU east), metres.
    pub x0_m: f64,
    /// South edge (local ENU north), metres.
    pub y0_m: f64,
    /// Cell size, metres (the report's δ or a multiple of it).
    pub cell_m: f64,
    /// Cells west → east.
    pub nx: usize,
    /// Cells south → north.
    pub ny: usize,
    /// Δz in metres, row-major from the south-west cell (`iy * nx + ix`); NaN = no data.
    pub dz_m: Vec<f32>,
}

impl ChangeMap {
    /// The map of a stored raster (the estimate's), for the week of `date`.
    pub fn from_raster(date: NaiveDate, r: &crate::season::change_map::DzRaster) -> ChangeMap {
        ChangeMap {
            date,
            x0_m: r.x0_mm as f64 / 1e3,
            y0_m: r.y0_mm as f64 / 1e3,
            cell_m: r.cell_mm as f64 / 1e3,
            nx: r.nx,
            ny: r.ny,
            dz_m: (0..r.ny)
                .flat_map(|iy| (0..r.nx).map(move |ix| (ix, iy)))
                .map(|(ix, iy)| r.get_m(ix, iy).map_or(f32::NAN, |v| v as f32))
                .collect(),
        }
    }

    /// Δz of cell (ix, iy), or `None` when empty or out of range.
    pub fn get(&self, ix: usize, iy: usize) -> Option<f32> {
        if ix >= self.nx || iy >= self.ny {
            return None;
        }
        self.dz_m
            .get(iy * self.nx + ix)
            .copied()
            .filter(|v| v.is_finite())
    }
}

/// A small RGB image (the latest colour frame of a plot), 8-bit, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Thumbnail {
    /// The week it belongs to.
    pub date: NaiveDate,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// One plot with its season.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotView {
    /// The plot's id from the user's GeoJSON (user text: always escaped).
    pub id: String,
    /// The plot's name (user text: always escaped).
    pub name: String,
    /// Its role in the trial (e.g. `trial`, `reference`), as imported.
    pub role: String,
    /// Polygon in the local ENU frame, metres (ring, not necessarily closed).
    pub polygon_local: Vec<[f64; 2]>,
    /// Polygon in WGS84, `[lon, lat]` degrees.
    pub polygon_wgs84: Vec<[f64; 2]>,
    /// Area, m².
    pub area_m2: f64,
    /// Weekly series, in date order.
    pub weeks: Vec<WeekView>,
    /// Destructive sampling dates in this plot.
    pub samplings: Vec<NaiveDate>,
    /// The latest change map, if one can be drawn.
    pub change_map: Option<ChangeMap>,
    /// The latest colour image, if any.
    pub thumbnail: Option<Thumbnail>,
}

impl PlotView {
    /// The latest week that has a dry-matter value.
    pub fn latest(&self) -> Option<&WeekView> {
        self.weeks.iter().rev().find(|w| w.dm_g_m2.is_some())
    }

    /// The plot's current flag: that of its last week.
    pub fn flag(&self) -> Flag {
        self.weeks.last().map(|w| w.flag).unwrap_or_default()
    }

    /// The first date of the current unbroken run of the current flag (`None` when not
    /// flagged): "since when".
    pub fn flagged_since(&self) -> Option<NaiveDate> {
        let flag = self.flag();
        if flag == Flag::None {
            return None;
        }
        self.weeks
            .iter()
            .rev()
            .take_while(|w| w.flag != Flag::None)
            .last()
            .map(|w| w.date)
    }
}

/// One hyper-parameter candidate of the calibration search (report 4.1, figure 9).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    /// ΔExGR threshold.
    pub delta_exgr_th: f64,
    /// Cluster size threshold C_th, points.
    pub c_th: f64,
    /// Volume method (`columns` or `hull`).
    pub method: String,
    /// Whether small clusters inside the hull of the large ones were kept.
    pub small_clusters: bool,
    /// Leave-one-out RMSE, g.
    pub loocv_rmse_g: f64,
}

/// One destructive sample as fitted (figures 10 and 11).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitPoint {
    /// The sample's id (user text: escaped).
    pub sample_id: String,
    /// Removed volume, litres.
    pub volume_l: f64,
    /// Weighed dry matter, g.
    pub observed_g: f64,
    /// Predicted dry matter, g (LOOCV prediction for training samples).
    pub predicted_g: Option<f64>,
    /// Whether it is in the test set (else training).
    pub test: bool,
    /// Excluded from the fit (the reason is shown).
    pub excluded: Option<String>,
}

/// One calibration version in the history table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VersionView {
    /// Version number.
    pub version: i64,
    /// When it was fitted (as stored).
    pub created: String,
    /// Samples used.
    pub n_samples: u32,
    /// Chosen volume method.
    pub method: String,
    /// Chosen ΔExGR_th.
    pub delta_exgr_th: f64,
    /// Chosen C_th.
    pub c_th: f64,
    /// Slope, g per litre.
    pub slope_g_per_l: f64,
    /// Intercept, g.
    pub intercept_g: f64,
    /// R² of the fit.
    pub r2: Option<f64>,
    /// RMSE, g (test set where one exists).
    pub rmse_g: Option<f64>,
    /// Whether this is the current version.
    pub current: bool,
}

/// One fitted line with its samples: figure 10 (segmented) or 11 (unsegmented).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitView {
    /// Slope, g per litre.
    pub slope_g_per_l: f64,
    /// Intercept, g.
    pub intercept_g: f64,
    /// Every sample as fitted (volume under this model's segmentation).
    pub points: Vec<FitPoint>,
    /// Training R².
    pub train_r2: Option<f64>,
    /// Training RMSE, g.
    pub train_rmse_g: Option<f64>,
    /// Test R².
    pub test_r2: Option<f64>,
    /// Test RMSE, g.
    pub test_rmse_g: Option<f64>,
}

/// The current calibration with the material of figures 9–11.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationView {
    /// The current version's summary.
    pub current: VersionView,
    /// Every candidate of the hyper-parameter search (figure 9).
    pub candidates: Vec<Candidate>,
    /// The chosen model on the segmented change clouds (figure 10).
    pub segmented: FitView,
    /// The same fit on the unsegmented change clouds (figure 11), when it could be fitted.
    pub unsegmented: Option<FitView>,
    /// The stand model plots are converted with (`None` for versions made before it).
    pub stand: Option<crate::calibration::stand::StandCalibration>,
    /// Where the chosen candidate lies on the search grid's edge, in words (empty: inside).
    pub grid_edge: Vec<String>,
    /// How the search grid was widened to bring the choice inside.
    pub widened: Vec<String>,
}

/// What every page states.
#[derive(Debug, Clone, PartialEq)]
pub struct Meta {
    /// haulm's version.
    pub haulm_version: String,
    /// The current calibration version, if any.
    pub calibration_version: Option<i64>,
    /// When the pages were rendered (shown as is).
    pub rendered_at: String,
    /// A title for the field (the archive's name).
    pub field_name: String,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportModel {
    /// Version, calibration and render time.
    pub meta: Meta,
    /// Every plot, in id order.
    pub plots: Vec<PlotView>,
    /// The current calibration, if one was fitted.
    pub calibration: Option<CalibrationView>,
    /// Every calibration version, newest first.
    pub versions: Vec<VersionView>,
    /// What could not be loaded (an unreadable bag for a thumbnail, …), in words; shown on
    /// the field page and printed by the command, never fatal to the report.
    pub notes: Vec<String>,
}

impl ReportModel {
    /// The field median of dry matter (g/m²) per date over the plots that have a value
    /// that date: the comparison line on each plot's chart.
    pub fn field_median(&self) -> Vec<(NaiveDate, f64)> {
        let mut by_date: std::collections::BTreeMap<NaiveDate, Vec<f64>> = Default::default();
        for p in &self.plots {
            for w in &p.weeks {
                if let Some(dm) = w.dm_g_m2 {
                    by_date.entry(w.date).or_default().push(dm.value);
                }
            }
        }
        by_date
            .into_iter()
            .filter_map(|(d, v)| crate::stats::finite_median(v).map(|m| (d, m)))
            .collect()
    }

    /// Plots on `watch` or `alert` now, alerts first.
    pub fn flagged(&self) -> Vec<&PlotView> {
        let mut v: Vec<&PlotView> = self
            .plots
            .iter()
            .filter(|p| p.flag() != Flag::None)
            .collect();
        v.sort_by(|a, b| b.flag().cmp(&a.flag()).then_with(|| a.id.cmp(&b.id)));
        v
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn d(s: &str) -> NaiveDate {
        NaiveDate::parse_from_str(s, "%Y-%m-%d").expect("date")
    }

    fn week(date: &str, dm: Option<f64>, flag: Flag) -> WeekView {
        WeekView {
            date: d(date),
            days_after_reference: None,
            dm_g_m2: dm.map(Interval::bare),
            volume_l: None,
            growth_rate: None,
            growth_delta: None,
            canopy_cover: None,
            flag,
            reason: String::new(),
            method: "columns".into(),
            calibration_version: Some(1),
            qa: Qa {
                frames_used: 1,
                ..Qa::default()
            },
        }
    }

    #[test]
    fn flagged_since_is_start_of_current_run() {
        let p = PlotView {
            id: "P1".into(),
            name: "P1".into(),
            role: "trial".into(),
            polygon_local: vec![],
            polygon_wgs84: vec![],
            area_m2: 1.0,
            weeks: vec![
                week("2026-06-01", Some(10.0), Flag::Watch),
                week("2026-06-08", Some(20.0), Flag::None),
                week("2026-06-15", Some(21.0), Flag::Watch),
                week("2026-06-22", Some(21.0), Flag::Alert),
                week("2026-06-29", None, Flag::Alert),
            ],
            samplings: vec![],
            change_map: None,
            thumbnail: None,
        };
        assert_eq!(p.flag(), Flag::Alert);
        assert_eq!(p.flagged_since(), Some(d("2026-06-15")));
        assert_eq!(p.latest().map(|w| w.date), Some(d("2026-06-22")));
    }

    #[test]
    fn qa_badge_thresholds() {
        let mut q = Qa {
            frames_used: 2,
            frames_rejected: 0,
            rejections: vec![],
            valid_depth_fraction: Some(0.95),
            icp_fitness: Some(0.9),
            icp_rmse_m: Some(0.004),
            weak: None,
        };
        assert_eq!(q.badge(), Badge::Good);
        q.frames_rejected = 1;
        assert_eq!(q.badge(), Badge::Fair);
        q.frames_rejected = 0;
        q.icp_fitness = Some(0.5);
        assert_eq!(q.badge(), Badge::Fair);
        q.icp_fitness = Some(0.2);
        assert_eq!(q.badge(), Badge::Poor);
        q.icp_fitness = Some(0.9);
        q.valid_depth_fraction = Some(0.4);
        assert_eq!(q.badge(), Badge::Poor);
        q.valid_depth_fraction = Some(0.9);
        q.frames_used = 0;
        assert_eq!(q.badge(), Badge::Poor);
    }

    #[test]
    fn change_maps_are_the_stored_raster_in_metres() {
        let r = crate::season::change_map::DzRaster::from_columns(
            &[[0.005, 0.005], [0.006, 0.004], [0.015, 0.005], [5.0, 5.0]],
            &[0.10, 0.20, 0.30, 9.0],
            0.01,
            [0.0, 0.03, 0.0, 0.02],
        )
        .expect("raster");
        let cm = ChangeMap::from_raster(d("2026-06-01"), &r);
        assert_eq!((cm.nx, cm.ny, cm.x0_m, cm.cell_m), (3, 2, 0.0, 0.01));
        assert!((cm.get(0, 0).expect("c") - 0.15).abs() < 1e-6);
        assert!((cm.get(1, 0).expect("c") - 0.30).abs() < 1e-6);
        assert_eq!(cm.get(2, 0), None, "empty cell");
        assert_eq!(cm.get(0, 1), None);
    }
}
