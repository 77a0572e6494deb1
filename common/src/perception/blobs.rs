//! Multi-scale, scale-normalized Laplacian-of-Gaussian blob detection, as scikit-image's
//! `blob_log` defines it, with a fast detector and a plain reference implementation.
//!
//! # The definition
//! For the sigmas of a [`LogSpec`] (`num_sigma` values spaced linearly, or logarithmically on
//! request, from `min_sigma` to `max_sigma`), the response is
//! `R(y, x, i) = -sigma_i^2 * (d2/dy2 + d2/dx2)(G_sigma_i * I)(y, x)`, computed as scipy's
//! `gaussian_laplace` does: separable sampled Gaussian and second-derivative kernels truncated at
//! `round(4 sigma)` taps each side, with `reflect` borders (`dcba|abcd|dcba`). Bright blobs on a
//! dark background give positive peaks. A blob is a point of the `(y, x, i)` cube that is at least
//! as large as its 26 neighbours (neighbours outside the cube are ignored) and strictly above
//! `threshold`; peaks closer than `exclude_border` pixels to an image edge are dropped. Peaks are
//! then pruned: for two blobs whose discs (radius `sqrt(2) sigma`) overlap by more than `overlap`
//! (as a fraction of the smaller disc's area), the smaller one is dropped.
//!
//! # Output
//! [`Blob`] positions are integer pixel coordinates of the peak (x to the right, y down, pixel
//! centres at integers), `sigma` is one of [`LogSpec::sigmas`], and `response` is the peak value.
//! Blobs come in decreasing `response`, ties broken by increasing `y`, then `x`, then `sigma`:
//! the order of scikit-image's `peak_local_max` (a stable sort by decreasing value of the cube in
//! raster order).
//!
//! # Where scikit-image leaves a choice
//! - Pruning: scikit-image walks the overlapping pairs in the order of a k-d tree's pair set, so
//!   in a chain (A overlaps B, B overlaps C, A does not overlap C) whether C survives depends on
//!   that order. Here blobs are visited by decreasing sigma and each surviving blob drops the
//!   smaller overlapping ones, so C survives when B was dropped by A. Of two overlapping blobs
//!   with equal sigma, scikit-image drops the first of the pair in its response order (the
//!   stronger one); this implementation does the same.
//! - scikit-image reports no peaks at all for a cube whose values are all equal; with a
//!   threshold above zero such a cube has no peaks here either unless its constant value exceeds
//!   the threshold, which real images do not produce.
//!
//! # The two implementations
//! [`reference_blob_log`] computes the whole cube at full resolution in `f64`, plainly (about
//! 0.5 s for 640x480 and the default sigmas), and is the test oracle and the speed baseline.
//! [`BlobDetector`] proposes candidates from a cheap approximate cube computed on a Gaussian
//! pyramid in `f32` (see the `fast` module), then checks every candidate with exact
//! full-resolution responses, evaluated only on the pixels it needs with the very arithmetic of
//! the reference, so every peak it reports is a peak of the reference cube, bit for bit. Its
//! blobs equal the reference's on rendered balls, on scenes of long straight edges and on the
//! scikit-image fixtures, and have recall and precision of at least 0.999 against it on a fixed
//! corpus of 400 random scenes of blobs and discs (tested; measured equal on every scene).
//! Results are deterministic and do not depend on the number of threads.

mod bounded;
#[cfg(target_arch = "x86_64")]
mod cube_avx512;
mod exact;
mod fast;
mod filters;
mod gray;
mod prune;
mod reference;

#[cfg(test)]
mod fixture_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
pub(crate) mod testutil;

pub use bounded::{exact_blob_log, exact_memory_bytes};
pub use fast::BlobDetector;
pub use gray::{GrayF32, ImageInfo};
pub use reference::reference_blob_log;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Largest `max_sigma` accepted (pixels).
pub const SIGMA_LIMIT: f64 = 1000.0;
/// Largest `num_sigma` accepted.
pub const NUM_SIGMA_LIMIT: usize = 256;

