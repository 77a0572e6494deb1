//! The fused AVX-512 row kernel of the renderer: walls, the objects' hits, shading, sensor noise,
//! quantization and the interleaved output of 16 pixels at a time, in registers.
//!
//! Every value goes through the IEEE operations of [`super::Renderer::render_row_reference`] in
//! the same order (no fused multiply-add, no reassociation), so the bytes are the reference's;
//! the comments below name the few places where an instruction's NaN or signed-zero rule
//! differs from Rust's and why the result cannot (the unit tests compare every byte).

use super::{GAMMA, Hits, Lighting, RowRay, Sensor, Walls};
use std::arch::x86_64::*;

/// Pixels per step: one 512-bit register of `f32`.
const LANES: usize = 16;

/// Whether this CPU runs the kernel (AVX-512 F, BW, DQ and VL: Skylake-SP, Ice Lake, Zen 4 and
/// later).
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512dq")
        && is_x86_feature_detected!("avx512vl")
}

/// The objects of one row: their nearest hits and the columns `lo..hi` they cover (`t` is
/// `+inf` in those columns where no object was hit).
pub(super) struct Layer<'a> {
    pub hits: &'a Hits,
    pub lo: usize,
    pub hi: usize,
}

/// Everything one row needs besides its output.
pub(super) struct RowJob<'a> {
    /// Camera-frame ray x component of each column.
    pub xs: &'a [f32],
    pub ray: RowRay,
    pub walls: &'a Walls,
    pub light: Lighting,
    pub sensor: Sensor,
    /// The noise hash input of the row's first pixel (key plus its index times the gamma), or
    /// `None` without sensor noise (every table index is then 0, as in the reference).
    pub noise: Option<u64>,
    pub gauss: &'a [f32; 4096],
    pub layer: Option<Layer<'a>>,
}

/// Renders one row into `rgb` (`3 w` bytes) and `depth` (`2 w` bytes, little-endian `u16`).
///
/// # Safety
/// The CPU must have the features [`available`] checks.
///
/// # Panics
/// If an output row or a layer is shorter than the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
pub(super) unsafe fn render_row(job: &RowJob<'_>, rgb: &mut [u8], depth: &mut [u8]) {
    let w = job.xs.len();
    assert!(rgb.len() >= 3 * w && depth.len() >= 2 * w);
    if let Some(l) = &job.layer {
        assert!(l.hi <= w && l.lo <= l.hi && l.hits.t.len() >= w);
    }
    let k = Consts::new(job);
    let mut i0 = 0;
    while i0 < w {
        let n = (w - i0).min(LANES);
        // SAFETY: the features are enabled on this function; `i0 + n <= w` and the asserts
        // above bound every masked access of the step by the row and the layer.
        unsafe { step(job, &k, i0, n, rgb, depth) };
        i0 += LANES;
    }
}

/// The broadcast constants of a row.
struct Consts {
    rd: [__m512; 3],
    rt: [__m512; 3],
    to_max: [__m512; 3],
    to_min: [__m512; 3],
    wall: [__m512; 3],
    floor: [__m512; 3],
    ceiling: [__m512; 3],
    to_light: [__m512; 3],
    ambient: __m512,
    diffuse: __m512,
    rgb_std: __m512,
    depth_std: __m512,
    inv_scale: __m512,
    min_range: __m512,
    max_range: __m512,
}

impl Consts {
    #[target_feature(enable = "avx512f")]
    fn new(job: &RowJob<'_>) -> Consts {
        let v3 = |a: [f32; 3]| a.map(|v| _mm512_set1_ps(v));
        Consts {
            rd: v3(job.ray.rd),
            rt: v3(job.ray.rt),
            to_max: v3(job.walls.to_max),
            to_min: v3(job.walls.to_min),
            wall: v3(job.walls.wall),
            floor: v3(job.walls.floor),
            ceiling: v3(job.walls.ceiling),
            to_light: v3(job.light.to_light),
            ambient: _mm512_set1_ps(job.light.ambient),
            diffuse: _mm512_set1_ps(job.light.diffuse),
            rgb_std: _mm512_set1_ps(job.sensor.rgb_std),
            depth_std: _mm512_set1_ps(job.sensor.depth_std),
            inv_scale: _mm512_set1_ps(job.sensor.inv_scale),
            min_range: _mm512_set1_ps(job.sensor.min_range),
            max_range: _mm512_set1_ps(job.sensor.max_range),
        }
    }
}

