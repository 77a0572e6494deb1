//! The fused AVX-512 row kernel of the renderer: walls, the objects' hits, shading, sensor noise,
//! quantization and the interleaved output of 16 pixels at a time, in registers.
//!
//! Every value goes through the IEEE operations of [`super::Renderer::render_row_reference`] in
//! the same order (no fused multiply-add, no reassociation), so the bytes are the reference's;
//! the comments below name the few places where an instruction's NaN or signed-zero rule
//! differs from Rust's and why the result is the same anyway (the unit tests compare every
//! byte).

use super::{
    CubeJob, FrameJob, GAMMA, Hits, Lighting, PlatformJob, Renderer, RowRay, Sensor, SphereJob,
    Walls,
};
use crate::geom::Vec3;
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
        assert!(l.hi <= w && l.lo <= l.hi && l.hits.covers(w));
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
    /// The exit through the floor or ceiling when it is the same for the whole row (`rt` has
    /// no z component, as for every camera without roll: `d_z = rd_z + 0 x = rd_z`).
    row_exit_z: Option<__m512>,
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
            row_exit_z: (job.ray.rt[2] == 0.0).then(|| {
                let (d, w) = (job.ray.rd[2], job.walls);
                // The scalar form of the vector exit below: the same IEEE division.
                let num = if d > 0.0 { w.to_max[2] } else { w.to_min[2] };
                _mm512_set1_ps(num / d.abs())
            }),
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
    let exit = [0, 1, 2].map(|a| match k.row_exit_z {
        Some(z) if a == 2 => z,
        _ => {
            let num = _mm512_mask_blend_ps(pos[a], k.to_min[a], k.to_max[a]);
            _mm512_div_ps(num, _mm512_abs_ps(d[a]))
        }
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

/// `f64` pixels per step of the objects' hit tests.
const LANES64: usize = 8;

/// The hits of row `ji`'s objects into `hits` (whose `t` is `+inf` over their columns), as
/// [`Renderer::objects_pass`] records them: the same `f64` operations as `hit_sphere`,
/// `hit_cube` and `hit_platform`, eight columns at a time, the objects in the same order, each
/// hit kept where its distance as `f32` is below the nearest so far.
///
/// # Safety
/// The CPU must have the features [`available`] checks.
///
/// # Panics
/// If `hits` is shorter than the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
pub(super) unsafe fn objects(
    r: &Renderer,
    job: &FrameJob<'_>,
    ji: i64,
    row_dir: Vec3,
    hits: &mut Hits,
) {
    let w = r.ray_x.len();
    assert!(hits.covers(w));
    let ray = Ray8 {
        o: job.pose.origin(),
        row_dir,
        right: job.pose.right(),
        xs: &r.ray_x,
    };
    for s in job.spheres.iter().filter(|s| s.bbox.overlaps_row(ji)) {
        for_columns(r.columns(&s.bbox), |i0, m| {
            // SAFETY: the columns are inside the row (`Renderer::columns`), the features are
            // enabled on this function.
            unsafe { sphere(s, &ray, i0, m, hits) }
        });
    }
    if let Some(c) = job.cube.as_ref().filter(|c| c.bbox.overlaps_row(ji)) {
        // SAFETY: as above.
        for_columns(r.columns(&c.bbox), |i0, m| unsafe {
            cube(c, &ray, i0, m, hits)
        });
    }
    if let Some(p) = job.platform.as_ref().filter(|p| p.bbox.overlaps_row(ji)) {
        // SAFETY: as above.
        for_columns(r.columns(&p.bbox), |i0, m| unsafe {
            platform(p, &ray, i0, m, hits)
        });
    }
}

/// Calls `f(i0, mask)` for the steps of eight columns covering `cols`.
fn for_columns(cols: std::ops::Range<usize>, mut f: impl FnMut(usize, __mmask8)) {
    let mut i0 = cols.start;
    while i0 < cols.end {
        let n = (cols.end - i0).min(LANES64);
        f(i0, ((1u16 << n) - 1) as u8);
        i0 += LANES64;
    }
}

/// The rays of one row: `o + t d` with `d = row_dir + right x` for the columns' `x`.
struct Ray8<'a> {
    o: Vec3,
    row_dir: Vec3,
    right: Vec3,
    xs: &'a [f64],
}

/// Eight `f64` vectors, one per component.
#[derive(Clone, Copy)]
struct V8 {
    x: __m512d,
    y: __m512d,
    z: __m512d,
}

impl Ray8<'_> {
    /// The directions of the columns `i0..` in `m`.
    ///
    /// # Safety
    /// The lanes of `m` must lie in the row.
    #[target_feature(enable = "avx512f")]
    unsafe fn dirs(&self, i0: usize, m: __mmask8) -> V8 {
        // SAFETY: masked-off lanes are not read.
        let x = unsafe { _mm512_maskz_loadu_pd(m, self.xs.as_ptr().add(i0)) };
        let c =
            |a: f64, b: f64| _mm512_add_pd(_mm512_set1_pd(a), _mm512_mul_pd(_mm512_set1_pd(b), x));
        V8 {
            x: c(self.row_dir.x, self.right.x),
            y: c(self.row_dir.y, self.right.y),
            z: c(self.row_dir.z, self.right.z),
        }
    }
}

