//! Fuzz tests of the image input of `imsl blobs` (`GrayF32::load`) on stable Rust: a real PNG
//! (8- and 16-bit, colour and gray) and JPEG, with bytes flipped, overwritten, dropped or
//! cut, must load or fail with an error naming the file, never panic. The budget is
//! `PROPTEST_CASES` (a long run: `scripts/fuzz`).

use image::{DynamicImage, ImageFormat};
use imsl_common::perception::blobs::GrayF32;
use proptest::prelude::*;
use std::io::Cursor;
use std::path::PathBuf;

fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A small picture with structure (blobs on a gradient), encoded as `format`.
fn encoded(kind: u8) -> Vec<u8> {
    let (w, h) = (24u32, 16u32);
    let rgb = image::RgbImage::from_fn(w, h, |x, y| {
        let d = (x as i32 - 12).pow(2) + (y as i32 - 8).pow(2);
        image::Rgb([
            (x * 10) as u8,
            if d < 20 { 250 } else { 20 },
            (y * 15) as u8,
        ])
    });
    let img = match kind % 4 {
        0 => DynamicImage::ImageRgb8(rgb),
        1 => DynamicImage::ImageLuma8(DynamicImage::ImageRgb8(rgb).to_luma8()),
        2 => DynamicImage::ImageLuma16(DynamicImage::ImageRgb8(rgb).to_luma16()),
        _ => DynamicImage::ImageRgb8(rgb),
    };
    let format = if kind % 4 == 3 {
        ImageFormat::Jpeg
    } else {
        ImageFormat::Png
    };
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip(f64, u8),
    Set(f64, u8),
    Remove(f64, usize),
    Cut(f64),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = 0.0f64..1.0;
    prop_oneof![
        4 => (at.clone(), 0u8..8).prop_map(|(a, b)| Mutation::Flip(a, b)),
        3 => (at.clone(), prop_oneof![Just(0u8), Just(0xFF), Just(0x7F), any::<u8>()])
            .prop_map(|(a, v)| Mutation::Set(a, v)),
        1 => (at.clone(), 1usize..16).prop_map(|(a, n)| Mutation::Remove(a, n)),
        1 => at.prop_map(Mutation::Cut),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let i = |a: f64, n: usize| ((n.saturating_sub(1)) as f64 * a) as usize;
    let n = bytes.len();
    if n == 0 {
        return;
    }
    match *m {
        Mutation::Flip(a, b) => bytes[i(a, n)] ^= 1 << b,
        Mutation::Set(a, v) => bytes[i(a, n)] = v,
        Mutation::Remove(a, k) => {
            let at = i(a, n);
            bytes.drain(at..(at + k).min(n));
        }
        Mutation::Cut(a) => bytes.truncate(i(a, n)),
    }
}

struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(128)))]

    #[test]
    fn fuzz_mutated_images_load_or_fail_cleanly(
        kind in 0u8..4,
        mutations in prop::collection::vec(mutation(), 1..5),
        tag in any::<u64>(),
    ) {
        let mut bytes = encoded(kind);
        for m in &mutations {
            apply(&mut bytes, m);
        }
        let file = TempFile(std::env::temp_dir().join(format!(
            "imsl-image-fuzz-{}-{tag}.img",
            std::process::id()
        )));
        std::fs::write(&file.0, &bytes).unwrap();
        match GrayF32::load(&file.0) {
            Ok(img) => prop_assert!(img.data().iter().all(|v| (0.0..=1.0).contains(v))),
            Err(e) => {
                let line = e.to_string();
                prop_assert!(line.contains(&file.0.display().to_string()), "{}", line);
            }
        }
    }
}
