//! The integrity check of an MCAP file, in one pass that trusts no index: the magic at both
//! ends, every record's length, the CRC-32 of the data section, of each chunk's uncompressed
//! records, of each attachment and of the summary section.
//!
//! The format protects each byte by at least one CRC: chunk contents by their chunk's CRC,
//! the rest of the data section (header, metadata, message indexes, chunk headers) by the data
//! section's CRC in the `DataEnd` record, the summary and the footer's offsets by the footer's
//! summary CRC. A CRC of 0 means "not computed" (the format says so) and is not checked. An
//! error names the file, the record (kind and byte offset) and what was found.

use super::RecordingError;
use mcap::records::{Record, op};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

/// The 8 bytes an MCAP file starts and ends with.
const MAGIC: &[u8] = mcap::MAGIC;
/// Footer body: summary start (u64), summary offset start (u64), summary CRC (u32).
const FOOTER_BODY: u64 = 20;

/// What a successful check covered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Verified {
    /// Chunks whose CRC was checked.
    pub chunks: u64,
    /// Attachments whose CRC was checked.
    pub attachments: u64,
    /// Whether the data section and the summary section had CRCs (both 0 means not computed).
    pub data_section_crc: bool,
    pub summary_crc: bool,
}

fn record_name(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        other => return format!("record with opcode {other:#04x}"),
    };
    format!("{name} record")
}

/// The largest chunk that `packed` compressed bytes can hold: LZ4 expands at most 255-fold, an
/// uncompressed chunk not at all; any other compression is refused when it is read.
pub(crate) fn max_uncompressed(compression: &str, packed: u64) -> u64 {
    match compression {
        "" => packed,
        _ => packed.saturating_mul(255).saturating_add(64),
    }
}

/// Checks one chunk record (`bytes`, opcode and length included): its uncompressed CRC before
/// any record inside it is parsed (a corrupted record length inside would otherwise be taken
/// as it is), then each record inside; no buffer grows past `limit` bytes.
fn check_chunk(bytes: &[u8], limit: u64) -> mcap::McapResult<()> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(usize::try_from(limit).unwrap_or(usize::MAX));
    let mut reader = LinearReader::new_with_options(options);
    let mut input = bytes;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let n = n.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
            }
            LinearReadEvent::Record { opcode, data } => {
                mcap::parse_record(opcode, data)?;
            }
        }
    }
    Ok(())
}

/// Reads the file once, counting the bytes and feeding the CRC of the section being read.
struct Scan<'p> {
    path: &'p Path,
    file: BufReader<File>,
    len: u64,
    pos: u64,
    /// CRC-32 of the section so far.
    hasher: crc32fast::Hasher,
    /// The same before the record last read.
    before: crc32fast::Hasher,
}

impl Scan<'_> {
    fn corrupt(&self, what: String) -> RecordingError {
        RecordingError::Content {
            path: self.path.to_path_buf(),
            reason: what,
        }
    }

    fn read(&mut self, buf: &mut [u8]) -> Result<(), RecordingError> {
        self.file.read_exact(buf).map_err(|e| RecordingError::Io {
            path: self.path.to_path_buf(),
            source: e,
        })?;
        self.hasher.update(buf);
        self.pos += buf.len() as u64;
        Ok(())
    }

    /// The next record's opcode, offset and bytes (opcode and length included: the body starts
    /// at byte 9).
    fn record(&mut self) -> Result<(u8, u64, Vec<u8>), RecordingError> {
        let at = self.pos;
        self.before = self.hasher.clone();
        let left = self.len - at;
        if left < 9 {
            return Err(self.corrupt(format!(
                "the file ends at byte {} without a footer record and the closing MCAP magic \
                 (the recording was cut off; `mcap recover` can repair it)",
                self.len
            )));
        }
        let mut head = [0u8; 9];
        self.read(&mut head)?;
        let opcode = head[0];
        let body_len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        if body_len > self.len - self.pos {
            return Err(self.corrupt(format!(
                "{} at byte {at} is {body_len} bytes long, the file has only {} left \
                 (a cut-off recording, or a corrupted length; `mcap recover` can repair a \
                 cut-off one)",
                record_name(opcode),
                self.len - self.pos
            )));
        }
        let mut record = vec![0u8; 9 + body_len as usize];
        record[..9].copy_from_slice(&head);
        self.read(&mut record[9..])?;
        Ok((opcode, at, record))
    }
}

