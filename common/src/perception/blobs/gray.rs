//! Grayscale `f32` images for blob detection: conversions from 8-bit RGB and loading PNG/JPEG
//! files with the `image` crate.

use super::BlobError;
use image::{DynamicImage, ImageDecoder, ImageError, ImageReader};
use std::path::Path;

/// scikit-image's `rgb2gray` weights (ITU-R BT.709 luma).
pub const LUMA_WEIGHTS: [f64; 3] = [0.2125, 0.7154, 0.0721];

/// A grayscale image, row-major, intensities nominally in [0, 1]. Width and height are at least
/// 1 and `data` holds exactly `width * height` values.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayF32 {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

fn check_dims(
    width: u32,
    height: u32,
    len: usize,
    per_pixel: usize,
    what: &str,
) -> Result<usize, BlobError> {
    if width == 0 || height == 0 {
        return Err(BlobError::InvalidImage {
            what: format!("{what} is {width}x{height}: expected at least 1x1"),
        });
    }
    let pixels = (width as usize)
        .checked_mul(height as usize)
        .filter(|p| p.checked_mul(per_pixel).is_some())
        .ok_or_else(|| BlobError::InvalidImage {
            what: format!("{what} of {width}x{height} is too large"),
        })?;
    if len != pixels * per_pixel {
        return Err(BlobError::InvalidImage {
            what: format!(
                "{what} of {width}x{height} has {len} values: expected {} ({per_pixel} per pixel)",
                pixels * per_pixel
            ),
        });
    }
    Ok(pixels)
}

/// `(r, g, b)` in [0, 1] to scikit-image's `rgb2gray` value.
#[inline]
fn luma(r: f64, g: f64, b: f64) -> f32 {
    (r * LUMA_WEIGHTS[0] + g * LUMA_WEIGHTS[1] + b * LUMA_WEIGHTS[2]) as f32
}

impl GrayF32 {
    /// An image over `data` (row-major, `width * height` values).
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self, BlobError> {
        check_dims(width, height, data.len(), 1, "grayscale image")?;
        Ok(GrayF32 {
            width,
            height,
            data,
        })
    }

    /// A black 1x1 image, a cheap placeholder for buffers that are refilled in place.
    pub fn empty() -> Self {
        GrayF32 {
            width: 1,
            height: 1,
            data: vec![0.0],
        }
    }

    /// Grayscale from 8-bit RGB (`3 * width * height` bytes) with scikit-image's `rgb2gray`:
    /// `0.2125 R + 0.7154 G + 0.0721 B`, each channel divided by 255.
    pub fn from_rgb8(rgb: &[u8], width: u32, height: u32) -> Result<Self, BlobError> {
        let mut g = GrayF32::empty();
        g.set_luma_from_rgb8(rgb, width, height)?;
        Ok(g)
    }

    /// Grayscale from 8-bit RGB as the largest of R, G and B divided by 255: saturated colours of
    /// any hue come out bright.
    pub fn max_channel_from_rgb8(rgb: &[u8], width: u32, height: u32) -> Result<Self, BlobError> {
        let mut g = GrayF32::empty();
        g.set_max_channel_from_rgb8(rgb, width, height)?;
        Ok(g)
    }

