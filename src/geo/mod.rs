//! Georeferencing: WGS84 ↔ a local metric frame, and where a camera's ground frame lies in it.
//!
//! # Frames
//!
//! - **WGS84**: latitude/longitude in degrees, altitude in metres (GeoJSON order is lon, lat).
//! - **ENU**: a local east-north-up tangent plane at a field origin, metres. Exact through
//!   ECEF, so polygons and positions hundreds of metres from the origin stay at millimetre
//!   accuracy (a plane in degrees would not: a degree of longitude is not a degree of latitude).
//! - **Ground frame of a frame** (section 3.1.1): the camera cloud after the plane fit, z up,
//!   origin on the ground under the camera. The report's fixed 180° rotations about y and z
//!   map camera (x right, y down, z forward) to ground (x right, y *up the image*, z up).
//!
//! # Mounting convention
//!
//! The S21 looks straight down with the top of its image toward the robot's direction of
//! travel. So in a frame's ground frame, +y points along the heading and +x to the robot's
//! right. [`GroundPose`] turns ground-frame xy into ENU given the camera's ENU position and
//! heading; a mount that differs is a fixed yaw offset (`mount_yaw_rad`).

pub mod geojson;
pub mod gpkg;
pub mod planting;
pub mod polygon;

pub use planting::PlantSpacing;

use serde::{Deserialize, Serialize};

/// An angle wrapped to (−π, π], radians.
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

/// WGS84 semi-major axis, metres.
const WGS84_A: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_141_33e-3;

/// A local ENU tangent frame anchored at a WGS84 origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalFrame {
    /// Origin latitude, degrees.
    pub lat0_deg: f64,
    /// Origin longitude, degrees.
    pub lon0_deg: f64,
    /// Origin ellipsoidal height, metres.
    pub alt0_m: f64,
}

