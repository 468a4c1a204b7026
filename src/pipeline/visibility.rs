//! What each view could see: free-space tests for the subtraction of a pair taken from two
//! viewpoints (not in the report).
//!
//! # Why
//!
//! The report's pairs were taken from one viewpoint (the robot stood while the plants were
//! cut). From two viewpoints tens of centimetres apart a plant hides different ground from
//! each: a column one view could not see is *unknown*, not the ground and not the other
//! view's surface. Differencing the two top surfaces column by column then counts every
//! occlusion shadow, every gap bridged across a shadow and every surface seen at a grazing
//! angle from one side only as change. On the simulator's moving sample pairs that was a
//! removed volume 20–45 % short (the neighbours hide part of the cut plants' bare ground
//! from the "after" viewpoint) with tens of litres of opposite-signed change elsewhere, at
//! the true relative pose.
//!
//! # Method
//!
//! A change is counted where a view's ray shows it, as in free-space change detection
//! (a point of one scan that lies in the other scan's free space has changed; a point
//! hidden from the other scan is unknown). Each point is tested against a view's depth
//! image: projected into the camera (the frame's own intrinsics, the pair's transforms), it
//! is **free** when the depth measured at its pixel lies beyond it by more than
//! `tolerance_m` (the ray passed through where the point is, so nothing is there in that
//! view), **present** when the measured depth is within the tolerance, **hidden** when the
//! measured depth is nearer (something in front), **out of view** outside the image, and
//! **without depth** where its pixel has none. Then, per "before" column (see [`super::subtract`]):
//!
//! - a rise claimed by the subtraction (`Δz > tolerance`) is counted where the "before" top
//!   is free in "after" (the second view's ray passed through it), or where that pixel has
//!   no depth. Present in "after", it did not go. Hidden from "after" by something nearer,
//!   or projected outside its image, "after" could not see it: its lower column is what it
//!   saw below the top (a tall neighbour's top near the image border or behind a robot part
//!   in view projects off the image while its lower leaves and the soil are in), and the
//!   column is taken as unchanged — unless the surface it belongs to, followed inwards,
//!   is seen gone where it comes into view (the cut plant reaching past "after"'s edge).
//!   Counting every rise outside the image read the 2.0 m and 1.7 m moving pairs up to
//!   +24.6 % over (their median +8.8 to +14.3 % on two seasons); following the surface,
//!   at most +14.1 % and medians 4.2–6.1 %; at 1.1–1.4 m the medians moved by −0.2 to
//!   +2.4 points, one by 5.4 → 9.0 % (`haulm volume` on the simulator's moving samples,
//!   truth in view).
//! - a drop (`Δz < −tolerance`: "after" higher) is counted only where the "after" top is
//!   free in "before": something rose only if the first view saw through where it now is.
//!   Otherwise the "after" surface was out of the first view's sight (the side of a plant
//!   seen from one viewpoint only), and the column is taken as unchanged (`Δz = 0`).
//!   Smaller differences are the same surface and are kept as they are.
//! - a "before" top over an "after" column that "after" did not see (the cut plants'
//!   ground behind a neighbour from the second viewpoint) counts when it is free in
//!   "after": the ray that passed through it met the surface behind, whose height is that
//!   column's "after" top. Otherwise it is dropped, as without these tests.
//!
//! Measured at the simulator's true relative poses on moving sample pairs (ridged-rtk
//! seed 6, 5 pairs tuned on; ridged-rtk 7, rows-97 6 held out): the unsegmented removed
//! volume's error went from −28.5 %/−23.2 % on the worst pairs to within ±13 %; without the
//! drop rule or the behind-surface rule most of the gain is lost, and requiring every rise
//! to be free (not just not present) in "after" loses 15–30 % (a stereo view has no depth
//! at many pixels beside plants, where nothing is proven either way).
//!
//! The tolerance is the depth noise and the quantisation together: 3 mm columns and their
//! highest point, and a stereo depth error of a few millimetres at 1–2 m (the S21's
//! disparity noise of ~0.1 px at a 0.21 m baseline is ~2.5 mm at 1.7 m); 2 cm is about
//! three times their sum, and a plant is taller than that.

use nalgebra::{Isometry3, Matrix4};

use super::cloud::apply;
use super::colour;
use super::keys::round_f64;
use crate::frame::Frame;

/// What a view saw at a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seen {
    /// The ray went beyond the point: nothing there. The surface the ray met: its height in
    /// the pair's frame and its ExGR.
    Free {
        /// z of the surface the ray met, the pair's (fixed ground) frame, metres.
        z_m: f64,
        /// Its ExGR.
        exgr: f32,
    },
    /// The view saw a surface at the point.
    Present,
    /// Something nearer hides the point.
    Hidden,
    /// Outside the image or behind the camera: the view could not have seen it.
    OutOfView,
    /// In the image, without depth at its pixel (stereo finds none on many pixels beside
    /// plants): not proven either way.
    NoDepth,
}

/// One frame's depth image as seen from the pair's fixed ground frame.
pub struct View<'a> {
    frame: &'a Frame,
    camera_from_pair: Matrix4<f64>,
    pair_from_camera: Matrix4<f64>,
}

