//! The RGB-D renderer: ray casting a world (balls, distractors, the marked cube, the turntable
//! platform, floor and walls) through a pinhole camera into a frame payload, plus PNG output
//! and the one-frame helper behind `imsl render`.
//!
//! One ray per pixel through the pixel centre. Shading is Lambertian with an ambient term and
//! one point light (no shadows, no distance falloff), scaled by the frame's global brightness.
//! Depth is z along the optical axis in millimetres (`u16`); 0 means no return (nearer than
//! `camera.min_range` or beyond `camera.max_range`). Sensor noise is additive and Gaussian
//! (4096 standard normal quantiles, truncated at +-3.67 sigma): per colour channel with
//! `rgb_std`, on depth with `depth_std * z^2`. Every random value of frame `k` derives from
//! `stream_rng(seed, Stream::Camera, k)` (brightness jitter, then a key; the key and the pixel
//! index give a SplitMix64 hash whose 12-bit fields pick the quantiles), so rows can be
//! rendered in parallel and the bytes do not depend on scheduling. Distractor layouts derive
//! from `stream_rng(seed, Stream::World, 0)`, their episode schedules (a block phase and a key
//! per distractor; see [`crate::world::Distractors`]) from `stream_rng(seed, Stream::World, 1)`,
//! and whether distractor `i` is present at cycle `k` from a SplitMix64 hash of its key and the
//! index of the block holding `k`: a pure function of `(seed, i, k)`, so a restarted camera
//! renders frame `k` without history. Geometry is intersected in `f64`;
//! hit distances, normals and shading are kept in `f32` (sub-micrometre at these ranges).

use crate::geom::{CameraPose, Vec3, rotate_z};
use crate::world::{Cube, Marker, Scene, World};
use imsl_common::msg::{FrameHeader, FrameLayout, Stamp};
use imsl_common::rng::{Stream, standard_normal, stream_rng};
use imsl_common::simd::dispatch;
use rand::{Rng, RngExt};
use rayon::prelude::*;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

/// A frame could not be produced or written.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// An action index beyond the world's bins.
    #[error("action {index} is out of range: world '{world}' has actions 0..{count}")]
    Action {
        index: usize,
        world: String,
        count: usize,
    },
    /// A pose that is not a finite angle.
    #[error("theta {0} is not a finite angle (radians)")]
    Theta(f64),
    /// A payload of the wrong size for its header.
    #[error("frame payload has {got} bytes, a {width}x{height} frame needs {need}")]
    Payload {
        got: usize,
        need: usize,
        width: u32,
        height: u32,
    },
    /// A PNG file could not be written.
    #[error("cannot write {}: {message}", path.display())]
    Write { path: PathBuf, message: String },
}

/// The random conditions of one frame (what the scene noise drew).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameConditions {
    /// Global brightness factor (1 with scene noise disabled).
    pub brightness: f64,
    /// Which distractors appear (empty with scene noise disabled).
    pub distractors: Vec<bool>,
    /// Key of the per-pixel sensor noise.
    noise_key: u64,
}

#[cfg(target_arch = "x86_64")]
mod avx512;

/// When one distractor is present: cycle `k` lies in block `(k + phase) / dwell`, and the
/// distractor is present throughout a block whose hash with `key` falls below `p_visible`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Episodes {
    /// Offset of the block boundaries, in `[0, dwell)`.
    phase: u64,
    key: u64,
}

impl Episodes {
    /// Whether the distractor is present at cycle `k`, for blocks of `dwell >= 1` cycles each
    /// present with probability `p`.
    fn present(&self, k: u64, dwell: u64, p: f64) -> bool {
        // `(k + phase) / dwell` without overflow (`phase < dwell`).
        let block = k / dwell + (k % dwell + self.phase) / dwell;
        let u = (mix64(self.key ^ mix64(block)) >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        u < p
    }
}

/// A sphere to render this frame, with what the inner loop needs precomputed.
struct SphereJob {
    center: Vec3,
    /// `|o - c|^2 - r^2` for the camera origin `o`.
    c_term: f64,
    /// `o - c`.
    oc: Vec3,
    inv_radius: f64,
    color: [f64; 3],
    bbox: BBox,
}

/// The cube this frame: its rotation and the camera origin in the cube's frame.
struct CubeJob<'a> {
    cube: &'a Cube,
    /// Right-hand direction of each side face in the cube frame.
    face_right: [Vec3; 4],
    /// `sin` and `cos` of `-rotation`, turning world directions into the cube frame.
    sin_cos_back: (f64, f64),
    /// Camera origin in the cube frame (rotated back, relative to the centre).
    origin_local: Vec3,
    bbox: BBox,
}

/// The turntable platform this frame.
struct PlatformJob {
    cx: f64,
    cy: f64,
    radius: f64,
    bottom: f64,
    top: f64,
    color: [f64; 3],
    bbox: BBox,
}

/// An inclusive pixel rectangle (possibly empty) that contains an object's image.
#[derive(Clone, Copy)]
struct BBox {
    i0: i64,
    i1: i64,
    j0: i64,
    j1: i64,
}

impl BBox {
    fn overlaps_row(&self, j: i64) -> bool {
        j >= self.j0 && j <= self.j1
    }
}

/// Everything fixed for one frame.
struct FrameJob<'a> {
    pose: CameraPose,
    spheres: Vec<SphereJob>,
    cube: Option<CubeJob<'a>>,
    platform: Option<PlatformJob>,
    brightness: f64,
    noise_key: u64,
}

impl FrameJob<'_> {
    /// The bounding boxes of the frame's objects.
    #[cfg(target_arch = "x86_64")]
    fn boxes(&self) -> impl Iterator<Item = &BBox> {
        let spheres = self.spheres.iter().map(|s| &s.bbox);
        spheres
            .chain(self.cube.iter().map(|c| &c.bbox))
            .chain(self.platform.iter().map(|p| &p.bbox))
    }
}

/// What a ray hit: the data shading needs.
struct Surface {
    normal: Vec3,
    albedo: [f64; 3],
}

/// The ray-casting RGB-D renderer of one world.
#[derive(Clone, Debug)]
pub struct Renderer {
    world: World,
    /// Camera-frame ray x component of each column: `(i - cx) / fx`.
    ray_x: Vec<f64>,
    /// Camera-frame ray y component of each row: `(j - cy) / fy`.
    ray_y: Vec<f64>,
    /// `ray_x` as `f32` for the vectorized passes.
    ray_x32: Vec<f32>,
}

impl Renderer {
    /// A renderer for `world`, with the per-pixel rays precomputed. Pixel `(i, j)` casts the
    /// camera-frame ray `((i - cx) / fx, (j - cy) / fy, 1)`, so the ray parameter of a hit is its
    /// depth.
    pub fn new(world: &World) -> Renderer {
        let m = world.camera();
        let ray_x: Vec<f64> = (0..m.width).map(|i| (f64::from(i) - m.cx) / m.fx).collect();
        Renderer {
            world: world.clone(),
            ray_x32: ray_x.iter().map(|&x| x as f32).collect(),
            ray_x,
            ray_y: (0..m.height)
                .map(|j| (f64::from(j) - m.cy) / m.fy)
                .collect(),
        }
    }

    /// The world being rendered.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// A header with the frame format (size, intrinsics, depth scale); stamp, pose and action
    /// are left at their defaults.
    pub fn format(&self) -> FrameHeader {
        let m = self.world.camera();
        FrameHeader {
            width: m.width,
            height: m.height,
            fx: m.fx,
            fy: m.fy,
            cx: m.cx,
            cy: m.cy,
            depth_scale: self.world.depth_scale(),
            ..FrameHeader::default()
        }
    }

    /// The payload layout of the frames.
    pub fn layout(&self) -> FrameLayout {
        self.format().layout()
    }

    /// The scene-noise draws of frame `k` of a run seeded with `seed`.
    pub fn conditions(&self, seed: u64, k: u64) -> FrameConditions {
        let noise = self.world.scene_noise();
        let mut rng = stream_rng(seed, Stream::Camera, k);
        // The draws happen whether or not scene noise is enabled, so the sensor noise of a
        // frame is the same with scene noise on and off.
        let jitter = standard_normal(&mut rng);
        let noise_key = rng.next_u64();
        if !noise.enabled {
            return FrameConditions {
                brightness: 1.0,
                distractors: Vec::new(),
                noise_key,
            };
        }
        let l = noise.lighting;
        let day = l.amplitude * (TAU * k as f64 / l.period + l.phase).sin();
        let brightness = (1.0 + day + l.jitter_std * jitter).max(0.0);
        let d = &noise.distractors;
        let distractors = self
            .episodes(seed)
            .iter()
            .map(|e| e.present(k, d.dwell, d.p_visible))
            .collect();
        FrameConditions {
            brightness,
            distractors,
            noise_key,
        }
    }

