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
//! The plants' share of the standing canopy is the canopy over the area they owned, A (a
//! cell of the planting grid round the cut, [`plant_cell`]): the canopy's density over the
//! soil the cut exposed, brought to the cell's mean height, times the part of A the canopy
//! covers,
//!
//! ```text
//! share = (h̄ − d) · c · A,   h̄ = mean Δz over the exposed soil
//! ```
//!
//! - `h̄`: the segmented columns' mean Δz inside the cell, the full canopy height there. It
//!   is a mean per column, as a plot's density is ([`estimate`], step 4): the share of the
//!   3 mm grid a scan fills depends on where in the view the canopy lies (a cut plant under
//!   the camera fills more of it than a plot seen obliquely), so neither carries the fill;
//! - `d`: how far the before scan's canopy top over the whole cell lies below its top
//!   over the exposed soil. The exposed soil is the cut plants' core, where the canopy is at
//!   its tallest; the cell also holds the lower canopy round it (between plants, over the
//!   furrow). Both tops come from the same before scan, so no soil height is needed for it;
//!   what it assumes is that the soil under the cell is as high as under the core (on ridges
//!   the furrow's soil is lower, so `d` takes a little of the furrow's depth as canopy);
//! - `c`: the canopy cover of the cell *before* the cut — the share of the observed 1 cm
//!   cells of the before scan whose top stands more than [`COVER_HEIGHT_M`] above the soil
//!   the cut exposed (its level: the core's mean top less `h̄`), the height rule the
//!   season's plot cover uses against a bare-soil reference. Not the top's colour: a
//!   senescent or browned canopy is as tall as a green one and reads as soil to ExGR (on
//!   ridged-rtk seed 21 the three September samples' canopy was 4 % green and 93 % taller
//!   than 2 cm, and their shares came out 4–13 L for 48–131 L cut);
//! - `A`: the owned area, `plants` in-row spacings by one row spacing; the same cell is
//!   mapped to the field for the reference share and the season's sampled-area mask
//!   ([`crate::calibration::stand::cell_in_field`]).
//!
//! Early in the season, plants stand apart: `c·A` is the plants' own footprint and the share
//! their volume. Once the canopy closes, `c → 1` and the share is the canopy's density over
//! the owned area — what a plot's measurement against its reference sums, so the ratio
//! fitted on these shares applies to plots as it does to shares measured against a reference.
//! Where the sampling plot has a reference, calibrate uses that.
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

pub use crate::geo::PlantSpacing;

/// A before scan's top counts as canopy when it stands more than this above the exposed
/// soil's level, metres: the season's plot cover height
/// ([`estimate::EstimateParams::cover_height_m`]'s default), depth noise and the columns'
/// quantisation together.
pub const COVER_HEIGHT_M: f64 = 0.02;

