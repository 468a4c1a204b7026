//! The plot, the third and fourth steps of an estimate: the plot polygon less its sampled
//! footprints in the reference's ground frame, and the volume of the columns inside it
//! (module docs of [`super`], steps 3–4).

use super::strata::Rows;
use super::{ChangeColumns, EstimateParams, PlotWork, Rejection, SampledArea, below};
use crate::canopy::register;
use crate::geo::GroundPose;
use crate::geo::polygon::{self, bounds};
use crate::pipeline::resample::ColumnIndex;

/// Sub-points per side of an occupancy cell for its share inside the plot.
const COVERAGE_SUBSAMPLES: usize = 8;

/// The observed part of each occupied coverage cell, in the order of `cells`: the share of
/// it that lies in the polygon and outside the masks (an 8 × 8 point test), m². Counting
/// boundary cells whole would add about half a cell times the perimeter — 8 % of a 1.5 m²
/// plot at 5 cm cells, 20 % of a single plant's footprint — and the volume scaled by net /
/// observed area would lose as much.
pub(super) fn observed_areas_m2(
    cells: &[(i64, i64)],
    cell_m: f64,
    polygon: &[[f64; 2]],
    masks: &[Vec<[f64; 2]>],
) -> Vec<f64> {
    let n = COVERAGE_SUBSAMPLES;
    let step = cell_m / n as f64;
    cells
        .iter()
        .map(|&(i, j)| {
            let mut inside = 0usize;
            for a in 0..n {
                for b in 0..n {
                    let x = (i as f64 + (a as f64 + 0.5) / n as f64) * cell_m;
                    let y = (j as f64 + (b as f64 + 0.5) / n as f64) * cell_m;
                    if polygon::contains(polygon, [x, y])
                        && !masks.iter().any(|m| polygon::contains(m, [x, y]))
                    {
                        inside += 1;
                    }
                }
            }
            inside as f64 * step * step
        })
        .collect()
}

/// Net area of the plot at `stamp_ns`: the polygon less the footprints sampled by then
/// (clipped to nothing more than the plot's own area).
pub fn net_area_m2(polygon_en: &[[f64; 2]], sampled: &[SampledArea], stamp_ns: i64) -> f64 {
    // Only the part of a footprint inside the plot reduces it (a cut at the plot's edge
    // leaves its neighbour's area alone); a concave plot counts footprints whole.
    let masked: f64 = sampled
        .iter()
        .filter(|s| s.from_stamp_ns <= stamp_ns)
        .map(
            |s| match polygon::clip_to_convex(&s.polygon_en, polygon_en) {
                Some(inside) if inside.is_empty() => 0.0,
                Some(inside) => polygon::area(&inside),
                None => polygon::area(&s.polygon_en),
            },
        )
        .sum();
    (polygon::area(polygon_en) - masked).max(0.0)
}

/// Step 3: the plot at a frame's date, in the reference's ground frame.
pub(super) struct PlotRegion {
    /// The polygon.
    pub polygon: Vec<[f64; 2]>,
    /// Footprints sampled on or before the date.
    pub masks: Vec<Vec<[f64; 2]>>,
    /// Net area (polygon less footprints), m².
    pub net_area_m2: f64,
}

impl PlotRegion {
    /// `plot` at `stamp_ns`, mapped into the ground frame of `reference_pose`.
    pub fn in_reference(plot: &PlotWork, reference_pose: &GroundPose, stamp_ns: i64) -> Self {
        let polygon = register::polygon_in_ground(&plot.polygon_en, reference_pose);
        let masks = plot
            .sampled
            .iter()
            .filter(|s| s.from_stamp_ns <= stamp_ns)
            .map(|s| register::polygon_in_ground(&s.polygon_en, reference_pose))
            .collect();
        PlotRegion {
            polygon,
            masks,
            net_area_m2: net_area_m2(&plot.polygon_en, &plot.sampled, stamp_ns),
        }
    }
}

