//! Deceleration flags: `none`, `watch`, `alert`, each with its reason in words.
//!
//! # The rule, for the agronomist
//!
//! Each week every plot gets a growth rate (g/m²/day, since its previous scan). What matters
//! for blight is not a slow plot — plots differ in vigour all season — but a plot that *slows
//! down more than its neighbours do*. So the rule compares each plot's change of growth rate
//! with the change of the **field's** growth rate: the median rate of the *other* plots
//! scanned the same weeks, scaled to the light this plot's canopy intercepts (its canopy
//! cover over the field's median cover, at the earlier of the two weeks compared). A crop
//! grows by the radiation its canopy intercepts (Monteith 1977: growth = RUE × PAR × the
//! share intercepted, which the ground cover approximates), so while canopies are open a
//! plot with more cover grows faster, and once they close every plot gains about alike,
//! whatever its dry matter. Scaled by dry matter instead, a vigorous plot was expected to
//! gain in proportion to its size after canopy closure, and fell "behind" while growing as
//! fast as the rest (rows-97 seed 22: two healthy plots on alert in July). A field that
//! *loses* dry matter (senescence: leaves shed) loses in proportion to what stands, so
//! there the dry matter ratio scales; so it does where cover was not measured (or is under
//! [`MIN_COVER`]). A whole field that slows (the season turning, senescence, drought) moves
//! that median too; one plot falling behind does not.
//!
//! A plot's **drop** this week is the change of its growth rate since one or two scans ago,
//! minus the field's (scaled) change over the same scans — whichever of the two spans shows
//! the larger drop; two scans catch a drop that started mid-way between drives. The drop is
//! compared with its own uncertainty σ, computed from the frame-to-frame spread of the weekly
//! values involved (see `growth` for the arithmetic, which includes the covariance of shared
//! weeks, the noise of the field's median and of the size ratio), as z = drop / σ. Then:
//!
//! - **watch** — the drop is more than [`FlagParams::k_sigma`] (2) times its uncertainty and
//!   at least [`FlagParams::min_drop_g_m2_day`] (1 g/m²/day = 10 kg/ha/day), for the first
//!   time; or the plot has *lost ground* over its last one or two scans (below). Reads:
//!   *slowed more than the field; check next week.* The lost-ground test sees a plot whose
//!   growth stopped or reversed at the first scan: it rests on one difference of weekly
//!   values, where a change of pace rests on two.
//!
//!   Its σ is the modelled one (the four weekly values' σ) updated by the field's *measured*
//!   scatter of the same statistic over the same weeks: 1.4826·MAD over the field's plots of
//!   their shortfall against their own leave-one-out field, relative to their dry matter,
//!   with the model weighted as [`FlagParams::model_weight_plots`] (2) plots, and kept only
//!   where it narrows σ. The weekly σ carries a floor for what one drive shares (light,
//!   wind, leaf posture); much of that is common to the field and cancels in a
//!   field-relative difference, so the model is an upper bound there, and the field shows
//!   how far healthy plots really stray from each other.
//! - **alert** — the next scan confirms it: the plot was on watch (or alert) last week and
//!   either its pace is still more than `k_sigma` σ (and the minimum drop) below the pace it
//!   had before the drop, or it has *lost ground*: since the week before the drop it gained
//!   more than `k_sigma` σ (and the minimum drop times the days) less dry matter than the
//!   other plots' median gain predicts for a plot of its cover (`k·(m_i − m_r)` against
//!   `d_i − d_r`, `k` the cover ratio). The second test keeps a plot whose dry matter collapsed in one week and then went
//!   on falling more slowly on alert — its pace no longer drops, but it stays behind. Reads:
//!   *this plot is falling behind its neighbours — possible blight or another local stress;
//!   go and look.*
//! - **none** — otherwise. The reason then says whether the plot is in step with the field,
//!   or slowed *together with* the whole field (field median delta given), which points at
//!   the season, senescence or drought rather than this plot.
//!
//! Once a plot is on watch, its pace before the drop (the earlier of the two scans compared)
//! is kept as its reference, so a plot that stopped growing stays on alert in the following
//! weeks instead of looking "steady". The flag clears when its pace relative to the field
//! comes back within `k_sigma` σ of that reference.
//!
//! When fewer than [`FlagParams::min_field_plots`] (3) other plots have a growth rate that
//! week, there is no field to compare with: the plot's own rate history is used and the flag
//! is capped at **watch** (its own slowdown could be the season), which the reason says.
//!
//! One bad weekly value cannot raise an alert on its own: a value read too low makes one
//! week's pace low and the next week's high, a value read too high the reverse; an alert needs
//! the pace to *stay* down for two scans. So a plot is flagged (watch) at the first scan after
//! a drop and alerted at the second.
//!
//! # Failure modes
//!
//! Weeks without a growth rate (the first scan, weeks whose frames were all rejected) get
//! `none` with the reason.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::growth::{LinComb, rate_combinations};
use super::opening::{CoverFall, FieldCover, cover};
use super::weekly::{WeekKey, WeeklyValue, spread};
use crate::stats::median;

/// Smallest canopy cover (share of the plot) that scales a plot's expected growth; below
/// it the dry matter ratio does (a few seedlings' cover is mostly noise).
pub const MIN_COVER: f64 = 0.05;

/// One-sigma noise of a week's canopy cover, as a share of the plot: twice the 0–1 point
/// week-to-week change of a healthy closed canopy ([`FlagParams::min_cover_drop`]).
const COVER_SIGMA: f64 = 0.02;

/// √(π/2): the median's standard error relative to the mean's, for normal data.
pub(super) const MEDIAN_SE_FACTOR: f64 = 1.253_314_137_315_500_3;