    /// The episode schedules of the distractors of a run seeded with `seed`, in distractor
    /// order; empty with scene noise disabled.
    fn episodes(&self, seed: u64) -> Vec<Episodes> {
        let noise = self.world.scene_noise();
        let d = &noise.distractors;
        if !noise.enabled || d.count == 0 {
            return Vec::new();
        }
        let mut rng = stream_rng(seed, Stream::World, 1);
        (0..d.count)
            .map(|_| Episodes {
                phase: rng.random_range(0..d.dwell),
                key: rng.next_u64(),
            })
            .collect()
    }

    /// The distractor spheres of a run seeded with `seed` (centre, radius, colour), whether or
    /// not they are shown in a given frame; empty with scene noise disabled.
    pub fn distractors(&self, seed: u64) -> Vec<(Vec3, f64, [f64; 3])> {
        let noise = self.world.scene_noise();
        let d = &noise.distractors;
        if !noise.enabled || d.count == 0 {
            return Vec::new();
        }
        let mut rng = stream_rng(seed, Stream::World, 0);
        let lerp = |a: f64, b: f64, u: f64| a + (b - a) * u;
        (0..d.count)
            .map(|_| {
                let p = Vec3::new(
                    lerp(d.region_min.x, d.region_max.x, rng.random()),
                    lerp(d.region_min.y, d.region_max.y, rng.random()),
                    lerp(d.region_min.z, d.region_max.z, rng.random()),
                );
                let r = lerp(d.radius[0], d.radius[1], rng.random());
                let c = d.colors[rng.random_range(0..d.colors.len())];
                (p, r, c)
            })
            .collect()
    }

    /// Renders the frame of cycle `k` at actuator pose `theta` into `payload` (laid out by
    /// [`Renderer::layout`]: the RGB plane, then little-endian `u16` depth), and fills the
    /// header's width, height, intrinsics, depth scale and `theta`. The stamp and action are
    /// the caller's.
    ///
    /// # Panics
    /// If `payload` is shorter than [`FrameLayout::len`] (callers size it from the layout).
    pub fn render_into(
        &self,
        theta: f64,
        seed: u64,
        k: u64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) {
        self.render_with(theta, seed, k, header, payload, RowKernel::best());
    }

    /// [`Renderer::render_into`] through a chosen row kernel (the benches compare them; every
    /// kernel gives the same bytes). [`RowKernel::Fused`] falls back to [`RowKernel::Passes`]
    /// on a CPU without AVX-512.
    ///
    /// # Panics
    /// As [`Renderer::render_into`].
    pub fn render_into_with(
        &self,
        kernel: RowKernel,
        theta: f64,
        seed: u64,
        k: u64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) {
        let kernel = match kernel {
            RowKernel::Fused if !fused_available() => RowKernel::Passes,
            other => other,
        };
        self.render_with(theta, seed, k, header, payload, kernel);
    }

    /// [`Renderer::render_into`] through the plain per-pixel passes it was first written with
    /// (scalar loops with bounds checks, one column at a time). The bytes are identical (tested);
    /// kept as the oracle of that test and as the baseline of the render and chain benches.
    ///
    /// # Panics
    /// As [`Renderer::render_into`].
    pub fn render_into_reference(
        &self,
        theta: f64,
        seed: u64,
        k: u64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) {
        self.render_with(theta, seed, k, header, payload, RowKernel::Reference);
    }

    fn render_with(
        &self,
        theta: f64,
        seed: u64,
        k: u64,
        header: &mut FrameHeader,
        payload: &mut [u8],
        kernel: RowKernel,
    ) {
        let format = self.format();
        header.width = format.width;
        header.height = format.height;
        header.fx = format.fx;
        header.fy = format.fy;
        header.cx = format.cx;
        header.cy = format.cy;
        header.depth_scale = format.depth_scale;
        header.theta = theta;
        let layout = format.layout();
        let (rgb, depth) = layout.split_mut(payload);
        let job = self.frame_job(theta, seed, k);
        let w = layout.width as usize;
        // Bands of rows per task: every row's bytes depend only on the row, so the result does
        // not depend on how the bands are scheduled.
        let band = ROW_BAND.min(layout.height.max(1) as usize);
        let row: RowFn = match kernel {
            RowKernel::Reference => Renderer::render_row_reference,
            RowKernel::Passes => Renderer::render_row,
            #[cfg(target_arch = "x86_64")]
            RowKernel::Fused => Renderer::render_row_fused,
            #[cfg(not(target_arch = "x86_64"))]
            RowKernel::Fused => Renderer::render_row,
        };
        rgb.par_chunks_mut(3 * w * band)
            .zip(depth.par_chunks_mut(2 * w * band))
            .enumerate()
            .for_each(|(b, (rgb_band, depth_band))| {
                // The working rows are per thread and reused from frame to frame; nothing in
                // them carries over (each row overwrites what it reads).
                SCRATCH.with_borrow_mut(|scratch| {
                    scratch.resize(w);
                    let rows = rgb_band.chunks_mut(3 * w).zip(depth_band.chunks_mut(2 * w));
                    for (r, (rgb_row, depth_row)) in rows.enumerate() {
                        row(self, &job, b * band + r, scratch, rgb_row, depth_row);
                    }
                })
            });
    }

