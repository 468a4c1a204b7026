//! The frame: what one capture of the S21 gives the pipeline.
//!
//! A frame is one colour image and one depth image with the same `header.stamp`, the
//! intrinsics in force (from `camera_info`), and the camera's GNSS position and heading at
//! that stamp. It is the unit everything downstream works on; it carries no I/O.
//!
//! # Frames and units
//!
//! - Images are row-major, `width` columns × `height` rows (the S21: 1024 × 544).
//! - Depth is in metres along the optical axis (Eq. 3: `p_z = D`), `NaN` where the stereo
//!   matcher found nothing. 16-bit millimetre depth is converted on read (0 → `NaN`).
//! - Colour is packed RGB, 8 bits a channel (BGR bags are swapped on read).
//! - Camera (optical) axes: x right along columns, y down along rows, z forward (down
//!   toward the ground for the S21 on the robot).

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics (Eq. 1–2) of the image the depth is registered to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels along x (columns).
    pub fx: f64,
    /// Focal length in pixels along y (rows).
    pub fy: f64,
    /// Principal point, column (ρ_x in the report's notation is the *row*: see [`Self::report_s21`]).
    pub cx: f64,
    /// Principal point, row.
    pub cy: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Stereo baseline in metres, from the right camera's P where the bag has it.
    pub baseline_m: Option<f64>,
}

impl Intrinsics {
    /// The manufacturer values quoted in the report's section 3.1: f = 556 px,
    /// ρ = [252, 498] given as (row, col), i.e. cx = 498, cy = 252 for a 1024 × 544 image.
    /// Used only when the user asks for them explicitly (`--intrinsics report`).
    pub fn report_s21() -> Self {
        Intrinsics {
            fx: 556.0,
            fy: 556.0,
            cx: 498.0,
            cy: 252.0,
            width: 1024,
            height: 544,
            baseline_m: None,
        }
    }

    /// Whether these intrinsics can project anything (finite, positive focal lengths).
    pub fn is_usable(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.cx.is_finite()
            && self.cy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.width > 0
            && self.height > 0
    }
}

/// A packed 8-bit RGB image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColorImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height * 3` bytes, R G B per pixel, row-major.
    pub rgb: Vec<u8>,
}

impl ColorImage {
    /// The (r, g, b) of pixel (col, row).
    #[inline]
    pub fn pixel(&self, col: u32, row: u32) -> [u8; 3] {
        let i = 3 * (row as usize * self.width as usize + col as usize);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// A depth image in metres; `NaN` marks no data.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` depths in metres, row-major.
    pub metres: Vec<f32>,
}

impl DepthImage {
    /// The fraction of pixels with a finite, positive depth.
    pub fn valid_fraction(&self) -> f64 {
        if self.metres.is_empty() {
            return 0.0;
        }
        let valid = self
            .metres
            .iter()
            .filter(|d| d.is_finite() && **d > 0.0)
            .count();
        valid as f64 / self.metres.len() as f64
    }
}

impl Frame {
    /// The frame without its images: its stamp, intrinsics and georeference (what the
    /// season's registration reads of a frame it holds between passes).
    pub fn without_images(&self) -> Frame {
        Frame {
            color: ColorImage::default(),
            depth: DepthImage::default(),
            ..*self
        }
    }
}

/// How the depth was encoded in the bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthEncoding {
    /// `32FC1`, metres.
    #[serde(rename = "32FC1")]
    Float32Metres,
    /// `16UC1` or the driver's `mono16`, millimetres.
    #[serde(rename = "16UC1")]
    U16Millimetres,
}

/// A WGS84 position of the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoPosition {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude above the WGS84 ellipsoid, metres.
    pub alt_m: f64,
    /// One-sigma horizontal uncertainty, metres (from the fix covariance; NaN if unknown).
    pub horizontal_sigma_m: f64,
}

/// How well the heading of a frame is determined from the GNSS track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadingQuality {
    /// The track moved far enough around the frame for a heading well under a degree.
    Good,
    /// A heading exists but is uncertain (short baseline, few fixes, a turn).
    Poor,
    /// No usable track (stationary all bag long, or a single fix).
    Unknown,
}

/// The direction of travel of the robot at a frame.
///
/// `yaw_rad` is the angle of the direction of travel in the local ENU frame, counter-clockwise
/// from east (so north is π/2). See [`crate::geo`] for how it places the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Heading {
    /// Direction of travel, radians CCW from east.
    pub yaw_rad: f64,
    /// One-sigma uncertainty, radians.
    pub sigma_rad: f64,
    /// Quality class.
    pub quality: HeadingQuality,
}

/// One capture: colour + depth + intrinsics + where the camera was.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// `header.stamp` of the images, nanoseconds since the Unix epoch.
    pub stamp_ns: i64,
    /// The left rectified colour image.
    pub color: ColorImage,
    /// Depth registered to the colour image, metres.
    pub depth: DepthImage,
    /// Intrinsics of the colour/depth image.
    pub intrinsics: Intrinsics,
    /// How the depth came in.
    pub depth_encoding: DepthEncoding,
    /// The camera's position interpolated at `stamp_ns`, if the bag had usable fixes.
    pub position: Option<GeoPosition>,
    /// The direction of travel at `stamp_ns`, if it could be derived.
    pub heading: Option<Heading>,
}
