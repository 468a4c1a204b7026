//! Reading S21 bags: topics, frames (colour + depth + intrinsics + GNSS pose), streaming.
//!
//! # Method
//!
//! 1. **Open.** The file must be non-empty and start with the MCAP magic. Its summary
//!    (channels, statistics, chunk index) is read from the footer when there is one; a
//!    missing or damaged summary, or one that leans on the data section for its channels
//!    ([`super::raw::index_is_usable`]), only means the reader scans instead of seeking.
//! 2. **GNSS pass.** Fixes are few and small, so they are read first: through the chunk
//!    index, only the chunks holding the GNSS topic, or by a scan when the bag has no
//!    index. They make the [`Track`] that gives each frame its position and heading.
//! 3. **Frame pass.** One streaming pass in file order (memory: one chunk plus the frame
//!    being assembled). Colour and depth with equal `header.stamp` are paired in a small
//!    pending map ([`MAX_PENDING`] stamps; older unpaired images are reported and dropped).
//!    When a bag has both depth topics, the `32FC1` one is used (it keeps sub-millimetre
//!    depth) and the 16-bit one is ignored.
//!    The intrinsics in force are those of the latest `camera_info` stamped at or before
//!    the frame. If the first `camera_info` only comes after a frame, that frame waits for
//!    it (at most [`MAX_HELD`] frames) and takes it, with a warning: the driver publishes
//!    constant intrinsics, so the later message describes the same camera.
//! 4. **Random access** ([`read_frames_at`]): the same assembly over only the chunks whose
//!    log times lie around the wanted stamps, plus the latest `camera_info` before them
//!    (read backwards through the index); a scan when that window misses a frame.
//!
//! Positions and headings come from the track ([`super::gnss`]); a frame more than
//! [`TrackParams::max_extrapolation_s`] outside the track has neither (with a warning).
//!
//! Intrinsics (fx, fy, cx, cy) come from P's left 3 × 3 — these are rectified images, for
//! which ROS defines P as the intrinsics — or from K when P is zero; an all-zero K is an
//! error either way. The baseline comes from the right camera's P (`−P[3] / P[0]`).
//!
//! # Pixels
//!
//! `bgr8` is swapped to RGB, `rgb8` taken as is; `32FC1` is metres, `16UC1`/`mono16`
//! millimetres (0 → NaN); `is_bigendian` is honoured; NaN/±Inf → NaN; rows whose `step`
//! exceeds width × bytes-per-pixel are cropped to the width.
//!
//! # Failure modes
//!
//! Every error names the file ([`Error::Bag`], or [`Error::Io`] when the OS refuses):
//! empty, not MCAP, truncated or corrupt;
//! a bag from another driver (the expected topics and the ones found are listed); no
//! `camera_info` or an all-zero K; image data shorter than height × step; an unknown
//! encoding; colour and depth of different sizes; no GNSS or only `NO_FIX` fixes (unless
//! [`ReadOptions::require_gnss`] is off, when frames have no position).

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::sans_io::indexed_reader::ReadOrder;
use mcap::sans_io::{IndexedReaderOptions, LinearReaderOptions};
use serde::Serialize;

use super::Topics;
use super::gnss::{Track, TrackParams};
use super::mm_to_metres;
use super::ros::{self, CameraInfo, ImageView, NavSatFix};
use crate::frame::{
    ColorImage, DepthEncoding, DepthImage, Frame, GeoPosition, Heading, Intrinsics,
};
use crate::{Error, Result};

/// Unpaired stamps kept while waiting for their partner image.
pub const MAX_PENDING: usize = 8;
/// Complete frames kept while waiting for the first `camera_info`.
pub const MAX_HELD: usize = 4;
/// The largest record the reader accepts (a corrupt length fails instead of allocating).
const RECORD_LIMIT: usize = 1 << 30;

/// Where the intrinsics come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IntrinsicsSource {
    /// The bag's `camera_info` (the default; a bag without one is an error).
    #[default]
    CameraInfo,
    /// [`Intrinsics::report_s21`], only on explicit request (`--intrinsics report`).
    Report,
}

