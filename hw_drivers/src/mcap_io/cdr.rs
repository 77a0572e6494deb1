//! Hand-written OMG CDR (XCDR1, little endian) as ROS 2 uses it for message payloads: a 4-byte
//! encapsulation header, then primitives aligned to their size (at most 8) relative to the end
//! of that header, strings and sequences prefixed by a `u32` length.
//!
//! Why not a crate: the two CDR crates were checked against this code (2026-12, a scratch
//! program outside the workspace, 640x480 `rgb8` `sensor_msgs/msg/Image` and
//! `imsl_msgs/msg/ActuatorState`). Both `cdr-encoding` 0.11 and `cdr` 0.2.4 (unmaintained
//! since 2019) write the same bytes as this code (with `serde_bytes` for the pixels; without
//! it `cdr-encoding` takes 19-34 times as long, element by element) and read ours back.
//! Encoding takes the same time within the noise of a loaded machine (165-206 us here,
//! 129-229 us `cdr-encoding`, 87-238 us `cdr`, load average 20 on 2 cores), so speed is no
//! reason either way. What keeps this code: decoding borrows the pixels (22 ns for the image
//! against 84-228 us for `cdr-encoding` and 116-311 us for `cdr`, which copy them into a
//! `Vec`), each error names the field and byte offset (`stamp.k at byte 4`), a sequence
//! length is checked against the bytes left before anything is allocated, and imsl's messages
//! (`repr(C)` structs with fixed arrays and a count) would need a serde mirror struct per
//! message: as much code as the encoders in [`super::schema`], plus `serde` derives on the
//! wire types.

/// The encapsulation header of a little-endian plain CDR payload (`CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A payload that does not decode as the expected CDR message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("payload of {len} bytes has no CDR encapsulation header")]
    NoHeader { len: usize },
    #[error("encapsulation {found:02x?} is not little-endian plain CDR (expected 00 01)")]
    Encapsulation { found: [u8; 2] },
    #[error("payload ends at byte {len} while reading {what} at byte {offset}")]
    Truncated {
        what: &'static str,
        offset: usize,
        len: usize,
    },
    #[error("{what} is not valid: {reason}")]
    Invalid { what: &'static str, reason: String },
}

/// Builds one CDR payload.
#[derive(Debug)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        CdrWriter::new()
    }
}

impl CdrWriter {
    /// An empty payload (just the encapsulation header).
    pub fn new() -> Self {
        CdrWriter::with_capacity(64)
    }

    /// An empty payload with room for `capacity` bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + CDR_LE.len());
        buf.extend_from_slice(&CDR_LE);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - CDR_LE.len();
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence length (or string length) prefix.
    pub fn len(&mut self, n: usize) {
        // Messages are far below 4 GiB; a longer sequence is a programming error upstream.
        self.u32(u32::try_from(n).expect("CDR sequence longer than u32::MAX"));
    }

