//! Ordinary least squares of dry matter on volume: `DM = a + b·V` (report section 4.2).
//!
//! # Method
//!
//! Centred two-pass sums (x̄, ȳ, Sxx = Σ(x−x̄)², Sxy = Σ(x−x̄)(y−ȳ)) give `b = Sxy/Sxx`,
//! `a = ȳ − b·x̄`; the residual variance is `s² = SSE/(n−2)`. Standard errors and the
//! covariance of (a, b) follow the textbook formulas (e.g. Montgomery, Peck & Vining,
//! *Introduction to Linear Regression Analysis*, §2.3–2.5):
//! `Var(b) = s²/Sxx`, `Var(a) = s²(1/n + x̄²/Sxx)`, `Cov(a,b) = −x̄·s²/Sxx`.
//! A new observation at `x₀` has the 95 % prediction interval
//! `ŷ₀ ± t(0.975, n−2)·s·√(1 + 1/n + (x₀−x̄)²/Sxx)`.
//!
//! **Through the origin** (*decision*, not in the report; [`LinearFit::fit_removal`]): a
//! line fixes its intercept by extrapolating to zero volume, which the data can support only
//! when zero lies near them. Training cuts that are all alike (the sampling-plot layouts: two
//! plants of 90–100 L each) put zero 19 standard deviations of their volumes away; the line
//! through them read DM = −459 + 7.7·V and predicted −246 and −353 g for the next date's
//! smaller cuts. When zero lies more than [`ORIGIN_SDS`] standard deviations from the mean
//! training volume, the removal line is fitted through the origin instead, `DM = b·V` —
//! no volume, no plant — with `b = Σxy/Σx²`, `s² = SSE/(n−1)`, `Var(b) = s²/Σx²` and the
//! prediction interval `ŷ₀ ± t(0.975, n−1)·s·√(1 + x₀²/Σx²)`.
//!
//! R² is `1 − SSE/SST` and RMSE is `√(SSE/n)` — the report's figures 10–11 metrics. On held-out
//! data ([`LinearFit::evaluate`]) the same two formulas are applied to the predictions, so a
//! test R² can be negative when the model predicts worse than the test mean.
//!
//! # Units
//!
//! Volumes in litres, dry matter in grams; the slope is g/L, the intercept g.
//!
//! # Failure modes
//!
//! Fewer than 3 points (no residual degree of freedom), non-finite values, or all volumes
//! equal (Sxx = 0) → [`Error::Calibration`].

use serde::{Deserialize, Serialize};

use super::stats::student_t_quantile;
use crate::{Error, Result};

/// A removal line whose origin lies farther than this many standard deviations of the
/// training volumes from their mean is fitted through the origin (module docs): three, the
/// usual bound on extrapolating a fitted line.
pub const ORIGIN_SDS: f64 = 3.0;

/// The fitted line with everything a prediction interval needs (and nothing else, so it can be
/// stored as is; R² and RMSE come from [`LinearFit::evaluate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearFit {
    /// Number of points fitted.
    #[serde(rename = "n_fit")]
    pub n: usize,
    /// `b`, g/L.
    pub slope: f64,
    /// `a`, g.
    pub intercept: f64,
    /// Standard error of the slope, g/L.
    pub se_slope: f64,
    /// Standard error of the intercept, g.
    pub se_intercept: f64,
    /// Residual standard error `s = √(SSE/(n−2))`, g.
    #[serde(rename = "sigma_g")]
    pub sigma: f64,
    /// Mean volume x̄, L.
    #[serde(rename = "volume_mean_l")]
    pub x_mean: f64,
    /// `Sxx = Σ(x−x̄)²`, L².
    #[serde(rename = "sxx_l2")]
    pub sxx: f64,
    /// Smallest fitted volume, L: below it a prediction is an extrapolation.
    #[serde(rename = "volume_min_l")]
    pub x_min: f64,
    /// Largest fitted volume, L: above it a prediction is an extrapolation.
    #[serde(rename = "volume_max_l")]
    pub x_max: f64,
    /// Fitted through the origin (`a` = 0): the training volumes lie too far from zero to
    /// fix an intercept ([`LinearFit::fit_removal`]). `x_mean` and `sxx` stay those of the
    /// volumes.
    #[serde(default)]
    pub through_origin: bool,
}

