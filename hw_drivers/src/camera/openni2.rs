//! OpenNI2 depth cameras and `.oni` recordings (`openni2[:URI]`) through the OpenNI2 C API,
//! loaded at run time: 640x480 depth in millimetres registered to the 640x480 RGB888 colour
//! stream, intrinsics from the colour stream's fields of view.
//!
//! The library is `libOpenNI2.so.0` (Debian package `libopenni2-0`, which also installs the
//! PrimeSense/Orbbec drivers), or the path in `IMSL_OPENNI2_LIBRARY`. `openni2` opens the first
//! device, `openni2:URI` the device of that URI, and a URI naming a file (`openni2:/data/a.oni`)
//! plays that recording. The declarations follow OpenNI2's `Include/OniCAPI.h`,
//! `OniCTypes.h`, `OniCEnums.h`, `OniCProperties.h` and `OniVersion.h` (OpenNI 2.2).

use super::convert;
use imsl_common::driver::{CameraDriver, DriverFault};
use imsl_common::msg::{Fault, FrameHeader, FrameLayout};
use libloading::Library;
use std::ffi::{CStr, CString, c_char, c_float, c_int, c_void};
use std::path::Path;

/// `ONI_API_VERSION` of OpenNI 2.2: `ONI_CREATE_API_VERSION(2, 2)` = `2 * 1000 + 2`.
const ONI_API_VERSION: c_int = 2002;
/// `OniStatus` (OniCEnums.h).
const ONI_STATUS_OK: c_int = 0;
const ONI_STATUS_TIME_OUT: c_int = 102;
/// `OniSensorType`.
const ONI_SENSOR_COLOR: c_int = 2;
const ONI_SENSOR_DEPTH: c_int = 3;
/// `OniPixelFormat`.
const ONI_PIXEL_FORMAT_DEPTH_1_MM: c_int = 100;
const ONI_PIXEL_FORMAT_RGB888: c_int = 200;
/// `OniImageRegistrationMode`.
const ONI_IMAGE_REGISTRATION_DEPTH_TO_COLOR: c_int = 1;
/// Device and stream properties (OniCProperties.h).
const ONI_DEVICE_PROPERTY_IMAGE_REGISTRATION: c_int = 5;
const ONI_STREAM_PROPERTY_HORIZONTAL_FOV: c_int = 1;
const ONI_STREAM_PROPERTY_VERTICAL_FOV: c_int = 2;
const ONI_STREAM_PROPERTY_VIDEO_MODE: c_int = 3;
/// `ONI_MAX_STR` (OniCTypes.h).
const ONI_MAX_STR: usize = 256;
/// How long a capture waits for each stream's frame (30 Hz streams).
const WAIT_MS: c_int = 2000;

/// `OniVideoMode` (OniCTypes.h): the enum `OniPixelFormat` is an `int`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OniVideoMode {
    pub pixel_format: c_int,
    pub resolution_x: c_int,
    pub resolution_y: c_int,
    pub fps: c_int,
}

/// `OniDeviceInfo` (OniCTypes.h).
#[repr(C)]
struct OniDeviceInfo {
    uri: [c_char; ONI_MAX_STR],
    vendor: [c_char; ONI_MAX_STR],
    name: [c_char; ONI_MAX_STR],
    usb_vendor_id: u16,
    usb_product_id: u16,
}

/// `OniFrame` (OniCTypes.h).
#[repr(C)]
struct OniFrame {
    data_size: c_int,
    data: *mut c_void,
    sensor_type: c_int,
    timestamp: u64,
    frame_index: c_int,
    width: c_int,
    height: c_int,
    video_mode: OniVideoMode,
    cropping_enabled: c_int,
    crop_origin_x: c_int,
    crop_origin_y: c_int,
    stride: c_int,
}

