//! The chunks of an indexed MCAP, decompressed in parallel and walked without copies.
//!
//! # Method
//!
//! The summary's chunk index says where every chunk lies, how it is compressed and how
//! large it is once decompressed, so chunks need not be read one after another as a
//! streaming reader must. The chunks wanted are taken in file order in batches (at most
//! [`BATCH_BYTES`] decompressed, or a few per thread; the first batch is one chunk per
//! thread, since a reader looking for one frame usually stops after it); within a batch
//! each chunk is read with a positional read and decompressed on its own rayon task
//! straight into a buffer of its decompressed size (zstd, lz4 or none; a non-zero CRC is
//! checked); then the batch's records are walked in file order and every message handed
//! out as a slice of its chunk's buffer — no per-message copy. Buffers are reused from
//! batch to batch.
//!
//! Messages come out in file order, exactly as a linear scan of the chunks meets them.
//! Memory: one batch of decompressed chunks.
//!
//! # Failure modes
//!
//! A chunk past the end of the file, a record running past its chunk, a wrong
//! decompressed size or CRC, an unknown compression: [`Error::Bag`] naming the file and
//! the chunk's offset.

use std::fs::File;
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::Path;

use mcap::records::{ChunkIndex, MessageHeader, op};
use rayon::prelude::*;

use super::super::RECORD_LIMIT;
use crate::{Error, Result};

/// What reading cost: chunks decompressed and their bytes once decompressed. Counted so
/// that tests and benches can say how much of a bag a read touched without timing it.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Decompressed {
    /// Chunks decompressed.
    pub chunks: u64,
    /// Their decompressed size, bytes.
    pub bytes: u64,
}

impl std::ops::AddAssign for Decompressed {
    fn add_assign(&mut self, o: Self) {
        self.chunks += o.chunks;
        self.bytes += o.bytes;
    }
}

/// Decompressed bytes held at once, at most (one chunk larger than this is read alone).
pub const BATCH_BYTES: u64 = 64 << 20;

/// Opcode, record length, start and end time, uncompressed size, CRC: the chunk record's
/// fixed head before its compression string.
const CHUNK_HEAD: usize = 1 + 8 + 8 + 8 + 8 + 4;

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

fn u64_at(b: &[u8], i: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[i..i + 8]);
    u64::from_le_bytes(a)
}

/// Whether every message of the file's data section lies in a chunk, by walking the record
/// headers of the data section (one small positional read per record outside the chunks).
/// A writer may legally leave messages outside chunks; the chunk index does not list them.
pub fn all_messages_chunked(file: &File, size: u64) -> bool {
    let mut at = 8u64; // the magic
    let mut head = [0u8; 9];
    while at + 9 <= size {
        if file.read_exact_at(&mut head, at).is_err() {
            return false;
        }
        let len = u64_at(&head, 1);
        match head[0] {
            op::MESSAGE => return false,
            op::DATA_END | op::FOOTER => return true,
            // the summary section starts with these; the data section ended before it
            op::CHUNK_INDEX | op::STATISTICS | op::SUMMARY_OFFSET => return true,
            _ => {}
        }
        match at.checked_add(9).and_then(|a| a.checked_add(len)) {
            Some(next) => at = next,
            None => return false,
        }
    }
    false
}