/// Flag rule parameters. The report has no flag rule (its section 5 only says "a
/// deceleration in new growth could indicate plant stress"); with normal noise a healthy
/// plot is on watch in ~2–3 % of its weeks and on alert (two confirming scans, correlated
/// through the shared reference week) in well under 1 %.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlagParams {
    /// How many σ a drop must exceed to count (watch, and its confirmation to alert). Default 2.
    pub k_sigma: f64,
    /// Smallest drop of the growth rate worth flagging, g/m²/day. Default 1 (10 kg/ha/day,
    /// a few per cent of a potato crop's peak growth of 15–25 g/m²/day).
    pub min_drop_g_m2_day: f64,
    /// Other plots with a growth rate the same week needed for the field comparison.
    /// Default 3 (a median of fewer is one plot's noise).
    pub min_field_plots: usize,
    /// Weight of the modelled uncertainty of a shortfall against the field's own scatter,
    /// in plots' worth of evidence: σ² = (n·σ_field² + w·σ_model²) / (n + w), where the
    /// field's scatter is measured on its n plots the same weeks. Default 2: six plots
    /// outweigh the model three to one, three plots barely half, so a small field leans on
    /// the model (a Bayesian update of the variance with the model as a prior of two
    /// observations; not from the report).
    pub model_weight_plots: f64,
    /// Smallest fall of a plot's canopy cover, as a share of the plot, that counts as the
    /// canopy opening ([`super::opening`]): the plot's own cover and its cover against the
    /// field's must both fall this much. Default 0.03: three times the 0–1 point week-to-week
    /// change of a healthy closed canopy on the simulated seasons, and a fifth of the gap
    /// one missing plant leaves in a six-plant plot.
    pub min_cover_drop: f64,
}

impl Default for FlagParams {
    fn default() -> Self {
        FlagParams {
            k_sigma: 2.0,
            min_drop_g_m2_day: 1.0,
            min_field_plots: 3,
            model_weight_plots: 2.0,
            min_cover_drop: 0.03,
        }
    }
}

/// The flag levels.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Flag {
    /// Nothing beyond what the uncertainty explains.
    #[default]
    None,
    /// Slowed more than expected; look again next week.
    Watch,
    /// Falling behind the field; go and look.
    Alert,
}

impl Flag {
    /// `none`, `watch` or `alert`.
    pub fn as_str(self) -> &'static str {
        match self {
            Flag::None => "none",
            Flag::Watch => "watch",
            Flag::Alert => "alert",
        }
    }
}

impl std::fmt::Display for Flag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The decision for one plot-week.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlagDecision {
    /// The level.
    pub flag: Flag,
    /// Why, in words an agronomist can check.
    pub reason: String,
    /// The drop of the (relative) growth rate the decision rests on, g/m²/day (`NaN` if none).
    pub drop_g_m2_day: f64,
    /// drop / σ (`NaN` if none).
    pub z: f64,
    /// Other plots the field comparison used (0: own history only).
    pub field_plots: usize,
    /// How far the plot's canopy cover fell beyond the field's, share of the plot, when its
    /// canopy opened ([`super::opening`]; `NaN` otherwise).
    #[serde(default = "nan")]
    pub cover_fall: f64,
}

fn nan() -> f64 {
    f64::NAN
}

impl FlagDecision {
    fn none(reason: impl Into<String>) -> Self {
        FlagDecision {
            flag: Flag::None,
            reason: reason.into(),
            drop_g_m2_day: f64::NAN,
            z: f64::NAN,
            field_plots: 0,
            cover_fall: f64::NAN,
        }
    }
}

/// One plot's growth in one week, as the field comparison needs it.
#[derive(Debug, Clone, Copy)]
struct PlotWeek {
    plot: usize,
    rate: f64,
    rate_var: f64,
    /// Its own delta (`NaN` without one).
    delta: f64,
    dm: f64,
    dm_var: f64,
    /// Its canopy cover, when measured.
    cover: Option<f64>,
}

/// What the other plots of the field did in one week.
#[derive(Debug, Clone, Copy)]
struct FieldMedian {
    /// Their median growth rate, g/m²/day.
    rate: f64,
    /// The variance of that median.
    rate_var: f64,
    /// How many.
    plots: usize,
    /// Their median dry matter, g/m².
    dm: f64,
    /// The variance of that median.
    dm_var: f64,
    /// Their median canopy cover, when every one of them measured it.
    cover: Option<f64>,
}

/// The field comparison for one plot and week (`None`: too few other plots).
#[derive(Debug, Clone, Copy)]
struct FieldWeek {
    others: Option<FieldMedian>,
}

struct PlotSeries<'a> {
    series: &'a [WeeklyValue],
    d: Vec<f64>,
    sigma: Vec<f64>,
    rates: Vec<Option<LinComb>>,
}

