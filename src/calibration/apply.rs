//! How a calibration version turns a plot's removed (or grown) volume into dry matter.
//!
//! # The decision: the intercept counts once per plant
//!
//! The model is fitted per removal: one sample's volume `V_i` to its dry matter,
//! `DM_i = a + b·V_i + ε_i`. A plot holds `N` plants and the season pipeline measures their
//! total volume `V = Σ V_i`. Summing the per-plant model gives
//!
//! ```text
//! DM_plot = Σ (a + b·V_i + ε_i) = N·a + b·V + Σ ε_i
//! ```
//!
//! so the intercept is applied **once per plant** — neither once per plot (which would lose
//! `(N−1)·a`) nor `b` applied to the per-plant mean and the result times `N` with the intercept
//! scaled by the plot's volume. A calibrated intercept is real information (the stereo camera
//! sees less of a plant's lower leaves than the oven weighs, a roughly constant amount per
//! plant), which a through-origin refit would fold into the slope and so get wrong for plots of
//! different density. `plants` is in units of the samples: if each sample removed one plant,
//! it is the plot's plant count.
//!
//! # Interval
//!
//! With the coefficient covariance of the fit and independent per-plant residuals,
//! `Var = N²·Var(a) + V²·Var(b) + 2·N·V·Cov(a,b) + N·s²`, and the 95 % interval is
//! `± t(0.975, n−2)·√Var`. For `N = 1` this is exactly the fit's prediction interval for one
//! new sample (`s²(1 + 1/n + (V−x̄)²/Sxx)`).
//!
//! # Applicability
//!
//! The mean volume per plant `V/N` outside the fitted volume range marks the prediction as
//! extrapolated. Dry matter cannot be negative, so the estimate and the bounds are clipped at
//! zero (a negative intercept on a nearly bare plot would otherwise read as negative growth).

use serde::{Deserialize, Serialize};

use super::CalibrationVersion;
use super::ols::LinearFit;
use crate::{Error, Result};

/// A plot's dry matter from its volume, with its 95 % prediction interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Estimated dry matter, g (≥ 0).
    pub dm_g: f64,
    /// Lower bound of the 95 % prediction interval, g (≥ 0).
    pub low_g: f64,
    /// Upper bound of the 95 % prediction interval, g.
    pub high_g: f64,
    /// Whether the volume per plant lies outside the range the version was fitted on.
    pub extrapolated: bool,
}

/// Dry matter of a plot holding `plants` plants with total volume `volume_l` under `cal`.
///
/// # Errors
/// [`Error::Calibration`] when `volume_l` is not finite or `plants` is not a finite number
/// greater than zero.
pub fn predict_plot(cal: &CalibrationVersion, volume_l: f64, plants: f64) -> Result<Prediction> {
    predict_with(&cal.calibration.fit, volume_l, plants)
}

/// [`predict_plot`] on a bare fit.
///
/// # Errors
/// As [`predict_plot`].
pub fn predict_with(fit: &LinearFit, volume_l: f64, plants: f64) -> Result<Prediction> {
    if !volume_l.is_finite() {
        return Err(Error::Calibration(format!(
            "volume {volume_l} L is not a number"
        )));
    }
    if !(plants.is_finite() && plants > 0.0) {
        return Err(Error::Calibration(format!(
            "a plot needs a positive plant count to apply a per-plant calibration, got {plants}"
        )));
    }
    let (n, v) = (plants, volume_l);
    let mean = n * fit.intercept + fit.slope * v;
    let var_a = fit.se_intercept * fit.se_intercept;
    let var_b = fit.se_slope * fit.se_slope;
    let var = n * n * var_a
        + v * v * var_b
        + 2.0 * n * v * fit.cov_intercept_slope()
        + n * fit.sigma * fit.sigma;
    let half = fit.t_quantile() * var.max(0.0).sqrt();
    Ok(Prediction {
        dm_g: mean.max(0.0),
        low_g: (mean - half).max(0.0),
        high_g: (mean + half).max(0.0),
        extrapolated: fit.extrapolates(v / n),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit() -> LinearFit {
        // Per-removal data with a clear positive intercept: DM ≈ 12 + 55·V.
        let x = [0.3, 0.5, 0.8, 1.0, 1.4, 1.7, 2.1];
        let y = [28.0, 39.5, 55.0, 68.0, 88.5, 104.0, 127.0];
        LinearFit::fit(&x, &y).unwrap()
    }

    #[test]
    fn one_plant_is_the_fits_own_prediction_interval() {
        let f = fit();
        for v in [0.2, 1.0, 2.5] {
            let p = predict_with(&f, v, 1.0).unwrap();
            let pi = f.prediction_interval(v);
            assert!((p.dm_g - pi.mean).abs() < 1e-9);
            assert!((p.low_g - pi.low).abs() < 1e-9 && (p.high_g - pi.high).abs() < 1e-9);
        }
        assert!(!predict_with(&f, 1.0, 1.0).unwrap().extrapolated);
        assert!(predict_with(&f, 2.5, 1.0).unwrap().extrapolated);
    }

    #[test]
    fn a_plot_of_identical_plants_is_the_sum_of_its_plants() {
        let f = fit();
        let (v, n) = (0.9, 24.0);
        let one = predict_with(&f, v, 1.0).unwrap();
        let plot = predict_with(&f, n * v, n).unwrap();
        // The estimate adds up: 24 intercepts, not one and not 24·V·slope with one intercept.
        assert!(
            (plot.dm_g - n * one.dm_g).abs() < 1e-9,
            "{} vs {}",
            plot.dm_g,
            n * one.dm_g
        );
        assert!((plot.dm_g - (n * f.intercept + f.slope * n * v)).abs() < 1e-9);
        let intercept_once = f.intercept + f.slope * n * v;
        assert!(plot.dm_g - intercept_once > 20.0 * f.intercept);
        assert!(
            !plot.extrapolated,
            "0.9 L per plant is inside the fitted range"
        );
        // The interval grows with the plot but less than N times a plant's: residuals of
        // independent plants partly cancel, the coefficient error does not.
        let (w1, wn) = (one.high_g - one.low_g, plot.high_g - plot.low_g);
        assert!(wn > w1 * n.sqrt() && wn < w1 * n, "{w1} {wn}");
    }

    #[test]
    fn variance_formula_matches_an_explicit_sum() {
        let f = fit();
        let (v, n) = (10.0, 8.0);
        let p = predict_with(&f, v, n).unwrap();
        // Var(N·a + V·b) from the coefficient covariance, written with x̄ and Sxx.
        let s2 = f.sigma * f.sigma;
        let nf = f.n as f64;
        let var_mean = s2 * (n * n / nf + (v - n * f.x_mean).powi(2) / f.sxx);
        let half = f.t_quantile() * (var_mean + n * s2).sqrt();
        let mean = n * f.intercept + f.slope * v;
        assert!((p.high_g - (mean + half)).abs() < 1e-9);
        assert!((p.low_g - (mean - half)).abs() < 1e-9);
    }

    #[test]
    fn bad_plant_counts_are_errors_and_negative_dm_is_clipped() {
        let f = fit();
        assert!(predict_with(&f, 1.0, 0.0).is_err());
        assert!(predict_with(&f, 1.0, f64::NAN).is_err());
        assert!(predict_with(&f, f64::INFINITY, 3.0).is_err());
        let falling_intercept = LinearFit {
            intercept: -30.0,
            ..f
        };
        let p = predict_with(&falling_intercept, 0.01, 5.0).unwrap();
        assert_eq!((p.dm_g, p.low_g), (0.0, 0.0));
        assert!(p.extrapolated);
    }
}
