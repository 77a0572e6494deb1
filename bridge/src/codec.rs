//! How a message travels over zenoh: the small messages as their plain bytes, a frame as its
//! header's bytes and its payload, raw or compressed (`lz4` over the whole payload, or `png`:
//! colour as an 8-bit RGB image and depth as a 16-bit grey one). A frame is serialized once,
//! straight from its shared-memory sample, and decoded straight into the loaned one.

use crate::error::BridgeError;
use image::ImageEncoder;
use imsl_common::msg::{FrameHeader, FrameLayout, PlainMessage};
use std::str::FromStr;

/// How frame payloads are compressed on the link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compress {
    /// The payload's bytes as they are.
    #[default]
    None,
    /// LZ4 block compression of the whole payload.
    Lz4,
    /// PNG: RGB8 colour and 16-bit grey depth, fast deflate.
    Png,
}

impl Compress {
    /// The name in launch files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Compress::None => "none",
            Compress::Lz4 => "lz4",
            Compress::Png => "png",
        }
    }

    fn code(self) -> u8 {
        match self {
            Compress::None => 0,
            Compress::Lz4 => 1,
            Compress::Png => 2,
        }
    }
}

impl FromStr for Compress {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Compress::None),
            "lz4" => Ok(Compress::Lz4),
            "png" => Ok(Compress::Png),
            _ => Err("none, lz4 or png".to_string()),
        }
    }
}

/// The bytes of a plain message.
pub fn message_bytes<T: PlainMessage>(msg: &T) -> &[u8] {
    // SAFETY: `PlainMessage` types are `#[repr(C)]` plain data of integers and floats laid out
    // without padding (the protocol's field orders keep every field aligned), so every byte of
    // the value is initialised.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), size_of::<T>()) }
}

/// Writes `bytes` (one message of `T`, as [`message_bytes`] gave them) over `msg`.
pub fn message_from_bytes<T: PlainMessage>(bytes: &[u8], msg: &mut T) -> Result<(), BridgeError> {
    if bytes.len() != size_of::<T>() {
        return Err(BridgeError::Malformed(format!(
            "a message of {} bytes where {} were expected",
            bytes.len(),
            size_of::<T>()
        )));
    }
    // SAFETY: `bytes` holds exactly one `T`; every bit pattern of its integer and float fields
    // is a valid value (a contract of `PlainMessage`).
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (msg as *mut T).cast::<u8>(), bytes.len())
    };
    Ok(())
}

const HEADER: usize = size_of::<FrameHeader>();

/// A frame as it travels: the header's bytes, the codec, then the payload.
pub fn encode_frame(
    header: &FrameHeader,
    payload: &[u8],
    compress: Compress,
) -> Result<Vec<u8>, BridgeError> {
    let mut out = Vec::with_capacity(HEADER + 1 + payload.len());
    out.extend_from_slice(message_bytes(header));
    // An empty frame (the end of a run) travels raw whatever the codec.
    let compress = if payload.is_empty() {
        Compress::None
    } else {
        compress
    };
    out.push(compress.code());
    match compress {
        Compress::None => out.extend_from_slice(payload),
        Compress::Lz4 => {
            out.extend_from_slice(&lz4_flex::block::compress_prepend_size(payload));
        }
        Compress::Png => {
            let layout = header.layout();
            let (rgb, depth) = layout.split(payload);
            let start = out.len();
            out.extend_from_slice(&[0; 4]);
            png(&mut out, rgb, layout, image::ExtendedColorType::Rgb8)?;
            let rgb_len = (out.len() - start - 4) as u32;
            out[start..start + 4].copy_from_slice(&rgb_len.to_le_bytes());
            // PNG stores 16-bit samples big-endian; the payload's depth is little-endian.
            let be: Vec<u8> = depth.chunks_exact(2).flat_map(|d| [d[1], d[0]]).collect();
            png(&mut out, &be, layout, image::ExtendedColorType::L16)?;
        }
    }
    Ok(out)
}