/// Flag every plot-week of a field. `plots[p]` is plot p's weekly series ordered by time;
/// the result has the same shape.
pub fn flag_field(plots: &[&[WeeklyValue]], params: &FlagParams) -> Vec<Vec<FlagDecision>> {
    let ps: Vec<PlotSeries> = plots
        .iter()
        .map(|s| PlotSeries {
            series: s,
            d: s.iter().map(|w| w.dm_g_m2).collect(),
            sigma: s.iter().map(|w| w.sigma_random_g_m2).collect(),
            rates: rate_combinations(s),
        })
        .collect();
    let mut by_week: std::collections::BTreeMap<WeekKey, Vec<PlotWeek>> = Default::default();
    for (p, s) in ps.iter().enumerate() {
        let mut prev: Option<&LinComb> = None;
        for (i, r) in s.rates.iter().enumerate() {
            if let Some(r) = r {
                let delta = prev.map_or(f64::NAN, |q| r.minus(q).value(&s.d));
                by_week.entry(s.series[i].week).or_default().push(PlotWeek {
                    plot: p,
                    rate: r.value(&s.d),
                    rate_var: r.variance(&s.sigma),
                    delta,
                    dm: s.d[i],
                    dm_var: s.sigma[i] * s.sigma[i],
                    cover: cover(&s.series[i]),
                });
                prev = Some(r);
            } else if s.series[i].has_value() {
                prev = None;
            }
        }
    }
    let field = |p: usize, week: WeekKey| -> FieldWeek {
        let Some(all) = by_week.get(&week) else {
            return FieldWeek { others: None };
        };
        let others: Vec<_> = all.iter().filter(|o| o.plot != p).collect();
        if others.len() < params.min_field_plots {
            return FieldWeek { others: None };
        }
        let rates: Vec<f64> = others.iter().map(|o| o.rate).collect();
        let vars: Vec<f64> = others.iter().map(|o| o.rate_var).collect();
        let dms: Vec<f64> = others.iter().map(|o| o.dm).collect();
        let dm_vars: Vec<f64> = others.iter().map(|o| o.dm_var).collect();
        let covers: Option<Vec<f64>> = others.iter().map(|o| o.cover).collect();
        let n = others.len() as f64;
        FieldWeek {
            others: Some(FieldMedian {
                rate: median(&rates),
                rate_var: MEDIAN_SE_FACTOR.powi(2) * median(&vars) / n,
                plots: others.len(),
                dm: median(&dms),
                dm_var: MEDIAN_SE_FACTOR.powi(2) * median(&dm_vars) / n,
                cover: covers.map(|c| median(&c)),
            }),
        }
    };
    let field_delta = |week: WeekKey| -> f64 {
        let ds: Vec<f64> = by_week
            .get(&week)
            .map(|all| {
                all.iter()
                    .map(|o| o.delta)
                    .filter(|d| d.is_finite())
                    .collect()
            })
            .unwrap_or_default();
        if ds.is_empty() { f64::NAN } else { median(&ds) }
    };

    let index: Vec<HashMap<WeekKey, usize>> = ps
        .iter()
        .map(|s| {
            s.series
                .iter()
                .enumerate()
                .filter(|(_, w)| w.has_value())
                .map(|(i, w)| (w.week, i))
                .collect()
        })
        .collect();
    // The field's own scatter of relative shortfalls between two weeks: every plot's gain
    // less what its leave-one-out field predicts, over its dry matter at the earlier week;
    // 1.4826·MAD, so one blighted plot does not widen it. Every plot asks for the same pairs
    // of weeks, so each is measured once.
    let measured: std::cell::RefCell<HashMap<(WeekKey, WeekKey), Option<FieldScatter>>> =
        Default::default();
    let scatter = |wi: WeekKey, wr: WeekKey| -> Option<FieldScatter> {
        if let Some(&known) = measured.borrow().get(&(wi, wr)) {
            return known;
        }
        let x: Vec<f64> = ps
            .iter()
            .enumerate()
            .filter_map(|(j, s)| {
                let (&i, &r) = (index[j].get(&wi)?, index[j].get(&wr)?);
                // relative to the dry matter: none yet, no relative shortfall
                if s.d[r] <= 0.0 || s.d[r].is_nan() {
                    return None;
                }
                let sf = shortfall_model(s, i, r, &field(j, wi), &field(j, wr))?;
                Some(sf.g_m2 / s.d[r])
            })
            .collect();
        let found = (x.len() > params.min_field_plots).then(|| FieldScatter {
            rel_sigma: spread(&x),
            plots: x.len(),
        });
        measured.borrow_mut().insert((wi, wr), found);
        found
    };

    let cover = FieldCover::new(plots);
    ps.iter()
        .enumerate()
        .map(|(p, s)| {
            let ctx = FieldContext {
                field: &field,
                field_delta: &field_delta,
                scatter: &scatter,
                cover: &cover,
            };
            flag_plot(p, s, &ctx, params)
        })
        .collect()
}

/// The field's measured scatter of relative shortfalls between two weeks.
#[derive(Debug, Clone, Copy)]
struct FieldScatter {
    /// σ of a plot's shortfall over its dry matter at the earlier week.
    rel_sigma: f64,
    /// Plots it was measured on.
    plots: usize,
}

/// What a plot's flags compare it with.
struct FieldContext<'a> {
    field: &'a dyn Fn(usize, WeekKey) -> FieldWeek,
    field_delta: &'a dyn Fn(WeekKey) -> f64,
    scatter: &'a dyn Fn(WeekKey, WeekKey) -> Option<FieldScatter>,
    cover: &'a FieldCover<'a>,
}

/// How far a plot fell behind the field since week `since`.
#[derive(Debug, Clone, Copy)]
struct Shortfall {
    since: usize,
    /// `(d_i − d_r) − k·(m_i − m_r)`, `k` the [`Scale`] (`d_r / m_r` by dry matter, where
    /// it equals `d_i − k·m_i`): the plot's gain less the gain the other plots' median
    /// predicts for its light, g/m² (negative: behind).
    g_m2: f64,
    sigma: f64,
    z: f64,
    days: f64,
    plots: usize,
}

/// How a plot's growth compares with the field's: the factor `k` the field's gains and
/// changes of pace are scaled by for this plot, from week `r`, and its σ.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scale {
    /// The plot's canopy cover over the field's median: the light each intercepts.
    Cover { k: f64, sigma: f64 },
    /// The plot's dry matter over the field's median, where cover was not measured.
    DryMatter { k: f64, sigma: f64 },
}

impl Scale {
    fn k_sigma(self) -> (f64, f64) {
        match self {
            Scale::Cover { k, sigma } | Scale::DryMatter { k, sigma } => (k, sigma),
        }
    }
}

/// [`Scale`] of plot-week `r` against the field's median `fr` (module docs), for a field
/// that is `growing` (gaining dry matter) or losing it; `None` when neither cover nor dry
/// matter gives one.
fn scale(s: &PlotSeries, r: usize, fr: &FieldMedian, growing: bool) -> Option<Scale> {
    if growing
        && let (Some(c), Some(fc)) = (cover(&s.series[r]), fr.cover)
        && c >= MIN_COVER
        && fc >= MIN_COVER
    {
        let k = c / fc;
        return Some(Scale::Cover {
            k,
            sigma: k * COVER_SIGMA / c,
        });
    }
    (fr.dm > 0.0 && s.d[r] > 0.0).then(|| {
        let k = s.d[r] / fr.dm;
        Scale::DryMatter {
            k,
            sigma: k * s.sigma[r] / s.d[r],
        }
    })
}

