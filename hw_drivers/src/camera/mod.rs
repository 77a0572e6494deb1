//! RGB-D camera drivers behind cargo features: Kinect v1 through libfreenect (`freenect`),
//! OpenNI2 devices and `.oni` files (`openni2`) and Intel RealSense (`realsense`). Each loads
//! its C library at run time, so every feature builds on any machine; a missing library or
//! device is a clear error when the camera is opened.

pub mod convert;
#[cfg(feature = "freenect")]
pub mod freenect;
pub mod kinect;
#[cfg(feature = "openni2")]
pub mod openni2;
#[cfg(feature = "realsense")]
pub mod realsense;

use imsl_common::driver::{CameraDriver, DriverFault, DriverSpec};
use imsl_common::msg::Fault;

/// Opens the RGB-D camera `spec` names (`freenect[:INDEX]`, `openni2[:URI]`,
/// `realsense[:SERIAL]`). A driver whose cargo feature is off in this build is refused with a
/// message naming the feature to enable.
pub fn open_camera(spec: &DriverSpec) -> Result<Box<dyn CameraDriver>, DriverFault> {
    match spec {
        #[cfg(feature = "freenect")]
        DriverSpec::Freenect { index } => Ok(Box::new(freenect::FreenectCamera::open(*index)?)),
        #[cfg(not(feature = "freenect"))]
        DriverSpec::Freenect { .. } => Err(not_built("freenect")),
        #[cfg(feature = "openni2")]
        DriverSpec::Openni2 { uri } => Ok(Box::new(openni2::Openni2Camera::open(uri.as_deref())?)),
        #[cfg(not(feature = "openni2"))]
        DriverSpec::Openni2 { .. } => Err(not_built("openni2")),
        #[cfg(feature = "realsense")]
        DriverSpec::Realsense { serial } => Ok(Box::new(realsense::RealsenseCamera::open(
            serial.as_deref(),
        )?)),
        #[cfg(not(feature = "realsense"))]
        DriverSpec::Realsense { .. } => Err(not_built("realsense")),
        other => Err(DriverFault::new(
            Fault::Device,
            format!("driver '{other}' is not an RGB-D camera of imsl-hw"),
        )),
    }
}

/// The error for a camera whose cargo feature is not enabled in this build.
#[cfg(not(all(feature = "freenect", feature = "openni2", feature = "realsense")))]
fn not_built(feature: &str) -> DriverFault {
    DriverFault::new(
        Fault::Device,
        format!(
            "this build has no {feature} support: rebuild with --features imsl-hw/{feature} \
             (on by default)"
        ),
    )
}

/// Loads the first shared library of `names` that loads; `env` names an environment variable
/// that, when set, overrides the list with one path.
#[cfg(any(feature = "freenect", feature = "openni2", feature = "realsense"))]
fn load_library(
    what: &str,
    env: &str,
    names: &[&str],
    package: &str,
) -> Result<(libloading::Library, String), DriverFault> {
    let from_env = std::env::var(env).ok().filter(|s| !s.is_empty());
    let candidates: Vec<String> = match &from_env {
        Some(path) => vec![path.clone()],
        None => names.iter().map(|s| s.to_string()).collect(),
    };
    let mut last = String::new();
    for name in &candidates {
        // SAFETY: loading a library runs its initialisers; these are the vendors' camera
        // libraries, named by the user or by their standard sonames.
        match unsafe { libloading::Library::new(name) } {
            Ok(lib) => return Ok((lib, name.clone())),
            Err(e) => last = e.to_string(),
        }
    }
    Err(DriverFault::new(
        Fault::Disconnected,
        format!(
            "{what}: cannot load {} ({last}); install {package}{}",
            candidates.join(" or "),
            if from_env.is_some() {
                format!(" or fix {env}")
            } else {
                format!(" or set {env} to the library's path")
            }
        ),
    ))
}
