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
//! outer flank is sampled every ~10 mm); a canopy of many small tilted leaves is seen
//! partly edge-on, and missing depth punches holes. Those columns hold no point and their
//! volume is lost. With `fill_gap_cells = g > 0`, a run of at most `g` empty columns
//! between two occupied ones along a grid row, then along a grid column, is filled by
//! linear interpolation of z (and ExGR) between them — what space carving gives too: every
//! ray passing over an unseen column bounds its top, and on the line between two seen
//! neighbours that bound is their interpolation. A cloud's outline never grows (a gap needs
//! points on both sides). The default, 6 cells (18 mm, about the stereo matcher's
//! window at canopy range), was chosen on the simulator's destructive samples: wider gaps
//! bring the sample's region closer to the truth but bridge more of the rest of the change
//! cloud (`haulm bench --sim-samples 3 --params P` prints both errors for any `g`). The
//! cost: an occlusion shadow narrower than `g` cells beside a tall rigid object is
//! bridged (a wedge of volume; for the analytic box and dome scenes the sum of columns
//! stays within 2–3 %). Applies to the [`ColumnRule::Highest`] rule on the dense index
//! (every 544 × 1024 frame); 0 is the report's reading.
//!
//! *Decision* — shadows the camera leaves (`fill_shadows`, on). A fixed run length cannot
//! follow the camera: behind a leaf edge `Δz` above the surface below it, at range
//! `H − z_h` from a camera `H` up and `r` from its nadir, the left camera's ray reaches the
//! lower surface `Δz·r/(H − z_h)` further on, and the right camera, the baseline `B` away,
//! leaves another `Δz·B/(H − z_h)` without depth. Both grow as the camera comes down. So a
//! longer run is filled too when it is no longer than that shadow of the step between its
//! two ends, with `B` from the bag's right `camera_info` (0 without one: a time-of-flight
//! camera has no stereo shadow). The interpolation is the grazing ray, the top the
//! surface's unseen part is bounded by. From two viewpoints over the same standing canopy
//! (a sample pair whose robot moved: the neighbours stand in both frames) a shadow is seen
//! from the other camera `p` away with its outline moved by `Δz·p/(H − z_h)`; where that is
//! more than the flat rule's run the two views bridge different columns and their
//! difference would count the parallax as change, so the rule holds only within it (a
//! standing pair's levelling and registration put its cameras 0–4 mm apart at 1.4–1.7 m
//! and 6–22 mm at 1.1 m on the simulator's samples, which passes). Against a bare-soil
//! reference (a season pair) nothing in the other view casts a canopy shadow, and the rule
//! holds whatever the parallax. Each shadow's columns remember their occluder, the run's
//! higher end ([`ColumnGrid::occluder`]): the fill is a bound on what neither frame saw,
//! and [`super::subtract`] counts it only where the occluder itself changed.
//!
//! Measured with `haulm volume` on the simulator's destructive samples, against their
//! truth in view (standing pairs, median |error|, `fill_shadows = false` → true, one
//! build): camera at 1.1 m 19.7 → 8.3 %, 19.9 → 1.5 % and 22.0 → 0.3 % (three seeds),
//! 1.4 m 9.2 → 1.6 %, 8.7 → 2.0 % and 8.2 → 0.8 %, 1.7 m 4.4 → 1.1 % and 4.1 → 0.5 %, 2.0 m
//! with a robot part in view 2.2 → 0.7 % (its worst pair 2.2 → 5.2 %). Moving pairs' medians
//! improve at 1.1–1.7 m too (e.g. 16.0 → 11.7 %, 10.5 → 4.2 %); at 2.0 m they go
//! 5.1 → 7.0 %.
//!
//! Keys are `i64` per axis ([`super::keys`]): no extent overflows them.
//!
//! # One path
//!
//! A frame pair goes through [`key_cloud`] (the keys once, in parallel, stored as 32-bit
//! offsets from the first point's key — 12 bytes a point) and [`column_grid`] (each point
//! scattered into a dense column array by an atomic maximum, in parallel, then the gaps
//! filled); [`super::subtract::subtract_columns`] reads the two arrays directly, so the
//! grid clouds are never listed and "after" is never indexed twice. A test oracle
//! (`resample/oracle.rs`, tests only) writes the column rule and the gap filling plainly on
//! a `u32` index; the two agree bit for bit.
//!
//! [`grid_keys`] + [`resample_keys`] remain for what a dense array cannot or should not
//! hold, each truly reachable from [`PipelineParams`](super::PipelineParams):
//! [`ColumnRule::Every`] (the report's literal reading, a parameter), and clouds whose
//! columns inside the other cloud's limits span more than ~8 cells a point. A few stereo
//! outliers far out are enough (depth is accepted up to `cloud.max_depth_m` = 20 m): every
//! pair of the real Kinect frames in the BoniRob sample (outliers to 10.9 m, xy bounds
//! ±6 m, 1.4–1.7·10⁷ cells for 2·10⁵ points) takes this way, no simulated frame does.
//! Those get one point per column from a hash index and **no gap filling**. Absurd inputs
//! take the same way: keys more than 2³¹ cells (6,400 km) or heights more than 2³² cells
//! apart, or 2²⁸ points.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cloud::Cloud;
use super::keys::{KeyMap, cell, key_map, round_f64};