/// The shortfall with its σ from the weekly values' modelled uncertainties alone.
fn shortfall_model(
    s: &PlotSeries,
    i: usize,
    r: usize,
    fw_i: &FieldWeek,
    fw_r: &FieldWeek,
) -> Option<Shortfall> {
    let (fi, fr) = (fw_i.others?, fw_r.others?);
    let (g, var) = match scale(s, r, &fr, fi.dm > fr.dm)? {
        Scale::Cover { k, sigma: sk } => {
            // g = (d_i − d_r) − k·(m_i − m_r); first-order propagation, k's noise its own.
            let field_gain = fi.dm - fr.dm;
            let g = s.d[i] - s.d[r] - k * field_gain;
            let var = s.sigma[i].powi(2)
                + s.sigma[r].powi(2)
                + k * k * (fi.dm_var + fr.dm_var)
                + (sk * field_gain).powi(2);
            (g, var)
        }
        Scale::DryMatter { k, .. } => {
            // g = d_i − d_r·m_i/m_r; first-order propagation of the four independent errors.
            let g = s.d[i] - k * fi.dm;
            let ratio = fi.dm / fr.dm;
            let var = s.sigma[i].powi(2)
                + (ratio * s.sigma[r]).powi(2)
                + k * k * fi.dm_var
                + (k * ratio).powi(2) * fr.dm_var;
            (g, var)
        }
    };
    let sigma = var.sqrt();
    let days = s.series[i].t_days - s.series[r].t_days;
    (sigma > 0.0 && days > 0.0).then_some(Shortfall {
        since: r,
        g_m2: g,
        sigma,
        z: g / sigma,
        days,
        plots: fi.plots.min(fr.plots),
    })
}

/// The shortfall of plot-week `i` since week `r`, its σ the modelled one updated by the
/// field's measured scatter over the same weeks ([`FlagParams::model_weight_plots`]) where
/// that narrows it.
///
/// Why measure: the weekly values' σ carries a week-to-week floor for what one drive
/// shares (light, wind, leaf posture). Much of that is common to every plot of the drive
/// and cancels against the field, so the modelled σ of a *field-relative* change is an
/// upper bound; how far plots really scatter about the field is read off the field itself.
fn shortfall(
    s: &PlotSeries,
    i: usize,
    r: usize,
    p: usize,
    ctx: &FieldContext,
    params: &FlagParams,
) -> Option<Shortfall> {
    let (wi, wr) = (s.series[i].week, s.series[r].week);
    let mut sf = shortfall_model(s, i, r, &(ctx.field)(p, wi), &(ctx.field)(p, wr))?;
    // The field's scatter is relative to dry matter: it says nothing of a plot without any.
    if let Some(sc) = (ctx.scatter)(wi, wr).filter(|_| s.d[r] > 0.0) {
        let n = sc.plots as f64;
        let w = params.model_weight_plots.max(0.0);
        let field_var = (sc.rel_sigma * s.d[r]).powi(2);
        let var = (n * field_var + w * sf.sigma * sf.sigma) / (n + w);
        // Only ever narrower: a field scattered wider than the model is a field whose plots
        // really differ (blight spreading through it), which is no reason to hear less.
        if var > 0.0 && var < sf.sigma * sf.sigma {
            sf.sigma = var.sqrt();
            sf.z = sf.g_m2 / sf.sigma;
        }
    }
    Some(sf)
}

