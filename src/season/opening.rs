//! Canopy opening: a plot whose canopy cover fell while the field's did not.
//!
//! # Why a second signal
//!
//! Blight that defoliates drops whole leaves while the canopy keeps its spread: gaps open
//! in it and the soil shows through. Its dry matter falls fast, but its canopy volume
//! slowly (the simulator's defoliated plots lost 12 % of their volume in the week they lost
//! 25 % of their dry matter: the leaves left stand as high as before), so a rule on the
//! growth rate alone sees it a scan late. The share of the plot the canopy covers sees the
//! gaps directly; a closed canopy's cover hardly moves from week to week (0–1 point on the
//! simulator's healthy plots), so a fall of a few points stands out.
//!
//! # The test
//!
//! Between two of a plot's weeks (`r` before `i`), its cover changed by `Δc = c_i − c_r`.
//! The other plots with a cover both weeks changed by a median `Δc_field`, and scatter about
//! it by `s` (1.4826·MAD). The plot's **fall** is `f = Δc − Δc_field`, with
//! `σ² = s²·(1 + (π/2)/n)` (its own scatter and that of the median of `n` plots). The canopy
//! has **opened** when `f ≤ −k·σ`, and both `f` and the plot's own `Δc` are at least
//! [`FlagParams::min_cover_drop`] down: the plot's own cover fell (a canopy that closed
//! earlier than the field's, and so stopped gaining, never counts) and by more than the
//! field's. A whole field losing cover (senescence, drought, a storm) moves the median and
//! flags nothing.
//!
//! Cover is a share of the observed plot, sampled footprints left out as from the volume.
//! Yet the plants cut on a plot spread their leaves beyond their share of it, and the soil
//! they covered shows once they are gone: 7 points of cover on a simulated six-plant plot
//! that lost two. So a span over which a plot's net area changed (plants were cut on it)
//! is not tested, and that plot is left out of the field for it.
//!
//! # Failure modes
//!
//! Weeks without a cover (rows from before it was measured, weeks without an accepted
//! frame) and fields with fewer than [`MIN_OTHERS`] other plots measured
//! both weeks give no test.

use std::collections::HashMap;

use super::flags::{FlagParams, MEDIAN_SE_FACTOR};
use super::weekly::{WeekKey, WeeklyValue, spread};
use crate::stats::median;

/// Other plots a cover test needs. Two, where the growth rule asks for three
/// ([`FlagParams::min_field_plots`]): the plot's own cover must fall the least drop, so
/// the field only has to show that the fall is not the field's. On a trial whose sampling
/// cuts half the plots in one week, those plots leave the field for that span (module
/// docs), and three others would often be too many.
const MIN_OTHERS: usize = 2;

/// The change of a plot's canopy cover between two of its weeks, against the field's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct CoverFall {
    /// The earlier week (index in the plot's series).
    pub since: usize,
    /// Cover then and now, 0..1.
    pub then: f64,
    /// Cover now.
    pub now: f64,
    /// The other plots' median change over the same weeks.
    pub field: f64,
    /// `now − then − field` (negative: the plot lost more cover than the field).
    pub fall: f64,
    /// Its σ.
    pub sigma: f64,
    /// `fall / σ`.
    pub z: f64,
    /// Other plots compared with.
    pub plots: usize,
}

impl CoverFall {
    /// Whether the canopy opened (module docs).
    pub fn opened(&self, params: &FlagParams) -> bool {
        self.z <= -params.k_sigma
            && self.fall <= -params.min_cover_drop
            && self.now - self.then <= -params.min_cover_drop
    }
}

/// Every plot's weekly cover, for [`FieldCover::fall`].
pub(super) struct FieldCover<'a> {
    plots: &'a [&'a [WeeklyValue]],
    index: Vec<HashMap<WeekKey, usize>>,
}