    fn frame_job(&self, theta: f64, seed: u64, k: u64) -> FrameJob<'_> {
        let world = &self.world;
        let pose = world.camera_pose(theta);
        let cond = self.conditions(seed, k);
        let o = pose.origin();
        let mut spheres = Vec::new();
        let mut add_sphere = |center: Vec3, radius: f64, color: [f64; 3]| {
            let r = Vec3::new(radius, radius, radius);
            let bbox = self.bbox_of(&pose, &corners(center - r, center + r));
            let oc = o - center;
            spheres.push(SphereJob {
                center,
                c_term: oc.dot(&oc) - radius * radius,
                oc,
                inv_radius: 1.0 / radius,
                color,
                bbox,
            });
        };
        if let Scene::Room { balls } = world.scene() {
            for b in balls {
                add_sphere(b.position, b.radius, b.color);
            }
        }
        for ((c, r, col), shown) in self.distractors(seed).into_iter().zip(&cond.distractors) {
            if *shown {
                add_sphere(c, r, col);
            }
        }
        let (cube, platform) = match world.scene() {
            Scene::Room { .. } => (None, None),
            Scene::Turntable { cube, platform } => {
                let rotation = world.object_rotation(theta);
                let h = cube.size / 2.0;
                let local: Vec<Vec3> = corners(Vec3::new(-h, -h, -h), Vec3::new(h, h, h))
                    .iter()
                    .map(|p| cube.center + rotate_z(p, rotation))
                    .collect();
                let cube_job = CubeJob {
                    cube,
                    face_right: [0, 1, 2, 3].map(Cube::face_right0),
                    sin_cos_back: (-rotation).sin_cos(),
                    origin_local: rotate_z(&(o - cube.center), -rotation),
                    bbox: self.bbox_of(&pose, &local),
                };
                let platform_job = platform.map(|p| {
                    let bottom = world.room().min.z;
                    let top = bottom + p.height;
                    let (cx, cy, r) = (cube.center.x, cube.center.y, p.radius);
                    PlatformJob {
                        cx,
                        cy,
                        radius: r,
                        bottom,
                        top,
                        color: p.color,
                        bbox: self.bbox_of(
                            &pose,
                            &corners(
                                Vec3::new(cx - r, cy - r, bottom),
                                Vec3::new(cx + r, cy + r, top),
                            ),
                        ),
                    }
                });
                (Some(cube_job), platform_job)
            }
        };
        FrameJob {
            pose,
            spheres,
            cube,
            platform,
            brightness: cond.brightness,
            noise_key: cond.noise_key,
        }
    }

    /// A pixel rectangle containing the image of the convex hull of `points`; the whole image
    /// if any point is not in front of the camera.
    fn bbox_of(&self, pose: &CameraPose, points: &[Vec3]) -> BBox {
        let m = self.world.camera();
        let full = BBox {
            i0: 0,
            i1: i64::from(m.width) - 1,
            j0: 0,
            j1: i64::from(m.height) - 1,
        };
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &p in points {
            let c = pose.to_camera(&p);
            if c.z <= 1e-6 {
                return full;
            }
            let (u, v) = (m.cx + m.fx * c.x / c.z, m.cy + m.fy * c.y / c.z);
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        // One pixel of slack on each side; clamp into a range that cannot overflow.
        let clamp = |x: f64| x.clamp(-1e9, 1e9) as i64;
        BBox {
            i0: clamp(u0.floor()) - 1,
            i1: clamp(u1.ceil()) + 1,
            j0: clamp(v0.floor()) - 1,
            j1: clamp(v1.ceil()) + 1,
        }
    }

    /// The constants of row `j`: its central ray direction (`f64`) and the per-row inputs of
    /// the row loops (`f32`).
    fn row_setup(&self, job: &FrameJob<'_>, j: usize) -> RowSetup {
        let world = &self.world;
        let cam = world.camera_spec();
        let light = world.light();
        let room = world.room();
        let pose = &job.pose;
        let o = pose.origin();
        let row_dir = pose.down() * self.ray_y[j] + pose.forward();
        let f = |v: Vec3| [v.x as f32, v.y as f32, v.z as f32];
        RowSetup {
            row_dir,
            ray: RowRay {
                rd: f(row_dir),
                rt: f(pose.right()),
            },
            walls: Walls {
                to_max: f(room.max - o),
                to_min: f(o - room.min),
                wall: f32x3(room.wall_color),
                floor: f32x3(room.floor_color),
                ceiling: f32x3(room.ceiling_color),
            },
            lighting: Lighting {
                to_light: f(light.position - o),
                ambient: (light.ambient * job.brightness) as f32,
                diffuse: (light.intensity * job.brightness) as f32,
            },
            sensor: Sensor {
                rgb_std: cam.noise.rgb_std as f32,
                depth_std: cam.noise.depth_std as f32,
                inv_scale: (1.0 / world.depth_scale()) as f32,
                min_range: cam.min_range as f32,
                max_range: cam.max_range as f32,
            },
        }
    }

    /// Renders row `j` in passes over the row, each a loop over equal-length slices without
    /// bounds checks that the compiler vectorizes (built for AVX-512 or AVX2 when the CPU has
    /// them): the walls for every pixel, then each object only over the columns its bounding
    /// box covers (`f64` geometry), then shading, then the noise hashes, then noisy values and
    /// quantization, then the interleaved output. The arithmetic is that of
    /// [`Renderer::render_row_reference`], operation for operation, so the bytes are identical.
    fn render_row(
        &self,
        job: &FrameJob<'_>,
        j: usize,
        sc: &mut RowScratch,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) {
        let w = self.ray_x.len();
        let RowSetup {
            row_dir,
            ray,
            walls,
            lighting,
            sensor,
        } = self.row_setup(job, j);
        background_pass(&self.ray_x32, ray, &walls, sc);
        self.objects_pass(job, j as i64, row_dir, sc);
        shading_pass(&self.ray_x32, ray, lighting, sc);
        if sensor.noisy() {
            hash_pass(job.noise_key, ((j * w) as u64).wrapping_mul(GAMMA), sc);
        } else {
            sc.hash.fill(0);
        }
        quantize_pass(gauss_table(), sensor, sc);
        let planes = sc.qr.iter().zip(&sc.qg).zip(sc.qb.iter().zip(&sc.qdepth));
        let out = rgb.chunks_exact_mut(3).zip(depth.chunks_exact_mut(2));
        for ((px, dz), ((&r, &g), (&b, d))) in out.zip(planes) {
            px.copy_from_slice(&[r, g, b]);
            dz.copy_from_slice(&d.to_le_bytes());
        }
    }

    /// Renders row `j` with the fused AVX-512 kernel: the objects' hits first (`f64` geometry,
    /// eight columns at a time over the columns their bounding boxes cover, into the scratch
    /// layer), then one loop of 16 pixels at a time for walls, nearest hit, shading, noise and
    /// output. Falls back to
    /// [`Renderer::render_row`] on a CPU without the kernel's instructions.
    #[cfg(target_arch = "x86_64")]
    fn render_row_fused(
        &self,
        job: &FrameJob<'_>,
        j: usize,
        sc: &mut RowScratch,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) {
        if !avx512::available() {
            return self.render_row(job, j, sc, rgb, depth);
        }
        let w = self.ray_x.len();
        let setup = self.row_setup(job, j);
        let ji = j as i64;
        let (lo, hi) = job
            .boxes()
            .filter(|b| b.overlaps_row(ji))
            .map(|b| self.columns(b))
            .filter(|c| !c.is_empty())
            .fold((w, 0), |(lo, hi), c| (lo.min(c.start), hi.max(c.end)));
        let layer = (lo < hi).then(|| {
            sc.layer.t[lo..hi].fill(f32::INFINITY);
            // SAFETY: the CPU has the kernel's features (checked above).
            unsafe { avx512::objects(self, job, ji, setup.row_dir, &mut sc.layer) };
            avx512::Layer {
                hits: &sc.layer,
                lo,
                hi,
            }
        });
        let row = avx512::RowJob {
            xs: &self.ray_x32,
            ray: setup.ray,
            walls: &setup.walls,
            light: setup.lighting,
            sensor: setup.sensor,
            noise: setup.sensor.noisy().then(|| {
                job.noise_key
                    .wrapping_add(((j * w) as u64).wrapping_mul(GAMMA))
            }),
            gauss: gauss_table(),
            layer,
        };
        // SAFETY: the CPU has the kernel's features (checked above).
        unsafe { avx512::render_row(&row, rgb, depth) }
    }

    /// The columns of the image a bounding box covers.
    fn columns(&self, b: &BBox) -> std::ops::Range<usize> {
        let w = self.ray_x.len() as i64;
        let lo = b.i0.clamp(0, w) as usize;
        let hi = (b.i1 + 1).clamp(0, w) as usize;
        lo..hi.max(lo)
    }

    /// Pass 2 of [`Renderer::render_row`]: each object over the columns its bounding box covers.
    fn objects_pass(&self, job: &FrameJob<'_>, ji: i64, row_dir: Vec3, sc: &mut impl HitSink) {
        let o = job.pose.origin();
        let right = job.pose.right();
        let columns = |b: &BBox| self.columns(b);
        let dir = |i: usize| row_dir + right * self.ray_x[i];
        for s in job.spheres.iter().filter(|s| s.bbox.overlaps_row(ji)) {
            for i in columns(&s.bbox) {
                let d = dir(i);
                if let Some(t) = hit_sphere(s, d)
                    && (t as f32) < sc.nearest(i)
                {
                    sc.put(i, t, (o + d * t - s.center) * s.inv_radius, s.color);
                }
            }
        }
        if let Some(c) = job.cube.as_ref().filter(|c| c.bbox.overlaps_row(ji)) {
            for i in columns(&c.bbox) {
                if let Some((t, surface)) = hit_cube(c, dir(i))
                    && (t as f32) < sc.nearest(i)
                {
                    sc.put(i, t, surface.normal, surface.albedo);
                }
            }
        }
        if let Some(p) = job.platform.as_ref().filter(|p| p.bbox.overlaps_row(ji)) {
            for i in columns(&p.bbox) {
                if let Some((t, normal)) = hit_platform(p, o, dir(i))
                    && (t as f32) < sc.nearest(i)
                {
                    sc.put(i, t, normal, p.color);
                }
            }
        }
    }

    /// Renders row `j` in passes over the row: the walls for every pixel (straight-line f32
    /// code the compiler can vectorize), then each object only over the columns its bounding
    /// box covers, then shading, then noise and output.
    // The passes index several parallel arrays by column; iterator zips of seven slices would
    // obscure them.
    #[allow(clippy::needless_range_loop)]
    fn render_row_reference(
        &self,
        job: &FrameJob<'_>,
        j: usize,
        sc: &mut RowScratch,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) {
        let world = &self.world;
        let cam = world.camera_spec();
        let light = world.light();
        let room = world.room();
        let pose = &job.pose;
        let o = pose.origin();
        let w = self.ray_x.len();
        let row_dir = pose.down() * self.ray_y[j] + pose.forward();
        let right = pose.right();
        let f = |v: Vec3| [v.x as f32, v.y as f32, v.z as f32];
        let (rd, rt) = (f(row_dir), f(right));
        let xs = &self.ray_x32;

        // Pass 1: where each ray leaves the room box (the camera is inside it).
        let to_max = f(room.max - o);
        let to_min = f(o - room.min);
        let (wall, floor, ceiling) = (
            f32x3(room.wall_color),
            f32x3(room.floor_color),
            f32x3(room.ceiling_color),
        );
        for i in 0..w {
            let x = xs[i];
            let d = [rd[0] + rt[0] * x, rd[1] + rt[1] * x, rd[2] + rt[2] * x];
            let exit = |a: usize| {
                let num = if d[a] > 0.0 { to_max[a] } else { to_min[a] };
                num / d[a].abs()
            };
            let (tx, ty, tz) = (exit(0), exit(1), exit(2));
            let z_wall = tz <= tx && tz <= ty;
            let x_wall = !z_wall && tx <= ty;
            let y_wall = !z_wall && !x_wall;
            let inward = |a: usize| if d[a] > 0.0 { -1.0f32 } else { 1.0 };
            sc.t[i] = tx.min(ty).min(tz);
            sc.nx[i] = if x_wall { inward(0) } else { 0.0 };
            sc.ny[i] = if y_wall { inward(1) } else { 0.0 };
            sc.nz[i] = if z_wall { inward(2) } else { 0.0 };
            let albedo = if !z_wall {
                wall
            } else if d[2] < 0.0 {
                floor
            } else {
                ceiling
            };
            sc.r[i] = albedo[0];
            sc.g[i] = albedo[1];
            sc.b[i] = albedo[2];
        }

        // Pass 2: the objects, each over the columns of its bounding box (f64 geometry; the
        // same scalar code in both renderers).
        self.objects_pass(job, j as i64, row_dir, sc);

        // Pass 3: Lambertian + ambient shading; the albedo arrays become the pixel values.
        let to_light = f(light.position - o);
        let ambient = (light.ambient * job.brightness) as f32;
        let diffuse = (light.intensity * job.brightness) as f32;
        for i in 0..w {
            let x = xs[i];
            let t = sc.t[i];
            let l = [
                to_light[0] - t * (rd[0] + rt[0] * x),
                to_light[1] - t * (rd[1] + rt[1] * x),
                to_light[2] - t * (rd[2] + rt[2] * x),
            ];
            let ndl = sc.nx[i] * l[0] + sc.ny[i] * l[1] + sc.nz[i] * l[2];
            let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
            let shade = ambient + diffuse * (ndl / len).max(0.0);
            sc.r[i] *= shade;
            sc.g[i] *= shade;
            sc.b[i] *= shade;
        }

        // Pass 4: sensor noise (one hash per pixel gives four 12-bit table indices), output.
        let gauss = gauss_table();
        let rgb_std = cam.noise.rgb_std as f32;
        let depth_std = cam.noise.depth_std as f32;
        let noisy = rgb_std > 0.0 || depth_std > 0.0;
        let inv_scale = (1.0 / world.depth_scale()) as f32;
        let (min_range, max_range) = (cam.min_range as f32, cam.max_range as f32);
        let pixels = rgb
            .chunks_exact_mut(3)
            .zip(depth.chunks_exact_mut(2))
            .enumerate();
        for (i, (px, dz)) in pixels {
            // SplitMix64: the finalizer of the key plus the pixel's multiple of its gamma.
            let h = if noisy {
                mix64(
                    job.noise_key
                        .wrapping_add(((j * w + i) as u64).wrapping_mul(GAMMA)),
                )
            } else {
                0
            };
            let n = |c: u32| gauss[((h >> (12 * c)) & 0xfff) as usize];
            let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            px[0] = byte(sc.r[i] + rgb_std * n(0));
            px[1] = byte(sc.g[i] + rgb_std * n(1));
            px[2] = byte(sc.b[i] + rgb_std * n(2));
            let t = sc.t[i];
            let raw = if t < min_range || t > max_range {
                0u16
            } else {
                let z = t + depth_std * t * t * n(3);
                (z * inv_scale + 0.5).clamp(1.0, f32::from(u16::MAX)) as u16
            };
            dz.copy_from_slice(&raw.to_le_bytes());
        }
    }
}

