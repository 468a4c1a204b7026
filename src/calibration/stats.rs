//! Student-t quantiles for prediction intervals.
//!
//! # Method
//!
//! The t distribution function is written through the regularised incomplete beta function,
//! `P(T ≤ t) = 1 − ½·I_{ν/(ν+t²)}(ν/2, ½)` for `t ≥ 0`, evaluated with Lentz's continued
//! fraction (Numerical Recipes §6.4) and a Lanczos log-gamma (g = 7, 9 terms, ~1e-15
//! relative). The quantile is found by bisection on that function to machine precision; it is
//! called a handful of times per fit, so robustness beats speed here.
//!
//! An own implementation instead of a statistics crate keeps the dependency list fixed; the
//! tests pin it to closed forms (ν = 1, 2, 4) and to table values.

use std::f64::consts::PI;

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, n = 9).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection keeps the series in its accurate range.
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=500 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-16 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function `I_x(a, b)`, `0 ≤ x ≤ 1`.
fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    // The continued fraction converges fast only on one side of the mean; use the symmetry
    // I_x(a,b) = 1 − I_{1−x}(b,a) on the other.
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// `P(T ≤ t)` for Student's t with `df` degrees of freedom.
pub fn student_t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * inc_beta(0.5 * df, 0.5, df / (df + t * t));
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p`-quantile of Student's t with `df > 0` degrees of freedom, `0 < p < 1`.
///
/// Returns NaN for arguments outside those ranges, so a caller's degenerate fit shows up as a
/// non-finite interval rather than a panic.
pub fn student_t_quantile(p: f64, df: f64) -> f64 {
    if !(p > 0.0 && p < 1.0 && df > 0.0) {
        return f64::NAN;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, df);
    }
    if p == 0.5 {
        return 0.0;
    }
    // Bracket, then bisect: the CDF is monotone, so this cannot fail to converge.
    let mut hi = 2.0;
    while student_t_cdf(hi, df) < p {
        hi *= 2.0;
        if hi > 1e300 {
            return f64::INFINITY;
        }
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if student_t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn close(got: f64, want: f64, tol: f64) {
        assert!((got - want).abs() <= tol, "got {got}, want {want} ± {tol}");
    }

    #[test]
    fn quantile_matches_closed_forms() {
        for p in [0.6, 0.9, 0.975, 0.995] {
            // ν = 1 is Cauchy: tan(π(p − ½)).
            close(student_t_quantile(p, 1.0), (PI * (p - 0.5)).tan(), 1e-9);
            // ν = 2: (2p − 1) / √(2p(1 − p)).
            close(
                student_t_quantile(p, 2.0),
                (2.0 * p - 1.0) / (2.0 * p * (1.0 - p)).sqrt(),
                1e-11,
            );
            // ν = 4: with α = 4p(1−p), t = √( 4(cos(⅓·acos(√α))/√α − 1) ).
            let alpha = 4.0 * p * (1.0 - p);
            let q = ((alpha.sqrt()).acos() / 3.0).cos() / alpha.sqrt();
            close(student_t_quantile(p, 4.0), (4.0 * (q - 1.0)).sqrt(), 1e-11);
        }
    }

    #[test]
    fn quantile_matches_table_values() {
        // qt(0.975, df) from R.
        let table = [
            (3.0, 3.182_446_305_284_263),
            (5.0, 2.570_581_835_636_314),
            (10.0, 2.228_138_851_986_274),
            (20.0, 2.085_963_447_265_837),
            (30.0, 2.042_272_456_301_238),
        ];
        for (df, want) in table {
            close(student_t_quantile(0.975, df), want, 1e-9);
        }
        // Large ν: Cornish–Fisher around z = qnorm(0.975), error O(ν⁻³).
        let (z, nu) = (1.959_963_984_540_054f64, 1e5);
        let cf = z
            + (z.powi(3) + z) / (4.0 * nu)
            + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * nu * nu);
        close(student_t_quantile(0.975, nu), cf, 1e-9);
    }

    #[test]
    fn cdf_is_symmetric_and_inverts_the_quantile() {
        for df in [1.5, 3.0, 17.0] {
            close(student_t_cdf(0.0, df), 0.5, 1e-15);
            for t in [0.3, 1.0, 2.5, 7.0] {
                close(student_t_cdf(-t, df), 1.0 - student_t_cdf(t, df), 1e-14);
            }
            close(
                student_t_quantile(0.025, df),
                -student_t_quantile(0.975, df),
                0.0,
            );
            close(student_t_cdf(student_t_quantile(0.9, df), df), 0.9, 1e-13);
        }
    }

    #[test]
    fn bad_arguments_give_nan() {
        assert!(student_t_quantile(0.975, 0.0).is_nan());
        assert!(student_t_quantile(1.0, 5.0).is_nan());
        assert!(student_t_quantile(f64::NAN, 5.0).is_nan());
    }
}
