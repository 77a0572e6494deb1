//! `f32` separable filters for the fast detector's approximate stage: symmetric blurs,
//! decimation by two, and the 5-point Laplacian, all with `reflect` borders and parallel over
//! rows (every output value is computed the same way whatever the split, so results do not
//! depend on scheduling).
//!
//! Inner loops run over contiguous outputs with the taps outside, so the compiler vectorizes
//! them without reordering any single output's sum.

use super::exact::{pad_reflect, reflect};
use crate::simd::dispatch;
use rayon::prelude::*;
use std::ops::Range;

/// Below this many output values a pass runs on the calling thread.
const PARALLEL_MIN: usize = 1 << 14;

/// Runs `f(rows, chunk)` over chunks of whole rows of `dst` (rows of `w` values), in parallel
/// for large outputs.
fn par_rows<F>(dst: &mut [f32], w: usize, f: F)
where
    F: Fn(Range<usize>, &mut [f32]) + Sync + Send,
{
    let h = dst.len() / w;
    if dst.len() < PARALLEL_MIN {
        f(0..h, dst);
        return;
    }
    let threads = rayon::current_num_threads().max(1);
    let rows = h.div_ceil(4 * threads).max(4);
    dst.par_chunks_mut(rows * w)
        .enumerate()
        .for_each(|(c, chunk)| {
            let y0 = c * rows;
            f(y0..y0 + chunk.len() / w, chunk);
        });
}

/// Halves of a normalized sampled Gaussian: `k[j]` weighs offsets `+j` and `-j`; the radius is
/// `ceil(truncate * sigma)`.
pub(crate) fn gaussian_half(sigma: f64, truncate: f64) -> Vec<f32> {
    let r = (truncate * sigma).ceil().max(1.0) as usize;
    let g: Vec<f64> = (0..=r)
        .map(|j| crate::math::exp(-0.5 * (j * j) as f64 / (sigma * sigma)))
        .collect();
    let sum = g[0] + 2.0 * g[1..].iter().sum::<f64>();
    g.iter().map(|v| (v / sum) as f32).collect()
}

/// Weights of a decimating Gaussian evaluated half-way between two samples: `k[m]` weighs the
/// samples at offsets `+(m + 1/2)` and `-(m + 1/2)` from the output position.
pub(crate) fn decimation_half(sigma: f64, truncate: f64) -> Vec<f32> {
    let n = (truncate * sigma).ceil().max(1.0) as usize;
    let g: Vec<f64> = (0..n)
        .map(|m| crate::math::exp(-0.5 * (m as f64 + 0.5).powi(2) / (sigma * sigma)))
        .collect();
    let sum = 2.0 * g.iter().sum::<f64>();
    g.iter().map(|v| (v / sum) as f32).collect()
}

/// Vertical symmetric filter of a `w x h` image with kernel halves `k`.
pub(crate) fn vertical(src: &[f32], w: usize, h: usize, k: &[f32], dst: &mut [f32]) {
    par_rows(&mut dst[..w * h], w, |rows, chunk| {
        for (y, out) in rows.zip(chunk.chunks_exact_mut(w)) {
            vertical_row(src, w, h, k, y, out);
        }
    });
}

dispatch! {
    fn vertical_row / vertical_row_body(src: &[f32], w: usize, h: usize, k: &[f32], y: usize, out: &mut [f32])
}

#[inline(always)]
fn vertical_row_body(src: &[f32], w: usize, h: usize, k: &[f32], y: usize, out: &mut [f32]) {
    let centre = &src[y * w..(y + 1) * w];
    for (o, &v) in out.iter_mut().zip(centre) {
        *o = v * k[0];
    }
    for j in (1..k.len()).rev() {
        let ya = reflect(y as isize - j as isize, h);
        let yb = reflect(y as isize + j as isize, h);
        let (ra, rb) = (&src[ya * w..(ya + 1) * w], &src[yb * w..(yb + 1) * w]);
        let kj = k[j];
        for ((o, &a), &b) in out.iter_mut().zip(ra).zip(rb) {
            *o += (a + b) * kj;
        }
    }
}

