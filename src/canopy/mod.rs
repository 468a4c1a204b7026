//! Measuring standing canopy, what the calibration and the season both need: a frame's
//! plot canopy against a bare-soil reference ([`estimate`], through the pipeline in
//! [`engine`], georeferenced by [`register`], its Δz kept as a [`change_map`]), and the
//! canopy a destructive sample's plants held, measured from the sample's own before/after
//! pair — no bare-soil reference needed — with the plants count a cut implies (this file).
//!
//! This sits between the pipeline (change clouds, pure) and the calibration (which relates
//! the measured canopy to dry weights); it does no I/O and knows nothing of seasons.
//!
//! # Why a pair is its own reference
//!
//! Dedicated sampling plots are never scanned in the bare-soil drive. But a cut exposes the
//! soil where the plants stood: every column the segmentation keeps (green before, soil
//! colour after, report §3.3) shows the *full* canopy height above the soil, Δz = z_before −
//! z_soil, because the after scan sees the soil itself there. Uncovered neighbours' leaves are
//! green in both scans and are not kept, so they do not pose as soil.
//!
//! # Method
//!
//! The plants' share of the standing canopy is the canopy over the area they owned, A (their
//! count over the planting density): the mean canopy height there times the part of A the
//! canopy covers,
//!
//! ```text
//! share = ρ · c · A,   ρ = Σ δ²·Δz / A_exposed
//! ```
//!
//! - `ρ`: the canopy's volume per area over the soil the cut exposed: Σ δ²·Δz of the
//!   segmented columns inside the cell over the area they cover — their mean height `h̄`
//!   times the share of the δ grid the scan fills, the same density a plot's measurement
//!   sums ([`estimate`], step 4);
//! - `c`: the canopy cover of the cell *before* the cut — the share of the observed 1 cm
//!   cells of the before scan whose top point is green (ExGR ≥ 0, Eq. 6), which is what the
//!   season's measurement against a bare-soil reference counts as plant columns;
//! - `A`: the owned area; the cell is the removed footprint scaled about its centroid to A
//!   (as [`crate::calibration::stand::cell`] does in the field frame).
//!
//! Early in the season, plants stand apart: `c·A` is the plants' own footprint and the share
//! their volume. Once the canopy closes, `c → 1` and the share is the canopy's density
//! over the owned area — what a plot's measurement against its reference sums, so the ratio
//! fitted on these shares applies to plots as it does to shares measured against a reference.
//!
//! What it cannot see: the exposed soil is the cut plants' core, where the canopy is at its
//! tallest, so `ρ` runs a little above the cell's mean (on the demo season's six samples,
//! which also have a reference, the pair share was 0.95–1.25 × the reference share, median
//! 1.1); where the sampling plot has a reference, calibrate uses that.
//!
//! # Failure modes
//!
//! No segmented column in the cell, or no observed before point in it: `Err` with the reason
//! in words (the caller stores it with the sample).

pub mod change_map;
pub mod engine;
pub mod estimate;
pub mod register;

use serde::{Deserialize, Serialize};

use crate::geo::polygon;
use crate::pipeline::{ChangeCloud, Cloud, Segmentation};

/// Side of a [`TopView`] cell, metres: larger than the 3 mm resampling grid so that every
/// cell of the canopy holds several points at 1.2–1.7 m (one pixel ≈ 2–3 mm), small against a
/// plant (tens of cm).
pub const TOP_CELL_M: f64 = 0.01;

/// Cell of the exposed-area count, metres: the δ = 3 mm grid leaves about one column in
/// twenty empty in a canopy at 1.2–1.7 m, so counting 5 mm cells with a column measures the
/// area (not the fill), with a boundary overcount of half a cell along the perimeter (~2 %
/// for a plant's footprint).
pub const EXPOSED_CELL_M: f64 = 0.005;

/// The plant spacing of a field (report §2: 0.33 m in the row, 0.75 m between rows).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantSpacing {
    /// Distance between plants along a row, metres. Default 0.33 (report §2).
    pub in_row_m: f64,
    /// Distance between rows (ridges), metres. Default 0.75 (report §2).
    pub between_rows_m: f64,
}

impl Default for PlantSpacing {
    fn default() -> Self {
        PlantSpacing {
            in_row_m: 0.33,
            between_rows_m: 0.75,
        }
    }
}

