//! The exact detector: the reference's blobs, bit for bit, from an `f32` response cube with a
//! proven error bound, and exact `f64` responses only where that bound cannot decide.
//!
//! # Approximate cube
//! Every sigma's response is computed at full resolution in `f32` with the reference's own
//! kernels (rounded to `f32`) and separable passes, in bands of [`BAND`] rows (all sigmas of a
//! band at once, bands in parallel), so memory is the image plus a few rows per thread. For an
//! image whose values are at most `M` in magnitude, each approximate value `A` differs from the
//! reference's `f64` value `R` by at most `E = sigma^2 M S0 S2 (2 g (2 + g) + 8 u)` plus the same
//! expression in `f64` (`S0`, `S2`: the sums of the absolute kernel weights; `u = 2^-24`;
//! `g = gamma(radius + 4)`, the usual bound of a sum of `radius + 1` rounded products of rounded
//! weights and rounded pair sums, whatever the summation order and whether products are fused).
//! Where the CPU has AVX-512F and FMA, the passes run in the `cube_avx512` kernels: the same
//! sums in another order, with their partial sums in registers and no load straddling two cache
//! lines, so the same bound (tested against the exact values).
//!
//! # Decisions
//! A pixel of sigma `i` can only be a peak if `A + E > threshold` and no value of its 26
//! neighbours is certainly larger (`A_q - E_q > A + E`). It certainly is one if, moreover,
//! `A - E > threshold` and every neighbour is certainly smaller (`A_q + E_q < A - E`); then only
//! its exact response is computed (for the output and its order). The others, ties within the
//! bound, are decided with exact responses of the whole neighbourhood, as the reference does.
//! As in the fast detector, sigmas are decided from the largest down, and a peak that a larger
//! blob surviving pruning drops is not evaluated (it cannot change the output).
//!
//! Images with non-finite values go to the reference.

use super::exact::{ExactCache, ScaleKernels, pad_reflect, reflect};

use super::gray::GrayF32;
use super::prune::Survivors;
use super::{Blob, LogSpec, Peak, any_in_run, finish, in_excluded_border};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Rows of output per band of the approximate cube.
const BAND: usize = 32;
/// Side of the square cells (pixels) whose peaks share one cache of exact values.
const GROUP_CELL: usize = 64;
/// `f32` unit roundoff.
const U32: f64 = 1.0 / (1u64 << 24) as f64;
/// `f64` unit roundoff.
const U64: f64 = 1.0 / (1u64 << 53) as f64;

/// One sigma's kernels in `f32` and the bound of its approximate values.
struct Scale {
    k0: Vec<f32>,
    k2: Vec<f32>,
    factor: f32,
    bound: f32,
}

/// `gamma(n) = n u / (1 - n u)`.
fn gamma(n: usize, u: f64) -> f64 {
    let nu = n as f64 * u;
    nu / (1.0 - nu)
}

impl Scale {
    fn new(k: &ScaleKernels, max_abs: f64) -> Self {
        let sum_abs = |w: &[f64]| w[0].abs() + 2.0 * w[1..].iter().map(|v| v.abs()).sum::<f64>();
        let base = k.sigma * k.sigma * max_abs * sum_abs(&k.k0) * sum_abs(&k.k2);
        let rel = |u: f64| {
            let g = gamma(k.radius + 4, u);
            2.0 * g * (2.0 + g) + 8.0 * u
        };
        // A little slack for the rounding of this very computation.
        let bound = base * (rel(U32) + rel(U64)) * 1.01;
        Scale {
            k0: k.k0.iter().map(|&v| v as f32).collect(),
            k2: k.k2.iter().map(|&v| v as f32).collect(),
            factor: -(k.sigma * k.sigma) as f32,
            // Rounded up, so the f32 bound is never below the f64 one.
            bound: next_up(bound as f32),
        }
    }
}

/// The smallest `f32` above a finite non-negative `v`.
fn next_up(v: f32) -> f32 {
    f32::from_bits(v.to_bits() + 1)
}

/// Pixels `(x, y)` of one sigma in one cell: certain peaks, and pixels to decide exactly.
type CellWork = (Vec<(u32, u32)>, Vec<(u32, u32)>);

/// What a band's classification found: pixels `(x, y)` per sigma that certainly are peaks,
/// and those the bound cannot decide.
#[derive(Default)]
struct BandFinds {
    certain: Vec<Vec<(u32, u32)>>,
    undecided: Vec<Vec<(u32, u32)>>,
}

