//! Resampling both clouds to one 3 mm grid (report section 3.2.2, Eq. 7–9).
//!
//! # Method
//!
//! Each coordinate is snapped to its cell: `i = ⌊(p − (p₀ − δ/2)) / δ⌋` (Eq. 7–9 as
//! printed), and the resampled coordinate is the cell centre `p₀ + i·δ` — what the text's
//! "rounds the number to the nearest integer" gives; the two readings differ by a constant
//! δ/2 that cancels in every difference. The grid is the fixed ("after") ground frame's, with
//! `p₀ = 0`: cells do not depend on the clouds' contents, and Δz is a whole number of cells
//! (ground at z = 0 is a cell centre). Points outside the xy extent of the other cloud are
//! discarded (3.2.2); z is not limited, or the removed plant (taller than anything "after")
//! would be.
//!
//! *Decision* — may a 3 mm column hold several points? The report resamples without merging
//! ("the colour of the resampled point is the same as the original point"), yet 3.4 treats
//! "each point" as "a column". At 1.7 m a pixel covers ≈ 3.06 mm of ground, so soil columns
//! are single or empty, but a plant top 0.5 m closer is seen at (1.7/1.2)² ≈ 2 pixels per
//! column: keeping every point counts those columns twice and roughly doubles the plant's
//! volume. The default ([`ColumnRule::Highest`]) keeps one point per column, the highest —
//! the surface seen from above, the same rule 3.2.3 uses to link. [`ColumnRule::Every`] is the
//! literal reading.
//!
//! *Decision* — empty columns under the surface. Where the canopy is steep, a pixel's ray
//! meets it at a grazing angle and its xy footprint grows several-fold (on a 35 cm dome the
//! outer flank is sampled every ~10 mm), and missing depth punches isolated holes; those
//! columns hold no point and their volume is lost (measured −8.5 % on a 46 L dome). With
//! `fill_gap_cells = g > 0` (default 2), a run of at most `g` empty columns between two
//! occupied ones along a grid row, then along a grid column, is filled by linear
//! interpolation of z (and ExGR) between them. A cloud's outline never grows (a gap needs
//! points on both sides), and gaps wider than 2δ (occlusion shadows) stay empty. Applies
//! to the [`ColumnRule::Highest`] rule on the dense index (every 544 × 1024 frame); 0 is the
//! report's reading.
//!
//! Keys are `i64` per axis ([`super::keys`]): no extent overflows them.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cloud::Cloud;
use super::keys::{KeyMap, cell, key_map};

/// How many points a column keeps (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColumnRule {
    /// One point per xy cell: the highest. The default.
    Highest,
    /// Every point, snapped (the report's literal reading).
    Every,
}

/// Resampling parameters (section 3.2.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ResampleParams {
    /// Grid step δ (Eq. 7–9), metres. Default 0.003.
    pub delta_m: f64,
    /// Points per column. Default [`ColumnRule::Highest`].
    pub columns: ColumnRule,
    /// Fill runs of at most this many empty columns by interpolation (see the module
    /// docs; 0 = off). Default 2.
    pub fill_gap_cells: u32,
}

impl Default for ResampleParams {
    fn default() -> Self {
        ResampleParams {
            delta_m: 0.003,
            columns: ColumnRule::Highest,
            fill_gap_cells: 2,
        }
    }
}

/// A cloud on the δ grid: integer cell keys (x, y, z) with colour.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GridCloud {
    /// Grid step δ, metres.
    pub delta_m: f64,
    /// Cell keys; the point is at `key · δ`.
    pub keys: Vec<[i64; 3]>,
    /// Colour of the original point.
    pub rgb: Vec<[u8; 3]>,
    /// ExGR of the original point.
    pub exgr: Vec<f32>,
    /// How many of the points were interpolated into empty columns.
    pub filled: usize,
}