/// Step 4: the plant volume in the plot and the areas it stands for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PlotVolume {
    /// Σ δ²·(Δz − level) over the segmented columns in the plot, litres (section 3.4).
    pub volume_l: f64,
    /// Linked columns in the plot × δ², m².
    pub linked_area_m2: f64,
    /// Observed area, m².
    pub observed_area_m2: f64,
    /// Net area, m².
    pub net_area_m2: f64,
    /// Share of the linked in-plot columns above the cover height, 0..1.
    pub canopy_cover: f64,
    /// The plot's canopy volume: the canopy's density over the observed area (each coverage
    /// cell's mean of `Δz − level` over its linked columns, 0 for soil, times its observed
    /// area; by row-phase strata where the rows are known, `strata`) scaled to the net
    /// area, litres.
    pub plot_volume_l: f64,
}

/// Step 4: sum the plant columns inside `region`, less `level`; reject a frame that sees
/// too little of the plot.
///
/// *Why the plot's volume is not Σ δ²·Δz scaled by area.* The share of the 3 mm grid a
/// frame fills depends on where the canopy lies in the view: a pixel's footprint grows with
/// the range and the obliquity, so a plot seen off the nadir fills fewer columns than a cut
/// plant seen straight below (on the simulated seasons 85 % of a plot's observed area
/// against 88–98 % of a sample's cell). Σ δ²·Δz over an area carries that fill, so a ratio
/// fitted on samples under the camera would read plots low by the difference. Each
/// coverage cell's mean height over its *linked* columns does not depend on the fill. A
/// cell mixing soil and canopy weights the two by their fills (canopy, nearer the camera,
/// fills a little more), which touches only the cells along the canopy's edges.
///
/// With `rows`, the density is taken by row-phase strata (`strata`).
pub(super) fn plot_volume(
    region: &PlotRegion,
    columns: &ChangeColumns,
    level: f64,
    params: &EstimateParams,
    rows: Option<Rows>,
) -> Result<PlotVolume, Rejection> {
    let (poly, masks, net_area) = (&region.polygon, &region.masks, region.net_area_m2);
    let b = bounds(poly);
    let cell2 = columns.cell_m * columns.cell_m;
    let mut volume_m3 = 0.0f64;
    let cc = params.coverage_cell_m;
    // Per coverage cell: linked columns and Σ (Δz − level) of its plant columns. The cells
    // are found through a column index over the polygon's key bounds (dense for a plot, a
    // map for an absurd polygon) instead of hashing every column.
    let key = |v: f64| (v / cc).floor() as i64;
    let mut index = ColumnIndex::new([key(b[0]), key(b[1]), key(b[2]), key(b[3])], 1 << 12);
    let mut cells: Vec<((i64, i64), (usize, f64))> = Vec::new();
    // Columns above the cover height: by height alone, not by the segmentation, so a gap
    // reads as a gap whether its floor is soil or a weed the colour test keeps.
    let mut covered = 0usize;
    for ((&[x, y], &dz), &plant) in columns.xy.iter().zip(&columns.dz).zip(&columns.plant) {
        if x < b[0] || y < b[1] || x > b[2] || y > b[3] || !polygon::contains(poly, [x, y]) {
            continue;
        }
        if masks.iter().any(|m| polygon::contains(m, [x, y])) {
            continue;
        }
        let k = (key(x), key(y));
        let at = match index.get(k.0, k.1) {
            Some(at) => at as usize,
            None => {
                index.set(k.0, k.1, cells.len() as u32);
                cells.push((k, (0, 0.0)));
                cells.len() - 1
            }
        };
        let slot = &mut cells[at].1;
        slot.0 += 1;
        covered += usize::from(dz - level > params.cover_height_m);
        if plant && dz.is_finite() {
            // Section 3.4: v_col = δ²·Δz, summed over the segmented columns.
            volume_m3 += cell2 * (dz - level);
            slot.1 += dz - level;
        }
    }
    // A fixed order keeps the float sums, and so every estimate, bit-identical run to run.
    cells.sort_unstable_by_key(|c| c.0);
    let keys: Vec<(i64, i64)> = cells.iter().map(|c| c.0).collect();
    let areas = observed_areas_m2(&keys, cc, poly, masks);
    let observed: f64 = areas.iter().sum();
    // By row-phase strata where the rows are known: the plot as it holds them, however
    // unevenly the frame saw it across the rows (`strata`); else the mean over the cells
    // observed.
    let density = rows
        .and_then(|r| {
            let d: Vec<f64> = cells.iter().map(|(_, (n, sum))| sum / *n as f64).collect();
            super::strata::density(&keys, &d, &areas, cc, poly, masks, r)
        })
        .unwrap_or_else(|| {
            let canopy_m3: f64 = cells
                .iter()
                .zip(&areas)
                .map(|((_, (n, sum)), a)| a * sum / *n as f64)
                .sum();
            canopy_m3 / observed
        });
    let linked: usize = cells.iter().map(|(_, (n, _))| n).sum();
    let linked_area = linked as f64 * cell2;
    let coverage = if net_area > 0.0 {
        observed / net_area
    } else {
        0.0
    };
    if below(coverage, params.min_plot_coverage) {
        return Err(Rejection::PlotNotInView {
            coverage,
            min: params.min_plot_coverage,
        });
    }
    Ok(PlotVolume {
        volume_l: 1e3 * volume_m3,
        linked_area_m2: linked_area,
        observed_area_m2: observed,
        net_area_m2: net_area,
        canopy_cover: covered as f64 / linked.max(1) as f64,
        plot_volume_l: 1e3 * density * net_area,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1 m square plot at negative coordinates (the coverage keys straddle zero) seen
    /// whole on a 1 cm grid, with canopy 0.3 m tall over its left half and a soil-coloured
    /// bump 5 cm up beside it, and columns outside the plot.
    fn columns(x0: f64, y0: f64) -> ChangeColumns {
        let mut c = ChangeColumns {
            cell_m: 0.01,
            xy: Vec::new(),
            dz: Vec::new(),
            plant: Vec::new(),
            soil: Vec::new(),
            reference_from_scan: nalgebra::Isometry3::identity(),
            icp: None,
            observability: None,
            grounds: None,
            texture: None,
        };
        for i in -20..120 {
            for j in 0..100 {
                let (x, y) = (0.005 + 0.01 * f64::from(i), 0.005 + 0.01 * f64::from(j));
                let plant = (0.0..0.5).contains(&x);
                c.xy.push([x0 + x, y0 + y]);
                c.dz.push(if plant { 0.3 } else { 0.05 });
                c.plant.push(plant);
                c.soil.push(false);
            }
        }
        c
    }

    #[test]
    fn a_half_covered_plot_holds_half_its_area_of_canopy() {
        let (x0, y0) = (-0.4, -0.7);
        let square = |a: f64, b: f64| vec![[a, y0], [b, y0], [b, y0 + 1.0], [a, y0 + 1.0], [a, y0]];
        let region = PlotRegion {
            polygon: square(x0, x0 + 1.0),
            masks: Vec::new(),
            net_area_m2: 1.0,
        };
        let volume = |r: &PlotRegion| {
            plot_volume(r, &columns(x0, y0), 0.01, &EstimateParams::default(), None).unwrap()
        };
        let v = volume(&region);
        // 0.5 m² of canopy 0.29 m above the soil level: 145 L, by the columns and by density
        assert!((v.volume_l - 145.0).abs() < 1e-6, "{v:?}");
        assert!((v.plot_volume_l - 145.0).abs() < 1e-6, "{v:?}");
        assert!((v.observed_area_m2 - 1.0).abs() < 1e-9, "{v:?}");
        // both the canopy and the 5 cm bump stand above the 2 cm cover height
        assert!((v.canopy_cover - 1.0).abs() < 1e-12, "{v:?}");
        // A sampled footprint over the right half leaves the canopy's half in the net area.
        let masked = PlotRegion {
            masks: vec![square(x0 + 0.5, x0 + 1.0)],
            net_area_m2: 0.5,
            ..region
        };
        let m = volume(&masked);
        assert!((m.volume_l - 145.0).abs() < 1e-6, "{m:?}");
        assert!((m.plot_volume_l - 145.0).abs() < 1.0, "{m:?}");
    }
}