/// One chunk read and decompressed into a reused buffer.
fn load_chunk(
    path: &Path,
    file: &File,
    size: u64,
    ci: &ChunkIndex,
    raw: &mut Vec<u8>,
    out: &mut Vec<u8>,
) -> Result<()> {
    let bad = |why: String| {
        Error::bag(
            path,
            format!("corrupt chunk at byte {}: {why}", ci.chunk_start_offset),
        )
    };
    let end = ci.chunk_start_offset.checked_add(ci.chunk_length);
    if end.is_none_or(|e| e > size) {
        return Err(Error::bag(
            path,
            format!(
                "chunk index points past the end of the file ({} bytes at {}, file is {size} bytes); truncated?",
                ci.chunk_length, ci.chunk_start_offset
            ),
        ));
    }
    if ci.chunk_length > RECORD_LIMIT as u64 || ci.uncompressed_size > RECORD_LIMIT as u64 {
        return Err(bad(format!(
            "{} bytes ({} decompressed), more than the {RECORD_LIMIT}-byte record limit",
            ci.chunk_length, ci.uncompressed_size
        )));
    }
    raw.resize(ci.chunk_length as usize, 0);
    file.read_exact_at(raw, ci.chunk_start_offset)
        .map_err(|e| Error::io(path, e))?;
    let r = &raw[..];
    if r.len() < CHUNK_HEAD + 4 || r[0] != op::CHUNK {
        return Err(bad("not a chunk record".into()));
    }
    let uncompressed = u64_at(r, 25);
    let crc = u32_at(r, 33);
    let clen = u32_at(r, 37) as usize;
    let at = CHUNK_HEAD + 4;
    let Some(compression) = r.get(at..at + clen) else {
        return Err(bad("compression name runs past the chunk".into()));
    };
    let at = at + clen;
    if r.len() < at + 8 {
        return Err(bad("records length runs past the chunk".into()));
    }
    let n = u64_at(r, at) as usize;
    let Some(data) = r.get(at + 8..at + 8 + n) else {
        return Err(bad(format!("{n} bytes of records run past the chunk")));
    };
    if uncompressed > RECORD_LIMIT as u64 {
        return Err(bad(format!("{uncompressed} bytes decompressed")));
    }
    let want = uncompressed as usize;
    let got = match compression {
        b"" => {
            if data.len() != want {
                return Err(bad(format!(
                    "uncompressed chunk of {} bytes, index says {want}",
                    data.len()
                )));
            }
            out.clear();
            out.extend_from_slice(data);
            want
        }
        b"zstd" => {
            // Into the spare capacity, not a zero-filled buffer; a reused buffer's pages are
            // already mapped. More than `want` bytes does not fit and is an error.
            out.clear();
            out.reserve_exact(want);
            zstd::bulk::Decompressor::new()
                .and_then(|mut d| d.decompress_to_buffer(data, out))
                .map_err(|e| bad(format!("zstd: {e}")))?
        }
        b"lz4" => {
            out.resize(want, 0);
            let mut d = lz4::Decoder::new(data).map_err(|e| bad(format!("lz4: {e}")))?;
            let mut filled = 0;
            while filled < want {
                match d.read(&mut out[filled..]) {
                    Ok(0) => break,
                    Ok(k) => filled += k,
                    Err(e) => return Err(bad(format!("lz4: {e}"))),
                }
            }
            let mut extra = [0u8; 1];
            if d.read(&mut extra).map_err(|e| bad(format!("lz4: {e}")))? != 0 {
                return Err(bad(format!("lz4 data decompresses past {want} bytes")));
            }
            filled
        }
        other => {
            return Err(bad(format!(
                "unknown compression \"{}\"",
                String::from_utf8_lossy(other)
            )));
        }
    };
    if got != want {
        return Err(bad(format!("decompressed to {got} bytes, expected {want}")));
    }
    if crc != 0 {
        let c = crc32fast::hash(out);
        if c != crc {
            return Err(bad(format!(
                "CRC {c:08x} of the decompressed records, chunk says {crc:08x}"
            )));
        }
    }
    Ok(())
}

/// What a reader wants after a message ([`for_each_message`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Go on.
    More,
    /// Go on only through chunks whose first message is logged at or before this time, ns.
    Until(u64),
    /// Stop once this chunk is walked.
    Stop,
}

