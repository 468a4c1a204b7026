//! The field simulator: a synthetic potato field seen by a MultiSense S21 on a field robot.
//!
//! The simulator produces what the real system gets — S21 bags of a season of weekly drives,
//! plot polygons, destructive samples — together with the ground truth the pipeline is
//! judged against. It is physical enough that the pipeline meets the real difficulties:
//! ridged, textured soil; canopies of many small leaves that grow, close over the rows,
//! senesce and catch blight; stereo depth noise growing with z², missing depth; exposure
//! changes; wind; pose jitter.
//!
//! | module | what |
//! |---|---|
//! | [`rng`] | seeded xoshiro256**/SplitMix64 streams, value noise |
//! | [`field`] | plot layout along beds, soil ridges and texture |
//! | [`plant`] | growth, senescence and blight of dry matter; leaves |
//! | [`render`] | pinhole rendering, stereo errors, orthographic truth volumes |
//! | [`season`] | drives, weeks, samples; writes a season directory |
//! | [`preset`] | named field variants (`haulm simulate --preset`), TOML configuration |
//! | [`truth`] | the `truth.json` layout |
//!
//! The default [`SimConfig`] is the demo season. The validation variants (see [`preset`])
//! add, each as an option: dedicated sampling plots never in the reference drive, several
//! sampling dates with a sheet each and sheets without the `plants` column; Gauss–Markov
//! RTK noise and stop-and-go drives with frames off the plot centre; short headlands, so
//! plots sit next to the U-turns; ridge height, row azimuth and camera height (1.1–2.0 m);
//! larger moves between a moving sample's frames; browning, wilting and defoliating
//! blight; and a static robot part in view ([`RobotPart`]).
//!
//! Everything is deterministic for a seed: each plant, leaf, frame and drive draws from its
//! own stream ([`rng::Rng::fork`]), so results do not depend on the thread count.

pub mod field;
pub mod plant;
pub mod preset;
pub mod render;
pub mod rng;
pub mod season;
pub mod truth;

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::frame::{
    ColorImage, DepthEncoding, DepthImage, Frame, GeoPosition, Heading, HeadingQuality, Intrinsics,
};
use crate::geo::LocalFrame;
use field::{FieldLayout, PlantSite, Soil};
use plant::{GrowthParams, Leaf, PlantState, PlantTraits, Wind};
use render::{CameraPose, Scene, Sensor, ortho_top, render};
use rng::Rng;

pub use season::{SimConfig, SimSummary, simulate_season};
pub use truth::Truth;

/// The simulated camera's intrinsics: close to, but deliberately not equal to, the report's
/// manufacturer values (f = 556 px, ρ = [252, 498]), so a pipeline that ignores `camera_info`
/// shows it. Baseline: the S21 data sheet's 0.21 m.
pub fn sim_intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 556.8,
        fy: 556.8,
        cx: 497.6,
        cy: 252.9,
        width: 1024,
        height: 544,
        baseline_m: Some(0.21),
    }
}

/// Nominal camera height above the mean soil level, metres (report §2.1: ≈ 1.7 m).
pub const CAMERA_HEIGHT_M: f64 = 1.7;

/// The simulated field's WGS84 origin (Flakkebjerg, Denmark, where the report's data were
/// taken), ellipsoidal height in metres.
pub fn default_origin() -> LocalFrame {
    LocalFrame::new(55.3264, 11.3916, 45.0)
}

/// Orthographic truth grid, metres: a third of the pipeline's δ = 3 mm, so the truth's own
/// discretisation error is far below the tolerances it is checked against.
pub const TRUTH_CELL_M: f64 = 0.001;

/// Half-width of the closing that makes the truth's top surface pit-free, metres: about
/// half a 9-px stereo-matcher window at canopy range (≈ 2.2 mm/px at 1.2 m). Gaps narrower
/// than 2 cm between leaves are seen by neither the matcher nor, at 1.7 m, the camera's
/// oblique rays. See [`render::OrthoTop::closed`].
pub const TRUTH_CLOSING_M: f64 = 0.010;

