//! The colour/depth pairing state machine: message events in, frames out.
//!
//! The assembler sees each message as a `(channel, bytes)` event — the channel names the
//! topic and type, the bytes are the CDR message — and knows nothing of the file the
//! events come from, so the MCAP and the sqlite3 sources both feed it and the tests feed
//! it directly. Colour and depth with equal `header.stamp` are paired in a small pending
//! map ([`MAX_PENDING`] stamps; older unpaired images are reported and dropped). The
//! intrinsics in force are those of the latest `camera_info` stamped at or before the
//! frame; frames before the first one wait for it (at most [`MAX_HELD`]). A reader of
//! frames at given stamps ([`Assembler::hold_until_finish`]) holds every frame to the
//! end instead, so that camera_infos met in any order, or looked for afterwards, are in.
//!
//! Topics: colour is `topics.color` (`Image`), else `<color>/compressed`
//! (`CompressedImage`, as image_transport publishes it), the raw one preferred when both
//! are there. Depth is `topics.depth` (`32FC1`), else `topics.depth16`, else either's
//! `/compressedDepth`.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;

use super::super::gnss::Track;
use super::super::ros::{self, CameraInfo, CompressedImageView, ImageView};
use super::pixels::{
    color_from_compressed, color_from_image, depth_from_compressed, depth_from_image,
    intrinsics_from,
};
use super::{
    BagInfo, BagStats, Chan, FrameInfo, IntrinsicsSource, Prescan, ReadOptions, TopicInfo,
};
use crate::frame::{ColorImage, DepthEncoding, DepthImage, Frame, Intrinsics};
use crate::{Error, Result};

/// Unpaired stamps kept while waiting for their partner image.
pub const MAX_PENDING: usize = 8;
/// Complete frames kept while waiting for the first `camera_info`.
pub const MAX_HELD: usize = 4;
/// Distinct intrinsics kept while reading a stream (a camera whose calibration changes with
/// every message would otherwise grow the list with the bag).
pub const MAX_INFOS: usize = 64;

/// The image topics a bag's frames come from, and how each is carried.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageTopics {
    /// The colour topic.
    pub color: String,
    /// Whether colour is a `CompressedImage`.
    pub color_compressed: bool,
    /// The depth topic.
    pub depth: String,
    /// Whether depth is a `CompressedImage` (`compressedDepth`).
    pub depth_compressed: bool,
}

impl ImageTopics {
    /// Choose the topics among those present (see the module docs); `None` when colour
    /// or depth is missing altogether.
    pub fn choose(t: &super::super::Topics, has: impl Fn(&str) -> bool) -> Option<Self> {
        let compressed = format!("{}/compressed", t.color);
        let (color, color_compressed) = if has(&t.color) {
            (t.color.clone(), false)
        } else if has(&compressed) {
            (compressed, true)
        } else {
            return None;
        };
        let cd = format!("{}/compressedDepth", t.depth);
        let cd16 = format!("{}/compressedDepth", t.depth16);
        let (depth, depth_compressed) = if has(&t.depth) {
            (t.depth.clone(), false)
        } else if has(&t.depth16) {
            (t.depth16.clone(), false)
        } else if has(&cd) {
            (cd, true)
        } else if has(&cd16) {
            (cd16, true)
        } else {
            return None;
        };
        Some(ImageTopics {
            color,
            color_compressed,
            depth,
            depth_compressed,
        })
    }
}

/// A colour image and a depth image waiting for each other.
#[derive(Default)]
struct Pending {
    color: Option<ColorImage>,
    depth: Option<(DepthImage, DepthEncoding)>,
}