    /// A string: length including the terminating NUL, the bytes, NUL.
    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]` sequence.
    pub fn bytes(&mut self, data: &[u8]) {
        self.len(data.len());
        self.buf.extend_from_slice(data);
    }

    /// A `float64[]` sequence.
    pub fn f64_seq(&mut self, data: &[f64]) {
        self.len(data.len());
        for &v in data {
            self.f64(v);
        }
    }

    /// The payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR payload, field by field.
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader over `payload`, after checking its encapsulation header.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        if payload.len() < CDR_LE.len() {
            return Err(CdrError::NoHeader { len: payload.len() });
        }
        if payload[..2] != CDR_LE[..2] {
            return Err(CdrError::Encapsulation {
                found: [payload[0], payload[1]],
            });
        }
        Ok(CdrReader {
            buf: payload,
            pos: CDR_LE.len(),
        })
    }

    fn align(&mut self, n: usize) {
        let offset = self.pos - CDR_LE.len();
        self.pos += (n - offset % n) % n;
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(CdrError::Truncated {
                what,
                offset: self.pos,
                len: self.buf.len(),
            }),
        }
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N);
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, what)?[0])
    }

    pub fn bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        Ok(self.u8(what)? != 0)
    }

    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        self.array(what).map(u32::from_le_bytes)
    }

    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        self.array(what).map(i32::from_le_bytes)
    }

    pub fn u64(&mut self, what: &'static str) -> Result<u64, CdrError> {
        self.array(what).map(u64::from_le_bytes)
    }

    pub fn f32(&mut self, what: &'static str) -> Result<f32, CdrError> {
        self.array(what).map(f32::from_le_bytes)
    }

    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        self.array(what).map(f64::from_le_bytes)
    }

    /// A sequence length, checked against the bytes left (each element takes at least
    /// `min_element` bytes), so a corrupt length cannot ask for a huge allocation.
    pub fn len(&mut self, what: &'static str, min_element: usize) -> Result<usize, CdrError> {
        let n = self.u32(what)? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(min_element.max(1)) > left {
            return Err(CdrError::Truncated {
                what,
                offset: self.pos,
                len: self.buf.len(),
            });
        }
        Ok(n)
    }

    /// A string (without its NUL).
    pub fn string(&mut self, what: &'static str) -> Result<&'a str, CdrError> {
        let n = self.len(what, 1)?;
        let bytes = self.take(n, what)?;
        let bytes = match bytes.split_last() {
            Some((0, s)) => s,
            Some(_) => {
                return Err(CdrError::Invalid {
                    what,
                    reason: "string is not NUL-terminated".into(),
                });
            }
            // A zero length is what some writers use for the empty string.
            None => bytes,
        };
        std::str::from_utf8(bytes).map_err(|e| CdrError::Invalid {
            what,
            reason: e.to_string(),
        })
    }

    /// A `uint8[]` sequence, borrowed.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.len(what, 1)?;
        self.take(n, what)
    }

    /// A `float64[]` sequence.
    pub fn f64_seq(&mut self, what: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.len(what, 8)?;
        (0..n).map(|_| self.f64(what)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn aligns_relative_to_the_encapsulation_header() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        w.u32(9);
        let bytes = w.finish();
        // header 4 | u8 at 0 | pad to 8 | f64 8..16 | len 16..20 | "ab\0" 20..23 | pad | u32 24..28
        assert_eq!(bytes.len(), 4 + 28);
        assert_eq!(&bytes[..4], &CDR_LE);
        assert_eq!(&bytes[4 + 8..4 + 16], &1.5f64.to_le_bytes());
        assert_eq!(&bytes[4 + 16..4 + 20], &3u32.to_le_bytes());
        assert_eq!(&bytes[4 + 20..4 + 23], b"ab\0");
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.string("c").unwrap(), "ab");
        assert_eq!(r.u32("d").unwrap(), 9);
        assert!(matches!(
            r.u8("e"),
            Err(CdrError::Truncated { what: "e", .. })
        ));
    }

    #[test]
    fn rejects_bad_headers_and_lengths() {
        assert_eq!(
            CdrReader::new(&[0, 1]).unwrap_err(),
            CdrError::NoHeader { len: 2 }
        );
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0]).unwrap_err(),
            CdrError::Encapsulation { .. }
        ));
        let mut w = CdrWriter::new();
        w.u32(1_000_000);
        let bytes = w.finish();
        let mut r = CdrReader::new(&bytes).unwrap();
        assert!(matches!(
            r.bytes("data"),
            Err(CdrError::Truncated { what: "data", .. })
        ));
    }

    proptest! {
        #[test]
        fn round_trips(a in any::<u8>(), b in any::<u64>(), c in any::<f32>(), s in "[a-z]{0,9}",
                       d in proptest::collection::vec(any::<u8>(), 0..40),
                       e in proptest::collection::vec(any::<f64>(), 0..5), f in any::<i32>()) {
            let mut w = CdrWriter::new();
            w.u8(a); w.u64(b); w.f32(c); w.string(&s); w.bytes(&d); w.f64_seq(&e); w.i32(f);
            let bytes = w.finish();
            let mut r = CdrReader::new(&bytes).unwrap();
            prop_assert_eq!(r.u8("a").unwrap(), a);
            prop_assert_eq!(r.u64("b").unwrap(), b);
            prop_assert_eq!(r.f32("c").unwrap().to_bits(), c.to_bits());
            prop_assert_eq!(r.string("s").unwrap(), s.as_str());
            prop_assert_eq!(r.bytes("d").unwrap(), &d[..]);
            let back: Vec<u64> = r.f64_seq("e").unwrap().iter().map(|v| v.to_bits()).collect();
            prop_assert_eq!(back, e.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
            prop_assert_eq!(r.i32("f").unwrap(), f);
        }
    }
}