fn flag_plot(
    p: usize,
    s: &PlotSeries,
    ctx: &FieldContext,
    params: &FlagParams,
) -> Vec<FlagDecision> {
    let (field, field_delta) = (ctx.field, ctx.field_delta);
    let mut out = Vec::with_capacity(s.series.len());
    // Weeks with a rate so far, and the locked reference week of an ongoing episode.
    let mut rated: Vec<usize> = Vec::new();
    let mut episode: Option<usize> = None;
    let mut prev_flag = Flag::None;
    for (i, w) in s.series.iter().enumerate() {
        let Some(rate_i) = &s.rates[i] else {
            out.push(FlagDecision::none(if w.has_value() {
                "first scan with a value: no growth rate yet"
            } else {
                "no accepted frame this week"
            }));
            continue;
        };
        let refs: Vec<usize> = match episode {
            Some(r) => vec![r],
            None => rated.iter().rev().take(2).copied().collect(),
        };
        rated.push(i);
        if refs.is_empty() {
            out.push(FlagDecision::none(
                "second scan: growth rate, but no change yet",
            ));
            continue;
        }
        let fw_i = field(p, w.week);
        // The most negative drop over the candidate reference weeks.
        let mut best: Option<(f64, f64, usize, usize)> = None; // (z, drop, ref, n_field)
        for &r in &refs {
            let Some(rate_r) = &s.rates[r] else { continue };
            let fw_r = field(p, s.series[r].week);
            let comb = rate_i.minus(rate_r);
            let mut drop = comb.value(&s.d);
            let mut var = comb.variance(&s.sigma);
            let mut n_field = 0;
            if let (Some(fi), Some(fr)) = (fw_i.others, fw_r.others) {
                // The plot's growth relative to the field's at week r, and its noise.
                let (size, size_sigma) = scale(s, r, &fr, fi.rate > 0.0 && fr.rate > 0.0)
                    .map_or((1.0, 0.0), Scale::k_sigma);
                let field_change = fi.rate - fr.rate;
                drop -= size * field_change;
                var +=
                    size * size * (fi.rate_var + fr.rate_var) + (size_sigma * field_change).powi(2);
                n_field = fi.plots.min(fr.plots);
            }
            let z = if var > 0.0 {
                drop / var.sqrt()
            } else {
                f64::NAN
            };
            if z.is_finite() && best.is_none_or(|b| z < b.0) {
                best = Some((z, drop, r, n_field));
            }
        }
        let Some((z, drop, r, n_field)) = best else {
            out.push(FlagDecision::none("no uncertainty for this week's change"));
            continue;
        };
        let significant = |k: f64| z <= -k && drop <= -params.min_drop_g_m2_day;
        let week_r = s.series[r].week;
        let sigma = drop / z;
        let lost_ground =
            |b: &Shortfall| b.z <= -params.k_sigma && b.g_m2 <= -params.min_drop_g_m2_day * b.days;
        // Outside an episode, the dry matter the plot fell behind the field over the last one
        // or two scans: a plot whose growth stopped or reversed shows it at the first scan,
        // with half the noise of a change of pace (one difference of weekly values, not two).
        let lost = if episode.is_none() {
            refs.iter()
                .filter_map(|&r| shortfall(s, i, r, p, ctx, params))
                .filter(|b| b.z.is_finite())
                .min_by(|a, b| a.z.total_cmp(&b.z))
                .filter(lost_ground)
        } else {
            None
        };
        // Confirmation by what the plot lost: on watch, the dry matter it has fallen behind
        // the field's trajectory since the pace before the drop.
        let behind = match (prev_flag >= Flag::Watch, episode) {
            (true, Some(r0)) => shortfall(s, i, r0, p, ctx, params),
            _ => None,
        };
        // The canopy's cover ([`super::opening`]): outside an episode, an opening over the
        // last one or two scans; on watch, a cover still open since the week before the
        // drop confirms, as lost dry matter does.
        let opened = if episode.is_none() {
            refs.iter()
                .filter_map(|&r| ctx.cover.fall(p, i, r))
                .filter(|f| f.opened(params))
                .min_by(|a, b| a.z.total_cmp(&b.z))
        } else {
            None
        };
        let still_open = match (prev_flag >= Flag::Watch, episode) {
            (true, Some(r0)) => ctx.cover.fall(p, i, r0).filter(|f| f.opened(params)),
            _ => None,
        };
        let confirmed_dm = behind.as_ref().is_some_and(lost_ground);
        let slowed_dm = significant(params.k_sigma) || lost.is_some();
        let confirmed = confirmed_dm || still_open.is_some();
        let slowed = slowed_dm || opened.is_some();
        // What the cover alone decided, for the reason.
        let by_cover = (!confirmed_dm && !slowed_dm)
            .then_some(still_open.or(opened))
            .flatten();
        let mut flag = if confirmed || (slowed && prev_flag >= Flag::Watch) {
            Flag::Alert
        } else if slowed {
            Flag::Watch
        } else {
            Flag::None
        };
        let lost_only = lost.filter(|_| !significant(params.k_sigma));
        let reason = if let Some(c) = by_cover {
            cover_reason(flag, &c, s.series[c.since].week)
        } else if let (Flag::Watch, Some(b)) = (flag, lost_only) {
            format!(
                "gained {:.0} ± {:.0} g/m² less dry matter than the other {} plots' growth \
                 since {} predicts ({:.1}σ) — check next week",
                -b.g_m2, b.sigma, b.plots, s.series[b.since].week, b.z
            )
        } else if let (true, Some(b)) = (confirmed, behind) {
            format!(
                "fell behind the field: {:.0} ± {:.0} g/m² less dry matter than the other {} \
                 plots' growth since {} predicts ({:.1}σ) — possible blight or local stress",
                -b.g_m2, b.sigma, b.plots, s.series[b.since].week, b.z
            )
        } else if n_field > 0 {
            match flag {
                Flag::Alert if prev_flag >= Flag::Watch => format!(
                    "still falling behind the field: pace {:.1} ± {:.1} g/m²/day below its pace \
                     relative to the other {n_field} plots in {week_r} ({z:.1}σ) — possible \
                     blight or local stress",
                    -drop, sigma
                ),
                Flag::Alert => format!(
                    "fell behind the field: growth slowed {:.1} ± {:.1} g/m²/day more than the \
                     other {n_field} plots since {week_r} ({z:.1}σ) — possible blight or local \
                     stress",
                    -drop, sigma
                ),
                Flag::Watch => format!(
                    "slowed {:.1} ± {:.1} g/m²/day more than the other {n_field} plots since \
                     {week_r} ({z:.1}σ) — check next week",
                    -drop, sigma
                ),
                Flag::None => {
                    let own = rate_i.minus(s.rates[r].as_ref().unwrap_or(rate_i));
                    let own_drop = own.value(&s.d);
                    let own_z = own_drop / own.variance(&s.sigma).sqrt();
                    let fd = field_delta(w.week);
                    // Only a field that slowed at least half as much explains this plot's
                    // slowing; otherwise the numbers say how far it is from significant.
                    if own_z <= -params.k_sigma && fd < 0.0 && fd <= 0.5 * own_drop {
                        format!(
                            "slowed {:.1} g/m²/day since {week_r}, with the whole field (median \
                             change {fd:.1} g/m²/day): season, senescence or drought, not this \
                             plot alone",
                            -own_drop
                        )
                    } else {
                        format!(
                            "in step with the field: pace relative to the other {n_field} plots \
                             changed {drop:+.1} ± {sigma:.1} g/m²/day since {week_r}"
                        )
                    }
                }
            }
        } else {
            // Own history only: its own slowdown could be the season, so at most watch.
            if flag == Flag::Alert {
                flag = Flag::Watch;
            }
            match flag {
                Flag::None => format!(
                    "growth rate changed {drop:+.1} ± {sigma:.1} g/m²/day since {week_r} (own \
                     history only: fewer than {} other plots scanned this week)",
                    params.min_field_plots
                ),
                _ => format!(
                    "growth slowed {:.1} ± {:.1} g/m²/day since {week_r} ({z:.1}σ); own history \
                     only (fewer than {} other plots scanned this week), so it may be the season \
                     — check next week",
                    -drop, sigma, params.min_field_plots
                ),
            }
        };
        // An episode keeps the earliest compared week as the pace before the drop (a week
        // read too high must not become the baseline of the next week's confirmation).
        episode = match flag {
            Flag::None => None,
            _ => episode.or(refs.last().copied()),
        };
        prev_flag = flag;
        let (drop, z, n_field) = match (confirmed, behind, lost_only) {
            (true, Some(b), _) | (false, _, Some(b)) => (b.g_m2 / b.days, b.z, b.plots),
            _ => (drop, z, n_field),
        };
        out.push(FlagDecision {
            flag,
            reason,
            drop_g_m2_day: drop,
            z,
            field_plots: n_field,
            cover_fall: still_open.or(opened).map_or(f64::NAN, |c| c.fall),
        });
    }
    out
}

