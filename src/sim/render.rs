//! Rendering: the pinhole S21 left camera over the scene, the stereo matcher's depth errors,
//! and the orthographic top-surface integral the truth volumes come from.
//!
//! # Method
//!
//! - **Colour and ideal depth.** Leaves are splatted with a z-buffer: each leaf's projected
//!   bounding box is scanned and every pixel ray is intersected exactly with the leaf's plane
//!   and tested against its ellipse. Pixels no leaf covers are traced to the soil by the
//!   ray–height-field intersection of [`Soil::intersect`]. Depth is the optical-axis `z` of
//!   the hit (report Eq. 3: `p_z = D`). The image is split into row bands rendered in
//!   parallel; each band sees its leaves in index order, so the result is bit-identical for
//!   any thread count.
//! - **Shading.** Lambert under a diffuse sky with a sun (leaves are thin: both faces lit),
//!   ambient occlusion deeper in the canopy, a per-frame exposure gain and white balance,
//!   a display gamma of 1/2.2, and sensor noise.
//! - **Stereo depth.** Depth is turned into disparity `d = f·B/z` (B the baseline), perturbed
//!   by independent and spatially correlated matching noise, quantised to 1/16 px as a
//!   sub-pixel matcher does, and back to depth, so `σ_z = z²·σ_d/(f·B)` (≈ 5 mm at 1.7 m).
//!   Missing depth: the left band where the right camera sees nothing (`col < d`), pixels
//!   occluded in the right view (left–right check along each row), pixels beside depth
//!   discontinuities, dark or textureless patches, and a sparse dropout.
//! - **Truth.** [`ortho_top`] casts vertical rays on a fine grid: the top surface is the
//!   highest leaf over each cell, else the soil. The columns volume is `Σ cell²·(top − soil)`:
//!   what the pipeline's sum of columns (report section 3.4) measures against a bare-soil
//!   reference.
//!
//! # Frames and units
//!
//! Scene and camera position in the field frame ([`super::field`]), metres. The camera is
//! the optical frame (x right, y down, z forward/down to the ground); image top points along
//! the direction of travel, as [`crate::geo`] requires.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::field::Soil;
use super::plant::Leaf;
use super::rng::{Rng, hash_unit};
use crate::frame::{ColorImage, DepthImage, Intrinsics};

/// The scene: soil and leaves, in the field frame.
#[derive(Debug, Clone)]
pub struct Scene<'a> {
    /// The soil height field.
    pub soil: &'a Soil,
    /// Every leaf in the scene.
    pub leaves: Vec<Leaf>,
}

/// A camera pose in the field frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Field-frame point ← camera optical-frame point.
    pub world_from_camera: Isometry3<f64>,
}

impl CameraPose {
    /// A downward-looking camera at (x, y, z) whose image top points along `heading` (field
    /// frame, radians from +u, CCW), tilted by `roll` (about the travel direction, positive
    /// lowers the right side) and `pitch` (about the right axis, positive raises the nose).
    pub fn looking_down(x: f64, y: f64, z: f64, heading: f64, roll: f64, pitch: f64) -> Self {
        let (s, c) = heading.sin_cos();
        let fwd = Vector3::new(c, s, 0.0);
        let right = Vector3::new(s, -c, 0.0);
        let up = Vector3::z();
        // Columns: camera x → right, camera y (image down) → backward, camera z → down.
        let base =
            Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[right, -fwd, -up]));
        let jitter = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(fwd), roll)
            * Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(right), pitch);
        let rot = jitter * base;
        CameraPose {
            world_from_camera: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_rotation_matrix(&rot),
            ),
        }
    }

    /// Camera position in the field frame.
    pub fn position(&self) -> Vector3<f64> {
        self.world_from_camera.translation.vector
    }

    /// The direction the image top points to, projected on the ground (field yaw, radians).
    pub fn heading(&self) -> f64 {
        let up_image = self.world_from_camera.rotation * Vector3::new(0.0, -1.0, 0.0);
        up_image.y.atan2(up_image.x)
    }

    /// The true *ground frame* of this frame (section 3.1.1; see [`crate::geo`]): z up along
    /// the field's vertical, origin on the mean soil level (z = 0) under the camera, +y along
    /// the image top projected on the ground, +x to its right. Returns field ← ground.
    pub fn world_from_ground(&self) -> Isometry3<f64> {
        let p = self.position();
        let yaw = self.heading();
        let (s, c) = yaw.sin_cos();
        let rot = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
            Vector3::new(s, -c, 0.0),
            Vector3::new(c, s, 0.0),
            Vector3::z(),
        ]));
        Isometry3::from_parts(
            Translation3::new(p.x, p.y, 0.0),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }

    /// Ground frame ← camera optical frame: how to put this frame's depth pixels on the
    /// ground with the true pose.
    pub fn ground_from_camera(&self) -> Isometry3<f64> {
        self.world_from_ground().inverse() * self.world_from_camera
    }
}