/// Horizontal symmetric filter of a `w x h` image with kernel halves `k`.
pub(crate) fn horizontal(src: &[f32], w: usize, h: usize, k: &[f32], dst: &mut [f32]) {
    let r = k.len() - 1;
    par_rows(&mut dst[..w * h], w, |rows, chunk| {
        let mut pad = vec![0.0f32; w + 2 * r];
        for (y, out) in rows.zip(chunk.chunks_exact_mut(w)) {
            pad_reflect(&src[y * w..(y + 1) * w], r, &mut pad);
            horizontal_row(&pad, k, out);
        }
    });
}

dispatch! {
    fn horizontal_row / horizontal_row_body(pad: &[f32], k: &[f32], out: &mut [f32])
}

#[inline(always)]
fn horizontal_row_body(pad: &[f32], k: &[f32], out: &mut [f32]) {
    let (w, r) = (out.len(), k.len() - 1);
    for (o, &v) in out.iter_mut().zip(&pad[r..r + w]) {
        *o = v * k[0];
    }
    for j in (1..=r).rev() {
        let kj = k[j];
        let (a, b) = (&pad[r - j..r - j + w], &pad[r + j..r + j + w]);
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o += (a + b) * kj;
        }
    }
}

/// The scale-normalized LoG `factor * (Lyy + Lxx)` of a `w x h` image with the separable
/// Gaussian (`k0`) and second-derivative (`k2`) kernel halves, row by row: vertical (both
/// kernels at once), then horizontal; no image-sized temporaries.
pub(crate) fn log_pair(
    src: &[f32],
    (w, h): (usize, usize),
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    dst: &mut [f32],
) {
    let r = k0.len().max(k2.len()) - 1;
    par_rows(&mut dst[..w * h], w, |rows, chunk| {
        let (mut t0, mut t2) = (vec![0.0f32; w], vec![0.0f32; w]);
        let (mut p0, mut p2) = (vec![0.0f32; w + 2 * r], vec![0.0f32; w + 2 * r]);
        let mut lxx = vec![0.0f32; w];
        for (y, out) in rows.zip(chunk.chunks_exact_mut(w)) {
            vertical_pair_row(src, w, h, (k0, k2), y, &mut t0, &mut t2);
            pad_reflect(&t0, r, &mut p0);
            pad_reflect(&t2, r, &mut p2);
            horizontal_pair_row(&p0, &p2, (k0, k2), factor, &mut lxx, out);
        }
    });
}

dispatch! {
    fn vertical_pair_row / vertical_pair_row_body(
        src: &[f32], w: usize, h: usize, k: (&[f32], &[f32]), y: usize, o0: &mut [f32], o2: &mut [f32]
    )
}

#[inline(always)]
fn vertical_pair_row_body(
    src: &[f32],
    w: usize,
    h: usize,
    (k0, k2): (&[f32], &[f32]),
    y: usize,
    o0: &mut [f32],
    o2: &mut [f32],
) {
    let centre = &src[y * w..(y + 1) * w];
    for ((a0, a2), &v) in o0.iter_mut().zip(o2.iter_mut()).zip(centre) {
        *a0 = v * k0[0];
        *a2 = v * k2[0];
    }
    for j in (1..k0.len()).rev() {
        let ya = reflect(y as isize - j as isize, h);
        let yb = reflect(y as isize + j as isize, h);
        let (ra, rb) = (&src[ya * w..(ya + 1) * w], &src[yb * w..(yb + 1) * w]);
        let (w0, w2) = (k0[j], k2[j]);
        for (((a0, a2), &a), &b) in o0.iter_mut().zip(o2.iter_mut()).zip(ra).zip(rb) {
            let s = a + b;
            *a0 += s * w0;
            *a2 += s * w2;
        }
    }
}

dispatch! {
    fn horizontal_pair_row / horizontal_pair_row_body(
        p0: &[f32], p2: &[f32], k: (&[f32], &[f32]), factor: f32, lxx: &mut [f32], out: &mut [f32]
    )
}

