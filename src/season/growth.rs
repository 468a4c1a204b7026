//! Growth rates and their week-to-week deltas, with the uncertainty propagated exactly.
//!
//! # Method
//!
//! For a plot's weekly values d₀, d₁, … (g/m², at mean times t₀, t₁, … in days):
//!
//! - growth rate  rᵢ = (dᵢ − dᵢ₋₁) / (tᵢ − tᵢ₋₁)   (g/m²/day)
//! - delta        Δᵢ = rᵢ − rᵢ₋₁                    (g/m²/day; negative = slowing down)
//!
//! Both are *linear combinations* of the weekly values, so their variances follow exactly from
//! the weekly random uncertainties σᵢ (independent between weeks), including the covariance
//! that naive interval arithmetic misses: rᵢ and rᵢ₋₁ share dᵢ₋₁ with opposite signs, so
//!
//! ```text
//! Var Δᵢ = σᵢ²/τ₁² + σᵢ₋₁²·(1/τ₁ + 1/τ₀)² + σᵢ₋₂²/τ₀²,   τ₁ = tᵢ − tᵢ₋₁, τ₀ = tᵢ₋₁ − tᵢ₋₂
//! ```
//!
//! which for equal spacing and equal σ is 6σ²/τ², not the 4σ²/τ² of adding two rates'
//! variances. [`LinComb`] carries the coefficients so that the flag rule can build further
//! combinations (relative to the field, against a locked reference week) with the same
//! exactness.
//!
//! Only the *random* part of the weekly uncertainty enters: the calibration's error is one
//! model for the whole season, so it rescales every rate of the season alike and cannot by
//! itself make a plot decelerate. The weekly `low`/`high` interval shows it; rates and deltas
//! are shown with their random interval.
//!
//! No growth-curve smoothing is applied: with weekly scans and 2+ frames a week, the exact
//! covariance plus the flag rule's persistence and field comparison (see `flags`) control
//! noise without the lag and shape assumptions a fitted logistic curve would bring into
//! exactly the weeks (onset of stress) that matter.
//!
//! # Failure modes
//!
//! Weeks without a value (all frames rejected) are skipped: the next valued week's rate spans
//! the gap. A first valued week has no rate, a second no delta (`NaN`).

use serde::{Deserialize, Serialize};

use super::weekly::WeeklyValue;

/// A linear combination Σ cᵢ·dᵢ of one plot's weekly values (index into its series).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinComb {
    /// (week index, coefficient), merged by index.
    pub terms: Vec<(usize, f64)>,
}

impl LinComb {
    /// (dᵢ − dⱼ)/τ: the rate between week j and week i.
    pub fn rate(i: usize, j: usize, tau_days: f64) -> Self {
        LinComb {
            terms: vec![(i, 1.0 / tau_days), (j, -1.0 / tau_days)],
        }
    }

    /// `self − other`, merging shared weeks (that is where the covariance lives).
    pub fn minus(&self, other: &LinComb) -> Self {
        let mut terms = self.terms.clone();
        for &(j, c) in &other.terms {
            match terms.iter_mut().find(|(i, _)| *i == j) {
                Some(t) => t.1 -= c,
                None => terms.push((j, -c)),
            }
        }
        terms.sort_by_key(|t| t.0);
        LinComb { terms }
    }

    /// The combination's value.
    pub fn value(&self, d: &[f64]) -> f64 {
        self.terms.iter().map(|&(i, c)| c * d[i]).sum()
    }

    /// Its variance given independent σ per week.
    pub fn variance(&self, sigma: &[f64]) -> f64 {
        self.terms
            .iter()
            .map(|&(i, c)| (c * sigma[i]).powi(2))
            .sum()
    }
}

/// Growth of one plot-week.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Growth {
    /// Growth rate since the previous valued week, g/m²/day (`NaN` for the first).
    pub rate_g_m2_day: f64,
    /// Its random one-sigma uncertainty, g/m²/day.
    pub rate_sigma_g_m2_day: f64,
    /// Change of the growth rate from the previous week's, g/m²/day (`NaN` for the first two).
    pub delta_g_m2_day: f64,
    /// Its random one-sigma uncertainty (with the shared week's covariance), g/m²/day.
    pub delta_sigma_g_m2_day: f64,
}

impl Growth {
    const NONE: Growth = Growth {
        rate_g_m2_day: f64::NAN,
        rate_sigma_g_m2_day: f64::NAN,
        delta_g_m2_day: f64::NAN,
        delta_sigma_g_m2_day: f64::NAN,
    };
}

/// Indices of the weeks that have a value, and for each the rate combination from its
/// previous valued week (`None` for the first).
pub(crate) fn rate_combinations(series: &[WeeklyValue]) -> Vec<Option<LinComb>> {
    let mut prev: Option<usize> = None;
    series
        .iter()
        .enumerate()
        .map(|(i, w)| {
            if !w.has_value() {
                return None;
            }
            let r = prev.and_then(|j| {
                let tau = w.t_days - series[j].t_days;
                (tau > 0.0).then(|| LinComb::rate(i, j, tau))
            });
            prev = Some(i);
            r
        })
        .collect()
}

