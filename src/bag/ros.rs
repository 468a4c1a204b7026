//! The ROS 2 messages an S21 bag carries, with CDR encode/decode and their `ros2msg` schemas.
//!
//! Field order and types follow `sensor_msgs` (Humble and later); layouts were checked
//! byte for byte against `mcap_ros2`'s encoder (see `shared/research/toolchain.md` §5).
//! Decoding reads fields sequentially with an aligning cursor ([`CdrReader`]), so the
//! variable-length strings and sequences can never shift a fixed offset. Trailing bytes
//! after the last field are ignored (Fast-DDS pads messages to 4 bytes).

use super::cdr::{CdrReader, CdrWriter};
use crate::Result;

/// The 80 `=` that separate a schema's dependencies in `ros2msg` text.
const SEP: &str =
    "================================================================================\n";

/// `std_msgs/Header` and `builtin_interfaces/Time` as schema dependency sections.
macro_rules! header_deps {
    () => {
        concat!(
            "================================================================================\n",
            "MSG: std_msgs/Header\n",
            "builtin_interfaces/Time stamp\n",
            "string frame_id\n",
            "================================================================================\n",
            "MSG: builtin_interfaces/Time\n",
            "int32 sec\n",
            "uint32 nanosec\n",
        )
    };
}

/// `ros2msg` schema of `sensor_msgs/msg/Image`.
pub const IMAGE_MSGDEF: &str = concat!(
    "std_msgs/Header header\n",
    "uint32 height\n",
    "uint32 width\n",
    "string encoding\n",
    "uint8 is_bigendian\n",
    "uint32 step\n",
    "uint8[] data\n",
    header_deps!()
);

/// `ros2msg` schema of `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO_MSGDEF: &str = concat!(
    "std_msgs/Header header\n",
    "uint32 height\n",
    "uint32 width\n",
    "string distortion_model\n",
    "float64[] d\n",
    "float64[9] k\n",
    "float64[9] r\n",
    "float64[12] p\n",
    "uint32 binning_x\n",
    "uint32 binning_y\n",
    "RegionOfInterest roi\n",
    header_deps!(),
    "================================================================================\n",
    "MSG: sensor_msgs/RegionOfInterest\n",
    "uint32 x_offset\n",
    "uint32 y_offset\n",
    "uint32 height\n",
    "uint32 width\n",
    "bool do_rectify\n",
);

/// `ros2msg` schema of `sensor_msgs/msg/NavSatFix`, with its constants.
pub const NAVSATFIX_MSGDEF: &str = concat!(
    "uint8 COVARIANCE_TYPE_UNKNOWN = 0\n",
    "uint8 COVARIANCE_TYPE_APPROXIMATED = 1\n",
    "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN = 2\n",
    "uint8 COVARIANCE_TYPE_KNOWN = 3\n",
    "std_msgs/Header header\n",
    "NavSatStatus status\n",
    "float64 latitude\n",
    "float64 longitude\n",
    "float64 altitude\n",
    "float64[9] position_covariance\n",
    "uint8 position_covariance_type\n",
    header_deps!(),
    "================================================================================\n",
    "MSG: sensor_msgs/NavSatStatus\n",
    "int8 STATUS_NO_FIX = -1\n",
    "int8 STATUS_FIX = 0\n",
    "int8 STATUS_SBAS_FIX = 1\n",
    "int8 STATUS_GBAS_FIX = 2\n",
    "uint16 SERVICE_GPS = 1\n",
    "uint16 SERVICE_GLONASS = 2\n",
    "uint16 SERVICE_COMPASS = 4\n",
    "uint16 SERVICE_GALILEO = 8\n",
    "int8 status\n",
    "uint16 service\n",
);

