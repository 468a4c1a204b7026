//! Low-level MCAP access: every record or every message of any bag, whatever its profile.
//!
//! The frame reader ([`super::read`]) only looks at S21 topics; these functions serve the
//! tests that check haulm's reading against foreign bags (foxglove conformance files, the
//! mcap crate's fixtures, rosbag2 bags) and anyone who needs to look at a bag by hand.
//! Both stream: memory is bounded by one record (or one decompressed chunk).
//!
//! Policy for messages whose channel has no Channel record (legal for a record-level
//! reader, meaningless for a message reader): [`for_each_record`] yields them as records;
//! [`for_each_message`] refuses the bag with an error naming the channel id.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::{MessageHeader, Record};
use mcap::sans_io::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, LinearReadEvent, LinearReader,
    LinearReaderOptions, SummaryReadEvent, SummaryReader, SummaryReaderOptions,
};

use super::RECORD_LIMIT;
use super::read::Decompressed;
use crate::{Error, Result};

/// One message with its channel and schema resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage {
    /// Channel id.
    pub channel_id: u16,
    /// Topic.
    pub topic: String,
    /// Schema name, empty for a schemaless channel.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`, `protobuf`, …), empty for a schemaless channel.
    pub schema_encoding: String,
    /// Message encoding (`cdr`, …).
    pub message_encoding: String,
    /// Sequence number.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time: u64,
    /// Publish time, ns.
    pub publish_time: u64,
    /// The payload.
    pub data: Vec<u8>,
}

fn open(path: &Path) -> Result<BufReader<File>> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    Ok(BufReader::with_capacity(1 << 16, f))
}

/// Every record in file order, as a streaming reader sees it: chunks are replaced by the
/// records inside them (decompressed); `MessageIndex` records are skipped. Summary records
/// and the footer are included.
pub fn for_each_record(path: &Path, mut f: impl FnMut(Record<'_>) -> Result<()>) -> Result<()> {
    let mut src = open(path)?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT),
    );
    let mut n = 0usize;
    while let Some(ev) = reader.next_event() {
        let ev = ev.map_err(|e| Error::bag(path, format!("after {n} records: {e}")))?;
        match ev {
            LinearReadEvent::ReadRequest(need) => {
                let got = loop {
                    match src.read(reader.insert(need)) {
                        Ok(k) => break k,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(Error::io(path, e)),
                    }
                };
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                n += 1;
                if opcode == mcap::records::op::MESSAGE_INDEX {
                    continue;
                }
                let rec = mcap::parse_record(opcode, data).map_err(|e| {
                    Error::bag(path, format!("record {n} (op 0x{opcode:02x}): {e}"))
                })?;
                f(rec)?;
            }
        }
    }
    Ok(())
}

/// Every record (see [`for_each_record`]), collected; for small bags.
pub fn read_records(path: &Path) -> Result<Vec<Record<'static>>> {
    let mut v = Vec::new();
    for_each_record(path, |r| {
        v.push(r.into_owned());
        Ok(())
    })?;
    Ok(v)
}

/// Every message in file order with its channel and schema; a message on a channel with
/// no Channel record is an error.
pub fn for_each_message(path: &Path, mut f: impl FnMut(RawMessage) -> Result<()>) -> Result<()> {
    let src = open(path)?;
    let reader = mcap::io::MessageReader::new_with_options(
        src,
        LinearReaderOptions::default().with_record_length_limit(RECORD_LIMIT),
    );
    for (n, m) in reader.enumerate() {
        let m = m.map_err(|e| Error::bag(path, format!("after {n} messages: {e}")))?;
        let (schema_name, schema_encoding) = m
            .channel
            .schema
            .as_ref()
            .map(|s| (s.name.clone(), s.encoding.clone()))
            .unwrap_or_default();
        f(RawMessage {
            channel_id: m.channel.id,
            topic: m.channel.topic.clone(),
            schema_name,
            schema_encoding,
            message_encoding: m.channel.message_encoding.clone(),
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data.into_owned(),
        })?;
    }
    Ok(())
}

/// Every message (see [`for_each_message`]), collected; for small bags.
pub fn read_messages(path: &Path) -> Result<Vec<RawMessage>> {
    let mut v = Vec::new();
    for_each_message(path, |m| {
        v.push(m);
        Ok(())
    })?;
    Ok(v)
}

/// The summary section (channels, statistics, chunk index) from the footer, or `None`
/// for a file written without one.
pub fn read_summary(file: &mut File, size: u64) -> mcap::McapResult<Option<mcap::Summary>> {
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(RECORD_LIMIT),
    );
    while let Some(ev) = reader.next_event() {
        match ev? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                reader.notify_seeked(file.seek(to)?);
            }
        }
    }
    Ok(reader.finish())
}