/// How to read a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// Topic names.
    pub topics: Topics,
    /// Where the intrinsics come from.
    pub intrinsics: IntrinsicsSource,
    /// Whether a bag without usable GNSS is an error (the default) or gives frames
    /// without position and heading.
    pub require_gnss: bool,
    /// How positions and headings are derived from the track.
    pub track: TrackParams,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            topics: Topics::default(),
            intrinsics: IntrinsicsSource::CameraInfo,
            require_gnss: true,
            track: TrackParams::default(),
        }
    }
}

/// One topic of the bag.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/Image`), empty if the channel has none.
    pub schema: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Messages on it.
    pub count: u64,
}

/// One frame found in the bag.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameInfo {
    /// Position in the bag, from 0.
    pub index: usize,
    /// `header.stamp`, ns since the epoch.
    pub stamp_ns: i64,
    /// Interpolated camera position.
    pub position: Option<GeoPosition>,
    /// Direction of travel.
    pub heading: Option<Heading>,
    /// How the depth was encoded.
    pub depth_encoding: DepthEncoding,
    /// Fraction of pixels with a finite positive depth.
    pub valid_depth_fraction: f64,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// What a bag holds: `haulm inspect`'s answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BagInfo {
    /// The bag.
    pub path: PathBuf,
    /// File size.
    pub size_bytes: u64,
    /// Every topic with its type and message count, by name.
    pub topics: Vec<TopicInfo>,
    /// Earliest message log time, ns.
    pub start_ns: Option<i64>,
    /// Latest message log time, ns.
    pub end_ns: Option<i64>,
    /// The frames, in bag order.
    pub frames: Vec<FrameInfo>,
    /// What an S21 bag could have and this one lacks (not fatal).
    pub missing: Vec<String>,
    /// Things that were odd but did not stop the read.
    pub warnings: Vec<String>,
}

/// The topics of any MCAP file with their types and message counts, from its summary
/// statistics when it has them, else by a scan: what `haulm inspect` still shows of a bag
/// it cannot read frames from.
pub fn list_topics(path: &Path) -> Result<Vec<TopicInfo>> {
    let mut bag = OpenBag::open(path)?;
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    if let Some(summary) = &bag.summary
        && let Some(stats) = &summary.stats
    {
        for (id, c) in &summary.channels {
            let e = topics.entry(c.topic.clone()).or_insert_with(|| TopicInfo {
                topic: c.topic.clone(),
                schema: c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                message_encoding: c.message_encoding.clone(),
                count: 0,
            });
            e.count += stats.channel_message_counts.get(id).copied().unwrap_or(0);
        }
        return Ok(topics.into_values().collect());
    }
    bag.scan(|_, _| Ok(()))?;
    for ((topic, schema, enc), n) in &bag.counts {
        topics
            .entry(topic.clone())
            .or_insert_with(|| TopicInfo {
                topic: topic.clone(),
                schema: schema.clone(),
                message_encoding: enc.clone(),
                count: 0,
            })
            .count += n;
    }
    Ok(topics.into_values().collect())
}

/// Read every frame and describe the bag (what `haulm inspect` prints).
pub fn inspect(path: &Path, opts: &ReadOptions) -> Result<BagInfo> {
    for_each_frame(path, opts, |_| Ok(()))
}

/// Stream the frames of a bag through `f`, in bag order; memory stays bounded by about
/// one frame plus one chunk. An error from `f` stops the read and is returned.
pub fn for_each_frame(
    path: &Path,
    opts: &ReadOptions,
    mut f: impl FnMut(Frame) -> Result<()>,
) -> Result<BagInfo> {
    let mut bag = OpenBag::open(path)?;
    let pre = bag.prescan(opts)?;
    let mut asm = Assembler::new(path, opts, &pre, None)?;
    bag.scan(|ch, m| asm.message(ch, m, &mut f))?;
    asm.finish(&mut f)?;
    Ok(asm.info(&bag, &pre))
}

