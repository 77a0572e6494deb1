//! The message definitions of an imsl recording (ROS 2 `.msg` text, as MCAP `ros2msg` schemas)
//! and their CDR encoders and decoders: `sensor_msgs/msg/Image` and `sensor_msgs/msg/CameraInfo`
//! for the camera, `imsl_msgs/msg/*` for imsl's own messages (field for field the structs of
//! `imsl_common::msg`, so a recording is lossless).

use super::cdr::{CdrError, CdrReader, CdrWriter};
use imsl_common::msg::{
    ActuatorState, Belief, Command, Feature, FeatureSet, FrameHeader, MAX_ASPECTS, MAX_FEATURES,
    Stamp,
};

const SEPARATOR: &str =
    "================================================================================\n";

const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const STAMP: &str = "MSG: imsl_msgs/Stamp\n\
    # Control cycle k, publisher clock (0 without a clock), protocol version, flag bits\n\
    # (1 fault, 2 done, 4 new aspect).\n\
    uint64 k\nuint64 t_ns\nuint32 version\nuint32 flags\n";

/// A schema: its name and its `ros2msg` text (the message, then its dependencies).
pub struct SchemaDef {
    pub name: &'static str,
    pub text: String,
}

fn with_deps(main: &str, deps: &[&str]) -> String {
    let mut s = main.to_string();
    for d in deps {
        s.push_str(SEPARATOR);
        s.push_str(d);
    }
    s
}

/// `sensor_msgs/msg/Image`.
pub fn image_schema() -> SchemaDef {
    SchemaDef {
        name: "sensor_msgs/msg/Image",
        text: with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
             uint8 is_bigendian\nuint32 step\nuint8[] data\n",
            &[HEADER, TIME],
        ),
    }
}

/// `sensor_msgs/msg/CameraInfo`.
pub fn camera_info_schema() -> SchemaDef {
    SchemaDef {
        name: "sensor_msgs/msg/CameraInfo",
        text: with_deps(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
             float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n\
             uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
            &[
                HEADER,
                TIME,
                "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\n\
                 uint32 height\nuint32 width\nbool do_rectify\n",
            ],
        ),
    }
}

/// `imsl_msgs/msg/ActuatorState`.
pub fn actuator_state_schema() -> SchemaDef {
    SchemaDef {
        name: "imsl_msgs/msg/ActuatorState",
        text: with_deps(
            "# The pose reached after command k-1 (radians), the commanded pose, the action index\n\
             # of command k-1 (4294967295 at cycle 0) and the fault code (0 none, 1 timeout,\n\
             # 2 limit, 3 disconnected, 4 device).\n\
             imsl_msgs/Stamp stamp\nfloat64 theta\nfloat64 commanded_theta\nuint32 action\n\
             uint32 fault\n",
            &[STAMP],
        ),
    }
}

/// `imsl_msgs/msg/FrameInfo`: the frame header of `imsl_common::msg::FrameHeader`.
pub fn frame_info_schema() -> SchemaDef {
    SchemaDef {
        name: "imsl_msgs/msg/FrameInfo",
        text: with_deps(
            "# The RGB-D frame of cycle k: size, pinhole intrinsics (pixels), metres per depth unit,\n\
             # the pose the actuator reported and the action that led there. The pixels are on\n\
             # the colour and depth image topics.\n\
             imsl_msgs/Stamp stamp\nuint32 width\nuint32 height\nfloat64 fx\nfloat64 fy\n\
             float64 cx\nfloat64 cy\nfloat64 depth_scale\nfloat64 theta\nuint32 action\n",
            &[STAMP],
        ),
    }
}

