//! The AVX-512 kernels of the exact detector's approximate `f32` cube (see the `bounded`
//! module): the separable passes with their sums held in registers and the vertical pass
//! walked in strips of columns that stay in the L1 cache.
//!
//! They sum the same `radius + 1` rounded products of rounded weights and rounded pair sums as
//! the portable passes, with fused multiply-adds, only in another order, so the `bounded`
//! module's error bound holds for them as it stands (it is tested against the exact values).

use std::arch::x86_64::*;

/// Columns of one strip of the vertical pass: two registers.
const STRIP: usize = 32;
/// Registers of outputs computed together by the horizontal pass (at most four).
const HBLOCKS: usize = 4;

/// Whether this CPU runs the kernels (AVX-512F and FMA).
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma")
}

/// The lanes of the register at columns `x..x + 16` that lie below `w`.
#[inline(always)]
fn lanes(x: usize, w: usize) -> __mmask16 {
    match w.saturating_sub(x) {
        0 => 0,
        n if n >= 16 => 0xffff,
        n => (1u16 << n) - 1,
    }
}

/// The vertical pass of a band of `rows` output rows of a `w`-column image: `t0[t * stride +
/// off + c]` and `t2[..]` get the Gaussian (`k0`) and second-derivative (`k2`) filtered values
/// at output row `t` and column `c`. The (reflected) source row `i - r` relative to the band's
/// first row, for `i` in `0..rows + 2 r` (`r + 1` weights per kernel), starts at
/// `(first + i) * sstride` in `src`.
///
/// # Panics
/// If a slice is too short for these sizes.
pub(super) fn vertical_band(
    (src, first, sstride): (&[f32], usize, usize),
    w: usize,
    (k0, k2): (&[f32], &[f32]),
    rows: usize,
    (t0, t2): (&mut [f32], &mut [f32]),
    (stride, off): (usize, usize),
) {
    let r = k0.len() - 1;
    assert!(available());
    assert!(k2.len() == r + 1 && rows > 0 && sstride >= w);
    assert!((first + rows + 2 * r - 1) * sstride + w <= src.len());
    let need = (rows - 1) * stride + off + w;
    assert!(t0.len() >= need && t2.len() >= need);
    // SAFETY: the CPU has AVX-512F and FMA, and every offset read or written is inside its
    // slice (checked above; the lanes at columns `w` and beyond are masked off).
    unsafe {
        vertical_band_avx512(
            src.as_ptr().wrapping_add(first * sstride),
            (w, sstride),
            (k0, k2),
            rows,
            (t0, t2),
            (stride, off),
        )
    }
}

#[target_feature(enable = "avx512f,fma")]
unsafe fn vertical_band_avx512(
    src: *const f32,
    (w, sstride): (usize, usize),
    k: (&[f32], &[f32]),
    rows: usize,
    (t0, t2): (&mut [f32], &mut [f32]),
    out: (usize, usize),
) {
    for x in (0..w).step_by(STRIP) {
        let m = [lanes(x, w), lanes(x + 16, w)];
        let c = src.wrapping_add(x);
        let mut t = 0;
        while t + 4 <= rows {
            unsafe { vertical_strip::<4>(c, sstride, k, t, m, (t0, t2), out, x) };
            t += 4;
        }
        while t + 2 <= rows {
            unsafe { vertical_strip::<2>(c, sstride, k, t, m, (t0, t2), out, x) };
            t += 2;
        }
        if t < rows {
            unsafe { vertical_strip::<1>(c, sstride, k, t, m, (t0, t2), out, x) };
        }
    }
}

