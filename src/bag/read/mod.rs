//! Reading S21 bags: topics, frames (colour + depth + intrinsics + GNSS pose), streaming,
//! from MCAP files and from rosbag2 sqlite3 bags alike.
//!
//! # Method
//!
//! 1. **Open** ([`super::rosbag2::resolve`]). A folder is a rosbag2 bag: its `*.db3` files
//!    (one recording, however many) or its one MCAP file. A file starting with the SQLite
//!    magic is a sqlite3 bag; anything else must be MCAP ([`mcap_file`]).
//! 2. **GNSS pass** ([`prescan`]). Fixes are few and small, so they are read first: in an
//!    indexed MCAP only the chunks holding the GNSS topic, in sqlite3 only that topic's
//!    rows, else by a scan. They make the [`Track`] that gives each frame its position
//!    and heading.
//! 3. **Frame pass.** One streaming pass in recording order (memory: one chunk or row plus
//!    the frame being assembled) feeds every message to the [`assemble`] state machine,
//!    which pairs colour and depth by `header.stamp` and attaches the intrinsics in force.
//!    When a bag has both depth topics, the `32FC1` one is used (it keeps sub-millimetre
//!    depth) and the 16-bit one is ignored. Colour may be a raw `Image` or image_transport's
//!    `CompressedImage` (the raw topic wins when both are there); see [`pixels`].
//! 4. **Random access** ([`read_frames_at`]): in an indexed MCAP, the same assembly over
//!    only the chunks whose log times lie around the wanted stamps, stopping after the
//!    chunk that completes the last of them, with the `camera_info`s of those chunks; the
//!    latest one before them is read backwards through the index only when none there is
//!    in force at the first frame. Otherwise, or when that window misses a frame, a scan
//!    that decodes only the wanted frames' pixels.
//!
//! Positions and headings come from the track ([`super::gnss`]); a frame more than
//! [`TrackParams::max_extrapolation_s`] outside the track has neither (with a warning).
//!
//! Intrinsics (fx, fy, cx, cy) come from P's left 3 × 3 — these are rectified images, for
//! which ROS defines P as the intrinsics — or from K when P is zero; an all-zero K is an
//! error either way. The baseline comes from the right camera's P (`−P[3] / P[0]`).
//!
//! # Failure modes
//!
//! Every error names the file or folder ([`Error::Bag`], or [`Error::Io`] when the OS
//! refuses): empty, not MCAP nor sqlite3, truncated or corrupt;
//! a bag from another driver (the expected topics and the ones found are listed); no
//! `camera_info` or an all-zero K; image data shorter than height × step; an unknown
//! encoding or compression; colour and depth of different sizes; no GNSS or only `NO_FIX`
//! fixes (unless [`ReadOptions::require_gnss`] is off, when frames have no position).

pub mod assemble;
mod chunks;
mod mcap_file;
pub mod pixels;
mod prescan;
mod sqlite;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Serialize;

use super::Topics;
use super::gnss::{Track, TrackParams};
use super::rosbag2::{self, BagPath};
use crate::frame::{DepthEncoding, Frame, GeoPosition, Heading};
use crate::{Error, Result};
use assemble::Assembler;
use mcap_file::McapBag;
use sqlite::SqliteSource;

pub use assemble::{ImageTopics, MAX_HELD, MAX_PENDING};
pub use chunks::Decompressed;
pub use pixels::{
    DecodedColor, color_from_compressed, color_from_image, depth_from_compressed, depth_from_image,
    intrinsics_from,
};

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

/// How a bag is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Storage {
    /// One MCAP file.
    Mcap,
    /// rosbag2 sqlite3: one or more `*.db3` files.
    Sqlite3,
}

impl std::fmt::Display for Storage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Storage::Mcap => "MCAP",
            Storage::Sqlite3 => "rosbag2 sqlite3",
        })
    }
}