/// What went wrong with blob parameters or an input image.
#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    /// A parameter is outside its valid range.
    #[error("invalid blob parameter `{name}` = {value}: expected {expected}")]
    InvalidParam {
        name: &'static str,
        value: String,
        expected: String,
    },
    /// Image dimensions and pixel buffer do not agree, or the image is empty.
    #[error("invalid image: {what}")]
    InvalidImage { what: String },
    /// The image file does not exist.
    #[error("image file `{}` does not exist", path.display())]
    ImageMissing { path: PathBuf },
    /// The image file exists but could not be read.
    #[error("cannot read image file `{}`: {source}", path.display())]
    ImageIo {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not a decodable PNG or JPEG image.
    #[error("`{}` is not a readable image: {reason}", path.display())]
    NotAnImage { path: PathBuf, reason: String },
    /// The file is an image in a format or pixel type this reader does not support.
    #[error("`{}` is an unsupported image: {reason}", path.display())]
    UnsupportedImage { path: PathBuf, reason: String },
}

/// Parameters of LoG blob detection, with the meaning and defaults of scikit-image's
/// `blob_log` (except `max_sigma`, 30 here as in the imsl contract, and `threshold`, 0.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogParams {
    /// Smallest sigma (pixels).
    pub min_sigma: f64,
    /// Largest sigma (pixels).
    pub max_sigma: f64,
    /// Number of sigmas between `min_sigma` and `max_sigma`, both included.
    pub num_sigma: usize,
    /// Absolute threshold: peaks must be strictly above it (intensities in [0, 1]).
    pub threshold: f64,
    /// Overlap fraction above which the smaller of two blobs is dropped, in [0, 1].
    pub overlap: f64,
    /// Space the sigmas logarithmically instead of linearly.
    pub log_scale: bool,
    /// Drop peaks closer than this many pixels to an image edge (0: keep all).
    pub exclude_border: u32,
}

impl Default for LogParams {
    fn default() -> Self {
        LogParams {
            min_sigma: 1.0,
            max_sigma: 30.0,
            num_sigma: 10,
            threshold: 0.1,
            overlap: 0.5,
            log_scale: false,
            exclude_border: 0,
        }
    }
}

fn invalid(name: &'static str, value: impl std::fmt::Debug, expected: impl ToString) -> BlobError {
    BlobError::InvalidParam {
        name,
        // Debug, not Display: a float prints as 1e308, not with 309 digits.
        value: format!("{value:?}"),
        expected: expected.to_string(),
    }
}

impl LogParams {
    /// Checks every parameter and computes the sigmas.
    pub fn validate(self) -> Result<LogSpec, BlobError> {
        let p = self;
        if !(p.min_sigma.is_finite() && p.min_sigma > 0.0 && p.min_sigma <= SIGMA_LIMIT) {
            return Err(invalid(
                "min_sigma",
                p.min_sigma,
                format!("a number in (0, {SIGMA_LIMIT}]"),
            ));
        }
        if !(p.max_sigma.is_finite() && p.max_sigma >= p.min_sigma && p.max_sigma <= SIGMA_LIMIT) {
            return Err(invalid(
                "max_sigma",
                p.max_sigma,
                format!("a number in [min_sigma = {:?}, {SIGMA_LIMIT}]", p.min_sigma),
            ));
        }
        if !(1..=NUM_SIGMA_LIMIT).contains(&p.num_sigma) {
            return Err(invalid(
                "num_sigma",
                p.num_sigma,
                format!("an integer in [1, {NUM_SIGMA_LIMIT}]"),
            ));
        }
        if !(p.threshold.is_finite() && p.threshold > 0.0) {
            return Err(invalid("threshold", p.threshold, "a finite number > 0"));
        }
        if !(0.0..=1.0).contains(&p.overlap) {
            return Err(invalid("overlap", p.overlap, "a number in [0, 1]"));
        }
        let sigmas = if p.log_scale {
            linspace(p.min_sigma.log10(), p.max_sigma.log10(), p.num_sigma)
                .into_iter()
                .map(|e| 10f64.powf(e))
                .collect()
        } else {
            linspace(p.min_sigma, p.max_sigma, p.num_sigma)
        };
        Ok(LogSpec { params: p, sigmas })
    }
}

