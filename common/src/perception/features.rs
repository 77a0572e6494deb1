//! Frame features: the LoG blobs of an RGB-D frame with their mean colour and 3D position, as
//! the `FeatureSet` message that feature extraction publishes.
//!
//! Per frame: an intensity image (the largest of R, G, B by default, so saturated colours of
//! any hue are bright; or `rgb2gray` luma), multi-scale LoG blobs ([`BlobDetector`]), a border
//! filter, then for each blob its mean colour and the back-projection of its median depth.

use super::blobs::{Blob, BlobDetector, BlobError, GrayF32, LogParams, LogSpec};
use crate::msg::{Feature, FeatureSet, FrameHeader, FrameRef, MAX_FEATURES};
use nalgebra::{Point2, Point3, Vector2};
use serde::{Deserialize, Serialize};

/// What went wrong with feature parameters or a frame.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    /// The blob parameters are invalid.
    #[error("feature parameter `log`: {0}")]
    Log(#[from] BlobError),
    /// A feature parameter is outside its valid range.
    #[error("invalid feature parameter `{name}` = {value}: expected {expected}")]
    InvalidParam {
        name: &'static str,
        value: String,
        expected: String,
    },
    /// The frame's header and planes do not agree, or its intrinsics are unusable.
    #[error("invalid frame (cycle {k}): {what}")]
    InvalidFrame { k: u64, what: String },
}

/// Which grayscale image blobs are detected on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Intensity {
    /// `max(R, G, B) / 255`: coloured objects of any hue stand out from a dark background.
    #[default]
    MaxChannel,
    /// scikit-image's `rgb2gray` (0.2125 R + 0.7154 G + 0.0721 B): blue is nearly invisible.
    Luma,
}

/// Parameters of feature extraction.
///
/// The defaults are for the imsl worlds: coloured balls of radius 8..40 px and coloured disc
/// markers on a dark background. Sigmas 3..30 (12, log-spaced, 23% apart) cover blobs of radius
/// 4..42 px (radius = sqrt(2) sigma). The threshold 0.15 detects a disc of contrast 0.25 or
/// more (a disc of contrast `c` peaks near `0.7 c` at its own scale) and stays above the
/// responses of background noise; the ridge responses along a ball's edge (about `0.24 c`)
/// lie inside the ball's own blob and are pruned by it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureParams {
    /// Blob detection.
    pub log: LogParams,
    /// The grayscale image blobs are detected on.
    pub intensity: Intensity,
    /// Blobs whose centre is closer than this to an image edge are dropped (pixels).
    pub border_px: u32,
    /// Colour is averaged over pixels within this fraction of the blob radius of its centre.
    pub colour_radius_frac: f64,
    /// Depth is the median over valid pixels within this fraction of the blob radius.
    pub depth_radius_frac: f64,
    /// At most this many features are kept, the strongest (at most `MAX_FEATURES`).
    pub max_features: usize,
}

impl Default for FeatureParams {
    fn default() -> Self {
        FeatureParams {
            log: LogParams {
                min_sigma: 3.0,
                max_sigma: 30.0,
                num_sigma: 12,
                threshold: 0.15,
                overlap: 0.5,
                log_scale: true,
                exclude_border: 0,
            },
            intensity: Intensity::MaxChannel,
            border_px: 48,
            colour_radius_frac: 0.5,
            depth_radius_frac: 0.5,
            max_features: MAX_FEATURES,
        }
    }
}

fn invalid(
    name: &'static str,
    value: impl std::fmt::Debug,
    expected: impl ToString,
) -> FeatureError {
    FeatureError::InvalidParam {
        name,
        // Debug, not Display: a float prints as 1e308, not with 309 digits.
        value: format!("{value:?}"),
        expected: expected.to_string(),
    }
}

impl FeatureParams {
    /// Checks every parameter.
    pub fn validate(self) -> Result<FeatureSpec, FeatureError> {
        for (name, v) in [
            ("colour_radius_frac", self.colour_radius_frac),
            ("depth_radius_frac", self.depth_radius_frac),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 2.0) {
                return Err(invalid(name, v, "a number in (0, 2]"));
            }
        }
        if !(1..=MAX_FEATURES).contains(&self.max_features) {
            return Err(invalid(
                "max_features",
                self.max_features,
                format!("an integer in [1, {MAX_FEATURES}]"),
            ));
        }
        let log = self.log.clone().validate()?;
        Ok(FeatureSpec { params: self, log })
    }
}