/// Turns a stream of messages into frames.
pub(super) struct Assembler<'a> {
    path: &'a Path,
    opts: &'a ReadOptions,
    track: Option<&'a Track>,
    images: ImageTopics,
    /// A colour image was JPEG (lossy).
    lossy_color: bool,
    /// camera_infos so far: (stamp, intrinsics), consecutive duplicates merged.
    infos: Vec<(i64, Intrinsics)>,
    baseline_m: Option<f64>,
    pending: BTreeMap<i64, Pending>,
    held: VecDeque<(i64, ColorImage, DepthImage, DepthEncoding)>,
    /// Hold every complete frame until [`Self::finish`].
    hold_all: bool,
    wanted: Option<BTreeSet<i64>>,
    /// The latest stamp of a left camera_info met (merged or not).
    newest_info: Option<i64>,
    frames: Vec<FrameInfo>,
    unpaired: usize,
    first_unpaired: Option<i64>,
    late_info: bool,
}

fn topic_list(pre: &Prescan) -> String {
    if pre.channels.is_empty() {
        return "no topics at all".into();
    }
    pre.channels
        .iter()
        .map(|(t, (s, _))| format!("{t} ({s})"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn schema_is(found: &str, want: &str) -> bool {
    found == want || found.replace("/msg/", "/") == want.replace("/msg/", "/")
}

impl<'a> Assembler<'a> {
    pub(super) fn new(
        path: &'a Path,
        opts: &'a ReadOptions,
        pre: &'a Prescan,
        wanted: Option<BTreeSet<i64>>,
    ) -> Result<Self> {
        let t = &opts.topics;
        let has = |topic: &str| pre.present.contains(topic);
        let check_type = |topic: &str, want: &str| -> Result<()> {
            if let Some((schema, enc)) = pre.channels.get(topic) {
                if !schema_is(schema, want) {
                    return Err(Error::bag(
                        path,
                        format!("topic {topic} carries {schema}, expected {want}"),
                    ));
                }
                if enc != "cdr" {
                    return Err(Error::bag(
                        path,
                        format!("topic {topic} is encoded as \"{enc}\", expected cdr"),
                    ));
                }
            }
            Ok(())
        };
        let Some(images) = ImageTopics::choose(t, has) else {
            return Err(Error::bag(
                path,
                format!(
                    "not a MultiSense S21 bag: expected colour on {} (or {}/compressed), depth on {} or {} (or their /compressedDepth), camera_info on {}, GNSS on {}; found {}",
                    t.color,
                    t.color,
                    t.depth,
                    t.depth16,
                    t.camera_info,
                    t.gnss,
                    topic_list(pre)
                ),
            ));
        };
        for topic in [&images.color, &images.depth] {
            let compressed = topic.ends_with("/compressed") || topic.ends_with("/compressedDepth");
            let want = if compressed {
                ros::COMPRESSED_IMAGE_SCHEMA
            } else {
                ros::IMAGE_SCHEMA
            };
            check_type(topic, want)?;
        }
        for topic in [&t.camera_info, &t.right_camera_info] {
            check_type(topic, ros::CAMERA_INFO_SCHEMA)?;
        }
        check_type(&t.gnss, ros::NAVSATFIX_SCHEMA)?;
        if opts.intrinsics == IntrinsicsSource::CameraInfo && !has(&t.camera_info) {
            return Err(Error::bag(
                path,
                format!(
                    "no camera_info on {}: intrinsics are never guessed (use --intrinsics report for the report's f = 556 px, ρ = [252, 498]); found {}",
                    t.camera_info,
                    topic_list(pre)
                ),
            ));
        }
        if opts.require_gnss && pre.track.is_none() {
            let why = if !has(&t.gnss) {
                format!("no GNSS fixes on {}; found {}", t.gnss, topic_list(pre))
            } else {
                format!(
                    "no usable GNSS fix on {} ({} fixes, all NO_FIX, non-finite or at 0°, 0°): frames cannot be placed",
                    t.gnss, pre.fixes
                )
            };
            return Err(Error::bag(path, why));
        }
        Ok(Assembler {
            path,
            opts,
            track: pre.track.as_ref(),
            images,
            lossy_color: false,
            infos: Vec::new(),
            baseline_m: None,
            pending: BTreeMap::new(),
            held: VecDeque::new(),
            hold_all: false,
            wanted,
            newest_info: None,
            frames: Vec::new(),
            unpaired: 0,
            first_unpaired: None,
            late_info: false,
        })
    }

    fn err(&self, topic: &str, stamp: i64, reason: impl std::fmt::Display) -> Error {
        Error::bag(self.path, format!("{topic} at stamp {stamp} ns: {reason}"))
    }

    /// The topics the frames come from.
    pub(super) fn image_topics(&self) -> &ImageTopics {
        &self.images
    }

    /// Hold every frame until [`Self::finish`] and give it the intrinsics in force then:
    /// for a reader that meets camera_infos out of stamp order (a window of chunks, then a
    /// walk back for the one in force at its first frame).
    pub(super) fn hold_until_finish(&mut self) {
        self.hold_all = true;
    }

    /// Whether every wanted stamp has both its images (false when no stamps were named).
    pub(super) fn has_all_wanted(&self) -> bool {
        self.wanted
            .as_ref()
            .is_some_and(|w| w.iter().all(|&s| self.has_paired(s)))
    }

    /// Whether both images of `stamp` have come: a frame held or emitted.
    fn has_paired(&self, stamp: i64) -> bool {
        self.held.iter().any(|h| h.0 == stamp) || self.frames.iter().any(|f| f.stamp_ns == stamp)
    }

    /// Whether a left camera_info stamped at or after `stamp` has been met.
    pub(super) fn has_info_by_or_after(&self, stamp: i64) -> bool {
        self.newest_info.is_some_and(|s| s >= stamp)
    }

    /// Whether a left camera_info stamped at or before `stamp` has been met.
    pub(super) fn has_info_by(&self, stamp: i64) -> bool {
        self.infos.first().is_some_and(|(s, _)| *s <= stamp)
    }

    /// One message: `data` is the CDR bytes of a message on `ch`. Messages on topics the
    /// assembler does not use are ignored.
    pub(super) fn message(
        &mut self,
        ch: &Chan,
        data: &[u8],
        out: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<()> {
        let t = &self.opts.topics;
        let is_color = ch.topic == self.images.color;
        if is_color || ch.topic == self.images.depth {
            if !self.hold_all {
                self.release_held(out)?;
            }
            let undecodable =
                |e: Error| Error::bag(self.path, format!("{} message undecodable: {e}", ch.topic));
            let compressed = if is_color {
                self.images.color_compressed
            } else {
                self.images.depth_compressed
            };
            let (stamp, raw, packed) = if compressed {
                let v = CompressedImageView::decode(data).map_err(undecodable)?;
                (v.header.stamp.to_ns(), None, Some(v))
            } else {
                let v = ImageView::decode(data).map_err(undecodable)?;
                (v.header.stamp.to_ns(), Some(v), None)
            };
            if self.wanted.as_ref().is_some_and(|w| !w.contains(&stamp)) {
                return Ok(());
            }
            let here = |e: String| self.err(&ch.topic, stamp, e);
            if is_color {
                let c = match (&raw, &packed) {
                    (Some(v), _) => color_from_image(v).map_err(here)?,
                    (_, Some(v)) => {
                        let d = color_from_compressed(v).map_err(here)?;
                        self.lossy_color |= d.lossy;
                        d.image
                    }
                    _ => unreachable!("one of the two views is decoded"),
                };
                self.pending.entry(stamp).or_default().color = Some(c);
            } else {
                let d = match (&raw, &packed) {
                    (Some(v), _) => depth_from_image(v).map_err(here)?,
                    (_, Some(v)) => depth_from_compressed(v).map_err(here)?,
                    _ => unreachable!("one of the two views is decoded"),
                };
                self.pending.entry(stamp).or_default().depth = Some(d);
            }
            let paired = self
                .pending
                .get(&stamp)
                .is_some_and(|p| p.color.is_some() && p.depth.is_some());
            if paired
                && let Some(Pending {
                    color: Some(c),
                    depth: Some((d, enc)),
                }) = self.pending.remove(&stamp)
            {
                self.complete(stamp, c, d, enc, out)?;
            }
            while self.pending.len() > MAX_PENDING {
                if let Some((s, _)) = self.pending.pop_first() {
                    self.unpaired += 1;
                    self.first_unpaired.get_or_insert(s);
                }
            }
        } else if ch.topic == t.camera_info || ch.topic == t.right_camera_info {
            let ci = CameraInfo::decode(data).map_err(|e| {
                Error::bag(self.path, format!("{} message undecodable: {e}", ch.topic))
            })?;
            if ch.topic == t.right_camera_info {
                let b = -ci.p[3] / ci.p[0];
                if b.is_finite() && b > 0.0 {
                    self.baseline_m = Some(b);
                }
                return Ok(());
            }
            let stamp = ci.header.stamp.to_ns();
            let k = intrinsics_from(&ci).map_err(|e| self.err(&ch.topic, stamp, e))?;
            self.add_info(stamp, k);
            self.newest_info = Some(self.newest_info.map_or(stamp, |s| s.max(stamp)));
            if !self.hold_all {
                for h in &self.held {
                    self.late_info |= stamp > h.0;
                }
            }
        }
        Ok(())
    }

    /// Keep `k` as in force from `stamp` on, in stamp order whatever the order met; a run
    /// of equal intrinsics keeps only its earliest stamp. Reading a stream, at most
    /// [`MAX_INFOS`] are kept (the earliest go: their frames were emitted long before).
    /// Holding every frame to the end (a reader of stamps, whose walk back meets the one in
    /// force at its first frame last, and older than all the others), none is dropped: a
    /// window's reads bound them, and dropping the earliest would drop that very one.
    fn add_info(&mut self, stamp: i64, k: Intrinsics) {
        let i = self.infos.partition_point(|(s, _)| *s <= stamp);
        if i > 0 && self.infos[i - 1].1 == k {
            return;
        }
        if self.infos.get(i).is_some_and(|(_, next)| *next == k) {
            self.infos[i].0 = stamp;
        } else {
            self.infos.insert(i, (stamp, k));
        }
        if self.infos.len() > MAX_INFOS && !self.hold_all {
            self.infos.remove(0);
        }
    }

    /// Emit the frames that waited for the first camera_info, once it is there. Called on
    /// the next image after it (so a right camera_info sent with it is in too) and at the end.
    fn release_held(&mut self, out: &mut impl FnMut(Frame) -> Result<()>) -> Result<()> {
        if self.infos.is_empty() && self.opts.intrinsics == IntrinsicsSource::CameraInfo {
            return Ok(());
        }
        while let Some((s, c, d, enc)) = self.held.pop_front() {
            self.emit(s, c, d, enc, out)?;
        }
        Ok(())
    }

    fn complete(
        &mut self,
        stamp: i64,
        c: ColorImage,
        d: DepthImage,
        enc: DepthEncoding,
        out: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<()> {
        if (c.width, c.height) != (d.width, d.height) {
            return Err(self.err(
                &self.images.color,
                stamp,
                format!(
                    "colour is {}×{} but depth is {}×{}: they must be registered pixel for pixel",
                    c.width, c.height, d.width, d.height
                ),
            ));
        }
        if self.hold_all {
            self.held.push_back((stamp, c, d, enc));
            return Ok(());
        }
        let need_info = self.opts.intrinsics == IntrinsicsSource::CameraInfo;
        if need_info && self.infos.is_empty() {
            if self.held.len() >= MAX_HELD {
                return Err(self.err(
                    &self.opts.topics.camera_info,
                    stamp,
                    format!("{} frames and still no camera_info", MAX_HELD + 1),
                ));
            }
            self.held.push_back((stamp, c, d, enc));
            return Ok(());
        }
        self.emit(stamp, c, d, enc, out)
    }

    fn emit(
        &mut self,
        stamp: i64,
        c: ColorImage,
        d: DepthImage,
        enc: DepthEncoding,
        out: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<()> {
        let mut k = match self.opts.intrinsics {
            IntrinsicsSource::Report => Intrinsics::report_s21(),
            IntrinsicsSource::CameraInfo => {
                let i = self.infos.partition_point(|(s, _)| *s <= stamp);
                self.infos[i.saturating_sub(1)].1
            }
        };
        if (k.width, k.height) != (c.width, c.height) {
            return Err(self.err(
                &self.opts.topics.camera_info,
                stamp,
                format!(
                    "intrinsics are for {}×{} but the images are {}×{}",
                    k.width, k.height, c.width, c.height
                ),
            ));
        }
        if k.baseline_m.is_none() {
            k.baseline_m = self.baseline_m;
        }
        let position = self.track.and_then(|t| t.position_at(stamp));
        let heading = position.and(self.track.and_then(|t| t.heading_at(stamp)));
        let info = FrameInfo {
            index: self.frames.len(),
            stamp_ns: stamp,
            position,
            heading,
            depth_encoding: enc,
            valid_depth_fraction: d.valid_fraction(),
            width: c.width,
            height: c.height,
        };
        self.frames.push(info);
        out(Frame {
            stamp_ns: stamp,
            color: c,
            depth: d,
            intrinsics: k,
            depth_encoding: enc,
            position,
            heading,
        })
    }

    pub(super) fn finish(&mut self, out: &mut impl FnMut(Frame) -> Result<()>) -> Result<()> {
        self.release_held(out)?;
        if let Some((s, ..)) = self.held.front() {
            return Err(self.err(
                &self.opts.topics.camera_info,
                *s,
                "no camera_info in the whole bag",
            ));
        }
        let rest = std::mem::take(&mut self.pending);
        for s in rest.into_keys() {
            self.unpaired += 1;
            self.first_unpaired.get_or_insert(s);
        }
        Ok(())
    }

    pub(super) fn info(&self, bag: &BagStats, pre: &Prescan) -> BagInfo {
        let t = &self.opts.topics;
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        for (topic, (schema, enc)) in &pre.channels {
            topics.insert(
                topic.clone(),
                TopicInfo {
                    topic: topic.clone(),
                    schema: schema.clone(),
                    message_encoding: enc.clone(),
                    count: 0,
                },
            );
        }
        for ((topic, schema, enc), n) in &bag.counts {
            let e = topics.entry(topic.clone()).or_insert_with(|| TopicInfo {
                topic: topic.clone(),
                schema: schema.clone(),
                message_encoding: enc.clone(),
                count: 0,
            });
            e.count += n;
        }
        let present = |x: &str| topics.get(x).is_some_and(|i| i.count > 0);
        let mut missing = Vec::new();
        if !present(&t.right_camera_info) {
            missing.push(format!(
                "right camera_info ({}): no stereo baseline",
                t.right_camera_info
            ));
        }
        if !present(&t.camera_info) {
            missing.push(format!("camera_info ({})", t.camera_info));
        }
        if self.track.is_none() {
            missing.push(format!(
                "usable GNSS fixes ({}): frames have no position",
                t.gnss
            ));
        }
        let mut warnings = pre.warnings.clone();
        if let Some(s) = self.first_unpaired {
            warnings.push(format!(
                "{} image stamps without a partner (colour without depth or the reverse), first at {s} ns",
                self.unpaired
            ));
        }
        if self.lossy_color {
            warnings.push(format!(
                "colour on {} is JPEG: lossy, its colours carry compression artefacts (record png, or the raw topic, for exact colour)",
                self.images.color
            ));
        }
        if self.late_info {
            warnings.push(format!(
                "the first camera_info on {} comes after the first frame; used for the frames before it",
                t.camera_info
            ));
        }
        let no_pos = self.frames.iter().filter(|f| f.position.is_none()).count();
        if no_pos > 0 && self.track.is_some() {
            warnings.push(format!(
                "{no_pos} frames lie outside the GNSS track and have no position"
            ));
        }
        BagInfo {
            path: bag.path.clone(),
            storage: bag.storage,
            size_bytes: bag.size,
            topics: topics.into_values().collect(),
            start_ns: bag.start.map(|v| v as i64),
            end_ns: bag.end.map(|v| v as i64),
            color_topic: Some(self.images.color.clone()),
            depth_topic: Some(self.images.depth.clone()),
            color_lossy: self.lossy_color,
            frames: self.frames.clone(),
            missing,
            warnings,
        }
    }
}

#[cfg(test)]
mod tests {
    //! The state machine on hand-made events: no file involved.
    use super::*;
    use crate::bag::ros::{CompressedImageView, Header, Image};
    use crate::bag::{Topics, metres_to_mm};
    use image::ImageEncoder;

    const W: u32 = 4;
    const H: u32 = 2;

    fn prescan(topics: &[(&str, &str)]) -> Prescan {
        Prescan {
            channels: topics
                .iter()
                .map(|(t, s)| (t.to_string(), (s.to_string(), "cdr".to_string())))
                .collect(),
            present: topics.iter().map(|(t, _)| t.to_string()).collect(),
            track: None,
            fixes: 0,
            warnings: Vec::new(),
        }
    }

    fn chan(topic: &str, schema: &str) -> Chan {
        Chan {
            topic: topic.into(),
            schema: schema.into(),
            encoding: "cdr".into(),
        }
    }

    fn color(stamp: i64, value: u8) -> Vec<u8> {
        Image {
            header: Header::new(stamp, "left"),
            height: H,
            width: W,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: W * 3,
            data: vec![value; (W * H * 3) as usize],
        }
        .encode()
        .unwrap()
    }

    fn depth16(stamp: i64, metres: f32) -> Vec<u8> {
        let mm = metres_to_mm(metres).to_le_bytes();
        Image {
            header: Header::new(stamp, "left"),
            height: H,
            width: W,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: W * 2,
            data: mm.repeat((W * H) as usize),
        }
        .encode()
        .unwrap()
    }

    fn info(stamp: i64, f: f64) -> Vec<u8> {
        CameraInfo {
            header: Header::new(stamp, "left"),
            width: W,
            height: H,
            k: [f, 0.0, 2.0, 0.0, f, 1.0, 0.0, 0.0, 1.0],
            ..CameraInfo::default()
        }
        .encode()
        .unwrap()
    }

    /// A bag of colour, 16-bit depth and camera_info: its prescan and the three channels.
    fn colour_depth16_info(t: &Topics) -> (Prescan, [Chan; 3]) {
        let topics = [
            (t.color.as_str(), ros::IMAGE_SCHEMA),
            (t.depth16.as_str(), ros::IMAGE_SCHEMA),
            (t.camera_info.as_str(), ros::CAMERA_INFO_SCHEMA),
        ];
        (
            prescan(&topics),
            topics.map(|(topic, schema)| chan(topic, schema)),
        )
    }

    fn opts() -> ReadOptions {
        ReadOptions {
            require_gnss: false,
            ..ReadOptions::default()
        }
    }

    #[test]
    fn pairs_by_stamp_in_any_order_and_waits_for_the_first_camera_info() {
        let t = Topics::default();
        let (pre, [c, d, i]) = colour_depth16_info(&t);
        let o = opts();
        let path = Path::new("events");
        let mut asm = Assembler::new(path, &o, &pre, None).unwrap();
        let mut frames: Vec<Frame> = Vec::new();
        let mut out = |f: Frame| {
            frames.push(f);
            Ok(())
        };
        // frame 1 arrives depth first, before any camera_info: it is held
        asm.message(&d, &depth16(1_000, 1.5), &mut out).unwrap();
        asm.message(&c, &color(1_000, 10), &mut out).unwrap();
        // a colour image that never gets its depth
        asm.message(&c, &color(1_500, 99), &mut out).unwrap();
        asm.message(&i, &info(2_000, 500.0), &mut out).unwrap();
        // frame 2, colour first; a second camera_info changes f for frames after it
        asm.message(&c, &color(3_000, 20), &mut out).unwrap();
        asm.message(&i, &info(2_500, 600.0), &mut out).unwrap();
        asm.message(&d, &depth16(3_000, 2.0), &mut out).unwrap();
        asm.finish(&mut out).unwrap();
        let stamps: Vec<i64> = frames.iter().map(|f| f.stamp_ns).collect();
        assert_eq!(stamps, vec![1_000, 3_000]);
        assert_eq!(frames[0].color.rgb[0], 10);
        assert_eq!(frames[0].depth.metres[0], 1.5);
        assert_eq!(frames[0].depth_encoding, DepthEncoding::U16Millimetres);
        // held frame 1 took the first (later-stamped) camera_info; frame 2 the one in force
        assert_eq!(frames[0].intrinsics.fx, 500.0);
        assert_eq!(frames[1].intrinsics.fx, 600.0);
        assert_eq!(frames[1].depth.metres[7], 2.0);
        let bag = BagStats {
            path: path.into(),
            storage: super::super::Storage::Mcap,
            size: 0,
            counts: BTreeMap::new(),
            start: None,
            end: None,
        };
        let report = asm.info(&bag, &pre);
        assert_eq!(report.frames.len(), 2);
        let w = report.warnings.join("\n");
        assert!(w.contains("1 image stamps without a partner"), "{w}");
        assert!(w.contains("comes after the first frame"), "{w}");
    }

    /// The frames a reader of stamps' assembler (held to the end, wanting `wanted`) gives
    /// once finished, after `feed` sent it messages on the colour, depth and camera_info
    /// channels through the sink it is handed (which collects into the cell it is shown).
    fn held_to_the_end(
        wanted: &[i64],
        feed: impl FnOnce(
            &mut Assembler<'_>,
            [&Chan; 3],
            &mut dyn FnMut(Frame) -> crate::Result<()>,
            &std::cell::RefCell<Vec<Frame>>,
        ),
    ) -> Vec<Frame> {
        let t = Topics::default();
        let (pre, [c, d, i]) = colour_depth16_info(&t);
        let o = opts();
        let wanted = wanted.iter().copied().collect();
        let mut asm = Assembler::new(Path::new("events"), &o, &pre, Some(wanted)).unwrap();
        asm.hold_until_finish();
        let frames = std::cell::RefCell::new(Vec::<Frame>::new());
        let mut out = |f: Frame| {
            frames.borrow_mut().push(f);
            Ok(())
        };
        feed(&mut asm, [&c, &d, &i], &mut out, &frames);
        asm.finish(&mut out).unwrap();
        frames.into_inner()
    }

    /// A reader of stamps meets camera_infos in any order (the window, then the walk back):
    /// each frame still gets the latest stamped at or before it, and all come at the end.
    #[test]
    fn held_to_the_end_frames_take_the_camera_info_in_force_whatever_the_order_met() {
        let frames = held_to_the_end(&[1_000, 3_000], |asm, [c, d, i], mut out, frames| {
            asm.message(i, &info(2_500, 600.0), &mut out).unwrap();
            asm.message(c, &color(1_000, 10), &mut out).unwrap();
            asm.message(d, &depth16(1_000, 1.5), &mut out).unwrap();
            assert!(!asm.has_all_wanted());
            asm.message(c, &color(3_000, 20), &mut out).unwrap();
            asm.message(d, &depth16(3_000, 2.0), &mut out).unwrap();
            assert!(
                asm.has_all_wanted() && frames.borrow().is_empty(),
                "held to the end"
            );
            assert!(!asm.has_info_by(1_000));
            // the walk back finds the one in force at the first frame, then an older one
            asm.message(i, &info(900, 500.0), &mut out).unwrap();
            asm.message(i, &info(100, 500.0), &mut out).unwrap();
            assert!(asm.has_info_by(1_000));
        });
        let got: Vec<(i64, f64)> = frames
            .iter()
            .map(|f| (f.stamp_ns, f.intrinsics.fx))
            .collect();
        assert_eq!(got, vec![(1_000, 500.0), (3_000, 600.0)]);
    }

    /// Held to the end, a camera whose intrinsics change with every message (more of them
    /// than a stream keeps) still gives its first frame the one the walk back finds.
    #[test]
    fn the_walk_backs_camera_info_is_kept_however_many_came_after_it() {
        let frames = held_to_the_end(&[1_000], |asm, [c, d, i], mut out, _| {
            for n in 0..(MAX_INFOS as i64 + 10) {
                let stamp = 2_000 + n;
                asm.message(i, &info(stamp, 600.0 + n as f64), &mut out)
                    .unwrap();
            }
            asm.message(c, &color(1_000, 10), &mut out).unwrap();
            asm.message(d, &depth16(1_000, 1.5), &mut out).unwrap();
            assert!(!asm.has_info_by(1_000));
            asm.message(i, &info(900, 500.0), &mut out).unwrap();
            assert!(
                asm.has_info_by(1_000),
                "the walk back's camera_info is kept"
            );
        });
        assert_eq!(frames[0].intrinsics.fx, 500.0);
    }

    #[test]
    fn raw_colour_wins_over_compressed_and_compressed_alone_is_used() {
        let t = Topics::default();
        let compressed = format!("{}/compressed", t.color);
        let both = prescan(&[
            (&t.color, ros::IMAGE_SCHEMA),
            (&compressed, ros::COMPRESSED_IMAGE_SCHEMA),
            (&t.depth, ros::IMAGE_SCHEMA),
        ]);
        let it = ImageTopics::choose(&t, |x| both.present.contains(x)).unwrap();
        assert_eq!(
            (it.color.as_str(), it.color_compressed),
            (t.color.as_str(), false)
        );
        let alone = prescan(&[
            (&compressed, ros::COMPRESSED_IMAGE_SCHEMA),
            (&t.depth16, ros::IMAGE_SCHEMA),
            (&t.camera_info, ros::CAMERA_INFO_SCHEMA),
        ]);
        let o = opts();
        let mut asm = Assembler::new(Path::new("events"), &o, &alone, None).unwrap();
        assert!(asm.image_topics().color_compressed);
        // a 4 × 2 PNG, pixel values 7
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&[7u8; 24], W, H, image::ExtendedColorType::Rgb8)
            .unwrap();
        let msg = CompressedImageView {
            header: Header::new(5_000, "left"),
            format: "rgb8; png compressed rgb8".into(),
            data: &png,
        }
        .encode()
        .unwrap();
        let mut frames = Vec::new();
        let mut out = |f: Frame| {
            frames.push(f);
            Ok(())
        };
        let ci = chan(&t.camera_info, ros::CAMERA_INFO_SCHEMA);
        asm.message(&ci, &info(0, 500.0), &mut out).unwrap();
        asm.message(
            &chan(&compressed, ros::COMPRESSED_IMAGE_SCHEMA),
            &msg,
            &mut out,
        )
        .unwrap();
        asm.message(
            &chan(&t.depth16, ros::IMAGE_SCHEMA),
            &depth16(5_000, 1.0),
            &mut out,
        )
        .unwrap();
        asm.finish(&mut out).unwrap();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].color.rgb, vec![7u8; 24]);
        // a wrongly typed compressed topic is refused by name
        let wrong = prescan(&[
            (&compressed, ros::IMAGE_SCHEMA),
            (&t.depth16, ros::IMAGE_SCHEMA),
            (&t.camera_info, ros::CAMERA_INFO_SCHEMA),
        ]);
        let e = Assembler::new(Path::new("events"), &o, &wrong, None)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("expected sensor_msgs/msg/CompressedImage"),
            "{e}"
        );
    }
}
