//! The MCAP source: summary, streaming scan, and the chunk index for the GNSS pass and
//! for random access.
//!
//! The file must be non-empty and start with the MCAP magic. Its summary (channels,
//! statistics, chunk index) is read from the footer when there is one; a missing or
//! damaged summary, or one that leans on the data section for its channels
//! ([`super::super::raw::index_is_usable`]), only means the reader scans instead of seeking.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::sans_io::indexed_reader::ReadOrder;
use mcap::sans_io::{IndexedReaderOptions, LinearReaderOptions};

use super::super::RECORD_LIMIT;
use super::super::raw;
use super::super::ros::CameraInfo;
use super::assemble::Assembler;
use super::chunks::{self, Decompressed, Next};
use super::prescan::FixCollector;
use super::{BagStats, Chan, IntrinsicsSource, Msg, Prescan, ReadOptions, Storage, TopicInfo};
use crate::frame::Frame;
use crate::{Error, Result};

/// How much earlier than a frame's stamp its messages may be logged, ns.
pub(super) const BEFORE_NS: i64 = 1_000_000_000;
/// How much later: recorders log a message shortly after its stamp; a generous window.
pub(super) const AFTER_NS: i64 = 10_000_000_000;
/// How long after the message that completes the wanted frames a window read goes on for
/// their camera_info, ns: a driver publishes it beside the images, maybe just after them.
const INFO_AFTER_NS: u64 = 1_000_000_000;

pub(super) struct McapBag {
    path: PathBuf,
    file: File,
    size: u64,
    summary: Option<mcap::Summary>,
    counts: BTreeMap<(String, String, String), u64>,
    start: Option<u64>,
    end: Option<u64>,
    summary_warning: Option<String>,
    /// Whether every message lies in an indexed chunk, once looked at.
    all_chunked: Option<bool>,
    /// What the reads so far decompressed.
    decompressed: Decompressed,
}

fn mcap_err(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::bag(path, format!("{what}: {e}"))
}

impl McapBag {
    pub(super) fn open(path: &Path) -> Result<Self> {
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
        let (summary, summary_warning) = match raw::read_summary(&mut file, size) {
            Ok(s) => (s, None),
            Err(e) => (
                None,
                Some(format!(
                    "summary not usable on its own ({e}); the bag was scanned instead"
                )),
            ),
        };
        Ok(McapBag {
            path: path.to_path_buf(),
            file,
            size,
            summary,
            counts: BTreeMap::new(),
            start: None,
            end: None,
            summary_warning,
            all_chunked: None,
            decompressed: Decompressed::default(),
        })
    }

    fn indexable(&self) -> bool {
        self.summary.as_ref().is_some_and(raw::index_is_usable)
    }