/// Validated feature parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureSpec {
    params: FeatureParams,
    log: LogSpec,
}

impl FeatureSpec {
    /// The parameters this spec was validated from.
    pub fn params(&self) -> &FeatureParams {
        &self.params
    }

    /// The validated blob parameters.
    pub fn log(&self) -> &LogSpec {
        &self.log
    }
}

/// Turns frames into feature sets; keeps its images and buffers across frames.
#[derive(Clone, Debug)]
pub struct FeatureExtractor {
    spec: FeatureSpec,
    detector: BlobDetector,
    gray: GrayF32,
    depths: Vec<u16>,
}

impl FeatureExtractor {
    /// An extractor for `spec`.
    pub fn new(spec: FeatureSpec) -> Self {
        // Strict maxima on the decimated levels: on rendered frames the blobs are the
        // reference's either way (tested), and the ridge tolerance would cost 30-50% more.
        let detector = BlobDetector::new(spec.log.clone()).with_ridge_tolerance(0.0);
        FeatureExtractor {
            spec,
            detector,
            gray: GrayF32::empty(),
            depths: Vec::new(),
        }
    }

    /// The spec this extractor was built with.
    pub fn spec(&self) -> &FeatureSpec {
        &self.spec
    }

    /// Writes the features of `frame` into `out`, in place: stamp, pose and action copied from
    /// the header; features in decreasing blob response (ties by `y`, `x`, sigma), unused
    /// entries zeroed, so equal frames give byte-identical messages.
    ///
    /// A blob at pixel `(x, y)` (pixel centres at integer coordinates) is kept iff
    /// `border_px <= x <= width - 1 - border_px` and likewise for `y`, i.e. its centre is at
    /// least `border_px` inside the image (whose edges lie at -0.5 and `width - 0.5`). Its colour
    /// is the mean RGB (each in [0, 1]) of the pixels within `colour_radius_frac * radius` of the
    /// centre (at least the centre pixel); its position is the back-projection
    /// `((x - cx) z / fx, (y - cy) z / fy, z)` of the median valid depth `z` (raw value times
    /// `depth_scale`, 0 meaning no reading) within `depth_radius_frac * radius`, or NaN if there
    /// is none. For a ball that is a point of its visible surface, not its centre.
    ///
    /// On error `out` is left unchanged.
    pub fn extract(&mut self, frame: &FrameRef, out: &mut FeatureSet) -> Result<(), FeatureError> {
        let hd = frame.header;
        let bad = |what: String| FeatureError::InvalidFrame {
            k: hd.stamp.k,
            what,
        };
        let (w, h) = (hd.width, hd.height);
        let pixels = w as usize * h as usize;
        if pixels == 0 {
            return Err(bad(format!("size {w}x{h}: expected at least 1x1")));
        }
        if frame.rgb.len() < 3 * pixels || frame.depth.len() < 2 * pixels {
            return Err(bad(format!(
                "{w}x{h} needs {} RGB and {} depth bytes, got {} and {}",
                3 * pixels,
                2 * pixels,
                frame.rgb.len(),
                frame.depth.len()
            )));
        }
        for (name, v) in [
            ("fx", hd.fx),
            ("fy", hd.fy),
            ("depth_scale", hd.depth_scale),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("{name} = {v}: expected a finite number > 0")));
            }
        }
        for (name, v) in [("cx", hd.cx), ("cy", hd.cy)] {
            if !v.is_finite() {
                return Err(bad(format!("{name} = {v}: expected a finite number")));
            }
        }
        let rgb = &frame.rgb[..3 * pixels];
        let converted = match self.spec.params.intensity {
            Intensity::MaxChannel => self.gray.set_max_channel_from_rgb8(rgb, w, h),
            Intensity::Luma => self.gray.set_luma_from_rgb8(rgb, w, h),
        };
        converted.map_err(|e| bad(e.to_string()))?;
        let blobs = self.detector.detect(&self.gray);

        let p = &self.spec.params;
        let b = p.border_px as f32;
        let inside = |blob: &&Blob| {
            blob.x >= b
                && blob.y >= b
                && blob.x <= (w - 1) as f32 - b
                && blob.y <= (h - 1) as f32 - b
        };
        let camera = Pinhole::of(hd);
        out.stamp = hd.stamp;
        out.theta = hd.theta;
        out.action = hd.action;
        let mut n = 0;
        for blob in blobs.iter().filter(inside).take(p.max_features) {
            let rgb = mean_colour(frame, blob, p.colour_radius_frac);
            let xyz = match median_depth(frame, blob, p.depth_radius_frac, &mut self.depths) {
                Some(raw) => {
                    let pixel = Point2::new(f64::from(blob.x), f64::from(blob.y));
                    let q = camera.back_project(pixel, raw * hd.depth_scale);
                    [q.x as f32, q.y as f32, q.z as f32]
                }
                None => [f32::NAN; 3],
            };
            out.features[n] = Feature {
                x: blob.x,
                y: blob.y,
                sigma: blob.sigma,
                response: blob.response,
                rgb,
                xyz,
            };
            n += 1;
        }
        out.count = n as u32;
        out.features[n..].fill(Feature::default());
        Ok(())
    }
}