/// Blobs of `img` by the definition, bit-identical to [`super::reference_blob_log`] (see the module
/// documentation for how).
pub fn exact_blob_log(spec: &LogSpec, img: &GrayF32) -> Vec<Blob> {
    finish(spec, exact_peaks(spec, img))
}

/// An upper estimate of the memory (bytes) that [`exact_blob_log`] takes for a
/// `width x height` image, besides the image itself: a copy of the image with aligned rows (for
/// the AVX-512 kernels), each thread's band of every sigma's approximate cube and of the
/// vertical pass, the lists of peaks, and the exact stage's caches (a few rows per peak,
/// counted as one byte per pixel).
pub fn exact_memory_bytes(spec: &LogSpec, width: u32, height: u32) -> u64 {
    let (w, pixels) = (u64::from(width), u64::from(width) * u64::from(height));
    let threads = rayon::current_num_threads().max(1) as u64;
    let n = spec.sigmas().len() as u64;
    let band = 4 * n * (BAND as u64 + 2) * w;
    let rmax = spec
        .sigmas()
        .iter()
        .map(|&s| (4.0 * s + 0.5) as u64)
        .max()
        .unwrap_or(0);
    // The vertical pass's two planes of padded rows (see `cube_avx512::padded_len`).
    let padded_row = w.div_ceil(64) * 64 + 2 * 16 * (rmax / 16 + 1) + 64;
    let vertical = 2 * 4 * (BAND as u64 + 2) * padded_row;
    let rows = 4 * 5 * (w + 2 * rmax);
    // The band's source rows, aligned.
    let source = 4 * w.div_ceil(16) * 16 * (BAND as u64 + 2 + 2 * rmax);
    threads * (band + vertical + source + rows) + pixels
}

/// The reference's peaks (unordered).
pub(crate) fn exact_peaks(spec: &LogSpec, img: &GrayF32) -> Vec<Peak> {
    let data = img.data();
    if !data.iter().all(|v| v.is_finite()) {
        return super::reference::reference_peaks(spec, img);
    }
    let max_abs = data.iter().fold(0.0f32, |a, &v| a.max(v.abs()));
    let (w, h) = (img.width() as usize, img.height() as usize);
    let kernels: Vec<ScaleKernels> = spec
        .sigmas()
        .iter()
        .map(|&s| ScaleKernels::new(s))
        .collect();
    let scales: Vec<Scale> = kernels
        .iter()
        .map(|k| Scale::new(k, f64::from(max_abs)))
        .collect();
    let n = scales.len();
    let bands: Vec<usize> = (0..h).step_by(BAND).collect();
    let finds: Vec<BandFinds> = bands
        .par_iter()
        .map(|&y0| classify_band(spec, img, &scales, y0, (y0 + BAND).min(h)))
        .collect();
    let mut certain: Vec<Vec<(u32, u32)>> = vec![Vec::new(); n];
    let mut undecided: Vec<Vec<(u32, u32)>> = vec![Vec::new(); n];
    for f in finds {
        for (i, (c, u)) in f.certain.into_iter().zip(f.undecided).enumerate() {
            certain[i].extend(c);
            undecided[i].extend(u);
        }
    }

    let cells_x = w.div_ceil(GROUP_CELL);
    let cell_of = |x: u32, y: u32| (y as usize / GROUP_CELL) * cells_x + x as usize / GROUP_CELL;
    let mut cells: BTreeMap<usize, ExactCache> = BTreeMap::new();
    let mut peaks: Vec<Peak> = Vec::new();
    let mut survivors = Survivors::new(spec);
    for i in (0..n).rev() {
        // Per cell: the certain peaks and the undecided pixels not dropped by a larger blob.
        let mut groups: BTreeMap<usize, CellWork> = BTreeMap::new();
        for &(x, y) in &certain[i] {
            if !survivors.kills(f64::from(x), f64::from(y), i) {
                groups.entry(cell_of(x, y)).or_default().0.push((x, y));
            }
        }
        for &(x, y) in &undecided[i] {
            if !survivors.kills(f64::from(x), f64::from(y), i) {
                groups.entry(cell_of(x, y)).or_default().1.push((x, y));
            }
        }
        let mut work: Vec<(usize, ExactCache, CellWork)> = groups
            .into_iter()
            .map(|(key, g)| {
                let cache = cells
                    .remove(&key)
                    .unwrap_or_else(|| ExactCache::new(img, &kernels));
                (key, cache, g)
            })
            .collect();
        let thr = spec.threshold();
        let found: Vec<Vec<Peak>> = work
            .par_iter_mut()
            .map(|(_, cache, (sure, maybe))| {
                let mut out = Vec::with_capacity(sure.len());
                for &(x, y) in sure.iter() {
                    let v = cache.value(i, x as usize, y as usize);
                    out.push(Peak {
                        y,
                        x,
                        scale: i as u32,
                        response: v,
                    });
                }
                for &(x, y) in maybe.iter() {
                    let (xu, yu) = (x as usize, y as usize);
                    let v = cache.value(i, xu, yu);
                    if v.partial_cmp(&thr) != Some(std::cmp::Ordering::Greater) {
                        continue;
                    }
                    let is_max = (i.saturating_sub(1)..(i + 2).min(n)).all(|j| {
                        (yu.saturating_sub(1)..(yu + 2).min(h)).all(|yy| {
                            let (xa, xb) = (xu.saturating_sub(1), (xu + 2).min(w));
                            cache.row_values(j, yy, xa, xb).iter().all(|&u| u <= v)
                        })
                    });
                    if is_max {
                        out.push(Peak {
                            y,
                            x,
                            scale: i as u32,
                            response: v,
                        });
                    }
                }
                // The sums are the bulk of a cache: only the cells in progress keep them.
                cache.forget_sums();
                out
            })
            .collect();
        // Only the cells of this sigma keep their exact values, and only those of the sigmas
        // still to come (forgotten values are recomputed, bit for bit, if needed again).
        cells.clear();
        for (key, mut cache, _) in work {
            cache.forget_above(i);
            cells.insert(key, cache);
        }
        peaks.extend(found.into_iter().flatten());
        survivors.update(&peaks);
    }
    peaks
}