impl GridCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.keys.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
    /// Position of point `i`, metres.
    pub fn xyz(&self, i: usize) -> [f64; 3] {
        self.keys[i].map(|k| k as f64 * self.delta_m)
    }
    /// The xy key bounds `[min_x, min_y, max_x, max_y]`, if any point.
    pub fn xy_bounds(&self) -> Option<[i64; 4]> {
        let mut it = self.keys.iter();
        let f = it.next()?;
        let mut b = [f[0], f[1], f[0], f[1]];
        for k in it {
            b[0] = b[0].min(k[0]);
            b[1] = b[1].min(k[1]);
            b[2] = b[2].max(k[0]);
            b[3] = b[3].max(k[1]);
        }
        Some(b)
    }
}

/// Maps xy columns to a `u32` payload: a dense array over the key bounds when that is small
/// (the 544 × 1024 case: ~6·10⁵ cells, 2.4 MB), a hash map otherwise (an outlier kilometres
/// away must not allocate gigabytes).
pub enum ColumnIndex {
    /// Row-major over `[x0, y0] .. [x0 + nx, y0 + ny]`, `u32::MAX` = empty.
    Dense {
        /// Lowest x key.
        x0: i64,
        /// Lowest y key.
        y0: i64,
        /// Columns along x.
        nx: usize,
        /// Columns along y.
        ny: usize,
        /// Payloads.
        cells: Vec<u32>,
    },
    /// Sparse fallback.
    Sparse(KeyMap<[i64; 2], u32>),
}

impl ColumnIndex {
    /// An empty index able to hold columns within `bounds` (`[min_x, min_y, max_x, max_y]`),
    /// for about `n` entries.
    pub fn new(bounds: [i64; 4], n: usize) -> Self {
        let nx = (bounds[2] as i128 - bounds[0] as i128 + 1) as u128;
        let ny = (bounds[3] as i128 - bounds[1] as i128 + 1) as u128;
        let cells = nx.saturating_mul(ny);
        if cells <= (8 * n as u128).max(1 << 20) {
            ColumnIndex::Dense {
                x0: bounds[0],
                y0: bounds[1],
                nx: nx as usize,
                ny: ny as usize,
                cells: vec![u32::MAX; cells as usize],
            }
        } else {
            ColumnIndex::Sparse(key_map(n))
        }
    }

    #[inline]
    fn slot(&self, x: i64, y: i64) -> Option<usize> {
        match self {
            ColumnIndex::Dense { x0, y0, nx, ny, .. } => {
                let (i, j) = (x.wrapping_sub(*x0), y.wrapping_sub(*y0));
                (i >= 0 && j >= 0 && (i as u64) < *nx as u64 && (j as u64) < *ny as u64)
                    .then(|| j as usize * nx + i as usize)
            }
            ColumnIndex::Sparse(_) => None,
        }
    }

    /// The payload of column (x, y).
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> Option<u32> {
        match self {
            ColumnIndex::Dense { cells, .. } => {
                let v = cells[self.slot(x, y)?];
                (v != u32::MAX).then_some(v)
            }
            ColumnIndex::Sparse(m) => m.get(&[x, y]).copied(),
        }
    }

    /// Set the payload of column (x, y) (which must lie within the bounds).
    #[inline]
    pub fn set(&mut self, x: i64, y: i64, v: u32) {
        if let Some(s) = self.slot(x, y)
            && let ColumnIndex::Dense { cells, .. } = self
        {
            cells[s] = v;
            return;
        }
        if let ColumnIndex::Sparse(m) = self {
            m.insert([x, y], v);
        }
    }

    /// The occupied payloads in a fixed order (row-major for dense, key order for sparse).
    pub fn values(&self) -> Vec<u32> {
        match self {
            ColumnIndex::Dense { cells, .. } => {
                cells.iter().copied().filter(|&v| v != u32::MAX).collect()
            }
            ColumnIndex::Sparse(m) => {
                let mut kv: Vec<([i64; 2], u32)> = m.iter().map(|(k, v)| (*k, *v)).collect();
                kv.sort_unstable_by_key(|e| [e.0[1], e.0[0]]);
                kv.into_iter().map(|e| e.1).collect()
            }
        }
    }
}