#[inline(always)]
fn horizontal_pair_row_body(
    p0: &[f32],
    p2: &[f32],
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    lxx: &mut [f32],
    out: &mut [f32],
) {
    let (w, r) = (out.len(), k0.len() - 1);
    // `out` holds Lyy (K0 along x of the K2 vertical pass), `lxx` K2 along x of the K0 pass.
    for (((o, x), &v2), &v0) in out
        .iter_mut()
        .zip(lxx.iter_mut())
        .zip(&p2[r..r + w])
        .zip(&p0[r..r + w])
    {
        *o = v2 * k0[0];
        *x = v0 * k2[0];
    }
    for j in (1..=r).rev() {
        let (w0, w2) = (k0[j], k2[j]);
        let (a2, b2) = (&p2[r - j..r - j + w], &p2[r + j..r + j + w]);
        let (a0, b0) = (&p0[r - j..r - j + w], &p0[r + j..r + j + w]);
        for (((o, x), (&a, &b)), (&c, &d)) in out
            .iter_mut()
            .zip(lxx.iter_mut())
            .zip(a2.iter().zip(b2))
            .zip(a0.iter().zip(b0))
        {
            *o += (a + b) * w0;
            *x += (c + d) * w2;
        }
    }
    for (o, &x) in out.iter_mut().zip(lxx.iter()) {
        *o = factor * (*o + x);
    }
}

/// Vertical decimation: output row `j` (of `h / 2`) is the filtered value half-way between
/// source rows `2j` and `2j + 1`, with decimation halves `k`.
#[cfg(test)]
pub(crate) fn decimate_rows(src: &[f32], w: usize, h: usize, k: &[f32], dst: &mut [f32]) {
    par_rows(&mut dst[..w * (h / 2)], w, |rows, chunk| {
        for (j, out) in rows.zip(chunk.chunks_exact_mut(w)) {
            decimate_rows_row(src, w, h, k, j, out);
        }
    });
}

dispatch! {
    fn decimate_rows_row / decimate_rows_row_body(src: &[f32], w: usize, h: usize, k: &[f32], j: usize, out: &mut [f32])
}

#[inline(always)]
fn decimate_rows_row_body(src: &[f32], w: usize, h: usize, k: &[f32], j: usize, out: &mut [f32]) {
    out.fill(0.0);
    for m in (0..k.len() as isize).rev() {
        let ya = reflect(2 * j as isize - m, h);
        let yb = reflect(2 * j as isize + 1 + m, h);
        let (ra, rb) = (&src[ya * w..(ya + 1) * w], &src[yb * w..(yb + 1) * w]);
        let km = k[m as usize];
        for ((o, &a), &b) in out.iter_mut().zip(ra).zip(rb) {
            *o += (a + b) * km;
        }
    }
}

/// Horizontal decimation: output column `i` (of `w / 2`) is the filtered value half-way between
/// source columns `2i` and `2i + 1`, with decimation halves `k`.
#[cfg(test)]
pub(crate) fn decimate_cols(src: &[f32], w: usize, h: usize, k: &[f32], dst: &mut [f32]) {
    let w2 = w / 2;
    par_rows(&mut dst[..w2 * h], w2, |rows, chunk| {
        let mut halves = Halves::new(w, k.len());
        for (y, out) in rows.zip(chunk.chunks_exact_mut(w2)) {
            halves.decimate(&src[y * w..(y + 1) * w], k, out);
        }
    });
}

/// Decimation by two in both directions: [`decimate_rows`] then [`decimate_cols`] with the
/// same halves `k`, row by row, so no half-size temporary is needed (the same values).
pub(crate) fn decimate(src: &[f32], w: usize, h: usize, k: &[f32], dst: &mut [f32]) {
    let w2 = w / 2;
    par_rows(&mut dst[..w2 * (h / 2)], w2, |rows, chunk| {
        let mut halves = Halves::new(w, k.len());
        let mut row = vec![0.0f32; w];
        for (j, out) in rows.zip(chunk.chunks_exact_mut(w2)) {
            decimate_rows_row(src, w, h, k, j, &mut row);
            halves.decimate(&row, k, out);
        }
    });
}

/// The even and odd columns of a row for horizontal decimation with `n` halves: output `i`
/// pairs source columns `2i - m` and `2i + 1 + m` with weight `k[m]`. With
/// `even[t]` = column `2(t - n)` and `odd[t]` = column `2(t - n) + 1`, for `m = 2q` these are
/// `even[i + n - q]` and `odd[i + n + q]`, for `m = 2q + 1` `odd[i + n - q - 1]` and
/// `even[i + n + q + 1]`: contiguous in `i` for every `m`.
struct Halves {
    n: usize,
    even: Vec<f32>,
    odd: Vec<f32>,
}