/// Schema names as they appear in MCAP schema records.
pub const IMAGE_SCHEMA: &str = "sensor_msgs/msg/Image";
/// See [`IMAGE_SCHEMA`].
pub const CAMERA_INFO_SCHEMA: &str = "sensor_msgs/msg/CameraInfo";
/// See [`IMAGE_SCHEMA`].
pub const NAVSATFIX_SCHEMA: &str = "sensor_msgs/msg/NavSatFix";
/// See [`IMAGE_SCHEMA`]: what image_transport's `compressed` and `compressedDepth`
/// plugins publish.
pub const COMPRESSED_IMAGE_SCHEMA: &str = "sensor_msgs/msg/CompressedImage";

/// `ros2msg` schema of `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE_MSGDEF: &str = concat!(
    "std_msgs/Header header\n",
    "string format\n",
    "uint8[] data\n",
    header_deps!(),
);

/// `NavSatStatus.STATUS_NO_FIX`.
pub const STATUS_NO_FIX: i8 = -1;

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds within the second, `0..1e9`.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch.
    pub fn to_ns(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// From nanoseconds since the epoch (floor division, so negative stamps keep
    /// `nanosec` in range). Stamps beyond i32 seconds (year 2038) are clamped.
    pub fn from_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000);
        Time {
            sec: sec.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    fn read(r: &mut CdrReader) -> Result<Self> {
        Ok(Time {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame of the data.
    pub frame_id: String,
}

impl Header {
    /// A header at `stamp_ns` in `frame_id`.
    pub fn new(stamp_ns: i64, frame_id: &str) -> Self {
        Header {
            stamp: Time::from_ns(stamp_ns),
            frame_id: frame_id.to_string(),
        }
    }

    fn read(r: &mut CdrReader) -> Result<Self> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }

    fn write(&self, w: &mut CdrWriter) -> Result<()> {
        self.stamp.write(w);
        w.string(&self.frame_id)
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`bgr8`, `rgb8`, `32FC1`, `16UC1`, `mono16`, …).
    pub encoding: String,
    /// Non-zero when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row, at least `width × bytes per pixel`.
    pub step: u32,
    /// `height × step` bytes.
    pub data: Vec<u8>,
}

/// An [`Image`] whose pixel data borrows from the message buffer, so the reader converts
/// pixels once instead of copying megabytes first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageView<'a> {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding.
    pub encoding: String,
    /// Non-zero when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixel bytes, as long as the message says (not checked against `height × step`
    /// here: the frame assembler reports that with the file name).
    pub data: &'a [u8],
}

impl<'a> ImageView<'a> {
    /// Decode without copying the pixels.
    pub fn decode(cdr: &'a [u8]) -> Result<Self> {
        let mut r = CdrReader::new(cdr)?;
        Ok(ImageView {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?,
        })
    }
}

impl Image {
    /// CDR bytes (little-endian), header included.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut w = CdrWriter::with_capacity(64 + self.data.len(), false);
        self.header.write(&mut w)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding)?;
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(&self.data)?;
        Ok(w.finish())
    }

    /// Decode from CDR bytes.
    pub fn decode(cdr: &[u8]) -> Result<Self> {
        let v = ImageView::decode(cdr)?;
        Ok(Image {
            header: v.header,
            height: v.height,
            width: v.width,
            encoding: v.encoding,
            is_bigendian: v.is_bigendian,
            step: v.step,
            data: v.data.to_vec(),
        })
    }
}

/// `sensor_msgs/msg/CompressedImage`, its data borrowed from the message buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompressedImageView<'a> {
    /// Stamp and frame.
    pub header: Header,
    /// What the data is, as image_transport writes it: `bgr8; jpeg compressed bgr8`,
    /// `rgb8; png compressed rgb8`, `16UC1; compressedDepth png`, or (before Humble) a
    /// bare `jpeg` / `png`.
    pub format: String,
    /// The compressed bytes.
    pub data: &'a [u8],
}

impl<'a> CompressedImageView<'a> {
    /// Decode without copying the data.
    pub fn decode(cdr: &'a [u8]) -> Result<Self> {
        let mut r = CdrReader::new(cdr)?;
        Ok(CompressedImageView {
            header: Header::read(&mut r)?,
            format: r.string("format")?,
            data: r.bytes("data")?,
        })
    }

