//! Several frames of a plot in one week → one robust weekly value with an honest spread.
//!
//! # Method
//!
//! Frames are grouped by plot and ISO week (UTC) of their stamp: the robot drives the field
//! once a week, and an agronomist reads the season in weeks. Within a plot-week:
//!
//! - the **value** is the median of the frames' dry matter per m² (the mean for two
//!   frames, where no estimator can tell which one is bad — their disagreement then widens
//!   the interval instead);
//! - the **between-frame spread** σ_b is `1.4826 · MAD` for three or more frames and the
//!   sample standard deviation for two;
//! - the **random uncertainty** of the value σ_r is the standard error of the median
//!   (`1.2533 · σ / √n`), where σ is the plot-week's own σ_b when it has three or more
//!   frames, and otherwise the field's *pooled* relative frame-to-frame spread × value (two
//!   frames give a very unstable σ_b on their own; one frame gives none). The pooled spread
//!   is the root-mean-square of `σ_b / value` over all plot-weeks of the field with two or
//!   more frames; with none, [`WeeklyParams::frame_rel_sigma`] is the prior. To that
//!   standard error is added, in quadrature, a week-to-week reproducibility floor
//!   ([`WeeklyParams::week_rel_sigma_floor`] × value): frames of one drive share its light,
//!   wind and leaf posture, so their spread misses what changes between drives. σ_r is what
//!   varies independently from week to week.
//! - a **weak** frame (accepted, but levelled on its reference's ground because its own
//!   plane fit failed) enters a plot-week only when no full-quality frame does; such a week's
//!   σ_r has [`WeeklyParams::weak_rel_sigma`] × value added in quadrature, and it says it is
//!   weak ([`WeeklyValue::weak`]), so a week with one weak frame is a value with a wider
//!   interval, not a hole in the series;
//! - the **calibration interval** is the median frame's interval from the calibration
//!   (volume → dry matter prediction interval, 95 %). It is combined with 1.96·σ_r in
//!   quadrature on each side, keeping its asymmetry, into `low`/`high` (95 %).
//!
//! # Units
//!
//! Dry matter in g/m² of the plot's *net* area (the polygon less the footprints sampled so
//! far); `dm_g` = g/m² × net area. Times are days since the Unix epoch (f64).
//!
//! # Failure modes
//!
//! None: rejected frames are counted (`frames_rejected`) and never enter a value; a plot-week
//! with only rejected frames yields a value with `frames_used == 0` and `NaN` numbers, which
//! growth and flags skip.

use std::collections::BTreeMap;

use chrono::{DateTime, Datelike, NaiveDate};
use serde::{Deserialize, Serialize};

use crate::stats::median;

/// 1.96: two-sided 95 % normal quantile, used for every interval in the season.
pub const Z95: f64 = 1.959_963_984_540_054;
/// Consistency factor of the MAD for a normal distribution.
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;
/// Efficiency loss of the median against the mean for normal data: √(π/2).
const MEDIAN_SE_FACTOR: f64 = 1.253_314_137_315_500_3;
const NS_PER_DAY: f64 = 86_400e9;

/// Weekly aggregation parameters. The report has no weekly series (its section 5 only
/// proposes one), so these are priors, documented here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeeklyParams {
    /// Relative frame-to-frame random error of one frame's dry matter, used only when no
    /// plot-week of the field has two accepted frames to measure it. Default 0.10: the
    /// report's test RMSE (18.5 g on 30–116 g samples) is ~25 % for single plants; a view
    /// of a plot covers tens of plants, whose independent errors average down.
    pub frame_rel_sigma: f64,
    /// Week-to-week reproducibility floor of a weekly value, relative. Default 0.05: in the
    /// simulated seasons two frames of one drive agree to ~1 %, while drives a week apart
    /// differ in exposure and leaf posture by several per cent.
    pub week_rel_sigma_floor: f64,
    /// Added in quadrature (× value) to a week that rests on weak frames only. Default 0.15:
    /// a frame levelled on its reference's ground starts its registration a few centimetres
    /// and a degree or two off in height and tilt; the soil refines both, but where the
    /// frame's own plane fit failed its soil is scarce or hidden, and 1–2 cm of height over
    /// a 0.3–0.5 m canopy is 3–7 % of its volume (three times the floor, to be safe; not from
    /// the report).
    pub weak_rel_sigma: f64,
}

impl Default for WeeklyParams {
    fn default() -> Self {
        WeeklyParams {
            frame_rel_sigma: 0.10,
            week_rel_sigma_floor: 0.05,
            weak_rel_sigma: 0.15,
        }
    }
}

