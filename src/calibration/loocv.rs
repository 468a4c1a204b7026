//! Leave-one-out cross-validation of the line `DM = a + b·V` in closed form (report §4.1).
//!
//! # Method
//!
//! For least squares the leave-one-out residual needs no refit: with the leverage
//! `h_ii = 1/n + (x_i − x̄)²/Sxx` (the diagonal of the hat matrix `H = X(XᵀX)⁻¹Xᵀ`),
//! `e_(i) = y_i − ŷ_(i) = e_i / (1 − h_ii)`. The whole LOOCV of one candidate is therefore one
//! O(n) pass, which is what makes the 340-candidate search cheap once the volumes are known.
//!
//! The removal line may be fitted through the origin ([`LinearFit::fit_removal`]); its
//! leverage is then `x_i²/Σx²`, and the choice between the two, made on all the training
//! volumes, is held in every fold.
//!
//! The report scores a candidate by "the average RMSE of the cross validation". With one
//! sample per fold a fold's RMSE is |e_(i)|, so that phrase reads either as the mean of
//! |e_(i)| or as the RMSE of all held-out predictions, `√(Σe_(i)²/n)` (√(PRESS/n)). haulm
//! scores by the latter — it is in grams like the train/test RMSE it is compared with, and it
//! penalises the one badly predicted sample a calibration must not hide — and reports the
//! former too.
//!
//! # Failure modes
//!
//! Fewer than 3 points, equal volumes, or a point whose removal leaves all other volumes equal
//! (`h_ii = 1`) give `None`: that candidate cannot be cross-validated.

use serde::{Deserialize, Serialize};

use super::ols::LinearFit;

/// The cross-validation score of one candidate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Loocv {
    /// `√(Σ e_(i)² / n)`, g: the search's score.
    pub rmse_g: f64,
    /// `Σ |e_(i)| / n`, g: the literal "mean of the per-fold RMSEs".
    pub mean_abs_g: f64,
}

/// Leave-one-out residuals `y_i − ŷ_(i)` of the line fitted without point `i`, in input order.
///
/// `None` when the full fit is degenerate or some `h_ii` is 1 (see the module docs).
pub fn residuals(x: &[f64], y: &[f64]) -> Option<Vec<f64>> {
    let fit = LinearFit::fit_removal(x, y).ok()?;
    let mut out = Vec::with_capacity(fit.n);
    for (xi, yi) in x.iter().zip(y) {
        let one_minus_h = 1.0 - fit.leverage(*xi);
        // h → 1 means the other n−1 volumes are all equal: the refit has no slope.
        if one_minus_h.is_nan() || one_minus_h <= 1e-9 {
            return None;
        }
        out.push((yi - fit.predict(*xi)) / one_minus_h);
    }
    Some(out)
}

/// The LOOCV score of the line on (`x`, `y`).
pub fn score(x: &[f64], y: &[f64]) -> Option<Loocv> {
    let e = residuals(x, y)?;
    let nf = e.len() as f64;
    Some(Loocv {
        rmse_g: (e.iter().map(|v| v * v).sum::<f64>() / nf).sqrt(),
        mean_abs_g: e.iter().map(|v| v.abs()).sum::<f64>() / nf,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64, so the test data is fixed without a rand dependency.
    fn uniform(state: &mut u64) -> f64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn closed_form_equals_brute_force_refits() {
        let mut s = 7u64;
        // Volumes spread from near zero (a line), then all alike (through the origin: the
        // folds hold the model chosen on all of them).
        for (lo, span) in [(0.2, 2.0), (9.0, 1.0)] {
            for n in [3usize, 4, 7, 20] {
                let x: Vec<f64> = (0..n).map(|_| lo + span * uniform(&mut s)).collect();
                let y: Vec<f64> = x
                    .iter()
                    .map(|v| 8.0 + 45.0 * v + 10.0 * (uniform(&mut s) - 0.5))
                    .collect();
                let fast = residuals(&x, &y).unwrap();
                let origin = LinearFit::fit_removal(&x, &y).unwrap().through_origin;
                assert!(
                    origin || lo < 1.0,
                    "n = {n}: volumes all alike fit through zero"
                );
                // 20 volumes spread from near zero fix their line's intercept
                assert!(
                    !origin || lo > 1.0 || n < 20,
                    "n = {n}: a spread keeps its line"
                );
                for i in 0..n {
                    let xs: Vec<f64> = (0..n).filter(|&j| j != i).map(|j| x[j]).collect();
                    let ys: Vec<f64> = (0..n).filter(|&j| j != i).map(|j| y[j]).collect();
                    // Two points are enough to predict; fit them directly when n − 1 = 2.
                    let (b, a) = if origin {
                        let sxy: f64 = xs.iter().zip(&ys).map(|(a, b)| a * b).sum();
                        (sxy / xs.iter().map(|v| v * v).sum::<f64>(), 0.0)
                    } else if xs.len() == 2 {
                        let b = (ys[1] - ys[0]) / (xs[1] - xs[0]);
                        (b, ys[0] - b * xs[0])
                    } else {
                        let f = LinearFit::fit(&xs, &ys).unwrap();
                        (f.slope, f.intercept)
                    };
                    let brute = y[i] - (a + b * x[i]);
                    assert!(
                        (fast[i] - brute).abs() <= 1e-9 * (1.0 + brute.abs()),
                        "n = {n}, i = {i}: closed form {} vs refit {brute}",
                        fast[i]
                    );
                }
            }
        }
    }

    #[test]
    fn score_aggregates_the_residuals() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [2.0, 4.0, 5.0, 4.0, 5.0];
        let e = residuals(&x, &y).unwrap();
        let s = score(&x, &y).unwrap();
        // Leverages 0.6, 0.3, 0.2, 0.3, 0.6 on residuals −0.8, 0.6, 1.0, −0.6, −0.2.
        let want = [-2.0, 6.0 / 7.0, 1.25, -6.0 / 7.0, -0.5];
        for (g, w) in e.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{g} vs {w}");
        }
        let press: f64 = want.iter().map(|v| v * v).sum();
        assert!((s.rmse_g - (press / 5.0).sqrt()).abs() < 1e-12);
        let mae: f64 = want.iter().map(|v: &f64| v.abs()).sum::<f64>() / 5.0;
        assert!((s.mean_abs_g - mae).abs() < 1e-12);
    }

    #[test]
    fn a_lone_distinct_volume_cannot_be_cross_validated() {
        // Leaving out x = 5 leaves three equal volumes.
        assert!(score(&[1.0, 1.0, 1.0, 5.0], &[1.0, 2.0, 3.0, 9.0]).is_none());
        assert!(score(&[1.0, 2.0], &[1.0, 2.0]).is_none());
    }
}