/// Metrics of a fit on a set of points (fitted or held out).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Number of points.
    pub n: usize,
    /// `1 − SSE/SST` (`None` with fewer than 2 points or all observations equal).
    pub r2: Option<f64>,
    /// `√(SSE/n)`, g (`None` when empty).
    pub rmse_g: Option<f64>,
}

/// A point prediction with its 95 % prediction interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// ŷ, g.
    pub mean: f64,
    /// Lower bound of the 95 % prediction interval, g.
    pub low: f64,
    /// Upper bound of the 95 % prediction interval, g.
    pub high: f64,
}

/// Two-sided coverage of every prediction interval haulm reports.
pub const PREDICTION_LEVEL: f64 = 0.95;

impl LinearFit {
    /// Least squares of `y` on `x`.
    ///
    /// # Errors
    /// [`Error::Calibration`] when `x` and `y` differ in length, hold a non-finite value, have
    /// fewer than 3 points, or all `x` are equal.
    pub fn fit(x: &[f64], y: &[f64]) -> Result<Self> {
        if x.len() != y.len() {
            return Err(Error::Calibration(format!(
                "{} volumes but {} dry weights",
                x.len(),
                y.len()
            )));
        }
        let n = x.len();
        if n < 3 {
            return Err(Error::Calibration(format!(
                "{n} training samples; a line with an error estimate needs at least 3"
            )));
        }
        if x.iter().chain(y).any(|v| !v.is_finite()) {
            return Err(Error::Calibration(
                "a volume or dry weight is not finite".into(),
            ));
        }
        let nf = n as f64;
        let x_mean = x.iter().sum::<f64>() / nf;
        let y_mean = y.iter().sum::<f64>() / nf;
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (xi, yi) in x.iter().zip(y) {
            let (dx, dy) = (xi - x_mean, yi - y_mean);
            sxx += dx * dx;
            sxy += dx * dy;
        }
        let x_min = x.iter().copied().fold(f64::INFINITY, f64::min);
        let x_max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Relative test: volumes equal up to rounding carry no slope information.
        if sxx <= 0.0 || (x_max - x_min) <= 1e-12 * x_max.abs().max(x_min.abs()) {
            return Err(Error::Calibration(format!(
                "all {n} training volumes are equal ({x_min} L); the slope is undetermined"
            )));
        }
        let slope = sxy / sxx;
        let intercept = y_mean - slope * x_mean;
        let sse: f64 = x
            .iter()
            .zip(y)
            .map(|(xi, yi)| {
                let e = yi - (intercept + slope * xi);
                e * e
            })
            .sum();
        let s2 = sse / (nf - 2.0);
        Ok(LinearFit {
            n,
            slope,
            intercept,
            se_slope: (s2 / sxx).sqrt(),
            se_intercept: (s2 * (1.0 / nf + x_mean * x_mean / sxx)).sqrt(),
            sigma: s2.sqrt(),
            x_mean,
            sxx,
            x_min,
            x_max,
            through_origin: false,
        })
    }

    /// The removal line: [`Self::fit`], or through the origin when zero volume lies more
    /// than [`ORIGIN_SDS`] standard deviations of the volumes from their mean (module docs).
    ///
    /// # Errors
    /// As [`Self::fit`].
    pub fn fit_removal(x: &[f64], y: &[f64]) -> Result<Self> {
        let line = Self::fit(x, y)?;
        let sd = (line.sxx / (line.n as f64 - 1.0)).sqrt();
        if line.x_mean.abs() <= ORIGIN_SDS * sd {
            return Ok(line);
        }
        Ok(line.through_origin_on(x, y))
    }

