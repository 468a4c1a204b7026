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
}

impl Default for CloudParams {
    fn default() -> Self {
        CloudParams {
            min_depth_m: 0.2,
            max_depth_m: 20.0,
            ignore_px: Vec::new(),
        }
    }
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
    // Two passes over the rows: count the valid pixels, then write each row's points into
    // its place in the output (no per-row buffers to copy). Row order, so the cloud is the
    // same for any thread count.
    let counts: Vec<usize> = frame
        .depth
        .metres
        .par_chunks(w.max(1))
        .enumerate()
        .map(|(v, row)| {
            row.iter()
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
            let depth_row = &frame.depth.metres[v * w..(v + 1) * w];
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
