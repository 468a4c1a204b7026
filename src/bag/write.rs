//! Writing S21-style ROS 2 bags: MCAP, profile `ros2`, `ros2msg` schemas, CDR messages,
//! zstd-compressed chunks with full indexes, so any MCAP tool (and haulm's own indexed
//! reader) can read them.
//!
//! Channels are created on first use, so a bag only lists the topics it really carries
//! (`haulm inspect` reports the rest as missing). Log and publish time are the message's
//! `header.stamp`, which is what a recorder on the robot's clock writes too.
//!
//! GNSS fixes get chunks of their own (the writer closes the chunk whenever it switches
//! between GNSS and camera messages), so a reader that wants only the track — the first
//! pass of [`super::read`] — decompresses a few kilobytes instead of every image.
//!
//! Compression runs single-threaded on purpose: multi-threaded zstd frames its output
//! differently, and the archive identifies bags by SHA-256, so a given simulation must
//! give the same bytes on every machine.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use super::ros::{self, CameraInfo, Header, Image, NavSatFix, NavSatStatus, RegionOfInterest};
use super::{Topics, metres_to_mm};
use crate::frame::{ColorImage, DepthEncoding, DepthImage, Frame, Intrinsics};
use crate::{Error, Result};

/// Frame id of the left camera, as the driver names it.
pub const LEFT_FRAME_ID: &str = "multisense/left_camera_optical_frame";
/// Frame id of the right camera.
pub const RIGHT_FRAME_ID: &str = "multisense/right_camera_optical_frame";
/// Frame id of the GNSS receiver.
pub const GNSS_FRAME_ID: &str = "gps";

/// How to store colour: the driver publishes `bgr8`; `rgb8` is what other tools write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorEncoding {
    /// `bgr8`, the MultiSense driver's default.
    Bgr8,
    /// `rgb8`.
    Rgb8,
}

/// One GNSS fix to write.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Degrees north.
    pub lat_deg: f64,
    /// Degrees east.
    pub lon_deg: f64,
    /// Metres above the WGS84 ellipsoid.
    pub alt_m: f64,
    /// `NavSatStatus.status`: −1 no fix, 0 fix, 1 SBAS, 2 GBAS.
    pub status: i8,
    /// Row-major ENU covariance, m².
    pub covariance: [f64; 9],
    /// `position_covariance_type`: 0 unknown … 3 known.
    pub covariance_type: u8,
}

/// Writes one bag. Call [`BagWriter::finish`] at the end; a writer dropped without it
/// leaves a file without its summary (readable by a scan, not by the index).
pub struct BagWriter<W: Write + Seek> {
    w: mcap::Writer<W>,
    name: PathBuf,
    topics: Topics,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: HashMap<u16, u32>,
    /// Whether the open chunk holds GNSS (`Some(true)`) or camera messages.
    chunk_is_gnss: Option<bool>,
}