/// Computes the approximate cube on rows `y0 - 1 ..= y1` (clamped to the image) and sorts the
/// pixels of rows `y0..y1` into certain and undecided peaks.
fn classify_band(
    spec: &LogSpec,
    img: &GrayF32,
    scales: &[Scale],
    y0: usize,
    y1: usize,
) -> BandFinds {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (ra, rb) = (y0.saturating_sub(1), (y1 + 1).min(h));
    let rows = rb - ra;
    let n = scales.len();
    let rmax = scales.iter().map(|s| s.k0.len() - 1).max().unwrap_or(0);
    let mut planes: Vec<Vec<f32>> = vec![vec![0.0; rows * w]; n];
    #[cfg(target_arch = "x86_64")]
    if super::cube_avx512::available() {
        approximate_band_avx512(img, scales, ra, rows, &mut planes);
        return classify(spec, img, scales, &planes, (ra, y0, y1));
    }
    let mut t0 = vec![0.0f32; w];
    let mut t2 = vec![0.0f32; w];
    let mut p0 = vec![0.0f32; w + 2 * rmax];
    let mut p2 = vec![0.0f32; w + 2 * rmax];
    for (s, plane) in scales.iter().zip(planes.iter_mut()) {
        let r = s.k0.len() - 1;
        for (dy, out) in plane.chunks_exact_mut(w).enumerate() {
            vertical_row(
                img.data(),
                (w, h),
                (&s.k0, &s.k2),
                ra + dy,
                &mut t0,
                &mut t2,
            );
            pad_reflect(&t0, r, &mut p0[..w + 2 * r]);
            pad_reflect(&t2, r, &mut p2[..w + 2 * r]);
            horizontal_row(
                &p0[..w + 2 * r],
                &p2[..w + 2 * r],
                (&s.k0, &s.k2),
                s.factor,
                out,
            );
        }
    }
    classify(spec, img, scales, &planes, (ra, y0, y1))
}

