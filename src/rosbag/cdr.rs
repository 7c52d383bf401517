//! OMG CDR (XCDR1 "plain" CDR), the ROS 2 serialization, for the message types in
//! [`super::msgs`].
//!
//! A serialized message starts with a 4-byte encapsulation header: `00 01 00 00` for little
//! endian (what ROS 2 writes on every common platform), `00 00 00 00` for big endian. Every
//! primitive is aligned to its own size (at most 8) **relative to the first byte after that
//! header**. Strings are a `u32` length that counts the terminating NUL, the bytes, then the
//! NUL; sequences a `u32` element count then the elements; fixed arrays just the elements.
//!
//! The reader never panics: a short buffer, a bad header, a string without its NUL or a
//! length past the end is a [`CdrError`] naming the field and the offset.

use thiserror::Error;

/// The little-endian encapsulation header (`CDR_LE`, options 0).
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
const HEADER_LEN: usize = 4;

/// A message that does not decode: the field being read, where, and why.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("CDR: field `{field}` at byte {offset}: {reason}")]
pub struct CdrError {
    /// The field being read.
    pub field: String,
    /// Byte offset in the message (header included) where reading failed.
    pub offset: usize,
    /// What is wrong.
    pub reason: String,
}

/// Writes little-endian CDR.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::with_capacity(64)
    }
}

impl CdrWriter {
    /// A writer holding the little-endian header, with room for `n` payload bytes.
    pub fn with_capacity(n: usize) -> Self {
        let mut buf = Vec::with_capacity(n + HEADER_LEN);
        buf.extend_from_slice(&HEADER_LE);
        Self { buf }
    }

