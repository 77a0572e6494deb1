//! The exact scale-normalized LoG response: scipy-compatible kernels, `reflect` indexing, and
//! the `f64` arithmetic shared by the reference cube and the fast detector's exact checks.
//!
//! Both callers evaluate every response value with the same expressions in the same order
//! (vertical pass, then horizontal pass, symmetric kernels summed from the outermost tap inwards
//! as scipy's `correlate1d` does), so a value computed on a small rectangle is bit-identical to
//! the value at the same pixel of the reference cube.

use super::gray::GrayF32;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// Index of sample `i` of a line of `n` samples extended with scipy's `reflect` mode
/// (`dcba|abcd|dcba`), for any `i`, however far outside.
#[inline]
pub(crate) fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let p = 2 * n;
    let m = i.rem_euclid(p);
    (if m < n { m } else { p - 1 - m }) as usize
}

/// Copies `row` into `pad` (at least `row.len() + 2 r` values) with `r` samples of its
/// `reflect` extension each side.
pub(crate) fn pad_reflect(row: &[f32], r: usize, pad: &mut [f32]) {
    let w = row.len();
    pad[r..r + w].copy_from_slice(row);
    // Within one reflection (`r <= w`) the samples mirror the row's ends: sample -1 - i is
    // sample i and sample w + i is sample w - 1 - i. Farther out, `reflect` folds again.
    let near = r.min(w);
    for i in 0..near {
        pad[r - 1 - i] = row[i];
        pad[r + w + i] = row[w - 1 - i];
    }
    for i in near..r {
        pad[r - 1 - i] = row[reflect(-1 - i as isize, w)];
        pad[r + w + i] = row[reflect((w + i) as isize, w)];
    }
}

/// The 1-D kernels of one sigma, as scipy's `_gaussian_kernel1d` builds them, stored as
/// halves: `k[j]` is the weight at offsets `+j` and `-j`.
#[derive(Clone, Debug)]
pub(crate) struct ScaleKernels {
    /// Sigma (pixels).
    pub sigma: f64,
    /// Half-width: `int(4 * sigma + 0.5)`.
    pub radius: usize,
    /// Gaussian weights.
    pub k0: Vec<f64>,
    /// Second-derivative weights.
    pub k2: Vec<f64>,
}

impl ScaleKernels {
    pub(crate) fn new(sigma: f64) -> Self {
        let radius = (4.0 * sigma + 0.5) as usize;
        let s2 = sigma * sigma;
        let c = -0.5 / s2;
        let r = radius as isize;
        let phi: Vec<f64> = (-r..=r)
            .map(|x| crate::math::exp(c * (x * x) as f64))
            .collect();
        let sum: f64 = phi.iter().sum();
        // scipy: q(x) = q0 + q2 x^2 with q0 = 1/-s2 and q2 = (1/-s2)^2.
        let q0 = 1.0 / -s2;
        let q2 = q0 * q0;
        let mut k0 = Vec::with_capacity(radius + 1);
        let mut k2 = Vec::with_capacity(radius + 1);
        for j in 0..=radius {
            let p = phi[radius + j] / sum;
            let x = j as f64;
            k0.push(p);
            k2.push((q0 + x * x * q2) * p);
        }
        ScaleKernels {
            sigma,
            radius,
            k0,
            k2,
        }
    }
}

crate::simd::dispatch! {
    /// Vertical pass at row `y`: for each column `c` in `cols`, the Gaussian (`t0`) and
    /// second-derivative (`t2`) filtered values of `img` at `(c, y)`.
    pub(crate) fn vertical_pair / vertical_pair_body(
        img: &GrayF32,
        k: &ScaleKernels,
        y: usize,
        cols: std::ops::Range<usize>,
        t0: &mut [f64],
        t2: &mut [f64],
    )
}

