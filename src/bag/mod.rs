//! ROS 2 bags in and out: CDR messages, MCAP reading and writing, frame assembly.
//!
//! - [`cdr`]: the XCDR1 byte cursor (LE and BE, alignment from byte 4).
//! - [`ros`]: `Image`, `CameraInfo`, `NavSatFix` with their `ros2msg` schemas.
//! - [`topics`]: the driver's topic names, overridable.
//! - [`gnss`]: the GNSS [`Track`]: positions and headings at a stamp.
//! - [`raw`]: every record or message of any MCAP file (foreign bags, tests).
//! - [`rosbag2`]: rosbag2's sqlite3 storage (a folder of `*.db3` files), as ROS 2 Humble
//!   records by default.
//! - [`read`]: [`inspect`], [`for_each_frame`], [`read_frames_at`]: frames out of a bag,
//!   MCAP or sqlite3.
//! - [`convert`]: a sqlite3 bag rewritten as MCAP, message for message (what the archive
//!   stores of one).
//! - [`write`](mod@write): [`BagWriter`], what the simulator and tests write bags with.
//!
//! # Units
//!
//! Stamps are nanoseconds since the Unix epoch (`header.stamp`); depth is metres in a
//! [`crate::frame::DepthImage`] and millimetres (`u16`, 0 = no data) on a 16-bit topic.

/// The largest MCAP record the readers accept (a corrupt length fails instead of
/// allocating): 1 GiB, far above one S21 image (a 1024 × 544 `32FC1` depth image is 2.2 MB).
pub(crate) const RECORD_LIMIT: usize = 1 << 30;

pub mod cdr;
pub mod convert;
pub mod gnss;
pub mod raw;
pub mod read;
pub mod ros;
pub mod rosbag2;
pub mod topics;
pub mod write;

pub use gnss::{Track, TrackParams};
pub use read::{
    BagInfo, FrameInfo, IntrinsicsSource, ReadOptions, TopicInfo, for_each_frame, inspect,
    read_frames_at,
};
pub use topics::Topics;
pub use write::{BagWriter, ColorEncoding, Fix};

/// 16-bit millimetres → metres; 0 (the driver's "no data") → NaN.
#[inline]
pub fn mm_to_metres(mm: u16) -> f32 {
    if mm == 0 {
        f32::NAN
    } else {
        mm as f32 / 1000.0
    }
}

/// Metres → 16-bit millimetres, rounded; no data (NaN, ±Inf, ≤ 0, or beyond 65.535 m,
/// which 16 bits cannot hold) → 0.
#[inline]
pub fn metres_to_mm(m: f32) -> u16 {
    let mm = (m as f64 * 1000.0).round();
    if mm.is_finite() && mm >= 1.0 && mm <= u16::MAX as f64 {
        mm as u16
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_round_trip_bit_exact() {
        for mm in 1..=u16::MAX {
            assert_eq!(metres_to_mm(mm_to_metres(mm)), mm);
        }
        assert!(mm_to_metres(0).is_nan());
        for bad in [f32::NAN, f32::INFINITY, -1.0, 0.0, 70.0] {
            assert_eq!(metres_to_mm(bad), 0, "{bad}");
        }
        assert_eq!(metres_to_mm(1.7004), 1700);
    }
}