/// The `n <= 16` pixels of a row starting at column `i0`.
///
/// # Safety
/// The features must be available, `i0 + n` at most the row's width, and the outputs and the
/// layer as long as [`render_row`] asserts.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn step(
    job: &RowJob<'_>,
    k: &Consts,
    i0: usize,
    n: usize,
    rgb: &mut [u8],
    depth: &mut [u8],
) {
    let lanes: __mmask16 = if n == LANES { !0 } else { (1u16 << n) - 1 };
    let zero = _mm512_setzero_ps();
    let one = _mm512_set1_ps(1.0);
    // SAFETY (all masked loads and stores below): lanes `0..n` lie inside the slices, masked-off
    // lanes are neither read nor written.
    let x = unsafe { _mm512_maskz_loadu_ps(lanes, job.xs.as_ptr().add(i0)) };

    // Walls: where the ray `d = rd + rt x` leaves the room box.
    let d = [0, 1, 2].map(|a| _mm512_add_ps(k.rd[a], _mm512_mul_ps(k.rt[a], x)));
    let pos = d.map(|d| _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d, zero));
    // The numerators are positive (the camera is strictly inside the room), so every exit is
    // positive or +inf, never NaN, and `_mm512_min_ps` is Rust's `f32::min` here.
    let exit = [0, 1, 2].map(|a| {
        let num = _mm512_mask_blend_ps(pos[a], k.to_min[a], k.to_max[a]);
        _mm512_div_ps(num, _mm512_abs_ps(d[a]))
    });
    let [tx, ty, tz] = exit;
    let mut t = _mm512_min_ps(_mm512_min_ps(tx, ty), tz);
    let z_wall =
        _mm512_cmp_ps_mask::<_CMP_LE_OQ>(tz, tx) & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(tz, ty);
    let x_wall = !z_wall & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(tx, ty);
    let y_wall = !z_wall & !x_wall;
    let inward = pos.map(|p| _mm512_mask_blend_ps(p, one, _mm512_set1_ps(-1.0)));
    let mut nx = _mm512_maskz_mov_ps(x_wall, inward[0]);
    let mut ny = _mm512_maskz_mov_ps(y_wall, inward[1]);
    let mut nz = _mm512_maskz_mov_ps(z_wall, inward[2]);
    let down = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d[2], zero);
    let (floor, ceiling) = (z_wall & down, z_wall & !down);
    let albedo = [0, 1, 2].map(|c| {
        let a = _mm512_mask_blend_ps(floor, k.wall[c], k.floor[c]);
        _mm512_mask_blend_ps(ceiling, a, k.ceiling[c])
    });
    let [mut r, mut g, mut b] = albedo;

    // Objects: a nearer hit replaces the wall (the layer holds the nearest of them, `+inf`
    // where none; the reference's sequence of strict comparisons picks the same one).
    if let Some(l) = &job.layer
        && i0 < l.hi
        && i0 + n > l.lo
    {
        let from = l.lo.saturating_sub(i0);
        let to = (l.hi - i0).min(n);
        let cover: __mmask16 = lanes & (((1u32 << to) - 1) as u16) & !(((1u32 << from) - 1) as u16);
        let h = l.hits;
        let at = |v: &Vec<f32>| unsafe { v.as_ptr().add(i0) };
        let ot = unsafe { _mm512_mask_loadu_ps(_mm512_set1_ps(f32::INFINITY), cover, at(&h.t)) };
        let hit = cover & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(ot, t);
        t = _mm512_mask_mov_ps(t, hit, ot);
        unsafe {
            nx = _mm512_mask_loadu_ps(nx, hit, at(&h.nx));
            ny = _mm512_mask_loadu_ps(ny, hit, at(&h.ny));
            nz = _mm512_mask_loadu_ps(nz, hit, at(&h.nz));
            r = _mm512_mask_loadu_ps(r, hit, at(&h.r));
            g = _mm512_mask_loadu_ps(g, hit, at(&h.g));
            b = _mm512_mask_loadu_ps(b, hit, at(&h.b));
        }
    }

    // Lambertian + ambient shading.
    let l = [0, 1, 2].map(|a| _mm512_sub_ps(k.to_light[a], _mm512_mul_ps(t, d[a])));
    let ndl = _mm512_add_ps(
        _mm512_add_ps(_mm512_mul_ps(nx, l[0]), _mm512_mul_ps(ny, l[1])),
        _mm512_mul_ps(nz, l[2]),
    );
    let len = _mm512_sqrt_ps(_mm512_add_ps(
        _mm512_add_ps(_mm512_mul_ps(l[0], l[0]), _mm512_mul_ps(l[1], l[1])),
        _mm512_mul_ps(l[2], l[2]),
    ));
    // `_mm512_max_ps(q, 0)` returns 0 for a NaN `q`, as `f32::max` does; for `q = -0` it gives
    // +0 where Rust may give -0, and `ambient + diffuse * (-0)` equals `ambient + 0`.
    let cos = _mm512_max_ps(_mm512_div_ps(ndl, len), zero);
    let shade = _mm512_add_ps(k.ambient, _mm512_mul_ps(k.diffuse, cos));
    r = _mm512_mul_ps(r, shade);
    g = _mm512_mul_ps(g, shade);
    b = _mm512_mul_ps(b, shade);

    // Sensor noise: four 12-bit quantile indices from each pixel's SplitMix64 hash.
    let noise = match job.noise {
        Some(base) => unsafe {
            gaussians(
                job.gauss,
                base.wrapping_add((i0 as u64).wrapping_mul(GAMMA)),
            )
        },
        None => [_mm512_set1_ps(job.gauss[0]); 4],
    };

    // Quantization. `max` then `min` is `clamp` (a NaN becomes 0 on both ways to a byte).
    let c255 = _mm512_set1_ps(255.0);
    let half = _mm512_set1_ps(0.5);
    let byte = |v: __m512, n: __m512| {
        let v = _mm512_add_ps(v, _mm512_mul_ps(k.rgb_std, n));
        let v = _mm512_min_ps(_mm512_max_ps(v, zero), one);
        _mm512_cvttps_epi32(_mm512_add_ps(_mm512_mul_ps(v, c255), half))
    };
    let (qr, qg, qb) = (byte(r, noise[0]), byte(g, noise[1]), byte(b, noise[2]));
    let z = _mm512_add_ps(
        t,
        _mm512_mul_ps(_mm512_mul_ps(_mm512_mul_ps(k.depth_std, t), t), noise[3]),
    );
    let q = _mm512_add_ps(_mm512_mul_ps(z, k.inv_scale), half);
    // `clamp` keeps a NaN, which `as u16` turns into 0; `max` would make it 1.
    let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(q, q);
    let q = _mm512_min_ps(_mm512_max_ps(q, one), _mm512_set1_ps(f32::from(u16::MAX)));
    let outside = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t, k.min_range)
        | _mm512_cmp_ps_mask::<_CMP_GT_OQ>(t, k.max_range);
    let raw = _mm512_maskz_cvttps_epi32(!(nan | outside), q);

    // Output: R | G << 8 | B << 16 per pixel, the fourth byte of every pixel squeezed out.
    let px = _mm512_or_si512(
        _mm512_or_si512(qr, _mm512_slli_epi32::<8>(qg)),
        _mm512_slli_epi32::<16>(qb),
    );
    let packed = _mm512_permutexvar_epi32(
        _mm512_setr_epi32(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, 15, 15, 15, 15),
        _mm512_shuffle_epi8(px, pack_rgb_bytes()),
    );
    let rgb_bytes: __mmask64 = if n == LANES {
        (1u64 << 48) - 1
    } else {
        (1u64 << (3 * n)) - 1
    };
    unsafe {
        _mm512_mask_storeu_epi8(rgb.as_mut_ptr().add(3 * i0).cast(), rgb_bytes, packed);
        _mm512_mask_cvtepi32_storeu_epi16(depth.as_mut_ptr().add(2 * i0).cast(), lanes, raw);
    }
}