/// A static part of the robot in view: rectangles of pixels fixed to the camera (a frame
/// member across the image bottom, a wheel in its lower-left corner), as field robots'
/// downward cameras see their own chassis (the BoniRob Kinect frames in the project's test
/// data have the robot frame at the image bottom, ~0.26 m nearer than the soil).
///
/// The part is flat, facing the camera, painted a dark grey with a fixed texture (the same
/// pixels in every frame of every bag); its depth is exact (a near, textured surface
/// matches well), except where the right camera cannot see it (`col < f·B/z`), as for the
/// rest of the image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotPart {
    /// The rectangles, later ones painted over earlier.
    pub boxes: Vec<RobotBox>,
    /// 8-bit sRGB base colour.
    pub color: [u8; 3],
}

/// One rectangle of a [`RobotPart`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotBox {
    /// Columns `[c0, c1)`.
    pub cols: [u32; 2],
    /// Rows `[r0, r1)`.
    pub rows: [u32; 2],
    /// Depth (optical-axis z), metres.
    pub depth_m: f64,
}

impl RobotPart {
    /// The part for an image of `k` from a camera `camera_h` above the soil: a beam over the
    /// bottom 7 % of the rows 0.55 m nearer than the soil, and a wheel (14 % of the width,
    /// the bottom 22 % of the rows) 0.75 m nearer.
    pub fn for_camera(k: &Intrinsics, camera_h: f64) -> RobotPart {
        let (w, h) = (k.width as f64, k.height as f64);
        let px = |f: f64, n: f64| (f * n).round() as u32;
        RobotPart {
            boxes: vec![
                RobotBox {
                    cols: [0, k.width],
                    rows: [px(0.93, h), k.height],
                    depth_m: (camera_h - 0.55).max(0.4),
                },
                RobotBox {
                    cols: [px(0.06, w), px(0.20, w)],
                    rows: [px(0.78, h), k.height],
                    depth_m: (camera_h - 0.75).max(0.35),
                },
            ],
            color: [38, 38, 42],
        }
    }

    /// Whether pixel (col, row) is on the part, and its depth.
    pub fn depth_at(&self, col: u32, row: u32) -> Option<f64> {
        self.boxes
            .iter()
            .rev()
            .find(|b| {
                (b.cols[0]..b.cols[1]).contains(&col) && (b.rows[0]..b.rows[1]).contains(&row)
            })
            .map(|b| b.depth_m)
    }

    /// Paint the part into a rendered frame; `baseline_m` sets the band the right camera
    /// does not see.
    pub fn paint(
        &self,
        color: &mut ColorImage,
        depth: &mut DepthImage,
        k: &Intrinsics,
        baseline_m: f64,
    ) {
        let w = color.width;
        for row in 0..color.height {
            for col in 0..w {
                let Some(z) = self.depth_at(col, row) else {
                    continue;
                };
                let i = (row * w + col) as usize;
                // Fixed texture: scratches and dirt, ±6 DN, the same in every frame.
                let t = (rng::hash_unit(0x0B07, col as u64 / 3, row as u64 / 3) - 0.5) * 12.0;
                for c in 0..3 {
                    color.rgb[3 * i + c] =
                        (self.color[c] as f64 + t).round().clamp(0.0, 255.0) as u8;
                }
                let disparity = k.fx * baseline_m / z;
                depth.metres[i] = if (col as f64) < disparity {
                    f32::NAN
                } else {
                    z as f32
                };
            }
        }
    }
}

/// Leaves of the plants `sites` (with `states`), standing on `soil`, optionally in wind.
fn scene_leaves(
    growth: &GrowthParams,
    seed: u64,
    soil: &Soil,
    sites: &[PlantSite],
    states: &[PlantState],
    wind: Option<&Wind>,
) -> Vec<Leaf> {
    use rayon::prelude::*;
    let per: Vec<Vec<Leaf>> = sites
        .par_iter()
        .zip(states)
        .map(|(s, st)| {
            let mut out = Vec::new();
            if st.dm_g <= 0.0 {
                return out;
            }
            let traits = PlantTraits::draw(growth, seed, s.id);
            let base = Vector3::new(s.u, s.v, soil.height(s.u, s.v));
            plant::leaves(growth, &traits, s.id, st, base, wind, &mut out);
            out
        })
        .collect();
    per.into_iter().flatten().collect()
}