fn png(
    out: &mut Vec<u8>,
    data: &[u8],
    layout: FrameLayout,
    color: image::ExtendedColorType,
) -> Result<(), BridgeError> {
    image::codecs::png::PngEncoder::new_with_quality(
        &mut *out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(data, layout.width, layout.height, color)
    .map_err(|e| BridgeError::Malformed(format!("encoding a PNG frame: {e}")))
}

/// The header of an encoded frame and its payload's length.
pub fn frame_header(bytes: &[u8]) -> Result<FrameHeader, BridgeError> {
    if bytes.len() < HEADER + 1 {
        return Err(BridgeError::Malformed(format!(
            "a frame of {} bytes, shorter than its header",
            bytes.len()
        )));
    }
    let mut header = FrameHeader::default();
    message_from_bytes(&bytes[..HEADER], &mut header)?;
    Ok(header)
}

/// Decodes the payload of an encoded frame into `payload` (sized by its header's layout).
pub fn decode_frame_payload(bytes: &[u8], payload: &mut [u8]) -> Result<(), BridgeError> {
    let header = frame_header(bytes)?;
    let layout = header.layout();
    if payload.len() != layout.len() {
        return Err(BridgeError::Malformed(format!(
            "a {}x{} frame into a payload of {} bytes",
            layout.width,
            layout.height,
            payload.len()
        )));
    }
    let body = &bytes[HEADER + 1..];
    let bad = |what: String| BridgeError::Malformed(what);
    match bytes[HEADER] {
        0 if body.len() == payload.len() => payload.copy_from_slice(body),
        0 => return Err(bad(format!("a raw payload of {} bytes", body.len()))),
        1 => {
            let (size, data) = body
                .split_first_chunk::<4>()
                .ok_or_else(|| bad("an lz4 payload without its size".into()))?;
            if u32::from_le_bytes(*size) as usize != payload.len() {
                return Err(bad("an lz4 payload of another size".into()));
            }
            let n = lz4_flex::block::decompress_into(data, payload)
                .map_err(|e| bad(format!("an lz4 payload: {e}")))?;
            if n != payload.len() {
                return Err(bad("a short lz4 payload".into()));
            }
        }
        2 => {
            let (size, rest) = body
                .split_first_chunk::<4>()
                .ok_or_else(|| bad("a png payload without its size".into()))?;
            let rgb_len = u32::from_le_bytes(*size) as usize;
            if rest.len() < rgb_len {
                return Err(bad("a short png payload".into()));
            }
            let (rgb_png, depth_png) = rest.split_at(rgb_len);
            let (rgb, depth) = layout.split_mut(payload);
            unpng(rgb_png, rgb, layout)?;
            unpng(depth_png, depth, layout)?;
            for d in depth.chunks_exact_mut(2) {
                d.swap(0, 1);
            }
        }
        other => return Err(bad(format!("an unknown frame codec {other}"))),
    }
    Ok(())
}

fn unpng(data: &[u8], into: &mut [u8], layout: FrameLayout) -> Result<(), BridgeError> {
    use image::ImageDecoder;
    let bad = |e: image::ImageError| BridgeError::Malformed(format!("a png plane: {e}"));
    let decoder = image::codecs::png::PngDecoder::new(std::io::Cursor::new(data)).map_err(bad)?;
    if decoder.dimensions() != (layout.width, layout.height)
        || decoder.total_bytes() != into.len() as u64
    {
        return Err(BridgeError::Malformed(
            "a png plane of another size than its header says".into(),
        ));
    }
    decoder.read_image(into).map_err(bad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, Stamp};

    fn frame(w: u32, h: u32) -> (FrameHeader, Vec<u8>) {
        let header = FrameHeader {
            stamp: Stamp::new(9),
            width: w,
            height: h,
            fx: 1.5,
            ..Default::default()
        };
        let payload = (0..header.layout().len())
            .map(|i| ((i * 7919) % 251) as u8 ^ (i / 97) as u8)
            .collect();
        (header, payload)
    }

    #[test]
    fn frames_round_trip_with_every_codec() {
        let (header, payload) = frame(32, 24);
        for compress in [Compress::None, Compress::Lz4, Compress::Png] {
            let bytes = encode_frame(&header, &payload, compress).unwrap();
            assert_eq!(frame_header(&bytes).unwrap(), header);
            let mut back = vec![0; payload.len()];
            decode_frame_payload(&bytes, &mut back).unwrap();
            assert_eq!(back, payload, "{compress:?}");
        }
        // The empty end-of-run frame.
        let done = FrameHeader::default();
        let bytes = encode_frame(&done, &[], Compress::Png).unwrap();
        decode_frame_payload(&bytes, &mut []).unwrap();
    }

    #[test]
    fn malformed_frames_are_errors_not_panics() {
        let (header, payload) = frame(8, 8);
        let good = encode_frame(&header, &payload, Compress::Lz4).unwrap();
        for cut in [0, 10, HEADER, HEADER + 1, HEADER + 3, good.len() - 1] {
            let mut back = vec![0; payload.len()];
            assert!(
                decode_frame_payload(&good[..cut], &mut back).is_err(),
                "{cut}"
            );
        }
        let mut back = vec![0; 3];
        assert!(decode_frame_payload(&good, &mut back).is_err());
    }

    #[test]
    fn messages_round_trip_and_have_no_padding() {
        let c = Command {
            stamp: Stamp::new(3),
            action: 4,
            theta: 0.25,
            ..Default::default()
        };
        let mut back = Command::default();
        message_from_bytes(message_bytes(&c), &mut back).unwrap();
        assert_eq!(back, c);
        assert!(message_from_bytes(&[0u8; 3], &mut back).is_err());
        // Each size is the sum of its fields' sizes: no padding (message_bytes reads every byte).
        assert_eq!(size_of::<Stamp>(), 8 + 8 + 4 + 4);
        assert_eq!(size_of::<ActuatorState>(), 24 + 8 + 8 + 4 + 4);
        assert_eq!(size_of::<FrameHeader>(), 24 + 4 + 4 + 6 * 8 + 4 + 4);
        assert_eq!(size_of::<FeatureSet>(), 24 + 8 + 4 + 4 + 256 * 10 * 4);
        assert_eq!(size_of::<Belief>(), 24 + 8 + 4 + 4 + 512 * 8);
        assert_eq!(size_of::<Command>(), 24 + 4 + 4 + 5 * 8);
    }
}