/// Walk the records of one decompressed chunk, handing each message `want` accepts to `f`,
/// and fold what `f` said into `next`. A `Stop` still hands out the rest of the chunk: a
/// reader that has its frames may still want the camera_info logged beside them, and the
/// chunk is decompressed already.
fn walk(
    path: &Path,
    ci: &ChunkIndex,
    buf: &[u8],
    want: &impl Fn(&MessageHeader) -> bool,
    f: &mut impl FnMut(&MessageHeader, &[u8]) -> Result<Next>,
    next: &mut Next,
) -> Result<()> {
    let bad = |why: String| {
        Error::bag(
            path,
            format!("corrupt chunk at byte {}: {why}", ci.chunk_start_offset),
        )
    };
    let mut at = 0usize;
    while at < buf.len() {
        if buf.len() - at < 9 {
            return Err(bad("a record header runs past the chunk".into()));
        }
        let opcode = buf[at];
        let len = u64_at(buf, at + 1);
        let body_at = at + 9;
        let Some(body) = usize::try_from(len)
            .ok()
            .and_then(|l| buf.get(body_at..body_at.checked_add(l)?))
        else {
            return Err(bad(format!("a record of {len} bytes runs past the chunk")));
        };
        at = body_at + body.len();
        if opcode != op::MESSAGE {
            continue;
        }
        if body.len() < 22 {
            return Err(bad("a message record shorter than its header".into()));
        }
        let header = MessageHeader {
            channel_id: u16_at(body, 0),
            sequence: u32_at(body, 2),
            log_time: u64_at(body, 6),
            publish_time: u64_at(body, 14),
        };
        if want(&header) {
            *next = match (*next, f(&header, &body[22..])?) {
                (Next::Stop, _) | (_, Next::Stop) => Next::Stop,
                (Next::Until(a), Next::Until(b)) => Next::Until(a.min(b)),
                (Next::Until(a), Next::More) | (Next::More, Next::Until(a)) => Next::Until(a),
                (Next::More, Next::More) => Next::More,
            };
        }
    }
    Ok(())
}

/// The messages of `chunks` that `want` accepts, in file order, each as a slice of its
/// decompressed chunk; `f` says whether to go on ([`Next`]). Returns what was
/// decompressed. See the module docs.
pub fn for_each_message(
    path: &Path,
    file: &File,
    size: u64,
    chunks: &[&ChunkIndex],
    want: impl Fn(&MessageHeader) -> bool,
    mut f: impl FnMut(&MessageHeader, &[u8]) -> Result<Next>,
) -> Result<Decompressed> {
    let mut order: Vec<&ChunkIndex> = chunks.to_vec();
    order.sort_by_key(|c| c.chunk_start_offset);
    let threads = rayon::current_num_threads().max(1);
    let mut per_batch = threads;
    let mut done = Decompressed::default();
    // (compressed, decompressed) buffers, one pair per chunk of a batch, reused.
    let mut bufs: Vec<(Vec<u8>, Vec<u8>)> = Vec::new();
    let mut next = Next::More;
    // A chunk logged after the reader's limit ends the walk (whatever the batch held).
    let within = |next: Next, c: &ChunkIndex| match next {
        Next::Until(t) => c.message_start_time <= t,
        _ => true,
    };
    let mut i = 0;
    while i < order.len() && within(next, order[i]) {
        let mut j = i;
        let mut bytes = 0u64;
        while j < order.len()
            && j - i < per_batch
            && (j == i || bytes < BATCH_BYTES)
            && within(next, order[j])
        {
            bytes = bytes.saturating_add(order[j].uncompressed_size);
            j += 1;
        }
        let batch = &order[i..j];
        if bufs.len() < batch.len() {
            bufs.resize_with(batch.len(), Default::default);
        }
        let loaded: Vec<Result<()>> = batch
            .par_iter()
            .zip(bufs.par_iter_mut())
            .map(|(ci, (raw, out))| load_chunk(path, file, size, ci, raw, out))
            .collect();
        // the whole batch was decompressed, whether or not the walk gets to all of it
        for (r, (_, out)) in loaded.iter().zip(&bufs) {
            if r.is_ok() {
                done += Decompressed {
                    chunks: 1,
                    bytes: out.len() as u64,
                };
            }
        }
        for ((ci, r), (_, out)) in batch.iter().zip(loaded).zip(&bufs) {
            r?;
            if !within(next, ci) {
                return Ok(done);
            }
            walk(path, ci, out, &want, &mut f, &mut next)?;
            if next == Next::Stop {
                return Ok(done);
            }
        }
        i = j;
        per_batch = 2 * threads;
    }
    Ok(done)
}