/// Growth rate and delta for each week of one plot's series (ordered by time).
pub fn growth(series: &[WeeklyValue]) -> Vec<Growth> {
    let d: Vec<f64> = series.iter().map(|w| w.dm_g_m2).collect();
    let s: Vec<f64> = series.iter().map(|w| w.sigma_random_g_m2).collect();
    let rates = rate_combinations(series);
    let mut prev_rate: Option<&LinComb> = None;
    rates
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let Some(r) = r else {
                if series[i].has_value() {
                    prev_rate = None;
                }
                return Growth::NONE;
            };
            let mut g = Growth {
                rate_g_m2_day: r.value(&d),
                rate_sigma_g_m2_day: r.variance(&s).sqrt(),
                ..Growth::NONE
            };
            if let Some(p) = prev_rate {
                let delta = r.minus(p);
                g.delta_g_m2_day = delta.value(&d);
                g.delta_sigma_g_m2_day = delta.variance(&s).sqrt();
            }
            prev_rate = Some(r);
            g
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::season::weekly::test_week;

    fn series(values: &[(f64, f64, f64)]) -> Vec<WeeklyValue> {
        values
            .iter()
            .enumerate()
            .map(|(i, &(t, d, s))| WeeklyValue {
                t_days: t,
                frames_used: if d.is_nan() { 0 } else { 2 },
                ..test_week("A", i, d, s)
            })
            .collect()
    }

    #[test]
    fn linear_growth_has_constant_rate_and_zero_delta() {
        let s = series(&[
            (0.0, 10.0, 3.0),
            (7.0, 80.0, 3.0),
            (14.0, 150.0, 3.0),
            (21.0, 220.0, 3.0),
        ]);
        let g = growth(&s);
        assert!(g[0].rate_g_m2_day.is_nan() && g[1].delta_g_m2_day.is_nan());
        for gi in &g[1..] {
            assert!((gi.rate_g_m2_day - 10.0).abs() < 1e-12);
            // σ_r = √2·3/7.
            assert!((gi.rate_sigma_g_m2_day - 2f64.sqrt() * 3.0 / 7.0).abs() < 1e-12);
        }
        for gi in &g[2..] {
            assert!(gi.delta_g_m2_day.abs() < 1e-12);
            // Exact: √6·σ/τ — the shared middle week counts twice.
            assert!((gi.delta_sigma_g_m2_day - 6f64.sqrt() * 3.0 / 7.0).abs() < 1e-12);
        }
    }

    #[test]
    fn unequal_spacing_uses_real_days_and_exact_covariance() {
        // 3 days then 10 days: rates 20/3 and 5; σ = 1, 2, 3.
        let s = series(&[(0.0, 0.0, 1.0), (3.0, 20.0, 2.0), (13.0, 70.0, 3.0)]);
        let g = growth(&s);
        assert!((g[1].rate_g_m2_day - 20.0 / 3.0).abs() < 1e-12);
        assert!((g[2].rate_g_m2_day - 5.0).abs() < 1e-12);
        assert!((g[2].delta_g_m2_day - (5.0 - 20.0 / 3.0)).abs() < 1e-12);
        let var = (3.0f64 / 10.0).powi(2)
            + (2.0f64 * (1.0 / 10.0 + 1.0 / 3.0)).powi(2)
            + (1.0f64 / 3.0).powi(2);
        assert!((g[2].delta_sigma_g_m2_day - var.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn monte_carlo_agrees_with_the_propagated_sigma() {
        // Seeded SplitMix64 + Box–Muller: the empirical SD of the delta over 20 000 noisy
        // seasons must match the propagated σ within 3 % (the SD's own sampling error is
        // ~0.5 %).
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut uniform = || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let sig = [4.0, 6.0, 5.0];
        let truth = [50.0, 120.0, 230.0];
        let t = [0.0, 6.0, 14.0];
        let n = 20_000;
        let mut deltas = Vec::with_capacity(n);
        for _ in 0..n {
            let vals: Vec<(f64, f64, f64)> = (0..3)
                .map(|k| {
                    let (u1, u2) = (uniform().max(1e-300), uniform());
                    let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    (t[k], truth[k] + sig[k] * z, sig[k])
                })
                .collect();
            deltas.push(growth(&series(&vals))[2].delta_g_m2_day);
        }
        let mean = deltas.iter().sum::<f64>() / n as f64;
        let sd = (deltas.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        let g = growth(&series(&[
            (0.0, 50.0, 4.0),
            (6.0, 120.0, 6.0),
            (14.0, 230.0, 5.0),
        ]));
        let want = g[2].delta_sigma_g_m2_day;
        assert!(
            (sd / want - 1.0).abs() < 0.03,
            "MC sd {sd} vs propagated {want}"
        );
        assert!(
            (mean - g[2].delta_g_m2_day).abs() < 0.05,
            "unbiased: {mean}"
        );
    }

    #[test]
    fn a_week_without_value_is_spanned_by_the_next_rate() {
        let s = series(&[
            (0.0, 0.0, 1.0),
            (7.0, f64::NAN, f64::NAN),
            (14.0, 140.0, 1.0),
            (21.0, 280.0, 1.0),
        ]);
        let g = growth(&s);
        assert!(g[1].rate_g_m2_day.is_nan());
        assert!((g[2].rate_g_m2_day - 10.0).abs() < 1e-12);
        assert!(g[2].delta_g_m2_day.is_nan());
        assert!((g[3].rate_g_m2_day - 20.0).abs() < 1e-12);
        assert!((g[3].delta_g_m2_day - 10.0).abs() < 1e-12);
    }

    #[test]
    fn minus_merges_shared_weeks() {
        let a = LinComb::rate(2, 1, 7.0);
        let b = LinComb::rate(1, 0, 7.0);
        let d = a.minus(&b);
        assert_eq!(d.terms.len(), 3);
        assert!((d.terms[1].1 + 2.0 / 7.0).abs() < 1e-15);
    }
}
