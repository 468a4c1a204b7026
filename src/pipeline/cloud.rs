//! Depth image → coloured point cloud (report section 3.1, Eq. 1–3).
//!
//! Pinhole back-projection without distortion (the S21 depth is computed on rectified
//! images): `p = ((u − c_x)·D/f_x, (v − c_y)·D/f_y, D)` in the camera's optical frame (x right,
//! y down, z forward/down to the ground), metres. The intrinsics are the frame's own
//! (`camera_info`); the report's manufacturer values are [`crate::frame::Intrinsics::report_s21`].
//! Colour comes from the registered left image at the same pixel, and ExGR (Eq. 6) is
//! computed once per point here so every later stage reads it.
//!
//! Failure modes: mismatched image sizes or unusable intrinsics are an error; invalid depths
//! (NaN, ≤ 0, outside `[min_depth_m, max_depth_m]`) are dropped and counted in [`CloudStats`].
//!
//! *Decision* — stereo occlusions (not in the report). A stereo matcher's left–right check
//! leaves no depth where the right camera's view of the surface is blocked by something
//! nearer: a run of pixels just left of each near edge (the right camera sits at +x), of
//! width `f·B·(1/z_near − 1/z_far)`. The left camera sees that surface; it is the far
//! side's, and standard stereo hole filling gives it the background's depth (Hirschmüller
//! 2008, section 3.5: occluded pixels take the lower disparity). haulm fills a run only
//! when the geometry says it is an occlusion: a valid far pixel on its left, a valid near
//! one on its right, and a length within that width plus `occlusion_edge_px` (the pixels
//! a matcher also loses at the edge). In the ground frame the shadow is `B·Δz/z_near`
//! wide, so it grows as the camera comes down: at 1.1 m over a canopy 0.6 m tall, 0.3 m
//! of leaf layers leave 13 cm shadows on the lower leaves, which without filling are lost
//! from the plant's columns (−17 % on the simulator's destructive samples at 1.1 m). The
//! baseline is the bag's (the right camera's `P`); a bag without one (a time-of-flight
//! camera, as on BoniRob) has no such shadows and is left as it is.
//!
//! It is off by default. Measured through `haulm volume` on the simulator's destructive
//! samples (each sample pair against its truth in view, three presets): it brings pairs taken from
//! one viewpoint closer to their truth (camera at 1.1 m, median |error| 18.5 → 13.2 % and
//! 19.0 → 13.2 % on two seeds; at 1.4 m 9.7 → 7.2 % and 8.6 → 5.6 %; at 1.7 m 3.1 → 1.5 %),
//! but on pairs from two viewpoints the filled columns enter the free-space tests of
//! [`super::visibility`] as if measured, and the neighbours' parallax they carry adds
//! 4–10 % to 1.7 m moving pairs (median 5.3 → 15.2 % on ridged-rtk seed 6). Treating a
//! filled "after" column as unseen there took the one-viewpoint gain back with it. Until
//! the tests can weigh inferred depth, `fill_occlusions = true` is for pairs from one
//! standing viewpoint.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::colour;
use crate::frame::Frame;
use crate::{Error, Result};

/// Back-projection parameters (section 3.1). The report keeps every finite depth; these
/// bounds only reject values the S21 cannot measure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CloudParams {
    /// Smallest accepted depth D (Eq. 3), metres. Default 0.2 (below the S21's minimum range).
    pub min_depth_m: f64,
    /// Largest accepted depth D (Eq. 3), metres. Default 20 (far beyond the ground at 1.7 m).
    pub max_depth_m: f64,
    /// Pixel rectangles `[u0, v0, u1, v1]` (inclusive, colour-image pixels) that never hold
    /// the field: the robot's own wheels, frame or booms where the data cannot tell them
    /// (a part that moves, or a single frame). Not in the report. Default none; static parts
    /// are also found in the data ([`super::mask`]).
    pub ignore_px: Vec<[u32; 4]>,
    /// Give stereo occlusion runs the far side's depth (module docs; not in the report).
    /// Default false: see the module docs for what it gains and costs.
    pub fill_occlusions: bool,
    /// Pixels beyond the occlusion's geometric width a run may have: the matcher's window
    /// also loses a pixel or two at the near edge. Default 2.
    pub occlusion_edge_px: u32,
}

impl Default for CloudParams {
    fn default() -> Self {
        CloudParams {
            min_depth_m: 0.2,
            max_depth_m: 20.0,
            ignore_px: Vec::new(),
            fill_occlusions: false,
            occlusion_edge_px: 2,
        }
    }
}