/// One accepted or rejected frame estimate, as weekly aggregation needs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameValue {
    /// The plot.
    pub plot_id: String,
    /// The frame's stamp, ns since the Unix epoch.
    pub stamp_ns: i64,
    /// Whether the frame passed QA; a rejected frame only counts.
    pub accepted: bool,
    /// Dry matter, g per m² of observed plot area.
    pub dm_g_m2: f64,
    /// Lower end of the calibration's 95 % interval, g/m².
    pub low_g_m2: f64,
    /// Upper end of the calibration's 95 % interval, g/m².
    pub high_g_m2: f64,
    /// The plot's net area at this frame's date (polygon less sampled footprints), m².
    pub net_area_m2: f64,
    /// An accepted but weak estimate (levelled on the reference's ground): it fills a week
    /// no full-quality frame does, with a wider interval.
    #[serde(default)]
    pub weak: bool,
    /// The canopy's cover of the plot, 0..1 ([`crate::canopy::FrameEstimate::canopy_cover`];
    /// `None`: not measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_cover: Option<f64>,
}

/// ISO year and week of a stamp (UTC).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct WeekKey {
    /// ISO year.
    pub year: i32,
    /// ISO week, 1–53.
    pub week: u32,
}

impl WeekKey {
    /// The ISO week of a stamp, UTC.
    pub fn of_stamp(stamp_ns: i64) -> Self {
        let w = DateTime::from_timestamp_nanos(stamp_ns).iso_week();
        WeekKey {
            year: w.year(),
            week: w.week(),
        }
    }
}

impl std::fmt::Display for WeekKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}-W{:02}", self.year, self.week)
    }
}

/// One plot-week.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeeklyValue {
    /// The plot.
    pub plot_id: String,
    /// The ISO week.
    pub week: WeekKey,
    /// The UTC date of the median accepted frame (of all frames if none was accepted).
    pub date: NaiveDate,
    /// Mean stamp of the accepted frames, days since the Unix epoch (growth rates divide by
    /// differences of these, so a drive on Tuesday then Friday is 10 days, not 7).
    pub t_days: f64,
    /// Accepted frames.
    pub frames_used: usize,
    /// Rejected frames.
    pub frames_rejected: usize,
    /// The robust value, g/m².
    pub dm_g_m2: f64,
    /// Random (week-to-week independent) one-sigma uncertainty of the value, g/m².
    pub sigma_random_g_m2: f64,
    /// Between-frame spread σ_b, g/m² (`NaN` with fewer than two frames).
    pub spread_g_m2: f64,
    /// Lower end of the 95 % interval (calibration and random combined), g/m².
    pub low_g_m2: f64,
    /// Upper end of the 95 % interval, g/m².
    pub high_g_m2: f64,
    /// Net plot area used for `dm_g`, m².
    pub net_area_m2: f64,
    /// The value rests on weak frames only ([`FrameValue::weak`]): its σ carries
    /// [`WeeklyParams::weak_rel_sigma`] too.
    #[serde(default)]
    pub weak: bool,
    /// Median canopy cover of the frames used, 0..1 (`None`: none measured it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canopy_cover: Option<f64>,
}

impl WeeklyValue {
    /// Dry matter of the whole (net) plot, g.
    pub fn dm_g(&self) -> f64 {
        self.dm_g_m2 * self.net_area_m2
    }

    /// Whether there is a value at all.
    pub fn has_value(&self) -> bool {
        self.frames_used > 0 && self.dm_g_m2.is_finite()
    }
}

/// Between-frame spread: 1.4826·MAD for n ≥ 3, sample SD for n = 2, NaN below.
pub(super) fn spread(values: &[f64]) -> f64 {
    match values.len() {
        0 | 1 => f64::NAN,
        2 => (values[0] - values[1]).abs() / std::f64::consts::SQRT_2,
        _ => {
            let m = median(values);
            let dev: Vec<f64> = values.iter().map(|v| (v - m).abs()).collect();
            MAD_TO_SIGMA * median(&dev)
        }
    }
}