/// `imsl_msgs/msg/FeatureSet`.
pub fn feature_set_schema() -> SchemaDef {
    SchemaDef {
        name: "imsl_msgs/msg/FeatureSet",
        text: with_deps(
            "imsl_msgs/Stamp stamp\nfloat64 theta\nuint32 action\nimsl_msgs/Feature[] features\n",
            &[
                STAMP,
                "MSG: imsl_msgs/Feature\n\
                 # A LoG blob: image position (pixels), scale, response, mean colour in [0, 1],\n\
                 # camera-frame position (metres, NaN without depth).\n\
                 float32 x\nfloat32 y\nfloat32 sigma\nfloat32 response\nfloat32[3] rgb\n\
                 float32[3] xyz\n",
            ],
        ),
    }
}

/// `imsl_msgs/msg/Belief`.
pub fn belief_schema() -> SchemaDef {
    SchemaDef {
        name: "imsl_msgs/msg/Belief",
        text: with_deps(
            "# P(aspect | observation k) over the aspects known so far.\n\
             imsl_msgs/Stamp stamp\nfloat64 theta\nuint32 action\nfloat64[] probs\n",
            &[STAMP],
        ),
    }
}

/// `imsl_msgs/msg/Command`.
pub fn command_schema() -> SchemaDef {
    SchemaDef {
        name: "imsl_msgs/msg/Command",
        text: with_deps(
            "# Command k (action index and its angle, radians) and the learner's progress.\n\
             imsl_msgs/Stamp stamp\nuint32 action\nuint32 aspects\nfloat64 theta\nfloat64 m1\n\
             float64 m2_min\nfloat64 m2_median\nfloat64 m2_max\n",
            &[STAMP],
        ),
    }
}

fn put_stamp(w: &mut CdrWriter, s: &Stamp) {
    w.u64(s.k);
    w.u64(s.t_ns);
    w.u32(s.version);
    w.u32(s.flags);
}

fn get_stamp(r: &mut CdrReader) -> Result<Stamp, CdrError> {
    Ok(Stamp {
        k: r.u64("stamp.k")?,
        t_ns: r.u64("stamp.t_ns")?,
        version: r.u32("stamp.version")?,
        flags: r.u32("stamp.flags")?,
    })
}

/// A ROS time from nanoseconds since the epoch.
fn put_time(w: &mut CdrWriter, ns: u64) {
    let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
    w.i32(sec);
    w.u32((ns % 1_000_000_000) as u32);
}

fn put_header(w: &mut CdrWriter, ns: u64, frame_id: &str) {
    put_time(w, ns);
    w.string(frame_id);
}

fn skip_header(r: &mut CdrReader) -> Result<(), CdrError> {
    r.i32("header.stamp.sec")?;
    r.u32("header.stamp.nanosec")?;
    r.string("header.frame_id")?;
    Ok(())
}

/// Image encodings of the two planes.
pub const RGB8: &str = "rgb8";
pub const DEPTH16: &str = "16UC1";

/// Encodes a `sensor_msgs/msg/Image` of `width x height` pixels with `channels_bytes` bytes per
/// pixel, little endian.
pub fn encode_image(
    ns: u64,
    frame_id: &str,
    width: u32,
    height: u32,
    encoding: &str,
    bytes_per_pixel: u32,
    data: &[u8],
) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(data.len() + 64);
    put_header(&mut w, ns, frame_id);
    w.u32(height);
    w.u32(width);
    w.string(encoding);
    w.u8(0);
    w.u32(width * bytes_per_pixel);
    w.bytes(data);
    w.finish()
}

/// A decoded image, borrowing its pixels.
#[derive(Debug)]
pub struct ImageRef<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub data: &'a [u8],
}