fn ecef(lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
    let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
    let n = WGS84_A / (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
    [
        (n + alt_m) * lat.cos() * lon.cos(),
        (n + alt_m) * lat.cos() * lon.sin(),
        (n * (1.0 - WGS84_E2) + alt_m) * lat.sin(),
    ]
}

impl LocalFrame {
    /// A frame anchored at this origin.
    pub fn new(lat0_deg: f64, lon0_deg: f64, alt0_m: f64) -> Self {
        LocalFrame {
            lat0_deg,
            lon0_deg,
            alt0_m,
        }
    }

    /// WGS84 → ENU metres (east, north, up).
    pub fn to_enu(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> [f64; 3] {
        let o = ecef(self.lat0_deg, self.lon0_deg, self.alt0_m);
        let p = ecef(lat_deg, lon_deg, alt_m);
        let d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        let (lat, lon) = (self.lat0_deg.to_radians(), self.lon0_deg.to_radians());
        let (sl, cl, so, co) = (lat.sin(), lat.cos(), lon.sin(), lon.cos());
        [
            -so * d[0] + co * d[1],
            -sl * co * d[0] - sl * so * d[1] + cl * d[2],
            cl * co * d[0] + cl * so * d[1] + sl * d[2],
        ]
    }

    /// WGS84 → ENU east/north, on the origin's height.
    pub fn to_en(&self, lat_deg: f64, lon_deg: f64) -> [f64; 2] {
        let e = self.to_enu(lat_deg, lon_deg, self.alt0_m);
        [e[0], e[1]]
    }

    /// ENU → WGS84 (lat, lon, alt), by Bowring-style iteration; exact to well under a
    /// millimetre for field-sized offsets.
    pub fn to_wgs84(&self, e: f64, n: f64, u: f64) -> (f64, f64, f64) {
        let o = ecef(self.lat0_deg, self.lon0_deg, self.alt0_m);
        let (lat0, lon0) = (self.lat0_deg.to_radians(), self.lon0_deg.to_radians());
        let (sl, cl, so, co) = (lat0.sin(), lat0.cos(), lon0.sin(), lon0.cos());
        let x = o[0] - so * e - sl * co * n + cl * co * u;
        let y = o[1] + co * e - sl * so * n + cl * so * u;
        let z = o[2] + cl * n + sl * u;
        let lon = y.atan2(x);
        let p = (x * x + y * y).sqrt();
        let mut lat = z.atan2(p * (1.0 - WGS84_E2));
        let mut alt = 0.0;
        for _ in 0..8 {
            let nn = WGS84_A / (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
            alt = p / lat.cos() - nn;
            lat = z.atan2(p * (1.0 - WGS84_E2 * nn / (nn + alt)));
        }
        (lat.to_degrees(), lon.to_degrees(), alt)
    }
}

/// Where a frame's ground frame lies in ENU: the camera's ENU position and the direction
/// of travel (see the module's mounting convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundPose {
    /// Camera position, ENU east, metres.
    pub east_m: f64,
    /// Camera position, ENU north, metres.
    pub north_m: f64,
    /// Direction of travel, radians CCW from east.
    pub yaw_rad: f64,
}

impl GroundPose {
    /// Ground-frame (x right, y forward) → ENU (east, north).
    pub fn to_en(&self, x: f64, y: f64) -> [f64; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        // forward = (c, s); right = (s, -c)
        [self.east_m + x * s + y * c, self.north_m - x * c + y * s]
    }

    /// ENU (east, north) → ground-frame (x right, y forward).
    pub fn from_en(&self, e: f64, n: f64) -> [f64; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        let (de, dn) = (e - self.east_m, n - self.north_m);
        [de * s - dn * c, de * c + dn * s]
    }

    /// The transform taking this frame's ground coordinates to `other`'s: a rotation about z
    /// by the yaw difference and the ENU offset expressed on `other`'s (x right, y forward).
    /// Heights are kept (both frames are levelled on their own ground).
    pub fn into_frame_of(&self, other: &GroundPose) -> nalgebra::Isometry3<f64> {
        let [x, y] = other.from_en(self.east_m, self.north_m);
        let rot = nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            self.yaw_rad - other.yaw_rad,
        );
        nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(x, y, 0.0), rot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enu_round_trip_is_submillimetre() {
        let f = LocalFrame::new(55.3264, 11.3916, 40.0);
        for &(e, n, u) in &[(0.0, 0.0, 0.0), (350.0, -120.0, 2.0), (-800.0, 640.0, -1.5)] {
            let (lat, lon, alt) = f.to_wgs84(e, n, u);
            let back = f.to_enu(lat, lon, alt);
            assert!((back[0] - e).abs() < 1e-4, "east {} vs {e}", back[0]);
            assert!((back[1] - n).abs() < 1e-4, "north {} vs {n}", back[1]);
            assert!((back[2] - u).abs() < 1e-4, "up {} vs {u}", back[2]);
        }
    }

    #[test]
    fn one_arcsecond_of_latitude_is_about_31_metres() {
        let f = LocalFrame::new(55.0, 11.0, 0.0);
        let en = f.to_en(55.0 + 1.0 / 3600.0, 11.0);
        assert!(en[0].abs() < 1e-6);
        assert!((en[1] - 30.92).abs() < 0.05, "{}", en[1]);
    }

    #[test]
    fn ground_pose_axes_follow_heading() {
        // Heading north: forward is +north, right is +east.
        let p = GroundPose {
            east_m: 10.0,
            north_m: 20.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let a = p.to_en(1.0, 0.0);
        assert!((a[0] - 11.0).abs() < 1e-12 && (a[1] - 20.0).abs() < 1e-12);
        let b = p.to_en(0.0, 2.0);
        assert!((b[0] - 10.0).abs() < 1e-12 && (b[1] - 22.0).abs() < 1e-12);
        let back = p.from_en(b[0], b[1]);
        assert!((back[0]).abs() < 1e-12 && (back[1] - 2.0).abs() < 1e-12);
    }
}