mod filled;
mod general;
#[cfg(test)]
mod oracle;
mod shadow;

use filled::{Filled, NO_OCCLUDER};
pub use shadow::Eye;
use shadow::{Bridge, Span};

pub use general::resample_keys;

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
    /// docs; 0 = off, the report's reading). Default 6.
    pub fill_gap_cells: u32,
    /// Also fill a longer run where the camera's rays could have left it unseen: the
    /// shadow of the step between its two ends (see the module docs; not in the report).
    /// Default true.
    pub fill_shadows: bool,
}

impl Default for ResampleParams {
    fn default() -> Self {
        ResampleParams {
            delta_m: 0.003,
            columns: ColumnRule::Highest,
            fill_gap_cells: 6,
            fill_shadows: true,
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
    resample_moved(cloud, None, limits, p)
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

/// Points per parallel task in the per-point passes: large enough that task overhead
/// vanishes, small enough to balance two cores.
const POINT_BLOCK: usize = 16 * 1024;

/// A cloud's [`grid_keys`], stored compactly: 32-bit offsets from the first point's key
/// (12 bytes a point instead of 24), with their bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyedCloud {
    /// The key the offsets are relative to.
    pub origin: [i64; 3],
    /// Per point: its key minus `origin`.
    pub offsets: Vec<[i32; 3]>,
    /// Bounds of the keys `[min_x, min_y, min_z, max_x, max_y, max_z]` (absolute), if any point.
    pub bounds: Option<[i64; 6]>,
}

impl KeyedCloud {
    /// The xy key bounds `[min_x, min_y, max_x, max_y]`: [`key_bounds`] of the full keys.
    pub fn xy_bounds(&self) -> Option<[i64; 4]> {
        self.bounds.map(|b| [b[0], b[1], b[3], b[4]])
    }
}

/// Eq. (7)–(9) for every point of `cloud` moved by `m`, in one parallel pass: the same keys
/// as [`grid_keys`]. `None` when the cloud spans more than 2³¹ cells along an axis (then
/// the 64-bit keys of [`grid_keys`] are the way).
pub fn key_cloud(cloud: &Cloud, m: Option<&nalgebra::Matrix4<f64>>, d: f64) -> Option<KeyedCloud> {
    let o = -0.5 * d;
    let key = |q: [f64; 3]| {
        let q = m.map_or(q, |m| super::cloud::apply(m, q));
        [cell(q[0], o, d), cell(q[1], o, d), cell(q[2], o, d)] // Eq. (7), (8), (9)
    };
    let origin = cloud.xyz.first().map_or([0; 3], |&q| key(q));
    // Fixed blocks written in place, each a plain loop that also takes the block's bounds
    // (min and max are exact in any order); an offset that does not fit in 32 bits flags
    // the cloud.
    let mut offsets = vec![[0i32; 3]; cloud.len()];
    let none = || (false, [i32::MAX; 3], [i32::MIN; 3]);
    let (overflow, lo, hi) = cloud
        .xyz
        .par_chunks(POINT_BLOCK)
        .zip(offsets.par_chunks_mut(POINT_BLOCK))
        .map(|(src, dst)| {
            let (mut bad, mut lo, mut hi) = none();
            for (q, o) in src.iter().zip(dst) {
                let k = key(*q);
                for a in 0..3 {
                    let r = k[a].wrapping_sub(origin[a]);
                    o[a] = r as i32;
                    bad |= i64::from(o[a]) != r || (k[a] < origin[a]) != (r < 0);
                    lo[a] = lo[a].min(o[a]);
                    hi[a] = hi[a].max(o[a]);
                }
            }
            (bad, lo, hi)
        })
        .reduce(none, |a, b| {
            (
                a.0 || b.0,
                std::array::from_fn(|i| a.1[i].min(b.1[i])),
                std::array::from_fn(|i| a.2[i].max(b.2[i])),
            )
        });
    if overflow {
        return None;
    }
    let bounds = (!cloud.is_empty()).then(|| {
        std::array::from_fn(|i| {
            let b = if i < 3 { lo[i] } else { hi[i - 3] };
            origin[i % 3] + i64::from(b)
        })
    });
    Some(KeyedCloud {
        origin,
        offsets,
        bounds,
    })
}

/// The extent of a dense column array: row-major over `[x0, y0] .. [x0 + nx, y0 + ny]`.
struct DenseGrid {
    x0: i64,
    y0: i64,
    nx: usize,
    ny: usize,
}

/// A cloud resampled under [`ColumnRule::Highest`] as a dense array of columns — what
/// [`resample_keys`] gives, before it is listed as a [`GridCloud`]: [`subtract`] reads it
/// directly (its column index is this array), so neither the grid cloud nor a second index
/// is built.
///
/// [`subtract`]: super::subtract::subtract_columns
pub struct ColumnGrid<'a> {
    /// Grid step δ, metres.
    pub delta_m: f64,
    cloud: &'a Cloud,
    g: DenseGrid,
    z0: i64,
    /// Per column: `(z key − z0) << 32 | !payload`, 0 = empty (see [`pack`]).
    cells: Vec<u64>,
    fill: Filled,
    occupied: usize,
}

impl ColumnGrid<'_> {
    /// Occupied columns (one point each), interpolated ones included.
    pub fn len(&self) -> usize {
        self.occupied + self.fill.rgb.len()
    }
    /// Whether no column is occupied.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Interpolated columns.
    pub fn filled(&self) -> usize {
        self.fill.rgb.len()
    }
    /// The top of column (x, y): its z key, colour and ExGR.
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> Option<(i64, [u8; 3], f32)> {
        let (i, j) = (x.wrapping_sub(self.g.x0), y.wrapping_sub(self.g.y0));
        if i < 0 || j < 0 || i as u64 >= self.g.nx as u64 || j as u64 >= self.g.ny as u64 {
            return None;
        }
        let v = self.cells[j as usize * self.g.nx + i as usize];
        (v != 0).then(|| {
            let (dz, payload) = unpack(v);
            let (c, e) = self.fill.colour(self.cloud, payload);
            (self.z0 + dz, c, e)
        })
    }
    /// Where column (x, y) was filled as a shadow ([`ResampleParams::fill_shadows`]): the
    /// x, y keys of its occluder, the higher end of the run it bridged. None for a measured
    /// column, a short gap's and an empty one.
    #[inline]
    pub fn occluder(&self, x: i64, y: i64) -> Option<[i64; 2]> {
        let (i, j) = (x.wrapping_sub(self.g.x0), y.wrapping_sub(self.g.y0));
        if i < 0 || j < 0 || i as u64 >= self.g.nx as u64 || j as u64 >= self.g.ny as u64 {
            return None;
        }
        let v = self.cells[j as usize * self.g.nx + i as usize];
        if v == 0 {
            return None;
        }
        self.fill.occluder(unpack(v).1).map(|s| self.slot_key(s))
    }
    /// The x, y keys of dense slot `s`.
    #[inline]
    fn slot_key(&self, s: u32) -> [i64; 2] {
        let (s, nx) = (s as usize, self.g.nx);
        [self.g.x0 + (s % nx) as i64, self.g.y0 + (s / nx) as i64]
    }
    /// The distinct occluders of this grid's shadow fills, x, y keys in ascending (y, x).
    pub(crate) fn occluders(&self) -> Vec<[i64; 2]> {
        let mut slots: Vec<u32> = self
            .fill
            .occluder
            .iter()
            .copied()
            .filter(|&s| s != NO_OCCLUDER)
            .collect();
        slots.sort_unstable();
        slots.dedup();
        slots.into_iter().map(|s| self.slot_key(s)).collect()
    }
    /// The occluder of the column with payload `payload` (see [`ColumnGrid::occluder`]).
    #[inline]
    pub(crate) fn occluder_of(&self, payload: u32) -> Option<[i64; 2]> {
        self.fill.occluder(payload).map(|s| self.slot_key(s))
    }
    /// The z key of column (x, y), if occupied.
    #[inline]
    pub fn z(&self, x: i64, y: i64) -> Option<i64> {
        let (i, j) = (x.wrapping_sub(self.g.x0), y.wrapping_sub(self.g.y0));
        if i < 0 || j < 0 || i as u64 >= self.g.nx as u64 || j as u64 >= self.g.ny as u64 {
            return None;
        }
        let v = self.cells[j as usize * self.g.nx + i as usize];
        (v != 0).then(|| self.z0 + unpack(v).0)
    }
    /// The occupied columns of whole grid rows in bands of about `POINT_BLOCK` cells, each
    /// band in row-major order: `(first row, number of rows)`.
    pub(crate) fn row_bands(&self) -> Vec<(usize, usize)> {
        let per = (POINT_BLOCK / self.g.nx.max(1)).max(1);
        (0..self.g.ny)
            .step_by(per)
            .map(|r| (r, per.min(self.g.ny - r)))
            .collect()
    }
    /// Visit the occupied columns of rows `rows.0 .. rows.0 + rows.1` in row-major order:
    /// `(x, y, z)` keys and the payload [`ColumnGrid::colour`] reads.
    #[inline]
    pub(crate) fn for_each_in(&self, rows: (usize, usize), mut f: impl FnMut([i64; 3], u32)) {
        let nx = self.g.nx;
        for row in rows.0..rows.0 + rows.1 {
            let y = self.g.y0 + row as i64;
            for (col, &v) in self.cells[row * nx..(row + 1) * nx].iter().enumerate() {
                if v == 0 {
                    continue;
                }
                let (dz, payload) = unpack(v);
                f([self.g.x0 + col as i64, y, self.z0 + dz], payload);
            }
        }
    }
    /// Colour and ExGR of a payload from [`ColumnGrid::for_each_in`].
    #[inline]
    pub(crate) fn colour(&self, payload: u32) -> ([u8; 3], f32) {
        self.fill.colour(self.cloud, payload)
    }
    /// The columns as a grid cloud, in row-major order (the same as [`resample_keys`]).
    pub fn to_grid_cloud(&self) -> GridCloud {
        let bands = self.row_bands();
        let counts: Vec<usize> = bands
            .par_iter()
            .map(|&(r, n)| {
                let nx = self.g.nx;
                self.cells[r * nx..(r + n) * nx]
                    .iter()
                    .filter(|&&v| v != 0)
                    .count()
            })
            .collect();
        let total: usize = counts.iter().sum();
        let mut out = GridCloud {
            delta_m: self.delta_m,
            keys: vec![[0; 3]; total],
            rgb: vec![[0; 3]; total],
            exgr: vec![0.0; total],
            filled: self.filled(),
        };
        let mut parts = Vec::with_capacity(counts.len());
        {
            let (mut k, mut c, mut e) = (&mut out.keys[..], &mut out.rgb[..], &mut out.exgr[..]);
            for &len in &counts {
                let (k1, k2) = k.split_at_mut(len);
                let (c1, c2) = c.split_at_mut(len);
                let (e1, e2) = e.split_at_mut(len);
                parts.push((k1, c1, e1));
                (k, c, e) = (k2, c2, e2);
            }
        }
        bands
            .par_iter()
            .zip(parts)
            .for_each(|(&rows, (keys, rgb, exgr))| {
                let mut o = 0;
                self.for_each_in(rows, |k, payload| {
                    let (c, e) = self.colour(payload);
                    (keys[o], rgb[o], exgr[o]) = (k, c, e);
                    o += 1;
                });
            });
        out
    }
}