/// Output rows `t..t + G` of the strip at column `x` (`c` points at column `x` of source row
/// `-r`, rows `sstride` apart).
#[target_feature(enable = "avx512f,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn vertical_strip<const G: usize>(
    c: *const f32,
    sstride: usize,
    (k0, k2): (&[f32], &[f32]),
    t: usize,
    m: [__mmask16; 2],
    (t0, t2): (&mut [f32], &mut [f32]),
    (stride, off): (usize, usize),
    x: usize,
) {
    let r = k0.len() - 1;
    let mut a0 = [[_mm512_setzero_ps(); 2]; G];
    let mut a2 = [[_mm512_setzero_ps(); 2]; G];
    let (c0, c2) = (_mm512_set1_ps(k0[0]), _mm512_set1_ps(k2[0]));
    // The centre row of output row t; output row t + g is g rows further.
    let centre = c.wrapping_add((t + r) * sstride);
    for g in 0..G {
        let p = centre.wrapping_add(g * sstride);
        for h in 0..2 {
            let v = unsafe { _mm512_maskz_loadu_ps(m[h], p.wrapping_add(16 * h)) };
            a0[g][h] = _mm512_mul_ps(v, c0);
            a2[g][h] = _mm512_mul_ps(v, c2);
        }
    }
    let (mut up, mut down) = (centre, centre);
    for j in 1..=r {
        up = up.wrapping_sub(sstride);
        down = down.wrapping_add(sstride);
        let (w0, w2) = unsafe {
            (
                _mm512_set1_ps(*k0.get_unchecked(j)),
                _mm512_set1_ps(*k2.get_unchecked(j)),
            )
        };
        for g in 0..G {
            let (pa, pb) = (up.wrapping_add(g * sstride), down.wrapping_add(g * sstride));
            for h in 0..2 {
                let s = unsafe {
                    _mm512_add_ps(
                        _mm512_maskz_loadu_ps(m[h], pa.wrapping_add(16 * h)),
                        _mm512_maskz_loadu_ps(m[h], pb.wrapping_add(16 * h)),
                    )
                };
                a0[g][h] = _mm512_fmadd_ps(s, w0, a0[g][h]);
                a2[g][h] = _mm512_fmadd_ps(s, w2, a2[g][h]);
            }
        }
    }
    for g in 0..G {
        let o = (t + g) * stride + off + x;
        for h in 0..2 {
            unsafe {
                _mm512_mask_storeu_ps(t0.as_mut_ptr().wrapping_add(o + 16 * h), m[h], a0[g][h]);
                _mm512_mask_storeu_ps(t2.as_mut_ptr().wrapping_add(o + 16 * h), m[h], a2[g][h]);
            }
        }
    }
}

/// A zeroed buffer of `f32` whose first value is 64-byte aligned.
pub(super) struct Aligned {
    buf: Vec<f32>,
    off: usize,
    len: usize,
}

impl Aligned {
    pub(super) fn new(len: usize) -> Self {
        let buf = vec![0.0f32; len + 16];
        let off = buf.as_ptr().align_offset(64);
        assert!(off < 16, "a float buffer cannot be aligned to 64 bytes");
        Aligned { buf, off, len }
    }

    pub(super) fn as_slice(&self) -> &[f32] {
        &self.buf[self.off..self.off + self.len]
    }

    pub(super) fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.buf[self.off..self.off + self.len]
    }
}

/// The front margin of a padded row for kernels of radius up to `rmax`: a multiple of 16 above
/// `rmax`, so that every register the horizontal pass loads is aligned and inside the row.
pub(super) fn margin(rmax: usize) -> usize {
    16 * (rmax / 16 + 1)
}

/// The length of a padded row of `w` values with margin `f`.
pub(super) fn padded_len(w: usize, f: usize) -> usize {
    f + w.div_ceil(64) * 64 + f + 64
}

/// Fills the `r` samples each side of the row `row[f..f + w]` with its `reflect` extension.
pub(super) fn reflect_margins(row: &mut [f32], f: usize, w: usize, r: usize) {
    // Within one reflection (`r < w`), sample -i is sample i - 1 and sample w - 1 + i is
    // sample w - i.
    let near = r.min(w);
    for i in 1..=near {
        row[f - i] = row[f + i - 1];
        row[f + w - 1 + i] = row[f + w - i];
    }
    for i in near + 1..=r {
        row[f - i] = row[f + super::exact::reflect(-(i as isize), w)];
        row[f + w - 1 + i] = row[f + super::exact::reflect((w - 1 + i) as isize, w)];
    }
}

/// The horizontal pass and the response of one row: `out[x] = factor * (Lyy + Lxx)` with
/// `Lyy` the `k0` filter of `t2` and `Lxx` the `k2` filter of `t0`, where `t0` and `t2` are
/// 64-byte aligned rows of [`padded_len`] values holding the row's vertical results at
/// `f..f + out.len()` (`f` from [`margin`]) and their reflected samples around them. The
/// shifted samples of each tap come from aligned registers by `valignd`, not from unaligned
/// loads (which would each straddle two cache lines).
///
/// # Panics
/// If a row is too short or not aligned, or `f` is not a margin for these kernels.
pub(super) fn horizontal_row(
    t0: &[f32],
    t2: &[f32],
    f: usize,
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    out: &mut [f32],
) {
    let (w, r) = (out.len(), k0.len() - 1);
    assert!(available());
    assert!(k2.len() == r + 1 && f.is_multiple_of(16) && f > r);
    assert!(t0.len() >= padded_len(w, f) && t2.len() >= padded_len(w, f));
    assert!(t0.as_ptr().align_offset(64) == 0 && t2.as_ptr().align_offset(64) == 0);
    // SAFETY: the CPU has AVX-512F and FMA; for every block `x < w` (a multiple of
    // `16 HBLOCKS`), the registers read start at `f + x - 16 (r / 16 + 1) >= 0` (as
    // `f >= 16 (r / 16 + 1)`) and end at `f + x + 16 (HBLOCKS + 1 + r / 16) <= padded_len`
    // (as `HBLOCKS <= 4` and `16 (r / 16) <= f - 16`), they are aligned, and only the lanes
    // of `out` below `w` are written.
    unsafe { horizontal_row_avx512::<HBLOCKS>(t0, t2, f, (k0, k2), factor, out) }
}