/// What a bag holds: `haulm inspect`'s answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BagInfo {
    /// The bag (file or folder).
    pub path: PathBuf,
    /// MCAP or sqlite3.
    pub storage: Storage,
    /// Size of its storage files.
    pub size_bytes: u64,
    /// Every topic with its type and message count, by name.
    pub topics: Vec<TopicInfo>,
    /// Earliest message log time, ns.
    pub start_ns: Option<i64>,
    /// Latest message log time, ns.
    pub end_ns: Option<i64>,
    /// The topic the colour came from (raw `Image` or `CompressedImage`).
    pub color_topic: Option<String>,
    /// The topic the depth came from.
    pub depth_topic: Option<String>,
    /// Whether the colour was JPEG: lossy, with compression artefacts in the colours the
    /// plant segmentation reads.
    pub color_lossy: bool,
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
    let mut bag = Source::open(path)?;
    let mcap = match &mut bag {
        Source::Sqlite(s) => return s.topics(),
        Source::Mcap(m) => m,
    };
    if let Some(t) = mcap.summary_topics() {
        return Ok(t);
    }
    mcap.scan(|_, _| Ok(()))?;
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    for ((topic, schema, enc), n) in &mcap.stats().counts {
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
    let mut bag = Source::open(path)?;
    let pre = bag.prescan(opts)?;
    let mut asm = Assembler::new(path, opts, &pre, None)?;
    bag.scan(|ch, m| asm.message(ch, m.data, &mut f))?;
    asm.finish(&mut f)?;
    Ok(asm.info(&bag.stats(), &pre))
}

/// The frames at these stamps (`header.stamp`, ns), in the order asked. Uses the chunk
/// index to read only the chunks around the stamps; falls back to a scan when the bag has
/// no index or the window misses a frame. A stamp with no frame is an error.
pub fn read_frames_at(path: &Path, opts: &ReadOptions, stamps_ns: &[i64]) -> Result<Vec<Frame>> {
    BagReader::default().read_frames_at(path, opts, stamps_ns)
}

/// [`read_frames_at`] for many reads of the same bags (a season): each bag's GNSS pass is
/// made once, at its first read, and shared by the later ones. A recorder interleaves the
/// fixes with the images in its chunks, so the GNSS pass of an indexed MCAP decompresses
/// most chunks of the drive; made again for every frame, a drive of n frames would be
/// decompressed n times. The frames are those [`read_frames_at`] gives.
#[derive(Default)]
pub struct BagReader {
    passes: std::sync::Mutex<Passes>,
    decompressed: std::sync::Mutex<Decompressed>,
}

/// Per bag: the options its GNSS pass was made with, and the pass.
type Passes = HashMap<PathBuf, Vec<(ReadOptions, Arc<Prescan>)>>;

impl BagReader {
    /// See [`read_frames_at`].
    ///
    /// # Errors
    /// As [`read_frames_at`].
    pub fn read_frames_at(
        &self,
        path: &Path,
        opts: &ReadOptions,
        stamps_ns: &[i64],
    ) -> Result<Vec<Frame>> {
        if stamps_ns.is_empty() {
            return Ok(Vec::new());
        }
        let mut bag = Source::open(path)?;
        let got = self
            .prescan(path, &mut bag, opts)
            .and_then(|pre| frames_at(path, &mut bag, &pre, opts, stamps_ns));
        *self.decompressed.lock().unwrap_or_else(|e| e.into_inner()) += bag.decompressed();
        got
    }