impl PlantSpacing {
    /// Plants per m².
    pub fn plants_per_m2(&self) -> f64 {
        1.0 / (self.in_row_m * self.between_rows_m)
    }
    /// Rejects a spacing that is not a positive length.
    ///
    /// # Errors
    /// [`crate::Error::Calibration`] naming the bad field.
    pub fn validate(&self) -> crate::Result<()> {
        for (name, v) in [
            ("in_row_m", self.in_row_m),
            ("between_rows_m", self.between_rows_m),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 10.0) {
                return Err(crate::Error::Calibration(format!(
                    "plant spacing {name} = {v} m: it must be a length between 0 and 10 m"
                )));
            }
        }
        Ok(())
    }
}

/// The before scan seen from above in the after scan's ground frame: per occupied
/// [`TOP_CELL_M`] cell, whether its highest point is green.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopView {
    /// Occupied cells `(i, j)` (cell = floor(x / TOP_CELL_M), …) with the height and ExGR of
    /// their highest point, sorted by cell.
    cells: Vec<((i64, i64), f64, f32)>,
}

impl TopView {
    /// The top view of `cloud` (ground frame) moved by `m` (after_from_before).
    pub fn new(cloud: &Cloud, m: &nalgebra::Isometry3<f64>) -> Self {
        let h = m.to_homogeneous();
        let mut map: std::collections::HashMap<(i64, i64), (f64, f32)> = Default::default();
        for (p, &e) in cloud.xyz.iter().zip(&cloud.exgr) {
            let q = crate::pipeline::cloud::apply(&h, *p);
            if !(q[0].is_finite() && q[1].is_finite() && q[2].is_finite()) {
                continue;
            }
            let k = (
                (q[0] / TOP_CELL_M).floor() as i64,
                (q[1] / TOP_CELL_M).floor() as i64,
            );
            let slot = map.entry(k).or_insert((f64::NEG_INFINITY, 0.0));
            if q[2] > slot.0 {
                *slot = (q[2], e);
            }
        }
        let mut cells: Vec<_> = map.into_iter().map(|(k, (z, e))| (k, z, e)).collect();
        cells.sort_unstable_by_key(|c| c.0);
        TopView { cells }
    }

    /// (observed cells, green-topped cells, Σ top height of the green ones) whose centre lies
    /// in `ring` (closed, ground frame).
    pub fn cover_counts(&self, ring: &[[f64; 2]]) -> (usize, usize, f64) {
        let (mut seen, mut green, mut zsum) = (0, 0, 0.0);
        let b = polygon::bounds(ring);
        for &((i, j), z, e) in &self.cells {
            let c = [(i as f64 + 0.5) * TOP_CELL_M, (j as f64 + 0.5) * TOP_CELL_M];
            if c[0] < b[0] || c[1] < b[1] || c[0] > b[2] || c[1] > b[3] {
                continue;
            }
            if polygon::contains(ring, c) {
                seen += 1;
                if e >= 0.0 {
                    green += 1;
                    zsum += z;
                }
            }
        }
        (seen, green, zsum)
    }

    /// The occupied cells (cell, top height, its ExGR), sorted by cell: what a cache stores.
    pub fn cells(&self) -> &[((i64, i64), f64, f32)] {
        &self.cells
    }

    /// The top view of [`Self::cells`] as stored (sorted by cell).
    pub fn from_cells(cells: Vec<((i64, i64), f64, f32)>) -> Self {
        TopView { cells }
    }

    /// Number of occupied cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether no cell is occupied.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// A share measured from a sample's pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairShare {
    /// The share `h̄ · c · A`, L.
    pub share_l: f64,
    /// `h̄`, mean canopy height over the exposed soil, m.
    pub mean_height_m: f64,
    /// `Σ δ²·Δz / A_exposed` over the exposed soil, m: `h̄` times the share of the 3 mm grid
    /// the before scan fills there, as a plot's volume counts it.
    pub density_m: f64,
    /// The exposed area, m² ([`EXPOSED_CELL_M`] cells holding a segmented column).
    pub exposed_m2: f64,
    /// `c`, canopy cover of the cell before the cut.
    pub cover: f64,
    /// `A`, the owned area, m².
    pub owned_m2: f64,
    /// Segmented columns inside the cell.
    pub columns: usize,
}