    /// Refills this image in place as [`GrayF32::from_rgb8`] does, reusing its buffer.
    pub fn set_luma_from_rgb8(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(), BlobError> {
        let pixels = check_dims(width, height, rgb.len(), 3, "RGB image")?;
        self.reshape(width, height, pixels);
        for (o, p) in self.data.iter_mut().zip(rgb.chunks_exact(3)) {
            *o = luma(
                p[0] as f64 / 255.0,
                p[1] as f64 / 255.0,
                p[2] as f64 / 255.0,
            );
        }
        Ok(())
    }

    /// Refills this image in place as [`GrayF32::max_channel_from_rgb8`] does.
    pub fn set_max_channel_from_rgb8(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<(), BlobError> {
        let pixels = check_dims(width, height, rgb.len(), 3, "RGB image")?;
        self.reshape(width, height, pixels);
        max_channel(rgb, &mut self.data);
        Ok(())
    }

    fn reshape(&mut self, width: u32, height: u32, pixels: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(pixels, 0.0);
    }

    /// The size of a PNG or JPEG file's image, read from its header.
    pub fn probe(path: impl AsRef<Path>) -> Result<ImageInfo, BlobError> {
        let path = path.as_ref();
        let decoder = open_decoder(path)?;
        let (width, height) = decoder.dimensions();
        Ok(ImageInfo {
            width,
            height,
            decoded_bytes: decoder.total_bytes(),
        })
    }

    /// Loads a PNG or JPEG file as grayscale in [0, 1]: gray images as they are, colour images
    /// with `rgb2gray`, alpha dropped, 16-bit samples divided by 65535. It takes
    /// [`ImageInfo::load_bytes`] at most (the decoded samples and the grayscale image).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, BlobError> {
        let path = path.as_ref();
        let not_image = |reason: String| BlobError::NotAnImage {
            path: path.to_path_buf(),
            reason,
        };
        let decoder = open_decoder(path)?;
        let img = DynamicImage::from_decoder(decoder).map_err(|e| decode_error(path, e))?;
        let (w, h) = (img.width(), img.height());
        let data: Vec<f32> = match img {
            DynamicImage::ImageLuma8(b) => b
                .into_raw()
                .iter()
                .map(|&v| (v as f64 / 255.0) as f32)
                .collect(),
            DynamicImage::ImageLumaA8(b) => b
                .into_raw()
                .chunks_exact(2)
                .map(|p| (p[0] as f64 / 255.0) as f32)
                .collect(),
            DynamicImage::ImageLuma16(b) => b
                .into_raw()
                .iter()
                .map(|&v| (v as f64 / 65535.0) as f32)
                .collect(),
            DynamicImage::ImageLumaA16(b) => b
                .into_raw()
                .chunks_exact(2)
                .map(|p| (p[0] as f64 / 65535.0) as f32)
                .collect(),
            DynamicImage::ImageRgb8(b) => rgb_to_gray(&b.into_raw(), 3, 255.0),
            DynamicImage::ImageRgba8(b) => rgb_to_gray(&b.into_raw(), 4, 255.0),
            DynamicImage::ImageRgb16(b) => rgb_to_gray(&b.into_raw(), 3, 65535.0),
            DynamicImage::ImageRgba16(b) => rgb_to_gray(&b.into_raw(), 4, 65535.0),
            DynamicImage::ImageRgb32F(b) => rgb_to_gray(&b.into_raw(), 3, 1.0),
            DynamicImage::ImageRgba32F(b) => rgb_to_gray(&b.into_raw(), 4, 1.0),
            other => {
                return Err(BlobError::UnsupportedImage {
                    path: path.to_path_buf(),
                    reason: format!("pixel type {:?} is not supported", other.color()),
                });
            }
        };
        GrayF32::new(w, h, data).map_err(|e| not_image(e.to_string()))
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The pixels, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The value at column `x`, row `y`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the image.
    pub fn get(&self, x: u32, y: u32) -> f32 {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) outside {}x{}",
            self.width,
            self.height
        );
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// Gives back the pixel buffer.
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }
}

/// What a file's header says about its image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageInfo {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes of the decoded samples.
    pub decoded_bytes: u64,
}

impl ImageInfo {
    /// Pixels of the image.
    pub fn pixels(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    /// Bytes [`GrayF32::load`] takes at its peak: the decoded samples and the grayscale image.
    pub fn load_bytes(&self) -> u64 {
        self.decoded_bytes + 4 * self.pixels()
    }
}

/// Opens an image file's decoder (its header read), with the errors of [`GrayF32::load`].
fn open_decoder(path: &Path) -> Result<impl ImageDecoder, BlobError> {
    let reader = ImageReader::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => BlobError::ImageMissing {
            path: path.to_path_buf(),
        },
        _ => BlobError::ImageIo {
            path: path.to_path_buf(),
            source: e,
        },
    })?;
    let reader = reader
        .with_guessed_format()
        .map_err(|e| BlobError::ImageIo {
            path: path.to_path_buf(),
            source: e,
        })?;
    if reader.format().is_none() {
        return Err(BlobError::NotAnImage {
            path: path.to_path_buf(),
            reason: "unrecognised content (expected a PNG or JPEG file)".into(),
        });
    }
    reader.into_decoder().map_err(|e| decode_error(path, e))
}