/// A pinhole camera's intrinsics, in pixels.
struct Pinhole {
    focal: Vector2<f64>,
    centre: Point2<f64>,
}

impl Pinhole {
    fn of(hd: &FrameHeader) -> Self {
        Pinhole {
            focal: Vector2::new(hd.fx, hd.fy),
            centre: Point2::new(hd.cx, hd.cy),
        }
    }

    /// The camera-frame point at depth `z` seen at `pixel`: `((u - cx) z / fx, (v - cy) z / fy,
    /// z)` (x right, y down, z forward).
    fn back_project(&self, pixel: Point2<f64>, z: f64) -> Point3<f64> {
        let xy = ((pixel - self.centre) * z).component_div(&self.focal);
        Point3::new(xy.x, xy.y, z)
    }
}

/// The pixels within `frac * radius` of a blob's centre (always including the centre).
fn disc_pixels(frame: &FrameRef, blob: &Blob, frac: f64) -> impl Iterator<Item = (u32, u32)> {
    let (w, h) = (frame.header.width as i64, frame.header.height as i64);
    let r = frac * f64::from(blob.radius());
    let (cx, cy) = (blob.x as i64, blob.y as i64);
    let reach = r.floor() as i64;
    let r2 = r * r;
    (cy - reach..=cy + reach)
        .filter(move |&y| y >= 0 && y < h)
        .flat_map(move |y| {
            (cx - reach..=cx + reach)
                .filter(move |&x| {
                    x >= 0 && x < w && (((x - cx).pow(2) + (y - cy).pow(2)) as f64) <= r2
                })
                .map(move |x| (x as u32, y as u32))
        })
}

/// Mean RGB in [0, 1] over the blob's colour disc.
fn mean_colour(frame: &FrameRef, blob: &Blob, frac: f64) -> [f32; 3] {
    let mut sum = [0u64; 3];
    let mut count = 0u64;
    for (x, y) in disc_pixels(frame, blob, frac) {
        let c = frame.rgb_at(x, y);
        for (s, v) in sum.iter_mut().zip(c) {
            *s += u64::from(v);
        }
        count += 1;
    }
    sum.map(|s| (s as f64 / (255.0 * count.max(1) as f64)) as f32)
}