#[inline(always)]
fn vertical_pair_body(
    img: &GrayF32,
    k: &ScaleKernels,
    y: usize,
    cols: std::ops::Range<usize>,
    t0: &mut [f64],
    t2: &mut [f64],
) {
    let w = img.width() as usize;
    let h = img.height() as usize;
    let data = img.data();
    let n = cols.len();
    let (t0, t2) = (&mut t0[..n], &mut t2[..n]);
    let centre = &data[y * w + cols.start..y * w + cols.end];
    for ((a0, a2), &v) in t0.iter_mut().zip(t2.iter_mut()).zip(centre) {
        let v = v as f64;
        *a0 = v * k.k0[0];
        *a2 = v * k.k2[0];
    }
    for j in (1..=k.radius).rev() {
        let ya = reflect(y as isize - j as isize, h);
        let yb = reflect(y as isize + j as isize, h);
        let ra = &data[ya * w + cols.start..ya * w + cols.end];
        let rb = &data[yb * w + cols.start..yb * w + cols.end];
        let (w0, w2) = (k.k0[j], k.k2[j]);
        for (((a0, a2), &va), &vb) in t0.iter_mut().zip(t2.iter_mut()).zip(ra).zip(rb) {
            let s = va as f64 + vb as f64;
            *a0 += s * w0;
            *a2 += s * w2;
        }
    }
}

/// Horizontal pass combining the two vertical results into the response: `p0` and `p2` hold the
/// vertical results of one row, extended so that `p[i + radius]` is the value at reflected
/// column offset `i` from the first output; writes `out[i]` for `i < out.len()`.
pub(crate) fn horizontal_response(k: &ScaleKernels, p0: &[f64], p2: &[f64], out: &mut [f64]) {
    let r = k.radius;
    let n = out.len();
    let s2 = k.sigma * k.sigma;
    // Lyy = K0 along x of (K2 along y); Lxx = K2 along x of (K0 along y).
    let mut lyy = vec![0.0f64; n];
    let mut lxx = vec![0.0f64; n];
    for (((yy, xx), &v2), &v0) in lyy
        .iter_mut()
        .zip(lxx.iter_mut())
        .zip(&p2[r..r + n])
        .zip(&p0[r..r + n])
    {
        *yy = v2 * k.k0[0];
        *xx = v0 * k.k2[0];
    }
    for j in (1..=r).rev() {
        let (w0, w2) = (k.k0[j], k.k2[j]);
        let (a2, b2) = (&p2[r - j..r - j + n], &p2[r + j..r + j + n]);
        let (a0, b0) = (&p0[r - j..r - j + n], &p0[r + j..r + j + n]);
        for (yy, (&a, &b)) in lyy.iter_mut().zip(a2.iter().zip(b2)) {
            *yy += (a + b) * w0;
        }
        for (xx, (&a, &b)) in lxx.iter_mut().zip(a0.iter().zip(b0)) {
            *xx += (a + b) * w2;
        }
    }
    for ((o, &yy), &xx) in out.iter_mut().zip(&lyy).zip(&lxx) {
        *o = -(yy + xx) * s2;
    }
}

/// Least number of columns by which a memoized row grows.
const ROW_GROWTH: usize = 8;

/// A multiplicative hasher for small integer keys (std's SipHash costs more than the lookups).
#[derive(Clone, Copy, Default)]
struct FxHasher(u64);

impl Hasher for FxHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// The vertical results of one row at one sigma, for image columns `lo..lo + t0.len()`, and
/// the responses computed so far on that row, for columns `vlo..vlo + values.len()` (NaN where
/// not yet computed).
#[derive(Debug, Default)]
struct RowSums {
    lo: usize,
    t0: Vec<f64>,
    t2: Vec<f64>,
    vlo: usize,
    values: Vec<f64>,
}

/// Exact responses at single pixels, bit-identical to the reference cube, with the vertical
/// results memoized per (sigma, row) so that neighbouring pixels, climb steps and candidates
/// of one neighbourhood share them.
pub(crate) struct ExactCache<'a> {
    img: &'a GrayF32,
    kernels: &'a [ScaleKernels],
    rows: HashMap<(usize, usize), RowSums, BuildHasherDefault<FxHasher>>,
    scratch: (Vec<f64>, Vec<f64>),
}