// The layouts of OniCTypes.h on LP64 (x86_64, aarch64).
const _: () = {
    assert!(std::mem::size_of::<OniVideoMode>() == 16);
    assert!(std::mem::size_of::<OniDeviceInfo>() == 3 * 256 + 4);
    assert!(std::mem::offset_of!(OniFrame, data) == 8);
    assert!(std::mem::offset_of!(OniFrame, timestamp) == 24);
    assert!(std::mem::offset_of!(OniFrame, video_mode) == 44);
    assert!(std::mem::offset_of!(OniFrame, stride) == 72);
    assert!(std::mem::size_of::<OniFrame>() == 80);
};

type Device = c_void;
type Stream = c_void;

/// The OpenNI2 functions this driver calls (OniCAPI.h).
struct Api {
    initialize: unsafe extern "C" fn(c_int) -> c_int,
    shutdown: unsafe extern "C" fn(),
    get_device_list: unsafe extern "C" fn(*mut *mut OniDeviceInfo, *mut c_int) -> c_int,
    release_device_list: unsafe extern "C" fn(*mut OniDeviceInfo) -> c_int,
    get_extended_error: unsafe extern "C" fn() -> *const c_char,
    device_open: unsafe extern "C" fn(*const c_char, *mut *mut Device) -> c_int,
    device_close: unsafe extern "C" fn(*mut Device) -> c_int,
    device_create_stream: unsafe extern "C" fn(*mut Device, c_int, *mut *mut Stream) -> c_int,
    device_set_property: unsafe extern "C" fn(*mut Device, c_int, *const c_void, c_int) -> c_int,
    device_is_image_registration_mode_supported: unsafe extern "C" fn(*mut Device, c_int) -> c_int,
    device_enable_depth_color_sync: unsafe extern "C" fn(*mut Device) -> c_int,
    stream_set_property: unsafe extern "C" fn(*mut Stream, c_int, *const c_void, c_int) -> c_int,
    stream_get_property: unsafe extern "C" fn(*mut Stream, c_int, *mut c_void, *mut c_int) -> c_int,
    stream_start: unsafe extern "C" fn(*mut Stream) -> c_int,
    stream_stop: unsafe extern "C" fn(*mut Stream),
    stream_destroy: unsafe extern "C" fn(*mut Stream),
    stream_read_frame: unsafe extern "C" fn(*mut Stream, *mut *mut OniFrame) -> c_int,
    frame_release: unsafe extern "C" fn(*mut OniFrame),
    wait_for_any_stream: unsafe extern "C" fn(*mut *mut Stream, c_int, *mut c_int, c_int) -> c_int,
}

fn fault(kind: Fault, msg: impl Into<String>) -> DriverFault {
    DriverFault::new(kind, msg)
}

impl Api {
    fn load(lib: &Library, name: &str) -> Result<Api, DriverFault> {
        macro_rules! sym {
            ($n:literal) => {
                // SAFETY: the symbol is OpenNI2's C function of this name; its signature in
                // OniCAPI.h is the field's type.
                *unsafe { lib.get(concat!($n, "\0").as_bytes()) }.map_err(|e| {
                    fault(Fault::Device, format!("openni2: {name} lacks {}: {e}", $n))
                })?
            };
        }
        Ok(Api {
            initialize: sym!("oniInitialize"),
            shutdown: sym!("oniShutdown"),
            get_device_list: sym!("oniGetDeviceList"),
            release_device_list: sym!("oniReleaseDeviceList"),
            get_extended_error: sym!("oniGetExtendedError"),
            device_open: sym!("oniDeviceOpen"),
            device_close: sym!("oniDeviceClose"),
            device_create_stream: sym!("oniDeviceCreateStream"),
            device_set_property: sym!("oniDeviceSetProperty"),
            device_is_image_registration_mode_supported: sym!(
                "oniDeviceIsImageRegistrationModeSupported"
            ),
            device_enable_depth_color_sync: sym!("oniDeviceEnableDepthColorSync"),
            stream_set_property: sym!("oniStreamSetProperty"),
            stream_get_property: sym!("oniStreamGetProperty"),
            stream_start: sym!("oniStreamStart"),
            stream_stop: sym!("oniStreamStop"),
            stream_destroy: sym!("oniStreamDestroy"),
            stream_read_frame: sym!("oniStreamReadFrame"),
            frame_release: sym!("oniFrameRelease"),
            wait_for_any_stream: sym!("oniWaitForAnyStream"),
        })
    }