/// The approximate cube on the `rows` rows from `ra` with the AVX-512 kernels: the vertical
/// pass of the whole band, strip by strip, into rows with reflected margins, then the
/// horizontal pass row by row.
#[cfg(target_arch = "x86_64")]
fn approximate_band_avx512(
    img: &GrayF32,
    scales: &[Scale],
    ra: usize,
    rows: usize,
    planes: &mut [Vec<f32>],
) {
    use super::cube_avx512::{
        Aligned, horizontal_row, margin, padded_len, reflect_margins, vertical_band,
    };
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rmax = scales.iter().map(|s| s.k0.len() - 1).max().unwrap_or(0);
    // The band's source rows `ra - rmax .. ra + rows + rmax` (reflected), each a multiple of 16
    // values and 64-byte aligned, so that every strip of the vertical pass reads whole cache
    // lines.
    let stride = w.div_ceil(16) * 16;
    let span = rows + 2 * rmax;
    let mut source = Aligned::new(span * stride);
    for (i, dst) in source.as_mut_slice().chunks_exact_mut(stride).enumerate() {
        let y = reflect((ra + i) as isize - rmax as isize, h);
        dst[..w].copy_from_slice(&img.data()[y * w..(y + 1) * w]);
    }
    let f = margin(rmax);
    let len = padded_len(w, f);
    let mut t0 = Aligned::new(rows * len);
    let mut t2 = Aligned::new(rows * len);
    for (s, plane) in scales.iter().zip(planes.iter_mut()) {
        let r = s.k0.len() - 1;
        let (t0, t2) = (t0.as_mut_slice(), t2.as_mut_slice());
        // Source row `i - r` of the band is row `rmax - r + i` of the copy.
        vertical_band(
            (source.as_slice(), rmax - r, stride),
            w,
            (&s.k0, &s.k2),
            rows,
            (t0, t2),
            (len, f),
        );
        for (dy, out) in plane.chunks_exact_mut(w).enumerate() {
            let (r0, r2) = (
                &mut t0[dy * len..(dy + 1) * len],
                &mut t2[dy * len..(dy + 1) * len],
            );
            reflect_margins(r0, f, w, r);
            reflect_margins(r2, f, w, r);
            horizontal_row(r0, r2, f, (&s.k0, &s.k2), s.factor, out);
        }
    }
}

/// Sorts the pixels of rows `y0..y1` into certain and undecided peaks, from the approximate
/// cube `planes` of the rows from `ra`.
fn classify(
    spec: &LogSpec,
    img: &GrayF32,
    scales: &[Scale],
    planes: &[Vec<f32>],
    (ra, y0, y1): (usize, usize, usize),
) -> BandFinds {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let n = scales.len();
    let thr = spec.threshold() as f32;
    let mut finds = BandFinds {
        certain: vec![Vec::new(); n],
        undecided: vec![Vec::new(); n],
    };
    for i in 0..n {
        let e = scales[i].bound;
        let js = i.saturating_sub(1)..(i + 2).min(n);
        for y in y0..y1 {
            let row = &planes[i][(y - ra) * w..(y - ra + 1) * w];
            // The common case, far below the threshold: a run of 16 values, none above it, is
            // skipped after one vectorized test (values are finite).
            let runs = row
                .chunks(16)
                .enumerate()
                .filter(|(_, run)| any_in_run(run, |v| v + e > thr));
            for (x, &a) in runs.flat_map(|(c, run)| (16 * c..).zip(run)) {
                if a + e <= thr || in_excluded_border(x, y, w, h, spec.exclude_border()) {
                    continue;
                }
                let (hi, lo) = (a + e, a - e);
                let mut possible = true;
                let mut certain = lo > thr;
                'nb: for j in js.clone() {
                    let ej = scales[j].bound;
                    for yy in y.saturating_sub(1)..(y + 2).min(h) {
                        let nrow = &planes[j][(yy - ra) * w..(yy - ra + 1) * w];
                        for (xx, &q) in nrow
                            .iter()
                            .enumerate()
                            .take((x + 2).min(w))
                            .skip(x.saturating_sub(1))
                        {
                            if j == i && yy == y && xx == x {
                                continue;
                            }
                            if q - ej > hi {
                                possible = false;
                                break 'nb;
                            }
                            certain &= q + ej < lo;
                        }
                    }
                }
                if possible {
                    let list = if certain {
                        &mut finds.certain[i]
                    } else {
                        &mut finds.undecided[i]
                    };
                    list.push((x as u32, y as u32));
                }
            }
        }
    }
    finds
}

/// Runs `$body` with fused multiply-adds where the CPU has them (AVX-512F, or AVX2 with FMA),
/// and with separate products and sums otherwise: the approximate cube may round differently
/// on different CPUs, its bound holds for both, and the output does not depend on it. The
/// second parameter is the number of outputs computed together, their sums kept in registers
/// over all taps (32 registers of 16 lanes with AVX-512, 16 of 8 with AVX2).
macro_rules! fma_dispatch {
    ($name:ident / $body:ident ( $($arg:ident : $ty:ty),* $(,)? )) => {
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,fma")]
                fn avx512($($arg: $ty),*) {
                    $body::<true, 64>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $body::<true, 32>($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports AVX-512F and FMA, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports AVX2 and FMA, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body::<false, 32>($($arg),*)
        }
    };
}

/// `a * b + c`, fused when `FUSED`.
#[inline(always)]
fn madd<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FUSED { a.mul_add(b, c) } else { a * b + c }
}