/// Records the hits of `m` (distance `t`, normal `n`, albedo `c`) that are nearer than what
/// `hits` holds, all as `f32`.
///
/// # Safety
/// The lanes of `m` must lie in the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn put8(hits: &mut Hits, i0: usize, m: __mmask8, t: __m512d, n: V8, c: V8) {
    let t32 = _mm512_cvtpd_ps(t);
    // SAFETY (loads and stores): masked-off lanes are not touched.
    let near = unsafe { _mm256_maskz_loadu_ps(m, hits.t.as_ptr().add(i0)) };
    let closer = _mm256_mask_cmp_ps_mask::<_CMP_LT_OQ>(m, t32, near);
    if closer == 0 {
        return;
    }
    let store = |v: &mut Vec<f32>, x: __m256| unsafe {
        _mm256_mask_storeu_ps(v.as_mut_ptr().add(i0), closer, x)
    };
    store(&mut hits.t, t32);
    store(&mut hits.nx, _mm512_cvtpd_ps(n.x));
    store(&mut hits.ny, _mm512_cvtpd_ps(n.y));
    store(&mut hits.nz, _mm512_cvtpd_ps(n.z));
    store(&mut hits.r, _mm512_cvtpd_ps(c.x));
    store(&mut hits.g, _mm512_cvtpd_ps(c.y));
    store(&mut hits.b, _mm512_cvtpd_ps(c.z));
}

/// A colour as three broadcast vectors.
#[target_feature(enable = "avx512f")]
fn splat(c: [f64; 3]) -> V8 {
    V8 {
        x: _mm512_set1_pd(c[0]),
        y: _mm512_set1_pd(c[1]),
        z: _mm512_set1_pd(c[2]),
    }
}

/// `(a x + a y) + a z` for the products `a`: the operation order of `Vec3::dot`.
#[target_feature(enable = "avx512f")]
fn dot(a: V8, b: V8) -> __m512d {
    _mm512_add_pd(
        _mm512_add_pd(_mm512_mul_pd(a.x, b.x), _mm512_mul_pd(a.y, b.y)),
        _mm512_mul_pd(a.z, b.z),
    )
}

/// `hit_sphere` on eight columns.
///
/// # Safety
/// The lanes of `m` must lie in the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn sphere(s: &SphereJob, ray: &Ray8<'_>, i0: usize, m: __mmask8, hits: &mut Hits) {
    // SAFETY: the lanes lie in the row.
    let d = unsafe { ray.dirs(i0, m) };
    let a = dot(d, d);
    let b = dot(d, splat([s.oc.x, s.oc.y, s.oc.z]));
    let disc = _mm512_sub_pd(
        _mm512_mul_pd(b, b),
        _mm512_mul_pd(a, _mm512_set1_pd(s.c_term)),
    );
    // A negative discriminant gives a NaN root, so `t > 0` fails as the early return does.
    let neg_b = _mm512_xor_pd(b, _mm512_set1_pd(-0.0));
    let t = _mm512_div_pd(_mm512_sub_pd(neg_b, _mm512_sqrt_pd(disc)), a);
    let hit = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(m, t, _mm512_setzero_pd());
    if hit == 0 {
        return;
    }
    // `(o + d t - c) / r`, as `(o + d * t - s.center) * s.inv_radius`.
    let inv = _mm512_set1_pd(s.inv_radius);
    let n = |o: f64, d: __m512d, c: f64| {
        let p = _mm512_add_pd(_mm512_set1_pd(o), _mm512_mul_pd(d, t));
        _mm512_mul_pd(_mm512_sub_pd(p, _mm512_set1_pd(c)), inv)
    };
    let (o, c) = (ray.o, s.center);
    let normal = V8 {
        x: n(o.x, d.x, c.x),
        y: n(o.y, d.y, c.y),
        z: n(o.z, d.z, c.z),
    };
    // SAFETY: the lanes lie in the row.
    unsafe { put8(hits, i0, hit, t, normal, splat(s.color)) }
}