    /// `DM = b·V` by least squares on the points `self` was fitted to (module docs): its
    /// checks passed, its `x_mean` and `Sxx` give `Σx²`.
    fn through_origin_on(self, x: &[f64], y: &[f64]) -> Self {
        let nf = self.n as f64;
        let sxx0 = self.sum_sq();
        let sxy0: f64 = x.iter().zip(y).map(|(a, b)| a * b).sum();
        let slope = sxy0 / sxx0;
        let sse: f64 = x
            .iter()
            .zip(y)
            .map(|(xi, yi)| (yi - slope * xi).powi(2))
            .sum();
        let s2 = sse / (nf - 1.0);
        LinearFit {
            slope,
            intercept: 0.0,
            se_slope: (s2 / sxx0).sqrt(),
            se_intercept: 0.0,
            sigma: s2.sqrt(),
            through_origin: true,
            ..self
        }
    }

    /// `Σx²` of the fitted volumes, from their mean and `Sxx`.
    fn sum_sq(&self) -> f64 {
        self.sxx + self.n as f64 * self.x_mean * self.x_mean
    }

    /// The leverage of a volume `x`: a new prediction's variance there is `s²·h`, and a
    /// fitted point's leave-one-out residual is its residual over `1 − h`. `1/n + (x−x̄)²/Sxx`
    /// for a line, `x²/Σx²` through the origin.
    pub fn leverage(&self, x: f64) -> f64 {
        if self.through_origin {
            x * x / self.sum_sq()
        } else {
            let dx = x - self.x_mean;
            1.0 / self.n as f64 + dx * dx / self.sxx
        }
    }

    /// ŷ at volume `x`, g.
    pub fn predict(&self, x: f64) -> f64 {
        self.intercept + self.slope * x
    }

    /// `Cov(a, b) = −x̄·s²/Sxx` (0 through the origin: `a` is not estimated).
    pub fn cov_intercept_slope(&self) -> f64 {
        if self.through_origin {
            return 0.0;
        }
        -self.x_mean * self.sigma * self.sigma / self.sxx
    }

    /// Residual degrees of freedom: `n − 2`, `n − 1` through the origin.
    pub fn df(&self) -> f64 {
        self.n as f64 - if self.through_origin { 1.0 } else { 2.0 }
    }

    /// The two-sided t quantile for [`PREDICTION_LEVEL`] at this fit's degrees of freedom.
    pub fn t_quantile(&self) -> f64 {
        student_t_quantile(0.5 + PREDICTION_LEVEL / 2.0, self.df())
    }

    /// ŷ and its 95 % prediction interval for one new observation at volume `x`.
    pub fn prediction_interval(&self, x: f64) -> Interval {
        let mean = self.predict(x);
        let half = self.t_quantile() * self.sigma * (1.0 + self.leverage(x)).sqrt();
        Interval {
            mean,
            low: mean - half,
            high: mean + half,
        }
    }

    /// Whether `x` lies outside the fitted volume range.
    pub fn extrapolates(&self, x: f64) -> bool {
        !(x >= self.x_min && x <= self.x_max)
    }

    /// R² and RMSE of this fit's predictions on (`x`, `y`), e.g. a held-out test set.
    pub fn evaluate(&self, x: &[f64], y: &[f64]) -> Metrics {
        let predicted: Vec<f64> = x.iter().map(|&v| self.predict(v)).collect();
        metrics(&predicted, y)
    }
}