/// Decodes a `sensor_msgs/msg/Image` whose rows are packed (`step = width * bytes_per_pixel`),
/// little endian, of encoding `expected`.
pub fn decode_image<'a>(
    payload: &'a [u8],
    expected: &str,
    bytes_per_pixel: u32,
) -> Result<ImageRef<'a>, CdrError> {
    let mut r = CdrReader::new(payload)?;
    skip_header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let big = r.u8("is_bigendian")?;
    let step = r.u32("step")?;
    let data = r.bytes("data")?;
    let invalid = |reason: String| CdrError::Invalid {
        what: "image",
        reason,
    };
    if encoding != expected {
        return Err(invalid(format!(
            "encoding '{encoding}', expected '{expected}'"
        )));
    }
    if big != 0 && bytes_per_pixel > 1 {
        return Err(invalid("big-endian pixels, expected little endian".into()));
    }
    let row = width as u64 * bytes_per_pixel as u64;
    if step as u64 != row || data.len() as u64 != row * height as u64 {
        return Err(invalid(format!(
            "{width}x{height} {encoding} with step {step} and {} bytes, expected packed rows of {row} bytes",
            data.len()
        )));
    }
    Ok(ImageRef {
        width,
        height,
        encoding,
        data,
    })
}

/// Encodes the `sensor_msgs/msg/CameraInfo` of a frame (pinhole, no distortion).
pub fn encode_camera_info(ns: u64, frame_id: &str, h: &FrameHeader) -> Vec<u8> {
    let mut w = CdrWriter::new();
    put_header(&mut w, ns, frame_id);
    w.u32(h.height);
    w.u32(h.width);
    w.string("plumb_bob");
    w.f64_seq(&[0.0; 5]);
    for v in [h.fx, 0.0, h.cx, 0.0, h.fy, h.cy, 0.0, 0.0, 1.0] {
        w.f64(v);
    }
    for v in [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] {
        w.f64(v);
    }
    for v in [
        h.fx, 0.0, h.cx, 0.0, 0.0, h.fy, h.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ] {
        w.f64(v);
    }
    w.u32(0);
    w.u32(0);
    for _ in 0..4 {
        w.u32(0);
    }
    w.bool(false);
    w.finish()
}

/// Intrinsics read back from a `sensor_msgs/msg/CameraInfo`: width, height, fx, fy, cx, cy.
pub fn decode_camera_info(payload: &[u8]) -> Result<(u32, u32, [f64; 4]), CdrError> {
    let mut r = CdrReader::new(payload)?;
    skip_header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    r.string("distortion_model")?;
    r.f64_seq("d")?;
    let mut k = [0.0; 9];
    for v in &mut k {
        *v = r.f64("k")?;
    }
    Ok((width, height, [k[0], k[4], k[2], k[5]]))
}

pub fn encode_actuator_state(s: &ActuatorState) -> Vec<u8> {
    let mut w = CdrWriter::new();
    put_stamp(&mut w, &s.stamp);
    w.f64(s.theta);
    w.f64(s.commanded_theta);
    w.u32(s.action);
    w.u32(s.fault);
    w.finish()
}

pub fn decode_actuator_state(payload: &[u8]) -> Result<ActuatorState, CdrError> {
    let mut r = CdrReader::new(payload)?;
    Ok(ActuatorState {
        stamp: get_stamp(&mut r)?,
        theta: r.f64("theta")?,
        commanded_theta: r.f64("commanded_theta")?,
        action: r.u32("action")?,
        fault: r.u32("fault")?,
    })
}

pub fn encode_frame_info(h: &FrameHeader) -> Vec<u8> {
    let mut w = CdrWriter::new();
    put_stamp(&mut w, &h.stamp);
    w.u32(h.width);
    w.u32(h.height);
    for v in [h.fx, h.fy, h.cx, h.cy, h.depth_scale, h.theta] {
        w.f64(v);
    }
    w.u32(h.action);
    w.finish()
}

pub fn decode_frame_info(payload: &[u8]) -> Result<FrameHeader, CdrError> {
    let mut r = CdrReader::new(payload)?;
    Ok(FrameHeader {
        stamp: get_stamp(&mut r)?,
        width: r.u32("width")?,
        height: r.u32("height")?,
        fx: r.f64("fx")?,
        fy: r.f64("fy")?,
        cx: r.f64("cx")?,
        cy: r.f64("cy")?,
        depth_scale: r.f64("depth_scale")?,
        theta: r.f64("theta")?,
        action: r.u32("action")?,
        _reserved: 0,
    })
}