/// The camera's WGS84 position and ENU heading for a pose in the field frame.
fn geo_of(layout: &FieldLayout, origin: &LocalFrame, pose: &CameraPose) -> (GeoPosition, Heading) {
    let p = pose.position();
    let en = layout.field_to_en(p.x, p.y);
    let (lat, lon, alt) = origin.to_wgs84(en[0], en[1], p.z);
    (
        GeoPosition {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: alt,
            horizontal_sigma_m: 0.015,
        },
        Heading {
            yaw_rad: layout.field_yaw_to_enu(pose.heading()),
            sigma_rad: 0.01,
            quality: HeadingQuality::Good,
        },
    )
}

/// What [`sample_pair`] builds.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplePairOptions {
    /// Seed of the scene, poses and noise.
    pub seed: u64,
    /// Whether the robot moves (tens of cm along the row, a little yaw) between the before
    /// and the after frame, as on the report's 16 August; otherwise it stands still.
    pub moving: bool,
    /// Stereo noise, missing depth, colour noise, wind and vibration on (false: ideal).
    pub noise: bool,
    /// Plants cut between the frames: 1 or 2 (adjacent in the row).
    pub plants_removed: usize,
    /// Dry matter of each removed plant, g (neighbours vary ±20 % around it).
    pub dm_per_plant_g: f64,
}

impl Default for SamplePairOptions {
    fn default() -> Self {
        SamplePairOptions {
            seed: 1,
            moving: false,
            noise: true,
            plants_removed: 1,
            dm_per_plant_g: 80.0,
        }
    }
}

/// A destructive sample: full-resolution before/after frames and what was removed.
///
/// The frames carry the true camera position and heading (`HeadingQuality::Good`), what a
/// bag's GNSS track would give; intrinsics are [`sim_intrinsics`].
#[derive(Debug, Clone)]
pub struct SamplePair {
    /// Before the plants were cut.
    pub before: Frame,
    /// After.
    pub after: Frame,
    /// True pose of the before frame (field frame).
    pub before_pose: CameraPose,
    /// True pose of the after frame.
    pub after_pose: CameraPose,
    /// The ground frame of `after` → the ground frame of `before` (see
    /// [`CameraPose::world_from_ground`]): a point `p` in after's ground frame is at
    /// `before_from_after * p` in before's. Identity for a still robot without vibration.
    pub before_from_after: Isometry3<f64>,
    /// Removed canopy volume: the orthographic columns integral of (before − after) top
    /// surface over the removed plants' footprint, litres.
    pub removed_volume_l: f64,
    /// Dry matter removed, g.
    pub removed_dm_g: f64,
    /// Fresh weight removed, g.
    pub removed_fresh_g: f64,
    /// Bounding box (x_min, x_max, y_min, y_max) in after's ground frame of the removed
    /// plants' leaves, metres.
    pub removed_footprint: [f64; 4],
}

/// Haulm dry-matter content (DM / fresh weight) of a plant: 10–14 %.
fn dry_matter_content(rng: &mut Rng) -> f64 {
    (0.12 + 0.01 * rng.normal()).clamp(0.09, 0.15)
}