impl<'a> ExactCache<'a> {
    pub(crate) fn new(img: &'a GrayF32, kernels: &'a [ScaleKernels]) -> Self {
        ExactCache {
            img,
            kernels,
            rows: HashMap::default(),
            scratch: Default::default(),
        }
    }

    /// Forgets the rows of sigmas above `j` (a detector going down the sigmas needs them no
    /// more), which bounds the memory of a cache kept across sigmas.
    pub(crate) fn forget_above(&mut self, j: usize) {
        self.rows.retain(|&(s, _), _| s <= j);
    }

    /// Drops the vertical sums of every row (two thirds of the cache), keeping the responses
    /// computed so far; a row that needs new responses later gets its sums again.
    pub(crate) fn forget_sums(&mut self) {
        for row in self.rows.values_mut() {
            row.t0 = Vec::new();
            row.t2 = Vec::new();
        }
    }

    /// Width and height of the image.
    pub(crate) fn size(&self) -> (usize, usize) {
        (self.img.width() as usize, self.img.height() as usize)
    }

    /// Makes row `y` of sigma `j` cover image columns `a..b`. A row that has to grow grows by
    /// at least [`ROW_GROWTH`] columns, so that a climb moving sideways does not pay the per-call
    /// cost of the vertical pass for every column.
    fn ensure_row(&mut self, j: usize, y: usize, a: usize, b: usize) -> &mut RowSums {
        let (img, k) = (self.img, &self.kernels[j]);
        let w = img.width() as usize;
        let row = self.rows.entry((j, y)).or_default();
        let a = if !row.t0.is_empty() && a < row.lo {
            a.min(row.lo.saturating_sub(ROW_GROWTH))
        } else {
            a
        };
        let hi = row.lo + row.t0.len();
        let b = if !row.t0.is_empty() && b > hi {
            b.max(hi + ROW_GROWTH).min(w)
        } else {
            b
        };
        let (s0, s2) = &mut self.scratch;
        if row.t0.is_empty() {
            let (a, b) = (
                a.saturating_sub(ROW_GROWTH / 2),
                (b + ROW_GROWTH / 2).min(w),
            );
            row.lo = a;
            row.t0.resize(b - a, 0.0);
            row.t2.resize(b - a, 0.0);
            vertical_pair(img, k, y, a..b, &mut row.t0, &mut row.t2);
            return row;
        }
        if a < row.lo {
            let n = row.lo - a;
            s0.resize(n, 0.0);
            s2.resize(n, 0.0);
            vertical_pair(img, k, y, a..row.lo, s0, s2);
            row.t0.splice(0..0, s0.iter().copied());
            row.t2.splice(0..0, s2.iter().copied());
            row.lo = a;
        }
        let hi = row.lo + row.t0.len();
        if b > hi {
            s0.resize(b - hi, 0.0);
            s2.resize(b - hi, 0.0);
            vertical_pair(img, k, y, hi..b, s0, s2);
            row.t0.extend_from_slice(s0);
            row.t2.extend_from_slice(s2);
        }
        row
    }

    /// The exact response of sigma `j` at pixel `(x, y)`.
    pub(crate) fn value(&mut self, j: usize, x: usize, y: usize) -> f64 {
        if let Some(row) = self.rows.get(&(j, y))
            && let Some(&v) = x.checked_sub(row.vlo).and_then(|i| row.values.get(i))
            && !v.is_nan()
        {
            return v;
        }
        self.row_values(j, y, x, x + 1)[0]
    }

    /// The exact responses of sigma `j` on row `y`, columns `xa..xb` (inside the image).
    /// Missing values are computed [`SEGMENT`] at a time.
    pub(crate) fn row_values(&mut self, j: usize, y: usize, xa: usize, xb: usize) -> &[f64] {
        let known = self.rows.get(&(j, y)).is_some_and(|row| {
            xa >= row.vlo
                && xb <= row.vlo + row.values.len()
                && row.values[xa - row.vlo..xb - row.vlo]
                    .iter()
                    .all(|v| !v.is_nan())
        });
        if !known {
            self.compute_row_values(j, y, xa, xb);
        }
        let row = &self.rows[&(j, y)];
        &row.values[xa - row.vlo..xb - row.vlo]
    }

