//! A plot's canopy density by row-phase strata (step 4 of the module docs of [`super`]).
//!
//! # Why
//!
//! A plot's density is measured over the cells a frame observed. Across the rows the canopy
//! is not uniform: tall over a row, low over the furrow between rows. A frame sees the
//! plot unevenly across it: a low camera's stereo overlap ends on one side well inside the
//! plot, and beyond it the outer row's flank has no depth, while the furrow under the
//! camera is seen whole. Averaged over the cells observed, the furrow then weighs more than
//! it does in the plot, and the plot reads low (camera-low seed 27, a July frame at 1.1 m:
//! 6 of the 120 cells of the stereo side's outer 0.3 m observed, 77 of 80 at the furrow).
//!
//! # Method
//!
//! Post-stratification by the rows' period. Each 5 cm cell falls in a stratum by where it
//! lies between one row and the next: its across-row position modulo the row spacing, in
//! cell-wide bins. A crop row is the same along its length and the rows repeat at the row
//! spacing, so a stratum's observed cells stand for all of that stratum in the plot. The
//! plot's density is the mean of the strata's densities (each the area-weighted mean of its
//! observed cells), weighted by the plot's own area in each stratum (its polygon less the
//! sampled footprints). Strata the frame did not observe at all are left out and the weights
//! of the others renormalised. On a frame that sees the plot evenly this equals the plain
//! mean.
//!
//! Measured (`cargo bench --bench trial`, thirteen simulated seasons): the weekly dry
//! matter's median error from week 3 went 18.0 → 16.5 % and 11.9 → 11.1 % at 1.1 m
//! (camera-low seeds 27 and 8) and moved by −0.6 to +0.2 points on the eleven at 1.7 m;
//! on three held-out seasons by +0.5 (camera-low seed 9, 1.1 m), −0.5 (rows-97 seed 23,
//! 1.4 m) and +0.4 points (robot-in-view seed 3, 2.0 m).

use crate::geo::polygon;

use super::plot::observed_areas_m2;

/// The rows' period across them, for [`density`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Rows {
    /// Unit direction of the rows, ground frame.
    pub direction: [f64; 2],
    /// Row spacing, metres.
    pub spacing_m: f64,
}

impl Rows {
    /// The stratum of a point: its across-row position modulo the spacing, in bins of
    /// `cell_m`.
    fn stratum(&self, p: [f64; 2], cell_m: f64) -> i64 {
        let across = [-self.direction[1], self.direction[0]];
        let a = (p[0] * across[0] + p[1] * across[1]).rem_euclid(self.spacing_m);
        (a / cell_m).floor() as i64
    }
}

/// The plot's density (mean `Δz − level` per unit area) by strata. `keys` are the observed
/// coverage cells (`cell_m` wide), `density` their mean `Δz − level`, `areas` their observed
/// areas; `polygon` and `masks` the plot. `None` when nothing was observed, or the rows
/// are not usable (a spacing that is not positive and finite).
pub(super) fn density(
    keys: &[(i64, i64)],
    density: &[f64],
    areas: &[f64],
    cell_m: f64,
    polygon: &[[f64; 2]],
    masks: &[Vec<[f64; 2]>],
    rows: Rows,
) -> Option<f64> {
    if !(rows.spacing_m.is_finite() && rows.spacing_m > 0.0) || keys.is_empty() {
        return None;
    }
    let centre = |&(i, j): &(i64, i64)| [(i as f64 + 0.5) * cell_m, (j as f64 + 0.5) * cell_m];
    // Observed: Σ a·d and Σ a per stratum, in a fixed (sorted) order.
    let mut seen: std::collections::BTreeMap<i64, (f64, f64)> = Default::default();
    for ((k, d), a) in keys.iter().zip(density).zip(areas) {
        if *a > 0.0 {
            let e = seen.entry(rows.stratum(centre(k), cell_m)).or_default();
            e.0 += a * d;
            e.1 += a;
        }
    }
    // The plot's area per stratum: every cell over the polygon's bounds.
    let b = polygon::bounds(polygon);
    let key = |v: f64| (v / cell_m).floor() as i64;
    let all: Vec<(i64, i64)> = (key(b[1])..=key(b[3]))
        .flat_map(|j| (key(b[0])..=key(b[2])).map(move |i| (i, j)))
        .collect();
    let mut plot: std::collections::BTreeMap<i64, f64> = Default::default();
    for (k, a) in all
        .iter()
        .zip(observed_areas_m2(&all, cell_m, polygon, masks))
    {
        if a > 0.0 {
            *plot.entry(rows.stratum(centre(k), cell_m)).or_default() += a;
        }
    }
    let (mut sum, mut weight) = (0.0, 0.0);
    for (s, &(ad, a)) in &seen {
        if let Some(&w) = plot.get(s)
            && a > 0.0
        {
            sum += w * ad / a;
            weight += w;
        }
    }
    (weight > 0.0).then(|| sum / weight)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1.5 m × 1 m plot (x across, rows along y at x = −0.375 and 0.375, spacing 0.75 m)
    /// on 5 cm cells: canopy 0.4 m within 0.2 m of a row line, 0.1 m elsewhere.
    fn truth(x: f64) -> f64 {
        let r = (x + 0.375).rem_euclid(0.75);
        if r.min(0.75 - r) < 0.2 { 0.4 } else { 0.1 }
    }

    /// The plot's 5 cm cells (30 across × 20 along) that `keep(x, j)` keeps, with their
    /// true density and whole area.
    fn cells(keep: impl Fn(f64, i32) -> bool) -> (Vec<(i64, i64)>, Vec<f64>, Vec<f64>) {
        let (mut keys, mut d, mut a) = (Vec::new(), Vec::new(), Vec::new());
        for i in -15..15 {
            for j in -10..10 {
                let x = (f64::from(i) + 0.5) * 0.05;
                if keep(x, j) {
                    keys.push((i64::from(i), i64::from(j)));
                    d.push(truth(x));
                    a.push(0.0025);
                }
            }
        }
        (keys, d, a)
    }

    #[test]
    fn unevenly_observed_strata_are_weighed_as_the_plot_holds_them() {
        let poly = crate::canopy::tests::rect(-0.75, -0.5, 0.75, 0.5);
        let rows = Rows {
            direction: [0.0, 1.0],
            spacing_m: 0.75,
        };
        let (all_k, all_d, all_a) = cells(|_, _| true);
        let mean = all_d.iter().sum::<f64>() / all_d.len() as f64;
        // The frame sees the left row only over two cells along it.
        let (keys, d, a) = cells(|x, j| !(-0.55..-0.2).contains(&x) || (0..2).contains(&j));
        let plain = d.iter().zip(&a).map(|(d, a)| d * a).sum::<f64>() / a.iter().sum::<f64>();
        assert!(
            plain < mean - 0.005,
            "the plain mean over-weighs the furrows: {plain} vs {mean}"
        );
        let got = density(&keys, &d, &a, 0.05, &poly, &[], rows).unwrap();
        assert!((got - mean).abs() < 1e-9, "{got} vs {mean}");
        // Seen whole, the strata give the plain mean.
        let even = density(&all_k, &all_d, &all_a, 0.05, &poly, &[], rows).unwrap();
        assert!((even - mean).abs() < 1e-9);
        // No usable spacing: no strata.
        let bad = Rows {
            spacing_m: 0.0,
            ..rows
        };
        assert_eq!(density(&keys, &d, &a, 0.05, &poly, &[], bad), None);
    }
}