    /// OpenNI2's message for the last failed call.
    fn error(&self) -> String {
        // SAFETY: returns a NUL-terminated string owned by the library (or null).
        let p = unsafe { (self.get_extended_error)() };
        if p.is_null() {
            return String::new();
        }
        // SAFETY: non-null and NUL-terminated, read before the next OpenNI2 call.
        let s = unsafe { CStr::from_ptr(p) }
            .to_string_lossy()
            .trim()
            .to_string();
        s.replace('\n', " ")
    }
}

/// A string field of a C struct (NUL-terminated within its array).
fn c_field(chars: &[c_char]) -> String {
    let bytes: Vec<u8> = chars
        .iter()
        .take_while(|c| **c != 0)
        .map(|c| *c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Whether a URI names a recording file rather than a device (device URIs look like
/// `2bc5/0401@1/4`; files are paths).
pub fn is_file_uri(uri: &str) -> bool {
    uri.ends_with(".oni") || uri.starts_with('/') || uri.starts_with("./") || uri.starts_with("~")
}

/// The frame format of an OpenNI2 camera: `mode`'s size, pinhole intrinsics from the colour
/// stream's fields of view (radians), depth in millimetres.
pub fn frame_format(mode: OniVideoMode, hfov: f64, vfov: f64) -> FrameHeader {
    let (width, height) = (mode.resolution_x as u32, mode.resolution_y as u32);
    let (fx, fy, cx, cy) = convert::pinhole_from_fov(width, height, hfov, vfov);
    FrameHeader {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        depth_scale: 0.001,
        ..FrameHeader::default()
    }
}

/// An OpenNI2 device or recording.
pub struct Openni2Camera {
    api: Api,
    device: *mut Device,
    /// The depth and colour streams, in this order.
    streams: [*mut Stream; 2],
    format: FrameHeader,
    describe: String,
    _lib: Library,
}

// SAFETY: the device and streams are used only through `&mut self`, from one thread at a time.
unsafe impl Send for Openni2Camera {}

impl Openni2Camera {
    /// Opens the device of `uri`, the first device if `None`, or the recording a file URI names.
    pub fn open(uri: Option<&str>) -> Result<Openni2Camera, DriverFault> {
        if let Some(u) = uri
            && is_file_uri(u)
            && !Path::new(u).is_file()
        {
            return Err(fault(
                Fault::Disconnected,
                format!("openni2: recording {u} not found"),
            ));
        }
        let (lib, name) = super::load_library(
            "openni2",
            "IMSL_OPENNI2_LIBRARY",
            &["libOpenNI2.so.0", "libOpenNI2.so"],
            "the Debian package libopenni2-0",
        )?;
        let api = Api::load(&lib, &name)?;
        // SAFETY: initialises the library with the API version of the declarations used here.
        if unsafe { (api.initialize)(ONI_API_VERSION) } != ONI_STATUS_OK {
            let e = api.error();
            // SAFETY: balances the initialisation attempt.
            unsafe { (api.shutdown)() };
            return Err(fault(
                Fault::Device,
                format!("openni2: cannot initialise OpenNI2 ({name}): {e}"),
            ));
        }
        // From here on, dropping `cam` closes whatever is open and shuts the library down.
        let mut cam = Openni2Camera {
            api,
            device: std::ptr::null_mut(),
            streams: [std::ptr::null_mut(); 2],
            format: FrameHeader::default(),
            describe: String::new(),
            _lib: lib,
        };
        let uri = match uri {
            Some(u) => u.to_string(),
            None => cam.first_device()?,
        };
        cam.open_device(&uri)?;
        cam.describe = format!("openni2:{uri} ({name})");
        Ok(cam)
    }

    /// The URI of the first device connected.
    fn first_device(&self) -> Result<String, DriverFault> {
        let a = &self.api;
        let mut list: *mut OniDeviceInfo = std::ptr::null_mut();
        let mut n: c_int = 0;
        // SAFETY: the library allocates the list; it is released below.
        if unsafe { (a.get_device_list)(&mut list, &mut n) } != ONI_STATUS_OK {
            return Err(fault(
                Fault::Device,
                format!("openni2: cannot list devices: {}", a.error()),
            ));
        }
        let first = if n > 0 && !list.is_null() {
            // SAFETY: the list holds `n` entries.
            Some(c_field(unsafe { &(*list).uri }))
        } else {
            None
        };
        // SAFETY: the list came from `get_device_list` and is not used after this.
        unsafe { (a.release_device_list)(list) };
        first.ok_or_else(|| {
            fault(
                Fault::Disconnected,
                "openni2: no device found (is one plugged in, with USB access? a recording \
                 plays with openni2:FILE.oni)",
            )
        })
    }

    fn open_device(&mut self, uri: &str) -> Result<(), DriverFault> {
        let c_uri = CString::new(uri).map_err(|_| {
            fault(
                Fault::Device,
                format!("openni2: URI {uri:?} contains a NUL byte"),
            )
        })?;
        // SAFETY: the library is initialised; the URI is NUL-terminated.
        if unsafe { (self.api.device_open)(c_uri.as_ptr(), &mut self.device) } != ONI_STATUS_OK
            || self.device.is_null()
        {
            self.device = std::ptr::null_mut();
            return Err(fault(
                Fault::Disconnected,
                format!("openni2: cannot open {uri}: {}", self.api.error()),
            ));
        }
        let depth = self.stream(ONI_SENSOR_DEPTH, ONI_PIXEL_FORMAT_DEPTH_1_MM, "depth")?;
        self.streams[0] = depth;
        let color = self.stream(ONI_SENSOR_COLOR, ONI_PIXEL_FORMAT_RGB888, "colour")?;
        self.streams[1] = color;
        let a = &self.api;
        // SAFETY: the device is open; the property is an `OniImageRegistrationMode` (int).
        unsafe {
            let mode = ONI_IMAGE_REGISTRATION_DEPTH_TO_COLOR;
            if (a.device_is_image_registration_mode_supported)(self.device, mode) != 0 {
                (a.device_set_property)(
                    self.device,
                    ONI_DEVICE_PROPERTY_IMAGE_REGISTRATION,
                    (&mode as *const c_int).cast(),
                    std::mem::size_of::<c_int>() as c_int,
                );
            }
            // Frame pairs as the device pairs them, where it can (not fatal otherwise).
            (a.device_enable_depth_color_sync)(self.device);
        }
        let depth_mode = self.video_mode(depth, "depth")?;
        let color_mode = self.video_mode(color, "colour")?;
        if (depth_mode.resolution_x, depth_mode.resolution_y)
            != (color_mode.resolution_x, color_mode.resolution_y)
            || depth_mode.pixel_format != ONI_PIXEL_FORMAT_DEPTH_1_MM
            || color_mode.pixel_format != ONI_PIXEL_FORMAT_RGB888
        {
            return Err(fault(
                Fault::Device,
                format!(
                    "openni2: {uri} streams depth {depth_mode:?} and colour {color_mode:?}, \
                     expected DEPTH_1_MM and RGB888 of one size"
                ),
            ));
        }
        let hfov =
            self.float_property(color, ONI_STREAM_PROPERTY_HORIZONTAL_FOV, "horizontal FOV")?;
        let vfov = self.float_property(color, ONI_STREAM_PROPERTY_VERTICAL_FOV, "vertical FOV")?;
        self.format = frame_format(color_mode, hfov, vfov);
        for (s, what) in [(depth, "depth"), (color, "colour")] {
            // SAFETY: the stream was created on the open device.
            if unsafe { (self.api.stream_start)(s) } != ONI_STATUS_OK {
                return Err(fault(
                    Fault::Disconnected,
                    format!(
                        "openni2: {uri}: the {what} stream does not start: {}",
                        self.api.error()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Creates a stream of `sensor` and asks for 640x480 in `format` at 30 Hz; a device or
    /// recording that refuses keeps its own mode (checked by the caller).
    fn stream(
        &mut self,
        sensor: c_int,
        format: c_int,
        what: &str,
    ) -> Result<*mut Stream, DriverFault> {
        let mut s: *mut Stream = std::ptr::null_mut();
        // SAFETY: the device is open.
        if unsafe { (self.api.device_create_stream)(self.device, sensor, &mut s) } != ONI_STATUS_OK
            || s.is_null()
        {
            return Err(fault(
                Fault::Device,
                format!("openni2: no {what} stream: {}", self.api.error()),
            ));
        }
        let mode = OniVideoMode {
            pixel_format: format,
            resolution_x: 640,
            resolution_y: 480,
            fps: 30,
        };
        // SAFETY: the property is an `OniVideoMode`; a refusal leaves the stream's mode.
        unsafe {
            (self.api.stream_set_property)(
                s,
                ONI_STREAM_PROPERTY_VIDEO_MODE,
                (&mode as *const OniVideoMode).cast(),
                std::mem::size_of::<OniVideoMode>() as c_int,
            )
        };
        Ok(s)
    }

    fn video_mode(&self, s: *mut Stream, what: &str) -> Result<OniVideoMode, DriverFault> {
        let mut mode = OniVideoMode::default();
        let mut size = std::mem::size_of::<OniVideoMode>() as c_int;
        // SAFETY: the property is an `OniVideoMode` of `size` bytes.
        let status = unsafe {
            (self.api.stream_get_property)(
                s,
                ONI_STREAM_PROPERTY_VIDEO_MODE,
                (&mut mode as *mut OniVideoMode).cast(),
                &mut size,
            )
        };
        if status != ONI_STATUS_OK || mode.resolution_x <= 0 || mode.resolution_y <= 0 {
            return Err(fault(
                Fault::Device,
                format!(
                    "openni2: no video mode of the {what} stream: {}",
                    self.api.error()
                ),
            ));
        }
        Ok(mode)
    }

    fn float_property(&self, s: *mut Stream, id: c_int, what: &str) -> Result<f64, DriverFault> {
        let mut v: c_float = 0.0;
        let mut size = std::mem::size_of::<c_float>() as c_int;
        // SAFETY: the property is a float of `size` bytes.
        let status = unsafe {
            (self.api.stream_get_property)(s, id, (&mut v as *mut c_float).cast(), &mut size)
        };
        if status != ONI_STATUS_OK || !(v > 0.0 && v < 3.1) {
            return Err(fault(
                Fault::Device,
                format!(
                    "openni2: no {what} of the colour stream ({v}): {}",
                    self.api.error()
                ),
            ));
        }
        Ok(f64::from(v))
    }

    /// Waits for the next frame of stream `i` and hands it to `f` before releasing it.
    fn with_frame<R>(
        &mut self,
        i: usize,
        f: impl FnOnce(&OniFrame, &[u8]) -> R,
    ) -> Result<R, DriverFault> {
        let what = ["depth", "colour"][i];
        let mut s = self.streams[i];
        let mut ready: c_int = -1;
        // SAFETY: one live stream handle.
        let status = unsafe { (self.api.wait_for_any_stream)(&mut s, 1, &mut ready, WAIT_MS) };
        if status == ONI_STATUS_TIME_OUT {
            return Err(fault(
                Fault::Timeout,
                format!("openni2: no {what} frame within {WAIT_MS} ms"),
            ));
        }
        if status != ONI_STATUS_OK {
            return Err(fault(
                Fault::Disconnected,
                format!("openni2: the {what} stream stopped: {}", self.api.error()),
            ));
        }
        let mut frame: *mut OniFrame = std::ptr::null_mut();
        // SAFETY: a frame is ready; the library hands out one reference, released below.
        if unsafe { (self.api.stream_read_frame)(s, &mut frame) } != ONI_STATUS_OK
            || frame.is_null()
        {
            return Err(fault(
                Fault::Disconnected,
                format!("openni2: cannot read a {what} frame: {}", self.api.error()),
            ));
        }
        // SAFETY: the frame and its `data_size` bytes of data stay valid until released.
        let result = unsafe {
            let fr = &*frame;
            let data = if fr.data.is_null() || fr.data_size <= 0 {
                &[][..]
            } else {
                std::slice::from_raw_parts(fr.data as *const u8, fr.data_size as usize)
            };
            f(fr, data)
        };
        // SAFETY: releases the reference read above.
        unsafe { (self.api.frame_release)(frame) };
        Ok(result)
    }
}

impl CameraDriver for Openni2Camera {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn format(&self) -> FrameHeader {
        self.format
    }

    fn capture(
        &mut self,
        k: u64,
        _theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        let layout: FrameLayout = self.format.layout();
        convert::check_payload("openni2", payload, layout)?;
        let size_fault = |e: convert::FrameSizeError| fault(Fault::Device, format!("openni2: {e}"));
        self.with_frame(0, |fr, data| {
            convert::copy_depth(data, fr.stride as usize, 0.001, layout, payload)
        })?
        .map_err(size_fault)?;
        self.with_frame(1, |fr, data| {
            convert::copy_rgb(data, fr.stride as usize, layout, payload)
        })?
        .map_err(size_fault)?;
        *header = self.format;
        header.stamp.k = k;
        Ok(())
    }
}

impl Drop for Openni2Camera {
    fn drop(&mut self) {
        // SAFETY: each handle is live (or null) and not used after this; the library was
        // initialised by `open`.
        unsafe {
            for s in self.streams {
                if !s.is_null() {
                    (self.api.stream_stop)(s);
                    (self.api.stream_destroy)(s);
                }
            }
            if !self.device.is_null() {
                (self.api.device_close)(self.device);
            }
            (self.api.shutdown)();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_uris_are_told_from_device_uris() {
        assert!(is_file_uri("/data/room.oni"));
        assert!(is_file_uri("room.oni"));
        assert!(is_file_uri("./rec/a"));
        assert!(!is_file_uri("2bc5/0401@1/4"));
        assert!(!is_file_uri("1d27/0601@2/3"));
    }

    #[test]
    fn format_follows_the_mode_and_fields_of_view() {
        let mode = OniVideoMode {
            pixel_format: ONI_PIXEL_FORMAT_RGB888,
            resolution_x: 640,
            resolution_y: 480,
            fps: 30,
        };
        // Fields of view as a PrimeSense reports them: 1.0225 x 0.7959 rad.
        let f = frame_format(mode, 1.0225, 0.7959);
        assert_eq!((f.width, f.height, f.depth_scale), (640, 480, 0.001));
        assert!(
            (f.fx - 570.4).abs() < 0.1 && (f.fy - 570.9).abs() < 0.1,
            "{f:?}"
        );
        assert_eq!((f.cx, f.cy), (319.5, 239.5));
    }

    #[test]
    fn c_strings_end_at_their_nul() {
        let mut field = [0 as c_char; 8];
        for (d, s) in field.iter_mut().zip(b"2bc5/0") {
            *d = *s as c_char;
        }
        assert_eq!(c_field(&field), "2bc5/0");
    }
}