impl Halves {
    fn new(w: usize, n: usize) -> Self {
        let len = w / 2 + 2 * n + 1;
        Halves {
            n,
            even: vec![0.0; len],
            odd: vec![0.0; len],
        }
    }

    /// Decimates one row into `out` (`row.len() / 2` values).
    fn decimate(&mut self, row: &[f32], k: &[f32], out: &mut [f32]) {
        let (w, n) = (row.len(), self.n);
        // even[t] and odd[t] read columns 2(t - n) and 2(t - n) + 1: reflected only near the
        // borders.
        for t in 0..self.even.len() {
            let base = 2 * (t as isize - n as isize);
            if base >= 0 && (base as usize) + 1 < w {
                self.even[t] = row[base as usize];
                self.odd[t] = row[base as usize + 1];
            } else {
                self.even[t] = row[reflect(base, w)];
                self.odd[t] = row[reflect(base + 1, w)];
            }
        }
        decimate_cols_row(&self.even, &self.odd, k, out);
    }
}

dispatch! {
    fn decimate_cols_row / decimate_cols_row_body(even: &[f32], odd: &[f32], k: &[f32], out: &mut [f32])
}

#[inline(always)]
fn decimate_cols_row_body(even: &[f32], odd: &[f32], k: &[f32], out: &mut [f32]) {
    let (w2, n) = (out.len(), k.len());
    out.fill(0.0);
    for m in (0..n).rev() {
        let km = k[m];
        let q = m / 2;
        let (a, b) = if m % 2 == 0 {
            (&even[n - q..n - q + w2], &odd[n + q..n + q + w2])
        } else {
            (
                &odd[n - q - 1..n - q - 1 + w2],
                &even[n + q + 1..n + q + 1 + w2],
            )
        };
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o += (a + b) * km;
        }
    }
}

/// `dst = factor * (9-point isotropic Laplacian of src)`, with `reflect` borders. The stencil
/// `[1 4 1; 4 -20 4; 1 4 1] / 6` equals `lap + lap^2 / 12 + O(h^4)`: to second order, the true
/// Laplacian after a Gaussian blur of variance 1/6, in every direction.
pub(crate) fn laplacian9(src: &[f32], w: usize, h: usize, factor: f32, dst: &mut [f32]) {
    let f = factor / 6.0;
    par_rows(&mut dst[..w * h], w, |rows, chunk| {
        let mut pads = [
            vec![0.0f32; w + 2],
            vec![0.0f32; w + 2],
            vec![0.0f32; w + 2],
        ];
        for (y, out) in rows.zip(chunk.chunks_exact_mut(w)) {
            for (pad, yy) in pads
                .iter_mut()
                .zip([y.saturating_sub(1), y, (y + 1).min(h - 1)])
            {
                pad_reflect(&src[yy * w..(yy + 1) * w], 1, pad);
            }
            let [u, c, d] = &pads;
            laplacian9_row(u, c, d, f, out);
        }
    });
}

dispatch! {
    fn laplacian9_row / laplacian9_row_body(u: &[f32], c: &[f32], d: &[f32], f: f32, out: &mut [f32])
}