/// The error for an image the decoder rejects.
fn decode_error(path: &Path, e: ImageError) -> BlobError {
    let not_image = |reason: String| BlobError::NotAnImage {
        path: path.to_path_buf(),
        reason,
    };
    match e {
        ImageError::Decoding(d) => not_image(d.to_string()),
        ImageError::IoError(io) => not_image(io.to_string()),
        ImageError::Unsupported(u) => BlobError::UnsupportedImage {
            path: path.to_path_buf(),
            reason: format!("{u} (PNG and JPEG are supported)"),
        },
        other => BlobError::UnsupportedImage {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    }
}

/// Converts interleaved samples with `stride` channels (RGB first) to `rgb2gray` values.
fn rgb_to_gray<T: Copy + Into<f64>>(samples: &[T], stride: usize, max: f64) -> Vec<f32> {
    samples
        .chunks_exact(stride)
        .map(|p| luma(p[0].into() / max, p[1].into() / max, p[2].into() / max))
        .collect()
}

/// `out[i]` = the largest of the bytes `3 i`, `3 i + 1` and `3 i + 2` of `rgb`, divided by 255
/// (`f32`), with AVX-512 where the CPU has it (the same values: the division is IEEE's
/// correctly rounded one in both).
fn max_channel(rgb: &[u8], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F, checked just above.
        return unsafe { max_channel_avx512(rgb, out) };
    }
    max_channel_body(rgb, out);
}

#[inline(always)]
fn max_channel_body(rgb: &[u8], out: &mut [f32]) {
    for (o, p) in out.iter_mut().zip(rgb.chunks_exact(3)) {
        *o = f32::from(p[0].max(p[1]).max(p[2])) / 255.0;
    }
}