impl<'a> View<'a> {
    /// `frame`, whose camera sits at `pair_from_camera` in the pair's frame.
    pub fn new(frame: &'a Frame, pair_from_camera: &Isometry3<f64>) -> Self {
        View {
            frame,
            camera_from_pair: pair_from_camera.inverse().to_homogeneous(),
            pair_from_camera: pair_from_camera.to_homogeneous(),
        }
    }

    /// The camera's optical centre in the pair's frame.
    pub fn centre(&self) -> [f64; 3] {
        let m = &self.pair_from_camera;
        [m[(0, 3)], m[(1, 3)], m[(2, 3)]]
    }

    /// What this view saw at `p` (the pair's frame), with depth tolerance `tol_m`.
    #[inline]
    pub fn look(&self, p: [f64; 3], tol_m: f64) -> Seen {
        let c = apply(&self.camera_from_pair, p);
        if c[2].is_nan() || c[2] <= 0.0 {
            return Seen::OutOfView;
        }
        let k = &self.frame.intrinsics;
        let (w, h) = (
            self.frame.depth.width as i64,
            self.frame.depth.height as i64,
        );
        let u = round_f64(k.fx * c[0] / c[2] + k.cx);
        let v = round_f64(k.fy * c[1] / c[2] + k.cy);
        if !(u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64) {
            return Seen::OutOfView;
        }
        let (u, v) = (u as usize, v as usize);
        let i = v * w as usize + u;
        let d = f64::from(self.frame.depth.metres[i]);
        if !(d.is_finite() && d > 0.0) {
            return Seen::NoDepth;
        }
        if d > c[2] + tol_m {
            let q = [
                (u as f64 - k.cx) * d / k.fx,
                (v as f64 - k.cy) * d / k.fy,
                d,
            ];
            let rgb = &self.frame.color.rgb;
            let px = if rgb.len() >= 3 * (i + 1) {
                [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]
            } else {
                [0; 3]
            };
            Seen::Free {
                z_m: apply(&self.pair_from_camera, q)[2],
                exgr: colour::exgr(px),
            }
        } else if d < c[2] - tol_m {
            Seen::Hidden
        } else {
            Seen::Present
        }
    }
}

/// Both views of a pair, for [`super::subtract::subtract_columns`].
pub struct Visibility<'a> {
    /// The moving ("before") frame.
    pub before: View<'a>,
    /// The fixed ("after") frame.
    pub after: View<'a>,
    /// Depth tolerance, metres (see the module docs).
    pub tolerance_m: f64,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frame::{ColorImage, DepthImage, Intrinsics};

    /// A 1.0 m high camera looking straight down (optical z = −ground z) over flat ground
    /// at z = 0, with a 0.3 m tall block under pixels `cols` (depth 0.7 m there).
    pub(crate) fn view_frame(block_cols: std::ops::Range<u32>) -> (Frame, Isometry3<f64>) {
        let (w, h) = (64u32, 48u32);
        let k = Intrinsics {
            fx: 50.0,
            fy: 50.0,
            cx: 32.0,
            cy: 24.0,
            width: w,
            height: h,
            baseline_m: None,
        };
        let mut metres = vec![1.0f32; (w * h) as usize];
        for v in 0..h {
            for u in block_cols.clone() {
                metres[(v * w + u) as usize] = 0.7;
            }
        }
        let f = Frame {
            stamp_ns: 0,
            color: ColorImage {
                width: w,
                height: h,
                rgb: vec![120; (3 * w * h) as usize],
            },
            depth: DepthImage {
                width: w,
                height: h,
                metres,
            },
            intrinsics: k,
            depth_encoding: crate::frame::DepthEncoding::Float32Metres,
            position: None,
            heading: None,
        };
        // Optical (x right, y down, z forward) → ground (x, −y, −z) + 1 m up.
        let rot = nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::x_axis(),
            std::f64::consts::PI,
        );
        (
            f,
            Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 1.0), rot),
        )
    }

    #[test]
    fn free_present_hidden_and_unknown() {
        // Block under columns 40..48: ground x from (40 − 32)/50 = 0.16 m at depth 1 m.
        let (f, pose) = view_frame(40..48);
        let v = View::new(&f, &pose);
        // A point 0.2 m above open ground: the ray meets the ground behind it.
        match v.look([-0.1, 0.0, 0.2], 0.02) {
            Seen::Free { z_m, .. } => assert!(z_m.abs() < 1e-9, "{z_m}"),
            s => panic!("{s:?}"),
        }
        assert_eq!(v.look([-0.1, 0.0, 0.0], 0.02), Seen::Present);
        // Ground under the block (its top 0.3 m up at x ≈ 0.2 m): hidden.
        assert_eq!(v.look([0.2, 0.0, 0.0], 0.02), Seen::Hidden);
        assert_eq!(v.look([0.2, 0.0, 0.3], 0.02), Seen::Present);
        // Outside the image and behind the camera.
        assert_eq!(v.look([5.0, 0.0, 0.0], 0.02), Seen::OutOfView);
        assert_eq!(v.look([0.0, 0.0, 2.0], 0.02), Seen::OutOfView);
    }
}
