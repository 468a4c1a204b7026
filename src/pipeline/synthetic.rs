//! Analytic scenes rendered through the S21's pinhole model: ground truth for the tests and
//! the benchmark, independent of the simulator.
//!
//! A scene is a soil heightfield (potato ridges plus bumps, with colour texture) and solids
//! on it (boxes, ellipsoidal domes), in a world frame that is a ground frame: x right, y
//! forward, z up, metres. A [`Camera`] looks down from a height with a small tilt, yaw and
//! xy offset; every pixel's ray is intersected exactly with the solids and by fixed-point
//! iteration with the heightfield (contractive for the slopes used here). Depth is the ray
//! parameter along the optical axis (Eq. 3), with optional noise growing as z² and missing
//! pixels, from a seeded generator.

use nalgebra::{Rotation3, Vector3};
use rayon::prelude::*;

use super::rng::SplitMix64;
use crate::frame::{
    ColorImage, DepthEncoding, DepthImage, Frame, GeoPosition, Heading, HeadingQuality, Intrinsics,
};
use crate::geo::LocalFrame;

/// The soil surface: `z = ridge_amp·cos(2πx/ridge_period) + bump_amp·N(x, y)`, N a smooth,
/// non-periodic value noise on a 0.12 m lattice (clods; without it, ridges along y leave
/// any alignment free to slide along the row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terrain {
    /// Ridge amplitude, metres.
    pub ridge_amp: f64,
    /// Ridge period along x, metres (row distance 0.75 m).
    pub ridge_period: f64,
    /// Bump amplitude, metres (gives ICP structure along y).
    pub bump_amp: f64,
}

impl Terrain {
    /// A flat plane at z = 0.
    pub const FLAT: Terrain = Terrain {
        ridge_amp: 0.0,
        ridge_period: 0.75,
        bump_amp: 0.0,
    };
    /// Potato ridges with bumps.
    pub const RIDGED: Terrain = Terrain {
        ridge_amp: 0.04,
        ridge_period: 0.75,
        bump_amp: 0.015,
    };
    /// Height at (x, y).
    pub fn z(&self, x: f64, y: f64) -> f64 {
        use std::f64::consts::TAU;
        let ridge = if self.ridge_amp == 0.0 {
            0.0
        } else {
            self.ridge_amp * (TAU * x / self.ridge_period).cos()
        };
        if self.bump_amp == 0.0 {
            return ridge;
        }
        ridge + self.bump_amp * value_noise(x / 0.12, y / 0.12)
    }
}

/// A solid standing on the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Solid {
    /// Axis-aligned box.
    Box {
        /// Lower corner.
        min: [f64; 3],
        /// Upper corner.
        max: [f64; 3],
        /// Colour.
        rgb: [u8; 3],
    },
    /// Upper half of an ellipsoid: radius `r` in xy, height `h`, base at `z0`.
    Dome {
        /// Centre (x, y).
        centre: [f64; 2],
        /// Base height.
        z0: f64,
        /// Radius in xy.
        r: f64,
        /// Height.
        h: f64,
        /// Colour.
        rgb: [u8; 3],
    },
}

impl Solid {
    /// Volume above its base, m³.
    pub fn volume_m3(&self) -> f64 {
        match *self {
            Solid::Box { min, max, .. } => {
                (max[0] - min[0]) * (max[1] - min[1]) * (max[2] - min[2])
            }
            Solid::Dome { r, h, .. } => 2.0 / 3.0 * std::f64::consts::PI * r * r * h,
        }
    }

    /// Nearest ray parameter t > 0 of `o + t·d` on the solid.
    fn hit(&self, o: Vector3<f64>, d: Vector3<f64>) -> Option<(f64, [u8; 3])> {
        match *self {
            Solid::Box { min, max, rgb } => {
                let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                for k in 0..3 {
                    if d[k].abs() < 1e-15 {
                        if o[k] < min[k] || o[k] > max[k] {
                            return None;
                        }
                    } else {
                        let (a, b) = ((min[k] - o[k]) / d[k], (max[k] - o[k]) / d[k]);
                        t0 = t0.max(a.min(b));
                        t1 = t1.min(a.max(b));
                    }
                }
                (t0 <= t1 && t0 > 0.0).then_some((t0, rgb))
            }
            Solid::Dome {
                centre,
                z0,
                r,
                h,
                rgb,
            } => {
                // Scale z by r/h: a sphere of radius r.
                let s = r / h;
                let oc = Vector3::new(o.x - centre[0], o.y - centre[1], (o.z - z0) * s);
                let ds = Vector3::new(d.x, d.y, d.z * s);
                let (a, b, c) = (ds.dot(&ds), 2.0 * oc.dot(&ds), oc.dot(&oc) - r * r);
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / (2.0 * a);
                (t > 0.0 && o.z + t * d.z >= z0).then_some((t, rgb))
            }
        }
    }
}