/// The constants of one row (see [`Renderer::row_setup`]).
struct RowSetup {
    row_dir: Vec3,
    ray: RowRay,
    walls: Walls,
    lighting: Lighting,
    sensor: Sensor,
}

impl Sensor {
    /// Whether the sensor adds noise (without, every noise hash is 0).
    fn noisy(&self) -> bool {
        self.rgb_std > 0.0 || self.depth_std > 0.0
    }
}

/// The signature of a row renderer.
type RowFn = fn(&Renderer, &FrameJob<'_>, usize, &mut RowScratch, &mut [u8], &mut [u8]);

/// Rows per parallel task.
const ROW_BAND: usize = 16;

/// The camera-frame ray of column `i` of a row is `rd + rt * ray_x[i]` (world axes).
#[derive(Clone, Copy)]
struct RowRay {
    rd: [f32; 3],
    rt: [f32; 3],
}

/// The room box seen from the camera: distances to its far and near planes per axis, and the
/// albedos of walls, floor and ceiling.
struct Walls {
    to_max: [f32; 3],
    to_min: [f32; 3],
    wall: [f32; 3],
    floor: [f32; 3],
    ceiling: [f32; 3],
}

/// The light of one frame: direction vector from the camera, ambient and diffuse terms.
#[derive(Clone, Copy)]
struct Lighting {
    to_light: [f32; 3],
    ambient: f32,
    diffuse: f32,
}

/// Sensor noise and depth quantization of one frame.
#[derive(Clone, Copy)]
struct Sensor {
    rgb_std: f32,
    depth_std: f32,
    inv_scale: f32,
    min_range: f32,
    max_range: f32,
}

dispatch! {
    /// Pass 1: where each ray leaves the room box (the camera is inside it).
    fn background_pass / background_body(xs: &[f32], ray: RowRay, walls: &Walls, sc: &mut RowScratch)
}

#[inline(always)]
fn background_body(xs: &[f32], ray: RowRay, walls: &Walls, sc: &mut RowScratch) {
    let w = xs.len();
    let RowRay { rd, rt } = ray;
    let (to_max, to_min) = (walls.to_max, walls.to_min);
    let (t, nx, ny, nz) = (
        &mut sc.t[..w],
        &mut sc.nx[..w],
        &mut sc.ny[..w],
        &mut sc.nz[..w],
    );
    let (r, g, b) = (&mut sc.r[..w], &mut sc.g[..w], &mut sc.b[..w]);
    for i in 0..w {
        let x = xs[i];
        let d = [rd[0] + rt[0] * x, rd[1] + rt[1] * x, rd[2] + rt[2] * x];
        let exit = |a: usize| {
            let num = if d[a] > 0.0 { to_max[a] } else { to_min[a] };
            num / d[a].abs()
        };
        let (tx, ty, tz) = (exit(0), exit(1), exit(2));
        let z_wall = tz <= tx && tz <= ty;
        let x_wall = !z_wall && tx <= ty;
        let y_wall = !z_wall && !x_wall;
        let inward = |a: usize| if d[a] > 0.0 { -1.0f32 } else { 1.0 };
        t[i] = tx.min(ty).min(tz);
        nx[i] = if x_wall { inward(0) } else { 0.0 };
        ny[i] = if y_wall { inward(1) } else { 0.0 };
        nz[i] = if z_wall { inward(2) } else { 0.0 };
        let albedo = if !z_wall {
            walls.wall
        } else if d[2] < 0.0 {
            walls.floor
        } else {
            walls.ceiling
        };
        r[i] = albedo[0];
        g[i] = albedo[1];
        b[i] = albedo[2];
    }
}

dispatch! {
    /// Pass 3: Lambertian + ambient shading; the albedo arrays become the pixel values.
    fn shading_pass / shading_body(xs: &[f32], ray: RowRay, light: Lighting, sc: &mut RowScratch)
}

#[inline(always)]
fn shading_body(xs: &[f32], ray: RowRay, light: Lighting, sc: &mut RowScratch) {
    let w = xs.len();
    let RowRay { rd, rt } = ray;
    let to_light = light.to_light;
    let (t, nx, ny, nz) = (&sc.t[..w], &sc.nx[..w], &sc.ny[..w], &sc.nz[..w]);
    let (r, g, b) = (&mut sc.r[..w], &mut sc.g[..w], &mut sc.b[..w]);
    for i in 0..w {
        let x = xs[i];
        let t = t[i];
        let l = [
            to_light[0] - t * (rd[0] + rt[0] * x),
            to_light[1] - t * (rd[1] + rt[1] * x),
            to_light[2] - t * (rd[2] + rt[2] * x),
        ];
        let ndl = nx[i] * l[0] + ny[i] * l[1] + nz[i] * l[2];
        let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let shade = light.ambient + light.diffuse * (ndl / len).max(0.0);
        r[i] *= shade;
        g[i] *= shade;
        b[i] *= shade;
    }
}

dispatch! {
    /// Pass 5: noisy values (four 12-bit table indices per pixel hash), quantized.
    fn quantize_pass / quantize_body(gauss: &[f32; 4096], s: Sensor, sc: &mut RowScratch)
}

#[inline(always)]
fn quantize_body(gauss: &[f32; 4096], s: Sensor, sc: &mut RowScratch) {
    let w = sc.t.len();
    // The table look-ups first (scalar loads from a 16 KiB table), so the arithmetic below has
    // no gathers and vectorizes.
    {
        let hash = &sc.hash[..w];
        let noise = &mut sc.noise[..4 * w];
        for (h, n) in hash.iter().zip(noise.chunks_exact_mut(4)) {
            for (c, v) in n.iter_mut().enumerate() {
                *v = gauss[((h >> (12 * c)) & 0xfff) as usize];
            }
        }
    }
    let (t, r, g, b) = (&sc.t[..w], &sc.r[..w], &sc.g[..w], &sc.b[..w]);
    let noise = &sc.noise[..4 * w];
    let (qr, qg, qb) = (&mut sc.qr[..w], &mut sc.qg[..w], &mut sc.qb[..w]);
    let qdepth = &mut sc.qdepth[..w];
    // `clamp` and the saturating `as` casts written as `max`, `min` and a plain conversion of
    // a value known to be in range, which vectorize: the same results, NaN included (it
    // becomes 0 both ways).
    #[allow(clippy::manual_clamp)]
    let byte = |v: f32| {
        let q = v.max(0.0).min(1.0) * 255.0 + 0.5;
        // SAFETY: `q` lies in [0.5, 255.5] (`max` turns a NaN into 0).
        unsafe { q.to_int_unchecked::<i32>() as u8 }
    };
    for i in 0..w {
        let n = &noise[4 * i..4 * i + 4];
        qr[i] = byte(r[i] + s.rgb_std * n[0]);
        qg[i] = byte(g[i] + s.rgb_std * n[1]);
        qb[i] = byte(b[i] + s.rgb_std * n[2]);
        let t = t[i];
        let z = t + s.depth_std * t * t * n[3];
        let q = z * s.inv_scale + 0.5;
        let c = q.max(1.0).min(f32::from(u16::MAX));
        // SAFETY: `c` lies in [1, 65535] (`max` turns a NaN into 1).
        let raw = unsafe { c.to_int_unchecked::<i32>() as u16 };
        qdepth[i] = if t < s.min_range || t > s.max_range || q.is_nan() {
            0
        } else {
            raw
        };
    }
}

dispatch! {
    /// Pass 4: the sensor-noise hash of every pixel of a row, SplitMix64 of the frame's key
    /// plus the pixel index times its gamma (`base` is the row's first pixel times gamma).
    fn hash_pass / hash_body(key: u64, base: u64, sc: &mut RowScratch)
}

#[inline(always)]
fn hash_body(key: u64, base: u64, sc: &mut RowScratch) {
    let start = key.wrapping_add(base);
    for (i, h) in sc.hash.iter_mut().enumerate() {
        *h = mix64(start.wrapping_add((i as u64).wrapping_mul(GAMMA)));
    }
}

/// A colour as `f32`.
fn f32x3(c: [f64; 3]) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

/// Per-row working arrays: the nearest hit of each pixel's ray, its normal and colour.
struct RowScratch {
    t: Vec<f32>,
    nx: Vec<f32>,
    ny: Vec<f32>,
    nz: Vec<f32>,
    r: Vec<f32>,
    g: Vec<f32>,
    b: Vec<f32>,
    /// The sensor-noise hash of each pixel.
    hash: Vec<u64>,
    /// The four standard normal draws (R, G, B, depth) of each pixel.
    noise: Vec<f32>,
    /// Quantized output planes: R, G, B and raw depth.
    qr: Vec<u8>,
    qg: Vec<u8>,
    qb: Vec<u8>,
    qdepth: Vec<u16>,
    /// The objects' hits of the fused kernel.
    layer: Hits,
}

impl RowScratch {
    fn new(w: usize) -> RowScratch {
        let z = vec![0.0f32; w];
        RowScratch {
            t: z.clone(),
            nx: z.clone(),
            ny: z.clone(),
            nz: z.clone(),
            r: z.clone(),
            g: z.clone(),
            b: z,
            hash: vec![0; w],
            noise: vec![0.0; 4 * w],
            qr: vec![0; w],
            qg: vec![0; w],
            qb: vec![0; w],
            qdepth: vec![0; w],
            layer: Hits::new(w),
        }
    }

    /// Makes every array `w` long (a no-op when it already is).
    fn resize(&mut self, w: usize) {
        if self.t.len() != w {
            *self = RowScratch::new(w);
        }
    }
}

impl HitSink for RowScratch {
    fn nearest(&self, i: usize) -> f32 {
        self.t[i]
    }

    fn put(&mut self, i: usize, t: f64, normal: Vec3, albedo: [f64; 3]) {
        self.t[i] = t as f32;
        self.nx[i] = normal.x as f32;
        self.ny[i] = normal.y as f32;
        self.nz[i] = normal.z as f32;
        self.r[i] = albedo[0] as f32;
        self.g[i] = albedo[1] as f32;
        self.b[i] = albedo[2] as f32;
    }
}

/// Where the objects pass records a hit: the row's nearest hits so far.
trait HitSink {
    /// The distance of the nearest hit at column `i` so far.
    fn nearest(&self, i: usize) -> f32;
    /// Records a nearer hit at column `i` (as `f32`, as the row passes keep it).
    fn put(&mut self, i: usize, t: f64, normal: Vec3, albedo: [f64; 3]);
}

/// The objects' nearest hits along a row, for the fused kernel: distance, normal and albedo per
/// column, `t = +inf` where no object was hit.
struct Hits {
    t: Vec<f32>,
    nx: Vec<f32>,
    ny: Vec<f32>,
    nz: Vec<f32>,
    r: Vec<f32>,
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Hits {
    fn new(w: usize) -> Hits {
        let z = vec![0.0f32; w];
        Hits {
            t: z.clone(),
            nx: z.clone(),
            ny: z.clone(),
            nz: z.clone(),
            r: z.clone(),
            g: z.clone(),
            b: z,
        }
    }

    /// Whether every array holds at least `w` columns.
    #[cfg(target_arch = "x86_64")]
    fn covers(&self, w: usize) -> bool {
        [
            &self.t, &self.nx, &self.ny, &self.nz, &self.r, &self.g, &self.b,
        ]
        .iter()
        .all(|v| v.len() >= w)
    }
}

impl HitSink for Hits {
    fn nearest(&self, i: usize) -> f32 {
        self.t[i]
    }

    fn put(&mut self, i: usize, t: f64, normal: Vec3, albedo: [f64; 3]) {
        self.t[i] = t as f32;
        self.nx[i] = normal.x as f32;
        self.ny[i] = normal.y as f32;
        self.nz[i] = normal.z as f32;
        self.r[i] = albedo[0] as f32;
        self.g[i] = albedo[1] as f32;
        self.b[i] = albedo[2] as f32;
    }
}

thread_local! {
    /// Each rendering thread's working rows.
    static SCRATCH: std::cell::RefCell<RowScratch> = std::cell::RefCell::new(RowScratch::new(0));
}

/// Which implementation of the row loop renders a frame. All give the same bytes (tested).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKernel {
    /// The per-pixel loops the renderer was first written with (the tests' oracle).
    Reference,
    /// A loop per stage over the row (walls, objects, shading, noise hashes, quantization),
    /// vectorized by the compiler for AVX-512 or AVX2.
    Passes,
    /// One AVX-512 loop doing every stage for 16 pixels in registers (the objects' hits
    /// prepared per row); [`RowKernel::Passes`] on a CPU without AVX-512 F, BW, DQ and VL.
    Fused,
}

impl RowKernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> RowKernel {
        if fused_available() {
            RowKernel::Fused
        } else {
            RowKernel::Passes
        }
    }
}