/// Checks the whole of the MCAP file at `path`; see the module documentation.
pub fn verify(path: &Path) -> Result<Verified, RecordingError> {
    let io = |e: std::io::Error| RecordingError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    let file = File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    let mut scan = Scan {
        path,
        file: BufReader::with_capacity(1 << 20, file),
        len: meta.len(),
        pos: 0,
        hasher: crc32fast::Hasher::new(),
        before: crc32fast::Hasher::new(),
    };
    if meta.is_dir() {
        return Err(scan.corrupt("is a directory, not an MCAP recording".into()));
    }
    if scan.len == 0 {
        return Err(scan.corrupt("the file is empty (0 bytes), not an MCAP recording".into()));
    }
    let mut magic = [0u8; 8];
    if scan.len < magic.len() as u64 {
        return Err(scan.corrupt(format!(
            "the file is {} bytes long, too short for an MCAP recording",
            scan.len
        )));
    }
    scan.read(&mut magic)?;
    if magic != MAGIC {
        return Err(scan
            .corrupt("not an MCAP recording: the file does not start with the MCAP magic".into()));
    }
    let mut verified = Verified::default();
    // The data section: every record up to the data end record, whose CRC covers the bytes
    // before it, the start magic included.
    let data_end = loop {
        let (opcode, at, bytes) = scan.record()?;
        let name = format!("{} at byte {at}", record_name(opcode));
        let record = mcap::parse_record(opcode, &bytes[9..])
            .map_err(|e| scan.corrupt(format!("{name}: {e}")))?;
        match record {
            Record::DataEnd(end) => break (at, end.data_section_crc),
            Record::Footer(_) => {
                return Err(scan.corrupt(format!("{name} comes before the data end record")));
            }
            Record::Chunk { header, .. } => {
                let (start, end) = (header.message_start_time, header.message_end_time);
                let chunk = format!("{name} (messages logged at {start} to {end} ns)");
                // A corrupted size must fail here, not in an allocation the decompressor makes.
                let (packed, size) = (header.compressed_size, header.uncompressed_size);
                if size > max_uncompressed(&header.compression, packed) {
                    return Err(scan.corrupt(format!(
                        "{chunk}: {size} bytes uncompressed from {packed} bytes in '{}' \
                         compression is impossible (its header is corrupted)",
                        header.compression
                    )));
                }
                check_chunk(&bytes, max_uncompressed(&header.compression, packed))
                    .map_err(|e| scan.corrupt(format!("{chunk}: {e}")))?;
                verified.chunks += 1;
            }
            // `parse_record` has checked a non-zero attachment CRC.
            Record::Attachment { crc, .. } => verified.attachments += u64::from(crc != 0),
            _ => {}
        }
    };
    let (end_at, saved) = data_end;
    let computed = scan.before.clone().finalize();
    if saved != 0 && saved != computed {
        return Err(scan.corrupt(format!(
            "the data section (bytes 0 to {end_at}) has CRC-32 {computed:08X}, its data end \
             record says {saved:08X}: a record outside the chunks (the header, the metadata, a \
             message index or a chunk header) is corrupted"
        )));
    }
    verified.data_section_crc = saved != 0;
    // The summary section, then the footer, whose CRC covers the summary and the footer up to
    // its CRC field.
    let summary_at = scan.pos;
    scan.hasher = crc32fast::Hasher::new();
    let (footer_at, footer, mut summary_hash) = loop {
        let (opcode, at, bytes) = scan.record()?;
        let body = &bytes[9..];
        let name = format!("{} at byte {at} (summary section)", record_name(opcode));
        let record =
            mcap::parse_record(opcode, body).map_err(|e| scan.corrupt(format!("{name}: {e}")))?;
        match record {
            Record::Footer(footer) if body.len() as u64 == FOOTER_BODY => {
                break (at, footer, scan.before.clone());
            }
            Record::Footer(_) => {
                return Err(scan.corrupt(format!(
                    "{name} is {} bytes long, expected {FOOTER_BODY}",
                    body.len()
                )));
            }
            Record::Chunk { .. } | Record::Message { .. } | Record::DataEnd(_) => {
                return Err(scan.corrupt(format!("{name} after the data end record")));
            }
            Record::Attachment { crc, .. } => verified.attachments += u64::from(crc != 0),
            _ => {}
        }
    };
    let after = scan.len - scan.pos;
    if after < MAGIC.len() as u64 {
        return Err(scan.corrupt(format!(
            "the file ends {after} bytes after the footer record at byte {footer_at}, inside \
             the closing MCAP magic (the recording was cut off)"
        )));
    }
    if after > MAGIC.len() as u64 {
        return Err(scan.corrupt(format!(
            "the footer record at byte {footer_at} is followed by {after} bytes, expected the 8 \
             bytes of the closing MCAP magic"
        )));
    }
    if footer.summary_start != 0 && footer.summary_start != summary_at {
        return Err(scan.corrupt(format!(
            "the footer record at byte {footer_at} says the summary section starts at byte {}, \
             it starts at byte {summary_at}",
            footer.summary_start
        )));
    }
    let mut head = [op::FOOTER; 9];
    head[1..].copy_from_slice(&FOOTER_BODY.to_le_bytes());
    summary_hash.update(&head);
    summary_hash.update(&footer.summary_start.to_le_bytes());
    summary_hash.update(&footer.summary_offset_start.to_le_bytes());
    let computed = summary_hash.finalize();
    if footer.summary_crc != 0 && footer.summary_crc != computed {
        return Err(scan.corrupt(format!(
            "the summary section (bytes {summary_at} to {}) has CRC-32 {computed:08X}, the \
             footer record says {:08X}: the summary section is corrupted",
            footer_at + 9 + 16,
            footer.summary_crc
        )));
    }
    verified.summary_crc = footer.summary_crc != 0;
    scan.read(&mut magic)?;
    if magic != MAGIC {
        return Err(scan.corrupt(
            "the file does not end with the MCAP magic (bytes after the footer record are \
             corrupted)"
                .into(),
        ));
    }
    Ok(verified)
}

#[cfg(test)]
mod tests;
