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
//! Both frames are levelled on their own ground plane, so z, roll and pitch always carry the
//! ground planes' prior ([`PosePrior::levelled`]).

use nalgebra::Isometry3;

use super::Guess;
use super::observe::{PosePrior, Source};
use crate::frame::{Frame, HeadingQuality};
use crate::geo::{GroundPose, LocalFrame};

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
    let (yb, ya, yaw_sigma) = match (hb, ha) {
        (Some(b), Some(a)) => (b.yaw_rad, a.yaw_rad, b.sigma_rad.hypot(a.sigma_rad)),
        (Some(b), None) => (b.yaw_rad, b.yaw_rad, f64::INFINITY),
        (None, Some(a)) => (a.yaw_rad, a.yaw_rad, f64::INFINITY),
        // No direction at all: any common yaw places the offset in the same ground frame
        // orientation; the offset's direction is then unknown, so only its length is used
        // via the horizontal prior being wide.
        (None, None) => (0.0, 0.0, f64::INFINITY),
    };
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