/// The share of the plants that owned `owned_m2` round `footprint` (closed ring, the change
/// cloud's ground frame) — see the module docs.
///
/// # Errors
/// The reason in words when nothing was cut inside the cell or the before scan does not see it.
pub fn pair_share(
    change: &ChangeCloud,
    seg: &Segmentation,
    top: &TopView,
    footprint: &[[f64; 2]],
    owned_m2: f64,
) -> Result<PairShare, String> {
    if footprint.len() < 4 || polygon::area(footprint) <= 0.0 {
        return Err("the cut left no footprint (no segmented change of 5 cm or more)".into());
    }
    let cell = polygon::scale_to_area(footprint, owned_m2);
    let b = polygon::bounds(&cell);
    let (mut n, mut sum) = (0usize, 0.0f64);
    let mut exposed: std::collections::HashSet<(i64, i64)> = Default::default();
    for &i in &seg.selected {
        let [x, y] = change.xy[i];
        if x < b[0] || y < b[1] || x > b[2] || y > b[3] || !polygon::contains(&cell, [x, y]) {
            continue;
        }
        if change.dz[i].is_finite() {
            n += 1;
            sum += change.dz[i];
            exposed.insert((
                (x / EXPOSED_CELL_M).floor() as i64,
                (y / EXPOSED_CELL_M).floor() as i64,
            ));
        }
    }
    if n == 0 {
        return Err("no segmented column inside the cut plants' cell".into());
    }
    let (seen, green, _) = top.cover_counts(&cell);
    if seen == 0 {
        return Err("the before scan does not see the cut plants' cell".into());
    }
    let mean_height_m = sum / n as f64;
    let cover = green as f64 / seen as f64;
    let d2 = change.delta_m * change.delta_m;
    let exposed_m2 = exposed.len() as f64 * EXPOSED_CELL_M * EXPOSED_CELL_M;
    let density_m = (d2 * sum / exposed_m2).max(0.0);
    Ok(PairShare {
        share_l: 1e3 * density_m * cover * owned_m2,
        mean_height_m,
        density_m,
        exposed_m2,
        cover,
        owned_m2,
        columns: n,
    })
}

/// A single plant's exposed strip along the row, in in-row spacings: the middle of what the
/// simulated seasons show (0.45–1.2 spacings: half a cell where neighbours overlap it,
/// more than a cell where its leaves lay over theirs at the peak of the season).
pub const SINGLE_STRIP_SPACINGS: f64 = 0.75;