/// Whether this CPU runs [`RowKernel::Fused`].
fn fused_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx512::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The 8 corners of the axis-aligned box `lo .. hi`.
fn corners(lo: Vec3, hi: Vec3) -> [Vec3; 8] {
    let mut out = [Vec3::zeros(); 8];
    for (n, c) in out.iter_mut().enumerate() {
        *c = Vec3::new(
            if n & 1 == 0 { lo.x } else { hi.x },
            if n & 2 == 0 { lo.y } else { hi.y },
            if n & 4 == 0 { lo.z } else { hi.z },
        );
    }
    out
}

/// The nearest positive hit of ray `o + t d` with a sphere (`o` is the camera origin the job
/// was built for).
fn hit_sphere(s: &SphereJob, d: Vec3) -> Option<f64> {
    let a = d.dot(&d);
    let b = d.dot(&s.oc);
    let disc = b * b - a * s.c_term;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t > 0.0).then_some(t)
}

/// The entry hit of ray `o + t d` with the cube, its face normal and colour (marker or body).
fn hit_cube(c: &CubeJob<'_>, d: Vec3) -> Option<(f64, Surface)> {
    let h = c.cube.size / 2.0;
    let ol = c.origin_local;
    let (sn, cs) = c.sin_cos_back;
    let dl = Vec3::new(cs * d.x - sn * d.y, sn * d.x + cs * d.y, d.z);
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut axis = 0usize;
    let mut sign = 0.0;
    for (a, (oa, da)) in [(ol.x, dl.x), (ol.y, dl.y), (ol.z, dl.z)]
        .into_iter()
        .enumerate()
    {
        if da == 0.0 {
            if oa.abs() > h {
                return None;
            }
            continue;
        }
        let t1 = (-h - oa) / da;
        let t2 = (h - oa) / da;
        let (lo, hi, s) = if t1 < t2 {
            (t1, t2, -1.0)
        } else {
            (t2, t1, 1.0)
        };
        if lo > t_near {
            t_near = lo;
            axis = a;
            sign = s;
        }
        t_far = t_far.min(hi);
    }
    if t_near > t_far || t_near <= 0.0 {
        return None;
    }
    let p = ol + dl * t_near;
    let (normal_local, face) = match (axis, sign > 0.0) {
        (0, false) => (Vec3::new(-1.0, 0.0, 0.0), Some(0)),
        (1, true) => (Vec3::new(0.0, 1.0, 0.0), Some(1)),
        (0, true) => (Vec3::new(1.0, 0.0, 0.0), Some(2)),
        (1, false) => (Vec3::new(0.0, -1.0, 0.0), Some(3)),
        (_, up) => (Vec3::new(0.0, 0.0, if up { 1.0 } else { -1.0 }), None),
    };
    let mut albedo = c.cube.color;
    if let Some(f) = face {
        let u = p.dot(&c.face_right[f]);
        let v = p.z;
        if let Some(m) = c.cube.faces[f].iter().find(|m: &&Marker| {
            let (du, dv) = (u - m.u, v - m.v);
            du * du + dv * dv <= m.radius * m.radius
        }) {
            albedo = m.color;
        }
    }
    Some((
        t_near,
        Surface {
            // Back to the world frame: rotate by +rotation.
            normal: Vec3::new(
                cs * normal_local.x + sn * normal_local.y,
                -sn * normal_local.x + cs * normal_local.y,
                normal_local.z,
            ),
            albedo,
        },
    ))
}