impl<'a> FieldCover<'a> {
    /// The field of `plots` (each one plot's weekly series).
    pub fn new(plots: &'a [&'a [WeeklyValue]]) -> Self {
        let index = plots
            .iter()
            .map(|s| {
                s.iter()
                    .enumerate()
                    .filter(|(_, w)| cover(w).is_some())
                    .map(|(i, w)| (w.week, i))
                    .collect()
            })
            .collect();
        FieldCover { plots, index }
    }

    /// Plot `p`'s cover change from its week `r` to its week `i`, against the other plots'
    /// over the same two weeks; `None` without covers or with too few other plots.
    pub fn fall(&self, p: usize, i: usize, r: usize) -> Option<CoverFall> {
        let s = self.plots[p];
        if !same_area(&s[i], &s[r]) {
            return None;
        }
        let (now, then) = (cover(&s[i])?, cover(&s[r])?);
        let (wi, wr) = (s[i].week, s[r].week);
        let others: Vec<f64> = (0..self.plots.len())
            .filter(|&j| j != p)
            .filter_map(|j| {
                let (a, b) = (self.index[j].get(&wi)?, self.index[j].get(&wr)?);
                let (a, b) = (&self.plots[j][*a], &self.plots[j][*b]);
                same_area(a, b).then_some(())?;
                Some(cover(a)? - cover(b)?)
            })
            .collect();
        if others.len() < MIN_OTHERS {
            return None;
        }
        let field = median(&others);
        let n = others.len() as f64;
        let sigma = spread(&others) * (1.0 + MEDIAN_SE_FACTOR.powi(2) / n).sqrt();
        let fall = now - then - field;
        Some(CoverFall {
            since: r,
            then,
            now,
            field,
            fall,
            sigma,
            // Other plots that all changed alike leave no scatter: any fall is beyond it,
            // and the least drop decides.
            z: if sigma > 0.0 {
                fall / sigma
            } else if fall < 0.0 {
                f64::NEG_INFINITY
            } else {
                0.0
            },
            plots: others.len(),
        })
    }
}

/// Whether no plants were cut on the plot between the two weeks: the same net area, to
/// float noise (a sampled footprint changes it by a plant's share, ~0.25 m²).
fn same_area(a: &WeeklyValue, b: &WeeklyValue) -> bool {
    (a.net_area_m2 - b.net_area_m2).abs() <= 1e-6 * a.net_area_m2.abs().max(b.net_area_m2.abs())
}

/// A plot-week's canopy cover, when it has a value and the cover was measured.
pub(super) fn cover(w: &WeeklyValue) -> Option<f64> {
    w.canopy_cover.filter(|c| c.is_finite() && w.has_value())
}

#[cfg(test)]
mod tests {
    use super::super::weekly::test_week;
    use super::*;

    /// A plot's weekly series with these covers (dry matter constant: only cover matters).
    fn plot(id: &str, covers: &[Option<f64>]) -> Vec<WeeklyValue> {
        covers
            .iter()
            .enumerate()
            .map(|(i, &c)| WeeklyValue {
                canopy_cover: c,
                ..test_week(id, i, 500.0, 20.0)
            })
            .collect()
    }

    /// Five closed healthy plots jittering by under a point, and `x`.
    fn field(x: &[Option<f64>]) -> Vec<Vec<WeeklyValue>> {
        let jitter = [0.004, -0.006, 0.002, 0.007, -0.003, 0.005];
        let mut plots: Vec<_> = (0..5)
            .map(|k| {
                let c: Vec<Option<f64>> = (0..x.len())
                    .map(|i| Some(0.985 + jitter[(i + k) % 6]))
                    .collect();
                plot(&format!("P{k}"), &c)
            })
            .collect();
        plots.push(plot("X", x));
        plots
    }

    fn fall(plots: &[Vec<WeeklyValue>], p: usize, i: usize, r: usize) -> Option<CoverFall> {
        let refs: Vec<&[WeeklyValue]> = plots.iter().map(|p| p.as_slice()).collect();
        FieldCover::new(&refs).fall(p, i, r)
    }