/// The reason of a flag the canopy's cover alone raised.
fn cover_reason(flag: Flag, c: &CoverFall, since: WeekKey) -> String {
    let pct = |v: f64| 100.0 * v;
    let what = format!(
        "canopy cover {:.0} % → {:.0} % since {since} while the other {} plots' changed \
         {:+.1} points: {:.0} ± {:.0} points more ({:.1}σ)",
        pct(c.then),
        pct(c.now),
        c.plots,
        pct(c.field),
        -pct(c.fall),
        pct(c.sigma),
        c.z
    );
    match flag {
        Flag::Alert => format!(
            "canopy still open: {what} — possible blight (defoliation) or local damage; go and \
             look"
        ),
        _ => format!("canopy opened: {what} — gaps (defoliation?); check next week"),
    }
}

#[cfg(test)]
mod tests {
    use super::super::weekly::test_week;
    use super::*;

    /// A plot scanned weekly, dm given per week, σ fixed.
    fn plot(id: &str, dm: &[f64], sigma: f64) -> Vec<WeeklyValue> {
        dm.iter()
            .enumerate()
            .map(|(i, &d)| test_week(id, i, d, sigma))
            .collect()
    }

    /// Cumulative dry matter from weekly rates (g/m²/day), scaled by `vigour`.
    fn from_rates(rates: &[f64], vigour: f64) -> Vec<f64> {
        let mut d = vec![5.0];
        for r in rates {
            let last = *d.last().unwrap();
            d.push(last + 7.0 * r * vigour);
        }
        d
    }

    const HEALTHY: [f64; 9] = [2.0, 6.0, 12.0, 18.0, 20.0, 20.0, 16.0, 8.0, 2.0];

    fn flags(plots: &[Vec<WeeklyValue>]) -> Vec<Vec<FlagDecision>> {
        let refs: Vec<&[WeeklyValue]> = plots.iter().map(|p| p.as_slice()).collect();
        flag_field(&refs, &FlagParams::default())
    }