/// `hit_cube` on eight columns.
///
/// # Safety
/// The lanes of `m` must lie in the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn cube(c: &CubeJob<'_>, ray: &Ray8<'_>, i0: usize, m: __mmask8, hits: &mut Hits) {
    // SAFETY: the lanes lie in the row.
    let d = unsafe { ray.dirs(i0, m) };
    let h = c.cube.size / 2.0;
    let ol = c.origin_local;
    let (sn, cs) = c.sin_cos_back;
    let (vsn, vcs) = (_mm512_set1_pd(sn), _mm512_set1_pd(cs));
    // The direction in the cube frame.
    let dl = [
        _mm512_sub_pd(_mm512_mul_pd(vcs, d.x), _mm512_mul_pd(vsn, d.y)),
        _mm512_add_pd(_mm512_mul_pd(vsn, d.x), _mm512_mul_pd(vcs, d.y)),
        d.z,
    ];
    let zero = _mm512_setzero_pd();
    let one = _mm512_set1_pd(1.0);
    let minus_one = _mm512_set1_pd(-1.0);
    let mut t_near = _mm512_set1_pd(f64::NEG_INFINITY);
    let mut t_far = _mm512_set1_pd(f64::INFINITY);
    // Per lane: the axis of the entry face (0, 1, 2) and its sign (-1 or 1), 0 before any.
    let mut axis = _mm512_setzero_pd();
    let mut sign = zero;
    let mut live = m;
    for (a, oa) in [ol.x, ol.y, ol.z].into_iter().enumerate() {
        let da = dl[a];
        let flat = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(da, zero);
        if oa.abs() > h {
            // A ray parallel to these faces from outside their slab misses.
            live &= !flat;
        }
        let t1 = _mm512_div_pd(_mm512_set1_pd(-h - oa), da);
        let t2 = _mm512_div_pd(_mm512_set1_pd(h - oa), da);
        let lt = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(t1, t2);
        let lo = _mm512_mask_blend_pd(lt, t2, t1);
        let hi = _mm512_mask_blend_pd(lt, t1, t2);
        let s = _mm512_mask_blend_pd(lt, one, minus_one);
        let update = !flat & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(lo, t_near);
        t_near = _mm512_mask_mov_pd(t_near, update, lo);
        axis = _mm512_mask_mov_pd(axis, update, _mm512_set1_pd(a as f64));
        sign = _mm512_mask_mov_pd(sign, update, s);
        // `t_far.min(hi)`: neither is NaN (`hi` is finite or infinite where `da != 0`).
        t_far = _mm512_mask_min_pd(t_far, !flat, t_far, hi);
    }
    let hit = live
        & !_mm512_cmp_pd_mask::<_CMP_GT_OQ>(t_near, t_far)
        & !_mm512_cmp_pd_mask::<_CMP_LE_OQ>(t_near, zero);
    if hit == 0 {
        return;
    }
    let at = |o: f64, d: __m512d| _mm512_add_pd(_mm512_set1_pd(o), _mm512_mul_pd(d, t_near));
    let p = V8 {
        x: at(ol.x, dl[0]),
        y: at(ol.y, dl[1]),
        z: at(ol.z, dl[2]),
    };
    let on = |a: f64| _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(axis, _mm512_set1_pd(a));
    let up = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(sign, zero);
    let (on_x, on_y, on_z) = (on(0.0), on(1.0), on(2.0));
    let unit = _mm512_mask_blend_pd(up, minus_one, one);
    let nl = V8 {
        x: _mm512_maskz_mov_pd(on_x, unit),
        y: _mm512_maskz_mov_pd(on_y, unit),
        z: _mm512_maskz_mov_pd(on_z, unit),
    };
    // The side faces: 0 (-x), 1 (+y), 2 (+x), 3 (-y).
    let faces = [on_x & !up, on_y & up, on_x & up, on_y & !up];
    let mut albedo = splat(c.cube.color);
    for (f, lanes) in faces.into_iter().enumerate() {
        let lanes = lanes & hit;
        if lanes == 0 {
            continue;
        }
        let fr = c.face_right[f];
        let u = dot(p, splat([fr.x, fr.y, fr.z]));
        let v = p.z;
        let mut free = lanes;
        for mk in &c.cube.faces[f] {
            let du = _mm512_sub_pd(u, _mm512_set1_pd(mk.u));
            let dv = _mm512_sub_pd(v, _mm512_set1_pd(mk.v));
            let q = _mm512_add_pd(_mm512_mul_pd(du, du), _mm512_mul_pd(dv, dv));
            let inside =
                free & _mm512_cmp_pd_mask::<_CMP_LE_OQ>(q, _mm512_set1_pd(mk.radius * mk.radius));
            let col = splat(mk.color);
            albedo = V8 {
                x: _mm512_mask_mov_pd(albedo.x, inside, col.x),
                y: _mm512_mask_mov_pd(albedo.y, inside, col.y),
                z: _mm512_mask_mov_pd(albedo.z, inside, col.z),
            };
            free &= !inside;
        }
    }
    // Back to the world frame: rotate by +rotation.
    let normal = V8 {
        x: _mm512_add_pd(_mm512_mul_pd(vcs, nl.x), _mm512_mul_pd(vsn, nl.y)),
        y: _mm512_add_pd(
            _mm512_mul_pd(_mm512_set1_pd(-sn), nl.x),
            _mm512_mul_pd(vcs, nl.y),
        ),
        z: nl.z,
    };
    // SAFETY: the lanes lie in the row.
    unsafe { put8(hits, i0, hit, t_near, normal, albedo) }
}