/// The frames at these stamps (`header.stamp`, ns), in the order asked. Uses the chunk
/// index to read only the chunks around the stamps; falls back to a scan when the bag has
/// no index or the window misses a frame. A stamp with no frame is an error.
pub fn read_frames_at(path: &Path, opts: &ReadOptions, stamps_ns: &[i64]) -> Result<Vec<Frame>> {
    if stamps_ns.is_empty() {
        return Ok(Vec::new());
    }
    let wanted: BTreeSet<i64> = stamps_ns.iter().copied().collect();
    let mut bag = OpenBag::open(path)?;
    let pre = bag.prescan(opts)?;
    let mut found: HashMap<i64, Frame> = HashMap::new();
    let mut keep = |fr: Frame| {
        found.insert(fr.stamp_ns, fr);
        Ok(())
    };
    let indexed = bag.indexed_window(opts, &pre, &wanted, &mut keep)?;
    if !indexed || wanted.iter().any(|s| !found.contains_key(s)) {
        let missing: BTreeSet<i64> = wanted
            .iter()
            .copied()
            .filter(|s| !found.contains_key(s))
            .collect();
        let mut keep = |fr: Frame| {
            found.insert(fr.stamp_ns, fr);
            Ok(())
        };
        let mut asm = Assembler::new(path, opts, &pre, Some(missing))?;
        bag.scan(|ch, m| asm.message(ch, m, &mut keep))?;
        asm.finish(&mut keep)?;
    }
    // frames are megabytes: move each out at its last request, clone only for repeats
    let mut left: HashMap<i64, usize> = HashMap::new();
    for s in stamps_ns {
        *left.entry(*s).or_insert(0) += 1;
    }
    let mut out = Vec::with_capacity(stamps_ns.len());
    for s in stamps_ns {
        let n = left.get_mut(s).map_or(0, |n| {
            *n -= 1;
            *n
        });
        let fr = if n == 0 {
            found.remove(s)
        } else {
            found.get(s).cloned()
        };
        out.push(fr.ok_or_else(|| {
            Error::bag(
                path,
                format!("no frame with header.stamp {s} ns in the bag"),
            )
        })?);
    }
    Ok(out)
}

/// A channel as the frame assembler needs it.
#[derive(Debug, Clone)]
struct Chan {
    topic: String,
    schema: String,
    encoding: String,
}

/// One message handed to the assembler.
struct Msg<'a> {
    log_time: u64,
    data: &'a [u8],
}

/// What the GNSS pass learned.
struct Prescan {
    /// Topic → (schema, encoding), from the summary or the scan.
    channels: BTreeMap<String, (String, String)>,
    /// Topics with at least one message (or all channels when counts are unknown).
    present: BTreeSet<String>,
    track: Option<Track>,
    fixes: usize,
    warnings: Vec<String>,
}

struct OpenBag {
    path: PathBuf,
    file: File,
    size: u64,
    summary: Option<mcap::Summary>,
    counts: BTreeMap<(String, String, String), u64>,
    start: Option<u64>,
    end: Option<u64>,
    summary_warning: Option<String>,
}

fn mcap_err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::bag(path, format!("{what}: {e}"))
}

impl OpenBag {
    fn open(path: &Path) -> Result<Self> {
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
        if size == 0 {
            return Err(Error::bag(path, "empty file (0 bytes), not an MCAP bag"));
        }
        let mut head = [0u8; 8];
        let n = read_up_to(&mut file, &mut head).map_err(|e| Error::io(path, e))?;
        if head[..n] != mcap::MAGIC[..n] || n < mcap::MAGIC.len() {
            let shown: String = head[..n]
                .iter()
                .map(|&b| {
                    if b.is_ascii_graphic() {
                        (b as char).to_string()
                    } else {
                        format!("\\x{b:02x}")
                    }
                })
                .collect();
            return Err(Error::bag(
                path,
                format!("not an MCAP file (starts with \"{shown}\", not the MCAP magic)"),
            ));
        }
        let (summary, summary_warning) = match super::raw::read_summary(&mut file, size) {
            Ok(s) => (s, None),
            Err(e) => (
                None,
                Some(format!(
                    "summary not usable on its own ({e}); the bag was scanned instead"
                )),
            ),
        };
        Ok(OpenBag {
            path: path.to_path_buf(),
            file,
            size,
            summary,
            counts: BTreeMap::new(),
            start: None,
            end: None,
            summary_warning,
        })
    }

    fn indexable(&self) -> bool {
        self.summary
            .as_ref()
            .is_some_and(super::raw::index_is_usable)
    }