/// `valignd` of `hi:lo` by `S` lanes, on `f32` registers.
#[target_feature(enable = "avx512f")]
#[inline]
fn shift<const S: i32>(hi: __m512, lo: __m512) -> __m512 {
    _mm512_castsi512_ps(_mm512_alignr_epi32::<S>(
        _mm512_castps_si512(hi),
        _mm512_castps_si512(lo),
    ))
}

#[target_feature(enable = "avx512f,fma")]
unsafe fn horizontal_row_avx512<const NB: usize>(
    t0: &[f32],
    t2: &[f32],
    f: usize,
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    out: &mut [f32],
) {
    let (w, r) = (out.len(), k0.len() - 1);
    let fac = _mm512_set1_ps(factor);
    let (c0, c2) = (_mm512_set1_ps(k0[0]), _mm512_set1_ps(k2[0]));
    for x in (0..w).step_by(16 * NB) {
        let m: [__mmask16; NB] = std::array::from_fn(|q| lanes(x + 16 * q, w));
        let (b0, b2) = (
            t0.as_ptr().wrapping_add(f + x),
            t2.as_ptr().wrapping_add(f + x),
        );
        // The aligned register `k` (16 values) from the block's first output.
        let at = |b: *const f32, k: isize| b.wrapping_offset(16 * k);
        let mut yy = [_mm512_setzero_ps(); NB];
        let mut xx = [_mm512_setzero_ps(); NB];
        for q in 0..NB {
            unsafe {
                yy[q] = _mm512_mul_ps(_mm512_load_ps(at(b2, q as isize)), c0);
                xx[q] = _mm512_mul_ps(_mm512_load_ps(at(b0, q as isize)), c2);
            }
        }
        let mut a = 0usize;
        while 16 * a <= r {
            // Taps j = 16 a + s: the left samples of block q lie in registers q - a - 1 and
            // q - a, the right ones in q + a and q + a + 1.
            let ai = a as isize;
            // NB + 1 registers of each kind are used (at most five).
            let z = _mm512_setzero_ps();
            let (mut l0, mut l2, mut h0, mut h2) = ([z; 5], [z; 5], [z; 5], [z; 5]);
            for i in 0..=NB {
                unsafe {
                    l0[i] = _mm512_load_ps(at(b0, i as isize - ai - 1));
                    l2[i] = _mm512_load_ps(at(b2, i as isize - ai - 1));
                    h0[i] = _mm512_load_ps(at(b0, i as isize + ai));
                    h2[i] = _mm512_load_ps(at(b2, i as isize + ai));
                }
            }
            macro_rules! tap {
                ($s:literal) => {
                    let j = 16 * a + $s;
                    if j >= 1 && j <= r {
                        let (w0, w2) = unsafe {
                            (
                                _mm512_set1_ps(*k0.get_unchecked(j)),
                                _mm512_set1_ps(*k2.get_unchecked(j)),
                            )
                        };
                        for q in 0..NB {
                            // Left: values q - j.. of the block; right: q + j...
                            let (la0, la2, ra0, ra2) = if $s == 0 {
                                (l0[q + 1], l2[q + 1], h0[q], h2[q])
                            } else {
                                (
                                    shift::<{ (16 - $s) % 16 }>(l0[q + 1], l0[q]),
                                    shift::<{ (16 - $s) % 16 }>(l2[q + 1], l2[q]),
                                    shift::<$s>(h0[q + 1], h0[q]),
                                    shift::<$s>(h2[q + 1], h2[q]),
                                )
                            };
                            yy[q] = _mm512_fmadd_ps(_mm512_add_ps(la2, ra2), w0, yy[q]);
                            xx[q] = _mm512_fmadd_ps(_mm512_add_ps(la0, ra0), w2, xx[q]);
                        }
                    }
                };
            }
            tap!(0);
            tap!(1);
            tap!(2);
            tap!(3);
            tap!(4);
            tap!(5);
            tap!(6);
            tap!(7);
            tap!(8);
            tap!(9);
            tap!(10);
            tap!(11);
            tap!(12);
            tap!(13);
            tap!(14);
            tap!(15);
            a += 1;
        }
        for q in 0..NB {
            let v = _mm512_mul_ps(fac, _mm512_add_ps(yy[q], xx[q]));
            unsafe { _mm512_mask_storeu_ps(out.as_mut_ptr().wrapping_add(x + 16 * q), m[q], v) };
        }
    }
}