/// [`resample_keys`] under [`ColumnRule::Highest`] from [`key_cloud`]'s keys, as columns.
///
/// The points are scattered into their columns, a band of grid rows per thread, each column
/// keeping the maximum of `(z key, !point index)` packed in a `u64`: the highest point wins
/// and, on a tie, the first in pixel order — the sequential rule's result, since a maximum
/// does not depend on the order it is taken in. Gap filling as in [`resample_keys`].
///
/// `None` when [`resample_keys`] would not use its dense index (or z does not pack into 32
/// bits): call it instead. The array spans the cloud's bounds within `limits`, a superset
/// of the kept points' bounds that [`resample_keys`] sizes its index on; neither the
/// row-major order nor the gap filling depends on the extent, and a superset passing the
/// dense test means the exact bounds do.
pub fn column_grid<'a>(
    cloud: &'a Cloud,
    keyed: &KeyedCloud,
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
    eye: Option<Eye>,
) -> Option<ColumnGrid<'a>> {
    let n = cloud.len();
    if p.columns != ColumnRule::Highest || n >= 1 << 28 || keyed.offsets.len() != n {
        return None;
    }
    let empty = || ColumnGrid {
        delta_m: p.delta_m,
        cloud,
        g: DenseGrid {
            x0: 0,
            y0: 0,
            nx: 0,
            ny: 0,
        },
        z0: 0,
        cells: Vec::new(),
        fill: Filled::new(n),
        occupied: 0,
    };
    let Some(kb) = keyed.bounds else {
        return Some(empty());
    };
    let mut b = [kb[0], kb[1], kb[3], kb[4]];
    if let Some(l) = limits {
        b = [
            b[0].max(l[0]),
            b[1].max(l[1]),
            b[2].min(l[2]),
            b[3].min(l[3]),
        ];
    }
    if b[0] > b[2] || b[1] > b[3] {
        return Some(empty()); // no point inside the limits
    }
    // [`ColumnIndex::new`]'s dense test.
    let fits = |b: [i64; 4]| {
        let nx = (b[2] as i128 - b[0] as i128 + 1) as u128;
        let ny = (b[3] as i128 - b[1] as i128 + 1) as u128;
        nx.saturating_mul(ny) <= (8 * n as u128).max(1 << 20)
    };
    if !fits(b) {
        // The points inside the limits may span much less than the cloud's bounds within
        // them (two frames' far outliers on different sides): those are the bounds that
        // decide.
        match limits.and_then(|l| kept_bounds(keyed, l)) {
            Some(k) if fits(k) => b = k,
            _ => return None,
        }
    }
    let nx = (b[2] as i128 - b[0] as i128 + 1) as u128;
    let ny = (b[3] as i128 - b[1] as i128 + 1) as u128;
    let z_span = (kb[5] as i128 - kb[2] as i128) as u128;
    if z_span >= u128::from(u32::MAX) {
        return None;
    }
    let g = DenseGrid {
        x0: b[0],
        y0: b[1],
        nx: nx as usize,
        ny: ny as usize,
    };
    let z0 = kb[2];
    let o = keyed.origin;
    // The grid and the limits relative to the keys' origin, and z relative to z0.
    let (rx0, ry0, rx1) = (b[0] - o[0], b[1] - o[1], b[2] - o[0]);
    let rz0 = z0 - o[2];
    // Each band of grid rows takes the maximum of its own columns over every point, with
    // plain stores: no atomic read-modify-write per point, and a maximum does not depend
    // on the order the points are met in.
    let mut cells = vec![0u64; g.nx * g.ny];
    let bands = rayon::current_num_threads().min(g.ny).max(1);
    let band_rows = g.ny.div_ceil(bands);
    cells
        .par_chunks_mut(band_rows * g.nx)
        .enumerate()
        .for_each(|(b, band)| {
            let y0 = ry0 + (b * band_rows) as i64;
            let y1 = y0 + (band.len() / g.nx) as i64; // exclusive
            for (i, k) in keyed.offsets.iter().enumerate() {
                let (x, y) = (i64::from(k[0]), i64::from(k[1]));
                if x >= rx0 && y >= y0 && x <= rx1 && y < y1 {
                    let s = (y - y0) as usize * g.nx + (x - rx0) as usize;
                    let v = pack(i64::from(k[2]) - rz0, i as u32);
                    if v > band[s] {
                        band[s] = v;
                    }
                }
            }
        });
    let occupied = cells
        .par_iter()
        .with_min_len(4 * POINT_BLOCK)
        .filter(|&&v| v != 0)
        .count();
    let mut fill = Filled::new(n);
    let bridge = Bridge::new(p, eye);
    if bridge.any() {
        fill_gaps_packed(cloud, &g, z0, &mut cells, &mut fill, &bridge);
    }
    Some(ColumnGrid {
        delta_m: p.delta_m,
        cloud,
        g,
        z0,
        cells,
        fill,
        occupied,
    })
}

