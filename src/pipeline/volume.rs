//! Volume of the removed plant (report section 3.4).
//!
//! - **Sum of columns** (the default, section 4.2): on the δ grid each point is a column of
//!   volume `δ²·Δz`; the volume is their sum, in index order (deterministic).
//! - **Convex hull** (Barber et al., 1996): the 3-D hull of the points (x, y, Δz) together
//!   with a virtual point (x, y, 0) under each, so the height down to Δz = 0 counts. Only the
//!   virtual points on the 2-D hull of the footprint can be hull vertices (the others lie in
//!   the flat polygon they span), so only those are added. Computed exactly on the integer
//!   keys ([`super::hull`]); degenerate input gives 0.
//! - **Unsegmented sum of columns** (section 4.2, Fig. 11): the sum over the whole change
//!   cloud, no threshold, no clusters.
//!
//! Units: litres (1 L = 10⁻³ m³).

use serde::{Deserialize, Serialize};

use super::hull::{hull_2d, hull_volume6};
use super::segment::Segmentation;
use super::subtract::ChangeCloud;

/// Volume parameters (section 3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VolumeParams {
    /// Compute the convex-hull volume too (3.4). Default true.
    pub convex_hull: bool,
}

impl Default for VolumeParams {
    fn default() -> Self {
        VolumeParams { convex_hull: true }
    }
}

/// The three volumes of a change cloud, litres.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Volumes {
    /// Σ δ²·Δz over the segmented points (3.4; the default).
    pub sum_of_columns_l: f64,
    /// Convex hull of the segmented points with virtual zero-height points (3.4); 0 if not
    /// computed or degenerate.
    pub convex_hull_l: f64,
    /// Σ δ²·Δz over the whole change cloud (4.2, Fig. 11).
    pub unsegmented_sum_of_columns_l: f64,
}

/// Section 3.4: `Σ δ²·Δz` over `indices`, litres.
pub fn sum_of_columns_l(change: &ChangeCloud, indices: impl IntoIterator<Item = usize>) -> f64 {
    let d2 = change.delta_m * change.delta_m;
    let mut s = 0.0;
    for i in indices {
        s += change.dz[i];
    }
    s * d2 * 1e3
}

/// Section 3.4: convex-hull volume of the points at `indices` with a virtual zero-height
/// point under each, litres.
pub fn convex_hull_volume_l(change: &ChangeCloud, indices: &[usize]) -> f64 {
    let Some(&first) = indices.first() else {
        return 0.0;
    };
    // Relative keys keep the determinants small however far the grid is from its origin.
    let o = change.cell[first];
    let mut pts: Vec<[i64; 3]> = indices
        .iter()
        .map(|&i| {
            let k = change.cell[i];
            [k[0] - o[0], k[1] - o[1], k[2]]
        })
        .collect();
    let foot: Vec<[i64; 2]> = pts.iter().map(|k| [k[0], k[1]]).collect();
    pts.extend(hull_2d(&foot).into_iter().map(|k| [k[0], k[1], 0]));
    let d = change.delta_m;
    hull_volume6(&pts) as f64 / 6.0 * d * d * d * 1e3
}

/// All three volumes for a segmentation.
pub fn volumes(change: &ChangeCloud, seg: &Segmentation, p: &VolumeParams) -> Volumes {
    Volumes {
        sum_of_columns_l: sum_of_columns_l(change, seg.selected.iter().copied()),
        convex_hull_l: if p.convex_hull {
            convex_hull_volume_l(change, &seg.selected)
        } else {
            0.0
        },
        unsegmented_sum_of_columns_l: sum_of_columns_l(change, 0..change.len()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slab(nx: i64, ny: i64, h: i64, x0: i64) -> ChangeCloud {
        let d = 0.003;
        let mut c = ChangeCloud {
            delta_m: d,
            ..Default::default()
        };
        for i in 0..nx {
            for j in 0..ny {
                c.xy.push([(x0 + i) as f64 * d, j as f64 * d]);
                c.dz.push(h as f64 * d);
                c.dexgr.push(0.5);
                c.cell.push([x0 + i, j, h]);
            }
        }
        c
    }

    #[test]
    fn columns_and_hull_of_a_box() {
        let c = slab(40, 30, 50, 0);
        let all: Vec<usize> = (0..c.len()).collect();
        let d = 0.003f64;
        // Columns: 1200 cells of δ² × 50δ.
        let want_cols = 1200.0 * d * d * 50.0 * d * 1e3;
        assert!((sum_of_columns_l(&c, all.iter().copied()) - want_cols).abs() < 1e-12 * want_cols);
        // Hull: the points span 39 × 29 cells of footprint (centres), 50 cells high.
        let want_hull = 39.0 * 29.0 * 50.0 * d * d * d * 1e3;
        let got = convex_hull_volume_l(&c, &all);
        assert!(
            (got - want_hull).abs() <= 1e-9 * want_hull,
            "{got} vs {want_hull}"
        );
    }

    #[test]
    fn hull_is_exact_far_from_the_origin_and_zero_when_flat() {
        let far = slab(10, 10, 7, 3_000_000_000);
        let all: Vec<usize> = (0..far.len()).collect();
        let want = 9.0 * 9.0 * 7.0 * 0.003f64.powi(3) * 1e3;
        assert!((convex_hull_volume_l(&far, &all) - want).abs() <= 1e-9 * want);
        let flat = slab(10, 10, 0, 0);
        assert_eq!(convex_hull_volume_l(&flat, &all), 0.0);
        let line = slab(10, 1, 5, 0);
        assert_eq!(convex_hull_volume_l(&line, &[0, 1, 2, 3]), 0.0);
        assert_eq!(convex_hull_volume_l(&line, &[]), 0.0);
        assert_eq!(sum_of_columns_l(&line, []), 0.0);
    }

    #[test]
    fn a_pyramid_over_its_footprint() {
        // One apex 60 cells up over a flat 0-height square: hull = square pyramid.
        let mut c = slab(21, 21, 0, 0);
        c.dz.push(0.18);
        c.xy.push([0.03, 0.03]);
        c.dexgr.push(0.5);
        c.cell.push([10, 10, 60]);
        let all: Vec<usize> = (0..c.len()).collect();
        let want = 20.0 * 20.0 * 60.0 / 3.0 * 0.003f64.powi(3) * 1e3;
        let got = convex_hull_volume_l(&c, &all);
        assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}");
    }
}
