//! The plot, the third and fourth steps of an estimate: the plot polygon less its sampled
//! footprints in the reference's ground frame, and the volume of the columns inside it
//! (module docs of [`super`], steps 3–4).

use std::collections::HashSet;

use super::{ChangeColumns, EstimateParams, PlotWork, Rejection, SampledArea, below};
use crate::canopy::register;
use crate::geo::GroundPose;
use crate::geo::polygon::{self, bounds};

/// Sub-points per side of an occupancy cell for its share inside the plot.
const COVERAGE_SUBSAMPLES: usize = 8;

/// The observed area: each occupied coverage cell counts with the share of it that lies in
/// the polygon and outside the masks (an 8 × 8 point test). Counting boundary cells whole
/// would add about half a cell times the perimeter — 8 % of a 1.5 m² plot at 5 cm cells,
/// 20 % of a single plant's footprint — and the volume scaled by net / observed area would
/// lose as much.
pub(super) fn observed_area_m2(
    occupied: &HashSet<(i64, i64)>,
    cell_m: f64,
    polygon: &[[f64; 2]],
    masks: &[Vec<[f64; 2]>],
) -> f64 {
    let n = COVERAGE_SUBSAMPLES;
    let step = cell_m / n as f64;
    let mut cells: Vec<&(i64, i64)> = occupied.iter().collect();
    // A fixed order keeps the float sum, and so every estimate, bit-identical run to run.
    cells.sort_unstable();
    let mut area = 0.0;
    for &&(i, j) in &cells {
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
        area += inside as f64 * step * step;
    }
    area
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
    /// Σ δ²·(Δz − level) over the segmented columns in the plot, litres.
    pub volume_l: f64,
    /// Linked columns in the plot × δ², m².
    pub linked_area_m2: f64,
    /// Observed area, m².
    pub observed_area_m2: f64,
    /// Net area, m².
    pub net_area_m2: f64,
    /// `volume_l` scaled to the net area, litres.
    pub plot_volume_l: f64,
}

/// Step 4: sum the plant columns inside `region`, less `level`; reject a frame that sees
/// too little of the plot.
pub(super) fn plot_volume(
    region: &PlotRegion,
    columns: &ChangeColumns,
    level: f64,
    params: &EstimateParams,
) -> Result<PlotVolume, Rejection> {
    let (poly, masks, net_area) = (&region.polygon, &region.masks, region.net_area_m2);
    let b = bounds(poly);
    let cell2 = columns.cell_m * columns.cell_m;
    let (mut linked, mut volume_m3) = (0usize, 0.0f64);
    let cc = params.coverage_cell_m;
    let mut occupied: HashSet<(i64, i64)> = Default::default();
    for ((&[x, y], &dz), &plant) in columns.xy.iter().zip(&columns.dz).zip(&columns.plant) {
        if x < b[0] || y < b[1] || x > b[2] || y > b[3] || !polygon::contains(poly, [x, y]) {
            continue;
        }
        if masks.iter().any(|m| polygon::contains(m, [x, y])) {
            continue;
        }
        linked += 1;
        occupied.insert(((x / cc).floor() as i64, (y / cc).floor() as i64));
        if plant && dz.is_finite() {
            // Section 3.4: v_col = δ²·Δz, summed over the segmented columns.
            volume_m3 += cell2 * (dz - level);
        }
    }
    let observed = observed_area_m2(&occupied, cc, poly, masks);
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
    let volume_l = 1e3 * volume_m3;
    Ok(PlotVolume {
        volume_l,
        linked_area_m2: linked_area,
        observed_area_m2: observed,
        net_area_m2: net_area,
        plot_volume_l: volume_l / observed * net_area,
    })
}