/// Aggregate frame values into plot-weeks, ordered by plot then week.
///
/// Deterministic: the input order does not matter (frames are sorted by stamp inside a
/// plot-week before any arithmetic).
pub fn aggregate(frames: &[FrameValue], params: &WeeklyParams) -> Vec<WeeklyValue> {
    let mut groups: BTreeMap<(String, WeekKey), Vec<&FrameValue>> = BTreeMap::new();
    for f in frames {
        groups
            .entry((f.plot_id.clone(), WeekKey::of_stamp(f.stamp_ns)))
            .or_default()
            .push(f);
    }
    for g in groups.values_mut() {
        g.sort_by(|a, b| {
            a.stamp_ns
                .cmp(&b.stamp_ns)
                .then(a.dm_g_m2.total_cmp(&b.dm_g_m2))
        });
    }

    // The field's pooled relative frame-to-frame spread (RMS of σ_b / value).
    let rel: Vec<f64> = groups
        .values()
        .filter_map(|g| {
            let v: Vec<f64> = accepted(g).filter(|f| !f.weak).map(|f| f.dm_g_m2).collect();
            let (s, m) = (spread(&v), median(&v));
            (s.is_finite() && m > 0.0).then(|| (s / m).powi(2))
        })
        .collect();
    let pooled_rel = if rel.is_empty() {
        params.frame_rel_sigma
    } else {
        (rel.iter().sum::<f64>() / rel.len() as f64).sqrt()
    };

    groups
        .into_iter()
        .map(|((plot_id, week), g)| one_week(plot_id, week, &g, pooled_rel, params))
        .collect()
}

fn accepted<'a>(g: &'a [&'a FrameValue]) -> impl Iterator<Item = &'a FrameValue> + 'a {
    g.iter()
        .copied()
        .filter(|f| f.accepted && f.dm_g_m2.is_finite())
}

fn one_week(
    plot_id: String,
    week: WeekKey,
    g: &[&FrameValue],
    pooled_rel: f64,
    params: &WeeklyParams,
) -> WeeklyValue {
    let all: Vec<&FrameValue> = accepted(g).collect();
    let frames_rejected = g.len() - all.len();
    // Full-quality frames when there are any; weak ones only fill a week without them.
    let weak = !all.is_empty() && all.iter().all(|f| f.weak);
    let used: Vec<&FrameValue> = all.iter().copied().filter(|f| weak || !f.weak).collect();
    let n = used.len();
    let date_of = |f: &FrameValue| DateTime::from_timestamp_nanos(f.stamp_ns).date_naive();
    let date_frame = if n > 0 { used[(n - 1) / 2] } else { g[0] };
    let mut w = WeeklyValue {
        plot_id,
        week,
        date: date_of(date_frame),
        t_days: f64::NAN,
        frames_used: n,
        frames_rejected,
        dm_g_m2: f64::NAN,
        sigma_random_g_m2: f64::NAN,
        spread_g_m2: f64::NAN,
        low_g_m2: f64::NAN,
        high_g_m2: f64::NAN,
        net_area_m2: g[g.len() - 1].net_area_m2,
        weak,
        canopy_cover: None,
    };
    if n == 0 {
        return w;
    }
    let dm: Vec<f64> = used.iter().map(|f| f.dm_g_m2).collect();
    let value = median(&dm);
    let s_b = spread(&dm);
    let sigma = if n >= 3 {
        s_b
    } else {
        pooled_rel * value.abs()
    };
    let se = MEDIAN_SE_FACTOR * sigma / (n as f64).sqrt();
    let mut sigma_r = se.hypot(params.week_rel_sigma_floor * value.abs());
    if weak {
        sigma_r = sigma_r.hypot(params.weak_rel_sigma * value.abs());
    }
    // The calibration's half-widths of the frame at the median (median of each side).
    let lo_hw = median(
        &used
            .iter()
            .map(|f| f.dm_g_m2 - f.low_g_m2)
            .collect::<Vec<_>>(),
    );
    let hi_hw = median(
        &used
            .iter()
            .map(|f| f.high_g_m2 - f.dm_g_m2)
            .collect::<Vec<_>>(),
    );
    let rnd = Z95 * sigma_r;
    w.t_days = used
        .iter()
        .map(|f| f.stamp_ns as f64 / NS_PER_DAY)
        .sum::<f64>()
        / n as f64;
    w.dm_g_m2 = value;
    w.sigma_random_g_m2 = sigma_r;
    w.spread_g_m2 = s_b;
    // Dry matter is never negative: a wide interval on a young canopy stops at zero.
    w.low_g_m2 = (value - lo_hw.max(0.0).hypot(rnd)).max(0.0);
    w.high_g_m2 = value + hi_hw.max(0.0).hypot(rnd);
    w.net_area_m2 = used[n - 1].net_area_m2;
    let covers: Vec<f64> = used
        .iter()
        .filter_map(|f| f.canopy_cover)
        .filter(|c| c.is_finite())
        .collect();
    w.canopy_cover = (!covers.is_empty()).then(|| median(&covers));
    w
}

