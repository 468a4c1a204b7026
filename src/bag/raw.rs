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
use std::io::{BufReader, Read};
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::{Error, Result};

/// The largest record accepted (a corrupt length fails instead of allocating).
const RECORD_LIMIT: usize = 1 << 30;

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