/// Eq. (7)–(9): snap `cloud` (fixed-frame coordinates) to the δ grid, keeping points inside
/// `limits` (xy key bounds, inclusive) and applying the column rule.
pub fn resample(cloud: &Cloud, limits: Option<[i64; 4]>, p: &ResampleParams) -> GridCloud {
    let keys = grid_keys(cloud, None, p.delta_m);
    resample_keys(cloud, &keys, limits, p)
}

/// Eq. (7)–(9): the cell keys of `cloud`'s points, moved by `m` first if given (so the
/// aligned cloud is never materialised).
pub fn grid_keys(cloud: &Cloud, m: Option<&nalgebra::Matrix4<f64>>, d: f64) -> Vec<[i64; 3]> {
    // p₀ = 0, so the cell origin p₀ − δ/2 is −δ/2.
    let o = -0.5 * d;
    cloud
        .xyz
        .par_iter()
        .with_min_len(8192)
        .map(|&q| {
            let q = m.map_or(q, |m| super::cloud::apply(m, q));
            [cell(q[0], o, d), cell(q[1], o, d), cell(q[2], o, d)] // Eq. (7), (8), (9)
        })
        .collect()
}

/// The xy bounds `[min_x, min_y, max_x, max_y]` of keys.
pub fn key_bounds(keys: &[[i64; 3]]) -> Option<[i64; 4]> {
    let f = keys.first()?;
    let mut b = [f[0], f[1], f[0], f[1]];
    for k in keys {
        b = [
            b[0].min(k[0]),
            b[1].min(k[1]),
            b[2].max(k[0]),
            b[3].max(k[1]),
        ];
    }
    Some(b)
}

/// [`resample`] from precomputed [`grid_keys`].
pub fn resample_keys(
    cloud: &Cloud,
    keys: &[[i64; 3]],
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
) -> GridCloud {
    let d = p.delta_m;
    let inside = |k: &[i64; 3]| {
        limits.is_none_or(|b| k[0] >= b[0] && k[1] >= b[1] && k[0] <= b[2] && k[1] <= b[3])
    };
    let mut out = GridCloud {
        delta_m: d,
        ..GridCloud::default()
    };
    match p.columns {
        ColumnRule::Every => {
            for (i, k) in keys.iter().enumerate() {
                if inside(k) {
                    out.keys.push(*k);
                    out.rgb.push(cloud.rgb[i]);
                    out.exgr.push(cloud.exgr[i]);
                }
            }
        }
        ColumnRule::Highest => {
            let mut b: Option<[i64; 4]> = None;
            for k in keys.iter().filter(|k| inside(k)) {
                b = Some(match b {
                    None => [k[0], k[1], k[0], k[1]],
                    Some(b) => [
                        b[0].min(k[0]),
                        b[1].min(k[1]),
                        b[2].max(k[0]),
                        b[3].max(k[1]),
                    ],
                });
            }
            let Some(b) = b else { return out };
            let mut idx = ColumnIndex::new(b, keys.len());
            for (i, k) in keys.iter().enumerate() {
                if !inside(k) {
                    continue;
                }
                // The highest wins; on a tie the first (in pixel order) stays.
                match idx.get(k[0], k[1]) {
                    Some(j) if keys[j as usize][2] >= k[2] => {}
                    _ => idx.set(k[0], k[1], i as u32),
                }
            }
            let mut fill = Filled {
                n: keys.len(),
                keys: Vec::new(),
                rgb: Vec::new(),
                exgr: Vec::new(),
            };
            if p.fill_gap_cells > 0 && matches!(idx, ColumnIndex::Dense { .. }) {
                let get = |f: &Filled, i: u32| -> ([i64; 3], [u8; 3], f32) {
                    let i = i as usize;
                    if i < f.n {
                        (keys[i], cloud.rgb[i], cloud.exgr[i])
                    } else {
                        (f.keys[i - f.n], f.rgb[i - f.n], f.exgr[i - f.n])
                    }
                };
                fill_gaps(&mut idx, &mut fill, p.fill_gap_cells as i64, get);
            }
            let sel = idx.values();
            out.filled = fill.keys.len();
            for &i in &sel {
                let i = i as usize;
                if i < fill.n {
                    out.keys.push(keys[i]);
                    out.rgb.push(cloud.rgb[i]);
                    out.exgr.push(cloud.exgr[i]);
                } else {
                    out.keys.push(fill.keys[i - fill.n]);
                    out.rgb.push(fill.rgb[i - fill.n]);
                    out.exgr.push(fill.exgr[i - fill.n]);
                }
            }
        }
    }
    out
}