/// Within every 128-bit lane (4 pixels of 4 bytes), the 3 colour bytes of each pixel first.
#[target_feature(enable = "avx512f")]
fn pack_rgb_bytes() -> __m512i {
    // Bytes 0-2, 4-6, 8-10, 12-14 of the lane, then four bytes cleared (index bit 7 set), as
    // little-endian dwords.
    let lane = [0x0402_0100, 0x0908_0605, 0x0e0d_0c0a, -1];
    _mm512_setr_epi32(
        lane[0], lane[1], lane[2], lane[3], lane[0], lane[1], lane[2], lane[3], lane[0], lane[1],
        lane[2], lane[3], lane[0], lane[1], lane[2], lane[3],
    )
}

/// The four standard normal draws (R, G, B, depth) of 16 pixels whose hash inputs are
/// `start + lane * GAMMA`: `gauss[(h >> 12 c) & 0xfff]` for the SplitMix64 finalizer `h`.
///
/// # Safety
/// The features must be available.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn gaussians(gauss: &[f32; 4096], start: u64) -> [__m512; 4] {
    let g = GAMMA as i64;
    let s = _mm512_set1_epi64(start as i64);
    let lane = |o: i64| {
        _mm512_setr_epi64(
            o.wrapping_mul(g),
            (o + 1).wrapping_mul(g),
            (o + 2).wrapping_mul(g),
            (o + 3).wrapping_mul(g),
            (o + 4).wrapping_mul(g),
            (o + 5).wrapping_mul(g),
            (o + 6).wrapping_mul(g),
            (o + 7).wrapping_mul(g),
        )
    };
    let lo = mix64(_mm512_add_epi64(s, lane(0)));
    let hi = mix64(_mm512_add_epi64(s, lane(8)));
    // The low 32 bits of each hash (bits 0-31) and of each hash shifted by 24 (bits 24-55), the
    // 16 pixels' in order.
    let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    let low = _mm512_permutex2var_epi32(lo, even, hi);
    let high = _mm512_permutex2var_epi32(
        _mm512_srli_epi64::<24>(lo),
        even,
        _mm512_srli_epi64::<24>(hi),
    );
    let m = _mm512_set1_epi32(0xfff);
    let idx = [
        _mm512_and_si512(low, m),
        _mm512_and_si512(_mm512_srli_epi32::<12>(low), m),
        _mm512_and_si512(high, m),
        _mm512_and_si512(_mm512_srli_epi32::<12>(high), m),
    ];
    // SAFETY: every index is at most 0xfff, inside the 4096-entry table.
    idx.map(|i| unsafe { _mm512_i32gather_ps::<4>(i, gauss.as_ptr()) })
}

/// The SplitMix64 finalizer on 8 lanes (as `super::mix64`).
#[target_feature(enable = "avx512f,avx512dq")]
fn mix64(z: __m512i) -> __m512i {
    let z = _mm512_add_epi64(z, _mm512_set1_epi64(GAMMA as i64));
    let z = _mm512_mullo_epi64(
        _mm512_xor_si512(z, _mm512_srli_epi64::<30>(z)),
        _mm512_set1_epi64(0xBF58_476D_1CE4_E5B9_u64 as i64),
    );
    let z = _mm512_mullo_epi64(
        _mm512_xor_si512(z, _mm512_srli_epi64::<27>(z)),
        _mm512_set1_epi64(0x94D0_49BB_1331_11EB_u64 as i64),
    );
    _mm512_xor_si512(z, _mm512_srli_epi64::<31>(z))
}