/// The nearest hit of ray `o + t d` with the platform cylinder (top cap or side), and its normal.
fn hit_platform(p: &PlatformJob, o: Vec3, d: Vec3) -> Option<(f64, Vec3)> {
    let (ox, oy) = (o.x - p.cx, o.y - p.cy);
    let r2 = p.radius * p.radius;
    let mut best: Option<(f64, Vec3)> = None;
    if d.z != 0.0 {
        let t = (p.top - o.z) / d.z;
        let (x, y) = (ox + t * d.x, oy + t * d.y);
        if t > 0.0 && x * x + y * y <= r2 {
            best = Some((t, Vec3::new(0.0, 0.0, 1.0)));
        }
    }
    let a = d.x * d.x + d.y * d.y;
    if a > 0.0 {
        let b = d.x * ox + d.y * oy;
        let c = ox * ox + oy * oy - r2;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            if t > 0.0 && z >= p.bottom && z <= p.top && best.is_none_or(|(tb, _)| t < tb) {
                let n = Vec3::new(ox + t * d.x, oy + t * d.y, 0.0) * (1.0 / p.radius);
                best = Some((t, n));
            }
        }
    }
    best
}

/// The SplitMix64 increment.
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64 finalizer.
#[inline(always)]
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(GAMMA);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Standard normal quantiles at `(i + 1/2) / 4096`, rescaled to unit variance: the sensor
/// noise draws a 12-bit index per value from the pixel's hash.
fn gauss_table() -> &'static [f32; 4096] {
    static TABLE: std::sync::OnceLock<[f32; 4096]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0.0; 4096];
        for (i, q) in t.iter_mut().enumerate() {
            let p = (i as f64 + 0.5) / 4096.0;
            // Bisection on the distribution function (monotone, accurate to 1e-7).
            let (mut lo, mut hi) = (-6.0f64, 6.0f64);
            for _ in 0..60 {
                let m = 0.5 * (lo + hi);
                if crate::truth::normal_cdf(m) < p {
                    lo = m
                } else {
                    hi = m
                }
            }
            *q = 0.5 * (lo + hi);
        }
        let var = t.iter().map(|x| x * x).sum::<f64>() / 4096.0;
        let scale = 1.0 / var.sqrt();
        t.map(|x| (x * scale) as f32)
    })
}

/// One frame of `world` at pose `theta`, cycle `k`, with a complete header (stamp `k`, no
/// action).
pub fn render_frame(world: &World, theta: f64, seed: u64, k: u64) -> (FrameHeader, Vec<u8>) {
    let renderer = Renderer::new(world);
    let mut header = renderer.format();
    header.stamp = Stamp::new(k);
    header.action = imsl_common::msg::NO_ACTION;
    let mut payload = vec![0u8; renderer.layout().len()];
    renderer.render_into(theta, seed, k, &mut header, &mut payload);
    (header, payload)
}

/// The pose `imsl render` shows: an action index or an explicit angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PoseArg {
    /// The noise-free commanded pose of an action bin.
    Action(usize),
    /// An explicit pose (radians).
    Theta(f64),
}

/// Renders one frame of `world` at `pose`, cycle `k`, and writes it as an 8-bit RGB PNG and,
/// if asked, a 16-bit depth PNG in millimetres. Returns the frame's header.
pub fn render_png(
    world: &World,
    pose: PoseArg,
    seed: u64,
    k: u64,
    rgb_path: &Path,
    depth_path: Option<&Path>,
) -> Result<FrameHeader, RenderError> {
    let (theta, action) = match pose {
        PoseArg::Action(index) => match world.actions().get(index) {
            Some(&t) => (t, index as u32),
            None => {
                return Err(RenderError::Action {
                    index,
                    world: world.name().to_string(),
                    count: world.actions().len(),
                });
            }
        },
        PoseArg::Theta(t) if t.is_finite() => (t, imsl_common::msg::NO_ACTION),
        PoseArg::Theta(t) => return Err(RenderError::Theta(t)),
    };
    let (mut header, payload) = render_frame(world, theta, seed, k);
    header.action = action;
    write_png(&header, &payload, rgb_path, depth_path)?;
    Ok(header)
}