    /// CDR bytes (little-endian), header included.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut w = CdrWriter::with_capacity(64 + self.data.len(), false);
        self.header.write(&mut w)?;
        w.string(&self.format)?;
        w.bytes(self.data)?;
        Ok(w.finish())
    }
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows (0 = full image).
    pub height: u32,
    /// Columns (0 = full image).
    pub width: u32,
    /// Whether the ROI is rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    /// Stamp and frame.
    pub header: Header,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, …
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsics, row-major `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection `[fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0]`; `Tx = −fx'·baseline` on the right camera.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// CDR bytes (little-endian).
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut w = CdrWriter::with_capacity(400, false);
        self.header.write(&mut w)?;
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model)?;
        w.f64_seq(&self.d)?;
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        w.u32(self.roi.x_offset);
        w.u32(self.roi.y_offset);
        w.u32(self.roi.height);
        w.u32(self.roi.width);
        w.bool(self.roi.do_rectify);
        Ok(w.finish())
    }

    /// Decode from CDR bytes.
    pub fn decode(cdr: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(cdr)?;
        Ok(CameraInfo {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            distortion_model: r.string("distortion_model")?,
            d: r.f64_seq("d")?,
            k: r.f64_array("k")?,
            r: r.f64_array("r")?,
            p: r.f64_array("p")?,
            binning_x: r.u32("binning_x")?,
            binning_y: r.u32("binning_y")?,
            roi: RegionOfInterest {
                x_offset: r.u32("roi.x_offset")?,
                y_offset: r.u32("roi.y_offset")?,
                height: r.u32("roi.height")?,
                width: r.u32("roi.width")?,
                do_rectify: r.bool("roi.do_rectify")?,
            },
        })
    }
}

/// `sensor_msgs/NavSatStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NavSatStatus {
    /// −1 no fix, 0 fix, 1 SBAS, 2 GBAS.
    pub status: i8,
    /// Bitmask: 1 GPS, 2 GLONASS, 4 COMPASS, 8 GALILEO.
    pub service: u16,
}

/// `sensor_msgs/msg/NavSatFix`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NavSatFix {
    /// Stamp and frame.
    pub header: Header,
    /// Fix status.
    pub status: NavSatStatus,
    /// Degrees north, WGS84.
    pub latitude: f64,
    /// Degrees east, WGS84.
    pub longitude: f64,
    /// Metres above the WGS84 ellipsoid.
    pub altitude: f64,
    /// Row-major ENU covariance, m².
    pub position_covariance: [f64; 9],
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    pub position_covariance_type: u8,
}

impl NavSatFix {
    /// CDR bytes (little-endian).
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut w = CdrWriter::with_capacity(128, false);
        self.header.write(&mut w)?;
        w.i8(self.status.status);
        w.u16(self.status.service);
        w.f64(self.latitude);
        w.f64(self.longitude);
        w.f64(self.altitude);
        w.f64_array(&self.position_covariance);
        w.u8(self.position_covariance_type);
        Ok(w.finish())
    }

    /// Decode from CDR bytes.
    pub fn decode(cdr: &[u8]) -> Result<Self> {
        let mut r = CdrReader::new(cdr)?;
        Ok(NavSatFix {
            header: Header::read(&mut r)?,
            status: NavSatStatus {
                status: r.i8("status.status")?,
                service: r.u16("status.service")?,
            },
            latitude: r.f64("latitude")?,
            longitude: r.f64("longitude")?,
            altitude: r.f64("altitude")?,
            position_covariance: r.f64_array("position_covariance")?,
            position_covariance_type: r.u8("position_covariance_type")?,
        })
    }
}