/// Build one destructive-sample pair in memory: a bed with its two neighbours, one or two
/// plants of `dm_per_plant_g` cut between two full 544 × 1024 frames.
pub fn sample_pair(opts: &SamplePairOptions) -> SamplePair {
    let layout = FieldLayout::default();
    let growth = GrowthParams::default();
    let origin = default_origin();
    let seed = opts.seed;
    let mut rng = Rng::fork(seed, &[0x5A3D]);
    let sites = layout.plants(layout.plots_per_bed);
    let mid = layout.plants_per_bed_row() / 2;
    let removed: Vec<u32> = (0..opts.plants_removed.clamp(1, 2))
        .map(|k| {
            sites
                .iter()
                .position(|s| {
                    s.bed == 0
                        && s.v < layout.bed_centre_v(0)
                        && (s.u - layout.slot_u(mid + k)).abs() < 1e-9
                })
                .unwrap_or(0) as u32
        })
        .collect();
    let states: Vec<PlantState> = sites
        .iter()
        .map(|s| {
            let dm = if removed.contains(&s.id) {
                opts.dm_per_plant_g
            } else {
                opts.dm_per_plant_g * (1.0 + 0.2 * rng.normal()).clamp(0.4, 1.6)
            };
            PlantState::healthy(dm)
        })
        .collect();
    let removed_dm_g = opts.dm_per_plant_g * removed.len() as f64;
    let removed_fresh_g = removed
        .iter()
        .map(|_| opts.dm_per_plant_g / dry_matter_content(&mut rng))
        .sum();
    let after_states: Vec<PlantState> = sites
        .iter()
        .zip(&states)
        .map(|(s, st)| {
            if removed.contains(&s.id) {
                PlantState::healthy(0.0)
            } else {
                *st
            }
        })
        .collect();
    // Poses: the operator stops the robot with the camera over the plants to be cut (their
    // centroid), as for the report's samples: the removed canopy is then seen from nearly
    // straight above, and its far flanks are not hidden behind its top.
    let u_c = removed.iter().map(|&i| sites[i as usize].u).sum::<f64>() / removed.len() as f64;
    let v_c = sites[removed[0] as usize].v;
    let heading = if rng.unit() < 0.5 {
        0.0
    } else {
        std::f64::consts::PI
    };
    let jit = |r: &mut Rng, s: f64| r.gauss(0.0, s);
    let (x_b, y_b) = (u_c + jit(&mut rng, 0.03), v_c + jit(&mut rng, 0.02));
    let (z_b, yaw_b) = (
        CAMERA_HEIGHT_M + jit(&mut rng, 0.015),
        heading + jit(&mut rng, 0.01),
    );
    let (roll_b, pitch_b) = (jit(&mut rng, 0.008), jit(&mut rng, 0.008));
    let before_pose = CameraPose::looking_down(x_b, y_b, z_b, yaw_b, roll_b, pitch_b);
    let after_pose = if opts.moving {
        // Two plants span ~0.95 m of the 1.66 m footprint: move less so both stay in view.
        let reach = if removed.len() > 1 {
            (0.12, 0.22)
        } else {
            (0.15, 0.3)
        };
        let step = rng.uniform(reach.0, reach.1) * if rng.unit() < 0.5 { 1.0 } else { -1.0 };
        let p = before_pose.position();
        CameraPose::looking_down(
            p.x + step,
            p.y + jit(&mut rng, 0.03),
            CAMERA_HEIGHT_M + jit(&mut rng, 0.015),
            before_pose.heading() + jit(&mut rng, 0.025),
            jit(&mut rng, 0.008),
            jit(&mut rng, 0.008),
        )
    } else if opts.noise {
        // A standing robot still vibrates a little (engine, operator stepping off).
        CameraPose::looking_down(
            x_b + jit(&mut rng, 0.001),
            y_b + jit(&mut rng, 0.001),
            z_b + jit(&mut rng, 0.0005),
            yaw_b + jit(&mut rng, 0.0005),
            roll_b + jit(&mut rng, 0.0004),
            pitch_b + jit(&mut rng, 0.0004),
        )
    } else {
        before_pose
    };
    // Soil only where the cameras can see it.
    let pa = after_pose.position();
    let pb = before_pose.position();
    let extent = [
        pa.x.min(pb.x) - 1.3,
        pa.x.max(pb.x) + 1.3,
        v_c - 2.0,
        v_c + 2.0,
    ];
    let soil = Soil::new(&layout, extent, seed ^ 0x501_u64);
    let (wind_b, wind_a) = if opts.noise {
        (
            Some(Wind {
                seed: rng.next_u64(),
                sigma_m: 0.004,
                sigma_rad: 0.05,
            }),
            Some(Wind {
                seed: rng.next_u64(),
                sigma_m: 0.004,
                sigma_rad: 0.05,
            }),
        )
    } else {
        (None, None)
    };
    let leaves_b = scene_leaves(&growth, seed, &soil, &sites, &states, wind_b.as_ref());
    let leaves_a = scene_leaves(&growth, seed, &soil, &sites, &after_states, wind_a.as_ref());
    // Truth: the still scene, before minus after, over the removed leaves' footprint.
    let nominal_b = scene_leaves(&growth, seed, &soil, &sites, &states, None);
    let nominal_a = scene_leaves(&growth, seed, &soil, &sites, &after_states, None);
    let mut fp = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for l in nominal_b.iter().filter(|l| removed.contains(&l.plant)) {
        fp[0] = fp[0].min(l.centre.x - l.a);
        fp[1] = fp[1].max(l.centre.x + l.a);
        fp[2] = fp[2].min(l.centre.y - l.a);
        fp[3] = fp[3].max(l.centre.y + l.a);
    }
    let bounds = [fp[0] - 0.02, fp[1] + 0.02, fp[2] - 0.02, fp[3] + 0.02];
    let tb = ortho_top(
        &Scene {
            soil: &soil,
            leaves: nominal_b,
        },
        bounds,
        TRUTH_CELL_M,
    )
    .closed(TRUTH_CLOSING_M);
    let ta = ortho_top(
        &Scene {
            soil: &soil,
            leaves: nominal_a,
        },
        bounds,
        TRUTH_CELL_M,
    )
    .closed(TRUTH_CLOSING_M);
    let removed_volume_l = tb.difference_l(&ta);
    // Footprint in after's ground frame.
    let g_from_w = after_pose.world_from_ground().inverse();
    let mut gfp = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for (x, y) in [
        (bounds[0], bounds[2]),
        (bounds[1], bounds[2]),
        (bounds[1], bounds[3]),
        (bounds[0], bounds[3]),
    ] {
        let q = g_from_w * nalgebra::Point3::new(x, y, 0.0);
        gfp = [
            gfp[0].min(q.x),
            gfp[1].max(q.x),
            gfp[2].min(q.y),
            gfp[3].max(q.y),
        ];
    }
    let sensor = if opts.noise {
        Sensor::default()
    } else {
        Sensor::ideal()
    };
    let k = sim_intrinsics();
    let t0: i64 = 1_628_676_000_000_000_000; // 2021-08-11T10:00:00Z
    let make = |leaves: Vec<Leaf>, pose: &CameraPose, stamp: i64, tag: u64| {
        let r = render(
            &Scene {
                soil: &soil,
                leaves,
            },
            pose,
            &k,
            &sensor,
            Rng::fork(seed, &[0xF4A3E, tag]).next_u64(),
        );
        let (pos, hd) = geo_of(&layout, &origin, pose);
        Frame {
            stamp_ns: stamp,
            color: r.color,
            depth: r.depth,
            intrinsics: k,
            depth_encoding: DepthEncoding::Float32Metres,
            position: Some(pos),
            heading: Some(hd),
        }
    };
    let before = make(leaves_b, &before_pose, t0, 0);
    let after = make(leaves_a, &after_pose, t0 + 95_000_000_000, 1);
    SamplePair {
        before,
        after,
        before_pose,
        after_pose,
        before_from_after: before_pose.world_from_ground().inverse()
            * after_pose.world_from_ground(),
        removed_volume_l,
        removed_dm_g,
        removed_fresh_g,
        removed_footprint: gfp,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exgr(p: &[u8]) -> f64 {
        let (r, g, b) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let s = (r + g + b).max(1.0);
        (2.0 * g - r - b) / s - (1.4 * r - g) / s
    }

    #[test]
    fn defaults_match_report() {
        // Report section 2.1: rows 0.75 m, plants 0.33 m, camera ≈ 1.7 m; section 3.1:
        // f = 556 px, ρ = [252, 498] (the simulator's own camera differs by < 2 px on
        // purpose).
        let l = FieldLayout::default();
        assert_eq!((l.row_spacing_m, l.plant_spacing_m), (0.75, 0.33));
        assert_eq!(CAMERA_HEIGHT_M, 1.7);
        let k = sim_intrinsics();
        let r = Intrinsics::report_s21();
        assert!(
            (k.fx - r.fx).abs() < 2.0 && (k.cx - r.cx).abs() < 2.0 && (k.cy - r.cy).abs() < 2.0
        );
        assert!(
            k != r,
            "the simulated camera must differ from the report's values"
        );
        assert_eq!((k.width, k.height), (1024, 544));
        assert_eq!(Sensor::default().baseline_m, 0.21);
        let s = SimConfig::default();
        assert_eq!((s.plots, s.weeks, s.samples_per_date), (6, 10, 3));
    }

    #[test]
    fn soil_is_brown_and_fresh_leaves_are_green_in_exgr() {
        let layout = FieldLayout::default();
        let growth = GrowthParams::default();
        let sites = layout.plants(3);
        let states: Vec<PlantState> = sites.iter().map(|_| PlantState::healthy(40.0)).collect();
        let u_c = layout.slot_u(6);
        let soil = Soil::new(&layout, [u_c - 1.2, u_c + 1.2, -1.0, 2.5], 3);
        let leaves = scene_leaves(&growth, 3, &soil, &sites, &states, None);
        let pose = CameraPose::looking_down(u_c, 0.75, CAMERA_HEIGHT_M, 0.0, 0.0, 0.0);
        let k = sim_intrinsics();
        for exposure in [0.8, 1.2] {
            let sensor = Sensor {
                exposure,
                ..Sensor::default()
            };
            let r = render(
                &Scene {
                    soil: &soil,
                    leaves: leaves.clone(),
                },
                &pose,
                &k,
                &sensor,
                9,
            );
            let (mut soil_n, mut soil_neg, mut leaf_n, mut leaf_pos) = (0, 0, 0, 0);
            let mut soil_sum = 0.0;
            for (i, h) in r.hit.iter().enumerate() {
                let e = exgr(&r.color.rgb[3 * i..3 * i + 3]);
                if *h == render::HIT_SOIL {
                    soil_n += 1;
                    soil_neg += (e < 0.0) as usize;
                    soil_sum += e;
                } else if *h == render::HIT_LEAF {
                    leaf_n += 1;
                    leaf_pos += (e > 0.0) as usize;
                }
            }
            assert!(
                soil_n > 50_000 && leaf_n > 50_000,
                "{soil_n} soil, {leaf_n} leaf pixels"
            );
            // Pixel noise on the darkest soil can flip a few; the bulk must be clear.
            let (fs, fl) = (
                soil_neg as f64 / soil_n as f64,
                leaf_pos as f64 / leaf_n as f64,
            );
            assert!(fs > 0.995, "soil ExGR < 0 for {fs}");
            assert!(fl > 0.995, "fresh leaves ExGR > 0 for {fl}");
            let mean = soil_sum / soil_n as f64;
            assert!((-0.35..-0.1).contains(&mean), "soil mean ExGR {mean}");
        }
    }

    #[test]
    fn senescent_and_blighted_leaves_lose_their_green() {
        let p = GrowthParams::default();
        let t = PlantTraits::draw(&p, 2, 0);
        let mean_exgr = |st: PlantState| {
            let mut ls = Vec::new();
            plant::leaves(&p, &t, 0, &st, Vector3::zeros(), None, &mut ls);
            ls.iter()
                .map(|l| {
                    let a = l.albedo.map(|x| (x.powf(1.0 / 2.2) * 255.0) as u8);
                    exgr(&a)
                })
                .sum::<f64>()
                / ls.len() as f64
        };
        let fresh = mean_exgr(PlantState::healthy(100.0));
        let senescent = mean_exgr(PlantState {
            senescence: 0.7,
            ..PlantState::healthy(100.0)
        });
        let blighted = mean_exgr(PlantState {
            blight: 0.8,
            ..PlantState::healthy(100.0)
        });
        assert!(fresh > 0.3, "{fresh}");
        assert!(senescent < fresh - 0.2, "{senescent} vs {fresh}");
        assert!(blighted < fresh - 0.3, "{blighted} vs {fresh}");
    }
}