/// What the camera looks at.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The soil.
    pub terrain: Terrain,
    /// Solids on it.
    pub solids: Vec<Solid>,
}

/// Where the camera is: above (x, y) at `height`, rotated by yaw (about z), then tilted by
/// roll (about x) and pitch (about y), looking down with image-up = +y (yaw 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Position x, metres.
    pub x: f64,
    /// Position y, metres.
    pub y: f64,
    /// Height above z = 0, metres.
    pub height: f64,
    /// Yaw, radians.
    pub yaw: f64,
    /// Roll, radians.
    pub roll: f64,
    /// Pitch, radians.
    pub pitch: f64,
}

impl Camera {
    /// The S21 at 1.7 m, straight down, with the report's intrinsics.
    pub fn s21() -> Self {
        Camera {
            intrinsics: Intrinsics::report_s21(),
            x: 0.0,
            y: 0.0,
            height: 1.7,
            yaw: 0.0,
            roll: 0.0,
            pitch: 0.0,
        }
    }
    /// Camera optical frame → world rotation.
    pub fn rotation(&self) -> Rotation3<f64> {
        // Optical (x right, y down, z forward) → world looking down: (x, −y, −z).
        let flip = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), self.roll)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), self.pitch)
            * flip
    }
}

/// Sensor imperfections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Depth noise σ at 1.7 m, metres (scales with z²).
    pub depth_sigma_m: f64,
    /// Fraction of pixels without depth.
    pub missing: f64,
    /// Seed.
    pub seed: u64,
}

impl Noise {
    /// No noise.
    pub const NONE: Noise = Noise {
        depth_sigma_m: 0.0,
        missing: 0.0,
        seed: 0,
    };
}

/// Smooth value noise in [−1, 1]: hashed lattice values, smoothstep-interpolated.
fn value_noise(x: f64, y: f64) -> f64 {
    let (i, j) = (x.floor(), y.floor());
    let (fx, fy) = (x - i, y - j);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let v = |a: i64, b: i64| {
        let h = SplitMix64::new(
            (a as u64).wrapping_mul(0x2545_F491_4F6C_DD1D) ^ (b as u64).rotate_left(32),
        )
        .next_u64();
        (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    };
    let (i, j) = (i as i64, j as i64);
    let top = v(i, j) + sx * (v(i + 1, j) - v(i, j));
    let bot = v(i, j + 1) + sx * (v(i + 1, j + 1) - v(i, j + 1));
    top + sy * (bot - top)
}

fn soil_rgb(x: f64, y: f64) -> [u8; 3] {
    // Texture: a hash of the 5 mm cell, so colour varies but stays soil (ExGR < 0).
    let (i, j) = ((x / 0.005).floor() as i64, (y / 0.005).floor() as i64);
    let v = SplitMix64::new((i as u64).wrapping_mul(0x9E37_79B9) ^ (j as u64)).next_u64() % 40;
    let v = v as u8;
    [110 + v, 80 + v / 2, 55 + v / 3]
}

/// Render `scene` from `camera` into a frame.
pub fn render(scene: &Scene, camera: &Camera, noise: &Noise) -> Frame {
    let k = camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let rot = camera.rotation();
    let o = Vector3::new(camera.x, camera.y, camera.height);
    let rows: Vec<(Vec<f32>, Vec<u8>)> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rng =
                SplitMix64::new(noise.seed ^ (v as u64).wrapping_mul(0xA24B_AED4_963E_E407));
            let mut depth = Vec::with_capacity(w);
            let mut rgb = Vec::with_capacity(3 * w);
            for u in 0..w {
                let dc = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let d = rot * dc;
                // Terrain by fixed point on t = (h(p(t)) − o_z) / d_z.
                let mut best: Option<(f64, [u8; 3])> = None;
                if d.z < 0.0 {
                    let mut t = -o.z / d.z;
                    for _ in 0..40 {
                        let p = o + t * d;
                        let nt = (scene.terrain.z(p.x, p.y) - o.z) / d.z;
                        let done = (nt - t).abs() < 1e-9;
                        t = nt;
                        if done {
                            break;
                        }
                    }
                    let p = o + t * d;
                    best = Some((t, soil_rgb(p.x, p.y)));
                }
                for s in &scene.solids {
                    if let Some((t, c)) = s.hit(o, d)
                        && best.is_none_or(|b| t < b.0)
                    {
                        best = Some((t, c));
                    }
                }
                let (z, c) = best.unwrap_or((f64::NAN, [0, 0, 0]));
                // Draw both numbers for every pixel so the stream does not depend on content.
                let (n, m) = (rng.normal(), rng.unit());
                let z = z + noise.depth_sigma_m * (z / 1.7).powi(2) * n;
                depth.push(if m < noise.missing {
                    f32::NAN
                } else {
                    z as f32
                });
                rgb.extend_from_slice(&c);
            }
            (depth, rgb)
        })
        .collect();
    let mut metres = Vec::with_capacity(w * h);
    let mut colour = Vec::with_capacity(3 * w * h);
    for (d, c) in rows {
        metres.extend_from_slice(&d);
        colour.extend_from_slice(&c);
    }
    Frame {
        stamp_ns: 0,
        color: ColorImage {
            width: k.width,
            height: k.height,
            rgb: colour,
        },
        depth: DepthImage {
            width: k.width,
            height: k.height,
            metres,
        },
        intrinsics: k,
        depth_encoding: DepthEncoding::Float32Metres,
        position: None,
        heading: None,
    }
}

