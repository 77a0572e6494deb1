//! The OpenNI2 camera against Debian's libOpenNI2 (package libopenni2-0): "no device found" on
//! a machine without a depth camera, and a missing `.oni` recording named in the error. Fails,
//! does not skip, without the library.

#![cfg(feature = "openni2")]

use imsl_common::driver::DriverSpec;
use imsl_common::msg::Fault;

#[test]
fn openni2_reports_no_device_and_a_missing_recording() {
    let e = imsl_hw::open_camera(&DriverSpec::parse("openni2").unwrap())
        .err()
        .expect("no OpenNI2 device is attached here");
    assert!(
        !e.message.contains("cannot load"),
        "libopenni2-0 is missing: {e}"
    );
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    assert!(e.message.contains("openni2: no device found"), "{e}");

    let missing = std::env::temp_dir().join(format!("imsl-missing-{}.oni", std::process::id()));
    let spec = format!("openni2:{}", missing.display());
    let e = imsl_hw::open_camera(&DriverSpec::parse(&spec).unwrap())
        .err()
        .expect("the recording does not exist");
    assert!(
        e.message
            .contains(&format!("recording {} not found", missing.display())),
        "{e}"
    );

    // A file that is no recording: OpenNI2's own error, naming the URI.
    let bogus = std::env::temp_dir().join(format!("imsl-bogus-{}.oni", std::process::id()));
    std::fs::write(&bogus, b"not an oni file").unwrap();
    let spec = format!("openni2:{}", bogus.display());
    let e = imsl_hw::open_camera(&DriverSpec::parse(&spec).unwrap())
        .err()
        .expect("not a recording");
    std::fs::remove_file(&bogus).unwrap();
    assert!(
        e.message
            .contains(&format!("openni2: cannot open {}", bogus.display())),
        "{e}"
    );
}