pub fn encode_feature_set(f: &FeatureSet) -> Vec<u8> {
    let features = f.features();
    let mut w = CdrWriter::with_capacity(48 + features.len() * 40);
    put_stamp(&mut w, &f.stamp);
    w.f64(f.theta);
    w.u32(f.action);
    w.len(features.len());
    for ft in features {
        for v in [ft.x, ft.y, ft.sigma, ft.response] {
            w.f32(v);
        }
        for v in ft.rgb.into_iter().chain(ft.xyz) {
            w.f32(v);
        }
    }
    w.finish()
}

pub fn decode_feature_set(payload: &[u8]) -> Result<Box<FeatureSet>, CdrError> {
    let mut r = CdrReader::new(payload)?;
    let mut f = Box::<FeatureSet>::default();
    f.stamp = get_stamp(&mut r)?;
    f.theta = r.f64("theta")?;
    f.action = r.u32("action")?;
    let n = r.len("features", 40)?;
    if n > MAX_FEATURES {
        return Err(CdrError::Invalid {
            what: "features",
            reason: format!("{n} features, at most {MAX_FEATURES} fit a FeatureSet"),
        });
    }
    for ft in &mut f.features[..n] {
        let mut v = [0f32; 10];
        for x in &mut v {
            *x = r.f32("feature")?;
        }
        *ft = Feature {
            x: v[0],
            y: v[1],
            sigma: v[2],
            response: v[3],
            rgb: [v[4], v[5], v[6]],
            xyz: [v[7], v[8], v[9]],
        };
    }
    f.count = n as u32;
    Ok(f)
}

pub fn encode_belief(b: &Belief) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(48 + b.probs().len() * 8);
    put_stamp(&mut w, &b.stamp);
    w.f64(b.theta);
    w.u32(b.action);
    w.f64_seq(b.probs());
    w.finish()
}

pub fn decode_belief(payload: &[u8]) -> Result<Box<Belief>, CdrError> {
    let mut r = CdrReader::new(payload)?;
    let mut b = Box::<Belief>::default();
    b.stamp = get_stamp(&mut r)?;
    b.theta = r.f64("theta")?;
    b.action = r.u32("action")?;
    let probs = r.f64_seq("probs")?;
    if probs.len() > MAX_ASPECTS {
        return Err(CdrError::Invalid {
            what: "probs",
            reason: format!(
                "{} aspects, at most {MAX_ASPECTS} fit a Belief",
                probs.len()
            ),
        });
    }
    b.probs[..probs.len()].copy_from_slice(&probs);
    b.count = probs.len() as u32;
    Ok(b)
}

pub fn encode_command(c: &Command) -> Vec<u8> {
    let mut w = CdrWriter::new();
    put_stamp(&mut w, &c.stamp);
    w.u32(c.action);
    w.u32(c.aspects);
    for v in [c.theta, c.m1, c.m2_min, c.m2_median, c.m2_max] {
        w.f64(v);
    }
    w.finish()
}