    #[test]
    fn healthy_field_with_senescence_raises_nothing() {
        // Five plots of different vigour; the field's senescence (weeks 7–9) slows all of
        // them alike.
        let plots: Vec<_> = [0.8, 0.9, 1.0, 1.1, 1.2]
            .iter()
            .enumerate()
            .map(|(k, &v)| plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 5.0))
            .collect();
        let f = flags(&plots);
        for (p, fp) in f.iter().enumerate() {
            for (i, d) in fp.iter().enumerate() {
                assert_eq!(d.flag, Flag::None, "plot {p} week {i}: {}", d.reason);
            }
        }
        // The senescence weeks say that the field slowed, in words.
        let late = &f[2][8].reason;
        assert!(late.contains("whole field"), "{late}");
        assert!(f[2][0].reason.contains("first scan"));
        assert!(f[2][1].reason.contains("second scan"));
    }

    #[test]
    fn blighted_plot_is_watched_then_alerted_and_stays_alerted() {
        // Blight from week 4: growth stops.
        let mut rates = HEALTHY;
        for r in rates.iter_mut().skip(4) {
            *r = 0.0;
        }
        let mut plots: Vec<_> = [0.9, 1.0, 1.1, 1.05]
            .iter()
            .enumerate()
            .map(|(k, &v)| plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 8.0))
            .collect();
        plots.push(plot("B", &from_rates(&rates, 1.0), 8.0));
        let f = flags(&plots);
        let b = &f[4];
        // Index 5 is the first week whose rate covers the blighted interval (rates[4]).
        for (i, d) in b.iter().enumerate().take(5) {
            assert_eq!(d.flag, Flag::None, "week {i} before onset: {}", d.reason);
        }
        assert!(b[5].flag >= Flag::Watch, "{:?}", b[5]);
        assert_eq!(b[6].flag, Flag::Alert, "{:?}", b[6]);
        assert!(b[6].reason.contains("blight"), "{}", b[6].reason);
        // Stays on alert while it does not grow and the field still does.
        assert_eq!(b[7].flag, Flag::Alert, "{:?}", b[7]);
        for (p, fp) in f.iter().take(4).enumerate() {
            assert!(fp.iter().all(|d| d.flag == Flag::None), "healthy plot {p}");
        }
    }

    /// Closed canopies gain alike, whatever their dry matter (each intercepts the same
    /// light): six plots that differ threefold in dry matter after canopy closure, all
    /// gaining 70 g/m² a week, stay quiet when their cover (all 95–99 %) scales the field's
    /// gain. Scaled by dry matter (no cover measured), the largest plot is expected to gain
    /// half as much again as the field, and falls "behind" while growing as fast.
    #[test]
    fn closed_canopies_that_gain_alike_stay_quiet_whatever_their_size() {
        let bases = [250.0, 320.0, 380.0, 450.0, 600.0, 750.0];
        let series = |with_cover: bool| -> Vec<Vec<WeeklyValue>> {
            bases
                .iter()
                .enumerate()
                .map(|(k, &b)| {
                    let dm: Vec<f64> = (0..8).map(|i| b + 70.0 * i as f64).collect();
                    let mut p = plot(&format!("P{k}"), &dm, 8.0);
                    for (i, w) in p.iter_mut().enumerate() {
                        w.canopy_cover = with_cover.then_some(0.95 + 0.005 * ((i + k) % 5) as f64);
                    }
                    p
                })
                .collect()
        };
        let f = flags(&series(true));
        for (k, fp) in f.iter().enumerate() {
            for d in fp {
                assert_eq!(d.flag, Flag::None, "plot {k}: {}", d.reason);
            }
        }
        let by_dm = flags(&series(false));
        assert!(
            by_dm[5].iter().any(|d| d.flag != Flag::None),
            "the dry matter ratio expects the largest plot to gain more: {:?}",
            by_dm[5].iter().map(|d| &d.reason).collect::<Vec<_>>()
        );
    }

    /// A field losing dry matter (senescence) loses in proportion to what stands: there the
    /// dry matter ratio scales, not the cover, so plots of different size that each shed the
    /// same share stay quiet.
    #[test]
    fn a_field_shedding_alike_in_proportion_stays_quiet() {
        let plots: Vec<Vec<WeeklyValue>> = [300.0, 400.0, 500.0, 650.0, 800.0]
            .iter()
            .enumerate()
            .map(|(k, &peak)| {
                let dm: Vec<f64> = (0..8).map(|i| peak * 0.93f64.powi(i)).collect();
                let mut p = plot(&format!("P{k}"), &dm, 6.0);
                for w in &mut p {
                    w.canopy_cover = Some(0.97);
                }
                p
            })
            .collect();
        for (k, fp) in flags(&plots).iter().enumerate() {
            for d in fp {
                assert_eq!(d.flag, Flag::None, "plot {k}: {}", d.reason);
            }
        }
    }

    #[test]
    fn a_canopy_opening_while_its_dry_matter_keeps_pace_is_watched_then_alerted() {
        // Defoliation as the growth rule cannot yet see it: the plot's dry matter stays in
        // step, but gaps open in its closed canopy from week 6 while the field's cover holds
        // within a point.
        let jitter = [0.004, -0.006, 0.002, 0.007, -0.003, 0.005];
        let cover =
            |k: usize, i: usize| Some((0.6 + 0.1 * i as f64).min(0.985) + jitter[(i + k) % 6]);
        let mut plots: Vec<_> = [0.9, 1.0, 1.1, 1.05, 0.95]
            .iter()
            .enumerate()
            .map(|(k, &v)| {
                let mut p = plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 8.0);
                for (i, w) in p.iter_mut().enumerate() {
                    w.canopy_cover = cover(k, i);
                }
                p
            })
            .collect();
        let mut d = plot("D", &from_rates(&HEALTHY, 1.0), 8.0);
        for (i, w) in d.iter_mut().enumerate() {
            w.canopy_cover = match i {
                6 => Some(0.93),
                7 => Some(0.86),
                8 | 9 => Some(0.80),
                _ => cover(5, i),
            };
        }
        plots.push(d);
        let f = flags(&plots);
        let d = &f[5];
        for (i, x) in d.iter().enumerate().take(6) {
            assert_eq!(x.flag, Flag::None, "week {i}: {}", x.reason);
            assert!(x.cover_fall.is_nan());
        }
        assert_eq!(d[6].flag, Flag::Watch, "{:?}", d[6]);
        assert!(
            d[6].reason
                .starts_with("canopy opened: canopy cover 99 % → 93 % since"),
            "{}",
            d[6].reason
        );
        assert!((d[6].cover_fall + 0.06).abs() < 0.01, "{:?}", d[6]);
        assert_eq!(d[7].flag, Flag::Alert, "{:?}", d[7]);
        assert!(
            d[7].reason.starts_with("canopy still open"),
            "{}",
            d[7].reason
        );
        assert_eq!(d[8].flag, Flag::Alert, "{:?}", d[8]);
        // The healthy plots, closing at their own pace, stay quiet.
        for (p, fp) in f.iter().take(5).enumerate() {
            for (i, x) in fp.iter().enumerate() {
                assert_eq!(x.flag, Flag::None, "plot {p} week {i}: {}", x.reason);
            }
        }
    }

    #[test]
    fn one_bad_week_does_not_raise_an_alert() {
        let mut plots: Vec<_> = [0.9, 1.0, 1.1, 1.05]
            .iter()
            .enumerate()
            .map(|(k, &v)| plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 8.0))
            .collect();
        let mut d = from_rates(&HEALTHY, 1.0);
        d[5] -= 120.0; // one week read far too low (e.g. a poorly aligned drive)
        plots.push(plot("X", &d, 8.0));
        let f = flags(&plots);
        assert!(f[4].iter().all(|d| d.flag != Flag::Alert), "{:?}", f[4]);
        assert_eq!(f[4][5].flag, Flag::Watch);
        assert_eq!(f[4][6].flag, Flag::None, "{}", f[4][6].reason);
    }

    #[test]
    fn one_week_read_too_high_does_not_raise_an_alert() {
        let mut plots: Vec<_> = [0.9, 1.0, 1.1, 1.05]
            .iter()
            .enumerate()
            .map(|(k, &v)| plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 8.0))
            .collect();
        let mut d = from_rates(&HEALTHY, 1.0);
        d[5] += 120.0;
        plots.push(plot("X", &d, 8.0));
        let f = flags(&plots);
        assert_eq!(f[4][5].flag, Flag::None, "{}", f[4][5].reason);
        assert_eq!(f[4][6].flag, Flag::Watch, "{}", f[4][6].reason);
        assert_eq!(f[4][7].flag, Flag::None, "{}", f[4][7].reason);
    }

    #[test]
    fn small_drops_within_noise_stay_none() {
        // The same blight, but noise so large the drop is within 2σ: no flag.
        let mut rates = HEALTHY;
        rates[4] = 15.0;
        let mut plots: Vec<_> = (0..4)
            .map(|k| plot(&format!("P{k}"), &from_rates(&HEALTHY, 1.0), 60.0))
            .collect();
        plots.push(plot("B", &from_rates(&rates, 1.0), 60.0));
        let f = flags(&plots);
        assert!(f[4].iter().all(|d| d.flag == Flag::None));
        assert!(f[4][5].z > -2.0 && f[4][5].z < 0.0, "{}", f[4][5].z);
    }

    #[test]
    fn without_a_field_the_flag_is_capped_at_watch() {
        let mut rates = HEALTHY;
        for r in rates.iter_mut().skip(4) {
            *r = 0.0;
        }
        let plots = vec![
            plot("A", &from_rates(&HEALTHY, 1.0), 3.0),
            plot("B", &from_rates(&rates, 1.0), 3.0),
        ];
        let f = flags(&plots);
        assert_eq!(f[1][5].flag, Flag::Watch);
        assert!(f[1][5].reason.contains("own history"), "{}", f[1][5].reason);
        assert_eq!(f[1][5].field_plots, 0);
        assert!(f.iter().flatten().all(|d| d.flag != Flag::Alert));
    }

    #[test]
    fn a_field_that_agrees_closely_hears_a_stop_the_wide_model_hides() {
        // Weekly values carry a wide modelled σ (60 g/m², the drive floor), but the five
        // healthy plots keep exactly in step with each other. Growth stops on B from week 4.
        let mut rates = HEALTHY;
        for r in rates.iter_mut().skip(4) {
            *r = 0.0;
        }
        let mut plots: Vec<_> = [0.9, 1.0, 1.1, 1.05, 0.95]
            .iter()
            .enumerate()
            .map(|(k, &v)| plot(&format!("P{k}"), &from_rates(&HEALTHY, v), 60.0))
            .collect();
        plots.push(plot("B", &from_rates(&rates, 1.0), 60.0));
        let refs: Vec<&[WeeklyValue]> = plots.iter().map(|p| p.as_slice()).collect();
        // The model alone (the field's scatter given no weight) sees nothing at the first
        // scan: 133 g/m² lost against a σ of ~85.
        let model_only = FlagParams {
            model_weight_plots: 1e12,
            ..FlagParams::default()
        };
        let f = flag_field(&refs, &model_only);
        assert_eq!(f[5][5].flag, Flag::None, "{}", f[5][5].reason);
        // Measured on the field, the same loss stands out at once, and is confirmed next scan.
        let f = flag_field(&refs, &FlagParams::default());
        assert_eq!(f[5][5].flag, Flag::Watch, "{}", f[5][5].reason);
        assert!(
            f[5][5].reason.contains("less dry matter"),
            "{}",
            f[5][5].reason
        );
        assert!(f[5][5].z < -2.0 && f[5][5].z > -6.0, "{}", f[5][5].z);
        assert_eq!(f[5][6].flag, Flag::Alert, "{}", f[5][6].reason);
        for (p, fp) in f.iter().take(5).enumerate() {
            assert!(fp.iter().all(|d| d.flag == Flag::None), "healthy plot {p}");
        }
    }

    #[test]
    fn minimum_drop_guards_against_trivial_significance() {
        // Almost no noise: a 0.5 g/m²/day wobble is "significant" but agronomically nothing.
        let mut rates = HEALTHY;
        rates[4] -= 0.5;
        let mut plots: Vec<_> = (0..4)
            .map(|k| plot(&format!("P{k}"), &from_rates(&HEALTHY, 1.0), 0.01))
            .collect();
        plots.push(plot("B", &from_rates(&rates, 1.0), 0.01));
        let f = flags(&plots);
        assert!(f[4][5].z < -10.0);
        assert!(f[4].iter().all(|d| d.flag == Flag::None));
    }
}

