//! The initial scan → reference transform from GNSS, and plot geometry in a reference's
//! ground frame.
//!
//! # Method
//!
//! Both frames are levelled by their own ground-plane fit (section 3.1.1), so their ground
//! frames differ by a rotation about z and a translation in xy only. With each frame's
//! [`GroundPose`] (camera ENU position and direction of travel, see [`crate::geo`] for the
//! mounting convention), a point p in the scan's ground frame lies at
//! `E_s + M(ψ_s)·p` in ENU, where `M(ψ) = R(ψ − π/2)` (y forward, x right); in the
//! reference's ground frame it is therefore
//!
//! ```text
//! p_ref = R(ψ_s − ψ_r)·p + R(π/2 − ψ_r)·(E_s − E_r)
//! ```
//!
//! which is the ICP's initial guess (section 3.2.1: moving = scan, fixed = reference). The
//! ICP then refines it on soil points. GNSS error (a few cm with RTK, metres without) and
//! heading error (a degree is 2.6 cm at the 1.5 m edge of a view) are what the ICP corrects.
//!
//! Plot polygons come in ENU and are mapped into the reference's ground frame with
//! [`GroundPose::from_en`]; the change cloud's xy live there.
//!
//! # Failure modes
//!
//! A frame without a GNSS position or heading has no initial transform
//! ([`ground_pose`] returns `None`); the estimate rejects it with that reason.

use nalgebra::Isometry3;

use crate::geo::{GroundPose, LocalFrame};

/// The ground pose of a frame from its WGS84 position and heading, in a field's local frame.
/// `mount_yaw_rad` is the fixed yaw of the camera's image-up direction from the direction of
/// travel (0 for the S21 on Robotti). `None` when either input is not finite.
pub fn ground_pose(
    field: &LocalFrame,
    lat_deg: f64,
    lon_deg: f64,
    heading_rad: f64,
    mount_yaw_rad: f64,
) -> Option<GroundPose> {
    if !(lat_deg.is_finite() && lon_deg.is_finite() && heading_rad.is_finite()) {
        return None;
    }
    let [east_m, north_m] = field.to_en(lat_deg, lon_deg);
    Some(GroundPose {
        east_m,
        north_m,
        yaw_rad: heading_rad + mount_yaw_rad,
    })
}

/// `reference_from_scan`: maps scan ground-frame points into the reference's ground frame.
pub fn reference_from_scan(scan: &GroundPose, reference: &GroundPose) -> Isometry3<f64> {
    scan.into_frame_of(reference)
}

/// A polygon (ENU, metres) in a frame's ground frame.
pub fn polygon_in_ground(polygon_en: &[[f64; 2]], pose: &GroundPose) -> Vec<[f64; 2]> {
    polygon_en
        .iter()
        .map(|&[e, n]| pose.from_en(e, n))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn transform_agrees_with_going_through_enu() {
        let scan = GroundPose {
            east_m: 103.2,
            north_m: 48.7,
            yaw_rad: 0.3,
        };
        let reference = GroundPose {
            east_m: 102.5,
            north_m: 49.9,
            yaw_rad: 0.3 + PI, // driven the other way
        };
        let t = reference_from_scan(&scan, &reference);
        for &(x, y, z) in &[(0.0, 0.0, 0.0), (1.2, -0.4, 0.3), (-1.5, 0.8, 0.05)] {
            let got = t * Point3::new(x, y, z);
            let [e, n] = scan.to_en(x, y);
            let want = reference.from_en(e, n);
            assert!((got.x - want[0]).abs() < 1e-12, "{} vs {}", got.x, want[0]);
            assert!((got.y - want[1]).abs() < 1e-12, "{} vs {}", got.y, want[1]);
            assert!((got.z - z).abs() < 1e-12, "heights are kept");
        }
    }

    #[test]
    fn same_pose_is_identity_and_offsets_follow_heading() {
        let p = GroundPose {
            east_m: 5.0,
            north_m: 7.0,
            yaw_rad: FRAC_PI_2,
        };
        let t = reference_from_scan(&p, &p);
        assert!((t.to_homogeneous() - nalgebra::Matrix4::identity()).norm() < 1e-12);
        // Heading north: a scan 1 m further north is 1 m forward (+y) of the reference.
        let ahead = GroundPose { north_m: 8.0, ..p };
        let t = reference_from_scan(&ahead, &p);
        assert!((t.translation.vector - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        // A scan 1 m east is 1 m to the right (+x).
        let right = GroundPose { east_m: 6.0, ..p };
        let t = reference_from_scan(&right, &p);
        assert!((t.translation.vector - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn ground_pose_from_wgs84_and_bad_input() {
        let f = LocalFrame::new(55.3264, 11.3916, 40.0);
        let (lat, lon, _) = f.to_wgs84(12.0, -3.0, 0.0);
        let p = ground_pose(&f, lat, lon, 1.0, 0.1).unwrap();
        assert!((p.east_m - 12.0).abs() < 1e-3 && (p.north_m + 3.0).abs() < 1e-3);
        assert!((p.yaw_rad - 1.1).abs() < 1e-15);
        assert!(ground_pose(&f, f64::NAN, lon, 1.0, 0.0).is_none());
        assert!(ground_pose(&f, lat, lon, f64::NAN, 0.0).is_none());
    }

    #[test]
    fn polygon_tests_area_and_containment() {
        // A 3 m × 2 m plot, rotated 30°, given in ENU; seen from a camera at its centre
        // heading along its long side it is the axis-aligned box x ∈ ±1, y ∈ ±1.5.
        let yaw = 30f64.to_radians();
        let pose = GroundPose {
            east_m: 50.0,
            north_m: 20.0,
            yaw_rad: yaw,
        };
        use crate::geo::polygon::{area, bounds};
        let contains = |g: &[[f64; 2]], x, y| crate::geo::polygon::contains(g, [x, y]);
        let corners = [[-1.0, -1.5], [1.0, -1.5], [1.0, 1.5], [-1.0, 1.5]];
        let en: Vec<[f64; 2]> = corners.iter().map(|&[x, y]| pose.to_en(x, y)).collect();
        assert!((area(&en) - 6.0).abs() < 1e-9);
        let g = polygon_in_ground(&en, &pose);
        for (a, b) in g.iter().zip(corners.iter()) {
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        assert!(contains(&g, 0.0, 0.0));
        assert!(contains(&g, 0.99, 1.49));
        assert!(!contains(&g, 1.01, 0.0));
        assert!(!contains(&g, 0.0, -1.51));
        assert!(
            !contains(&g[..2], 0.0, 0.0),
            "degenerate polygon contains nothing"
        );
        assert_eq!(
            bounds(&g).map(|v| (v * 1e6).round() / 1e6),
            [-1.0, -1.5, 1.0, 1.5]
        );
    }
}