/// How many adjacent plants of a row a cut of `footprint` (closed ring, the sample's ground
/// frame, y forward) took, from its extent along the row.
///
/// The robot drives along the rows, so the ground frame's y axis is the row. A cut of n
/// adjacent plants exposes the inner plants' whole cells plus the ends, so its strip along the
/// row is `L ≈ (n − 1)·s + w₁`, with `w₁` a single plant's strip; across the row the strip
/// spans the ridge whatever n is. So `n = 1 + round(L / s − w₁ / s)` with `w₁` =
/// [`SINGLE_STRIP_SPACINGS`] spacings, at least 1. On the simulated seasons one plant left
/// 0.45–1.2 spacings and two left 1.41–1.71, each side of the 1.25 this puts between them;
/// a sheet's `plants` column is better where the technicians can give it.
pub fn infer_plants(footprint: &[[f64; 2]], spacing: &PlantSpacing) -> u32 {
    let (lo, hi) = footprint
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    let l = hi - lo;
    if !(l.is_finite() && l > 0.0) {
        return 1;
    }
    (1.0 + (l / spacing.in_row_m - SINGLE_STRIP_SPACINGS).round()).clamp(1.0, 1e6) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<[f64; 2]> {
        vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    }

    #[test]
    fn plants_from_the_strip_along_the_row() {
        let s = PlantSpacing::default();
        // One plant in a closed canopy: a strip across the ridge, 0.17 m along the row.
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.17), &s), 1);
        // A plant standing alone, 0.30 m wide.
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.30, 0.30), &s), 1);
        // At the peak of the season one plant's leaves lie over its neighbours': 0.40 m.
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.40), &s), 1);
        // Two adjacent plants: 0.47–0.66 m along the row.
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.47), &s), 2);
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.66), &s), 2);
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.80), &s), 3);
        // A wider spacing makes the same strip fewer plants.
        let wide = PlantSpacing { in_row_m: 0.5, ..s };
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.70, 0.47), &wide), 1);
        // Degenerate rings fall back to one plant.
        assert_eq!(infer_plants(&rect(0.0, 0.0, 0.0, 0.0), &s), 1);
        assert_eq!(infer_plants(&[], &s), 1);
    }

    /// A 0.2 m × 0.2 m cut 0.3 m tall; the cell of 0.16 m² around it is green-topped on
    /// `green` of its width (x), soil beyond.
    fn scene(green_to_x: f64) -> (ChangeCloud, Segmentation, TopView) {
        let d = 0.003;
        let mut c = ChangeCloud {
            delta_m: d,
            ..Default::default()
        };
        for i in 0..67 {
            for j in 0..67 {
                let (x, y) = (-0.1 + i as f64 * d, -0.1 + j as f64 * d);
                c.xy.push([x, y]);
                c.dz.push(0.3);
                c.dexgr.push(0.5);
                c.cell.push([i, j, 100]);
            }
        }
        let seg = Segmentation {
            selected: (0..c.len()).collect(),
            cluster_of: vec![0; c.len()],
            thresholded: c.len(),
            clusters: 1,
            large_clusters: 1,
            small_added: 0,
            hull: Vec::new(),
        };
        let mut cloud = Cloud::default();
        for i in -30..30 {
            for j in -30..30 {
                let (x, y) = ((i as f64 + 0.5) * 0.01, (j as f64 + 0.5) * 0.01);
                cloud.xyz.push([x, y, 0.3]);
                cloud.rgb.push([0, 0, 0]);
                cloud.exgr.push(if x < green_to_x { 0.4 } else { -0.2 });
            }
        }
        let top = TopView::new(&cloud, &nalgebra::Isometry3::identity());
        (c, seg, top)
    }

    #[test]
    fn a_closed_canopy_share_is_its_height_times_the_owned_area() {
        let (c, seg, top) = scene(1.0);
        let fp = rect(-0.1, -0.1, 0.1, 0.1);
        let s = pair_share(&c, &seg, &top, &fp, 0.16).unwrap();
        assert!((s.mean_height_m - 0.3).abs() < 1e-12);
        assert_eq!(s.cover, 1.0);
        // 0.3 m × 0.16 m² = 48 L (the 67 × 3 mm columns span 0.201 m of 5 mm cells).
        assert!((s.exposed_m2 - 0.04).abs() < 1e-12, "{s:?}");
        assert!((s.share_l - 48.0).abs() < 0.5, "{s:?}");
        // Every other column missing (a sparse scan): the density, and so the share, halves,
        // as a plot's Σ δ²·Δz would (a little less: a few 5 mm cells lose every column and
        // drop out of the exposed area).
        let half: Vec<usize> = seg
            .selected
            .iter()
            .copied()
            .filter(|i| i % 2 == 0)
            .collect();
        let sparse = Segmentation {
            selected: half,
            ..seg.clone()
        };
        let h = pair_share(&c, &sparse, &top, &fp, 0.16).unwrap();
        let ratio = h.share_l / s.share_l;
        assert!((0.5..0.56).contains(&ratio), "{ratio} {h:?}");
        assert!((h.mean_height_m - 0.3).abs() < 1e-12);
    }

    #[test]
    fn an_open_canopy_share_counts_only_its_cover() {
        // Green on x < 0: half of the 0.4 m × 0.4 m cell (centred on 0).
        let (c, seg, top) = scene(0.0);
        let fp = rect(-0.1, -0.1, 0.1, 0.1);
        let s = pair_share(&c, &seg, &top, &fp, 0.16).unwrap();
        assert!((s.cover - 0.5).abs() < 0.03, "{s:?}");
        assert!((s.share_l - 24.0).abs() < 1.5, "{s:?}");
        // Nothing cut: the reason, not a zero.
        let none = Segmentation {
            selected: Vec::new(),
            ..seg.clone()
        };
        let e = pair_share(&c, &none, &top, &fp, 0.16).unwrap_err();
        assert!(e.contains("no segmented column"), "{e}");
        let e = pair_share(&c, &seg, &top, &fp[..2], 0.16).unwrap_err();
        assert!(e.contains("no footprint"), "{e}");
    }
}
