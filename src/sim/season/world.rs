//! The season's static world — layout, plants, soil, blight plan — and what it looks like
//! on a day: the plants' states, a rendered capture and its true pose.

use chrono::{Duration, NaiveDate};
use nalgebra::Matrix3;

use super::config::SimConfig;
use super::drive::Capture;
use super::plots::{plot_id, sampling_plot_id};
use crate::frame::{Frame, Intrinsics};
use crate::sim::field::{PlantSite, PlotGeom, Soil};
use crate::sim::plant::{BlightKind, PlantState, PlantTraits, Wind};
use crate::sim::render::{Scene, Sensor, render};
use crate::sim::rng::Rng;
use crate::sim::truth::FrameTruth;
use crate::sim::{RobotPart, scene_leaves, sim_intrinsics};

/// Leaves of plants farther than this from the camera (horizontally) cannot be in view.
const VIEW_RADIUS_M: f64 = 2.3;

/// The season's static world: layout, plants, soil.
pub(super) struct World<'a> {
    pub(super) cfg: &'a SimConfig,
    pub(super) plots: Vec<PlotGeom>,
    pub(super) sites: Vec<PlantSite>,
    pub(super) traits: Vec<PlantTraits>,
    pub(super) soil: Soil,
    pub(super) k: Intrinsics,
    /// Monitored plots: `plots[..monitored]`; the rest are sampling plots.
    pub(super) monitored: usize,
    /// Day (after planting) of blight onset and its kind, per plot.
    pub(super) blight: Vec<Option<(f64, BlightKind)>>,
    /// The robot part in view, if any.
    pub(super) robot: Option<RobotPart>,
}

impl World<'_> {
    /// Id of plot `i`: `P01`… for monitored plots, `X01`… for sampling plots.
    pub(super) fn plot_name(&self, i: usize) -> String {
        if i < self.monitored {
            plot_id(i)
        } else {
            sampling_plot_id(i - self.monitored)
        }
    }

    pub(super) fn day(&self, date: NaiveDate) -> f64 {
        (date - self.cfg.planting_date).num_days() as f64
    }

    /// Plant states on `date`; `removed[i]` plants are gone.
    pub(super) fn states(&self, date: NaiveDate, removed: &[bool]) -> Vec<PlantState> {
        let d = self.day(date);
        self.sites
            .iter()
            .zip(&self.traits)
            .zip(removed)
            .map(|((s, t), &gone)| {
                if gone || d < EMERGENCE_DAY {
                    PlantState::healthy(0.0)
                } else {
                    match s.plot.and_then(|p| self.blight[p]) {
                        Some((bd, kind)) => {
                            PlantState::on_day_with(&self.cfg.growth, t, d, Some(bd), kind)
                        }
                        None => PlantState::on_day(&self.cfg.growth, t, d, None),
                    }
                }
            })
            .collect()
    }

    /// Leaves of plants near (x, y).
    pub(super) fn leaves_near(
        &self,
        states: &[PlantState],
        x: f64,
        y: f64,
        radius: f64,
        wind: Option<&Wind>,
    ) -> Vec<crate::sim::plant::Leaf> {
        let (sites, sts): (Vec<PlantSite>, Vec<PlantState>) = self
            .sites
            .iter()
            .zip(states)
            .filter(|(s, _)| (s.u - x).abs() < radius && (s.v - y).abs() < radius)
            .map(|(s, st)| (*s, *st))
            .unzip();
        scene_leaves(
            &self.cfg.growth,
            self.cfg.seed,
            &self.soil,
            &sites,
            &sts,
            wind,
        )
    }

    pub(super) fn render_capture(&self, states: &[PlantState], c: &Capture, t0_ns: i64) -> Frame {
        let p = c.pose.position();
        let wind = self.cfg.noise.then_some(Wind {
            seed: c.seed ^ 0x00D1,
            sigma_m: 0.004,
            sigma_rad: 0.05,
        });
        let leaves = self.leaves_near(states, p.x, p.y, VIEW_RADIUS_M, wind.as_ref());
        let sensor = Sensor {
            exposure: c.exposure,
            white_balance: [
                1.0 + 0.03 * (((c.seed >> 8) & 0xff) as f32 / 255.0 - 0.5),
                1.0,
                1.0 + 0.03 * (((c.seed >> 16) & 0xff) as f32 / 255.0 - 0.5),
            ],
            ..if self.cfg.noise {
                Sensor::default()
            } else {
                Sensor::ideal()
            }
        };
        let mut r = render(
            &Scene {
                soil: &self.soil,
                leaves,
            },
            &c.pose,
            &self.k,
            &sensor,
            c.seed,
        );
        if let Some(part) = &self.robot {
            part.paint(&mut r.color, &mut r.depth, &self.k, sensor.baseline_m);
        }
        Frame {
            stamp_ns: t0_ns + (c.t_s * 1e9).round() as i64,
            color: r.color,
            depth: r.depth,
            intrinsics: self.k,
            depth_encoding: self.cfg.depth_encoding,
            position: None,
            heading: None,
        }
    }

    pub(super) fn frame_truth(&self, c: &Capture, t0_ns: i64) -> FrameTruth {
        let layout = &self.cfg.layout;
        let p = c.pose.position();
        let en = layout.field_to_en(p.x, p.y);
        let (lat, lon, alt) = self.cfg.origin.to_wgs84(en[0], en[1], p.z);
        let (s, co) = layout.row_azimuth_rad.sin_cos();
        let enu_from_field = Matrix3::new(co, -s, 0.0, s, co, 0.0, 0.0, 0.0, 1.0);
        let r = enu_from_field
            * c.pose
                .world_from_camera
                .rotation
                .to_rotation_matrix()
                .matrix();
        FrameTruth {
            stamp_ns: t0_ns + (c.t_s * 1e9).round() as i64,
            plot_id: c.plot.map(|i| self.plot_name(i)),
            east_m: en[0],
            north_m: en[1],
            up_m: p.z,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            yaw_rad: layout.field_yaw_to_enu(c.pose.heading()),
            roll_rad: c.roll,
            pitch_rad: c.pitch,
            enu_from_camera: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
        }
    }
}