/// [`max_channel`] 16 pixels at a time: the compiler vectorizes the maxima of the interleaved
/// bytes, the conversion and division are written out.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn max_channel_avx512(rgb: &[u8], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = out.len().min(rgb.len() / 3);
    let full = n / 16 * 16;
    let scale = _mm512_set1_ps(255.0);
    for (o, p) in out[..full]
        .chunks_exact_mut(16)
        .zip(rgb[..3 * full].chunks_exact(48))
    {
        let mut m = [0u8; 16];
        for (i, v) in m.iter_mut().enumerate() {
            *v = p[3 * i].max(p[3 * i + 1]).max(p[3 * i + 2]);
        }
        // SAFETY: `m` holds 16 bytes and `o` 16 values.
        unsafe {
            let b = _mm_loadu_si128(m.as_ptr().cast());
            let v = _mm512_div_ps(_mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(b)), scale);
            _mm512_storeu_ps(o.as_mut_ptr(), v);
        }
    }
    max_channel_body(&rgb[3 * full..3 * n], &mut out[full..n]);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder of this test process, removed with what it holds when dropped.
    struct TmpDir(std::path::PathBuf);

    impl std::ops::Deref for TmpDir {
        type Target = std::path::Path;
        fn deref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl AsRef<std::path::Path> for TmpDir {
        fn as_ref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl Drop for TmpDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn tmp_dir() -> TmpDir {
        let d = std::env::temp_dir().join(format!("imsl-gray-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("temp dir");
        TmpDir(d)
    }

    #[test]
    fn max_channel_matches_the_per_pixel_formula() {
        let rgb: Vec<u8> = (0..3 * 333u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
            .collect();
        for n in [0usize, 1, 15, 16, 17, 48, 333] {
            let mut out = vec![f32::NAN; n];
            max_channel(&rgb[..3 * n], &mut out);
            for (i, &v) in out.iter().enumerate() {
                let want = rgb[3 * i].max(rgb[3 * i + 1]).max(rgb[3 * i + 2]) as f32 / 255.0;
                assert_eq!(v.to_bits(), want.to_bits(), "pixel {i} of {n}");
            }
        }
    }

    #[test]
    fn conversions_use_rgb2gray_and_max_channel() {
        let rgb = [255u8, 0, 0, 0, 255, 0, 0, 0, 255, 51, 102, 204];
        let g = GrayF32::from_rgb8(&rgb, 2, 2).expect("valid");
        let want = [
            0.2125f32,
            0.7154,
            0.0721,
            (0.2125 * 0.2 + 0.7154 * 0.4 + 0.0721 * 0.8) as f32,
        ];
        for (a, b) in g.data().iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        let m = GrayF32::max_channel_from_rgb8(&rgb, 2, 2).expect("valid");
        assert_eq!(m.data(), &[1.0, 1.0, 1.0, 0.8]);
        assert_eq!(m.get(1, 1), 0.8);
    }

    #[test]
    fn bad_sizes_are_errors() {
        let e = GrayF32::new(3, 2, vec![0.0; 5]).unwrap_err().to_string();
        assert!(e.contains("3x2") && e.contains("expected 6"), "{e}");
        let e = GrayF32::from_rgb8(&[0; 10], 2, 2).unwrap_err().to_string();
        assert!(e.contains("expected 12"), "{e}");
        assert!(
            GrayF32::new(0, 4, vec![])
                .unwrap_err()
                .to_string()
                .contains("at least 1x1")
        );
    }

    #[test]
    fn loads_gray_rgba_and_16_bit_png() {
        let dir = tmp_dir();
        let p8 = dir.join("g8.png");
        image::GrayImage::from_raw(2, 1, vec![0, 255])
            .expect("buf")
            .save(&p8)
            .expect("save");
        assert_eq!(GrayF32::load(&p8).expect("load").data(), &[0.0, 1.0]);

        let prgba = dir.join("rgba.png");
        image::RgbaImage::from_raw(1, 1, vec![255, 0, 0, 7])
            .expect("buf")
            .save(&prgba)
            .expect("save");
        assert!((GrayF32::load(&prgba).expect("load").data()[0] - 0.2125).abs() < 1e-6);

        let p16 = dir.join("g16.png");
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(2, 1, vec![65535, 32768])
            .expect("buf")
            .save(&p16)
            .expect("save");
        let g = GrayF32::load(&p16).expect("load");
        assert_eq!(g.data()[0], 1.0);
        assert!((g.data()[1] - 0.5).abs() < 1e-4);

        let pj = dir.join("c.jpg");
        image::RgbImage::from_pixel(8, 8, image::Rgb([0, 255, 0]))
            .save(&pj)
            .expect("save jpeg");
        let g = GrayF32::load(&pj).expect("load jpeg");
        assert_eq!((g.width(), g.height()), (8, 8));
        assert!((g.data()[0] - 0.7154).abs() < 0.03, "{}", g.data()[0]);
    }

    #[test]
    fn unreadable_files_give_clear_errors() {
        let dir = tmp_dir();
        let missing = dir.join("nope.png");
        let e = GrayF32::load(&missing).unwrap_err();
        assert!(matches!(e, BlobError::ImageMissing { .. }), "{e}");
        assert!(e.to_string().contains("nope.png") && e.to_string().contains("does not exist"));

        let text = dir.join("notes.txt");
        std::fs::write(&text, "hello, not an image").expect("write");
        let e = GrayF32::load(&text).unwrap_err();
        assert!(matches!(e, BlobError::NotAnImage { .. }), "{e}");
        assert!(e.to_string().contains("notes.txt"), "{e}");

        let broken = dir.join("broken.png");
        std::fs::write(&broken, b"\x89PNG\r\n\x1a\n garbage").expect("write");
        let e = GrayF32::load(&broken).unwrap_err();
        assert!(matches!(e, BlobError::NotAnImage { .. }), "{e}");

        let gif = dir.join("a.gif");
        std::fs::write(&gif, b"GIF89a\x01\x00\x01\x00\x00\x00\x00;").expect("write");
        let e = GrayF32::load(&gif).unwrap_err();
        assert!(matches!(e, BlobError::UnsupportedImage { .. }), "{e}");
        assert!(e.to_string().contains("a.gif"), "{e}");

        let e = GrayF32::load(&dir).unwrap_err();
        assert!(e.to_string().contains(&*dir.to_string_lossy()), "{e}");
    }
}