pub fn decode_command(payload: &[u8]) -> Result<Command, CdrError> {
    let mut r = CdrReader::new(payload)?;
    Ok(Command {
        stamp: get_stamp(&mut r)?,
        action: r.u32("action")?,
        aspects: r.u32("aspects")?,
        theta: r.f64("theta")?,
        m1: r.f64("m1")?,
        m2_min: r.f64("m2_min")?,
        m2_median: r.f64("m2_median")?,
        m2_max: r.f64("m2_max")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::NO_ACTION;

    fn stamp(k: u64) -> Stamp {
        Stamp {
            k,
            t_ns: 77,
            version: 1,
            flags: 5,
        }
    }

    #[test]
    fn imsl_messages_round_trip_bit_for_bit() {
        let s = ActuatorState {
            stamp: stamp(3),
            theta: -0.25,
            commanded_theta: f64::NAN,
            action: NO_ACTION,
            fault: 2,
        };
        let back = decode_actuator_state(&encode_actuator_state(&s)).unwrap();
        assert_eq!(back.stamp, s.stamp);
        assert_eq!(back.commanded_theta.to_bits(), s.commanded_theta.to_bits());
        assert_eq!((back.theta, back.action, back.fault), (-0.25, NO_ACTION, 2));

        let h = FrameHeader {
            stamp: stamp(4),
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 524.5,
            cx: 319.5,
            cy: 239.5,
            depth_scale: 0.001,
            theta: 0.1,
            action: 7,
            _reserved: 0,
        };
        assert_eq!(decode_frame_info(&encode_frame_info(&h)).unwrap(), h);

        let mut f = Box::<FeatureSet>::default();
        f.stamp = stamp(5);
        f.count = 2;
        f.features[1] = Feature {
            x: 1.0,
            y: 2.0,
            sigma: 3.0,
            response: 0.5,
            rgb: [0.1, 0.2, 0.3],
            xyz: [f32::NAN, 1.0, 2.0],
        };
        let back = decode_feature_set(&encode_feature_set(&f)).unwrap();
        assert_eq!(back.count, 2);
        assert_eq!(back.features[1].xyz[0].to_bits(), f32::NAN.to_bits());
        assert_eq!(back.features[1].rgb, f.features[1].rgb);

        let mut b = Box::<Belief>::default();
        b.stamp = stamp(6);
        b.count = 3;
        b.probs[..3].copy_from_slice(&[0.2, 0.3, 0.5]);
        assert_eq!(decode_belief(&encode_belief(&b)).unwrap(), b);

        let c = Command {
            stamp: stamp(7),
            action: 3,
            aspects: 2,
            theta: 0.3,
            m1: 0.01,
            m2_min: 0.0,
            m2_median: 0.1,
            m2_max: 0.2,
        };
        assert_eq!(decode_command(&encode_command(&c)).unwrap(), c);
    }

    #[test]
    fn images_and_camera_info_decode_and_check_their_layout() {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| i as u8).collect();
        let msg = encode_image(1_500_000_000, "camera", 4, 3, RGB8, 3, &rgb);
        let img = decode_image(&msg, RGB8, 3).unwrap();
        assert_eq!((img.width, img.height, img.data), (4, 3, &rgb[..]));
        let e = decode_image(&msg, DEPTH16, 2).unwrap_err();
        assert!(e.to_string().contains("expected '16UC1'"), "{e}");
        let short = encode_image(0, "camera", 4, 3, RGB8, 3, &rgb[..30]);
        let e = decode_image(&short, RGB8, 3).unwrap_err();
        assert!(e.to_string().contains("packed rows"), "{e}");

        let h = FrameHeader {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 526.0,
            cx: 319.5,
            cy: 239.5,
            ..Default::default()
        };
        let (w, ht, k) = decode_camera_info(&encode_camera_info(0, "camera", &h)).unwrap();
        assert_eq!((w, ht, k), (640, 480, [525.0, 526.0, 319.5, 239.5]));
    }

    #[test]
    fn schemas_name_their_dependencies() {
        let img = image_schema();
        assert!(img.text.contains("MSG: std_msgs/Header"));
        assert!(img.text.contains("MSG: builtin_interfaces/Time"));
        for s in [
            actuator_state_schema(),
            frame_info_schema(),
            feature_set_schema(),
            belief_schema(),
            command_schema(),
        ] {
            assert!(s.name.starts_with("imsl_msgs/msg/"));
            assert!(s.text.contains("MSG: imsl_msgs/Stamp"), "{}", s.name);
        }
        assert!(
            feature_set_schema()
                .text
                .contains("MSG: imsl_msgs/Feature\n")
        );
    }
}