/// The stereo sensor: its noise, its missing-depth mechanisms, and the exposure. None of
/// these is in the report (it measured nothing about the S21's errors); defaults are the
/// S21 data sheet's baseline and noise that gives σ_z ≈ 5 mm at 1.7 m (within the S21's 3–10 mm there).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensor {
    /// Whether to add noise and missing depth at all (false: ideal colour and depth).
    /// Default true.
    pub noise: bool,
    /// Stereo baseline B, metres. Default 0.21 (S21 data sheet; the report's 28 cm
    /// disagrees with it).
    pub baseline_m: f64,
    /// Independent disparity noise σ_d, pixels. Default 0.16.
    pub disparity_sigma_px: f64,
    /// Spatially correlated disparity noise (over ~16 px), pixels. Default 0.12.
    pub disparity_smooth_px: f64,
    /// Sub-pixel resolution of the matcher, pixels. Default 1/16.
    pub disparity_step_px: f64,
    /// Linear luminance below which matching starts to fail (dark patches). Default 0.035.
    pub dark_luminance: f32,
    /// Exposure gain on the scene radiance (auto-exposure changes it week to week).
    /// Default 1.
    pub exposure: f32,
    /// White-balance multipliers on R, G, B. Default 1, 1, 1.
    pub white_balance: [f32; 3],
    /// Colour noise, 8-bit digital numbers (one sigma). Default 1.5.
    pub color_sigma_dn: f32,
}

impl Default for Sensor {
    fn default() -> Self {
        Sensor {
            noise: true,
            baseline_m: 0.21,
            disparity_sigma_px: 0.16,
            disparity_smooth_px: 0.12,
            disparity_step_px: 1.0 / 16.0,
            dark_luminance: 0.035,
            exposure: 1.0,
            white_balance: [1.0, 1.0, 1.0],
            color_sigma_dn: 1.5,
        }
    }
}

impl Sensor {
    /// An ideal sensor: exact depth everywhere, no colour noise, neutral exposure.
    pub fn ideal() -> Self {
        Sensor {
            noise: false,
            ..Sensor::default()
        }
    }
}

/// What the renderer hit at each pixel.
pub const HIT_SOIL: u8 = 1;
/// A leaf.
pub const HIT_LEAF: u8 = 2;

/// A rendered view: the images plus what each pixel saw.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Colour.
    pub color: ColorImage,
    /// Depth as the S21 reports it (noisy, NaN where missing) or ideal.
    pub depth: DepthImage,
    /// [`HIT_SOIL`] or [`HIT_LEAF`] per pixel.
    pub hit: Vec<u8>,
}

const BAND_ROWS: usize = 8;
/// Exposure scale from scene albedo × shading to the camera's linear range.
const RADIANCE_SCALE: f32 = 1.4;

fn sun() -> Vector3<f64> {
    Vector3::new(0.35, -0.45, 0.82).normalize()
}

#[derive(Clone)]
struct CamLeaf {
    c: Vector3<f64>,
    n: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    a: f64,
    b: f64,
    idx: u32,
}

