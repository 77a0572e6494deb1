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
/// Outputs of one block of the horizontal pass: four registers.
const BLOCK: usize = 64;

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

/// The vertical pass of a band of `rows` output rows of a `w`-column image `src`:
/// `t0[t * w + c]` and `t2[t * w + c]` get the Gaussian (`k0`) and second-derivative (`k2`)
/// filtered values at output row `t`. `rowoff[i]` is the offset in `src` of the (reflected)
/// source row `i - r` relative to the band's first row, for `i` in `0..rows + 2 r` (`r + 1`
/// weights per kernel).
///
/// # Panics
/// If a slice is too short for these sizes.
pub(super) fn vertical_band(
    src: &[f32],
    w: usize,
    rowoff: &[usize],
    (k0, k2): (&[f32], &[f32]),
    rows: usize,
    (t0, t2): (&mut [f32], &mut [f32]),
) {
    let r = k0.len() - 1;
    assert!(available());
    assert!(k2.len() == r + 1 && rowoff.len() >= rows + 2 * r);
    assert!(rowoff[..rows + 2 * r].iter().all(|&o| o + w <= src.len()));
    assert!(t0.len() >= rows * w && t2.len() >= rows * w);
    // SAFETY: the CPU has AVX-512F and FMA, and every offset read or written is inside its
    // slice (checked above; the lanes at columns `w` and beyond are masked off).
    unsafe { vertical_band_avx512(src, w, rowoff, (k0, k2), rows, (t0, t2)) }
}

#[target_feature(enable = "avx512f,fma")]
unsafe fn vertical_band_avx512(
    src: &[f32],
    w: usize,
    rowoff: &[usize],
    k: (&[f32], &[f32]),
    rows: usize,
    (t0, t2): (&mut [f32], &mut [f32]),
) {
    for x in (0..w).step_by(STRIP) {
        let m = [lanes(x, w), lanes(x + 16, w)];
        let c = src.as_ptr().wrapping_add(x);
        let mut t = 0;
        while t + 2 <= rows {
            unsafe { vertical_strip::<2>(c, rowoff, k, t, m, (t0, t2), w, x) };
            t += 2;
        }
        if t < rows {
            unsafe { vertical_strip::<1>(c, rowoff, k, t, m, (t0, t2), w, x) };
        }
    }
}

