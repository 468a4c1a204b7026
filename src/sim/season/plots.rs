//! The plots: their ids and roles, their polygons, and each monitored plot's truth on a
//! day (dry matter, canopy volume, height and cover).

use super::config::SimConfig;
use super::world::{World, onset_date};
use crate::sim::TRUTH_CLOSING_M;
use crate::sim::field::{PlantSite, PlotGeom};
use crate::sim::plant::{BlightKind, PlantState};
use crate::sim::render::{Scene, ortho_top};
use crate::sim::truth::{PlotTruth, PlotWeekTruth};

/// Truth grid for plot canopy volumes, metres (plots are ~1.5 m²; samples use the finer
/// [`crate::sim::TRUTH_CELL_M`]).
const PLOT_TRUTH_CELL_M: f64 = 0.002;

/// The id of plot `i`: `P01`, `P02`, …
pub fn plot_id(i: usize) -> String {
    format!("P{:02}", i + 1)
}

/// The id of sampling plot `i`: `X01`, `X02`, …
pub fn sampling_plot_id(i: usize) -> String {
    format!("X{:02}", i + 1)
}

/// `role` of a monitored plot in `plots.geojson` and the truth (haulm's default role).
pub const ROLE_MONITORED: &str = "plot";
/// `role` of a sampling plot.
pub const ROLE_SAMPLING: &str = "sampling";

fn plot_area(p: &PlotGeom) -> f64 {
    let [u0, v0] = p.corners_uv[0];
    let [u1, v1] = p.corners_uv[2];
    (u1 - u0) * (v1 - v0)
}

type Ring = (Vec<[f64; 2]>, Vec<[f64; 2]>);

pub(super) fn polygon(world: &World, p: &PlotGeom) -> Ring {
    let layout = &world.cfg.layout;
    let en: Vec<[f64; 2]> = p
        .corners_uv
        .iter()
        .map(|c| layout.field_to_en(c[0], c[1]))
        .collect();
    let ll = en
        .iter()
        .map(|e| {
            let (lat, lon, _) = world.cfg.origin.to_wgs84(e[0], e[1], 0.0);
            [lon, lat]
        })
        .collect();
    (en, ll)
}

/// Every plot's truth (monitored and sampling plots): id, bed, area, plants, polygon, role
/// and blight from `blight_plan` (plot, onset week, kind).
pub(super) fn plot_truths(
    world: &World,
    blight_plan: &[(usize, usize, BlightKind)],
) -> Vec<PlotTruth> {
    let cfg: &SimConfig = world.cfg;
    world
        .plots
        .iter()
        .map(|p| {
            let (en, ll) = polygon(world, p);
            let b = blight_plan.iter().find(|b| b.0 == p.index);
            PlotTruth {
                plot_id: world.plot_name(p.index),
                bed: p.bed,
                area_m2: plot_area(p),
                plants: world
                    .sites
                    .iter()
                    .filter(|s| s.plot == Some(p.index))
                    .count(),
                polygon_en: en,
                polygon_lonlat: ll,
                blight_onset: b.map(|b| onset_date(cfg, b.1).to_string()),
                role: if p.index < world.monitored {
                    ROLE_MONITORED.to_string()
                } else {
                    ROLE_SAMPLING.to_string()
                },
                blight_kind: b.map(|b| b.2),
            }
        })
        .collect()
}

/// Per monitored plot that day: DM of its standing plants, and the canopy columns volume,
/// height and cover.
pub(super) fn plot_truth(world: &World, states: &[PlantState]) -> Vec<PlotWeekTruth> {
    world.plots[..world.monitored]
        .iter()
        .map(|p| {
            let [u0, v0] = p.corners_uv[0];
            let [u1, v1] = p.corners_uv[2];
            let mine: Vec<(&PlantSite, &PlantState)> = world
                .sites
                .iter()
                .zip(states)
                .filter(|(s, st)| s.plot == Some(p.index) && st.dm_g > 0.0)
                .collect();
            let dm: f64 = mine.iter().map(|(_, st)| st.dm_g).sum();
            let n = mine.len().max(1) as f64;
            let planted = world
                .sites
                .iter()
                .filter(|s| s.plot == Some(p.index))
                .count()
                .max(1) as f64;
            let net_area_m2 = plot_area(p) * mine.len() as f64 / planted;
            let leaves = world.leaves_near(states, p.centre_uv[0], p.centre_uv[1], 1.6, None);
            let top = ortho_top(
                &Scene {
                    soil: &world.soil,
                    leaves,
                },
                [u0, u1, v0, v1],
                PLOT_TRUTH_CELL_M,
            )
            .closed(TRUTH_CLOSING_M);
            let (canopy_height_m, canopy_cover) = canopy_height_and_cover(&top);
            PlotWeekTruth {
                plot_id: plot_id(p.index),
                canopy_height_m,
                canopy_cover,
                dm_g: dm,
                dm_g_m2: if net_area_m2 > 0.0 {
                    dm / net_area_m2
                } else {
                    0.0
                },
                net_area_m2,
                canopy_volume_l: top.volume_l(|_, _| true),
                plants: mine.len(),
                senescence: mine.iter().map(|(_, s)| s.senescence).sum::<f64>() / n,
                blight: mine.iter().map(|(_, s)| s.blight).sum::<f64>() / n,
            }
        })
        .collect()
}

/// Canopy height above the soil below which a cell counts as bare, metres: above the
/// clods' ±5 mm.
const COVER_MIN_M: f64 = 0.02;

/// The 95th percentile of the canopy height above the soil over the cells the canopy
/// covers, metres, and the share of cells covered (height above [`COVER_MIN_M`]); 0, 0
/// for bare soil.
fn canopy_height_and_cover(top: &crate::sim::render::OrthoTop) -> (f64, f64) {
    let mut h: Vec<f64> = top
        .top
        .iter()
        .zip(&top.soil)
        .map(|(t, s)| t - s)
        .filter(|&d| d > COVER_MIN_M)
        .collect();
    let cover = h.len() as f64 / top.top.len().max(1) as f64;
    if h.is_empty() {
        return (0.0, 0.0);
    }
    let k = ((0.95 * h.len() as f64) as usize).min(h.len() - 1);
    let (_, v, _) = h.select_nth_unstable_by(k, f64::total_cmp);
    (*v, cover)
}