/// Writes a frame as an 8-bit RGB PNG at `rgb_path` and, if given, its depth as a 16-bit
/// grayscale PNG (the raw depth units, millimetres for simulated frames) at `depth_path`.
pub fn write_png(
    header: &FrameHeader,
    payload: &[u8],
    rgb_path: &Path,
    depth_path: Option<&Path>,
) -> Result<(), RenderError> {
    let layout = header.layout();
    if payload.len() < layout.len() {
        return Err(RenderError::Payload {
            got: payload.len(),
            need: layout.len(),
            width: header.width,
            height: header.height,
        });
    }
    let (rgb, depth) = layout.split(payload);
    let write_err = |path: &Path, e: image::ImageError| RenderError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let img =
        image::RgbImage::from_raw(header.width, header.height, rgb.to_vec()).ok_or_else(|| {
            RenderError::Write {
                path: rgb_path.to_path_buf(),
                message: "bad image size".into(),
            }
        })?;
    img.save_with_format(rgb_path, image::ImageFormat::Png)
        .map_err(|e| write_err(rgb_path, e))?;
    if let Some(path) = depth_path {
        let values: Vec<u16> = depth
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        let img: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
            image::ImageBuffer::from_raw(header.width, header.height, values).ok_or_else(|| {
                RenderError::Write {
                    path: path.to_path_buf(),
                    message: "bad image size".into(),
                }
            })?;
        img.save_with_format(path, image::ImageFormat::Png)
            .map_err(|e| write_err(path, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::FrameRef;

    fn quiet(text: &str) -> World {
        // The same world without sensor noise.
        let t = text
            .replacen("rgb_std = 0.01", "rgb_std = 0.0", 1)
            .replacen("depth_std = 0.001", "depth_std = 0.0", 1);
        World::from_toml_str(&t).unwrap()
    }

    fn ball_world(extra: &str) -> String {
        let base = crate::world::ROOM_TOML;
        let cut = base.find("[[balls]]").unwrap();
        format!("{}{extra}", &base[..cut])
    }

    #[test]
    fn a_ball_projects_where_the_pinhole_model_says() {
        // One ball straight ahead of the camera at pan 0.
        let text = ball_world(
            "[[balls]]\nposition = [2.5, 0.3, 1.0]\nradius = 0.1\ncolor = [1.0, 0.1, 0.1]\n",
        );
        for (world, tol_mm) in [
            (quiet(&text), 1.0),
            (World::from_toml_str(&text).unwrap(), 25.0),
        ] {
            let (h, payload) = render_frame(&world, 0.0, 3, 0);
            let pose = world.camera_pose(0.0);
            let c = pose.to_camera(&Vec3::new(2.5, 0.3, 1.0));
            let uv = world.camera().project(&c).unwrap();
            let (u, v) = (uv.x, uv.y);
            let frame = FrameRef::new(&h, &payload);
            let (ui, vi) = (u.round() as u32, v.round() as u32);
            let px = frame.rgb_at(ui, vi);
            assert!(
                px[0] > 150 && px[1] < 80,
                "ball colour at its centre: {px:?}"
            );
            // Depth of the front surface along the pixel ray at the centre pixel.
            let m = world.camera();
            let ray = Vec3::new(
                (f64::from(ui) - m.cx) / m.fx,
                (f64::from(vi) - m.cy) / m.fy,
                1.0,
            );
            let (a, b, cc) = (ray.dot(&ray), ray.dot(&c), c.dot(&c) - 0.01);
            let z = (b - (b * b - a * cc).sqrt()) / a;
            let got = f64::from(frame.depth_raw(ui, vi));
            assert!(
                (got - z * 1000.0).abs() <= tol_mm,
                "depth {got} mm vs {} mm",
                z * 1000.0
            );
            // Pixels well outside the projected radius see the dark wall.
            let r_px = m.fx * 0.1 / c.z;
            let off = frame.rgb_at((u + 2.0 * r_px) as u32, vi);
            assert!(off.iter().all(|&x| x < 60), "background {off:?}");
            // The edge of the ball (where depth jumps to the far wall) lies at the projected
            // radius.
            let row: Vec<bool> = (0..m.width)
                .map(|i| f64::from(frame.depth_raw(i, vi)) < (c.z + 0.5) * 1000.0)
                .collect();
            let left = (0..ui).rev().find(|&i| !row[i as usize]).unwrap();
            let right = (ui..m.width).find(|&i| !row[i as usize]).unwrap();
            let width = f64::from(right - left - 1);
            assert!(
                (width - 2.0 * r_px).abs() <= 3.0,
                "ball width {width} px vs {}",
                2.0 * r_px
            );
        }
    }

    #[test]
    fn vectorized_rows_give_the_bytes_of_the_reference_rows() {
        let quiet_turntable =
            quiet(&crate::world::TURNTABLE_TOML.replacen("enabled = true", "enabled = false", 1));
        let worlds = [
            World::from_arg("room").unwrap(),
            World::from_arg("turntable").unwrap(),
            quiet(crate::world::ROOM_TOML),
            quiet_turntable,
        ];
        // An odd size: rows that are no multiple of 16 pixels, objects at the right edge.
        let odd = World::from_toml_str(
            &crate::world::ROOM_TOML
                .replacen("width = 320", "width = 333", 1)
                .replacen("height = 240", "height = 201", 1)
                .replacen("cx = 159.5", "cx = 171.0", 1),
        )
        .unwrap();
        let worlds = worlds.iter().chain([&odd]);
        for world in worlds {
            let r = Renderer::new(world);
            let mut fast = vec![0u8; r.layout().len()];
            let mut reference = fast.clone();
            let mut h = r.format();
            for (n, &theta) in world.actions().iter().enumerate() {
                let (theta, k) = (theta + 0.013 * n as f64, 3 * n as u64 + 1);
                r.render_into_reference(theta, 11, k, &mut h, &mut reference);
                for kernel in [RowKernel::Passes, RowKernel::Fused, RowKernel::best()] {
                    fast.fill(0);
                    r.render_into_with(kernel, theta, 11, k, &mut h, &mut fast);
                    let differ = fast.iter().zip(&reference).filter(|(a, b)| a != b).count();
                    assert_eq!(differ, 0, "{} at theta {theta}, {kernel:?}", world.name());
                }
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

        /// Any pose, seed and cycle: every kernel gives the reference's bytes.
        #[test]
        fn every_kernel_gives_the_reference_bytes_at_any_pose(
            theta in -3.2f64..3.2,
            seed in 0u64..1000,
            k in 0u64..1_000_000,
            turntable: bool,
        ) {
            let world = World::from_arg(if turntable { "turntable" } else { "room" }).unwrap();
            let r = Renderer::new(&world);
            let mut reference = vec![0u8; r.layout().len()];
            let mut fast = reference.clone();
            let mut h = r.format();
            r.render_into_reference(theta, seed, k, &mut h, &mut reference);
            for kernel in [RowKernel::Passes, RowKernel::Fused] {
                r.render_into_with(kernel, theta, seed, k, &mut h, &mut fast);
                proptest::prop_assert!(fast == reference, "{kernel:?}");
            }
        }
    }

    #[test]
    fn nearer_balls_occlude_farther_ones() {
        let text = ball_world(
            "[[balls]]\nposition = [3.0, 0.0, 1.2]\nradius = 0.35\ncolor = [0.1, 0.9, 0.1]\n\
             [[balls]]\nposition = [2.0, 0.0, 1.2]\nradius = 0.1\ncolor = [1.0, 0.1, 0.1]\n",
        );
        let world = quiet(&text);
        let (h, payload) = render_frame(&world, 0.0, 0, 0);
        let frame = FrameRef::new(&h, &payload);
        let pose = world.camera_pose(0.0);
        let c = pose.to_camera(&Vec3::new(2.0, 0.0, 1.2));
        let uv = world.camera().project(&c).unwrap();
        let (u, v) = (uv.x, uv.y);
        let (ui, vi) = (u.round() as u32, v.round() as u32);
        let px = frame.rgb_at(ui, vi);
        assert!(
            px[0] > 100 && px[0] > 4 * px[1],
            "the near red ball is in front: {px:?}"
        );
        let z = f64::from(frame.depth_raw(ui, vi));
        // Along the ray through the centre the front surface is at depth z_c - r z_c / |c|.
        let want = (c.z - 0.1 * c.z / c.norm()) * 1000.0;
        assert!((z - want).abs() < 2.0, "depth {z} vs {want}");
        // Beside the near ball the far green one shows.
        // (The near ball's radius is 0.05 fx px, the far one's 0.117 fx px.)
        let side = frame.rgb_at(ui + (0.085 * world.camera().fx).round() as u32, vi);
        assert!(
            side[1] > 100 && side[1] > 4 * side[0],
            "far ball beside: {side:?}"
        );
    }

    #[test]
    fn frames_are_deterministic_and_noise_depends_on_k() {
        let world = World::from_arg("room").unwrap();
        let r = Renderer::new(&world);
        let mut a = vec![0u8; r.layout().len()];
        let mut b = a.clone();
        let mut h = r.format();
        r.render_into(-0.3, 5, 7, &mut h, &mut a);
        assert_eq!(h.theta, -0.3);
        assert_eq!(h.width, 320);
        assert_eq!(h.depth_scale, 0.001);
        r.render_into(-0.3, 5, 7, &mut h, &mut b);
        assert!(a == b, "same seed and k give identical bytes");
        r.render_into(-0.3, 5, 8, &mut h, &mut b);
        let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        assert!(
            differ > a.len() / 10,
            "another k gives other noise ({differ} bytes differ)"
        );
        r.render_into(-0.3, 6, 7, &mut h, &mut b);
        assert!(a != b, "another seed gives other noise");
        // Without sensor noise, k does not matter in a world without scene noise.
        let q = Renderer::new(&quiet(crate::world::ROOM_TOML));
        q.render_into(-0.3, 5, 7, &mut h, &mut a);
        q.render_into(-0.3, 9, 8, &mut h, &mut b);
        assert!(a == b);
    }

    #[test]
    fn sensor_noise_has_the_configured_spread() {
        let world = World::from_arg("room").unwrap();
        let quiet_world = quiet(crate::world::ROOM_TOML);
        let (h, noisy) = render_frame(&world, -0.3, 1, 0);
        let (_, clean) = render_frame(&quiet_world, -0.3, 1, 0);
        let layout = h.layout();
        let (rn, dn) = layout.split(&noisy);
        let (rc, dc) = layout.split(&clean);
        // Colour: background pixels (no clipping) differ by rgb_std * 255 = 2.55 levels.
        let diffs: Vec<f64> = rn
            .iter()
            .zip(rc)
            .filter(|&(_, &c)| c > 10 && c < 245)
            .map(|(&n, &c)| f64::from(n) - f64::from(c))
            .collect();
        let sd = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
        assert!((sd - 2.55).abs() < 0.3, "rgb noise sd {sd} levels");
        // Depth: relative to depth_std * z^2.
        let mut ratio = Vec::new();
        for (n, c) in dn.chunks_exact(2).zip(dc.chunks_exact(2)) {
            let (n, c) = (
                u16::from_le_bytes([n[0], n[1]]),
                u16::from_le_bytes([c[0], c[1]]),
            );
            if c > 2000 {
                let z = f64::from(c) / 1000.0;
                ratio.push((f64::from(n) - f64::from(c)) / (z * z));
            }
        }
        let sd = (ratio.iter().map(|d| d * d).sum::<f64>() / ratio.len() as f64).sqrt();
        assert!((sd - 1.0).abs() < 0.15, "depth noise {sd} mm per m^2");
    }

    #[test]
    fn noise_table_is_standardized_and_symmetric() {
        let t: Vec<f64> = gauss_table().iter().map(|&x| f64::from(x)).collect();
        let mean = t.iter().sum::<f64>() / 4096.0;
        let var = t.iter().map(|x| x * x).sum::<f64>() / 4096.0;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-6,
            "mean {mean} var {var}"
        );
        for i in 0..2048 {
            assert!((t[i] + t[4095 - i]).abs() < 1e-5);
            assert!(t[i] < t[i + 1]);
        }
        // The median quantiles and the tails are where the normal puts them.
        assert!((t[2048] - 0.5 / 4096.0 * 2.5066).abs() < 1e-3);
        assert!((t[4095] - 3.6689).abs() < 1e-3, "largest {}", t[4095]);
        // Pixel hashes spread over the table: the noise of many pixels is standard normal.
        let xs: Vec<f64> = (0..100_000u64)
            .map(|i| t[(mix64(7u64.wrapping_add(i.wrapping_mul(GAMMA))) & 0xfff) as usize])
            .collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64;
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.02, "mean {m} var {v}");
    }

    #[test]
    fn depth_beyond_max_range_reads_zero() {
        let text = crate::world::ROOM_TOML.replacen("max_range = 8.0", "max_range = 3.0", 1);
        let world = World::from_toml_str(&text).unwrap();
        let (h, payload) = render_frame(&world, 0.0, 0, 0);
        let frame = FrameRef::new(&h, &payload);
        // The image centre looks at the far wall (about 4 m away).
        let (w, h) = (world.camera().width, world.camera().height);
        assert_eq!(frame.depth_raw(w / 2, h / 2), 0);
        // The floor seen at the bottom of the image is about 2.1 m away.
        let z = frame.depth_raw(w / 2, h - 1);
        assert!((2000..2200).contains(&z), "floor depth {z}");
    }

    #[test]
    fn turntable_scene_noise_switches_distractors_and_lighting() {
        let on = quiet(crate::world::TURNTABLE_TOML);
        let off_text =
            crate::world::TURNTABLE_TOML.replacen("enabled = true", "enabled = false", 1);
        let off = quiet(&off_text);
        let r_on = Renderer::new(&on);
        let r_off = Renderer::new(&off);
        // Noise off: no distractors, brightness 1, identical frames at every k.
        assert!(r_off.distractors(4).is_empty());
        let (_, f0) = render_frame(&off, 0.0, 4, 0);
        let (_, f1) = render_frame(&off, 0.0, 4, 137);
        assert!(f0 == f1);
        // Noise on: the brightness follows the time of day; distractors come and go.
        let b: Vec<f64> = (0..400).map(|k| r_on.conditions(4, k).brightness).collect();
        let (lo, hi) = b
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(lo < 0.75 && hi > 1.25, "brightness range {lo}..{hi}");
        assert_eq!(r_on.distractors(4).len(), 5);
        assert_ne!(
            r_on.distractors(4),
            r_on.distractors(5),
            "layouts are per run"
        );
        // A frame with a distractor shown differs from the noise-free frame in the background,
        // and a dark frame is darker on the cube.
        let k_shown = (0..100_000).find(|&k| r_on.conditions(4, k).distractors.iter().any(|&s| s));
        let k_shown = k_shown.expect("a distractor is shown at some point");
        let (h, with) = render_frame(&on, 0.0, 4, k_shown);
        let (_, without) = render_frame(&off, 0.0, 4, k_shown);
        let layout = h.layout();
        let bright = |p: &[u8]| layout.split(p).0.iter().map(|&x| u64::from(x)).sum::<u64>();
        let cond = r_on.conditions(4, k_shown);
        let expect_ratio = cond.brightness;
        let got_ratio = bright(&with) as f64 / bright(&without) as f64;
        assert!(with != without);
        // The distractors add light, the brightness scales it: the ratio is near brightness
        // or above it.
        assert!(
            got_ratio > expect_ratio * 0.97,
            "{got_ratio} vs {expect_ratio}"
        );
    }

    /// The built-in turntable with the distractors' `p_visible` and `dwell` replaced.
    fn turntable_distractors(p: f64, dwell: u64) -> World {
        let text: String = crate::world::TURNTABLE_TOML
            .lines()
            .filter(|l| !l.starts_with("dwell = "))
            .map(|l| {
                if l.starts_with("p_visible = ") {
                    format!("p_visible = {p:?}\ndwell = {dwell}\n")
                } else {
                    format!("{l}\n")
                }
            })
            .collect();
        World::from_toml_str(&text).expect("turntable with edited distractors")
    }

    /// Per distractor, the presence at cycles `0..n` of a run seeded with `seed`.
    fn presence(r: &Renderer, seed: u64, n: u64) -> Vec<Vec<bool>> {
        let rows: Vec<Vec<bool>> = (0..n).map(|k| r.conditions(seed, k).distractors).collect();
        let count = rows.first().map_or(0, Vec::len);
        (0..count)
            .map(|i| rows.iter().map(|row| row[i]).collect())
            .collect()
    }

    /// Mean length of the runs of `true` in `xs` (0 without any).
    fn mean_run(xs: &[bool]) -> f64 {
        let (mut runs, mut on, mut prev) = (0u64, 0u64, false);
        for &x in xs {
            if x && !prev {
                runs += 1;
            }
            on += u64::from(x);
            prev = x;
        }
        if runs == 0 {
            0.0
        } else {
            on as f64 / runs as f64
        }
    }

    #[test]
    fn distractor_presence_is_a_function_of_seed_and_cycle_alone() {
        let world = turntable_distractors(0.3, 50);
        let a = Renderer::new(&world);
        let b = Renderer::new(&world);
        let forward: Vec<FrameConditions> = (0..500).map(|k| a.conditions(9, k)).collect();
        // Another renderer (a restarted camera), cycles in reverse order: the same draws.
        for k in (0..500).rev() {
            assert_eq!(b.conditions(9, k), forward[k as usize], "cycle {k}");
        }
        // Far cycles do not overflow the block index.
        assert_eq!(a.conditions(9, u64::MAX), b.conditions(9, u64::MAX));
        // Other seeds give other schedules.
        assert_ne!(presence(&a, 9, 2000), presence(&a, 10, 2000));
    }

    #[test]
    fn distractors_come_in_episodes_with_the_configured_rate() {
        let n = 200_000;
        for (p, dwell) in [(0.05, 200), (0.3, 50), (0.25, 1)] {
            let r = Renderer::new(&turntable_distractors(p, dwell));
            let per = presence(&r, 3, n);
            assert_eq!(per.len(), 5);
            let frames: Vec<bool> = per.concat();
            let rate = frames.iter().filter(|&&x| x).count() as f64 / frames.len() as f64;
            // Blocks are the independent units: the rate's standard error is about
            // sqrt(p (1 - p) / blocks).
            let blocks = (5 * n / dwell) as f64;
            let se = (p * (1.0 - p) / blocks).sqrt();
            assert!(
                (rate - p).abs() < 4.0 * se + 1e-3,
                "p {p} dwell {dwell}: rate {rate}"
            );
            // Consecutive present blocks merge: a visible episode lasts dwell / (1 - p) cycles
            // on average.
            let runs: Vec<f64> = per.iter().map(|xs| mean_run(xs)).collect();
            let mean = runs.iter().sum::<f64>() / runs.len() as f64;
            let expect = dwell as f64 / (1.0 - p);
            assert!(
                (mean - expect).abs() < 0.2 * expect,
                "p {p} dwell {dwell}: episodes of {mean} cycles, expected {expect} ({runs:?})"
            );
            // Each distractor's block boundaries have their own phase: presence changes only
            // at cycles congruent to its phase modulo dwell.
            if dwell > 1 {
                let mut phases = Vec::new();
                for xs in &per {
                    let changes: Vec<u64> = (1..n)
                        .filter(|&k| xs[k as usize] != xs[k as usize - 1])
                        .collect();
                    assert!(!changes.is_empty(), "p {p} dwell {dwell}: never changes");
                    let phase = changes[0] % dwell;
                    assert!(changes.iter().all(|c| c % dwell == phase));
                    phases.push(phase);
                }
                phases.dedup();
                assert!(phases.len() > 1, "phases {phases:?}");
            }
        }
    }

    #[test]
    fn turntable_shows_the_facing_markers() {
        let world =
            quiet(&crate::world::TURNTABLE_TOML.replacen("enabled = true", "enabled = false", 1));
        let Scene::Turntable { cube, .. } = world.scene() else {
            panic!("not a turntable")
        };
        for &(theta, face) in &[
            (0.0, 0usize),
            (std::f64::consts::FRAC_PI_2, 1),
            (std::f64::consts::PI, 2),
        ] {
            let (h, payload) = render_frame(&world, theta, 0, 0);
            let frame = FrameRef::new(&h, &payload);
            let pose = world.camera_pose(theta);
            for m in &cube.faces[face] {
                let p = cube.marker_position(face, m, theta);
                let uv = pose.project(&world.camera(), &p).unwrap();
                let (u, v) = (uv.x, uv.y);
                let px = frame.rgb_at(u.round() as u32, v.round() as u32);
                let max = m.color.iter().cloned().fold(0.0, f64::max);
                let want = m.color.map(|c| c / max);
                let got_max = f64::from(*px.iter().max().unwrap());
                for c in 0..3 {
                    let got = f64::from(px[c]) / got_max;
                    assert!(
                        (got - want[c]).abs() < 0.1,
                        "face {face} marker colour {px:?} vs {:?}",
                        m.color
                    );
                }
                let depth = f64::from(frame.depth_raw(u.round() as u32, v.round() as u32)) / 1000.0;
                assert!(
                    (depth - pose.to_camera(&p).z).abs() < 0.01,
                    "marker depth {depth}"
                );
            }
        }
    }

    #[test]
    fn png_files_are_written_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("imsl-sim-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let world = World::from_arg("room").unwrap();
        let rgb = dir.join("f.png");
        let depth = dir.join("d.png");
        let h = render_png(&world, PoseArg::Action(5), 0, 0, &rgb, Some(&depth)).unwrap();
        assert_eq!(h.action, 5);
        assert!((h.theta - world.actions()[5]).abs() < 1e-15);
        let img = image::open(&rgb).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (320, 240));
        let d = image::open(&depth).unwrap();
        assert_eq!(d.color(), image::ColorType::L16);
        let (_, payload) = render_frame(&world, world.actions()[5], 0, 0);
        let frame = FrameRef::new(&h, &payload);
        assert_eq!(
            d.as_luma16().unwrap().get_pixel(100, 200).0[0],
            frame.depth_raw(100, 200)
        );
        let e = render_png(&world, PoseArg::Action(11), 0, 0, &rgb, None).unwrap_err();
        assert!(e.to_string().contains("0..11"), "{e}");
        let bad = dir.join("no-such-dir").join("f.png");
        let e = render_png(&world, PoseArg::Theta(0.0), 0, 0, &bad, None).unwrap_err();
        assert!(e.to_string().contains("no-such-dir"), "{e}");
        assert!(render_png(&world, PoseArg::Theta(f64::NAN), 0, 0, &rgb, None).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