/// The before scan seen from above in the after scan's ground frame: per occupied
/// [`TOP_CELL_M`] cell, the height and ExGR of its highest point.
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

    /// (observed cells, cells topped above `canopy_above_m`, Σ top height of those) whose
    /// centre lies in `ring` (closed, ground frame).
    pub fn cover_counts(&self, ring: &[[f64; 2]], canopy_above_m: f64) -> (usize, usize, f64) {
        let (mut seen, mut canopy, mut zsum) = (0, 0, 0.0);
        let b = polygon::bounds(ring);
        for &((i, j), z, _) in &self.cells {
            let c = [(i as f64 + 0.5) * TOP_CELL_M, (j as f64 + 0.5) * TOP_CELL_M];
            if c[0] < b[0] || c[1] < b[1] || c[0] > b[2] || c[1] > b[3] {
                continue;
            }
            if polygon::contains(ring, c) {
                seen += 1;
                if z > canopy_above_m {
                    canopy += 1;
                    zsum += z;
                }
            }
        }
        (seen, canopy, zsum)
    }

    /// Mean top height of the observed cells among `cells`, or `None` when none is observed.
    pub fn mean_z(&self, cells: &[(i64, i64)]) -> Option<f64> {
        let (mut n, mut zsum) = (0usize, 0.0);
        for c in cells {
            if let Ok(k) = self.cells.binary_search_by(|probe| probe.0.cmp(c)) {
                n += 1;
                zsum += self.cells[k].1;
            }
        }
        (n > 0).then(|| zsum / n as f64)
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
    /// `f`, the share of the 3 mm grid the before scan fills over the exposed soil.
    pub fill: f64,
    /// How far the before scan's canopy top over the whole cell lies below its top over the
    /// exposed soil, m (negative when the cell's canopy stands taller).
    pub top_drop_m: f64,
    /// The cell's canopy density, m: its mean canopy height `h̄ − drop`, as a plot's volume
    /// counts it (per linked column, so the grid's fill does not enter).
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

/// The share of the plants that owned `cell` (closed ring, the change cloud's ground frame,
/// from [`plant_cell`]) — see the module docs.
///
/// # Errors
/// The reason in words when nothing was cut inside the cell or the before scan does not see it.
pub fn pair_share(
    change: &ChangeCloud,
    seg: &Segmentation,
    top: &TopView,
    cell: &[[f64; 2]],
) -> Result<PairShare, String> {
    let owned_m2 = polygon::area(cell);
    if cell.len() < 4 || owned_m2 <= 0.0 {
        return Err("the cut left no footprint (no segmented change of 5 cm or more)".into());
    }
    let b = polygon::bounds(cell);
    let (mut n, mut sum) = (0usize, 0.0f64);
    let mut exposed: std::collections::HashSet<(i64, i64)> = Default::default();
    // The top view's cells over the exposed soil, for the canopy top there.
    let mut core: Vec<(i64, i64)> = Vec::new();
    for &i in &seg.selected {
        let [x, y] = change.xy[i];
        if x < b[0] || y < b[1] || x > b[2] || y > b[3] || !polygon::contains(cell, [x, y]) {
            continue;
        }
        core.push((
            (x / TOP_CELL_M).floor() as i64,
            (y / TOP_CELL_M).floor() as i64,
        ));
        if change.dz[i].is_finite() {
            n += 1;
            sum += change.dz[i];
            exposed.insert((
                (x / EXPOSED_CELL_M).floor() as i64,
                (y / EXPOSED_CELL_M).floor() as i64,
            ));
        }
    }
    core.sort_unstable();
    core.dedup();
    if n == 0 {
        return Err("no segmented column inside the cut plants' cell".into());
    }
    let mean_height_m = sum / n as f64;
    // The exposed soil's level: the core's top less the canopy height the cut showed there
    // (the levelled plane, z = 0, where the top view does not see the core).
    let core_top = top.mean_z(&core);
    let soil_m = core_top.map_or(0.0, |zc| zc - mean_height_m);
    let (seen, canopy, zsum) = top.cover_counts(cell, soil_m + COVER_HEIGHT_M);
    if seen == 0 {
        return Err("the before scan does not see the cut plants' cell".into());
    }
    let cover = canopy as f64 / seen as f64;
    // How far the canopy top over the cell lies below its top over the exposed core, both
    // from the before scan's top view (the same frame).
    let top_drop_m = match core_top {
        Some(zc) if canopy > 0 => zc - zsum / canopy as f64,
        _ => 0.0,
    };
    let d2 = change.delta_m * change.delta_m;
    let exposed_m2 = exposed.len() as f64 * EXPOSED_CELL_M * EXPOSED_CELL_M;
    // Reported, not used: a plot's density does not carry the grid's fill either (it
    // depends on where in the view the canopy lies, see `estimate`'s step 4).
    let fill = d2 * n as f64 / exposed_m2;
    let density_m = (mean_height_m - top_drop_m).max(0.0);
    Ok(PairShare {
        share_l: 1e3 * density_m * cover * owned_m2,
        mean_height_m,
        fill,
        top_drop_m,
        density_m,
        exposed_m2,
        cover,
        owned_m2,
        columns: n,
    })
}

/// The planting-grid cell of `plants` adjacent plants of a row whose cut left `footprint`
/// (closed ring, the sample's ground frame, y along the row): `plants` in-row spacings along
/// the row by one row spacing across it, centred on the footprint's centroid. `None` for a
/// degenerate footprint.
///
/// Why a rectangle of the planting grid and not the footprint scaled to the owned area: a
/// plot's canopy is periodic on that grid, so any whole cell of it holds a plant's part of
/// the plot's volume, wherever it is centred. A cut's footprint is narrower across the row
/// than the row spacing (the furrow between ridges stays covered by neighbours or bare), so
/// the footprint scaled to the same area spans less of the furrow and more of the plants'
/// tall cores. (On the simulated seasons the difference was small: reference shares over
/// the two cells agreed within 2 % on blight-kinds seed 11.)
pub fn plant_cell(
    footprint: &[[f64; 2]],
    plants: u32,
    spacing: &PlantSpacing,
) -> Option<Vec<[f64; 2]>> {
    let area = polygon::area(footprint);
    if footprint.len() < 4 || area.is_nan() || area <= 0.0 {
        return None;
    }
    let [cx, cy] = polygon::centroid(footprint);
    let (hx, hy) = (
        0.5 * spacing.between_rows_m,
        0.5 * f64::from(plants.max(1)) * spacing.in_row_m,
    );
    Some(vec![
        [cx - hx, cy - hy],
        [cx + hx, cy - hy],
        [cx + hx, cy + hy],
        [cx - hx, cy + hy],
        [cx - hx, cy - hy],
    ])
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
pub(crate) mod tests {
    use super::*;

    /// The closed ring of the axis-aligned rectangle from (x0, y0) to (x1, y1).
    pub(crate) fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<[f64; 2]> {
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

    /// A 0.2 m × 0.2 m cut 0.3 m tall on soil at z = 0; the cell of 0.16 m² around it is
    /// canopy (green, 0.3 m tall) for x below `canopy_to_x`, bare soil beyond.
    fn scene(canopy_to_x: f64) -> (ChangeCloud, Segmentation, TopView) {
        scene_with_top(canopy_to_x, 0.4, |_, _| 0.3)
    }

    /// [`scene`] with the before scan's canopy top at `top(x, y)` and of ExGR `exgr`.
    fn scene_with_top(
        canopy_to_x: f64,
        exgr: f32,
        top: impl Fn(f64, f64) -> f64,
    ) -> (ChangeCloud, Segmentation, TopView) {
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
                let canopy = x < canopy_to_x;
                cloud
                    .xyz
                    .push([x, y, if canopy { top(x, y) } else { 0.001 }]);
                cloud.rgb.push([0, 0, 0]);
                cloud.exgr.push(if canopy { exgr } else { -0.2 });
            }
        }
        let top = TopView::new(&cloud, &nalgebra::Isometry3::identity());
        (c, seg, top)
    }

    #[test]
    fn a_closed_canopy_share_is_its_height_times_the_owned_area() {
        let (c, seg, top) = scene(1.0);
        let cell = rect(-0.2, -0.2, 0.2, 0.2);
        let s = pair_share(&c, &seg, &top, &cell).unwrap();
        assert!((s.mean_height_m - 0.3).abs() < 1e-12);
        assert_eq!(s.cover, 1.0);
        // 0.3 m × 0.16 m² = 48 L (the 67 × 3 mm columns span 0.201 m of 5 mm cells).
        assert!((s.exposed_m2 - 0.04).abs() < 1e-12, "{s:?}");
        assert!((s.share_l - 48.0).abs() < 0.5, "{s:?}");
        // Every other column missing (a sparse scan, as off the camera's nadir): the fill
        // halves, the share does not — a plot's density is a mean per column too.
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
        let h = pair_share(&c, &sparse, &top, &cell).unwrap();
        // (A little over a half: 5 mm cells that lose every column drop out of the area.)
        assert!((0.5..0.56).contains(&h.fill), "{h:?}");
        assert!((s.fill - 1.0).abs() < 0.02, "{s:?}");
        let ratio = h.share_l / s.share_l;
        assert!((ratio - 1.0).abs() < 1e-9, "{ratio} {h:?}");
        assert!((h.mean_height_m - 0.3).abs() < 1e-12);
    }

    #[test]
    fn a_share_counts_the_lower_canopy_round_the_exposed_core() {
        // The cut plant's core stands 0.3 m tall over the 0.2 m square it exposed; round it
        // the canopy of the 0.4 m cell is 0.15 m tall. The cell's mean height is
        // (0.04·0.3 + 0.12·0.15) / 0.16 = 0.1875 m, so 30 L, not the core's 48 L.
        let (c, seg, top) = scene_with_top(1.0, 0.4, |x, y| {
            if x.abs() < 0.1 && y.abs() < 0.1 {
                0.3
            } else {
                0.15
            }
        });
        let cell = rect(-0.2, -0.2, 0.2, 0.2);
        let s = pair_share(&c, &seg, &top, &cell).unwrap();
        assert!((s.mean_height_m - 0.3).abs() < 1e-12);
        assert!((s.top_drop_m - 0.1125).abs() < 2e-3, "{s:?}");
        assert!((s.share_l - 30.0).abs() < 0.8, "{s:?}");
    }

    #[test]
    fn a_brown_canopy_covers_as_a_green_one_does() {
        // Senescent or blighted leaves are soil-coloured to ExGR but stand as tall: the
        // cover is by height above the exposed soil, and the share is the green canopy's.
        let cell = rect(-0.2, -0.2, 0.2, 0.2);
        let (c, seg, green) = scene(0.1);
        let (_, _, brown) = scene_with_top(0.1, -0.25, |_, _| 0.3);
        let (g, b) = (
            pair_share(&c, &seg, &green, &cell).unwrap(),
            pair_share(&c, &seg, &brown, &cell).unwrap(),
        );
        assert_eq!(g, b);
        assert!((b.cover - 0.75).abs() < 0.03, "{b:?}");
        // On a ridge the exposed soil stands above the plane: a furrow at the plane is
        // not canopy, the ridge's canopy is.
        // The cut's 0.3 m stands on soil 0.15 m up the ridge.
        let (_, _, ridge) = scene_with_top(0.1, 0.4, |_, _| 0.45);
        let r = pair_share(&c, &seg, &ridge, &cell).unwrap();
        assert!((r.cover - 0.75).abs() < 0.03, "{r:?}");
    }

    #[test]
    fn an_open_canopy_share_counts_only_its_cover() {
        // Canopy on x < 0.1 (the cut and the strip beside it): three quarters of the
        // 0.4 m × 0.4 m cell (centred on 0), bare soil beyond.
        let (c, seg, top) = scene(0.1);
        let cell = rect(-0.2, -0.2, 0.2, 0.2);
        let s = pair_share(&c, &seg, &top, &cell).unwrap();
        assert!((s.cover - 0.75).abs() < 0.03, "{s:?}");
        assert!((s.share_l - 36.0).abs() < 1.5, "{s:?}");
        // Nothing cut: the reason, not a zero.
        let none = Segmentation {
            selected: Vec::new(),
            ..seg.clone()
        };
        let e = pair_share(&c, &none, &top, &cell).unwrap_err();
        assert!(e.contains("no segmented column"), "{e}");
        let e = pair_share(&c, &seg, &top, &cell[..2]).unwrap_err();
        assert!(e.contains("no footprint"), "{e}");
    }
}