    #[test]
    fn gaps_in_one_closed_canopy_are_an_opening_measured_against_the_field() {
        let plots = field(&[Some(0.99), Some(0.99), Some(0.93), Some(0.85)]);
        let params = FlagParams::default();
        // Week 1 → 2: −6 points against a field within a point of zero.
        let f = fall(&plots, 5, 2, 1).unwrap();
        assert_eq!((f.since, f.plots), (1, 5));
        assert!((f.now - f.then + 0.06).abs() < 1e-12);
        assert!(f.field.abs() < 0.011, "{f:?}");
        assert!((f.fall - (-0.06 - f.field)).abs() < 1e-12);
        assert!(f.z < -params.k_sigma && f.opened(&params), "{f:?}");
        // Before the gaps: no change, no opening; a healthy plot never opens.
        assert!(!fall(&plots, 5, 1, 0).unwrap().opened(&params));
        for p in 0..5 {
            for i in 1..4 {
                assert!(
                    !fall(&plots, p, i, i - 1).unwrap().opened(&params),
                    "P{p} {i}"
                );
            }
        }
    }

    #[test]
    fn a_field_losing_cover_together_opens_no_plot() {
        // Senescence: every plot loses 8–10 points the same week.
        let c = |v: f64| Some(v);
        let plots = vec![
            plot("A", &[c(0.99), c(0.90)]),
            plot("B", &[c(0.98), c(0.89)]),
            plot("C", &[c(0.99), c(0.91)]),
            plot("D", &[c(0.97), c(0.87)]),
            plot("E", &[c(0.99), c(0.90)]),
        ];
        let params = FlagParams::default();
        for p in 0..5 {
            let f = fall(&plots, p, 1, 0).unwrap();
            assert!(!f.opened(&params), "{p}: {f:?}");
            assert!(f.fall.abs() < 0.015, "{p}: {f:?}");
        }
    }

    #[test]
    fn a_canopy_closed_before_the_field_is_no_opening() {
        // The field still closes (+10 points); X closed already and holds at 100 %: it
        // lags the field by 10 points but lost nothing.
        let c = |v: f64| Some(v);
        let plots = vec![
            plot("A", &[c(0.80), c(0.90)]),
            plot("B", &[c(0.78), c(0.89)]),
            plot("C", &[c(0.82), c(0.91)]),
            plot("D", &[c(0.79), c(0.90)]),
            plot("X", &[c(1.00), c(1.00)]),
        ];
        let f = fall(&plots, 4, 1, 0).unwrap();
        assert!(f.fall < -0.09 && f.z < -2.0, "{f:?}");
        assert!(!f.opened(&FlagParams::default()));
    }

    #[test]
    fn a_span_over_which_plants_were_cut_on_the_plot_is_not_tested() {
        let mut plots = field(&[Some(0.99), Some(0.92), Some(0.92)]);
        // Two of six plants cut on X between weeks 0 and 1: the gaps they leave are no
        // opening, neither against week 0 nor, later, against it.
        for w in plots[5].iter_mut().skip(1) {
            w.net_area_m2 = 1.0;
        }
        assert!(fall(&plots, 5, 1, 0).is_none());
        assert!(fall(&plots, 5, 2, 0).is_none());
        assert!(fall(&plots, 5, 2, 1).is_some());
        // Nor does X count in the field of the others over that span.
        assert_eq!(fall(&plots, 0, 1, 0).unwrap().plots, 4);
        assert_eq!(fall(&plots, 0, 2, 1).unwrap().plots, 5);
    }

    #[test]
    fn weeks_or_fields_without_covers_give_no_test() {
        let plots = field(&[Some(0.99), None, Some(0.90)]);
        assert!(fall(&plots, 5, 1, 0).is_none());
        assert!(fall(&plots, 5, 2, 0).is_some());
        // One other plot is no field; two are.
        let c = |v: f64| Some(v);
        let small = vec![
            plot("A", &[c(0.99), c(0.99)]),
            plot("B", &[c(0.99), c(0.98)]),
            plot("X", &[c(0.99), c(0.80)]),
        ];
        assert!(
            fall(&small, 2, 1, 0)
                .unwrap()
                .opened(&FlagParams::default())
        );
        assert!(fall(&small[1..], 1, 1, 0).is_none());
    }
}