    /// Computes the missing responses of sigma `j` on row `y`, columns `xa..xb`.
    fn compute_row_values(&mut self, j: usize, y: usize, xa: usize, xb: usize) {
        let w = self.img.width() as usize;
        let kernels = self.kernels;
        let k = &kernels[j];
        let r = k.radius;
        // Columns read: reflected indices of xa - r ..= xb - 1 + r, plus room for whole segments.
        let (a, b) = if xa >= r && xb + r + SEGMENT <= w {
            (xa - r, xb + r + SEGMENT - 1)
        } else {
            let cols =
                (xa as isize - r as isize..(xb + r + SEGMENT) as isize).map(|c| reflect(c, w));
            cols.fold((usize::MAX, 0), |(lo, hi), c| (lo.min(c), hi.max(c + 1)))
        };
        let row = self.ensure_row(j, y, a, b);
        // Responses are kept for the columns asked for (and the rest of their segments).
        let (va, vb) = (xa, (xb + SEGMENT - 1).min(w));
        if row.values.is_empty() {
            row.vlo = va;
            row.values.resize(vb - va, f64::NAN);
        } else {
            if va < row.vlo {
                let n = row.vlo - va;
                row.values.splice(0..0, std::iter::repeat_n(f64::NAN, n));
                row.vlo = va;
            }
            if vb > row.vlo + row.values.len() {
                row.values.resize(vb - row.vlo, f64::NAN);
            }
        }
        let (lo, vlo) = (row.lo, row.vlo);
        let hi = lo + row.t0.len();
        let vhi = vlo + row.values.len();
        let mut x = xa;
        while x < xb {
            if !row.values[x - vlo].is_nan() {
                x += 1;
                continue;
            }
            if x >= lo + r && x + SEGMENT + r <= hi && x + SEGMENT <= vhi {
                let mut out = [0.0; SEGMENT];
                segment_values(&row.t0, &row.t2, x - lo, k, &mut out);
                row.values[x - vlo..x - vlo + SEGMENT].copy_from_slice(&out);
                x += SEGMENT;
                continue;
            }
            // Near the left or right edge: one value, with reflected column indices.
            let (t0, t2) = (&row.t0[..], &row.t2[..]);
            let c = x - lo;
            let mut lyy = t2[c] * k.k0[0];
            let mut lxx = t0[c] * k.k2[0];
            for d in (1..=r).rev() {
                let cl = reflect(x as isize - d as isize, w) - lo;
                let cr = reflect((x + d) as isize, w) - lo;
                lyy += (t2[cl] + t2[cr]) * k.k0[d];
                lxx += (t0[cl] + t0[cr]) * k.k2[d];
            }
            row.values[x - vlo] = -(lyy + lxx) * (k.sigma * k.sigma);
            x += 1;
        }
    }
}

/// Values computed together on a cache miss.
const SEGMENT: usize = 4;

crate::simd::dispatch! {
    /// The responses at row offsets `c0..c0 + SEGMENT` from interior vertical results: the
    /// reference's horizontal pass, lane by lane.
    fn segment_values / segment_values_body(t0: &[f64], t2: &[f64], c0: usize, k: &ScaleKernels, out: &mut [f64; SEGMENT])
}