    /// What the reads so far decompressed, GNSS passes included.
    pub fn decompressed(&self) -> Decompressed {
        *self.decompressed.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// GNSS passes made so far (one per bag and options).
    pub fn gnss_passes(&self) -> usize {
        let passes = self.passes.lock().unwrap_or_else(|e| e.into_inner());
        passes.values().map(Vec::len).sum()
    }

    fn prescan(&self, path: &Path, bag: &mut Source, opts: &ReadOptions) -> Result<Arc<Prescan>> {
        let known = |passes: &Passes| {
            passes
                .get(path)?
                .iter()
                .find(|(o, _)| o == opts)
                .map(|(_, p)| p.clone())
        };
        // A poisoned lock only means another read panicked: the passes stored are whole.
        let lock = || self.passes.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = known(&lock()) {
            return Ok(p);
        }
        // Made outside the lock, so that other bags' reads go on meanwhile; two threads
        // that both miss make the same pass.
        let pre = Arc::new(bag.prescan(opts)?);
        let mut passes = lock();
        if let Some(p) = known(&passes) {
            return Ok(p);
        }
        passes
            .entry(path.to_path_buf())
            .or_default()
            .push((opts.clone(), pre.clone()));
        Ok(pre)
    }
}

fn frames_at(
    path: &Path,
    bag: &mut Source,
    pre: &Prescan,
    opts: &ReadOptions,
    stamps_ns: &[i64],
) -> Result<Vec<Frame>> {
    let wanted: BTreeSet<i64> = stamps_ns.iter().copied().collect();
    let mut found: HashMap<i64, Frame> = HashMap::new();
    let mut keep = |fr: Frame| {
        found.insert(fr.stamp_ns, fr);
        Ok(())
    };
    // Stamps far apart are read window by window: one window from the first to the last
    // would decompress every chunk between (a whole drive, for frames over its first and
    // last plots).
    let span = mcap_file::BEFORE_NS + mcap_file::AFTER_NS;
    let mut runs: Vec<BTreeSet<i64>> = Vec::new();
    for &s in &wanted {
        match runs.last_mut() {
            Some(run) if run.last().is_some_and(|&l| s - l <= span) => {
                run.insert(s);
            }
            _ => runs.push(BTreeSet::from([s])),
        }
    }
    let mut indexed = true;
    for run in &runs {
        indexed = bag.indexed_window(opts, pre, run, &mut keep)?;
        if !indexed {
            break;
        }
    }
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
        let mut asm = Assembler::new(path, opts, pre, Some(missing))?;
        bag.scan(|ch, m| asm.message(ch, m.data, &mut keep))?;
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
pub struct Chan {
    /// Topic name.
    pub topic: String,
    /// Message type (`sensor_msgs/msg/Image`), empty if the channel has none.
    pub schema: String,
    /// Message encoding (`cdr`).
    pub encoding: String,
}

/// One message as a source streams it.
struct Msg<'a> {
    /// Log time, ns.
    log_time: u64,
    data: &'a [u8],
}

/// What the GNSS pass learned.
pub struct Prescan {
    /// Topic → (schema, encoding), from the summary or the scan.
    pub channels: BTreeMap<String, (String, String)>,
    /// Topics with at least one message (or all channels when counts are unknown).
    pub present: BTreeSet<String>,
    /// The GNSS track, if there were usable fixes.
    pub track: Option<Track>,
    /// Fixes read.
    pub fixes: usize,
    /// Odd things seen so far.
    pub warnings: Vec<String>,
}

/// What a source's scan counted, for [`BagInfo`].
struct BagStats {
    path: PathBuf,
    storage: Storage,
    size: u64,
    counts: BTreeMap<(String, String, String), u64>,
    start: Option<u64>,
    end: Option<u64>,
}

/// A bag, whichever its storage.
enum Source {
    // boxed: the MCAP source holds its parsed summary inline, 3.5 times the sqlite one
    Mcap(Box<McapBag>),
    Sqlite(SqliteSource),
}

impl Source {
    fn open(path: &Path) -> Result<Self> {
        Ok(match rosbag2::resolve(path)? {
            BagPath::Mcap(p) => Source::Mcap(Box::new(McapBag::open(&p)?)),
            BagPath::Sqlite { bag, files } => Source::Sqlite(SqliteSource::open(&bag, &files)?),
        })
    }

    fn prescan(&mut self, opts: &ReadOptions) -> Result<Prescan> {
        match self {
            Source::Mcap(b) => b.prescan(opts),
            Source::Sqlite(b) => b.prescan(opts),
        }
    }

    fn scan(&mut self, f: impl FnMut(&Chan, Msg) -> Result<()>) -> Result<()> {
        match self {
            Source::Mcap(b) => b.scan(f),
            Source::Sqlite(b) => b.scan(f),
        }
    }

    /// See [`McapBag::indexed_window`]; false (scan instead) for sqlite3.
    fn indexed_window(
        &mut self,
        opts: &ReadOptions,
        pre: &Prescan,
        wanted: &BTreeSet<i64>,
        keep: &mut impl FnMut(Frame) -> Result<()>,
    ) -> Result<bool> {
        match self {
            Source::Mcap(b) => b.indexed_window(opts, pre, wanted, keep),
            Source::Sqlite(_) => Ok(false),
        }
    }

    fn decompressed(&self) -> Decompressed {
        match self {
            Source::Mcap(b) => b.decompressed(),
            Source::Sqlite(_) => Decompressed::default(),
        }
    }

    fn stats(&self) -> BagStats {
        match self {
            Source::Mcap(b) => b.stats(),
            Source::Sqlite(b) => b.stats(),
        }
    }
}