/// R² (`1 − SSE/SST`, SST about the mean of `observed`) and RMSE of `predicted` vs `observed`.
pub fn metrics(predicted: &[f64], observed: &[f64]) -> Metrics {
    let n = observed.len().min(predicted.len());
    if n == 0 {
        return Metrics {
            n,
            r2: None,
            rmse_g: None,
        };
    }
    let nf = n as f64;
    let mean = observed[..n].iter().sum::<f64>() / nf;
    let (mut sse, mut sst) = (0.0, 0.0);
    for (p, o) in predicted.iter().zip(observed) {
        sse += (o - p) * (o - p);
        sst += (o - mean) * (o - mean);
    }
    Metrics {
        n,
        r2: (n >= 2 && sst > 0.0).then(|| 1.0 - sse / sst),
        rmse_g: Some((sse / nf).sqrt()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn close(got: f64, want: f64, tol: f64, what: &str) {
        assert!(
            (got - want).abs() <= tol,
            "{what}: got {got}, want {want} ± {tol}"
        );
    }

    // Textbook set worked by hand: x̄ = 3, ȳ = 4, Sxx = 10, Sxy = 6, SST = 6,
    // ŷ = 2.2 + 0.6x, residuals (−0.8, 0.6, 1.0, −0.6, −0.2), SSE = 2.4, s² = 0.8.
    const X: [f64; 5] = [1.0, 2.0, 3.0, 4.0, 5.0];
    const Y: [f64; 5] = [2.0, 4.0, 5.0, 4.0, 5.0];

    #[test]
    fn coefficients_and_errors_match_hand_computation() {
        let f = LinearFit::fit(&X, &Y).unwrap();
        close(f.slope, 0.6, 1e-12, "slope");
        close(f.intercept, 2.2, 1e-12, "intercept");
        close(f.sigma, 0.8f64.sqrt(), 1e-12, "s");
        close(f.se_slope, 0.08f64.sqrt(), 1e-12, "se(b) = √(s²/Sxx)");
        close(
            f.se_intercept,
            0.88f64.sqrt(),
            1e-12,
            "se(a) = √(s²(1/n + x̄²/Sxx))",
        );
        close(
            f.cov_intercept_slope(),
            -0.24,
            1e-12,
            "cov(a,b) = −x̄ s²/Sxx",
        );
        let m = f.evaluate(&X, &Y);
        close(m.r2.unwrap(), 0.6, 1e-12, "R² = 1 − 2.4/6");
        close(m.rmse_g.unwrap(), (2.4f64 / 5.0).sqrt(), 1e-12, "RMSE");
        assert_eq!((f.x_min, f.x_max, f.n), (1.0, 5.0, 5));
    }

    #[test]
    fn prediction_interval_matches_hand_computation() {
        let f = LinearFit::fit(&X, &Y).unwrap();
        // x₀ = 6: ŷ = 5.8, se_pred = √(0.8·(1 + 1/5 + 9/10)) = √1.68, t(0.975, 3) from R.
        let t3 = 3.182_446_305_284_263;
        let pi = f.prediction_interval(6.0);
        close(pi.mean, 5.8, 1e-12, "ŷ(6)");
        close(
            pi.high - pi.mean,
            t3 * 1.68f64.sqrt(),
            1e-9,
            "half width at 6",
        );
        close(pi.mean - pi.low, t3 * 1.68f64.sqrt(), 1e-9, "symmetric");
        // Narrowest at x̄: √(0.8·1.2).
        let at_mean = f.prediction_interval(3.0);
        close(
            at_mean.high - at_mean.mean,
            t3 * 0.96f64.sqrt(),
            1e-9,
            "half width at x̄",
        );
        assert!(f.extrapolates(6.0) && !f.extrapolates(3.0) && !f.extrapolates(5.0));
    }

    #[test]
    fn anscombe_first_set_matches_published_fit() {
        // Anscombe (1973): every set gives ŷ = 3.00 + 0.500x, R² = 0.67, se(b) = 0.118.
        let x = [10.0, 8.0, 13.0, 9.0, 11.0, 14.0, 6.0, 4.0, 12.0, 7.0, 5.0];
        let y = [
            8.04, 6.95, 7.58, 8.81, 8.33, 9.96, 7.24, 4.26, 10.84, 4.82, 5.68,
        ];
        let f = LinearFit::fit(&x, &y).unwrap();
        close(f.intercept, 3.0001, 5e-5, "a");
        close(f.slope, 0.5001, 5e-5, "b");
        close(f.evaluate(&x, &y).r2.unwrap(), 0.6665, 5e-5, "R²");
        close(f.se_slope, 0.1179, 5e-5, "se(b)");
    }

    #[test]
    fn exact_line_has_zero_residual_and_unit_r2() {
        let x = [0.5, 1.0, 2.0, 4.0];
        let y: Vec<f64> = x.iter().map(|v| 3.0 + 40.0 * v).collect();
        let f = LinearFit::fit(&x, &y).unwrap();
        close(f.slope, 40.0, 1e-12, "slope");
        close(f.intercept, 3.0, 1e-12, "intercept");
        close(f.evaluate(&x, &y).r2.unwrap(), 1.0, 1e-15, "R²");
        close(f.sigma, 0.0, 1e-12, "s");
    }

    /// Cuts all alike (90–100 L: zero lies 19 sd from their mean): the removal line goes
    /// through the origin, worked by hand below.
    #[test]
    fn a_tight_cluster_of_volumes_is_fitted_through_the_origin() {
        let x = [90.0, 100.0, 95.0];
        let y = [270.0, 310.0, 280.0];
        let line = LinearFit::fit(&x, &y).unwrap();
        assert!(line.intercept < -50.0, "{line:?}");
        let f = LinearFit::fit_removal(&x, &y).unwrap();
        assert!(f.through_origin && f.intercept == 0.0 && f.se_intercept == 0.0);
        // Σx² = 8100 + 10000 + 9025 = 27125; Σxy = 24300 + 31000 + 26600 = 81900.
        let b = 81_900.0 / 27_125.0;
        close(f.slope, b, 1e-12, "b = Σxy/Σx²");
        let sse: f64 = x.iter().zip(&y).map(|(a, c)| (c - b * a).powi(2)).sum();
        close(f.sigma, (sse / 2.0).sqrt(), 1e-12, "s² = SSE/(n−1)");
        close(f.se_slope, (sse / 2.0 / 27_125.0).sqrt(), 1e-12, "se(b)");
        assert_eq!((f.df(), f.cov_intercept_slope()), (2.0, 0.0));
        close(f.leverage(50.0), 2500.0 / 27_125.0, 1e-12, "h = x²/Σx²");
        // The next date's smaller cut: positive, and the interval says how far it reaches.
        let pi = f.prediction_interval(20.0);
        assert!(pi.mean > 0.0 && line.predict(20.0) < 0.0);
        close(pi.mean, 20.0 * b, 1e-9, "ŷ(20)");
        let t2 = student_t_quantile(0.975, 2.0);
        close(
            pi.high - pi.mean,
            t2 * f.sigma * (1.0f64 + 400.0 / 27_125.0).sqrt(),
            1e-9,
            "half width",
        );
        // The report-like spread keeps its line: Anscombe's zero lies 2.7 sd from x̄.
        let ax = [10.0, 8.0, 13.0, 9.0, 11.0, 14.0, 6.0, 4.0, 12.0, 7.0, 5.0];
        let ay = [
            8.04, 6.95, 7.58, 8.81, 8.33, 9.96, 7.24, 4.26, 10.84, 4.82, 5.68,
        ];
        assert_eq!(
            LinearFit::fit_removal(&ax, &ay).unwrap(),
            LinearFit::fit(&ax, &ay).unwrap()
        );
    }

    #[test]
    fn degenerate_inputs_are_refused_with_a_reason() {
        let few = LinearFit::fit(&[1.0, 2.0], &[1.0, 2.0]).unwrap_err();
        assert!(few.to_string().contains("at least 3"), "{few}");
        let equal = LinearFit::fit(&[2.0; 4], &[1.0, 2.0, 3.0, 4.0]).unwrap_err();
        assert!(equal.to_string().contains("equal"), "{equal}");
        assert!(LinearFit::fit(&[1.0, f64::NAN, 3.0], &[1.0, 2.0, 3.0]).is_err());
        assert!(LinearFit::fit(&[1.0, 2.0, 3.0], &[1.0, 2.0]).is_err());
    }

    #[test]
    fn held_out_metrics_use_the_test_mean() {
        let f = LinearFit::fit(&X, &Y).unwrap();
        // Predictions 2.8 and 5.2 for observed 3 and 5: SSE = 0.08, SST = 2.
        let m = f.evaluate(&[1.0, 5.0], &[3.0, 5.0]);
        close(m.r2.unwrap(), 1.0 - 0.08 / 2.0, 1e-12, "test R²");
        close(m.rmse_g.unwrap(), 0.2, 1e-12, "test RMSE");
        assert_eq!(m.n, 2);
        assert_eq!(metrics(&[], &[]).rmse_g, None);
        assert_eq!(metrics(&[1.0], &[2.0]).r2, None);
    }
}