/// Interpolated points, indexed after the `n` original ones.
struct Filled {
    n: usize,
    keys: Vec<[i64; 3]>,
    rgb: Vec<[u8; 3]>,
    exgr: Vec<f32>,
}

/// Fill runs of ≤ `g` empty columns between occupied ones, along rows then along columns.
/// Both passes walk the dense array in memory order (the column pass keeps one "last
/// occupied row" per column), so the cost is two sequential sweeps.
fn fill_gaps(
    idx: &mut ColumnIndex,
    fill: &mut Filled,
    g: i64,
    get: impl Fn(&Filled, u32) -> ([i64; 3], [u8; 3], f32),
) {
    let ColumnIndex::Dense {
        x0,
        y0,
        nx,
        ny,
        cells,
    } = idx
    else {
        return;
    };
    let (x0, y0, nx, ny) = (*x0, *y0, *nx, *ny);
    let g = g as usize;
    let push = |fill: &mut Filled, a: u32, b: u32, t: f64, x: i64, y: i64| -> u32 {
        let (ka, ca, ea) = get(fill, a);
        let (kb, cb, eb) = get(fill, b);
        let z = (ka[2] as f64 + t * (kb[2] - ka[2]) as f64).round() as i64;
        let id = (fill.n + fill.keys.len()) as u32;
        fill.keys.push([x, y, z]);
        fill.rgb.push(if t < 0.5 { ca } else { cb });
        fill.exgr.push(ea + t as f32 * (eb - ea));
        id
    };
    // Along rows (x).
    for row in 0..ny {
        let base = row * nx;
        let mut last: Option<(usize, u32)> = None;
        for col in 0..nx {
            let v = cells[base + col];
            if v == u32::MAX {
                continue;
            }
            if let Some((lc, lv)) = last
                && col - lc > 1
                && col - lc - 1 <= g
            {
                for q in lc + 1..col {
                    let t = (q - lc) as f64 / (col - lc) as f64;
                    let id = push(fill, lv, v, t, x0 + q as i64, y0 + row as i64);
                    cells[base + q] = id;
                }
            }
            last = Some((col, v));
        }
    }
    // Along columns (y), on the row-filled grid.
    let mut last_row = vec![usize::MAX; nx];
    let mut last_val = vec![u32::MAX; nx];
    for row in 0..ny {
        for col in 0..nx {
            let v = cells[row * nx + col];
            if v == u32::MAX {
                continue;
            }
            let lr = last_row[col];
            if lr != usize::MAX && row - lr > 1 && row - lr - 1 <= g {
                for q in lr + 1..row {
                    let t = (q - lr) as f64 / (row - lr) as f64;
                    let id = push(fill, last_val[col], v, t, x0 + col as i64, y0 + q as i64);
                    cells[q * nx + col] = id;
                }
            }
            last_row[col] = row;
            last_val[col] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(pts: &[[f64; 3]]) -> Cloud {
        Cloud {
            xyz: pts.to_vec(),
            rgb: (0..pts.len()).map(|i| [i as u8, 0, 0]).collect(),
            exgr: vec![0.0; pts.len()],
        }
    }

    #[test]
    fn snapping_follows_eq_7_to_9_with_cell_centres() {
        let c = cloud(&[[0.0014, -0.0016, 0.0046], [0.0029, 0.0, -0.0015]]);
        let g = resample(
            &c,
            None,
            &ResampleParams {
                columns: ColumnRule::Every,
                ..Default::default()
            },
        );
        // 0.0014 → cell 0 (|p| < δ/2), −0.0016 → −1, 0.0046 → 2 (0.0045 is the boundary).
        assert_eq!(g.keys[0], [0, -1, 2]);
        // 0.0029 → 1; −0.0015 is on the boundary of cells −1 and 0: floor puts it in −1... but
        // (−0.0015 + 0.0015)/δ = 0 exactly, so cell 0.
        assert_eq!(g.keys[1], [1, 0, 0]);
        assert!((g.xyz(0)[2] - 0.006).abs() < 1e-15);
    }

    #[test]
    fn highest_point_per_column_wins_and_every_keeps_all() {
        let pts = [
            [0.0, 0.0, 0.010],
            [0.0005, 0.0, 0.020],
            [0.0007, 0.0005, 0.015],
            [0.01, 0.0, 0.0],
        ];
        let no_fill = ResampleParams {
            fill_gap_cells: 0,
            ..Default::default()
        };
        let hi = resample(&cloud(&pts), None, &no_fill);
        assert_eq!(hi.len(), 2);
        assert_eq!(hi.rgb[0], [1, 0, 0], "the 20 mm point is the column's top");
        let every = resample(
            &cloud(&pts),
            None,
            &ResampleParams {
                columns: ColumnRule::Every,
                ..Default::default()
            },
        );
        assert_eq!(every.len(), 4);
    }

    #[test]
    fn gaps_of_two_columns_are_interpolated_wider_ones_and_the_outline_are_not() {
        let d = 0.003;
        // Row y = 0: columns 0, 3 (gap 2 → filled), 7 (gap 3 → not).
        let pts = [
            [0.0, 0.0, 0.0],
            [3.0 * d, 0.0, 9.0 * d],
            [7.0 * d, 0.0, 0.0],
        ];
        let g = resample(&cloud(&pts), None, &ResampleParams::default());
        assert_eq!(g.filled, 2);
        assert_eq!(g.len(), 5);
        assert!(
            g.keys.contains(&[1, 0, 3]) && g.keys.contains(&[2, 0, 6]),
            "{:?}",
            g.keys
        );
        assert!(!g.keys.iter().any(|k| k[0] > 3 && k[0] < 7));
        let off = ResampleParams {
            fill_gap_cells: 0,
            ..Default::default()
        };
        assert_eq!(resample(&cloud(&pts), None, &off).len(), 3);
    }

    #[test]
    fn limits_discard_points_outside_the_other_cloud() {
        let pts = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]];
        let g = resample(
            &cloud(&pts),
            Some([0, 0, 10, 100]),
            &ResampleParams::default(),
        );
        assert_eq!(g.len(), 2);
    }

    #[test]
    fn keys_stay_exact_far_from_the_origin() {
        // ENU coordinates thousands of kilometres out: 64-bit keys, exact neighbours.
        let far = 4.0e6;
        let pts = [
            [far, -far, 0.0],
            [far + 0.003, -far, 0.0],
            [far, -far + 0.003, 0.003],
        ];
        let g = resample(&cloud(&pts), None, &ResampleParams::default());
        assert_eq!(
            g.len(),
            3,
            "three distinct columns, the sparse index handles the extent"
        );
        let k0 = (far / 0.003).round() as i64;
        assert!(g.keys.contains(&[k0, -k0, 0]));
        assert!(g.keys.contains(&[k0 + 1, -k0, 0]));
        assert!(g.keys.contains(&[k0, -k0 + 1, 1]));
        // And a cloud spanning a huge extent falls back to the sparse index.
        let wide = resample(
            &cloud(&[[0.0, 0.0, 0.0], [1.0e5, 1.0e5, 0.0]]),
            None,
            &ResampleParams::default(),
        );
        assert_eq!(wide.len(), 2);
    }
}
