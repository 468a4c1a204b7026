//! A small CDR (XCDR1) reader and writer, as ROS 2 uses it on the wire and in MCAP.
//!
//! # Format
//!
//! Bytes 0–3 are the encapsulation header: `00 01` is little-endian CDR, `00 00`
//! big-endian; the two option bytes that follow are ignored (Fast-DDS records its trailing
//! padding there). Every primitive is aligned to its own size, counted from byte 4, the
//! first byte after the header. Strings are a `u32` length that counts the trailing NUL,
//! then the bytes; sequences are a `u32` count and then the elements, each aligned as its
//! type; fixed arrays have no count; nested structures add no alignment of their own.
//!
//! # Failure modes
//!
//! Every read is bounds-checked and returns [`Error::Decode`] naming the field. Lengths
//! read from the data are checked against the bytes that remain *before* anything is
//! allocated, so a hostile length cannot ask for gigabytes. XCDR2 (representation ids
//! 0x0006 and up) is refused with a clear message rather than misread.

use crate::{Error, Result};

/// Representation id of little-endian XCDR1 (`CDR_LE`).
const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Representation id of big-endian XCDR1 (`CDR_BE`).
const CDR_BE: [u8; 2] = [0x00, 0x00];

/// A cursor over one CDR-encoded message.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> CdrReader<'a> {
    /// Start reading `data`, which must begin with the 4-byte encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<Self> {
        if data.len() < 4 {
            return Err(Error::Decode(format!(
                "CDR message of {} bytes is shorter than its 4-byte header",
                data.len()
            )));
        }
        let big_endian = match [data[0], data[1]] {
            CDR_LE => false,
            CDR_BE => true,
            [a, b] => {
                return Err(Error::Decode(format!(
                    "CDR representation 0x{a:02x}{b:02x} is not plain XCDR1 (CDR_LE 0x0001 or CDR_BE 0x0000)"
                )));
            }
        };
        Ok(CdrReader {
            buf: data,
            pos: 4,
            big_endian,
        })
    }

    /// Whether the encapsulation is big-endian.
    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// The offset in the message buffer (header included).
    pub fn position(&self) -> usize {
        self.pos
    }

    fn align(&mut self, n: usize, what: &str) -> Result<()> {
        let off = (self.pos - 4) % n;
        if off != 0 {
            let pad = n - off;
            if self.remaining() < pad {
                return Err(self.short(what, pad));
            }
            self.pos += pad;
        }
        Ok(())
    }

    fn short(&self, what: &str, need: usize) -> Error {
        Error::Decode(format!(
            "CDR message ends in {what}: needs {need} bytes at offset {}, {} left",
            self.pos,
            self.remaining()
        ))
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        if self.remaining() < n {
            return Err(self.short(what, n));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        self.align(N, what)?;
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    /// A `uint8` (also `byte`, `char`).
    pub fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.take(1, what)?[0])
    }

    /// An `int8`.
    pub fn i8(&mut self, what: &str) -> Result<i8> {
        Ok(self.u8(what)? as i8)
    }

    /// A `bool` (any non-zero byte is true, as rmw implementations read it).
    pub fn bool(&mut self, what: &str) -> Result<bool> {
        Ok(self.u8(what)? != 0)
    }

    /// A `uint16`.
    pub fn u16(&mut self, what: &str) -> Result<u16> {
        let b = self.fixed::<2>(what)?;
        Ok(if self.big_endian {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        })
    }

    /// A `uint32`.
    pub fn u32(&mut self, what: &str) -> Result<u32> {
        let b = self.fixed::<4>(what)?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    /// An `int32`.
    pub fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(self.u32(what)? as i32)
    }

    /// A `float32`.
    pub fn f32(&mut self, what: &str) -> Result<f32> {
        Ok(f32::from_bits(self.u32(what)?))
    }

    /// A `uint64`.
    pub fn u64(&mut self, what: &str) -> Result<u64> {
        let b = self.fixed::<8>(what)?;
        Ok(if self.big_endian {
            u64::from_be_bytes(b)
        } else {
            u64::from_le_bytes(b)
        })
    }

    /// An `int64`.
    pub fn i64(&mut self, what: &str) -> Result<i64> {
        Ok(self.u64(what)? as i64)
    }

    /// A `float64`.
    pub fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_bits(self.u64(what)?))
    }

    /// A sequence or string length, checked against the bytes left so that a corrupt
    /// length fails here instead of in an allocation.
    fn length(&mut self, elem_size: usize, what: &str) -> Result<usize> {
        let n = self.u32(what)? as usize;
        let need = n.saturating_mul(elem_size);
        if need > self.remaining() {
            return Err(Error::Decode(format!(
                "CDR {what} claims {n} elements ({need} bytes) but only {} bytes are left",
                self.remaining()
            )));
        }
        Ok(n)
    }

    /// A `string`. The length counts the NUL; a length of 0 (some writers) is accepted
    /// as the empty string. Invalid UTF-8 is replaced rather than refused: strings here
    /// are frame ids and labels, never data.
    pub fn string(&mut self, what: &str) -> Result<String> {
        let n = self.length(1, what)?;
        if n == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(n, what)?;
        let body = match bytes.split_last() {
            Some((0, body)) => body,
            _ => bytes,
        };
        Ok(String::from_utf8_lossy(body).into_owned())
    }

    /// A `uint8[]` / `byte[]` sequence, borrowed from the message.
    pub fn bytes(&mut self, what: &str) -> Result<&'a [u8]> {
        let n = self.length(1, what)?;
        self.take(n, what)
    }

    /// A `float64[]` sequence.
    pub fn f64_seq(&mut self, what: &str) -> Result<Vec<f64>> {
        let n = self.length(8, what)?;
        (0..n).map(|_| self.f64(what)).collect()
    }

    /// A `float64[N]` fixed array.
    pub fn f64_array<const N: usize>(&mut self, what: &str) -> Result<[f64; N]> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(what)?;
        }
        Ok(a)
    }
}