    /// Stream every message in file order.
    fn scan(&mut self, mut f: impl FnMut(&Chan, Msg) -> Result<()>) -> Result<()> {
        self.file
            .seek(SeekFrom::Start(0))
            .map_err(|e| Error::io(&self.path, e))?;
        let src = BufReader::with_capacity(1 << 20, &self.file);
        let reader = mcap::io::MessageReader::new_with_options(
            src,
            LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT),
        );
        // (channel, count) by id while streaming; names are resolved once at the end
        let mut chans: HashMap<u16, (Chan, u64)> = HashMap::new();
        self.counts.clear();
        self.start = None;
        self.end = None;
        for (seen, m) in reader.enumerate() {
            let m = m.map_err(|e| {
                mcap_err(
                    &self.path,
                    &format!("truncated or corrupt MCAP after {seen} messages"),
                    e,
                )
            })?;
            let (ch, n) = chans.entry(m.channel.id).or_insert_with(|| {
                let ch = Chan {
                    topic: m.channel.topic.clone(),
                    schema: m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    encoding: m.channel.message_encoding.clone(),
                };
                (ch, 0)
            });
            *n += 1;
            self.start = Some(self.start.map_or(m.log_time, |s| s.min(m.log_time)));
            self.end = Some(self.end.map_or(m.log_time, |s| s.max(m.log_time)));
            f(
                ch,
                Msg {
                    log_time: m.log_time,
                    data: &m.data,
                },
            )?;
        }
        for (ch, n) in chans.into_values() {
            *self
                .counts
                .entry((ch.topic, ch.schema, ch.encoding))
                .or_insert(0) += n;
        }
        Ok(())
    }

    /// Messages of `topics` through the chunk index, in log-time order.
    fn indexed(
        &mut self,
        options: IndexedReaderOptions,
        mut f: impl FnMut(&Chan, Msg) -> Result<bool>,
    ) -> Result<()> {
        let Some(summary) = &self.summary else {
            return Ok(());
        };
        let chans: HashMap<u16, Chan> = summary
            .channels
            .iter()
            .map(|(id, c)| {
                (
                    *id,
                    Chan {
                        topic: c.topic.clone(),
                        schema: c
                            .schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default(),
                        encoding: c.message_encoding.clone(),
                    },
                )
            })
            .collect();
        super::raw::indexed_messages(
            &self.path,
            &mut self.file,
            self.size,
            summary,
            options,
            |header, data| {
                let Some(ch) = chans.get(&header.channel_id) else {
                    return Err(Error::bag(
                        &self.path,
                        format!("message on unknown channel {}", header.channel_id),
                    ));
                };
                f(
                    ch,
                    Msg {
                        log_time: header.log_time,
                        data,
                    },
                )
            },
        )
    }

    /// The channel list and the GNSS track.
    fn prescan(&mut self, opts: &ReadOptions) -> Result<Prescan> {
        let gnss = opts.topics.gnss.clone();
        let mut fixes: Vec<NavSatFix> = Vec::new();
        let mut bad_fixes = 0usize;
        let mut first_bad = None;
        let mut take_fix = |ch: &Chan, m: &Msg| {
            if ch.topic != gnss {
                return;
            }
            match NavSatFix::decode(m.data) {
                Ok(f) => fixes.push(f),
                Err(e) => {
                    bad_fixes += 1;
                    first_bad.get_or_insert_with(|| e.to_string());
                }
            }
        };
        let mut channels = BTreeMap::new();
        let mut present = BTreeSet::new();
        if self.indexable() {
            let summary = self.summary.as_ref().expect("indexable implies summary");
            let counts = summary.stats.as_ref().map(|s| &s.channel_message_counts);
            for (id, c) in &summary.channels {
                let schema = c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                channels.insert(c.topic.clone(), (schema, c.message_encoding.clone()));
                if counts.is_none_or(|m| m.get(id).copied().unwrap_or(0) > 0) {
                    present.insert(c.topic.clone());
                }
            }
            // include_topics with no matching channel would mean *all* topics
            if summary
                .channels
                .values()
                .any(|c| c.topic == opts.topics.gnss)
            {
                let o = IndexedReaderOptions::new()
                    .include_topics([opts.topics.gnss.clone()])
                    .with_order(ReadOrder::File)
                    .with_record_length_limit(RECORD_LIMIT);
                self.indexed(o, |ch, m| {
                    take_fix(ch, &m);
                    Ok(true)
                })?;
            }
        } else {
            let mut seen = BTreeMap::new();
            self.scan(|ch, m| {
                seen.entry(ch.topic.clone())
                    .or_insert_with(|| (ch.schema.clone(), ch.encoding.clone()));
                take_fix(ch, &m);
                Ok(())
            })?;
            present = seen.keys().cloned().collect();
            channels = seen;
        }
        let mut warnings: Vec<String> = self.summary_warning.iter().cloned().collect();
        if let Some(e) = first_bad {
            warnings.push(format!("{bad_fixes} GNSS fixes undecodable (first: {e})"));
        }
        let n = fixes.len();
        let track = Track::new(&fixes, opts.track);
        if let Some(t) = &track
            && t.dropped > 0
        {
            warnings.push(format!(
                "{} of {n} GNSS fixes unusable (NO_FIX, non-finite or 0°, 0°) and skipped",
                t.dropped
            ));
        }
        Ok(Prescan {
            channels,
            present,
            track,
            fixes: n,
            warnings,
        })
    }

    /// Assemble the frames at `wanted` from the chunks around them. Returns false when the
    /// bag has no index to do it with.
    fn indexed_window(
        &mut self,
        opts: &ReadOptions,
        pre: &Prescan,
        wanted: &BTreeSet<i64>,
        keep: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<bool> {
        if !self.indexable() {
            return Ok(false);
        }
        let (Some(&lo), Some(&hi)) = (wanted.first(), wanted.last()) else {
            return Ok(true);
        };
        let t = &opts.topics;
        let have = |topic: &str| pre.channels.contains_key(topic);
        // Recorders log a message shortly after its stamp; allow a generous window.
        const BEFORE_NS: i64 = 1_000_000_000;
        const AFTER_NS: i64 = 10_000_000_000;
        let start = lo.saturating_sub(BEFORE_NS).max(0) as u64;
        let end = hi.saturating_add(AFTER_NS).max(0) as u64;
        let path = self.path.clone();
        let mut asm = Assembler::new(&path, opts, pre, Some(wanted.clone()))?;
        // The camera_infos in force: walk back from the window's end to the first one
        // stamped at or before the earliest frame.
        let infos: Vec<&String> = [&t.camera_info, &t.right_camera_info]
            .into_iter()
            .filter(|x| have(x))
            .collect();
        if !infos.is_empty() {
            let mut got: Vec<(u64, Vec<u8>, Chan)> = Vec::new();
            let o = IndexedReaderOptions::new()
                .include_topics(infos.iter().map(|s| s.to_string()))
                .with_order(ReadOrder::ReverseLogTime)
                .ending_at(end)
                .with_record_length_limit(RECORD_LIMIT);
            let left = t.camera_info.clone();
            let mut left_found = false;
            self.indexed(o, |ch, m| {
                got.push((m.log_time, m.data.to_vec(), ch.clone()));
                if ch.topic == left
                    && let Ok(ci) = CameraInfo::decode(m.data)
                    && ci.header.stamp.to_ns() <= lo
                {
                    left_found = true;
                }
                Ok(!left_found)
            })?;
            for (log_time, data, ch) in got.iter().rev() {
                asm.message(
                    ch,
                    Msg {
                        log_time: *log_time,
                        data,
                    },
                    keep,
                )?;
            }
        }
        let images: Vec<String> = [&t.color, &t.depth, &t.depth16]
            .into_iter()
            .filter(|x| have(x))
            .cloned()
            .collect();
        if images.is_empty() {
            return Ok(true);
        }
        let o = IndexedReaderOptions::new()
            .include_topics(images)
            .with_order(ReadOrder::File)
            .starting_at(start)
            .ending_at(end)
            .with_record_length_limit(RECORD_LIMIT);
        self.indexed(o, |ch, m| {
            asm.message(ch, m, keep)?;
            Ok(true)
        })?;
        asm.finish(keep)?;
        Ok(true)
    }
}