/// Output rows `t..t + G` of the strip at column `x` (`c` points at column `x` of `src`).
#[target_feature(enable = "avx512f,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn vertical_strip<const G: usize>(
    c: *const f32,
    rowoff: &[usize],
    (k0, k2): (&[f32], &[f32]),
    t: usize,
    m: [__mmask16; 2],
    (t0, t2): (&mut [f32], &mut [f32]),
    w: usize,
    x: usize,
) {
    let r = k0.len() - 1;
    let mut a0 = [[_mm512_setzero_ps(); 2]; G];
    let mut a2 = [[_mm512_setzero_ps(); 2]; G];
    let (c0, c2) = (_mm512_set1_ps(k0[0]), _mm512_set1_ps(k2[0]));
    for g in 0..G {
        let p = c.wrapping_add(unsafe { *rowoff.get_unchecked(t + g + r) });
        for h in 0..2 {
            let v = unsafe { _mm512_maskz_loadu_ps(m[h], p.wrapping_add(16 * h)) };
            a0[g][h] = _mm512_mul_ps(v, c0);
            a2[g][h] = _mm512_mul_ps(v, c2);
        }
    }
    for j in 1..=r {
        let (w0, w2) = unsafe {
            (
                _mm512_set1_ps(*k0.get_unchecked(j)),
                _mm512_set1_ps(*k2.get_unchecked(j)),
            )
        };
        for g in 0..G {
            let (pa, pb) = unsafe {
                (
                    c.wrapping_add(*rowoff.get_unchecked(t + g + r - j)),
                    c.wrapping_add(*rowoff.get_unchecked(t + g + r + j)),
                )
            };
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
        let o = (t + g) * w + x;
        for h in 0..2 {
            unsafe {
                _mm512_mask_storeu_ps(t0.as_mut_ptr().wrapping_add(o + 16 * h), m[h], a0[g][h]);
                _mm512_mask_storeu_ps(t2.as_mut_ptr().wrapping_add(o + 16 * h), m[h], a2[g][h]);
            }
        }
    }
}

/// The horizontal pass and the response of one row: `out[x] = factor * (Lyy + Lxx)` with
/// `Lyy` the `k0` filter of `p2` and `Lxx` the `k2` filter of `p0`, where `p0` and `p2` hold
/// the row's vertical results with `r` reflected samples each side (`out.len() + 2 r` values).
///
/// # Panics
/// If `p0` or `p2` is too short.
pub(super) fn horizontal_row(
    p0: &[f32],
    p2: &[f32],
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    out: &mut [f32],
) {
    let r = k0.len() - 1;
    assert!(available());
    assert!(k2.len() == r + 1 && p0.len() >= out.len() + 2 * r && p2.len() >= out.len() + 2 * r);
    // SAFETY: the CPU has AVX-512F and FMA; every lane read is below `out.len() + 2 r` and
    // every lane written below `out.len()` (the others are masked off).
    unsafe { horizontal_row_avx512(p0, p2, (k0, k2), factor, out) }
}

#[target_feature(enable = "avx512f,fma")]
unsafe fn horizontal_row_avx512(
    p0: &[f32],
    p2: &[f32],
    (k0, k2): (&[f32], &[f32]),
    factor: f32,
    out: &mut [f32],
) {
    let (w, r) = (out.len(), k0.len() - 1);
    let f = _mm512_set1_ps(factor);
    let (c0, c2) = (_mm512_set1_ps(k0[0]), _mm512_set1_ps(k2[0]));
    for x in (0..w).step_by(BLOCK) {
        let m: [__mmask16; 4] = std::array::from_fn(|q| lanes(x + 16 * q, w));
        // The padded samples of output x + i are at r + x + i.
        let (q0, q2) = (
            p0.as_ptr().wrapping_add(r + x),
            p2.as_ptr().wrapping_add(r + x),
        );
        let mut yy = [_mm512_setzero_ps(); 4];
        let mut xx = [_mm512_setzero_ps(); 4];
        for q in 0..4 {
            unsafe {
                yy[q] = _mm512_mul_ps(_mm512_maskz_loadu_ps(m[q], q2.wrapping_add(16 * q)), c0);
                xx[q] = _mm512_mul_ps(_mm512_maskz_loadu_ps(m[q], q0.wrapping_add(16 * q)), c2);
            }
        }
        for j in 1..=r {
            let (w0, w2) = unsafe {
                (
                    _mm512_set1_ps(*k0.get_unchecked(j)),
                    _mm512_set1_ps(*k2.get_unchecked(j)),
                )
            };
            for q in 0..4 {
                let o = 16 * q;
                unsafe {
                    let s2 = _mm512_add_ps(
                        _mm512_maskz_loadu_ps(m[q], q2.wrapping_add(o).wrapping_sub(j)),
                        _mm512_maskz_loadu_ps(m[q], q2.wrapping_add(o + j)),
                    );
                    let s0 = _mm512_add_ps(
                        _mm512_maskz_loadu_ps(m[q], q0.wrapping_add(o).wrapping_sub(j)),
                        _mm512_maskz_loadu_ps(m[q], q0.wrapping_add(o + j)),
                    );
                    yy[q] = _mm512_fmadd_ps(s2, w0, yy[q]);
                    xx[q] = _mm512_fmadd_ps(s0, w2, xx[q]);
                }
            }
        }
        for q in 0..4 {
            let v = _mm512_mul_ps(f, _mm512_add_ps(yy[q], xx[q]));
            unsafe { _mm512_mask_storeu_ps(out.as_mut_ptr().wrapping_add(x + 16 * q), m[q], v) };
        }
    }
}