impl BagWriter<BufWriter<File>> {
    /// Create (or truncate) the bag at `path`.
    pub fn create(path: &Path, topics: &Topics) -> Result<Self> {
        let f = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut w = Self::new(BufWriter::with_capacity(1 << 20, f), topics)?;
        w.name = path.to_path_buf();
        Ok(w)
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// A bag written to `w`: zstd chunks, profile `ros2`.
    pub fn new(w: W, topics: &Topics) -> Result<Self> {
        let name = PathBuf::from("<bag being written>");
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .profile("ros2")
            .library(format!("haulm {}", crate::VERSION))
            .create(w)
            .map_err(|e| Error::bag(&name, format!("cannot start MCAP: {e}")))?;
        Ok(BagWriter {
            w,
            name,
            topics: topics.clone(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
            chunk_is_gnss: None,
        })
    }

    fn err(&self, what: &str, e: impl std::fmt::Display) -> Error {
        Error::bag(&self.name, format!("writing {what}: {e}"))
    }

    fn channel(&mut self, topic: &str, schema_name: &str, msgdef: &str) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .w
                    .add_schema(schema_name, "ros2msg", msgdef.as_bytes())
                    .map_err(|e| self.err(schema_name, e))?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        let id = self
            .w
            .add_channel(schema, topic, "cdr", &BTreeMap::new())
            .map_err(|e| self.err(topic, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Write a message of any type: for tests of foreign or broken messages.
    pub fn write_raw(
        &mut self,
        topic: &str,
        schema_name: &str,
        msgdef: &str,
        log_time_ns: i64,
        cdr: &[u8],
    ) -> Result<()> {
        let log_time = u64::try_from(log_time_ns).map_err(|_| {
            self.err(
                topic,
                format!("log time {log_time_ns} ns is before 1970 (MCAP times are unsigned)"),
            )
        })?;
        let channel_id = self.channel(topic, schema_name, msgdef)?;
        let gnss = topic == self.topics.gnss;
        if self.chunk_is_gnss.is_some_and(|g| g != gnss) {
            self.w.flush().map_err(|e| self.err(topic, e))?;
        }
        self.chunk_is_gnss = Some(gnss);
        let seq = self.sequence.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time,
            publish_time: log_time,
        };
        self.w
            .write_to_known_channel(&header, cdr)
            .map_err(|e| self.err(topic, e))
    }

    /// The left camera's `CameraInfo` (K, P, width, height) and, when `k.baseline_m` is
    /// set, the right camera's, whose `P[3] = −fx·baseline` carries the baseline.
    pub fn write_camera_info(&mut self, stamp_ns: i64, k: &Intrinsics) -> Result<()> {
        let left = camera_info(stamp_ns, k, LEFT_FRAME_ID, 0.0);
        let topic = self.topics.camera_info.clone();
        self.write_raw(
            &topic,
            ros::CAMERA_INFO_SCHEMA,
            ros::CAMERA_INFO_MSGDEF,
            stamp_ns,
            &left.encode()?,
        )?;
        if let Some(b) = k.baseline_m {
            let right = camera_info(stamp_ns, k, RIGHT_FRAME_ID, -k.fx * b);
            let topic = self.topics.right_camera_info.clone();
            self.write_raw(
                &topic,
                ros::CAMERA_INFO_SCHEMA,
                ros::CAMERA_INFO_MSGDEF,
                stamp_ns,
                &right.encode()?,
            )?;
        }
        Ok(())
    }

    /// A colour image on the colour topic.
    pub fn write_color(
        &mut self,
        stamp_ns: i64,
        img: &ColorImage,
        enc: ColorEncoding,
    ) -> Result<()> {
        let n = img.width as usize * img.height as usize * 3;
        if img.rgb.len() != n {
            return Err(self.err(
                "colour image",
                format!(
                    "{} bytes for {}×{} RGB (want {n})",
                    img.rgb.len(),
                    img.width,
                    img.height
                ),
            ));
        }
        let (encoding, data) = match enc {
            ColorEncoding::Rgb8 => ("rgb8", img.rgb.clone()),
            ColorEncoding::Bgr8 => {
                let mut d = img.rgb.clone();
                for px in d.chunks_exact_mut(3) {
                    px.swap(0, 2);
                }
                ("bgr8", d)
            }
        };
        let msg = Image {
            header: Header::new(stamp_ns, LEFT_FRAME_ID),
            height: img.height,
            width: img.width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: img.width * 3,
            data,
        };
        let topic = self.topics.color.clone();
        self.write_raw(
            &topic,
            ros::IMAGE_SCHEMA,
            ros::IMAGE_MSGDEF,
            stamp_ns,
            &msg.encode()?,
        )
    }

    /// A depth image: `32FC1` metres on the depth topic, or `16UC1` millimetres on the
    /// 16-bit topic (NaN, non-positive and beyond-65.535 m depths become 0 = no data).
    pub fn write_depth(
        &mut self,
        stamp_ns: i64,
        img: &DepthImage,
        enc: DepthEncoding,
    ) -> Result<()> {
        let n = img.width as usize * img.height as usize;
        if img.metres.len() != n {
            return Err(self.err(
                "depth image",
                format!(
                    "{} depths for {}×{} (want {n})",
                    img.metres.len(),
                    img.width,
                    img.height
                ),
            ));
        }
        let (topic, encoding, bpp, data) = match enc {
            DepthEncoding::Float32Metres => {
                let mut d = Vec::with_capacity(n * 4);
                for v in &img.metres {
                    d.extend_from_slice(&v.to_le_bytes());
                }
                (self.topics.depth.clone(), "32FC1", 4, d)
            }
            DepthEncoding::U16Millimetres => {
                let mut d = Vec::with_capacity(n * 2);
                for &v in &img.metres {
                    d.extend_from_slice(&metres_to_mm(v).to_le_bytes());
                }
                (self.topics.depth16.clone(), "16UC1", 2, d)
            }
        };
        let msg = Image {
            header: Header::new(stamp_ns, LEFT_FRAME_ID),
            height: img.height,
            width: img.width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: img.width * bpp,
            data,
        };
        self.write_raw(
            &topic,
            ros::IMAGE_SCHEMA,
            ros::IMAGE_MSGDEF,
            stamp_ns,
            &msg.encode()?,
        )
    }

    /// A GNSS fix on the GNSS topic.
    pub fn write_fix(&mut self, stamp_ns: i64, fix: &Fix) -> Result<()> {
        let msg = NavSatFix {
            header: Header::new(stamp_ns, GNSS_FRAME_ID),
            status: NavSatStatus {
                status: fix.status,
                service: 1,
            },
            latitude: fix.lat_deg,
            longitude: fix.lon_deg,
            altitude: fix.alt_m,
            position_covariance: fix.covariance,
            position_covariance_type: fix.covariance_type,
        };
        let topic = self.topics.gnss.clone();
        self.write_raw(
            &topic,
            ros::NAVSATFIX_SCHEMA,
            ros::NAVSATFIX_MSGDEF,
            stamp_ns,
            &msg.encode()?,
        )
    }

    /// camera_info, colour and depth of `frame`, all at `frame.stamp_ns` (GNSS is the
    /// caller's: fixes come at their own rate, not per frame).
    /// The three must agree in size, or the bag would not read back.
    pub fn write_frame(&mut self, frame: &Frame, enc: ColorEncoding) -> Result<()> {
        let k = &frame.intrinsics;
        let sizes = [
            (k.width, k.height),
            (frame.color.width, frame.color.height),
            (frame.depth.width, frame.depth.height),
        ];
        if sizes[1..].iter().any(|s| *s != sizes[0]) {
            return Err(self.err(
                "frame",
                format!(
                    "intrinsics, colour and depth sizes differ: {}×{}, {}×{}, {}×{}",
                    sizes[0].0, sizes[0].1, sizes[1].0, sizes[1].1, sizes[2].0, sizes[2].1
                ),
            ));
        }
        self.write_camera_info(frame.stamp_ns, &frame.intrinsics)?;
        self.write_color(frame.stamp_ns, &frame.color, enc)?;
        self.write_depth(frame.stamp_ns, &frame.depth, frame.depth_encoding)
    }

    /// Close the last chunk, write the summary (indexes, statistics) and return the sink.
    pub fn finish(mut self) -> Result<W> {
        self.w
            .finish()
            .map_err(|e| Error::bag(&self.name, format!("finishing MCAP: {e}")))?;
        let mut inner = self.w.into_inner();
        inner.flush().map_err(|e| Error::io(&self.name, e))?;
        Ok(inner)
    }
}

/// A `CameraInfo` for rectified images: K from the intrinsics, R identity, no
/// distortion, `P = [K | (tx, 0, 0)ᵀ]`.
fn camera_info(stamp_ns: i64, k: &Intrinsics, frame_id: &str, tx: f64) -> CameraInfo {
    CameraInfo {
        header: Header::new(stamp_ns, frame_id),
        height: k.height,
        width: k.width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k.fx, 0.0, k.cx, tx, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn frame(enc: DepthEncoding) -> Frame {
        let (w, h) = (5u32, 3u32);
        Frame {
            stamp_ns: 1_700_000_000_250_000_000,
            color: ColorImage {
                width: w,
                height: h,
                rgb: (0..w * h * 3).map(|i| (i * 7 % 256) as u8).collect(),
            },
            depth: DepthImage {
                width: w,
                height: h,
                metres: (0..w * h)
                    .map(|i| {
                        if i % 4 == 0 {
                            f32::NAN
                        } else {
                            1.5 + i as f32 * 0.001
                        }
                    })
                    .collect(),
            },
            intrinsics: Intrinsics {
                fx: 556.0,
                fy: 557.0,
                cx: 2.0,
                cy: 1.0,
                width: w,
                height: h,
                baseline_m: Some(0.21),
            },
            depth_encoding: enc,
            position: None,
            heading: None,
        }
    }

    fn messages(bytes: &[u8]) -> Vec<(String, String, u64, Vec<u8>)> {
        mcap::MessageStream::new(bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                let schema = m.channel.schema.as_ref().unwrap().name.clone();
                (m.channel.topic.clone(), schema, m.log_time, m.data.to_vec())
            })
            .collect()
    }

    #[test]
    fn writes_every_message_of_a_frame() {
        let t = Topics::default();
        let f = frame(DepthEncoding::Float32Metres);
        let mut w = BagWriter::new(Cursor::new(Vec::new()), &t).unwrap();
        w.write_frame(&f, ColorEncoding::Bgr8).unwrap();
        let fix = Fix {
            lat_deg: 55.3,
            lon_deg: 11.4,
            alt_m: 40.0,
            status: 0,
            covariance: [0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0016],
            covariance_type: 2,
        };
        w.write_fix(f.stamp_ns + 1, &fix).unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let msgs = messages(&bytes);
        let topics: Vec<&str> = msgs.iter().map(|m| m.0.as_str()).collect();
        assert_eq!(
            topics,
            [
                t.camera_info.as_str(),
                &t.right_camera_info,
                &t.color,
                &t.depth,
                &t.gnss
            ]
        );
        assert!(msgs.iter().take(4).all(|m| m.2 == f.stamp_ns as u64));

        let right = CameraInfo::decode(&msgs[1].3).unwrap();
        assert!((-right.p[3] / right.p[0] - 0.21).abs() < 1e-15);
        let color = Image::decode(&msgs[2].3).unwrap();
        assert_eq!(color.encoding, "bgr8");
        assert_eq!(color.step, 15);
        // BGR on the wire: the first pixel's R is the third byte
        assert_eq!(color.data[2], f.color.rgb[0]);
        assert_eq!(color.data[0], f.color.rgb[2]);
        let depth = Image::decode(&msgs[3].3).unwrap();
        assert_eq!(depth.encoding, "32FC1");
        assert_eq!(&depth.data[4..8], &f.depth.metres[1].to_le_bytes());
        let gnss = NavSatFix::decode(&msgs[4].3).unwrap();
        assert_eq!(gnss.latitude, 55.3);
        assert_eq!(gnss.position_covariance, fix.covariance);
    }

    #[test]
    fn sixteen_bit_depth_goes_to_its_own_topic_in_millimetres() {
        let t = Topics::default();
        let mut f = frame(DepthEncoding::U16Millimetres);
        f.intrinsics.baseline_m = None;
        let mut w = BagWriter::new(Cursor::new(Vec::new()), &t).unwrap();
        w.write_frame(&f, ColorEncoding::Rgb8).unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let msgs = messages(&bytes);
        assert_eq!(msgs.len(), 3, "no right camera_info without a baseline");
        assert_eq!(msgs[2].0, t.depth16);
        let depth = Image::decode(&msgs[2].3).unwrap();
        assert_eq!(depth.encoding, "16UC1");
        assert_eq!(depth.step, 10);
        assert_eq!(&depth.data[0..2], &[0, 0], "NaN is 0 mm");
        assert_eq!(u16::from_le_bytes([depth.data[2], depth.data[3]]), 1501);
    }

    #[test]
    fn gnss_fixes_get_chunks_of_their_own() {
        let t = Topics::default();
        let f = frame(DepthEncoding::Float32Metres);
        let fix = Fix {
            lat_deg: 55.3,
            lon_deg: 11.4,
            alt_m: 40.0,
            status: 0,
            covariance: [0.0; 9],
            covariance_type: 0,
        };
        let mut w = BagWriter::new(Cursor::new(Vec::new()), &t).unwrap();
        for k in 0..3 {
            w.write_fix(k, &fix).unwrap();
            w.write_fix(k, &fix).unwrap();
            w.write_frame(&f, ColorEncoding::Rgb8).unwrap();
        }
        let bytes = w.finish().unwrap().into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let gnss_id = summary
            .channels
            .values()
            .find(|c| c.topic == t.gnss)
            .unwrap()
            .id;
        assert_eq!(summary.chunk_indexes.len(), 6);
        for ci in &summary.chunk_indexes {
            let ids: Vec<u16> = ci.message_index_offsets.keys().copied().collect();
            assert!(
                ids == [gnss_id] || !ids.contains(&gnss_id),
                "mixed chunk: {ids:?}"
            );
        }
    }

    #[test]
    fn refuses_negative_stamps_and_wrong_sizes() {
        let mut w = BagWriter::new(Cursor::new(Vec::new()), &Topics::default()).unwrap();
        let f = frame(DepthEncoding::Float32Metres);
        assert!(w.write_color(-5, &f.color, ColorEncoding::Rgb8).is_err());
        let mut bad = f.depth.clone();
        bad.metres.pop();
        let err = w
            .write_depth(0, &bad, DepthEncoding::Float32Metres)
            .unwrap_err();
        assert!(err.to_string().contains("14 depths for 5×3"), "{err}");
        let mut g = f.clone();
        g.intrinsics.width = 6;
        let err = w.write_frame(&g, ColorEncoding::Rgb8).unwrap_err();
        assert!(
            err.to_string().contains("sizes differ: 6×3, 5×3, 5×3"),
            "{err}"
        );
    }
}
