//! Framed, checksummed postcard snapshots of learned state, and atomic checkpoint files.
//!
//! A snapshot is, in order (integers little-endian):
//!
//! | bytes | content |
//! | --- | --- |
//! | 4 | magic `b"IMSL"` |
//! | 4 | format version ([`FORMAT_VERSION`]) |
//! | 2 | length `n` of the kind tag |
//! | `n` | kind tag, UTF-8 (`"learner"`, ...) |
//! | 8 | length `m` of the body |
//! | 8 | FNV-1a 64 hash of the body |
//! | `m` | the postcard encoding of the value |
//!
//! [`write_atomic`] makes a checkpoint crash-safe: a reader sees either the old file or the new
//! one, never a torn write.
//!
//! [`SlotFile`] is the per-cycle form: a file of two slots overwritten in place by turns, so a
//! checkpoint costs one write into the page cache instead of a file creation and a rename (on
//! ext4 a rename over an existing file flushes the new one: about 1 ms against 1 us). Its
//! layout (integers little-endian):
//!
//! | bytes | content |
//! | --- | --- |
//! | 8 | magic `b"IMSLSLOT"` |
//! | 8 | slot size `c` |
//! | `c` | slot 0: sequence number (8), snapshot length (8), the snapshot |
//! | `c` | slot 1: the same |
//!
//! [`read`] takes the valid snapshot with the higher sequence number, so a write torn by a
//! killed process leaves the previous one readable.

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fs::{self, File};
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The first four bytes of every snapshot.
pub const MAGIC: [u8; 4] = *b"IMSL";
/// The snapshot format this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Why a snapshot could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("not an imsl snapshot (starts with {found:02x?}, expected \"IMSL\")")]
    BadMagic { found: Vec<u8> },
    #[error("snapshot holds a `{found}`, expected a `{expected}`")]
    WrongKind { expected: String, found: String },
    #[error(
        "snapshot format version {found} is not supported (this build reads version {supported})"
    )]
    UnsupportedVersion { found: u32, supported: u32 },
    #[error("snapshot is truncated: {detail}")]
    Truncated { detail: String },
    #[error("snapshot is corrupt: {detail}")]
    Corrupt { detail: String },
    #[error("cannot encode a `{kind}` snapshot: {detail}")]
    Encode { kind: String, detail: String },
    #[error("{path}: cannot {action}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: io::Error,
    },
    /// A format error in the file at `path`.
    #[error("{path}: {source}")]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<SnapshotError>,
    },
}

impl SnapshotError {
    /// The error without the [`SnapshotError::InFile`] wrapping.
    pub fn root(&self) -> &SnapshotError {
        match self {
            SnapshotError::InFile { source, .. } => source.root(),
            other => other,
        }
    }

    /// This error as one about the file at `path` (I/O errors already name their path).
    pub fn with_path(self, path: &Path) -> SnapshotError {
        match self {
            e @ (SnapshotError::Io { .. } | SnapshotError::InFile { .. }) => e,
            e => SnapshotError::InFile {
                path: path.to_path_buf(),
                source: Box::new(e),
            },
        }
    }
}