/// One depth row with its stereo occlusion runs filled (module docs), or `None` when it has
/// none. `fb` is `f_x·B` in pixel·metres; `valid` says which depths count.
fn fill_occlusion_row(
    row: &[f32],
    fb: f64,
    edge_px: u32,
    valid: impl Fn(f32) -> bool,
) -> Option<Vec<f32>> {
    let mut out: Option<Vec<f32>> = None;
    let mut u = 0;
    while u < row.len() {
        if valid(row[u]) {
            u += 1;
            continue;
        }
        let start = u;
        while u < row.len() && !valid(row[u]) {
            u += 1;
        }
        // The run [start, u): bounded on both sides, far on the left, near on the right.
        if start == 0 || u == row.len() {
            continue;
        }
        let (far, near) = (f64::from(row[start - 1]), f64::from(row[u]));
        if far <= near {
            continue;
        }
        let width = fb * (1.0 / near - 1.0 / far) + f64::from(edge_px);
        if ((u - start) as f64) <= width {
            let o = out.get_or_insert_with(|| row.to_vec());
            o[start..u].fill(row[start - 1]);
        }
    }
    out
}

/// A coloured point cloud; the three vectors have equal length.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// Positions, metres (camera frame after [`back_project`], ground frame after `prepare`).
    pub xyz: Vec<[f64; 3]>,
    /// Colour from the registered left image.
    pub rgb: Vec<[u8; 3]>,
    /// ExGR (Eq. 6) of `rgb`.
    pub exgr: Vec<f32>,
}

impl Cloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }
    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
    /// Apply a rigid transform to every point.
    pub fn transform(&mut self, iso: &nalgebra::Isometry3<f64>) {
        let m = iso.to_homogeneous();
        self.xyz.par_iter_mut().for_each(|p| *p = apply(&m, *p));
    }
}

/// `m · [p; 1]` for a homogeneous rigid transform.
#[inline]
pub fn apply(m: &nalgebra::Matrix4<f64>, p: [f64; 3]) -> [f64; 3] {
    [
        m[(0, 0)] * p[0] + m[(0, 1)] * p[1] + m[(0, 2)] * p[2] + m[(0, 3)],
        m[(1, 0)] * p[0] + m[(1, 1)] * p[1] + m[(1, 2)] * p[2] + m[(1, 3)],
        m[(2, 0)] * p[0] + m[(2, 1)] * p[1] + m[(2, 2)] * p[2] + m[(2, 3)],
    ]
}

/// What back-projection kept and dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CloudStats {
    /// Pixels in the depth image.
    pub pixels: usize,
    /// Points kept.
    pub points: usize,
    /// Pixels without a usable depth (NaN, ≤ 0 or outside the bounds).
    pub invalid_depth: usize,
}

/// Eq. (1)–(3): back-project every valid depth pixel of `frame`, coloured from its image.
pub fn back_project(frame: &Frame, p: &CloudParams) -> Result<(Cloud, CloudStats)> {
    back_project_masked(frame, p, None)
}