/// The median of the valid (non-zero) raw depths over the blob's depth disc; the mean of the
/// two middle values for an even count.
fn median_depth(frame: &FrameRef, blob: &Blob, frac: f64, buf: &mut Vec<u16>) -> Option<f64> {
    buf.clear();
    buf.extend(
        disc_pixels(frame, blob, frac)
            .map(|(x, y)| frame.depth_raw(x, y))
            .filter(|&d| d != 0),
    );
    let n = buf.len();
    if n == 0 {
        return None;
    }
    let (_, &mut upper, _) = buf.select_nth_unstable(n / 2);
    if n % 2 == 1 {
        return Some(f64::from(upper));
    }
    let lower = *buf[..n / 2].iter().max()?;
    Some((f64::from(lower) + f64::from(upper)) / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{FrameHeader, Stamp};

    /// A synthetic RGB-D frame: a dark, slightly textured background at 5 m, and shaded
    /// coloured balls drawn with their visible surface depth.
    struct Scene {
        header: FrameHeader,
        payload: Vec<u8>,
    }

    /// A ball to draw: centre pixel, radius (px), colour, depth of its nearest point (mm).
    #[derive(Clone, Copy)]
    struct Ball {
        u: f64,
        v: f64,
        r: f64,
        colour: [u8; 3],
        z_mm: u16,
    }

    impl Scene {
        fn new(w: u32, h: u32) -> Self {
            let header = FrameHeader {
                stamp: Stamp::new(17),
                width: w,
                height: h,
                fx: 525.0,
                fy: 520.0,
                cx: (w as f64 - 1.0) / 2.0,
                cy: (h as f64 - 1.0) / 2.0,
                depth_scale: 0.001,
                theta: 0.25,
                action: 3,
                _reserved: 0,
            };
            let mut payload = vec![0u8; header.layout().len()];
            let (rgb, depth) = header.layout().split_mut(&mut payload);
            for i in 0..(w * h) as usize {
                let t = ((i * 7919) % 13) as u8;
                rgb[3 * i..3 * i + 3].copy_from_slice(&[12 + t, 10 + t, 14 + t]);
                depth[2 * i..2 * i + 2].copy_from_slice(&5000u16.to_le_bytes());
            }
            Scene { header, payload }
        }

        /// Draws a Lambert-shaded ball (brightest at its centre, 60% at its rim) with the
        /// depth of a sphere whose nearest point is at `z_mm`.
        fn ball(&mut self, b: Ball) -> &mut Self {
            let (w, h) = (self.header.width, self.header.height);
            let (rgb, depth) = self.header.layout().split_mut(&mut self.payload);
            for y in 0..h {
                for x in 0..w {
                    let d2 = (x as f64 - b.u).powi(2) + (y as f64 - b.v).powi(2);
                    if d2 > b.r * b.r {
                        continue;
                    }
                    let cos = (1.0 - d2 / (b.r * b.r)).sqrt();
                    let i = (y * w + x) as usize;
                    for c in 0..3 {
                        rgb[3 * i + c] = (f64::from(b.colour[c]) * (0.6 + 0.4 * cos)).round() as u8;
                    }
                    // Sphere radius in mm at that depth: r px * z / f.
                    let rm = b.r * f64::from(b.z_mm) / 525.0;
                    let z = f64::from(b.z_mm) + rm * (1.0 - cos);
                    depth[2 * i..2 * i + 2].copy_from_slice(&(z.round() as u16).to_le_bytes());
                }
            }
            self
        }

        fn clear_depth(&mut self, keep: impl Fn(u32, u32) -> bool) -> &mut Self {
            let w = self.header.width;
            let (_, depth) = self.header.layout().split_mut(&mut self.payload);
            for i in 0..depth.len() / 2 {
                if !keep(i as u32 % w, i as u32 / w) {
                    depth[2 * i..2 * i + 2].copy_from_slice(&[0, 0]);
                }
            }
            self
        }

        fn extract(&self, params: FeatureParams) -> Result<Box<FeatureSet>, FeatureError> {
            let mut ex = FeatureExtractor::new(params.validate()?);
            let mut out = Box::<FeatureSet>::default();
            ex.extract(&FrameRef::new(&self.header, &self.payload), &mut out)?;
            Ok(out)
        }
    }

    fn near(fs: &FeatureSet, u: f64, v: f64) -> Option<&Feature> {
        fs.features()
            .iter()
            .find(|f| (f64::from(f.x) - u).abs() <= 1.0 && (f64::from(f.y) - v).abs() <= 1.0)
    }

    #[test]
    fn balls_give_position_colour_and_3d_position() {
        let balls = [
            Ball {
                u: 120.0,
                v: 110.0,
                r: 8.0,
                colour: [230, 30, 20],
                z_mm: 1500,
            },
            Ball {
                u: 300.3,
                v: 150.6,
                r: 20.0,
                colour: [20, 200, 40],
                z_mm: 2200,
            },
            Ball {
                u: 480.0,
                v: 300.0,
                r: 40.0,
                colour: [30, 60, 240],
                z_mm: 3000,
            },
        ];
        let mut scene = Scene::new(640, 480);
        for b in balls {
            scene.ball(b);
        }
        let fs = scene.extract(FeatureParams::default()).expect("valid");
        assert_eq!(fs.count, 3, "{:?}", fs.features());
        let hd = scene.header;
        for b in balls {
            let f = near(&fs, b.u, b.v)
                .unwrap_or_else(|| panic!("no feature at ({}, {}): {:?}", b.u, b.v, fs.features()));
            let want_sigma = b.r / std::f64::consts::SQRT_2;
            assert!(
                (f64::from(f.sigma) - want_sigma).abs() <= 0.2 * want_sigma,
                "sigma {} for r {}",
                f.sigma,
                b.r
            );
            // Mean colour over the inner half radius: shading 0.6 + 0.4 cos, cos near 1 there.
            for c in 0..3 {
                let want = f64::from(b.colour[c]) / 255.0 * 0.96;
                assert!(
                    (f64::from(f.rgb[c]) - want).abs() < 0.05,
                    "channel {c}: {} vs {want}",
                    f.rgb[c]
                );
            }
            // The median depth of the inner disc is the sphere's surface slightly behind its
            // nearest point; back-projection uses the blob's pixel.
            let z = f64::from(f.xyz[2]);
            let z0 = f64::from(b.z_mm) / 1000.0;
            assert!(z >= z0 && z < z0 * 1.03, "z {z} vs {z0}");
            let x = (f64::from(f.x) - hd.cx) * z / hd.fx;
            let y = (f64::from(f.y) - hd.cy) * z / hd.fy;
            assert!(
                (f64::from(f.xyz[0]) - x).abs() < 1e-5 && (f64::from(f.xyz[1]) - y).abs() < 1e-5
            );
            assert!((f64::from(f.xyz[0]) - (b.u - hd.cx) * z / hd.fx).abs() < z / hd.fx * 1.01);
        }
        // Header fields are copied, unused entries zeroed.
        assert_eq!(
            (fs.stamp, fs.theta, fs.action),
            (hd.stamp, hd.theta, hd.action)
        );
        assert!(fs.features[3..].iter().all(|f| *f == Feature::default()));
    }

    #[test]
    fn blobs_near_the_edges_are_dropped() {
        let b = 48.0;
        let mut scene = Scene::new(400, 300);
        let ball = |u, v| Ball {
            u,
            v,
            r: 12.0,
            colour: [220, 220, 40],
            z_mm: 2000,
        };
        scene
            .ball(ball(b - 3.0, 150.0))
            .ball(ball(b + 3.0, 60.0))
            .ball(ball(200.0, 299.0 - b + 3.0))
            .ball(ball(399.0 - b - 3.0, 200.0));
        let fs = scene.extract(FeatureParams::default()).expect("valid");
        assert!(near(&fs, b - 3.0, 150.0).is_none());
        assert!(near(&fs, b + 3.0, 60.0).is_some());
        assert!(near(&fs, 200.0, 299.0 - b + 3.0).is_none());
        assert!(near(&fs, 399.0 - b - 3.0, 200.0).is_some());
        // Exactly at the border distance a centre counts as inside.
        let mut scene = Scene::new(400, 300);
        scene.ball(ball(b, 150.0));
        let fs = scene.extract(FeatureParams::default()).expect("valid");
        assert!(
            near(&fs, b, 150.0).is_some_and(|f| f.x >= 48.0),
            "{:?}",
            fs.features()
        );
        let none = FeatureParams {
            border_px: 0,
            ..FeatureParams::default()
        };
        let mut scene = Scene::new(400, 300);
        scene.ball(ball(14.0, 150.0));
        let fs = scene.extract(none).expect("valid");
        assert!(near(&fs, 14.0, 150.0).is_some(), "{:?}", fs.features());
    }

    #[test]
    fn missing_depth_gives_nan_and_partial_depth_its_median() {
        let ball = Ball {
            u: 200.0,
            v: 150.0,
            r: 16.0,
            colour: [240, 120, 20],
            z_mm: 1800,
        };
        let mut scene = Scene::new(400, 300);
        scene.ball(ball).clear_depth(|_, _| false);
        let fs = scene.extract(FeatureParams::default()).expect("valid");
        let f = near(&fs, 200.0, 150.0).expect("the ball");
        assert!(f.xyz.iter().all(|v| v.is_nan()), "{:?}", f.xyz);
        // Only a few pixels right of the centre keep their depth: the median of those.
        let mut scene = Scene::new(400, 300);
        scene
            .ball(ball)
            .clear_depth(|x, y| y == 150 && (201..=203).contains(&x));
        let fs = scene.extract(FeatureParams::default()).expect("valid");
        let f = near(&fs, 200.0, 150.0).expect("the ball");
        let (_, depth) = scene.header.layout().split(&scene.payload);
        let raw = |x: usize| {
            u16::from_le_bytes([depth[2 * (150 * 400 + x)], depth[2 * (150 * 400 + x) + 1]])
        };
        assert_eq!(
            f.xyz[2],
            (f64::from(raw(202)) * 0.001) as f32,
            "{:?}",
            f.xyz
        );
    }

    #[test]
    fn max_channel_sees_blue_where_luma_does_not() {
        let mut scene = Scene::new(320, 240);
        scene.ball(Ball {
            u: 160.0,
            v: 120.0,
            r: 15.0,
            colour: [0, 0, 255],
            z_mm: 2000,
        });
        assert_eq!(
            scene
                .extract(FeatureParams::default())
                .expect("valid")
                .count,
            1
        );
        let luma = FeatureParams {
            intensity: Intensity::Luma,
            ..FeatureParams::default()
        };
        assert_eq!(scene.extract(luma).expect("valid").count, 0);
    }

    #[test]
    fn the_strongest_features_are_kept_in_order_and_deterministically() {
        let mut scene = Scene::new(640, 480);
        for (i, level) in [250u8, 120, 180, 90].into_iter().enumerate() {
            scene.ball(Ball {
                u: 100.0 + 140.0 * i as f64,
                v: 240.0,
                r: 14.0,
                colour: [level, level, 0],
                z_mm: 2000,
            });
        }
        let all = scene.extract(FeatureParams::default()).expect("valid");
        assert_eq!(all.count, 4);
        assert!(
            all.features()
                .windows(2)
                .all(|p| p[0].response >= p[1].response)
        );
        let two = scene
            .extract(FeatureParams {
                max_features: 2,
                ..FeatureParams::default()
            })
            .expect("valid");
        assert_eq!(two.features(), &all.features()[..2]);
        assert!(near(&two, 100.0, 240.0).is_some() && near(&two, 380.0, 240.0).is_some());
        // One extractor over several frames gives the same bytes as fresh ones.
        let mut ex = FeatureExtractor::new(FeatureParams::default().validate().expect("valid"));
        let mut out = Box::<FeatureSet>::default();
        let other = Scene::new(200, 100);
        ex.extract(&FrameRef::new(&other.header, &other.payload), &mut out)
            .expect("valid");
        ex.extract(&FrameRef::new(&scene.header, &scene.payload), &mut out)
            .expect("valid");
        assert_eq!(*out, *all);
    }

    #[test]
    fn bad_parameters_and_frames_are_errors() {
        let e = FeatureParams {
            colour_radius_frac: 0.0,
            ..FeatureParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(
            e.to_string().contains("`colour_radius_frac`") && e.to_string().contains("(0, 2]"),
            "{e}"
        );
        let e = FeatureParams {
            max_features: 300,
            ..FeatureParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(
            e.to_string().contains("`max_features`") && e.to_string().contains("256"),
            "{e}"
        );
        let bad_log = FeatureParams {
            log: LogParams {
                threshold: -1.0,
                ..LogParams::default()
            },
            ..FeatureParams::default()
        };
        let e = bad_log.validate().unwrap_err().to_string();
        assert!(e.contains("`log`") && e.contains("`threshold`"), "{e}");
        let p: FeatureParams =
            serde_json::from_str(r#"{"intensity": "luma", "border_px": 10}"#).expect("parses");
        assert_eq!(
            (p.intensity, p.border_px, p.log.threshold),
            (Intensity::Luma, 10, 0.15)
        );

        let scene = Scene::new(64, 48);
        let mut ex = FeatureExtractor::new(FeatureParams::default().validate().expect("valid"));
        let mut out = Box::<FeatureSet>::default();
        let short = FrameRef {
            header: &scene.header,
            rgb: &scene.payload[..100],
            depth: &scene.payload[..100],
        };
        let e = ex.extract(&short, &mut out).unwrap_err().to_string();
        assert!(e.contains("cycle 17") && e.contains("9216 RGB"), "{e}");
        let mut header = scene.header;
        header.fx = 0.0;
        let e = ex
            .extract(&FrameRef::new(&header, &scene.payload), &mut out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("fx = 0"), "{e}");
        assert_eq!(out.count, 0);
    }
}