/// Render `scene` from `pose` with intrinsics `k`; `seed` drives the sensor noise.
pub fn render(
    scene: &Scene,
    pose: &CameraPose,
    k: &Intrinsics,
    sensor: &Sensor,
    seed: u64,
) -> Rendered {
    let (w, h) = (k.width as usize, k.height as usize);
    let cam_from_world = pose.world_from_camera.inverse();
    let rot = pose.world_from_camera.rotation;
    // Leaves in camera coordinates, binned into row bands by their projected bounds.
    let nb = h.div_ceil(BAND_ROWS);
    let mut bins: Vec<Vec<CamLeaf>> = (0..nb).map(|_| Vec::new()).collect();
    for (idx, l) in scene.leaves.iter().enumerate() {
        let c = cam_from_world * nalgebra::Point3::from(l.centre);
        if c.z <= l.a + 0.05 {
            continue;
        }
        let r_px = l.a * k.fx.max(k.fy) / (c.z - l.a) + 1.5;
        let (pc, pr) = (k.cx + k.fx * c.x / c.z, k.cy + k.fy * c.y / c.z);
        let (r0, r1) = (pr - r_px, pr + r_px);
        if pc + r_px < 0.0 || pc - r_px > w as f64 || r1 < 0.0 || r0 > h as f64 {
            continue;
        }
        let cl = CamLeaf {
            c: c.coords,
            n: cam_from_world.rotation * l.normal,
            e1: cam_from_world.rotation * l.e1,
            e2: cam_from_world.rotation * l.e2,
            a: l.a,
            b: l.b,
            idx: idx as u32,
        };
        let b0 = (r0.max(0.0) as usize) / BAND_ROWS;
        let b1 = ((r1.min(h as f64 - 1.0)) as usize) / BAND_ROWS;
        for band in bins.iter_mut().take(b1 + 1).skip(b0) {
            band.push(cl.clone());
        }
    }
    let origin = pose.position();
    let sun = sun();
    let mut lin = vec![[0.0f32; 3]; w * h];
    let mut zbuf = vec![f32::INFINITY; w * h];
    let mut hit = vec![0u8; w * h];
    lin.par_chunks_mut(BAND_ROWS * w)
        .zip(zbuf.par_chunks_mut(BAND_ROWS * w))
        .zip(hit.par_chunks_mut(BAND_ROWS * w))
        .enumerate()
        .for_each(|(band, ((lin, zb), hit))| {
            let row0 = band * BAND_ROWS;
            let rows = zb.len() / w;
            let mut leaf_of = vec![u32::MAX; rows * w];
            let mut st = vec![[0.0f32; 2]; rows * w];
            for cl in &bins[band] {
                let r_px = cl.a * k.fx.max(k.fy) / (cl.c.z - cl.a) + 1.5;
                let pc = k.cx + k.fx * cl.c.x / cl.c.z;
                let pr = k.cy + k.fy * cl.c.y / cl.c.z;
                let c0 = (pc - r_px).floor().max(0.0) as usize;
                let c1 = ((pc + r_px).ceil() as usize).min(w - 1);
                let rr0 = ((pr - r_px).floor().max(row0 as f64) as usize).max(row0);
                let rr1 = ((pr + r_px).ceil() as usize).min(row0 + rows - 1);
                let nc = cl.n.dot(&cl.c);
                for r in rr0..=rr1 {
                    let dy = (r as f64 - k.cy) / k.fy;
                    for col in c0..=c1 {
                        let dx = (col as f64 - k.cx) / k.fx;
                        let nd = cl.n.x * dx + cl.n.y * dy + cl.n.z;
                        if nd.abs() < 1e-9 {
                            continue;
                        }
                        let t = nc / nd;
                        let i = (r - row0) * w + col;
                        if t <= 0.0 || t as f32 >= zb[i] {
                            continue;
                        }
                        let q = Vector3::new(t * dx, t * dy, t) - cl.c;
                        let s1 = q.dot(&cl.e1) / cl.a;
                        let s2 = q.dot(&cl.e2) / cl.b;
                        if s1 * s1 + s2 * s2 <= 1.0 {
                            zb[i] = t as f32;
                            leaf_of[i] = cl.idx;
                            st[i] = [s1 as f32, s2 as f32];
                        }
                    }
                }
            }
            for rl in 0..rows {
                let r = row0 + rl;
                let dy = (r as f64 - k.cy) / k.fy;
                // Neighbouring soil hits are at nearly the same height: start there.
                let mut z_prev = 0.0;
                for col in 0..w {
                    let i = rl * w + col;
                    let dx = (col as f64 - k.cx) / k.fx;
                    if leaf_of[i] != u32::MAX {
                        let l = &scene.leaves[leaf_of[i] as usize];
                        let [s1, s2] = st[i];
                        let lit = 0.45 + 0.55 * l.normal.dot(&sun).abs() as f32;
                        // Leaflet texture: a darker midrib and cell-to-cell variation, so
                        // the matcher finds texture on leaves as it does in real images.
                        let cell = hash_unit(
                            l.tex as u64,
                            ((s1 + 1.0) * 7.0) as u64,
                            ((s2 + 1.0) * 5.0) as u64,
                        ) as f32;
                        let rib = if s2.abs() < 0.09 { 0.85 } else { 1.0 };
                        let edge = 1.0 - 0.15 * (s1 * s1 + s2 * s2);
                        let kf = lit * l.exposure * rib * edge * (0.93 + 0.14 * cell);
                        lin[i] = [l.albedo[0] * kf, l.albedo[1] * kf, l.albedo[2] * kf];
                        hit[i] = HIT_LEAF;
                        continue;
                    }
                    let d = rot * Vector3::new(dx, dy, 1.0);
                    let o = [origin.x, origin.y, origin.z];
                    let Some(t) = scene.soil.intersect_from(o, [d.x, d.y, d.z], z_prev) else {
                        continue;
                    };
                    z_prev = o[2] + t * d.z;
                    let (px, py) = (o[0] + t * d.x, o[1] + t * d.y);
                    let g = scene.soil.gradient(px, py);
                    let n = Vector3::new(-g[0], -g[1], 1.0).normalize();
                    let lit = 0.45 + 0.55 * n.dot(&sun).max(0.0) as f32;
                    let al = scene.soil.albedo(px, py);
                    let grain = hash_unit(
                        scene.soil.seed,
                        (px * 500.0).floor() as i64 as u64,
                        (py * 500.0).floor() as i64 as u64,
                    ) as f32;
                    let kf = lit * (0.9 + 0.2 * grain);
                    lin[i] = [al[0] * kf, al[1] * kf, al[2] * kf];
                    zb[i] = t as f32;
                    hit[i] = HIT_SOIL;
                }
            }
        });
    let mut rng = Rng::fork(seed, &[0xC0102]);
    let gain = sensor.exposure * RADIANCE_SCALE;
    let mut rgb = vec![0u8; w * h * 3];
    rgb.par_chunks_mut(3 * w).enumerate().for_each(|(r, out)| {
        let mut nr = Rng::fork(seed, &[0xC0103, r as u64]);
        for col in 0..w {
            let v = lin[r * w + col];
            for ch in 0..3 {
                let x = (v[ch] * gain * sensor.white_balance[ch]).clamp(0.0, 1.0);
                let mut dn = 255.0 * x.powf(1.0 / 2.2);
                if sensor.noise {
                    dn += sensor.color_sigma_dn * nr.normal_fast() as f32;
                }
                out[3 * col + ch] = dn.round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    let mut depth = zbuf.clone();
    if sensor.noise {
        stereo_errors(&mut depth, &lin, gain, k, sensor, &mut rng);
    } else {
        for d in depth.iter_mut() {
            if !d.is_finite() {
                *d = f32::NAN;
            }
        }
    }
    Rendered {
        color: ColorImage {
            width: k.width,
            height: k.height,
            rgb,
        },
        depth: DepthImage {
            width: k.width,
            height: k.height,
            metres: depth,
        },
        hit,
    }
}

/// Turn ideal depth into what a stereo matcher reports.
fn stereo_errors(
    depth: &mut [f32],
    lin: &[[f32; 3]],
    gain: f32,
    k: &Intrinsics,
    s: &Sensor,
    rng: &mut Rng,
) {
    let (w, h) = (k.width as usize, k.height as usize);
    let fb = k.fx * s.baseline_m;
    let ideal: Vec<f32> = depth.to_vec();
    // Correlated matching error: a coarse random grid, bilinearly interpolated.
    const CELL: usize = 16;
    let (gw, gh) = (w / CELL + 2, h / CELL + 2);
    let grid: Vec<f64> = (0..gw * gh).map(|_| rng.normal()).collect();
    // Smooth "texture failure" field for dark, textureless patches.
    let fail: Vec<f64> = (0..gw * gh).map(|_| rng.unit()).collect();
    let seed = rng.next_u64();
    depth.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
        let mut nr = Rng::fork(seed, &[r as u64]);
        let fy = r as f64 / CELL as f64;
        let (gy, ty) = (fy as usize, fy.fract());
        // Disparity along the row, for the no-match band and the left–right check.
        let disp: Vec<f64> = (0..w)
            .map(|c| {
                let z = ideal[r * w + c] as f64;
                if z.is_finite() && z > 0.0 {
                    fb / z
                } else {
                    0.0
                }
            })
            .collect();
        let mut min_right = f64::INFINITY;
        let mut occluded = vec![false; w];
        for c in (0..w).rev() {
            let xr = c as f64 - disp[c];
            if min_right < xr - 0.5 {
                occluded[c] = true;
            }
            min_right = min_right.min(xr);
        }
        for c in 0..w {
            let i = r * w + c;
            let z = ideal[i] as f64;
            if !z.is_finite() || z <= 0.0 {
                row[c] = f32::NAN;
                continue;
            }
            let d = disp[c];
            // Left band: the right camera does not see this point.
            if (c as f64) < d || occluded[c] {
                row[c] = f32::NAN;
                continue;
            }
            // Beside a depth discontinuity the matcher's window straddles two surfaces.
            let near_edge = [c.wrapping_sub(1), c + 1]
                .iter()
                .filter(|&&cc| cc < w)
                .map(|&cc| ideal[r * w + cc] as f64)
                .chain(
                    [r.wrapping_sub(1), r + 1]
                        .iter()
                        .filter(|&&rr| rr < h)
                        .map(|&rr| ideal[rr * w + c] as f64),
                )
                .any(|zz| !(zz - z).abs().lt(&0.04));
            if near_edge && nr.unit() < 0.5 {
                row[c] = f32::NAN;
                continue;
            }
            let fx = c as f64 / CELL as f64;
            let (gx, tx) = (fx as usize, fx.fract());
            let bil = |g: &[f64]| {
                let a = g[gy * gw + gx] * (1.0 - tx) + g[gy * gw + gx + 1] * tx;
                let b = g[(gy + 1) * gw + gx] * (1.0 - tx) + g[(gy + 1) * gw + gx + 1] * tx;
                a * (1.0 - ty) + b * ty
            };
            // Dark and textureless: failure grows as luminance drops below the threshold.
            let v = lin[i];
            let lum = gain * (0.3 * v[0] + 0.59 * v[1] + 0.11 * v[2]);
            let p_dark = ((s.dark_luminance - lum) / (0.6 * s.dark_luminance)).clamp(0.0, 1.0);
            if bil(&fail) < p_dark as f64 || nr.unit() < 0.004 {
                row[c] = f32::NAN;
                continue;
            }
            let noisy =
                d + s.disparity_sigma_px * nr.normal_fast() + s.disparity_smooth_px * bil(&grid);
            let q = (noisy / s.disparity_step_px).round() * s.disparity_step_px;
            row[c] = if q > 0.0 { (fb / q) as f32 } else { f32::NAN };
        }
    });
}

/// The top surface seen from straight above on a regular grid in the field frame.
#[derive(Debug, Clone)]
pub struct OrthoTop {
    /// Grid origin (cell centres at `u0 + (i + ½)·cell`), metres.
    pub u0: f64,
    /// Grid origin across, metres.
    pub v0: f64,
    /// Cell size, metres.
    pub cell: f64,
    /// Cells along u.
    pub nu: usize,
    /// Cells along v.
    pub nv: usize,
    /// Height of the top surface per cell (row-major in v), metres.
    pub top: Vec<f64>,
    /// Soil height per cell, metres.
    pub soil: Vec<f64>,
}

impl OrthoTop {
    /// The columns volume `Σ cell²·(top − soil)` over cells whose centre satisfies `inside`,
    /// litres.
    pub fn volume_l(&self, inside: impl Fn(f64, f64) -> bool) -> f64 {
        let mut sum = 0.0;
        for j in 0..self.nv {
            let v = self.v0 + (j as f64 + 0.5) * self.cell;
            let mut row = 0.0;
            for i in 0..self.nu {
                let u = self.u0 + (i as f64 + 0.5) * self.cell;
                if inside(u, v) {
                    let k = j * self.nu + i;
                    row += self.top[k] - self.soil[k];
                }
            }
            sum += row;
        }
        sum * self.cell * self.cell * 1000.0
    }

    /// The pit-free top surface: a grey-scale morphological closing (max filter, then min
    /// filter) of the top over a square of half-width `radius_m`, never below the soil.
    ///
    /// Gaps between leaves narrower than the window go deep (to lower leaves or the soil)
    /// seen straight down, but from a camera 1.7 m above, looking up to ~25° off vertical,
    /// and through a stereo matcher's ~7 px window, they are invisible: what any top-down
    /// sensor measures is the surface draped over them. Lidar canopy-height models remove
    /// the same "pits" the same way (Khosravipour et al. 2014).
    pub fn closed(&self, radius_m: f64) -> OrthoTop {
        let r = (radius_m / self.cell).round() as usize;
        let dil = filter2(&self.top, self.nu, self.nv, r, f64::max, f64::NEG_INFINITY);
        let clo = filter2(&dil, self.nu, self.nv, r, f64::min, f64::INFINITY);
        let top = clo
            .iter()
            .zip(&self.top)
            .zip(&self.soil)
            // Closing never lowers the surface; keep it exact where it did not change.
            .map(|((c, t), s)| c.max(*t).max(*s))
            .collect();
        OrthoTop {
            top,
            soil: self.soil.clone(),
            ..*self
        }
    }

    /// [`Self::difference_l`] over the cells a pair of frames can measure: the cell's centre
    /// at `self`'s top projects inside both images of the first frame's stereo pair, and at
    /// `other`'s top inside both of the second's (the right camera sits `baseline_m` along
    /// the left's +x). A camera low over a full canopy sees a narrower strip at the canopy's
    /// height than a sample's plants spread over (at 1.1 m, ±0.26 m at 0.5 m above the
    /// soil), and the right camera's view ends `f·B/z` pixels inside the left image's edge,
    /// more the nearer the leaf (234 px of 1024 at 0.5 m with a 21 cm baseline): what only
    /// one camera sees has no depth, and no pipeline can measure it from these frames.
    pub fn difference_in_view_l(
        &self,
        other: &OrthoTop,
        seen_by: [(&CameraPose, &Intrinsics); 2],
        baseline_m: f64,
    ) -> f64 {
        debug_assert_eq!((self.nu, self.nv), (other.nu, other.nv));
        let inside = |(pose, k): (&CameraPose, &Intrinsics), u: f64, v: f64, z: f64| {
            let q = pose
                .world_from_camera
                .inverse_transform_point(&Point3::new(u, v, z));
            if q.z <= 0.0 {
                return false;
            }
            let (c, r) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
            let c_right = c - k.fx * baseline_m / q.z;
            c_right >= 0.0 && r >= 0.0 && c < f64::from(k.width) && r < f64::from(k.height)
        };
        let mut sum = 0.0;
        for j in 0..self.nv {
            let v = self.v0 + (j as f64 + 0.5) * self.cell;
            for i in 0..self.nu {
                let u = self.u0 + (i as f64 + 0.5) * self.cell;
                let k = j * self.nu + i;
                if inside(seen_by[0], u, v, self.top[k]) && inside(seen_by[1], u, v, other.top[k]) {
                    sum += self.top[k] - other.top[k];
                }
            }
        }
        sum * self.cell * self.cell * 1000.0
    }

    /// `Σ cell²·(self.top − other.top)` over the grid (same grid required), litres.
    pub fn difference_l(&self, other: &OrthoTop) -> f64 {
        debug_assert_eq!((self.nu, self.nv), (other.nu, other.nv));
        let s: f64 = self.top.iter().zip(&other.top).map(|(a, b)| a - b).sum();
        s * self.cell * self.cell * 1000.0
    }
}

/// A separable square running max/min (`op`) of half-width `r` cells; edges use the
/// window clipped to the grid.
fn filter2(
    v: &[f64],
    nu: usize,
    nv: usize,
    r: usize,
    op: fn(f64, f64) -> f64,
    id: f64,
) -> Vec<f64> {
    let mut tmp = vec![id; v.len()];
    tmp.par_chunks_mut(nu).enumerate().for_each(|(j, row)| {
        let src = &v[j * nu..(j + 1) * nu];
        for (i, o) in row.iter_mut().enumerate() {
            let (a, b) = (i.saturating_sub(r), (i + r).min(nu - 1));
            *o = src[a..=b].iter().fold(id, |m, &x| op(m, x));
        }
    });
    let mut out = vec![id; v.len()];
    out.par_chunks_mut(nu).enumerate().for_each(|(j, row)| {
        let (a, b) = (j.saturating_sub(r), (j + r).min(nv - 1));
        for (i, o) in row.iter_mut().enumerate() {
            *o = (a..=b).fold(id, |m, jj| op(m, tmp[jj * nu + i]));
        }
    });
    out
}

/// Cast vertical rays over `[u_min, u_max] × [v_min, v_max]` at `cell` metres.
pub fn ortho_top(scene: &Scene, bounds: [f64; 4], cell: f64) -> OrthoTop {
    let [u0, u1, v0, v1] = bounds;
    let nu = ((u1 - u0) / cell).ceil().max(1.0) as usize;
    let nv = ((v1 - v0) / cell).ceil().max(1.0) as usize;
    const BAND: usize = 32;
    let nb = nv.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); nb];
    for (idx, l) in scene.leaves.iter().enumerate() {
        if !l.faces_up() {
            continue;
        }
        let (lo, hi) = (l.centre.y - l.a, l.centre.y + l.a);
        if hi < v0 || lo > v1 || l.centre.x + l.a < u0 || l.centre.x - l.a > u1 {
            continue;
        }
        let b0 = (((lo - v0) / cell).floor().max(0.0) as usize) / BAND;
        let b1 = ((((hi - v0) / cell).ceil().max(0.0) as usize).min(nv - 1)) / BAND;
        for bin in bins.iter_mut().take(b1 + 1).skip(b0) {
            bin.push(idx as u32);
        }
    }
    let mut top = vec![0.0; nu * nv];
    let mut soil = vec![0.0; nu * nv];
    top.par_chunks_mut(BAND * nu)
        .zip(soil.par_chunks_mut(BAND * nu))
        .enumerate()
        .for_each(|(b, (top, soil))| {
            let j0 = b * BAND;
            let rows = top.len() / nu;
            for jl in 0..rows {
                let v = v0 + ((j0 + jl) as f64 + 0.5) * cell;
                for i in 0..nu {
                    let u = u0 + (i as f64 + 0.5) * cell;
                    let h = scene.soil.height(u, v);
                    soil[jl * nu + i] = h;
                    top[jl * nu + i] = h;
                }
            }
            for &idx in &bins[b] {
                let l = &scene.leaves[idx as usize];
                let i0 = ((l.centre.x - l.a - u0) / cell).floor().max(0.0) as usize;
                let i1 = (((l.centre.x + l.a - u0) / cell).ceil().max(0.0) as usize).min(nu - 1);
                let jj0 =
                    (((l.centre.y - l.a - v0) / cell).floor().max(j0 as f64) as usize).max(j0);
                let jj1 =
                    (((l.centre.y + l.a - v0) / cell).ceil().max(0.0) as usize).min(j0 + rows - 1);
                for j in jj0..=jj1 {
                    let v = v0 + (j as f64 + 0.5) * cell;
                    for i in i0..=i1 {
                        let u = u0 + (i as f64 + 0.5) * cell;
                        if let Some(z) = l.height_at(u, v) {
                            let t = &mut top[(j - j0) * nu + i];
                            if z > *t {
                                *t = z;
                            }
                        }
                    }
                }
            }
        });
    OrthoTop {
        u0,
        v0,
        cell,
        nu,
        nv,
        top,
        soil,
    }
}