/// Builds one CDR-encoded message (little-endian unless asked otherwise).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    big_endian: bool,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A little-endian (`CDR_LE`) message, what ROS 2 on x86/ARM writes.
    pub fn new() -> Self {
        Self::with_capacity(64, false)
    }

    /// A message with room for `capacity` bytes, little- or big-endian.
    pub fn with_capacity(capacity: usize, big_endian: bool) -> Self {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(if big_endian { &CDR_BE } else { &CDR_LE });
        buf.extend_from_slice(&[0, 0]);
        CdrWriter { buf, big_endian }
    }

    fn align(&mut self, n: usize) {
        let off = (self.buf.len() - 4) % n;
        if off != 0 {
            self.buf.resize(self.buf.len() + n - off, 0);
        }
    }

    /// A `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// An `int8`.
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }

    /// A `bool`.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    /// A `uint16`.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        let b = if self.big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        };
        self.buf.extend_from_slice(&b);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        let b = if self.big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        };
        self.buf.extend_from_slice(&b);
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.u32(v as u32);
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }

    /// A `uint64`.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        let b = if self.big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        };
        self.buf.extend_from_slice(&b);
    }

    /// An `int64`.
    pub fn i64(&mut self, v: i64) {
        self.u64(v as u64);
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    /// A `string` (length counts the NUL, as every ROS 2 writer does).
    pub fn string(&mut self, s: &str) -> Result<()> {
        let n = u32::try_from(s.len() + 1).map_err(|_| {
            Error::Decode(format!("string of {} bytes is too long for CDR", s.len()))
        })?;
        self.u32(n);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }

    /// A `uint8[]` sequence.
    pub fn bytes(&mut self, b: &[u8]) -> Result<()> {
        let n = u32::try_from(b.len()).map_err(|_| {
            Error::Decode(format!("{} bytes are too many for a CDR sequence", b.len()))
        })?;
        self.u32(n);
        self.buf.extend_from_slice(b);
        Ok(())
    }

    /// A `float64[]` sequence.
    pub fn f64_seq(&mut self, v: &[f64]) -> Result<()> {
        let n = u32::try_from(v.len()).map_err(|_| {
            Error::Decode(format!(
                "{} values are too many for a CDR sequence",
                v.len()
            ))
        })?;
        self.u32(n);
        for &x in v {
            self.f64(x);
        }
        Ok(())
    }

    /// A `float64[N]` fixed array.
    pub fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// The finished message, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        let b = w.finish();
        // one byte, seven of padding, then the f64 at payload offset 8 = buffer offset 12
        assert_eq!(b.len(), 4 + 8 + 8);
        assert_eq!(&b[12..20], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn string_length_counts_the_nul() {
        let mut w = CdrWriter::new();
        w.string("cam0").unwrap();
        w.string("").unwrap();
        let b = w.finish();
        assert_eq!(&b[4..13], &[5, 0, 0, 0, b'c', b'a', b'm', b'0', 0]);
        // the empty string is 01 00 00 00 00, after 3 bytes of padding
        assert_eq!(&b[13..16], &[0, 0, 0]);
        assert_eq!(&b[16..21], &[1, 0, 0, 0, 0]);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.string("s").unwrap(), "cam0");
        assert_eq!(r.string("t").unwrap(), "");
    }

    #[test]
    fn big_endian_round_trips_and_differs_on_the_wire() {
        let mut w = CdrWriter::with_capacity(0, true);
        w.u16(0x0102);
        w.u32(0x0304_0506);
        w.f64(-2.25);
        w.f64_seq(&[1.0, 2.0]).unwrap();
        let b = w.finish();
        assert_eq!(&b[..2], &[0, 0]);
        assert_eq!(&b[4..6], &[1, 2]);
        let mut r = CdrReader::new(&b).unwrap();
        assert!(r.is_big_endian());
        assert_eq!(r.u16("a").unwrap(), 0x0102);
        assert_eq!(r.u32("b").unwrap(), 0x0304_0506);
        assert_eq!(r.f64("c").unwrap(), -2.25);
        assert_eq!(r.f64_seq("d").unwrap(), vec![1.0, 2.0]);
    }

    #[test]
    fn f64_sequence_pads_between_count_and_elements() {
        let mut w = CdrWriter::new();
        w.f64_seq(&[3.0]).unwrap();
        let b = w.finish();
        // count at payload 0..4, 4 bytes padding, element at payload 8
        assert_eq!(b.len(), 4 + 16);
        assert_eq!(&b[12..20], &3.0f64.to_le_bytes());
    }

    #[test]
    fn hostile_lengths_fail_before_allocating() {
        let mut b = vec![0, 1, 0, 0];
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        let err = CdrReader::new(&b).unwrap().f64_seq("d").unwrap_err();
        assert!(err.to_string().contains("claims 4294967295"), "{err}");
        let err = CdrReader::new(&b).unwrap().bytes("data").unwrap_err();
        assert!(err.to_string().contains("data"), "{err}");
    }

    #[test]
    fn refuses_xcdr2_and_short_headers() {
        assert!(CdrReader::new(&[0, 1]).is_err());
        let err = CdrReader::new(&[0, 7, 0, 0]).unwrap_err();
        assert!(err.to_string().contains("0x0007"), "{err}");
    }
}