/// The xy key bounds of the points of `keyed` inside `limits` (inclusive), if any.
fn kept_bounds(keyed: &KeyedCloud, limits: [i64; 4]) -> Option<[i64; 4]> {
    let o = keyed.origin;
    keyed
        .offsets
        .par_iter()
        .with_min_len(POINT_BLOCK)
        .filter_map(|k| {
            let (x, y) = (o[0] + i64::from(k[0]), o[1] + i64::from(k[1]));
            (x >= limits[0] && y >= limits[1] && x <= limits[2] && y <= limits[3])
                .then_some([x, y, x, y])
        })
        .reduce_with(|a, b| {
            [
                a[0].min(b[0]),
                a[1].min(b[1]),
                a[2].max(b[2]),
                a[3].max(b[3]),
            ]
        })
}

/// [`resample`] of `cloud` moved by `m` first (the aligned cloud is never materialised):
/// [`key_cloud`] + [`column_grid`] where they apply, else [`grid_keys`] +
/// [`resample_keys`] — the same grid cloud either way, bit for bit.
pub fn resample_moved(
    cloud: &Cloud,
    m: Option<&nalgebra::Matrix4<f64>>,
    limits: Option<[i64; 4]>,
    p: &ResampleParams,
) -> GridCloud {
    if let Some(k) = key_cloud(cloud, m, p.delta_m)
        && let Some(c) = column_grid(cloud, &k, limits, p, None)
    {
        return c.to_grid_cloud();
    }
    let keys = grid_keys(cloud, m, p.delta_m);
    resample_keys(cloud, &keys, limits, p)
}

