//! A pair's initial transform and prior from the frames' own GNSS (not in the report).
//!
//! # Method
//!
//! A frame that carries a GNSS position and a heading places its ground frame in ENU
//! ([`crate::geo::GroundPose`]; both in a local frame at the "after" frame's position). The
//! "before" frame's pose expressed in the "after" frame's is the initial transform, and its
//! uncertainty the prior: horizontally the two fixes' σ combined (`√(σ_b² + σ_a²)`: fixes
//! minutes apart are correlated, so this is conservative), in yaw the two headings' σ
//! combined. The antenna is taken to sit on the camera: a lever arm moves both frames alike
//! while the heading does not change, which is how a robot records a sample. Without a
//! position on either frame the transform is the identity with no horizontal prior; without
//! a heading on either (a robot that stood still all bag long) the yaw difference is taken as
//! zero — the same robot facing the same way — with no yaw prior.
//!
//! A track's heading is the direction the robot *moved*, and a robot reverses as readily as
//! it drives on: repositioning for the "after" frame of a sample, it often backs up. The
//! camera faces the same way, but the track points the other. Between the frames of one
//! sample the robot does not turn round, so when either heading is only `poor` (a short or
//! irregular track, as manoeuvring gives) and the two differ by more than 90°, the
//! "after" heading is taken on the "before" one's branch (+180°), and the note says so.
//! Two `good` headings are kept as they are: a robot that drove off, turned at the bed end
//! and came back faces the other way.
//!
//! A track's heading is also the direction the *antenna* moved, not the way the body
//! points: a robot steers to hold its row and repositions for a sample's "after" frame, and
//! its body turns from its course by those corrections, which fixes tens of centimetres
//! apart cannot resolve. Each heading therefore carries [`BODY_YAW_SIGMA_RAD`] beside the
//! track's own σ; without it a pair whose robot turned by a degree or two had its yaw held
//! to the track against a geometry that saw the turn.
//!
//! Both frames are levelled on their own ground plane, so z, roll and pitch always carry the
//! ground planes' prior ([`PosePrior::levelled`]).

use nalgebra::Isometry3;

use super::Guess;

/// How far a robot's body may point from the course its GNSS track gives, one frame, 1σ:
/// a degree, what a row-following robot's steering holds (see the module docs).
pub const BODY_YAW_SIGMA_RAD: f64 = 0.017_453_292_519_943_295;
use super::observe::{PosePrior, Source};
use crate::frame::{Frame, HeadingQuality};
use crate::geo::{GroundPose, LocalFrame, wrap_angle};

/// The guess for aligning `before` onto `after` from their GNSS, and a note saying what it
/// used.
pub fn pair_guess(before: &Frame, after: &Frame, texture: bool) -> (Guess, String) {
    let mut prior = PosePrior::levelled();
    let (Some(pb), Some(pa)) = (before.position, after.position) else {
        let g = Guess {
            init: Isometry3::identity(),
            prior,
            texture,
        };
        return (g, "no GNSS in one of the frames: from the identity".into());
    };
    let field = LocalFrame::new(pa.lat_deg, pa.lon_deg, pa.alt_m);
    let heading = |f: &Frame| {
        f.heading
            .filter(|h| h.quality != HeadingQuality::Unknown && h.yaw_rad.is_finite())
    };
    let (hb, ha) = (heading(before), heading(after));
    let (yb, mut ya, yaw_sigma) = match (hb, ha) {
        (Some(b), Some(a)) => {
            let body = BODY_YAW_SIGMA_RAD * std::f64::consts::SQRT_2;
            (
                b.yaw_rad,
                a.yaw_rad,
                b.sigma_rad.hypot(a.sigma_rad).hypot(body),
            )
        }
        (Some(b), None) => (b.yaw_rad, b.yaw_rad, f64::INFINITY),
        (None, Some(a)) => (a.yaw_rad, a.yaw_rad, f64::INFINITY),
        // No direction at all: any common yaw places the offset in the same ground frame
        // orientation; the offset's direction is then unknown, so only its length is used
        // via the horizontal prior being wide.
        (None, None) => (0.0, 0.0, f64::INFINITY),
    };
    let mut reversed = false;
    if let (Some(b), Some(a)) = (hb, ha)
        && (b.quality == HeadingQuality::Poor || a.quality == HeadingQuality::Poor)
        && wrap_angle(ya - yb).abs() > std::f64::consts::FRAC_PI_2
    {
        ya = wrap_angle(ya + std::f64::consts::PI);
        reversed = true;
    }
    let pose = |p: &crate::frame::GeoPosition, yaw: f64| {
        let [east_m, north_m] = field.to_en(p.lat_deg, p.lon_deg);
        GroundPose {
            east_m,
            north_m,
            yaw_rad: yaw,
        }
    };
    let (gb, ga) = (pose(&pb, yb), pose(&pa, ya));
    let init = if hb.is_none() && ha.is_none() {
        Isometry3::identity()
    } else {
        gb.into_frame_of(&ga)
    };
    let xy = pb.horizontal_sigma_m.hypot(pa.horizontal_sigma_m);
    let mut note = String::new();
    if xy.is_finite() && (hb.is_some() || ha.is_some()) {
        prior = prior.with_xy(xy, Source::Gnss);
        note.push_str(&format!(
            "GNSS offset ({:+.3}, {:+.3}) m, σ {:.0} mm",
            init.translation.vector.x,
            init.translation.vector.y,
            1e3 * xy
        ));
    } else {
        note.push_str("GNSS without a heading or σ: horizontal offset not used");
    }
    if reversed {
        note.push_str(
            "; the after frame's track points against the before frame's (a poor heading): \
             the robot reversed, and faces the same way",
        );
    }
    if yaw_sigma.is_finite() {
        prior = prior.with_yaw(yaw_sigma.max(1e-4), Source::Gnss);
    }
    (
        Guess {
            init,
            prior,
            texture,
        },
        note,
    )
}