/// [`back_project`], dropping the pixels `mask` marks (and those of
/// [`CloudParams::ignore_px`]); they count as invalid depth.
pub fn back_project_masked(
    frame: &Frame,
    p: &CloudParams,
    mask: Option<&super::mask::PixelMask>,
) -> Result<(Cloud, CloudStats)> {
    let k = &frame.intrinsics;
    if !k.is_usable() {
        return Err(Error::Pipeline(format!("unusable intrinsics {k:?}")));
    }
    let (w, h) = (frame.depth.width as usize, frame.depth.height as usize);
    if frame.depth.metres.len() != w * h {
        return Err(Error::Pipeline(format!(
            "depth image holds {} values, expected {w}×{h}",
            frame.depth.metres.len()
        )));
    }
    if frame.color.width as usize != w
        || frame.color.height as usize != h
        || frame.color.rgb.len() != 3 * w * h
    {
        return Err(Error::Pipeline(format!(
            "colour image {}×{} does not match depth {w}×{h}",
            frame.color.width, frame.color.height
        )));
    }
    let (min_d, max_d) = (p.min_depth_m, p.max_depth_m);
    let valid = |d: f32| {
        let d = f64::from(d);
        // NaN fails both comparisons.
        d >= min_d && d <= max_d
    };
    let own;
    let mask: Option<&[bool]> = if p.ignore_px.is_empty() {
        mask.filter(|m| m.width == w && m.height == h)
            .map(|m| &m.ignore[..])
    } else {
        let mut m = match mask.filter(|m| m.width == w && m.height == h) {
            Some(m) => m.clone(),
            None => super::mask::PixelMask::empty(w, h),
        };
        m.add_rects(&p.ignore_px);
        own = m;
        Some(&own.ignore[..])
    };
    let kept = |v: usize, u: usize, d: f32| valid(d) && mask.is_none_or(|m| !m[v * w + u]);
    // Rows with an occlusion filled get their own copy; the others are read in place.
    let fb = k
        .baseline_m
        .filter(|b| p.fill_occlusions && *b > 0.0)
        .map(|b| k.fx * b);
    let filled: Vec<Option<Vec<f32>>> = match fb {
        Some(fb) => frame
            .depth
            .metres
            .par_chunks(w.max(1))
            .map(|row| fill_occlusion_row(row, fb, p.occlusion_edge_px, valid))
            .collect(),
        None => Vec::new(),
    };
    let depth_row = |v: usize| -> &[f32] {
        match filled.get(v) {
            Some(Some(r)) => r,
            _ => &frame.depth.metres[v * w..(v + 1) * w],
        }
    };
    // Two passes over the rows: count the valid pixels, then write each row's points into
    // its place in the output (no per-row buffers to copy). Row order, so the cloud is the
    // same for any thread count.
    let counts: Vec<usize> = (0..h)
        .into_par_iter()
        .map(|v| {
            depth_row(v)
                .iter()
                .enumerate()
                .filter(|&(u, &d)| kept(v, u, d))
                .count()
        })
        .collect();
    let n: usize = counts.iter().sum();
    let mut cloud = Cloud {
        xyz: vec![[0.0; 3]; n],
        rgb: vec![[0; 3]; n],
        exgr: vec![0.0; n],
    };
    let mut parts = Vec::with_capacity(h);
    {
        let (mut xyz, mut rgb, mut exgr) =
            (&mut cloud.xyz[..], &mut cloud.rgb[..], &mut cloud.exgr[..]);
        for &len in &counts {
            let (x1, x2) = xyz.split_at_mut(len);
            let (c1, c2) = rgb.split_at_mut(len);
            let (e1, e2) = exgr.split_at_mut(len);
            parts.push((x1, c1, e1));
            (xyz, rgb, exgr) = (x2, c2, e2);
        }
    }
    parts
        .into_par_iter()
        .enumerate()
        .for_each(|(v, (xyz, rgb, exgr))| {
            let y_ray = (v as f64 - k.cy) / k.fy;
            let depth_row = depth_row(v);
            let rgb_row = &frame.color.rgb[3 * v * w..3 * (v + 1) * w];
            let mut o = 0;
            for (u, &d) in depth_row.iter().enumerate() {
                if !kept(v, u, d) {
                    continue;
                }
                let d = f64::from(d);
                let x = (u as f64 - k.cx) * d / k.fx; // Eq. (1)
                let y = y_ray * d; // Eq. (2)
                xyz[o] = [x, y, d]; // Eq. (3)
                let c = [rgb_row[3 * u], rgb_row[3 * u + 1], rgb_row[3 * u + 2]];
                rgb[o] = c;
                exgr[o] = colour::exgr(c);
                o += 1;
            }
        });
    let stats = CloudStats {
        pixels: w * h,
        points: n,
        invalid_depth: w * h - n,
    };
    Ok((cloud, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{ColorImage, DepthEncoding, DepthImage, Intrinsics};

    fn frame(depth: Vec<f32>, w: u32, h: u32) -> Frame {
        Frame {
            stamp_ns: 0,
            color: ColorImage {
                width: w,
                height: h,
                rgb: vec![100; (3 * w * h) as usize],
            },
            depth: DepthImage {
                width: w,
                height: h,
                metres: depth,
            },
            intrinsics: Intrinsics {
                fx: 500.0,
                fy: 400.0,
                cx: 1.5,
                cy: 0.5,
                width: w,
                height: h,
                baseline_m: None,
            },
            depth_encoding: DepthEncoding::Float32Metres,
            position: None,
            heading: None,
        }
    }

    #[test]
    fn back_projection_follows_eq_1_to_3_and_drops_invalid() {
        let f = frame(vec![2.0, f32::NAN, 1.0, 0.0, 1.5, 1.5, 30.0, 1.0], 4, 2);
        let (c, s) = back_project(&f, &CloudParams::default()).unwrap();
        assert_eq!(s.pixels, 8);
        assert_eq!(s.invalid_depth, 3, "NaN, 0 and 30 m dropped");
        assert_eq!(c.len(), 5);
        // pixel (0,0), D=2: x = (0-1.5)*2/500, y = (0-0.5)*2/400
        assert!((c.xyz[0][0] + 0.006).abs() < 1e-12);
        assert!((c.xyz[0][1] + 0.0025).abs() < 1e-12);
        assert_eq!(c.xyz[0][2], 2.0);
        // pixel (3,1), D=1: x = 1.5/500, y = 0.5/400
        let last = c.xyz[4];
        assert!((last[0] - 0.003).abs() < 1e-12 && (last[1] - 0.00125).abs() < 1e-12);
    }

    /// A row over soil at 1.7 m with a leaf at 1.2 m from column 60 on, and the run a
    /// left–right check leaves left of the leaf: `f·B·(1/1.2 − 1/1.7)` = 28.7 px at
    /// f = 560, B = 0.21 (28 px missing here).
    fn occluded_row() -> Vec<f32> {
        let mut row = vec![1.7f32; 100];
        row[60..].fill(1.2);
        row[32..60].fill(f32::NAN);
        row
    }

    #[test]
    fn a_stereo_occlusion_takes_the_far_sides_depth_and_nothing_else_is_filled() {
        let ok = |d: f32| d.is_finite() && d > 0.0;
        let fb = 560.0 * 0.21;
        let filled = fill_occlusion_row(&occluded_row(), fb, 2, ok).expect("an occlusion");
        assert!(
            filled[32..60].iter().all(|&d| d == 1.7),
            "{:?}",
            &filled[30..62]
        );
        assert_eq!(filled[60], 1.2);
        // The same run right of a near surface is not an occlusion of a right camera.
        let mut mirrored = occluded_row();
        mirrored.reverse();
        assert!(fill_occlusion_row(&mirrored, fb, 2, ok).is_none());
        // Longer than the geometry allows (40 px against 28.7 + 2): a hole of another kind.
        let mut long = occluded_row();
        long[20..60].fill(f32::NAN);
        assert!(fill_occlusion_row(&long, fb, 2, ok).is_none());
        // Open at the image edge: nothing on the far side to take.
        let mut edge = occluded_row();
        edge[..60].fill(f32::NAN);
        assert!(fill_occlusion_row(&edge, fb, 2, ok).is_none());
        // Between two surfaces at one depth (a dark patch on the soil): not an occlusion.
        let mut flat = vec![1.7f32; 100];
        flat[40..45].fill(f32::NAN);
        assert!(fill_occlusion_row(&flat, fb, 2, ok).is_none());
    }

    #[test]
    fn occlusions_are_filled_only_where_the_bag_gives_a_stereo_baseline() {
        let row = occluded_row();
        let mut f = frame(row.repeat(2), 100, 2);
        f.intrinsics.fx = 560.0;
        let p = CloudParams {
            fill_occlusions: true,
            ..CloudParams::default()
        };
        let (_, without) = back_project(&f, &p).unwrap();
        assert_eq!(
            without.invalid_depth,
            2 * 28,
            "no baseline: a time-of-flight camera"
        );
        f.intrinsics.baseline_m = Some(0.21);
        let (c, with) = back_project(&f, &p).unwrap();
        assert_eq!(with.invalid_depth, 0);
        // The filled pixels are on the soil, where the left camera's rays meet it.
        let soil = f64::from(1.7f32);
        let x_at = |u: f64| (u - f.intrinsics.cx) * soil / 560.0;
        assert!(
            c.xyz
                .iter()
                .any(|q| q[2] == soil && (q[0] - x_at(45.0)).abs() < 1e-9)
        );
        let default = CloudParams::default();
        assert_eq!(back_project(&f, &default).unwrap().1.invalid_depth, 2 * 28);
    }

    #[test]
    fn mismatched_images_are_an_error() {
        let mut f = frame(vec![1.0; 8], 4, 2);
        f.color.width = 3;
        assert!(back_project(&f, &CloudParams::default()).is_err());
        let mut g = frame(vec![1.0; 7], 4, 2);
        g.depth.metres.pop();
        assert!(back_project(&g, &CloudParams::default()).is_err());
    }
}