fn read_up_to(f: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match f.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// A colour image and a depth image waiting for each other.
#[derive(Default)]
struct Pending {
    color: Option<ColorImage>,
    depth: Option<(DepthImage, DepthEncoding)>,
}

/// Turns a stream of messages into frames.
struct Assembler<'a> {
    path: &'a Path,
    opts: &'a ReadOptions,
    track: Option<&'a Track>,
    depth_topic: String,
    /// camera_infos so far: (stamp, intrinsics), consecutive duplicates merged.
    infos: Vec<(i64, Intrinsics)>,
    baseline_m: Option<f64>,
    pending: BTreeMap<i64, Pending>,
    held: VecDeque<(i64, ColorImage, DepthImage, DepthEncoding)>,
    wanted: Option<BTreeSet<i64>>,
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
    fn new(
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
        if !has(&t.color) || !(has(&t.depth) || has(&t.depth16)) {
            return Err(Error::bag(
                path,
                format!(
                    "not a MultiSense S21 bag: expected colour on {}, depth on {} or {}, camera_info on {}, GNSS on {}; found {}",
                    t.color,
                    t.depth,
                    t.depth16,
                    t.camera_info,
                    t.gnss,
                    topic_list(pre)
                ),
            ));
        }
        for topic in [&t.color, &t.depth, &t.depth16] {
            check_type(topic, ros::IMAGE_SCHEMA)?;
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
        // 32FC1 is the more precise of the two; 16-bit only when it is all there is.
        let depth_topic = if has(&t.depth) {
            t.depth.clone()
        } else {
            t.depth16.clone()
        };
        Ok(Assembler {
            path,
            opts,
            track: pre.track.as_ref(),
            depth_topic,
            infos: Vec::new(),
            baseline_m: None,
            pending: BTreeMap::new(),
            held: VecDeque::new(),
            wanted,
            frames: Vec::new(),
            unpaired: 0,
            first_unpaired: None,
            late_info: false,
        })
    }

    fn err(&self, topic: &str, stamp: i64, reason: impl std::fmt::Display) -> Error {
        Error::bag(self.path, format!("{topic} at stamp {stamp} ns: {reason}"))
    }

    fn message(
        &mut self,
        ch: &Chan,
        m: Msg,
        out: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<()> {
        let t = &self.opts.topics;
        if ch.topic == t.color || ch.topic == self.depth_topic {
            self.release_held(out)?;
            let v = ImageView::decode(m.data).map_err(|e| {
                Error::bag(self.path, format!("{} message undecodable: {e}", ch.topic))
            })?;
            let stamp = v.header.stamp.to_ns();
            if self.wanted.as_ref().is_some_and(|w| !w.contains(&stamp)) {
                return Ok(());
            }
            if ch.topic == t.color {
                let c = color_from_image(&v).map_err(|e| self.err(&ch.topic, stamp, e))?;
                self.pending.entry(stamp).or_default().color = Some(c);
            } else {
                let d = depth_from_image(&v).map_err(|e| self.err(&ch.topic, stamp, e))?;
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
            let ci = CameraInfo::decode(m.data).map_err(|e| {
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
            if self.infos.last().is_none_or(|(_, last)| *last != k) {
                self.infos.push((stamp, k));
                if self.infos.len() > 64 {
                    self.infos.remove(0);
                }
            }
            for h in &self.held {
                self.late_info |= stamp > h.0;
            }
        }
        Ok(())
    }

    /// Emit the frames that waited for the first camera_info, once it is there. Called on
    /// the next image after it (so a right camera_info sent with it is in too) and at the end.
    fn release_held(&mut self, out: &mut impl FnMut(Frame) -> Result<()>) -> Result<()> {
        if self.infos.is_empty() {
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
                &self.opts.topics.color,
                stamp,
                format!(
                    "colour is {}×{} but depth is {}×{}: they must be registered pixel for pixel",
                    c.width, c.height, d.width, d.height
                ),
            ));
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

    fn finish(&mut self, out: &mut impl FnMut(Frame) -> Result<()>) -> Result<()> {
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

    fn info(&self, bag: &OpenBag, pre: &Prescan) -> BagInfo {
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
            size_bytes: bag.size,
            topics: topics.into_values().collect(),
            start_ns: bag.start.map(|v| v as i64),
            end_ns: bag.end.map(|v| v as i64),
            frames: self.frames.clone(),
            missing,
            warnings,
        }
    }
}

/// Intrinsics of a `camera_info`: P's left 3 × 3 for rectified images, else K.
pub fn intrinsics_from(ci: &CameraInfo) -> std::result::Result<Intrinsics, String> {
    if ci.k.iter().all(|&v| v == 0.0) {
        return Err("camera_info K is all zero (uncalibrated camera)".into());
    }
    let p = &ci.p;
    let (fx, fy, cx, cy) = if p[0] > 0.0 && p[5] > 0.0 {
        (p[0], p[5], p[2], p[6])
    } else {
        (ci.k[0], ci.k[4], ci.k[2], ci.k[5])
    };
    let k = Intrinsics {
        fx,
        fy,
        cx,
        cy,
        width: ci.width,
        height: ci.height,
        baseline_m: None,
    };
    if !k.is_usable() {
        return Err(format!(
            "camera_info intrinsics unusable: fx {fx}, fy {fy}, cx {cx}, cy {cy}, {}×{}",
            ci.width, ci.height
        ));
    }
    Ok(k)
}

/// The rows of an image, each cropped to `width × bpp`, after checking the sizes.
fn rows<'v>(
    v: &'v ImageView,
    bpp: usize,
) -> std::result::Result<impl Iterator<Item = &'v [u8]>, String> {
    let (w, h, step) = (v.width as usize, v.height as usize, v.step as usize);
    let row = w
        .checked_mul(bpp)
        .ok_or_else(|| format!("width {w} is absurd"))?;
    if w == 0 || h == 0 {
        return Err(format!("empty image ({w}×{h})"));
    }
    if step < row {
        return Err(format!(
            "step {step} is less than width × {bpp} bytes = {row} ({})",
            v.encoding
        ));
    }
    let need = h
        .checked_mul(step)
        .ok_or_else(|| format!("height {h} × step {step} overflows"))?;
    if v.data.len() < need {
        return Err(format!(
            "data is {} bytes, shorter than height × step = {h} × {step} = {need}",
            v.data.len()
        ));
    }
    Ok(v.data[..need].chunks_exact(step).map(move |r| &r[..row]))
}

/// A colour `Image` (`bgr8` or `rgb8`) as packed RGB.
pub fn color_from_image(v: &ImageView) -> std::result::Result<ColorImage, String> {
    let swap = match v.encoding.as_str() {
        "bgr8" => true,
        "rgb8" => false,
        other => {
            return Err(format!(
                "unknown colour encoding \"{other}\" (accepted: bgr8, rgb8)"
            ));
        }
    };
    let rows = rows(v, 3)?;
    let row_len = v.width as usize * 3;
    // sizes are checked against the data by now, so this allocation is bounded by the
    // message; fill-in-place loops vectorise where pushing pixel by pixel does not
    let mut rgb = vec![0u8; row_len * v.height as usize];
    for (dst, src) in rgb.chunks_exact_mut(row_len).zip(rows) {
        if swap {
            for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                d[0] = s[2];
                d[1] = s[1];
                d[2] = s[0];
            }
        } else {
            dst.copy_from_slice(src);
        }
    }
    Ok(ColorImage {
        width: v.width,
        height: v.height,
        rgb,
    })
}

/// A depth `Image` (`32FC1` metres, `16UC1`/`mono16` millimetres) in metres, NaN = no data.
pub fn depth_from_image(v: &ImageView) -> std::result::Result<(DepthImage, DepthEncoding), String> {
    let be = v.is_bigendian != 0;
    let bpp = match v.encoding.as_str() {
        "32FC1" => 4,
        "16UC1" | "mono16" => 2,
        other => {
            return Err(format!(
                "unknown depth encoding \"{other}\" (accepted: 32FC1, 16UC1, mono16)"
            ));
        }
    };
    let rows = rows(v, bpp)?;
    let w = v.width as usize;
    let mut metres = vec![0f32; w * v.height as usize];
    let enc = if bpp == 4 {
        for (dst, src) in metres.chunks_exact_mut(w).zip(rows) {
            for (d, b) in dst.iter_mut().zip(src.chunks_exact(4)) {
                let b = [b[0], b[1], b[2], b[3]];
                let x = if be {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                };
                *d = if x.is_finite() { x } else { f32::NAN };
            }
        }
        DepthEncoding::Float32Metres
    } else {
        for (dst, src) in metres.chunks_exact_mut(w).zip(rows) {
            for (d, b) in dst.iter_mut().zip(src.chunks_exact(2)) {
                let mm = if be {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                };
                *d = mm_to_metres(mm);
            }
        }
        DepthEncoding::U16Millimetres
    };
    Ok((
        DepthImage {
            width: v.width,
            height: v.height,
            metres,
        },
        enc,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::ros::Header;

    fn view<'a>(enc: &str, w: u32, h: u32, step: u32, be: u8, data: &'a [u8]) -> ImageView<'a> {
        ImageView {
            header: Header::new(0, "x"),
            height: h,
            width: w,
            encoding: enc.into(),
            is_bigendian: be,
            step,
            data,
        }
    }

    #[test]
    fn padded_rows_are_cropped_and_bgr_swapped() {
        // 2×2 bgr8 with step 8 (2 bytes of row padding)
        let data = [1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let c = color_from_image(&view("bgr8", 2, 2, 8, 0, &data)).unwrap();
        assert_eq!(c.rgb, vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        let c = color_from_image(&view("rgb8", 2, 2, 8, 0, &data)).unwrap();
        assert_eq!(c.rgb, vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    }

    #[test]
    fn depth_honours_endianness_and_marks_no_data() {
        let mut le = Vec::new();
        let mut be = Vec::new();
        for v in [1.25f32, f32::INFINITY, f32::NAN, -0.5] {
            le.extend_from_slice(&v.to_le_bytes());
            be.extend_from_slice(&v.to_be_bytes());
        }
        for (bytes, flag) in [(&le, 0), (&be, 1)] {
            let (d, enc) = depth_from_image(&view("32FC1", 4, 1, 16, flag, bytes)).unwrap();
            assert_eq!(enc, DepthEncoding::Float32Metres);
            assert_eq!(d.metres[0], 1.25);
            assert!(d.metres[1].is_nan() && d.metres[2].is_nan());
            assert_eq!(d.metres[3], -0.5);
        }
        let mm_be = [0x06, 0xa4, 0x00, 0x00]; // 1700 mm, then no data
        let (d, enc) = depth_from_image(&view("mono16", 2, 1, 4, 1, &mm_be)).unwrap();
        assert_eq!(enc, DepthEncoding::U16Millimetres);
        assert_eq!(d.metres[0], 1.7);
        assert!(d.metres[1].is_nan());
        let mm_le = [0xa4, 0x06];
        let (d, _) = depth_from_image(&view("16UC1", 1, 1, 2, 0, &mm_le)).unwrap();
        assert_eq!(d.metres[0], 1.7);
    }

    #[test]
    fn short_data_bad_step_and_unknown_encodings_are_refused() {
        let data = [0u8; 11];
        let e = color_from_image(&view("rgb8", 2, 2, 6, 0, &data)).unwrap_err();
        assert!(e.contains("shorter than height × step = 2 × 6 = 12"), "{e}");
        let e = color_from_image(&view("rgb8", 2, 1, 5, 0, &data)).unwrap_err();
        assert!(e.contains("step 5 is less than"), "{e}");
        let e = color_from_image(&view("yuv422", 2, 1, 6, 0, &data)).unwrap_err();
        assert!(e.contains("unknown colour encoding \"yuv422\""), "{e}");
        let e = depth_from_image(&view("8UC1", 2, 1, 2, 0, &data)).unwrap_err();
        assert!(e.contains("unknown depth encoding"), "{e}");
        let e =
            color_from_image(&view("rgb8", u32::MAX, u32::MAX, u32::MAX, 0, &data)).unwrap_err();
        assert!(!e.is_empty());
    }

    #[test]
    fn intrinsics_prefer_p_and_refuse_zero_k() {
        let mut ci = CameraInfo {
            width: 1024,
            height: 544,
            k: [556.0, 0.0, 498.0, 0.0, 556.0, 252.0, 0.0, 0.0, 1.0],
            ..CameraInfo::default()
        };
        let k = intrinsics_from(&ci).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (556.0, 556.0, 498.0, 252.0));
        ci.p = [
            550.0, 0.0, 500.0, 0.0, 0.0, 551.0, 250.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let k = intrinsics_from(&ci).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (550.0, 551.0, 500.0, 250.0));
        ci.k = [0.0; 9];
        assert!(intrinsics_from(&ci).unwrap_err().contains("all zero"));
    }
}