fma_dispatch! {
    vertical_row / vertical_row_body(
        src: &[f32], size: (usize, usize), k: (&[f32], &[f32]), y: usize, t0: &mut [f32], t2: &mut [f32]
    )
}

#[inline(always)]
fn vertical_row_body<const FUSED: bool, const BLOCK: usize>(
    src: &[f32],
    (w, h): (usize, usize),
    k: (&[f32], &[f32]),
    y: usize,
    t0: &mut [f32],
    t2: &mut [f32],
) {
    let r = k.0.len() - 1;
    // Row offsets of the centre and of the tap pairs `1..=r`, computed once.
    let rows: Vec<(usize, usize)> = (0..=r)
        .map(|j| {
            (
                reflect(y as isize - j as isize, h) * w,
                reflect((y + j) as isize, h) * w,
            )
        })
        .collect();
    let mut c = 0;
    while c + BLOCK <= w {
        vertical_block::<FUSED, BLOCK>(src, &rows, k, c, t0, t2);
        c += BLOCK;
    }
    while c + 16 <= w {
        vertical_block::<FUSED, 16>(src, &rows, k, c, t0, t2);
        c += 16;
    }
    while c < w {
        vertical_block::<FUSED, 1>(src, &rows, k, c, t0, t2);
        c += 1;
    }
}

/// The vertical pass at columns `c..c + B`.
#[inline(always)]
fn vertical_block<const FUSED: bool, const B: usize>(
    src: &[f32],
    rows: &[(usize, usize)],
    (k0, k2): (&[f32], &[f32]),
    c: usize,
    t0: &mut [f32],
    t2: &mut [f32],
) {
    let mut a0 = [0.0f32; B];
    let mut a2 = [0.0f32; B];
    let centre = &src[rows[0].0 + c..rows[0].0 + c + B];
    for q in 0..B {
        a0[q] = centre[q] * k0[0];
        a2[q] = centre[q] * k2[0];
    }
    for ((&(ya, yb), &w0), &w2) in rows.iter().zip(k0).zip(k2).skip(1) {
        let ra = &src[ya + c..ya + c + B];
        let rb = &src[yb + c..yb + c + B];
        for q in 0..B {
            let s = ra[q] + rb[q];
            a0[q] = madd::<FUSED>(s, w0, a0[q]);
            a2[q] = madd::<FUSED>(s, w2, a2[q]);
        }
    }
    t0[c..c + B].copy_from_slice(&a0);
    t2[c..c + B].copy_from_slice(&a2);
}

fma_dispatch! {
    horizontal_row / horizontal_row_body(
        p0: &[f32], p2: &[f32], k: (&[f32], &[f32]), factor: f32, out: &mut [f32]
    )
}

#[inline(always)]
fn horizontal_row_body<const FUSED: bool, const BLOCK: usize>(
    p0: &[f32],
    p2: &[f32],
    k: (&[f32], &[f32]),
    factor: f32,
    out: &mut [f32],
) {
    let w = out.len();
    let mut x = 0;
    while x + BLOCK <= w {
        horizontal_block::<FUSED, BLOCK>(p0, p2, k, factor, x, out);
        x += BLOCK;
    }
    while x + 16 <= w {
        horizontal_block::<FUSED, 16>(p0, p2, k, factor, x, out);
        x += 16;
    }
    while x < w {
        horizontal_block::<FUSED, 1>(p0, p2, k, factor, x, out);
        x += 1;
    }
}