/// A plot-week for tests: plot `plot_id`'s week `i` of a weekly series from 1 June 2026,
/// `dm` ± 2σ g/m² from two frames, a 6 m² net plot, no cover.
#[cfg(test)]
pub(crate) fn test_week(plot_id: &str, i: usize, dm: f64, sigma: f64) -> WeeklyValue {
    WeeklyValue {
        plot_id: plot_id.into(),
        week: WeekKey {
            year: 2026,
            week: 22 + i as u32,
        },
        date: chrono::NaiveDate::from_ymd_opt(2026, 6, 1).unwrap()
            + chrono::Duration::days(7 * i as i64),
        t_days: 7.0 * i as f64,
        frames_used: 2,
        frames_rejected: 0,
        dm_g_m2: dm,
        sigma_random_g_m2: sigma,
        spread_g_m2: sigma,
        low_g_m2: dm - 2.0 * sigma,
        high_g_m2: dm + 2.0 * sigma,
        net_area_m2: 6.0,
        weak: false,
        canopy_cover: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2026-06-01 00:00 UTC, a Monday (ISO week 23).
    const MONDAY: i64 = 1_780_272_000_000_000_000;
    const HOUR: i64 = 3_600_000_000_000;

    fn fv(plot: &str, stamp_ns: i64, dm: f64) -> FrameValue {
        FrameValue {
            plot_id: plot.into(),
            stamp_ns,
            accepted: true,
            dm_g_m2: dm,
            low_g_m2: dm - 10.0,
            high_g_m2: dm + 20.0,
            net_area_m2: 6.0,
            weak: false,
            canopy_cover: None,
        }
    }

    #[test]
    fn a_weak_frame_fills_a_week_alone_with_a_wider_interval_and_never_joins_strong_ones() {
        let p = WeeklyParams::default();
        let weak = |stamp, dm| FrameValue {
            weak: true,
            ..fv("P1", stamp, dm)
        };
        // Week 1: one full-quality frame and a weak one far off: the weak one is left out.
        // Week 2: only a weak frame: it is the value, flagged weak, with the weak σ added.
        let w = aggregate(
            &[
                fv("P1", MONDAY, 100.0),
                weak(MONDAY + HOUR, 300.0),
                weak(MONDAY + 7 * 24 * HOUR, 200.0),
            ],
            &p,
        );
        assert_eq!(w.len(), 2);
        assert!(!w[0].weak);
        assert_eq!((w[0].frames_used, w[0].frames_rejected), (1, 0));
        assert!((w[0].dm_g_m2 - 100.0).abs() < 1e-12);
        assert!(w[1].weak && w[1].has_value());
        assert!((w[1].dm_g_m2 - 200.0).abs() < 1e-12);
        // One frame borrows the prior relative spread (no plot-week has two strong frames):
        // σ_r² = (1.2533·0.10·200)² + (0.05·200)² + (0.15·200)².
        let expect = (MEDIAN_SE_FACTOR * 0.10 * 200.0f64)
            .hypot(0.05 * 200.0)
            .hypot(0.15 * 200.0);
        assert!((w[1].sigma_random_g_m2 - expect).abs() < 1e-9);
        let strong_alone = aggregate(&[fv("P1", MONDAY, 200.0)], &p);
        assert!(
            w[1].high_g_m2 - w[1].low_g_m2
                > 1.4 * (strong_alone[0].high_g_m2 - strong_alone[0].low_g_m2)
        );
    }

    #[test]
    fn monday_is_iso_week_23() {
        assert_eq!(
            WeekKey::of_stamp(MONDAY),
            WeekKey {
                year: 2026,
                week: 23
            }
        );
        assert_eq!(WeekKey::of_stamp(MONDAY - 1).week, 22);
        assert_eq!(WeekKey::of_stamp(MONDAY).to_string(), "2026-W23");
    }

    /// Without the reproducibility floor, so the standard errors can be checked exactly.
    fn no_floor() -> WeeklyParams {
        WeeklyParams {
            week_rel_sigma_floor: 0.0,
            ..WeeklyParams::default()
        }
    }

    #[test]
    fn the_floor_adds_in_quadrature() {
        let frames = [fv("A", MONDAY, 100.0), fv("A", MONDAY + HOUR, 100.0)];
        let w = aggregate(&frames, &WeeklyParams::default());
        // Identical frames: σ_b = 0 → pooled 0 → only the 5 % floor remains.
        assert!((w[0].sigma_random_g_m2 - 5.0).abs() < 1e-12);
    }

    #[test]
    fn median_is_robust_to_one_bad_frame_of_three() {
        let frames = [
            fv("A", MONDAY + HOUR, 100.0),
            fv("A", MONDAY + 2 * HOUR, 104.0),
            fv("A", MONDAY + 3 * HOUR, 900.0), // misaligned frame
        ];
        let w = aggregate(&frames, &no_floor());
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].dm_g_m2, 104.0);
        // MAD of {100,104,900} about 104 is 4 → σ_b = 5.93.
        assert!((w[0].spread_g_m2 - 4.0 * MAD_TO_SIGMA).abs() < 1e-9);
        let se = MEDIAN_SE_FACTOR * 4.0 * MAD_TO_SIGMA / 3f64.sqrt();
        assert!((w[0].sigma_random_g_m2 - se).abs() < 1e-9);
        assert!((w[0].dm_g() - 624.0).abs() < 1e-9);
    }

    #[test]
    fn interval_combines_calibration_and_random_in_quadrature() {
        // One frame alone: σ from the prior (no pairs anywhere in the field).
        let w = aggregate(&[fv("A", MONDAY, 200.0)], &no_floor());
        let sr = MEDIAN_SE_FACTOR * 0.10 * 200.0;
        assert!((w[0].sigma_random_g_m2 - sr).abs() < 1e-9);
        let rnd = Z95 * sr;
        assert!((w[0].low_g_m2 - (200.0 - 10f64.hypot(rnd))).abs() < 1e-9);
        assert!((w[0].high_g_m2 - (200.0 + 20f64.hypot(rnd))).abs() < 1e-9);
        assert!(w[0].low_g_m2 < 190.0 && w[0].high_g_m2 > 220.0);
    }

    #[test]
    fn single_frame_weeks_borrow_the_fields_pooled_spread() {
        // Plot B has pairs differing by 10 % and 20 % of their value → pooled RMS of
        // (σ_b/value) = sqrt(((0.1/√2)² + (0.2/√2)²)/2).
        let frames = [
            fv("B", MONDAY, 95.0),
            fv("B", MONDAY + HOUR, 105.0),
            fv("B", MONDAY + 7 * 24 * HOUR, 180.0),
            fv("B", MONDAY + 7 * 24 * HOUR + HOUR, 220.0),
            fv("A", MONDAY, 50.0),
        ];
        let w = aggregate(&frames, &no_floor());
        let a = w.iter().find(|w| w.plot_id == "A").unwrap();
        let pooled = ((0.005 + 0.02) / 2.0f64).sqrt();
        assert!((a.sigma_random_g_m2 - MEDIAN_SE_FACTOR * pooled * 50.0).abs() < 1e-9);
        let b1 = w.iter().find(|w| w.plot_id == "B").unwrap();
        assert_eq!(b1.dm_g_m2, 100.0);
        assert!((b1.spread_g_m2 - 10.0 / 2f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn rejected_frames_count_but_never_enter_the_value() {
        let mut bad = fv("A", MONDAY + HOUR, 5000.0);
        bad.accepted = false;
        let frames = [fv("A", MONDAY, 100.0), bad.clone()];
        let w = aggregate(&frames, &WeeklyParams::default());
        assert_eq!((w[0].frames_used, w[0].frames_rejected), (1, 1));
        assert_eq!(w[0].dm_g_m2, 100.0);
        let only_bad = aggregate(&[bad], &WeeklyParams::default());
        assert_eq!(only_bad[0].frames_used, 0);
        assert!(!only_bad[0].has_value());
    }

    #[test]
    fn input_order_does_not_change_the_result() {
        let mut frames = vec![
            fv("A", MONDAY, 100.0),
            fv("A", MONDAY + HOUR, 120.0),
            fv("B", MONDAY, 80.0),
            fv("A", MONDAY + 8 * 24 * HOUR, 160.0),
        ];
        let a = aggregate(&frames, &WeeklyParams::default());
        frames.reverse();
        let b = aggregate(&frames, &WeeklyParams::default());
        // Debug text compares NaN fields too (NaN != NaN under PartialEq).
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_eq!(a.len(), 3);
        // Mean stamp of the two-frame week is half an hour past Monday midnight.
        assert!((a[0].t_days - (MONDAY as f64 + 0.5 * HOUR as f64) / NS_PER_DAY).abs() < 1e-9);
    }
}