/// The two small neighbour plants of [`plant_pair`], left standing in both frames: they
/// give ICP and segmentation something green that did not change.
pub fn neighbours() -> Vec<Solid> {
    vec![
        Solid::Dome {
            centre: [1.1, 0.3],
            z0: -0.02,
            r: 0.15,
            h: 0.2,
            rgb: GREEN,
        },
        Solid::Dome {
            centre: [-1.1, -0.4],
            z0: -0.02,
            r: 0.18,
            h: 0.25,
            rgb: GREEN,
        },
    ]
}

/// `f` as captured by `cam` over a field: stamp, WGS84 position from the synthetic world's
/// x, y (taken as ENU east, north of `field`'s origin) and a good heading. The synthetic
/// camera's yaw 0 has image-up north, i.e. a direction of travel of π/2 from east.
pub fn georeferenced(mut f: Frame, cam: &Camera, field: &LocalFrame, stamp_ns: i64) -> Frame {
    let (lat, lon, _) = field.to_wgs84(cam.x, cam.y, 0.0);
    f.stamp_ns = stamp_ns;
    f.position = Some(GeoPosition {
        lat_deg: lat,
        lon_deg: lon,
        alt_m: 0.0,
        horizontal_sigma_m: 0.02,
    });
    f.heading = Some(Heading {
        yaw_rad: cam.yaw + std::f64::consts::FRAC_PI_2,
        sigma_rad: 0.005,
        quality: HeadingQuality::Good,
    });
    f
}

/// Leaf green.
pub const GREEN: [u8; 3] = [60, 140, 50];

/// A plant-removal pair on ridged soil: a green dome (the "plant") and a few small green
/// domes (neighbours) before; the same without the plant after. Returns (before, after,
/// removed volume in litres).
pub fn plant_pair(noise: &Noise, after_camera: &Camera) -> (Frame, Frame, f64) {
    let neighbours = neighbours();
    let plant = Solid::Dome {
        centre: [0.05, -0.03],
        z0: 0.0,
        r: 0.25,
        h: 0.35,
        rgb: GREEN,
    };
    let mut before = Scene {
        terrain: Terrain::RIDGED,
        solids: neighbours.clone(),
    };
    before.solids.push(plant);
    let after = Scene {
        terrain: Terrain::RIDGED,
        solids: neighbours,
    };
    let b = render(&before, &Camera::s21(), noise);
    let a = render(
        &after,
        after_camera,
        &Noise {
            seed: noise.seed.wrapping_add(1),
            ..*noise
        },
    );
    // The dome's base sits on ridged soil: the removed volume is the dome above the soil.
    let Solid::Dome {
        centre, z0, r, h, ..
    } = plant
    else {
        unreachable!()
    };
    (b, a, dome_above_ridged_soil_l(centre, z0, r, h))
}

/// Volume of a dome (centre, base height `z0`, radius `r`, height `h`) above
/// [`Terrain::RIDGED`], litres, by 1 mm quadrature: the truth for dome scenes.
pub fn dome_above_ridged_soil_l(centre: [f64; 2], z0: f64, r: f64, h: f64) -> f64 {
    let step = 0.001;
    let n = (r / step).ceil() as i64;
    let mut vol = 0.0;
    for i in -n..=n {
        for j in -n..=n {
            let (dx, dy) = ((i as f64 + 0.5) * step, (j as f64 + 0.5) * step);
            let q = 1.0 - (dx * dx + dy * dy) / (r * r);
            if q > 0.0 {
                let top = z0 + h * q.sqrt();
                let soil = Terrain::RIDGED.z(centre[0] + dx, centre[1] + dy);
                vol += (top - soil).max(0.0) * step * step;
            }
        }
    }
    vol * 1e3
}