/// The horizontal pass and the response at outputs `x..x + B`.
#[inline(always)]
fn horizontal_block<const FUSED: bool, const B: usize>(
    p0: &[f32],
    p2: &[f32],
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    x: usize,
    out: &mut [f32],
) {
    let r = k0.len() - 1;
    let c = r + x;
    // Lyy: K0 along x of the K2 vertical pass; Lxx: K2 along x of the K0 pass.
    let mut yy = [0.0f32; B];
    let mut xx = [0.0f32; B];
    let (m2, m0) = (&p2[c..c + B], &p0[c..c + B]);
    for q in 0..B {
        yy[q] = m2[q] * k0[0];
        xx[q] = m0[q] * k2[0];
    }
    for j in 1..=r {
        let (w0, w2) = (k0[j], k2[j]);
        let (a2, b2) = (&p2[c - j..c - j + B], &p2[c + j..c + j + B]);
        let (a0, b0) = (&p0[c - j..c - j + B], &p0[c + j..c + j + B]);
        for q in 0..B {
            yy[q] = madd::<FUSED>(a2[q] + b2[q], w0, yy[q]);
            xx[q] = madd::<FUSED>(a0[q] + b0[q], w2, xx[q]);
        }
    }
    for q in 0..B {
        out[x + q] = factor * (yy[q] + xx[q]);
    }
}

#[cfg(test)]
mod tests {
    use super::super::LogParams;
    use super::super::reference::response_plane;
    use super::super::testutil::random_scene;
    use super::*;

    #[test]
    fn approximate_values_stay_within_their_bound() {
        let spec = LogParams::default().validate().expect("valid");
        let (img, _) = random_scene(3, 150, 110, 8, (1.5, 20.0), 0.05);
        let (w, h) = (150usize, 110usize);
        let max_abs = img.data().iter().fold(0.0f32, |a, &v| a.max(v.abs()));
        for &sigma in spec.sigmas() {
            let k = ScaleKernels::new(sigma);
            let s = Scale::new(&k, f64::from(max_abs));
            let exact = response_plane(&img, &k);
            let r = k.radius;
            let (mut t0, mut t2) = (vec![0.0; w], vec![0.0; w]);
            let (mut p0, mut p2) = (vec![0.0; w + 2 * r], vec![0.0; w + 2 * r]);
            let mut out = vec![0.0; w];
            let mut worst = 0.0f64;
            for y in 0..h {
                vertical_row(img.data(), (w, h), (&s.k0, &s.k2), y, &mut t0, &mut t2);
                pad_reflect(&t0, r, &mut p0);
                pad_reflect(&t2, r, &mut p2);
                horizontal_row(&p0, &p2, (&s.k0, &s.k2), s.factor, &mut out);
                for x in 0..w {
                    worst = worst.max((f64::from(out[x]) - exact[y * w + x]).abs());
                }
            }
            assert!(
                worst <= f64::from(s.bound),
                "sigma {sigma}: error {worst} above the bound {}",
                s.bound
            );
            // The bound is not vacuous: small next to the responses that matter.
            assert!(s.bound < 1e-4, "sigma {sigma}: bound {}", s.bound);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_band_values_stay_within_their_bound() {
        if !super::super::cube_avx512::available() {
            eprintln!("no AVX-512F and FMA here: nothing to test");
            return;
        }
        let spec = LogParams::default().validate().expect("valid");
        // Widths that leave a partial strip and a partial block; bands at the top, inside and
        // at the bottom, of odd and even heights.
        for (seed, w, h) in [(3u64, 150usize, 110usize), (5, 97, 61), (8, 64, 40)] {
            let (img, _) = random_scene(seed, w as u32, h as u32, 8, (1.5, 20.0), 0.05);
            let max_abs = img.data().iter().fold(0.0f32, |a, &v| a.max(v.abs()));
            let kernels: Vec<ScaleKernels> = spec
                .sigmas()
                .iter()
                .map(|&s| ScaleKernels::new(s))
                .collect();
            let scales: Vec<Scale> = kernels
                .iter()
                .map(|k| Scale::new(k, f64::from(max_abs)))
                .collect();
            let exact: Vec<Vec<f64>> = kernels.iter().map(|k| response_plane(&img, k)).collect();
            for (ra, rows) in [(0, 7), ((h - 34) / 2, 34), (h - 33, 33), (0, h)] {
                let mut planes = vec![vec![f32::NAN; rows * w]; scales.len()];
                approximate_band_avx512(&img, &scales, ra, rows, &mut planes);
                for (i, plane) in planes.iter().enumerate() {
                    for t in 0..rows {
                        for x in 0..w {
                            let (a, e) = (plane[t * w + x], exact[i][(ra + t) * w + x]);
                            assert!(
                                (f64::from(a) - e).abs() <= f64::from(scales[i].bound),
                                "{w}x{h}, sigma {}, ({x}, {}): {a} against {e}, bound {}",
                                kernels[i].sigma,
                                ra + t,
                                scales[i].bound
                            );
                        }
                    }
                }
            }
        }
    }
}
