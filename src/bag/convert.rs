//! A rosbag2 sqlite3 bag rewritten as one MCAP file, message for message: what the
//! archive stores of a sqlite3 bag, so that every archived bag is one MCAP file with a
//! chunk index for random access.
//!
//! # What is kept
//!
//! Every message of every storage file, in recording order, with its CDR bytes unchanged
//! and its `timestamp` as both log and publish time; each topic as a channel (message
//! encoding = the topic's serialization format) with a `ros2msg` schema named by its type.
//! The schema text is the bag's own (`message_definitions`, rosbag2 Iron and later), else
//! haulm's for the types it reads ([`super::ros`]), else empty (MCAP allows a schema
//! without data; haulm only needs the name). A metadata record `rosbag2` names the
//! source storage and its file names.
//!
//! The output is a function of the bag's content and file names only (zstd chunks
//! compressed single-threaded, no dates, no paths), so converting the same bag twice gives
//! the same bytes and the archive, which identifies bags by SHA-256, sees it once.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use super::ros;
use super::rosbag2::SqliteBag;
use crate::{Error, Result};

/// haulm's own `ros2msg` text for the types it reads.
fn known_msgdef(type_name: &str) -> Option<&'static str> {
    let norm = type_name.replace("/msg/", "/");
    [
        (ros::IMAGE_SCHEMA, ros::IMAGE_MSGDEF),
        (ros::CAMERA_INFO_SCHEMA, ros::CAMERA_INFO_MSGDEF),
        (ros::NAVSATFIX_SCHEMA, ros::NAVSATFIX_MSGDEF),
        (ros::COMPRESSED_IMAGE_SCHEMA, ros::COMPRESSED_IMAGE_MSGDEF),
    ]
    .into_iter()
    .find(|(name, _)| name.replace("/msg/", "/") == norm)
    .map(|(_, def)| def)
}

/// What a conversion wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Converted {
    /// Messages written.
    pub messages: u64,
    /// The sqlite3 files read, in order.
    pub files: Vec<String>,
}

/// Rewrite the sqlite3 bag `bag` (its storage `files`, in order) as the MCAP file `out`.
/// Errors name the bag, or `out` when writing fails.
pub fn sqlite_to_mcap(bag: &Path, files: &[std::path::PathBuf], out: &Path) -> Result<Converted> {
    let src = SqliteBag::open(bag, files)?;
    let f = File::create(out).map_err(|e| Error::io(out, e))?;
    let werr = |e: mcap::McapError| Error::bag(out, format!("writing MCAP: {e}"));
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .profile("ros2")
        .library(format!("haulm {}", crate::VERSION))
        .create(BufWriter::with_capacity(1 << 20, f))
        .map_err(werr)?;
    let mut schemas: HashMap<String, u16> = HashMap::new();
    let mut channels: HashMap<String, u16> = HashMap::new();
    let mut sequence: HashMap<u16, u32> = HashMap::new();
    let mut messages = 0u64;
    // every topic gets its channel, even one without messages, as rosbag2 lists it
    let topics = src.topics()?;
    for (name, (t, _)) in &topics {
        let schema = match schemas.get(&t.type_name) {
            Some(&id) => id,
            None => {
                let (encoding, text) = match src.message_definition(&t.type_name) {
                    Some((enc, text)) if !text.is_empty() => (enc, text),
                    _ => (
                        "ros2msg".to_string(),
                        known_msgdef(&t.type_name).unwrap_or("").to_string(),
                    ),
                };
                let id = w
                    .add_schema(&t.type_name, &encoding, text.as_bytes())
                    .map_err(werr)?;
                schemas.insert(t.type_name.clone(), id);
                id
            }
        };
        let id = w
            .add_channel(schema, name, &t.serialization, &BTreeMap::new())
            .map_err(werr)?;
        channels.insert(name.clone(), id);
    }
    src.for_each(None, |m| {
        let Some(&channel_id) = channels.get(&m.topic.name) else {
            return Err(Error::bag(
                bag,
                format!("message on {}, a topic not listed", m.topic.name),
            ));
        };
        let time = u64::try_from(m.timestamp).map_err(|_| {
            Error::bag(
                bag,
                format!(
                    "{} message at {} ns, before 1970 (MCAP times are unsigned)",
                    m.topic.name, m.timestamp
                ),
            )
        })?;
        let seq = sequence.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: time,
            publish_time: time,
        };
        w.write_to_known_channel(&header, m.data).map_err(werr)?;
        messages += 1;
        Ok(())
    })?;
    let names = src.file_names();
    let meta = BTreeMap::from([
        ("storage_identifier".to_string(), "sqlite3".to_string()),
        ("relative_file_paths".to_string(), names.join(",")),
    ]);
    w.write_metadata(&mcap::records::Metadata {
        name: "rosbag2".into(),
        metadata: meta,
    })
    .map_err(werr)?;
    w.finish().map_err(werr)?;
    Ok(Converted {
        messages,
        files: names,
    })
}