#[inline(always)]
fn segment_values_body(
    t0: &[f64],
    t2: &[f64],
    c0: usize,
    k: &ScaleKernels,
    out: &mut [f64; SEGMENT],
) {
    let (k0, k2, r) = (&k.k0[..], &k.k2[..], k.radius);
    let mut yy = [0.0f64; SEGMENT];
    let mut xx = [0.0f64; SEGMENT];
    let (c2, c0v) = (&t2[c0..c0 + SEGMENT], &t0[c0..c0 + SEGMENT]);
    for q in 0..SEGMENT {
        yy[q] = c2[q] * k0[0];
        xx[q] = c0v[q] * k2[0];
    }
    for d in (1..=r).rev() {
        let (l2, r2) = (&t2[c0 - d..c0 - d + SEGMENT], &t2[c0 + d..c0 + d + SEGMENT]);
        let (l0, r0) = (&t0[c0 - d..c0 - d + SEGMENT], &t0[c0 + d..c0 + d + SEGMENT]);
        let (w0, w2) = (k0[d], k2[d]);
        for q in 0..SEGMENT {
            yy[q] += (l2[q] + r2[q]) * w0;
            xx[q] += (l0[q] + r0[q]) * w2;
        }
    }
    let s2 = k.sigma * k.sigma;
    for q in 0..SEGMENT {
        out[q] = -(yy[q] + xx[q]) * s2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_matches_scipy_reflect_mode() {
        // scipy: [1, 2, 3] extended by 7 on each side with mode 'reflect'.
        let n = 3;
        let left: Vec<usize> = (-7..0).map(|i| reflect(i, n)).collect();
        assert_eq!(left, vec![0, 0, 1, 2, 2, 1, 0]);
        let right: Vec<usize> = (3..10).map(|i| reflect(i, n)).collect();
        assert_eq!(right, vec![2, 1, 0, 0, 1, 2, 2]);
        assert!((-20..20).all(|i| reflect(i, 1) == 0));
    }

    #[test]
    fn padding_is_the_reflect_extension() {
        for w in [1usize, 2, 3, 7, 16] {
            let row: Vec<f32> = (0..w).map(|i| i as f32 * 1.5 + 1.0).collect();
            for r in [0usize, 1, 2, 5, 16, 40] {
                let mut pad = vec![f32::NAN; w + 2 * r];
                pad_reflect(&row, r, &mut pad);
                for (i, &v) in pad.iter().enumerate() {
                    assert_eq!(
                        v,
                        row[reflect(i as isize - r as isize, w)],
                        "w {w} r {r} at {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn kernels_match_scipy_values() {
        // scipy.ndimage._filters._gaussian_kernel1d(2.0, order, 8) at offsets 0 and 3.
        let k = ScaleKernels::new(2.0);
        assert_eq!(k.radius, 8);
        assert!((k.k0[0] - 0.1994746479_f64).abs() < 1e-9, "{}", k.k0[0]);
        assert!((k.k0[3] - 0.0647599366_f64).abs() < 1e-9, "{}", k.k0[3]);
        assert!((k.k2[0] - -0.0498686620_f64).abs() < 1e-9, "{}", k.k2[0]);
        assert!((k.k2[3] - 0.0202374802_f64).abs() < 1e-9, "{}", k.k2[3]);
        assert_eq!(ScaleKernels::new(1.0).radius, 4);
        assert_eq!(ScaleKernels::new(30.0).radius, 120);
        assert_eq!(ScaleKernels::new(0.1).radius, 0);
    }

    #[test]
    fn cached_values_are_bit_identical_to_the_reference_plane() {
        use super::super::reference::response_plane;
        let (w, h) = (23u32, 17u32);
        let data: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 101) as f32 / 100.0)
            .collect();
        let img = GrayF32::new(w, h, data).expect("sizes agree");
        let kernels = [
            ScaleKernels::new(1.0),
            ScaleKernels::new(2.5),
            ScaleKernels::new(9.0),
        ];
        let planes: Vec<Vec<f64>> = kernels.iter().map(|k| response_plane(&img, k)).collect();
        let mut cache = ExactCache::new(&img, &kernels);
        // Visit in an order that makes rows grow both ways.
        for j in 0..kernels.len() {
            for y in (0..h as usize).rev() {
                for x in [11, 3, 19, 0, 22, 7, 15, 1, 21] {
                    assert_eq!(
                        cache.value(j, x, y),
                        planes[j][y * w as usize + x],
                        "sigma {} at ({x}, {y})",
                        kernels[j].sigma
                    );
                }
            }
        }
    }
}