/// Plants emerge about three weeks after planting; before that there is nothing above the
/// soil.
const EMERGENCE_DAY: f64 = 20.0;

/// Blighted plots with their onset week (index into the weekly drives) and kind.
pub(super) fn plan_blight(cfg: &SimConfig, rng: &mut Rng) -> Vec<(usize, usize, BlightKind)> {
    let onset_week = ((0.4 * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
    let mut order: Vec<usize> = (0..cfg.plots).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let cap = |n: usize| n.min(cfg.plots.saturating_sub(1).max(1).min(cfg.plots));
    if cfg.blight_kinds.is_empty() {
        let n = cap(cfg.blighted_plots).min(order.len());
        return order[..n]
            .iter()
            .map(|&p| (p, onset_week, BlightKind::Browning))
            .collect();
    }
    let n = cap(cfg.blight_kinds.len()).min(order.len());
    (0..n)
        .map(|i| {
            let f = if n > 1 {
                0.25 + 0.4 * i as f64 / (n - 1) as f64
            } else {
                0.4
            };
            let w = ((f * cfg.weeks as f64).round() as usize).min(cfg.weeks.saturating_sub(1));
            (order[i], w, cfg.blight_kinds[i])
        })
        .collect()
}

/// The season's world for `cfg` with its blight plan (drawn from `rng`).
pub(super) fn build_world<'a>(
    cfg: &'a SimConfig,
    rng: &mut Rng,
) -> (World<'a>, Vec<(usize, usize, BlightKind)>) {
    let layout = &cfg.layout;
    let all = cfg.plots + cfg.sampling.sampling_plots;
    let plots = layout.plots(all);
    let sites = layout.plants(all);
    let traits: Vec<PlantTraits> = sites
        .iter()
        .map(|s| PlantTraits::draw(&cfg.growth, cfg.seed, s.id))
        .collect();
    let week_date = |w: usize| cfg.first_week + Duration::days(7 * w as i64);
    let blighted = plan_blight(cfg, rng);
    let mut blight = vec![None; all];
    for &(p, w, kind) in &blighted {
        let onset = week_date(w) - Duration::days(4);
        blight[p] = Some(((onset - cfg.planting_date).num_days() as f64, kind));
    }
    let extent = layout.extent(all);
    let soil = Soil::new(layout, extent, cfg.seed ^ 0x501_u64);
    let k = sim_intrinsics();
    let world = World {
        cfg,
        plots,
        sites,
        traits,
        soil,
        k,
        monitored: cfg.plots,
        blight,
        robot: cfg
            .robot_part
            .then(|| RobotPart::for_camera(&k, cfg.camera_height_m)),
    };
    (world, blighted)
}

/// The day blight starts on a plot whose first blighted drive is week `w`: four days
/// before it.
pub(super) fn onset_date(cfg: &SimConfig, w: usize) -> NaiveDate {
    cfg.first_week + Duration::days(7 * w as i64) - Duration::days(4)
}