#[inline(always)]
fn laplacian9_row_body(u: &[f32], c: &[f32], d: &[f32], f: f32, out: &mut [f32]) {
    let w = out.len();
    let (ul, um, ur) = (&u[..w], &u[1..w + 1], &u[2..w + 2]);
    let (cl, cm, cr) = (&c[..w], &c[1..w + 1], &c[2..w + 2]);
    let (dl, dm, dr) = (&d[..w], &d[1..w + 1], &d[2..w + 2]);
    for x in 0..w {
        let edges = cl[x] + cr[x] + um[x] + dm[x];
        let corners = (ul[x] + ur[x]) + (dl[x] + dr[x]);
        out[x] = f * ((4.0 * edges + corners) - 20.0 * cm[x]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_sym(src: &[f32], n: usize, k: &[f32], i: usize) -> f32 {
        let mut s = src[i] * k[0];
        for j in (1..k.len()).rev() {
            s += (src[reflect(i as isize - j as isize, n)] + src[reflect((i + j) as isize, n)])
                * k[j];
        }
        s
    }

    #[test]
    fn passes_match_naive_filters() {
        let (w, h) = (13, 7);
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32 / 10.0).collect();
        let k = gaussian_half(1.7, 3.0);
        let mut out = vec![0.0; w * h];
        horizontal(&src, w, h, &k, &mut out);
        for y in 0..h {
            for x in 0..w {
                let want = naive_sym(&src[y * w..(y + 1) * w], w, &k, x);
                assert!((out[y * w + x] - want).abs() < 1e-6);
            }
        }
        vertical(&src, w, h, &k, &mut out);
        for x in 0..w {
            let col: Vec<f32> = (0..h).map(|y| src[y * w + x]).collect();
            for y in 0..h {
                assert!((out[y * w + x] - naive_sym(&col, h, &k, y)).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn decimation_averages_at_half_sample_positions() {
        let (w, h) = (12, 10);
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 53) % 17) as f32 / 16.0).collect();
        let k = decimation_half(1.3, 3.0);
        let total: f32 = 2.0 * k.iter().sum::<f32>();
        assert!((total - 1.0).abs() < 1e-6);
        let naive = |line: &[f32], n: usize, i: usize| -> f32 {
            (0..k.len())
                .map(|m| {
                    let a = line[reflect(2 * i as isize - m as isize, n)];
                    let b = line[reflect((2 * i + 1 + m) as isize, n)];
                    (a + b) * k[m]
                })
                .sum()
        };
        let mut out = vec![0.0; w * h];
        decimate_cols(&src, w, h, &k, &mut out);
        for y in 0..h {
            for i in 0..w / 2 {
                let want = naive(&src[y * w..(y + 1) * w], w, i);
                assert!(
                    (out[y * (w / 2) + i] - want).abs() < 1e-5,
                    "col {i} row {y}"
                );
            }
        }
        decimate_rows(&src, w, h, &k, &mut out);
        for x in 0..w {
            let col: Vec<f32> = (0..h).map(|y| src[y * w + x]).collect();
            for j in 0..h / 2 {
                assert!((out[j * w + x] - naive(&col, h, j)).abs() < 1e-5);
            }
        }
        // Both at once, row by row, gives the very values of the two passes.
        let mut both = vec![0.0; (w / 2) * (h / 2)];
        decimate(&src, w, h, &k, &mut both);
        let mut cols = vec![0.0; (w / 2) * (h / 2)];
        decimate_cols(&out, w, h / 2, &k, &mut cols);
        assert_eq!(both, cols);
    }

    #[test]
    fn laplacian_of_a_quadratic_is_constant() {
        let (w, h) = (9, 8);
        let src: Vec<f32> = (0..w * h)
            .map(|i| ((i % w) as f32 - 4.0).powi(2) + 0.5 * ((i / w) as f32 - 3.5).powi(2))
            .collect();
        let mut out = vec![0.0; w * h];
        laplacian9(&src, w, h, -0.5, &mut out);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                assert!((out[y * w + x] + 1.5).abs() < 1e-4, "{}", out[y * w + x]);
            }
        }
        // Reflect borders: a constant image has a zero Laplacian everywhere.
        laplacian9(&[3.0; 12], 4, 3, 1.0, &mut out);
        assert!(out[..12].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn log_pair_matches_four_separate_passes() {
        let (w, h) = (140, 130);
        let src: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 97) as f32 / 96.0)
            .collect();
        let k0 = gaussian_half(1.3, 4.0);
        let k2: Vec<f32> = k0
            .iter()
            .enumerate()
            .map(|(j, &v)| v * ((j * j) as f32 / 1.69 - 1.0) / 1.69)
            .collect();
        let (mut a, mut b, mut c, mut d) = (
            vec![0.0; w * h],
            vec![0.0; w * h],
            vec![0.0; w * h],
            vec![0.0; w * h],
        );
        vertical(&src, w, h, &k2, &mut a);
        horizontal(&a, w, h, &k0, &mut b);
        vertical(&src, w, h, &k0, &mut a);
        horizontal(&a, w, h, &k2, &mut c);
        log_pair(&src, (w, h), (&k0, &k2), -2.0, &mut d);
        for i in 0..w * h {
            assert!(
                (d[i] + 2.0 * (b[i] + c[i])).abs() < 1e-5,
                "{i}: {} vs {}",
                d[i],
                -2.0 * (b[i] + c[i])
            );
        }
    }
}