/// The type names of a `ros2msg` schema's dependency sections (`MSG: pkg/Type`), in order.
pub fn msgdef_sections(msgdef: &str) -> Vec<&str> {
    msgdef
        .split(SEP)
        .filter_map(|s| s.strip_prefix("MSG: "))
        .filter_map(|s| s.lines().next())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image() -> Image {
        Image {
            header: Header::new(1_700_000_000_123_456_789, "cam0"),
            height: 3,
            width: 4,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 12,
            data: (0..36).collect(),
        }
    }

    #[test]
    fn image_layout_matches_mcap_ros2() {
        let b = image().encode().unwrap();
        // 88 bytes header included, the layout verified against mcap_ros2
        assert_eq!(b.len(), 88);
        assert_eq!(&b[4 + 20..4 + 24], &3u32.to_le_bytes());
        assert_eq!(&b[4 + 40..4 + 44], &12u32.to_le_bytes());
        assert_eq!(&b[4 + 44..4 + 48], &36u32.to_le_bytes());
        assert_eq!(Image::decode(&b).unwrap(), image());
    }

    #[test]
    fn camera_info_layout_and_round_trip() {
        let ci = CameraInfo {
            header: Header::new(5, "cam0"),
            height: 544,
            width: 1024,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.01],
            k: [556.0, 0.0, 498.0, 0.0, 556.0, 252.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                556.0, 0.0, 498.0, -116.76, 0.0, 556.0, 252.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 1,
            binning_y: 1,
            roi: RegionOfInterest {
                x_offset: 1,
                y_offset: 2,
                height: 3,
                width: 4,
                do_rectify: true,
            },
        };
        let b = ci.encode().unwrap();
        assert_eq!(b.len(), 357);
        assert_eq!(&b[4 + 88..4 + 96], &556.0f64.to_le_bytes());
        assert_eq!(CameraInfo::decode(&b).unwrap(), ci);
    }

    #[test]
    fn navsatfix_layout_and_round_trip() {
        let f = NavSatFix {
            header: Header::new(-1, "gps"),
            status: NavSatStatus {
                status: -1,
                service: 9,
            },
            latitude: 55.3,
            longitude: 11.4,
            altitude: 40.5,
            position_covariance: [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.4],
            position_covariance_type: 2,
        };
        let b = f.encode().unwrap();
        assert_eq!(b.len(), 4 + 121);
        assert_eq!(b[4 + 16], 0xff);
        assert_eq!(&b[4 + 24..4 + 32], &55.3f64.to_le_bytes());
        let back = NavSatFix::decode(&b).unwrap();
        assert_eq!(back, f);
        assert_eq!(back.header.stamp.to_ns(), -1);
    }

    #[test]
    fn decodes_big_endian_messages() {
        // hand-build a big-endian NavSatFix
        let mut w = CdrWriter::with_capacity(0, true);
        w.i32(10);
        w.u32(20);
        w.string("gps").unwrap();
        w.i8(0);
        w.u16(1);
        w.f64(1.0);
        w.f64(2.0);
        w.f64(3.0);
        w.f64_array(&[0.0; 9]);
        w.u8(0);
        let f = NavSatFix::decode(&w.finish()).unwrap();
        assert_eq!(f.header.stamp.to_ns(), 10_000_000_020);
        assert_eq!((f.latitude, f.longitude, f.altitude), (1.0, 2.0, 3.0));
        assert_eq!(f.status.service, 1);
    }

    #[test]
    fn truncated_messages_are_errors() {
        let b = image().encode().unwrap();
        for n in [0, 3, 10, 30, 50, b.len() - 1] {
            assert!(Image::decode(&b[..n]).is_err(), "prefix {n}");
        }
    }

    #[test]
    fn time_from_ns_keeps_nanosec_in_range() {
        let t = Time::from_ns(-1);
        assert_eq!((t.sec, t.nanosec), (-1, 999_999_999));
        assert_eq!(Time::from_ns(1_500_000_000).to_ns(), 1_500_000_000);
    }

    #[test]
    fn schemas_name_their_dependencies() {
        assert_eq!(
            msgdef_sections(CAMERA_INFO_MSGDEF),
            vec![
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "sensor_msgs/RegionOfInterest"
            ]
        );
        assert_eq!(
            msgdef_sections(NAVSATFIX_MSGDEF),
            vec![
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "sensor_msgs/NavSatStatus"
            ]
        );
    }
}