    /// Stream every message in file order: through the chunk index, chunks decompressed
    /// in parallel ([`chunks`]), when every message lies in an indexed chunk; else by a
    /// linear read.
    pub(super) fn scan(&mut self, mut f: impl FnMut(&Chan, Msg) -> Result<()>) -> Result<()> {
        if self.chunked() {
            return self.scan_chunks(None, &mut |ch, m| {
                f(ch, m)?;
                Ok(Next::More)
            });
        }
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

    /// Whether the chunk index covers every message (see [`chunks::all_messages_chunked`]),
    /// found once.
    fn chunked(&mut self) -> bool {
        if self.indexable() && self.all_chunked.is_none() {
            self.all_chunked = Some(chunks::all_messages_chunked(&self.file, self.size));
        }
        self.indexable() && self.all_chunked == Some(true)
    }

    /// The messages of the chunks that hold any of `topics` (all, for `None`) and overlap
    /// `window` (log times, inclusive), in file order, through the parallel chunk reader;
    /// counted into the bag's statistics as [`Self::scan`] counts them. `f` says whether to
    /// go on ([`Next`]).
    fn scan_chunks(
        &mut self,
        filter: Option<(&BTreeSet<String>, u64, u64)>,
        f: &mut dyn FnMut(&Chan, Msg) -> Result<Next>,
    ) -> Result<()> {
        let Some(summary) = &self.summary else {
            return Ok(());
        };
        let chans = channels(summary, |topic| {
            filter.is_none_or(|(t, ..)| t.contains(topic))
        });
        let (lo, hi) = filter.map_or((0, u64::MAX), |(_, lo, hi)| (lo, hi));
        let picked: Vec<&mcap::records::ChunkIndex> = summary
            .chunk_indexes
            .iter()
            .filter(|c| c.message_end_time >= lo && c.message_start_time <= hi)
            .filter(|c| {
                filter.is_none()
                    || c.message_index_offsets.is_empty()
                    || c.message_index_offsets
                        .keys()
                        .any(|id| chans.contains_key(id))
            })
            .collect();
        let whole = filter.is_none();
        let mut counts: HashMap<u16, u64> = HashMap::new();
        let (mut start, mut end) = (None::<u64>, None::<u64>);
        let path = self.path.clone();
        self.decompressed += chunks::for_each_message(
            &path,
            &self.file,
            self.size,
            &picked,
            |h| chans.contains_key(&h.channel_id) && h.log_time >= lo && h.log_time <= hi,
            |h, data| {
                let ch = &chans[&h.channel_id];
                if whole {
                    *counts.entry(h.channel_id).or_insert(0) += 1;
                    start = Some(start.map_or(h.log_time, |s| s.min(h.log_time)));
                    end = Some(end.map_or(h.log_time, |s| s.max(h.log_time)));
                }
                f(
                    ch,
                    Msg {
                        log_time: h.log_time,
                        data,
                    },
                )
            },
        )?;
        if whole {
            self.counts.clear();
            for (id, n) in counts {
                let ch = &chans[&id];
                *self
                    .counts
                    .entry((ch.topic.clone(), ch.schema.clone(), ch.encoding.clone()))
                    .or_insert(0) += n;
            }
            self.start = start;
            self.end = end;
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
        let chans = channels(summary, |_| true);
        self.decompressed += raw::indexed_messages(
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
        )?;
        Ok(())
    }

    /// The channel list and the GNSS track.
    pub(super) fn prescan(&mut self, opts: &ReadOptions) -> Result<Prescan> {
        let mut fixes = FixCollector::new(&opts.topics.gnss);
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
                    fixes.take(&ch.topic, m.data);
                    Ok(true)
                })?;
            }
        } else {
            let mut seen = BTreeMap::new();
            self.scan(|ch, m| {
                seen.entry(ch.topic.clone())
                    .or_insert_with(|| (ch.schema.clone(), ch.encoding.clone()));
                fixes.take(&ch.topic, m.data);
                Ok(())
            })?;
            present = seen.keys().cloned().collect();
            channels = seen;
        }
        Ok(fixes.finish(
            channels,
            present,
            self.summary_warning.iter().cloned().collect(),
            opts,
        ))
    }

    /// Read the frames at `wanted` from the chunks logged between [`BEFORE_NS`] before the
    /// first and [`AFTER_NS`] after the last, stopping soon after the chunk that completes
    /// the last of them (callers split stamps far apart into several windows). The
    /// camera_infos come from the same chunks; only when none there is stamped at or before
    /// the first frame are earlier chunks walked back for the one in force. Returns false
    /// (the caller scans) when the bag has no index to do it with, or no camera_info in or
    /// before the window.
    pub(super) fn indexed_window(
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
        let start = lo.saturating_sub(BEFORE_NS).max(0) as u64;
        let end = hi.saturating_add(AFTER_NS).max(0) as u64;
        let path = self.path.clone();
        let mut asm = Assembler::new(&path, opts, pre, Some(wanted.clone()))?;
        asm.hold_until_finish();
        let infos: Vec<String> = [&t.camera_info, &t.right_camera_info]
            .into_iter()
            .filter(|x| have(x))
            .cloned()
            .collect();
        let it = asm.image_topics();
        let images: Vec<String> = [&it.color, &it.depth]
            .into_iter()
            .filter(|x| have(x))
            .cloned()
            .collect();
        // include_topics with nothing in it would mean every topic
        if images.is_empty() {
            return Ok(true);
        }
        let topics: BTreeSet<String> = images.iter().chain(&infos).cloned().collect();
        // Once the frames are complete the read stops after the chunk where their camera_info
        // is in (one stamped at or after the last frame), else goes on only through the
        // chunks logged within INFO_AFTER_NS of the message that completed them (a driver
        // may log camera_info just after the images); then, with none in force at the first
        // frame, it walks back.
        let report = opts.intrinsics == IntrinsicsSource::Report;
        let mut done_at: Option<u64> = None;
        let mut next = |asm: &Assembler, log_time: u64| -> Next {
            if !asm.has_all_wanted() {
                return Next::More;
            }
            let at = *done_at.get_or_insert(log_time);
            if report || asm.has_info_by_or_after(hi) {
                Next::Stop
            } else {
                Next::Until(at.saturating_add(INFO_AFTER_NS))
            }
        };
        if self.chunked() {
            self.scan_chunks(Some((&topics, start, end)), &mut |ch, m| {
                asm.message(ch, m.data, keep)?;
                Ok(next(&asm, m.log_time))
            })?;
        } else {
            let o = IndexedReaderOptions::new()
                .include_topics(topics.iter().cloned())
                .with_order(ReadOrder::File)
                .starting_at(start)
                .ending_at(end)
                .with_record_length_limit(RECORD_LIMIT);
            // (the indexed reader stops at once, not at a chunk's end: read the window whole)
            self.indexed(o, |ch, m| {
                asm.message(ch, m.data, keep)?;
                Ok(true)
            })?;
        }
        // The camera_info in force at the first frame was published before the window:
        // walk back from the window's start to it (a bag may send camera_info once).
        if !report && have(&t.camera_info) && !asm.has_info_by(lo) && start > 0 {
            let mut got: Vec<(Vec<u8>, Chan)> = Vec::new();
            let o = IndexedReaderOptions::new()
                .include_topics(infos.iter().cloned())
                .with_order(ReadOrder::ReverseLogTime)
                .ending_before(start)
                .with_record_length_limit(RECORD_LIMIT);
            let left = t.camera_info.clone();
            self.indexed(o, |ch, m| {
                got.push((m.data.to_vec(), ch.clone()));
                let found = ch.topic == left
                    && CameraInfo::decode(m.data).is_ok_and(|ci| ci.header.stamp.to_ns() <= lo);
                Ok(!found)
            })?;
            for (data, ch) in got.iter().rev() {
                asm.message(ch, data, keep)?;
            }
        }
        // No camera_info around the frames nor before them (one logged later in the bag):
        // the caller's scan finds it as a streaming read does.
        if !report && !asm.has_info_by(i64::MAX) {
            return Ok(false);
        }
        asm.finish(keep)?;
        Ok(true)
    }

    /// What the reads so far decompressed.
    pub(super) fn decompressed(&self) -> Decompressed {
        self.decompressed
    }

    /// What the scan learned, for [`BagInfo`](super::BagInfo).
    pub(super) fn stats(&self) -> BagStats {
        BagStats {
            path: self.path.clone(),
            storage: Storage::Mcap,
            size: self.size,
            counts: self.counts.clone(),
            start: self.start,
            end: self.end,
        }
    }

    /// The topics from the summary statistics, when it has them.
    pub(super) fn summary_topics(&self) -> Option<Vec<TopicInfo>> {
        let summary = self.summary.as_ref()?;
        let stats = summary.stats.as_ref()?;
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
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
        Some(topics.into_values().collect())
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

/// The summary's channels whose topic `keep` accepts, by id, as the chunk walk reads them.
fn channels(summary: &mcap::Summary, keep: impl Fn(&str) -> bool) -> HashMap<u16, Chan> {
    summary
        .channels
        .iter()
        .filter(|(_, c)| keep(&c.topic))
        .map(|(id, c)| {
            let schema = c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            let chan = Chan {
                topic: c.topic.clone(),
                schema,
                encoding: c.message_encoding.clone(),
            };
            (*id, chan)
        })
        .collect()
}
