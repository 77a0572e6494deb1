//! Pure conversions shared by the RGB-D camera drivers: strided colour rows and 16-bit depth
//! in device units into a frame payload (RGB8, depth in millimetres), and pinhole intrinsics
//! from fields of view.

use imsl_common::driver::DriverFault;
use imsl_common::msg::{Fault, FrameLayout};

/// A device fault of camera `driver` unless `payload` has room for a frame of `layout`.
pub fn check_payload(driver: &str, payload: &[u8], layout: FrameLayout) -> Result<(), DriverFault> {
    if payload.len() < layout.len() {
        return Err(DriverFault::new(
            Fault::Device,
            format!(
                "{driver}: frame buffer of {} bytes, need {}",
                payload.len(),
                layout.len()
            ),
        ));
    }
    Ok(())
}

/// Intrinsics of an ideal pinhole camera of `width` x `height` pixels with horizontal and
/// vertical fields of view `hfov`, `vfov` (radians): `(fx, fy, cx, cy)`, the centre in the
/// middle of the image.
pub fn pinhole_from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> (f64, f64, f64, f64) {
    let fx = f64::from(width) / (2.0 * (hfov / 2.0).tan());
    let fy = f64::from(height) / (2.0 * (vfov / 2.0).tan());
    (
        fx,
        fy,
        (f64::from(width) - 1.0) / 2.0,
        (f64::from(height) - 1.0) / 2.0,
    )
}

/// Why a device frame does not fit the payload.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what} frame of {got} bytes with stride {stride}, need {need} for {width}x{height}")]
pub struct FrameSizeError {
    pub what: &'static str,
    pub got: usize,
    pub stride: usize,
    pub need: usize,
    pub width: u32,
    pub height: u32,
}

fn check(
    what: &'static str,
    src: &[u8],
    stride: usize,
    row: usize,
    layout: FrameLayout,
) -> Result<(), FrameSizeError> {
    let h = layout.height as usize;
    let need = if h == 0 { 0 } else { stride * (h - 1) + row };
    if stride < row || src.len() < need {
        return Err(FrameSizeError {
            what,
            got: src.len(),
            stride,
            need,
            width: layout.width,
            height: layout.height,
        });
    }
    Ok(())
}

/// Copies an RGB888 image whose rows are `stride` bytes apart into the colour part of
/// `payload` (laid out by `layout`).
pub fn copy_rgb(
    src: &[u8],
    stride: usize,
    layout: FrameLayout,
    payload: &mut [u8],
) -> Result<(), FrameSizeError> {
    let row = 3 * layout.width as usize;
    check("colour", src, stride, row, layout)?;
    let (rgb, _) = layout.split_mut(payload);
    for (y, out) in rgb.chunks_exact_mut(row).enumerate() {
        out.copy_from_slice(&src[y * stride..y * stride + row]);
    }
    Ok(())
}

/// Writes a 16-bit depth image (native-endian values in units of `unit_m` metres, rows
/// `stride` bytes apart, 0 = no reading) into the depth part of `payload` in millimetres;
/// depths beyond 65.535 m read as no reading.
pub fn copy_depth(
    src: &[u8],
    stride: usize,
    unit_m: f64,
    layout: FrameLayout,
    payload: &mut [u8],
) -> Result<(), FrameSizeError> {
    let width = layout.width as usize;
    check("depth", src, stride, 2 * width, layout)?;
    let (_, depth) = layout.split_mut(payload);
    let to_mm = unit_m * 1000.0;
    let exact = to_mm == 1.0;
    for (y, out) in depth.chunks_exact_mut(2 * width).enumerate() {
        let row = &src[y * stride..y * stride + 2 * width];
        for (o, raw) in out.chunks_exact_mut(2).zip(row.chunks_exact(2)) {
            let v = u16::from_ne_bytes([raw[0], raw[1]]);
            let mm = if exact {
                v
            } else {
                let mm = (f64::from(v) * to_mm).round();
                if mm <= f64::from(u16::MAX) {
                    mm as u16
                } else {
                    0
                }
            };
            o.copy_from_slice(&mm.to_le_bytes());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::{FrameHeader, FrameRef};
    use proptest::prelude::*;

    #[test]
    fn a_short_payload_is_a_device_fault_naming_the_driver_and_sizes() {
        let layout = FrameLayout {
            width: 4,
            height: 2,
        };
        assert!(check_payload("openni2", &vec![0; layout.len()], layout).is_ok());
        let err = check_payload("openni2", &[0; 3], layout).expect_err("too short");
        assert_eq!(err.fault, Fault::Device);
        assert_eq!(
            err.message,
            format!("openni2: frame buffer of 3 bytes, need {}", layout.len())
        );
    }

    #[test]
    fn fov_gives_the_pinhole_focal_length() {
        // 58 x 45 degrees (OpenNI's PrimeSense) at 640x480: about 577 and 579 px.
        let (fx, fy, cx, cy) = pinhole_from_fov(640, 480, 58f64.to_radians(), 45f64.to_radians());
        assert!((fx - 577.3).abs() < 0.5, "{fx}");
        assert!((fy - 579.4).abs() < 0.5, "{fy}");
        assert_eq!((cx, cy), (319.5, 239.5));
        // 90 degrees: the focal length is half the width.
        let (fx, ..) = pinhole_from_fov(100, 100, std::f64::consts::FRAC_PI_2, 1.0);
        assert!((fx - 50.0).abs() < 1e-9);
    }

    #[test]
    fn strided_rows_are_copied_and_depth_scaled() {
        let layout = FrameLayout {
            width: 2,
            height: 2,
        };
        let header = FrameHeader {
            width: 2,
            height: 2,
            depth_scale: 0.001,
            ..FrameHeader::default()
        };
        let mut payload = vec![0u8; layout.len()];
        // Rows of 6 colour bytes, 8 apart.
        let rgb = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        copy_rgb(&rgb, 8, layout, &mut payload).unwrap();
        // Depth rows of 2 values, 6 bytes apart, in units of 0.25 mm (and one too far).
        let mut depth = Vec::new();
        for v in [4000u16, 0, 0xFFFF, 10] {
            depth.extend_from_slice(&v.to_ne_bytes());
            if depth.len() == 4 {
                depth.extend_from_slice(&[9, 9]);
            }
        }
        copy_depth(&depth, 6, 0.000_25, layout, &mut payload).unwrap();
        let frame = FrameRef::new(&header, &payload);
        assert_eq!(frame.rgb, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        assert_eq!(frame.depth_raw(0, 0), 1000);
        assert_eq!(frame.depth_raw(1, 0), 0);
        assert_eq!(frame.depth_raw(0, 1), 16384);
        assert_eq!(frame.depth_raw(1, 1), 3);
        // A frame too short for its stride is refused.
        let e = copy_rgb(&rgb[..13], 8, layout, &mut payload).unwrap_err();
        assert_eq!((e.need, e.got), (14, 13));
        assert!(copy_depth(&depth, 3, 0.001, layout, &mut payload).is_err());
    }

    proptest! {
        #[test]
        fn millimetre_depth_passes_unchanged(values in proptest::collection::vec(any::<u16>(), 12)) {
            let layout = FrameLayout { width: 4, height: 3 };
            let src: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
            let mut payload = vec![0u8; layout.len()];
            copy_depth(&src, 8, 0.001, layout, &mut payload).unwrap();
            let (_, depth) = layout.split(&payload);
            let got: Vec<u16> = depth.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
            prop_assert_eq!(got, values);
        }
    }
}
