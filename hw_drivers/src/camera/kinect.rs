//! Kinect v1 frame conventions shared by the freenect driver and its tests: the 640x480
//! colour and 11-bit depth streams, the conversion of raw depth (disparity) to millimetres,
//! nominal intrinsics, and the fakenect dump format (a folder with `INDEX.txt` and one
//! `r-TIME-TIMESTAMP-*.ppm` / `d-TIME-TIMESTAMP-*.pgm` file per frame) that Debian's fakenect
//! library replays in place of a device.

use imsl_common::msg::{FrameHeader, FrameLayout};
use std::io::Write;
use std::path::Path;

/// Width and height of the medium-resolution streams.
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;
/// Raw 11-bit depth value meaning "no reading".
pub const RAW_NO_DEPTH: u16 = 2047;

/// Raw disparity to depth in metres: `1 / (raw * A + B)` (N. Burrus' calibration of the
/// Kinect v1 depth camera, the usual one without per-device registration data).
const A: f64 = -0.003_071_101_6;
const B: f64 = 3.330_949_516_1;
/// Depths are reported from 0.3 m to 10 m; outside, as no reading.
const MIN_MM: f64 = 300.0;
const MAX_MM: f64 = 10_000.0;

/// Depth in millimetres of a raw 11-bit reading; 0 for no reading.
pub fn raw_to_mm(raw: u16) -> u16 {
    if raw >= RAW_NO_DEPTH {
        return 0;
    }
    let denom = f64::from(raw) * A + B;
    if denom <= 0.0 {
        return 0;
    }
    let mm = 1000.0 / denom;
    if (MIN_MM..=MAX_MM).contains(&mm) {
        mm.round() as u16
    } else {
        0
    }
}

/// The raw reading whose depth is nearest `mm` (the inverse of [`raw_to_mm`]);
/// [`RAW_NO_DEPTH`] for 0 or a depth out of range.
pub fn mm_to_raw(mm: u16) -> u16 {
    let m = f64::from(mm);
    if !(MIN_MM..=MAX_MM).contains(&m) {
        return RAW_NO_DEPTH;
    }
    let raw = ((1000.0 / m - B) / A).round();
    if (0.0..f64::from(RAW_NO_DEPTH)).contains(&raw) {
        raw as u16
    } else {
        RAW_NO_DEPTH
    }
}

/// The frame format of a Kinect v1: 640x480, the usual nominal intrinsics of its colour
/// camera (fx = fy = 525 px, centre 319.5, 239.5), depth in millimetres.
pub fn format() -> FrameHeader {
    FrameHeader {
        width: WIDTH,
        height: HEIGHT,
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        depth_scale: 0.001,
        ..FrameHeader::default()
    }
}

/// Writes a colour image (`WIDTH*HEIGHT*3` bytes RGB) and raw depth (`WIDTH*HEIGHT` values)
/// into a frame payload laid out by [`format`]: RGB as is, depth converted to millimetres.
///
/// # Panics
/// If the slices are shorter than one frame; callers size them from [`format`].
pub fn write_payload(rgb: &[u8], raw_depth: &[u16], payload: &mut [u8]) {
    let layout = FrameLayout {
        width: WIDTH,
        height: HEIGHT,
    };
    let (out_rgb, out_depth) = layout.split_mut(payload);
    out_rgb.copy_from_slice(&rgb[..layout.rgb_len()]);
    for (out, raw) in out_depth.chunks_exact_mut(2).zip(raw_depth) {
        out.copy_from_slice(&raw_to_mm(*raw).to_le_bytes());
    }
}