/// Whether a summary's chunk index can be used without the data section, judged before
/// reading any chunk: it has chunks, every channel they index has its Channel record in
/// the summary, and for chunks without message indexes the statistics count no more
/// channels than the summary repeats (writers may leave channels out of the summary,
/// which is legal but leaves the index unresolvable; haulm then scans).
pub fn index_is_usable(summary: &mcap::Summary) -> bool {
    // Chunks with message indexes say which channels they hold; without them the
    // statistics must vouch that the summary repeats every channel of the file.
    let indexed = summary
        .chunk_indexes
        .iter()
        .all(|c| !c.message_index_offsets.is_empty());
    let counted = summary
        .stats
        .as_ref()
        .is_some_and(|st| st.channel_count as usize == summary.channels.len());
    !summary.chunk_indexes.is_empty()
        && (indexed || counted)
        && summary.chunk_indexes.iter().all(|c| {
            c.message_index_offsets
                .keys()
                .all(|id| summary.channels.contains_key(id))
        })
}

/// Messages through the chunk index of `summary` (order, topics and time bounds from
/// `options`), reading only the chunks needed; `f` returns false to stop early. Returns
/// what was decompressed.
pub(crate) fn indexed_messages(
    path: &Path,
    file: &mut File,
    size: u64,
    summary: &mcap::Summary,
    options: IndexedReaderOptions,
    mut f: impl FnMut(&MessageHeader, &[u8]) -> Result<bool>,
) -> Result<Decompressed> {
    let mut reader = IndexedReader::new_with_options(summary, options)
        .map_err(|e| Error::bag(path, format!("chunk index unusable: {e}")))?;
    let mut buf = Vec::new();
    let mut done = Decompressed::default();
    // chunk data offset → decompressed size, for the count
    let sizes: std::collections::HashMap<u64, u64> = summary
        .chunk_indexes
        .iter()
        .filter_map(|c| Some((c.compressed_data_offset().ok()?, c.uncompressed_size)))
        .collect();
    while let Some(ev) = reader.next_event() {
        let mut request = None;
        match ev.map_err(|e| Error::bag(path, format!("corrupt chunk: {e}")))? {
            IndexedReadEvent::ReadChunkRequest { offset, length } => {
                request = Some((offset, length));
            }
            IndexedReadEvent::Message { header, data } => {
                if !f(&header, data)? {
                    return Ok(done);
                }
            }
        }
        if let Some((offset, length)) = request {
            // checked before allocating: a corrupt index must not ask for gigabytes
            if offset.saturating_add(length as u64) > size {
                return Err(Error::bag(
                    path,
                    format!(
                        "chunk index points past the end of the file ({length} bytes at {offset}, file is {size} bytes); truncated?"
                    ),
                ));
            }
            buf.resize(length, 0);
            file.seek(SeekFrom::Start(offset))
                .and_then(|_| file.read_exact(&mut buf))
                .map_err(|e| Error::io(path, e))?;
            reader
                .insert_chunk_record_data(offset, &buf)
                .map_err(|e| Error::bag(path, format!("corrupt chunk: {e}")))?;
            done.chunks += 1;
            done.bytes += sizes.get(&offset).copied().unwrap_or(0);
        }
    }
    Ok(done)
}

/// Every message in log-time order (ties in file order) through the chunk index, as an
/// indexed reader sees the file; `None` when the file has no summary or chunk index, or
/// a summary that cannot be used on its own (channels or schemas only in the data section).
pub fn read_messages_indexed(path: &Path) -> Result<Option<Vec<RawMessage>>> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
    // A summary may legally lean on the data section (channels repeated without their
    // schemas); such a file has no index usable on its own, like one without a summary.
    let Ok(Some(summary)) = read_summary(&mut file, size) else {
        return Ok(None);
    };
    if summary.chunk_indexes.is_empty() {
        return Ok(None);
    }
    let mut unresolved = false;
    let mut v = Vec::new();
    let options = IndexedReaderOptions::new().with_record_length_limit(RECORD_LIMIT);
    indexed_messages(path, &mut file, size, &summary, options, |h, data| {
        let Some(ch) = summary.channels.get(&h.channel_id) else {
            // the summary does not repeat this channel: the index cannot stand alone
            unresolved = true;
            return Ok(false);
        };
        let (schema_name, schema_encoding) = ch
            .schema
            .as_ref()
            .map(|s| (s.name.clone(), s.encoding.clone()))
            .unwrap_or_default();
        v.push(RawMessage {
            channel_id: ch.id,
            topic: ch.topic.clone(),
            schema_name,
            schema_encoding,
            message_encoding: ch.message_encoding.clone(),
            sequence: h.sequence,
            log_time: h.log_time,
            publish_time: h.publish_time,
            data: data.to_vec(),
        });
        Ok(true)
    })?;
    Ok((!unresolved).then_some(v))
}