/// A column's top point: `(z key − z₀) << 32 | !payload`, so the `u64` maximum is the
/// highest point and, among equal heights, the smallest payload (the first in pixel order).
/// No point has payload `u32::MAX`, so 0 means empty.
#[inline]
fn pack(dz: i64, payload: u32) -> u64 {
    ((dz as u64) << 32) | u64::from(!payload)
}

#[inline]
fn unpack(v: u64) -> (i64, u32) {
    ((v >> 32) as i64, !(v as u32))
}

/// Fill runs of ≤ `g` empty columns between occupied ones, along rows then along columns,
/// on packed columns (each gap's two ends decoded once). Both passes walk the array in
/// memory order (the column pass keeps one "last occupied row" per column).
fn fill_gaps_packed(
    cloud: &Cloud,
    grid: &DenseGrid,
    z0: i64,
    cells: &mut [u64],
    fill: &mut Filled,
    bridge: &Bridge,
) {
    let nx = grid.nx;
    let key = |v: u64, col: usize, row: usize| {
        [grid.x0 + col as i64, grid.y0 + row as i64, z0 + unpack(v).0]
    };
    // Fill the `len − 1` cells between packed ends `a` and `b` (`len` steps apart), writing
    // cell `q` (1 ≤ q < len) through `put` (generic, so inlined at both call sites). A
    // shadow's cells name its occluder: the higher end, or that end's own occluder when the
    // row pass filled it as a shadow too (the column pass then extends the same shadow);
    // a short gap between a shadow's cells and another column is part of that shadow.
    #[allow(clippy::too_many_arguments)]
    fn gap(
        cloud: &Cloud,
        grid: &DenseGrid,
        z0: i64,
        fill: &mut Filled,
        (a, b): (u64, u64),
        len: usize,
        span: Span,
        mut put: impl FnMut(usize, u64),
    ) {
        let ((za, pa), (zb, pb)) = (unpack(a), unpack(b));
        let (ca, ea) = fill.colour(cloud, pa);
        let (cb, eb) = fill.colour(cloud, pb);
        let (hi, lo) = if za >= zb { (pa, pb) } else { (pb, pa) };
        let slot =
            |k: [i64; 2]| ((k[1] - grid.y0) as usize * grid.nx + (k[0] - grid.x0) as usize) as u32;
        let occluder = match span {
            Span::Shadow(at) => fill.occluder(hi).unwrap_or(slot(at)),
            // A short gap beside a shadow's cells continues that shadow.
            _ => fill
                .occluder(hi)
                .or_else(|| fill.occluder(lo))
                .unwrap_or(NO_OCCLUDER),
        };
        for q in 1..len {
            let t = q as f64 / len as f64;
            // Rounded in absolute keys, as the oracle does: the same float for the same column.
            let z = round_f64((za + z0) as f64 + t * (zb - za) as f64) as i64 - z0;
            let colour = if t < 0.5 { ca } else { cb };
            let id = fill.push(colour, ea + t as f32 * (eb - ea), occluder);
            put(q, pack(z, id));
        }
    }
    // Along rows (x).
    for (r, row) in cells.chunks_exact_mut(nx).enumerate() {
        let mut last: Option<usize> = None;
        for col in 0..nx {
            if row[col] == 0 {
                continue;
            }
            if let Some(lc) = last
                && col - lc > 1
            {
                let span = bridge.span(col - lc - 1, key(row[lc], lc, r), key(row[col], col, r));
                if span != Span::Open {
                    let ends = (row[lc], row[col]);
                    gap(cloud, grid, z0, fill, ends, col - lc, span, |q, v| {
                        row[lc + q] = v
                    });
                }
            }
            last = Some(col);
        }
    }
    // Along columns (y), on the row-filled grid.
    let mut last_row = vec![usize::MAX; nx];
    for row in 0..grid.ny {
        for col in 0..nx {
            let s = row * nx + col;
            if cells[s] == 0 {
                continue;
            }
            let lr = last_row[col];
            if lr != usize::MAX && row - lr > 1 {
                let (ka, kb) = (key(cells[lr * nx + col], col, lr), key(cells[s], col, row));
                let span = bridge.span(row - lr - 1, ka, kb);
                if span != Span::Open {
                    let ends = (cells[lr * nx + col], cells[s]);
                    gap(cloud, grid, z0, fill, ends, row - lr, span, |q, v| {
                        cells[(lr + q) * nx + col] = v
                    });
                }
            }
            last_row[col] = row;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests;
