//! The freenect camera against Debian's libfreenect and its fakenect replay library: "no
//! device" on a machine without a Kinect, and frames of a dump rendered by the simulator
//! arriving through the driver into feature extraction. Needs the Debian package
//! libfreenect0.5 (fails, does not skip, without it).

#![cfg(feature = "freenect")]

use imsl_common::driver::{CameraDriver, DriverSpec};
use imsl_common::msg::{Fault, FeatureSet, FrameHeader, FrameRef};
use imsl_common::perception::features::{FeatureExtractor, FeatureParams};
use imsl_hw::camera::freenect::FreenectCamera;
use imsl_hw::camera::kinect;
use imsl_sim::drivers::SimCamera;
use imsl_sim::world::World;

const FAKENECT: &str = "/usr/lib/x86_64-linux-gnu/fakenect/libfreenect.so.0.5";

fn render(camera: &mut SimCamera, k: u64, theta: f64) -> (FrameHeader, Vec<u8>) {
    let mut header = camera.format();
    let mut payload = vec![0u8; header.layout().len()];
    camera
        .capture(k, theta, &mut header, &mut payload)
        .expect("render");
    (header, payload)
}

fn features(extractor: &mut FeatureExtractor, header: &FrameHeader, payload: &[u8]) -> FeatureSet {
    let mut out = FeatureSet::default();
    extractor
        .extract(&FrameRef::new(header, payload), &mut out)
        .expect("features");
    out
}

/// One test, so the environment it sets is not read concurrently by another test.
#[test]
fn freenect_reports_no_device_and_replays_a_fakenect_dump_into_features() {
    // The real library on a machine without a Kinect: a clear error, no crash.
    let e = imsl_hw::open_camera(&DriverSpec::parse("freenect").unwrap())
        .err()
        .expect("no Kinect is attached here");
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    assert!(
        e.message.contains("no Kinect found") || e.message.contains("cannot initialise"),
        "{e}"
    );
    assert!(
        !e.message.contains("cannot load"),
        "libfreenect0.5 is missing: {e}"
    );

    // A dump of three simulated room frames at three pans, seen at the Kinect's 640x480 (the
    // built-in room renders at 320x240).
    let text = imsl_sim::world::ROOM_TOML
        .replace("width = 320", "width = 640")
        .replace("height = 240", "height = 480")
        .replace("fx = 262.5", "fx = 525.0")
        .replace("fy = 262.5", "fy = 525.0")
        .replace("cx = 159.5", "cx = 319.5")
        .replace("cy = 119.5", "cy = 239.5")
        .replace("border_px = 24", "border_px = 48");
    let world = World::from_toml_str(&text).unwrap();
    assert_eq!((world.camera().width, world.camera().height), (640, 480));
    let mut sim = SimCamera::new(&world, 0);
    let dir = std::env::temp_dir().join(format!("imsl-fakenect-{}", std::process::id()));
    let thetas = [-0.6, -0.3, 0.1];
    let rendered: Vec<(FrameHeader, Vec<u8>)> = thetas
        .iter()
        .enumerate()
        .map(|(k, t)| render(&mut sim, k as u64, *t))
        .collect();
    let frames: Vec<(Vec<u8>, Vec<u16>)> = rendered
        .iter()
        .map(|(h, p)| {
            let (rgb, depth) = h.layout().split(p);
            let mm = depth
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect();
            (rgb.to_vec(), mm)
        })
        .collect();
    kinect::write_fakenect_dump(&dir, &frames, 0.0).expect("write the dump");

    // SAFETY: this is the only test of this binary, so nothing reads the environment now.
    unsafe {
        std::env::set_var("IMSL_FREENECT_LIBRARY", FAKENECT);
        std::env::remove_var("FAKENECT_PATH");
    }
    let e = FreenectCamera::open(0).err().expect("no FAKENECT_PATH");
    assert!(e.message.contains("FAKENECT_PATH"), "{e}");
    unsafe { std::env::set_var("FAKENECT_PATH", &dir) };

    let mut camera = FreenectCamera::open(0).expect("open fakenect");
    assert!(
        camera.describe().contains("fakenect"),
        "{}",
        camera.describe()
    );
    let format = camera.format();
    assert_eq!((format.width, format.height), (640, 480));
    let spec = FeatureParams::default().validate().unwrap();
    let mut extractor = FeatureExtractor::new(spec);
    for (k, (sim_header, sim_payload)) in rendered.iter().enumerate() {
        let mut header = camera.format();
        let mut payload = vec![0u8; header.layout().len()];
        camera
            .capture(k as u64, 0.0, &mut header, &mut payload)
            .expect("a frame from the dump");
        assert_eq!(header.stamp.k, k as u64);
        let got = FrameRef::new(&header, &payload);
        let want = FrameRef::new(sim_header, sim_payload);
        assert_eq!(got.rgb, want.rgb, "frame {k}: colour arrives exactly");
        // Depth passes through the Kinect's 11-bit disparity: within one disparity step.
        for (x, y) in [(320, 240), (100, 400), (600, 50)] {
            let (a, b) = (got.depth_raw(x, y), want.depth_raw(x, y));
            let step = (f64::from(b).powi(2) * 0.0031 / 1000.0) + 1.0;
            assert!(
                (f64::from(a) - f64::from(b)).abs() <= step || (a == 0 && b < 300),
                "frame {k} ({x},{y}): {a} mm against {b} mm"
            );
        }
        // The replayed frame gives the same blobs as the rendered one, with 3D positions.
        let fs = features(&mut extractor, &header, &payload);
        let expected = features(&mut extractor, sim_header, sim_payload);
        assert!(fs.count >= 2, "frame {k}: {} features", fs.count);
        assert_eq!(fs.count, expected.count, "frame {k}");
        for (a, b) in fs.features().iter().zip(expected.features()) {
            assert!((a.x - b.x).abs() < 0.5 && (a.y - b.y).abs() < 0.5);
            assert!(
                (a.xyz[2] - b.xyz[2]).abs() < 0.05,
                "{:?} {:?}",
                a.xyz,
                b.xyz
            );
        }
    }
    drop(camera);
    std::fs::remove_dir_all(&dir).unwrap();
}