/// `numpy.linspace(start, stop, num)`: `i * step + start`, the last value set to `stop`.
fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

/// Validated LoG parameters and the sigmas they give.
#[derive(Clone, Debug, PartialEq)]
pub struct LogSpec {
    params: LogParams,
    sigmas: Vec<f64>,
}

impl LogSpec {
    /// The parameters this spec was validated from.
    pub fn params(&self) -> &LogParams {
        &self.params
    }

    /// The sigmas of the scale space, increasing.
    pub fn sigmas(&self) -> &[f64] {
        &self.sigmas
    }

    /// The absolute peak threshold.
    pub fn threshold(&self) -> f64 {
        self.params.threshold
    }

    /// The pruning overlap fraction.
    pub fn overlap(&self) -> f64 {
        self.params.overlap
    }

    /// The border width, in pixels, inside which peaks are dropped.
    pub fn exclude_border(&self) -> u32 {
        self.params.exclude_border
    }
}

/// A detected blob.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Column of the peak (pixels, to the right).
    pub x: f32,
    /// Row of the peak (pixels, down).
    pub y: f32,
    /// Sigma of the scale at which the peak was found (pixels).
    pub sigma: f32,
    /// Scale-normalized LoG response at the peak.
    pub response: f32,
}

impl Blob {
    /// The blob's radius, `sqrt(2) * sigma`.
    pub fn radius(&self) -> f32 {
        std::f32::consts::SQRT_2 * self.sigma
    }
}

/// A peak of the response cube, before pruning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Peak {
    pub y: u32,
    pub x: u32,
    /// Index into the spec's sigmas.
    pub scale: u32,
    pub response: f64,
}

/// Sorts peaks into the output order (decreasing response, then `y`, `x`, scale), removes
/// duplicates, prunes overlaps and converts to blobs.
pub(crate) fn finish(spec: &LogSpec, mut peaks: Vec<Peak>) -> Vec<Blob> {
    sort_peaks(&mut peaks);
    let keep = prune::prune(&peaks, spec.sigmas(), spec.overlap());
    peaks
        .iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(p, _)| Blob {
            x: p.x as f32,
            y: p.y as f32,
            sigma: spec.sigmas()[p.scale as usize] as f32,
            response: p.response as f32,
        })
        .collect()
}

/// Sorts peaks into the output order and removes duplicates.
pub(crate) fn sort_peaks(peaks: &mut Vec<Peak>) {
    peaks.sort_by(|a, b| {
        b.response
            .total_cmp(&a.response)
            .then(a.y.cmp(&b.y))
            .then(a.x.cmp(&b.x))
            .then(a.scale.cmp(&b.scale))
    });
    peaks.dedup_by(|a, b| a.y == b.y && a.x == b.x && a.scale == b.scale);
}

/// Whether `pred` holds for any value of `run` (a run of at most 16 values of a row), tested
/// on all 16 at once for a full run so that the compiler vectorizes it.
#[inline(always)]
pub(crate) fn any_in_run(run: &[f32], pred: impl Fn(f32) -> bool) -> bool {
    match <&[f32; 16]>::try_from(run) {
        Ok(full) => full.iter().fold(false, |any, &v| any | pred(v)),
        Err(_) => run.iter().any(|&v| pred(v)),
    }
}

/// Whether a peak at `(x, y)` lies inside the excluded border of a `width x height` image.
pub(crate) fn in_excluded_border(
    x: usize,
    y: usize,
    width: usize,
    height: usize,
    border: u32,
) -> bool {
    let b = border as usize;
    b > 0 && (x < b || y < b || x + b >= width || y + b >= height)
}