/// `hit_platform` on eight columns.
///
/// # Safety
/// The lanes of `m` must lie in the row.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
unsafe fn platform(p: &PlatformJob, ray: &Ray8<'_>, i0: usize, m: __mmask8, hits: &mut Hits) {
    // SAFETY: the lanes lie in the row.
    let d = unsafe { ray.dirs(i0, m) };
    let o = ray.o;
    let (ox, oy) = (o.x - p.cx, o.y - p.cy);
    let r2 = p.radius * p.radius;
    let zero = _mm512_setzero_pd();
    let (vox, voy) = (_mm512_set1_pd(ox), _mm512_set1_pd(oy));
    // The top cap.
    let t_cap = _mm512_div_pd(_mm512_set1_pd(p.top - o.z), d.z);
    let cx = _mm512_add_pd(vox, _mm512_mul_pd(t_cap, d.x));
    let cy = _mm512_add_pd(voy, _mm512_mul_pd(t_cap, d.y));
    let in_disc = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(
        _mm512_add_pd(_mm512_mul_pd(cx, cx), _mm512_mul_pd(cy, cy)),
        _mm512_set1_pd(r2),
    );
    let cap = m
        & _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(d.z, zero)
        & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(t_cap, zero)
        & in_disc;
    // The side.
    let a = _mm512_add_pd(_mm512_mul_pd(d.x, d.x), _mm512_mul_pd(d.y, d.y));
    let b = _mm512_add_pd(_mm512_mul_pd(d.x, vox), _mm512_mul_pd(d.y, voy));
    let c = ox * ox + oy * oy - r2;
    let disc = _mm512_sub_pd(_mm512_mul_pd(b, b), _mm512_mul_pd(a, _mm512_set1_pd(c)));
    let neg_b = _mm512_xor_pd(b, _mm512_set1_pd(-0.0));
    let t_side = _mm512_div_pd(_mm512_sub_pd(neg_b, _mm512_sqrt_pd(disc)), a);
    let z = _mm512_add_pd(_mm512_set1_pd(o.z), _mm512_mul_pd(t_side, d.z));
    let side = m
        & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(a, zero)
        & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(disc, zero)
        & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(t_side, zero)
        & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(z, _mm512_set1_pd(p.bottom))
        & _mm512_cmp_pd_mask::<_CMP_LE_OQ>(z, _mm512_set1_pd(p.top))
        & (!cap | _mm512_cmp_pd_mask::<_CMP_LT_OQ>(t_side, t_cap));
    let hit = cap | side;
    if hit == 0 {
        return;
    }
    let inv = _mm512_set1_pd(1.0 / p.radius);
    let t = _mm512_mask_blend_pd(side, t_cap, t_side);
    let nx = _mm512_mul_pd(_mm512_add_pd(vox, _mm512_mul_pd(t_side, d.x)), inv);
    let ny = _mm512_mul_pd(_mm512_add_pd(voy, _mm512_mul_pd(t_side, d.y)), inv);
    let normal = V8 {
        x: _mm512_maskz_mov_pd(side, nx),
        y: _mm512_maskz_mov_pd(side, ny),
        z: _mm512_mask_blend_pd(side, _mm512_set1_pd(1.0), _mm512_mul_pd(zero, inv)),
    };
    // SAFETY: the lanes lie in the row.
    unsafe { put8(hits, i0, hit, t, normal, splat(p.color)) }
}