#[cfg(test)]
mod monte_carlo {
    use super::super::weekly::test_week;
    use super::*;
    use chrono::NaiveDate;

    /// Seeded SplitMix64 → standard normal (Box–Muller).
    pub(crate) struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// Weekly rates of a healthy crop (g/m²/day): emergence, canopy closure, senescence
    /// from index 7.
    const HEALTHY: [f64; 10] = [1.0, 4.0, 9.0, 15.0, 19.0, 20.0, 19.0, 14.0, 7.0, 2.0];
    const SENESCENCE: usize = 8; // first series index whose rate is in senescence

    fn season(rng: &mut Rng, rates: &[f64], vigour: f64, rel: f64, id: &str) -> Vec<WeeklyValue> {
        let mut truth = 3.0;
        let mut out = Vec::new();
        for i in 0..=rates.len() {
            if i > 0 {
                truth += 7.0 * rates[i - 1] * vigour;
            }
            let sigma = rel * truth;
            let d = truth + sigma * rng.normal();
            out.push(WeeklyValue {
                week: WeekKey {
                    year: 2026,
                    week: 20 + i as u32,
                },
                date: NaiveDate::from_ymd_opt(2026, 5, 11).unwrap(),
                ..test_week(id, i, d, sigma)
            });
        }
        out
    }

    /// Over 400 simulated fields (5 healthy plots of random vigour, one blighted at a
    /// random week) with 5 % weekly noise: false alerts on healthy plots before senescence
    /// stay under 1 % of plot-weeks, and the blight is flagged within two scans of onset in
    /// at least 90 % of fields.
    #[test]
    fn false_alerts_are_rare_and_blight_is_caught_within_two_scans() {
        let mut rng = Rng(42);
        let (mut healthy_weeks, mut false_alerts, mut false_watch) = (0usize, 0usize, 0usize);
        let (mut fields, mut caught, mut alerted) = (0usize, 0usize, 0usize);
        for _ in 0..400 {
            let onset = 3 + (rng.uniform() * 4.0) as usize; // rates index 3..6
            let mut blight = HEALTHY;
            for r in blight.iter_mut().skip(onset) {
                *r = 0.0;
            }
            let mut plots: Vec<Vec<WeeklyValue>> = (0..5)
                .map(|k| {
                    let v = 0.8 + 0.4 * rng.uniform();
                    season(&mut rng, &HEALTHY, v, 0.05, &format!("H{k}"))
                })
                .collect();
            plots.push(season(&mut rng, &blight, 1.0, 0.05, "B"));
            let refs: Vec<&[WeeklyValue]> = plots.iter().map(|p| p.as_slice()).collect();
            let f = flag_field(&refs, &FlagParams::default());
            for fp in &f[..5] {
                for d in &fp[..SENESCENCE] {
                    healthy_weeks += 1;
                    false_alerts += usize::from(d.flag == Flag::Alert);
                    false_watch += usize::from(d.flag == Flag::Watch);
                }
            }
            // rates[onset] is the first blighted interval: series index onset + 1.
            fields += 1;
            let first = onset + 1;
            if f[5][first..=first + 1]
                .iter()
                .any(|d| d.flag >= Flag::Watch)
            {
                caught += 1;
            }
            alerted += usize::from(f[5][first + 1].flag == Flag::Alert);
        }
        let fa = false_alerts as f64 / healthy_weeks as f64;
        let fw = false_watch as f64 / healthy_weeks as f64;
        let det = caught as f64 / fields as f64;
        let al = alerted as f64 / fields as f64;
        eprintln!(
            "false alert {fa:.4}, false watch {fw:.4}, flagged {det:.3}, alert by 2nd scan {al:.3}"
        );
        assert!(fa < 0.01, "false alert rate {fa}");
        assert!(fw < 0.06, "false watch rate {fw}");
        assert!(det >= 0.9, "detection {det}");
    }
}