/// Writes a fakenect dump of `frames` (each RGB `WIDTH*HEIGHT*3` bytes and depth in
/// millimetres, `WIDTH*HEIGHT` values) into `dir`: for every frame a colour and a depth file
/// (one header line, then the raw stream as the device delivers it: RGB bytes, 11-bit depth as
/// little-endian 16-bit values), `time` seconds apart, listed in `INDEX.txt`.
pub fn write_fakenect_dump(
    dir: &Path,
    frames: &[(Vec<u8>, Vec<u16>)],
    time: f64,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let pixels = (WIDTH * HEIGHT) as usize;
    let mut index = String::new();
    for (i, (rgb, depth)) in frames.iter().enumerate() {
        if rgb.len() != 3 * pixels || depth.len() != pixels {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "frame {i}: {} RGB bytes and {} depth values, expected {} and {pixels}",
                    rgb.len(),
                    depth.len(),
                    3 * pixels
                ),
            ));
        }
        let t = i as f64 * time;
        let depth_name = format!("d-{t:.6}-{i}-.pgm");
        let rgb_name = format!("r-{t:.6}-{i}-.ppm");
        let mut f = std::fs::File::create(dir.join(&depth_name))?;
        writeln!(f, "P5 {WIDTH} {HEIGHT} 65535")?;
        let bytes: Vec<u8> = depth
            .iter()
            .flat_map(|mm| mm_to_raw(*mm).to_le_bytes())
            .collect();
        f.write_all(&bytes)?;
        let mut f = std::fs::File::create(dir.join(&rgb_name))?;
        writeln!(f, "P6 {WIDTH} {HEIGHT} 255")?;
        f.write_all(rgb)?;
        index.push_str(&depth_name);
        index.push('\n');
        index.push_str(&rgb_name);
        index.push('\n');
    }
    std::fs::write(dir.join("INDEX.txt"), index)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn raw_depth_converts_to_millimetres() {
        assert_eq!(raw_to_mm(RAW_NO_DEPTH), 0);
        assert_eq!(raw_to_mm(u16::MAX), 0);
        // About 1 m at raw 760 and 2 m at raw 922 (Burrus' table).
        assert!(
            (raw_to_mm(760) as i32 - 1000).abs() < 30,
            "{}",
            raw_to_mm(760)
        );
        assert!(
            (raw_to_mm(922) as i32 - 2000).abs() < 60,
            "{}",
            raw_to_mm(922)
        );
        assert_eq!(mm_to_raw(0), RAW_NO_DEPTH);
        assert_eq!(mm_to_raw(20_000), RAW_NO_DEPTH);
    }

    proptest! {
        #[test]
        fn depth_round_trips_within_one_disparity_step(mm in 400u16..8000) {
            let back = raw_to_mm(mm_to_raw(mm));
            // One raw step spans about 2.8 mm at 1 m and 0.18 m at 8 m.
            let step = f64::from(mm).powi(2) * 0.003_1 / 1000.0;
            prop_assert!((f64::from(back) - f64::from(mm)).abs() <= step + 1.0, "{mm} -> {back}");
        }
    }

    #[test]
    fn payload_holds_rgb_and_millimetres() {
        let pixels = (WIDTH * HEIGHT) as usize;
        let rgb: Vec<u8> = (0..3 * pixels).map(|i| (i % 251) as u8).collect();
        let mut raw = vec![RAW_NO_DEPTH; pixels];
        raw[5] = 760;
        let mut payload = vec![0u8; format().layout().len()];
        write_payload(&rgb, &raw, &mut payload);
        let header = format();
        let frame = imsl_common::msg::FrameRef::new(&header, &payload);
        assert_eq!(frame.rgb, &rgb[..]);
        assert_eq!(frame.depth_raw(5, 0), raw_to_mm(760));
        assert_eq!(frame.depth_raw(6, 0), 0);
    }

    #[test]
    fn dump_lists_every_frame_in_its_index() {
        let dir = std::env::temp_dir().join(format!("imsl-dump-{}", std::process::id()));
        let pixels = (WIDTH * HEIGHT) as usize;
        let frames = vec![(vec![7u8; 3 * pixels], vec![1500u16; pixels]); 2];
        write_fakenect_dump(&dir, &frames, 0.0).unwrap();
        let index = std::fs::read_to_string(dir.join("INDEX.txt")).unwrap();
        let names: Vec<&str> = index.lines().collect();
        assert_eq!(names.len(), 4);
        assert!(names[0].starts_with("d-0.000000-0-") && names[1].starts_with("r-"));
        let depth = std::fs::read(dir.join(names[0])).unwrap();
        let header = b"P5 640 480 65535\n";
        assert_eq!(&depth[..header.len()], header);
        assert_eq!(depth.len(), header.len() + 2 * pixels);
        let raw = u16::from_le_bytes([depth[header.len()], depth[header.len() + 1]]);
        assert_eq!(raw, mm_to_raw(1500));
        let bad = vec![(vec![0u8; 3], vec![0u16; 1])];
        assert!(write_fakenect_dump(&dir, &bad, 0.0).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