    /// A writer into `buf` (cleared; its allocation is kept), holding the header.
    pub fn reusing(mut buf: Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&HEADER_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - HEADER_LEN;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// `uint8` / `byte`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// `bool`, one byte (0 or 1).
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    /// `uint32`, 4-byte aligned.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `int32`, 4-byte aligned.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `float32`, 4-byte aligned.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `float64`, 8-byte aligned.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A sequence length (or a string length): `u32`. Lengths over `u32::MAX` cannot be
    /// represented; the messages here never come near (an image row count times its step).
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }
    /// `string`: the `u32` length with the NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend_from_slice(b);
    }
    /// `float64[N]`.
    pub(crate) fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }
    /// `float64[]`.
    pub(crate) fn f64_seq(&mut self, v: &[f64]) {
        self.len(v.len());
        self.f64_array(v);
    }
    /// The serialized message, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads CDR (either byte order, from the encapsulation header).
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// A reader after `buf`'s encapsulation header; fails on a short buffer or a header that
    /// is not plain CDR.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        let err = |reason: String| CdrError {
            field: "encapsulation header".into(),
            offset: 0,
            reason,
        };
        if buf.len() < HEADER_LEN {
            return Err(err(format!("message is only {} bytes", buf.len())));
        }
        let little = match (buf[0], buf[1]) {
            (0x00, 0x01) => true,
            (0x00, 0x00) => false,
            (a, b) => {
                return Err(err(format!(
                    "representation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01)"
                )))
            }
        };
        Ok(Self {
            buf,
            pos: HEADER_LEN,
            little,
        })
    }

    fn fail(&self, field: &str, reason: impl Into<String>) -> CdrError {
        CdrError {
            field: field.into(),
            offset: self.pos,
            reason: reason.into(),
        }
    }

    fn align(&mut self, n: usize, field: &str) -> Result<(), CdrError> {
        let rel = self.pos - HEADER_LEN;
        let pad = (n - rel % n) % n;
        if self.pos + pad > self.buf.len() {
            return Err(self.fail(field, "message ends inside the alignment padding"));
        }
        self.pos += pad;
        Ok(())
    }

    fn take<const N: usize>(&mut self, field: &str) -> Result<[u8; N], CdrError> {
        self.align(N.min(8), field)?;
        let end = self.pos + N;
        let Some(s) = self.buf.get(self.pos..end) else {
            return Err(self.fail(
                field,
                format!(
                    "needs {N} bytes, {} left",
                    self.buf.len().saturating_sub(self.pos)
                ),
            ));
        };
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if !self.little {
            a.reverse();
        }
        self.pos = end;
        Ok(a)
    }

    /// Bytes left after the read position (alignment padding included).
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// `uint8` / `byte`.
    pub fn u8(&mut self, field: &str) -> Result<u8, CdrError> {
        Ok(self.take::<1>(field)?[0])
    }
    /// `bool` (any non-zero byte is `true`).
    pub fn bool(&mut self, field: &str) -> Result<bool, CdrError> {
        Ok(self.u8(field)? != 0)
    }
    /// `uint32`.
    pub fn u32(&mut self, field: &str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take::<4>(field)?))
    }
    /// `int32`.
    pub fn i32(&mut self, field: &str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take::<4>(field)?))
    }
    /// `float32`.
    pub fn f32(&mut self, field: &str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.take::<4>(field)?))
    }
    /// `float64`.
    pub fn f64(&mut self, field: &str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take::<8>(field)?))
    }

    /// A sequence length, checked against the bytes left (`elem` bytes per element).
    fn seq_len(&mut self, field: &str, elem: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(elem) > left {
            return Err(self.fail(
                field,
                format!(
                    "length {n} needs {} bytes, {left} left",
                    n.saturating_mul(elem)
                ),
            ));
        }
        Ok(n)
    }

    /// `string` (UTF-8, NUL-terminated; a zero length reads as `""`).
    pub fn string(&mut self, field: &str) -> Result<String, CdrError> {
        let n = self.seq_len(field, 1)?;
        if n == 0 {
            // Not valid CDR (the NUL is counted), but some writers emit it for "".
            return Ok(String::new());
        }
        let raw = &self.buf[self.pos..self.pos + n];
        if raw[n - 1] != 0 {
            return Err(self.fail(field, "string is not NUL-terminated"));
        }
        let s = std::str::from_utf8(&raw[..n - 1])
            .map_err(|e| self.fail(field, format!("string is not UTF-8: {e}")))?
            .to_string();
        self.pos += n;
        Ok(s)
    }

    /// `uint8[]`, borrowed.
    pub fn bytes(&mut self, field: &str) -> Result<&'a [u8], CdrError> {
        let n = self.seq_len(field, 1)?;
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    /// `float64[N]`.
    pub(crate) fn f64_array<const N: usize>(&mut self, field: &str) -> Result<[f64; N], CdrError> {
        let mut a = [0.0; N];
        for v in a.iter_mut() {
            *v = self.f64(field)?;
        }
        Ok(a)
    }

    /// `float64[]`.
    pub(crate) fn f64_seq(&mut self, field: &str) -> Result<Vec<f64>, CdrError> {
        let n = self.seq_len(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_payload() {
        let mut w = CdrWriter::default();
        w.u8(7); // payload offset 0
        w.f64(1.5); // padded to payload offset 8
        w.string("ab"); // u32 at 16, then "ab\0"
        w.u32(9); // padded to 24
        let b = w.finish();
        assert_eq!(&b[..4], &HEADER_LE);
        assert_eq!(b[4], 7);
        assert_eq!(&b[5..12], &[0; 7]);
        assert_eq!(&b[12..20], &1.5f64.to_le_bytes());
        assert_eq!(&b[20..24], &3u32.to_le_bytes());
        assert_eq!(&b[24..27], b"ab\0");
        assert_eq!(b[27], 0, "pad to a 4-byte boundary of the payload");
        assert_eq!(&b[28..32], &9u32.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.string("c").unwrap(), "ab");
        assert_eq!(r.u32("d").unwrap(), 9);
    }

    #[test]
    fn big_endian_is_read() {
        let mut b = vec![0, 0, 0, 0];
        b.extend_from_slice(&0x0102_0304u32.to_be_bytes());
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&2.25f64.to_be_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u32("x").unwrap(), 0x0102_0304);
        assert_eq!(r.f64("y").unwrap(), 2.25);
    }

    #[test]
    fn damaged_input_is_an_error_naming_the_field() {
        assert!(CdrReader::new(&[0, 1]).is_err());
        assert!(CdrReader::new(&[0, 7, 0, 0]).is_err());
        // A sequence claiming more bytes than the message has.
        let mut w = CdrWriter::default();
        w.u32(1_000_000);
        let b = w.finish();
        let e = CdrReader::new(&b).unwrap().bytes("data").unwrap_err();
        assert_eq!(e.field, "data");
        assert!(e.reason.contains("1000000"), "{e}");
        // A string without its NUL.
        let mut w = CdrWriter::default();
        w.u32(2);
        w.u8(b'a');
        w.u8(b'b');
        let b = w.finish();
        let e = CdrReader::new(&b).unwrap().string("s").unwrap_err();
        assert!(e.reason.contains("NUL"), "{e}");
        // Truncated f64.
        let e = CdrReader::new(&[0, 1, 0, 0, 1, 2])
            .unwrap()
            .f64("v")
            .unwrap_err();
        assert_eq!(e.field, "v");
    }
}