/// FNV-1a, 64 bits: detects accidental corruption of a body.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `value` as a snapshot of kind `kind`.
pub fn encode<T: Serialize>(kind: &str, value: &T) -> Result<Vec<u8>, SnapshotError> {
    let encode_error = |detail: String| SnapshotError::Encode {
        kind: kind.to_string(),
        detail,
    };
    let kind_len = u16::try_from(kind.len())
        .map_err(|_| encode_error(format!("kind tag of {} bytes is too long", kind.len())))?;
    let body = postcard::to_allocvec(value).map_err(|e| encode_error(e.to_string()))?;
    let mut out = Vec::with_capacity(26 + kind.len() + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&kind_len.to_le_bytes());
    out.extend_from_slice(kind.as_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&fnv1a64(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads fixed-size fields off the front of a snapshot.
struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], SnapshotError> {
        if self.rest.len() < n {
            return Err(SnapshotError::Truncated {
                detail: format!("{what} needs {n} bytes, {} left", self.rest.len()),
            });
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SnapshotError> {
        let mut a = [0; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
}

/// The value of a snapshot of kind `kind`.
pub fn decode<T: DeserializeOwned>(kind: &str, bytes: &[u8]) -> Result<T, SnapshotError> {
    let mut r = Reader { rest: bytes };
    let magic = r.take(MAGIC.len().min(bytes.len()), "magic")?;
    if magic != MAGIC {
        return Err(SnapshotError::BadMagic {
            found: magic.to_vec(),
        });
    }
    let version = u32::from_le_bytes(r.array("format version")?);
    if version != FORMAT_VERSION {
        return Err(SnapshotError::UnsupportedVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let kind_len = u16::from_le_bytes(r.array("kind length")?);
    let found = r.take(usize::from(kind_len), "kind tag")?;
    if found != kind.as_bytes() {
        return Err(SnapshotError::WrongKind {
            expected: kind.to_string(),
            found: String::from_utf8_lossy(found).into_owned(),
        });
    }
    let body_len = u64::from_le_bytes(r.array("body length")?);
    let hash = u64::from_le_bytes(r.array("body hash")?);
    let body_len = usize::try_from(body_len).map_err(|_| SnapshotError::Truncated {
        detail: format!("body of {body_len} bytes"),
    })?;
    let body = r.take(body_len, "body")?;
    if !r.rest.is_empty() {
        return Err(SnapshotError::Corrupt {
            detail: format!("{} bytes after the body", r.rest.len()),
        });
    }
    if fnv1a64(body) != hash {
        return Err(SnapshotError::Corrupt {
            detail: "body hash mismatch".into(),
        });
    }
    let (value, rest) =
        postcard::take_from_bytes::<T>(body).map_err(|e| SnapshotError::Corrupt {
            detail: e.to_string(),
        })?;
    if !rest.is_empty() {
        return Err(SnapshotError::Corrupt {
            detail: format!("{} unread bytes in the body", rest.len()),
        });
    }
    Ok(value)
}

/// How hard [`write_replace`] works to make a write survive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// fsync the file and its directory: survives a power loss.
    Sync,
    /// Rename only: survives the writing process being killed (the kernel holds the data), not
    /// a power loss. For per-cycle checkpoints, where an fsync per cycle would dominate.
    Process,
}

/// [`write_replace`] with [`Durability::Sync`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SnapshotError> {
    write_replace(path, bytes, Durability::Sync)
}

/// Replaces the file at `path` with `bytes` atomically: writes a temporary file in the same
/// directory and renames it over `path`; with [`Durability::Sync`] it syncs the file before
/// the rename and the directory after it (on Unix), so the rename itself is durable.
pub fn write_replace(
    path: &Path,
    bytes: &[u8],
    durability: Durability,
) -> Result<(), SnapshotError> {
    let io_error = |action: &'static str, path: &Path| {
        let path = path.to_path_buf();
        move |source| SnapshotError::Io {
            path,
            action,
            source,
        }
    };
    let name = path.file_name().ok_or_else(|| SnapshotError::Io {
        path: path.to_path_buf(),
        action: "write a file without a name",
        source: io::Error::from(io::ErrorKind::InvalidInput),
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = dir.join(tmp_name);
    let written = (|| {
        let mut f = File::create(&tmp).map_err(io_error("create", &tmp))?;
        f.write_all(bytes).map_err(io_error("write", &tmp))?;
        if durability == Durability::Sync {
            f.sync_all().map_err(io_error("sync", &tmp))?;
        }
        fs::rename(&tmp, path).map_err(io_error("rename a temporary file onto", path))
    })();
    if written.is_err() {
        // Best effort: the error that matters is the one returned.
        let _ = fs::remove_file(&tmp);
    }
    written?;
    #[cfg(unix)]
    if durability == Durability::Sync {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io_error("sync the directory", dir))?;
    }
    Ok(())
}

/// Writes `value` as a snapshot of kind `kind` to `path` with [`write_atomic`].
pub fn save<T: Serialize>(path: &Path, kind: &str, value: &T) -> Result<(), SnapshotError> {
    let bytes = encode(kind, value).map_err(|e| e.with_path(path))?;
    write_atomic(path, &bytes)
}

/// The snapshot bytes of the file at `path`: the whole file, or for a [`SlotFile`] the valid
/// slot with the higher sequence number.
pub fn read(path: &Path) -> Result<Vec<u8>, SnapshotError> {
    let bytes = fs::read(path).map_err(|source| SnapshotError::Io {
        path: path.to_path_buf(),
        action: "read",
        source,
    })?;
    if !bytes.starts_with(&SLOT_MAGIC) {
        return Ok(bytes);
    }
    latest_slot(&bytes)
        .map(|(_, _, snapshot)| snapshot.to_vec())
        .map_err(|e| e.with_path(path))
}

/// The first eight bytes of a [`SlotFile`].
pub const SLOT_MAGIC: [u8; 8] = *b"IMSLSLOT";
const SLOT_FILE_HEADER: u64 = 16;
const SLOT_HEADER: u64 = 16;

/// Whether `bytes` is one well-framed snapshot (magic, version, lengths, body hash), without
/// decoding its body.
fn is_whole_snapshot(bytes: &[u8]) -> bool {
    let mut r = Reader { rest: bytes };
    let framed = (|| -> Result<bool, SnapshotError> {
        if r.take(MAGIC.len(), "magic")? != MAGIC
            || u32::from_le_bytes(r.array("format version")?) != FORMAT_VERSION
        {
            return Ok(false);
        }
        let kind_len = u16::from_le_bytes(r.array("kind length")?);
        r.take(usize::from(kind_len), "kind tag")?;
        let body_len = u64::from_le_bytes(r.array("body length")?);
        let hash = u64::from_le_bytes(r.array("body hash")?);
        Ok(r.rest.len() as u64 == body_len && fnv1a64(r.rest) == hash)
    })();
    framed.unwrap_or(false)
}

/// The slot size, and the sequence number and bytes of the newest valid snapshot, of a slot
/// file's bytes.
fn latest_slot(bytes: &[u8]) -> Result<(u64, u64, &[u8]), SnapshotError> {
    let mut r = Reader {
        rest: &bytes[SLOT_MAGIC.len()..],
    };
    let cap = u64::from_le_bytes(r.array("slot size")?);
    let mut best: Option<(u64, &[u8])> = None;
    for slot in 0..2u64 {
        let start = SLOT_FILE_HEADER.saturating_add(slot.saturating_mul(cap));
        let Some(slot_bytes) = usize::try_from(start).ok().and_then(|s| bytes.get(s..)) else {
            continue;
        };
        let mut s = Reader { rest: slot_bytes };
        let (Ok(seq), Ok(len)) = (s.array::<8>("sequence"), s.array::<8>("length")) else {
            continue;
        };
        let (seq, len) = (u64::from_le_bytes(seq), u64::from_le_bytes(len));
        if len > cap.saturating_sub(SLOT_HEADER) {
            continue;
        }
        let Some(snapshot) = usize::try_from(len).ok().and_then(|n| s.rest.get(..n)) else {
            continue;
        };
        if is_whole_snapshot(snapshot) && best.is_none_or(|(b, _)| seq > b) {
            best = Some((seq, snapshot));
        }
    }
    best.map(|(seq, snapshot)| (cap, seq, snapshot))
        .ok_or_else(|| SnapshotError::Corrupt {
            detail: "neither slot of the checkpoint holds a whole snapshot".into(),
        })
}

/// A checkpoint file written in place by turns into two slots (see the module docs): each
/// [`SlotFile::write`] survives the writing process being killed at any point, not a power
/// loss. Made for per-cycle checkpoints on the control loop's critical path.
#[derive(Debug)]
pub struct SlotFile {
    path: PathBuf,
    /// The open file; `None` until the first write creates it, so the file never exists
    /// without a whole snapshot in it.
    file: Option<File>,
    cap: u64,
    seq: u64,
}

impl SlotFile {
    /// Opens the slot file at `path` for writing; if it is missing or unreadable, the first
    /// write creates it with room for snapshots of `initial` bytes. Sequence numbers continue
    /// from the file's newest valid slot, and a one-file snapshot at `path` is kept as a slot.
    pub fn open(path: &Path, initial: usize) -> Result<SlotFile, SnapshotError> {
        let existing = fs::read(path).ok();
        if let Some(plain) = existing.as_deref().filter(|b| is_whole_snapshot(b)) {
            // A checkpoint of the one-file layout moves into slot 1, so it is never missing.
            return Self::create(path, Self::cap_for(plain.len().max(initial)), 1, plain);
        }
        if let Some(bytes) = existing.filter(|b| b.starts_with(&SLOT_MAGIC)) {
            // The next write goes to the slot after the newest valid one, so the valid one
            // survives it even when the other slot held a torn, higher-numbered write.
            if let Ok((cap, seq, _)) = latest_slot(&bytes) {
                let file = fs::OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(Self::io_error(path, "open"))?;
                return Ok(SlotFile {
                    path: path.to_path_buf(),
                    file: Some(file),
                    cap,
                    seq,
                });
            }
        }
        Ok(SlotFile {
            path: path.to_path_buf(),
            file: None,
            cap: Self::cap_for(initial),
            seq: 0,
        })
    }

    fn io_error(path: &Path, action: &'static str) -> impl FnOnce(io::Error) -> SnapshotError {
        let path = path.to_path_buf();
        move |source| SnapshotError::Io {
            path,
            action,
            source,
        }
    }

    /// Where the slot of sequence number `seq` starts.
    fn slot_at(cap: u64, seq: u64) -> u64 {
        SLOT_FILE_HEADER + (seq % 2) * cap
    }

    /// The slot size that holds a snapshot of `len` bytes with room to grow.
    fn cap_for(len: usize) -> u64 {
        (2 * (len as u64 + SLOT_HEADER))
            .next_power_of_two()
            .max(4096)
    }

    /// A new file of slot size `cap`, atomically replacing `path`, with `first` (sequence
    /// number `seq`) in its slot.
    fn create(path: &Path, cap: u64, seq: u64, first: &[u8]) -> Result<SlotFile, SnapshotError> {
        let mut bytes = Vec::with_capacity(usize::try_from(SLOT_FILE_HEADER + cap).unwrap_or(0));
        bytes.extend_from_slice(&SLOT_MAGIC);
        bytes.extend_from_slice(&cap.to_le_bytes());
        // Slot `seq % 2`, as [`SlotFile::write`] places it; an empty slot 0 reads as invalid.
        bytes.resize(usize::try_from(Self::slot_at(cap, seq)).unwrap_or(0), 0);
        bytes.extend_from_slice(&seq.to_le_bytes());
        bytes.extend_from_slice(&(first.len() as u64).to_le_bytes());
        bytes.extend_from_slice(first);
        write_replace(path, &bytes, Durability::Process)?;
        let file = fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(Self::io_error(path, "open"))?;
        Ok(SlotFile {
            path: path.to_path_buf(),
            file: Some(file),
            cap,
            seq,
        })
    }

    /// Writes `snapshot` (the bytes of [`encode`]) over the older slot. The first write, and one
    /// larger than a slot, create the file anew (an atomic replace, as rare as doublings).
    pub fn write(&mut self, snapshot: &[u8]) -> Result<(), SnapshotError> {
        let seq = self.seq + 1;
        let fits = snapshot.len() as u64 + SLOT_HEADER <= self.cap;
        let Some(file) = self.file.as_mut().filter(|_| fits) else {
            let cap = if fits {
                self.cap
            } else {
                Self::cap_for(snapshot.len())
            };
            *self = Self::create(&self.path, cap, seq, snapshot)?;
            return Ok(());
        };
        let mut slot = Vec::with_capacity(snapshot.len() + SLOT_HEADER as usize);
        slot.extend_from_slice(&seq.to_le_bytes());
        slot.extend_from_slice(&(snapshot.len() as u64).to_le_bytes());
        slot.extend_from_slice(snapshot);
        let at = Self::slot_at(self.cap, seq);
        file.seek(SeekFrom::Start(at))
            .and_then(|_| file.write_all(&slot))
            .map_err(Self::io_error(&self.path, "write a checkpoint slot of"))?;
        self.seq = seq;
        Ok(())
    }
}

/// Reads a snapshot of kind `kind` from `path`; format errors name the path.
///
/// Custom errors raised by a type's `Deserialize` lose their message in postcard; types
/// that check invariants are better decoded from a plain mirror and checked afterwards (as
/// [`crate::learner::Learner::load`] does).
pub fn load<T: DeserializeOwned>(path: &Path, kind: &str) -> Result<T, SnapshotError> {
    decode(kind, &read(path)?).map_err(|e| e.with_path(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Sample {
        name: String,
        values: Vec<f64>,
        flag: Option<u64>,
    }

    fn sample() -> Sample {
        Sample {
            name: "aspect".into(),
            values: vec![0.1, -2.5, f64::MIN_POSITIVE, 1e300],
            flag: Some(7),
        }
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("imsl-snapshot-{name}-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    #[test]
    fn round_trip_is_exact() {
        let bytes = encode("sample", &sample()).expect("encode");
        assert_eq!(&bytes[..4], b"IMSL");
        assert_eq!(
            decode::<Sample>("sample", &bytes).expect("decode"),
            sample()
        );
    }

    #[test]
    fn bad_inputs_give_the_right_errors() {
        let good = encode("sample", &sample()).expect("encode");

        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(
            decode::<Sample>("sample", &bad),
            Err(SnapshotError::BadMagic { .. })
        ));
        assert!(matches!(
            decode::<Sample>("sample", b"IM"),
            Err(SnapshotError::BadMagic { .. })
        ));

        let err = decode::<Sample>("learner", &good).expect_err("kind");
        assert!(matches!(&err, SnapshotError::WrongKind { expected, found }
            if expected == "learner" && found == "sample"));
        assert_eq!(
            err.to_string(),
            "snapshot holds a `sample`, expected a `learner`"
        );

        let mut bad = good.clone();
        bad[4..8].copy_from_slice(&99u32.to_le_bytes());
        let err = decode::<Sample>("sample", &bad).expect_err("version");
        assert!(matches!(
            err,
            SnapshotError::UnsupportedVersion {
                found: 99,
                supported: 1
            }
        ));
        assert!(err.to_string().contains("99") && err.to_string().contains("version 1"));

        for cut in [6, 9, 20, good.len() - 1] {
            assert!(
                matches!(
                    decode::<Sample>("sample", &good[..cut]),
                    Err(SnapshotError::Truncated { .. })
                ),
                "cut at {cut}"
            );
        }

        let mut bad = good.clone();
        let last = bad.len() - 3;
        bad[last] ^= 0x40;
        assert!(matches!(
            decode::<Sample>("sample", &bad),
            Err(SnapshotError::Corrupt { .. })
        ));
        let mut bad = good.clone();
        bad.push(0);
        assert!(matches!(
            decode::<Sample>("sample", &bad),
            Err(SnapshotError::Corrupt { .. })
        ));
        // A body that hashes correctly but does not decode as the type.
        let other = encode("sample", &(1u8, 2u8)).expect("encode");
        assert!(matches!(
            decode::<Sample>("sample", &other),
            Err(SnapshotError::Corrupt { .. })
        ));
    }

    #[test]
    fn files_are_replaced_atomically_and_errors_name_the_path() {
        let dir = temp_dir("files");
        let path = dir.join("state.snap");
        save(&path, "sample", &sample()).expect("save");
        let mut other = sample();
        other.flag = None;
        save(&path, "sample", &other).expect("overwrite");
        assert_eq!(load::<Sample>(&path, "sample").expect("load"), other);
        let entries: Vec<_> = fs::read_dir(&dir).expect("list").collect();
        assert_eq!(entries.len(), 1, "no temporary file is left behind");

        let err = load::<Sample>(&path, "learner").expect_err("kind");
        assert!(err.to_string().starts_with(&path.display().to_string()));
        assert!(matches!(err.root(), SnapshotError::WrongKind { .. }));

        fs::write(&path, b"garbage!").expect("write");
        let err = load::<Sample>(&path, "sample").expect_err("magic");
        assert!(matches!(err.root(), SnapshotError::BadMagic { .. }));
        assert!(err.to_string().contains("state.snap"));

        let missing = dir.join("nowhere").join("state.snap");
        let err = save(&missing, "sample", &sample()).expect_err("no directory");
        assert!(matches!(
            err,
            SnapshotError::Io {
                action: "create",
                ..
            }
        ));
        assert!(err.to_string().contains("nowhere"));
        let err = load::<Sample>(&missing, "sample").expect_err("missing");
        assert!(matches!(err, SnapshotError::Io { action: "read", .. }));
        fs::remove_dir_all(&dir).expect("cleanup");
    }

    fn numbered(i: u64, values: usize) -> Sample {
        Sample {
            name: format!("cycle {i}"),
            values: vec![i as f64; values],
            flag: Some(i),
        }
    }

    #[test]
    fn a_slot_file_reads_back_its_newest_snapshot_and_survives_a_torn_write() {
        let dir = temp_dir("slots");
        let path = dir.join("stage.ckpt");
        let mut slots = SlotFile::open(&path, 100).expect("open");
        assert!(!path.exists(), "the file exists only with a snapshot in it");
        for i in 1..=5 {
            slots
                .write(&encode("sample", &numbered(i, 3)).expect("encode"))
                .expect("write");
            assert_eq!(
                load::<Sample>(&path, "sample").expect("load"),
                numbered(i, 3)
            );
        }
        drop(slots);

        // A write torn by a kill: the newer slot (5, odd: slot 1) loses its tail.
        let mut bytes = fs::read(&path).expect("read");
        let cap = u64::from_le_bytes(bytes[8..16].try_into().expect("cap"));
        let torn = usize::try_from(SLOT_FILE_HEADER + cap + SLOT_HEADER + 40).expect("offset");
        bytes[torn] ^= 0xff;
        fs::write(&path, &bytes).expect("tear");
        assert_eq!(
            load::<Sample>(&path, "sample").expect("older"),
            numbered(4, 3)
        );

        // Reopening continues after the newest valid slot, overwriting the torn one first.
        let mut slots = SlotFile::open(&path, 100).expect("reopen");
        slots
            .write(&encode("sample", &numbered(6, 3)).expect("encode"))
            .expect("write");
        assert_eq!(
            load::<Sample>(&path, "sample").expect("load"),
            numbered(6, 3)
        );
        fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn a_slot_file_grows_for_large_snapshots_and_replaces_plain_files() {
        let dir = temp_dir("slots-grow");
        let path = dir.join("stage.ckpt");
        save(&path, "sample", &numbered(0, 1)).expect("plain");
        assert_eq!(
            load::<Sample>(&path, "sample").expect("plain"),
            numbered(0, 1)
        );
        let mut slots = SlotFile::open(&path, 10).expect("open");
        for (i, n) in [(1, 10), (2, 2000), (3, 10), (4, 9000)] {
            slots
                .write(&encode("sample", &numbered(i, n)).expect("encode"))
                .expect("write");
            assert_eq!(
                load::<Sample>(&path, "sample").expect("load"),
                numbered(i, n)
            );
        }
        let mut bytes = fs::read(&path).expect("read");
        bytes.truncate(20);
        fs::write(&path, &bytes).expect("truncate");
        let err = load::<Sample>(&path, "sample").expect_err("no whole slot");
        assert!(err.to_string().contains("stage.ckpt"), "{err}");
        assert!(err.to_string().contains("neither slot"), "{err}");
        fs::remove_dir_all(&dir).expect("clean up");
    }
}