/// The camera's horizontal displacement between a pair's frames by GNSS and its σ, when
/// the guess has a GNSS horizontal prior.
pub fn moved(guess: &Guess) -> Option<(f64, f64)> {
    let axes = &guess.prior.axes;
    (axes[0].source == Source::Gnss && axes[0].sigma.is_finite()).then(|| {
        let t = guess.init.translation.vector;
        (t.x.hypot(t.y), axes[0].sigma.max(axes[1].sigma))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{ColorImage, DepthEncoding, DepthImage, GeoPosition, Heading, Intrinsics};

    /// A frame whose camera is at `en` (metres from a field origin) with a track heading.
    fn at(field: &LocalFrame, en: [f64; 2], yaw_deg: f64, quality: HeadingQuality) -> Frame {
        let (lat_deg, lon_deg, alt_m) = field.to_wgs84(en[0], en[1], 0.0);
        Frame {
            stamp_ns: 0,
            color: ColorImage {
                width: 1,
                height: 1,
                rgb: vec![0; 3],
            },
            depth: DepthImage {
                width: 1,
                height: 1,
                metres: vec![1.7],
            },
            intrinsics: Intrinsics::report_s21(),
            depth_encoding: DepthEncoding::Float32Metres,
            position: Some(GeoPosition {
                lat_deg,
                lon_deg,
                alt_m,
                horizontal_sigma_m: 0.015,
            }),
            heading: Some(Heading {
                yaw_rad: yaw_deg.to_radians(),
                sigma_rad: match quality {
                    HeadingQuality::Good => 0.01,
                    _ => 1.1,
                },
                quality,
            }),
        }
    }

    /// Rows at 31°: the robot faces along them for both frames and stands 0.49 m further on
    /// for "before" (the S10 pair of the ridged-rtk preset, seed 5).
    fn pair(after_yaw_deg: f64, q: HeadingQuality) -> (Guess, String) {
        let field = LocalFrame::new(55.3264, 11.3916, 45.0);
        let (s, c) = 31f64.to_radians().sin_cos();
        let before = at(&field, [3.0 + 0.49 * c, 5.0 + 0.49 * s], 31.0, q);
        let after = at(&field, [3.0, 5.0], after_yaw_deg, q);
        pair_guess(&before, &after, false)
    }

    #[test]
    fn a_robot_that_reversed_for_the_after_frame_still_faces_the_same_way() {
        let (g, note) = pair(211.0, HeadingQuality::Poor);
        let t = g.init.translation.vector;
        assert!(g.init.rotation.angle() < 1e-6, "{:?}", g.init.rotation);
        assert!(t.x.abs() < 1e-3 && (t.y - 0.49).abs() < 1e-3, "{t:?}");
        assert!(note.contains("reversed"), "{note}");
        // Driving forward both times the headings agree and nothing is folded.
        let (g, note) = pair(33.0, HeadingQuality::Poor);
        assert!((g.init.rotation.angle() - 2f64.to_radians()).abs() < 1e-6);
        assert!(!note.contains("reversed"), "{note}");
    }

    #[test]
    fn two_good_headings_half_a_turn_apart_are_a_robot_that_turned_round() {
        let (g, note) = pair(211.0, HeadingQuality::Good);
        assert!((g.init.rotation.angle() - std::f64::consts::PI).abs() < 1e-6);
        assert!((g.init.translation.vector.y + 0.49).abs() < 1e-3);
        assert!(!note.contains("reversed"), "{note}");
    }

    #[test]
    fn the_yaw_prior_carries_the_body_turning_from_its_course() {
        // Two good headings of 0.01 rad each: the tracks alone would hold the yaw to
        // 0.81°, but each body may point a degree off its course.
        let (g, _) = pair(31.0, HeadingQuality::Good);
        let yaw = g.prior.axes[5];
        assert_eq!(yaw.source, Source::Gnss);
        let want = 0.01f64
            .hypot(0.01)
            .hypot(BODY_YAW_SIGMA_RAD * std::f64::consts::SQRT_2);
        assert!(
            (yaw.sigma - want).abs() < 1e-12,
            "{} against {want}",
            yaw.sigma
        );
        assert!((yaw.sigma.to_degrees() - 1.63).abs() < 0.01);
    }
}
