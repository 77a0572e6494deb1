//! Intel RealSense depth cameras (`realsense[:SERIAL]`) through the librealsense2 C API, loaded
//! at run time: a pipeline streaming 640x480 Z16 depth and RGB8 colour at 30 Hz, depth aligned
//! to colour, converted to millimetres with the frame's depth units, intrinsics of the colour
//! stream.
//!
//! The library is `librealsense2.so` (Intel's package `librealsense2`, not in Debian), or the
//! path in `IMSL_REALSENSE_LIBRARY`. `realsense` opens the first device, `realsense:SERIAL` the
//! one with that serial number. The declarations follow librealsense2's
//! `include/librealsense2/rs.h` and `h/rs_types.h`, `rs_context.h`, `rs_device.h`,
//! `rs_sensor.h`, `rs_config.h`, `rs_pipeline.h`, `rs_processing.h`, `rs_frame.h` (2.x).

use super::convert;
use imsl_common::driver::{CameraDriver, DriverFault};
use imsl_common::msg::{Fault, FrameHeader, FrameLayout};
use libloading::Library;
use std::ffi::{CStr, CString, c_char, c_float, c_int, c_uint, c_void};

/// `RS2_API_VERSION` (rs.h: `major * 10000 + minor * 100 + patch`) of 2.50.0: the library
/// accepts any version of the same major number and an older or equal minor one, and every
/// function used here exists since then.
const RS2_API_VERSION: c_int = 25000;
/// `rs2_stream` (rs_sensor.h).
const RS2_STREAM_DEPTH: c_int = 1;
const RS2_STREAM_COLOR: c_int = 2;
/// `rs2_format` (rs_sensor.h).
const RS2_FORMAT_Z16: c_int = 1;
const RS2_FORMAT_RGB8: c_int = 5;
/// `rs2_camera_info` (rs_sensor.h).
const RS2_CAMERA_INFO_NAME: c_int = 0;
const RS2_CAMERA_INFO_SERIAL_NUMBER: c_int = 1;
/// The streams asked for.
const WIDTH: c_int = 640;
const HEIGHT: c_int = 480;
const FPS: c_int = 30;
/// How long a capture waits for a frame set.
const WAIT_MS: c_uint = 5000;

/// `rs2_intrinsics` (rs_types.h): `rs2_distortion` is an `int`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rs2Intrinsics {
    pub width: c_int,
    pub height: c_int,
    pub ppx: c_float,
    pub ppy: c_float,
    pub fx: c_float,
    pub fy: c_float,
    pub model: c_int,
    pub coeffs: [c_float; 5],
}

const _: () = assert!(std::mem::size_of::<Rs2Intrinsics>() == 48);

/// The frame format of intrinsics `i`: its size and pinhole parameters, depth in millimetres
/// (distortion is not modelled; the D400 colour streams have none or little).
pub fn frame_format(i: &Rs2Intrinsics) -> FrameHeader {
    FrameHeader {
        width: i.width as u32,
        height: i.height as u32,
        fx: f64::from(i.fx),
        fy: f64::from(i.fy),
        cx: f64::from(i.ppx),
        cy: f64::from(i.ppy),
        depth_scale: 0.001,
        ..FrameHeader::default()
    }
}

type Opaque = c_void;
type Err = *mut Opaque;

/// The librealsense2 functions this driver calls. Each takes a last `rs2_error**` argument.
struct Api {
    create_context: unsafe extern "C" fn(c_int, *mut Err) -> *mut Opaque,
    delete_context: unsafe extern "C" fn(*mut Opaque),
    query_devices: unsafe extern "C" fn(*const Opaque, *mut Err) -> *mut Opaque,
    get_device_count: unsafe extern "C" fn(*const Opaque, *mut Err) -> c_int,
    delete_device_list: unsafe extern "C" fn(*mut Opaque),
    create_device: unsafe extern "C" fn(*const Opaque, c_int, *mut Err) -> *mut Opaque,
    delete_device: unsafe extern "C" fn(*mut Opaque),
    get_device_info: unsafe extern "C" fn(*const Opaque, c_int, *mut Err) -> *const c_char,
    create_config: unsafe extern "C" fn(*mut Err) -> *mut Opaque,
    delete_config: unsafe extern "C" fn(*mut Opaque),
    config_enable_stream:
        unsafe extern "C" fn(*mut Opaque, c_int, c_int, c_int, c_int, c_int, c_int, *mut Err),
    config_enable_device: unsafe extern "C" fn(*mut Opaque, *const c_char, *mut Err),
    create_pipeline: unsafe extern "C" fn(*mut Opaque, *mut Err) -> *mut Opaque,
    delete_pipeline: unsafe extern "C" fn(*mut Opaque),
    pipeline_start_with_config:
        unsafe extern "C" fn(*mut Opaque, *mut Opaque, *mut Err) -> *mut Opaque,
    pipeline_stop: unsafe extern "C" fn(*mut Opaque, *mut Err),
    delete_pipeline_profile: unsafe extern "C" fn(*mut Opaque),
    pipeline_wait_for_frames: unsafe extern "C" fn(*mut Opaque, c_uint, *mut Err) -> *mut Opaque,
    create_align: unsafe extern "C" fn(c_int, *mut Err) -> *mut Opaque,
    delete_processing_block: unsafe extern "C" fn(*mut Opaque),
    create_frame_queue: unsafe extern "C" fn(c_int, *mut Err) -> *mut Opaque,
    delete_frame_queue: unsafe extern "C" fn(*mut Opaque),
    start_processing_queue: unsafe extern "C" fn(*mut Opaque, *mut Opaque, *mut Err),
    process_frame: unsafe extern "C" fn(*mut Opaque, *mut Opaque, *mut Err),
    wait_for_frame: unsafe extern "C" fn(*mut Opaque, c_uint, *mut Err) -> *mut Opaque,
    embedded_frames_count: unsafe extern "C" fn(*mut Opaque, *mut Err) -> c_int,
    extract_frame: unsafe extern "C" fn(*mut Opaque, c_int, *mut Err) -> *mut Opaque,
    get_frame_stream_profile: unsafe extern "C" fn(*const Opaque, *mut Err) -> *const Opaque,
    get_stream_profile_data: unsafe extern "C" fn(
        *const Opaque,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        *mut Err,
    ),
    get_video_stream_intrinsics: unsafe extern "C" fn(*const Opaque, *mut Rs2Intrinsics, *mut Err),
    get_frame_data: unsafe extern "C" fn(*const Opaque, *mut Err) -> *const c_void,
    get_frame_data_size: unsafe extern "C" fn(*const Opaque, *mut Err) -> c_int,
    get_frame_stride_in_bytes: unsafe extern "C" fn(*const Opaque, *mut Err) -> c_int,
    depth_frame_get_units: unsafe extern "C" fn(*const Opaque, *mut Err) -> c_float,
    release_frame: unsafe extern "C" fn(*mut Opaque),
    get_error_message: unsafe extern "C" fn(*const Opaque) -> *const c_char,
    get_failed_function: unsafe extern "C" fn(*const Opaque) -> *const c_char,
    free_error: unsafe extern "C" fn(*mut Opaque),
}

fn fault(kind: Fault, msg: impl Into<String>) -> DriverFault {
    DriverFault::new(kind, msg)
}

/// A NUL-terminated string from the library, or "" for null.
///
/// # Safety
/// `p` is null or points to a NUL-terminated string that stays valid during the call.
unsafe fn c_str(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: as the caller promises.
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

impl Api {
    fn load(lib: &Library, name: &str) -> Result<Api, DriverFault> {
        macro_rules! sym {
            ($n:literal) => {
                // SAFETY: the symbol is librealsense2's C function of this name; its signature
                // in the rs_*.h headers is the field's type.
                *unsafe { lib.get(concat!($n, "\0").as_bytes()) }.map_err(|e| {
                    fault(
                        Fault::Device,
                        format!("realsense: {name} lacks {}: {e}", $n),
                    )
                })?
            };
        }
        Ok(Api {
            create_context: sym!("rs2_create_context"),
            delete_context: sym!("rs2_delete_context"),
            query_devices: sym!("rs2_query_devices"),
            get_device_count: sym!("rs2_get_device_count"),
            delete_device_list: sym!("rs2_delete_device_list"),
            create_device: sym!("rs2_create_device"),
            delete_device: sym!("rs2_delete_device"),
            get_device_info: sym!("rs2_get_device_info"),
            create_config: sym!("rs2_create_config"),
            delete_config: sym!("rs2_delete_config"),
            config_enable_stream: sym!("rs2_config_enable_stream"),
            config_enable_device: sym!("rs2_config_enable_device"),
            create_pipeline: sym!("rs2_create_pipeline"),
            delete_pipeline: sym!("rs2_delete_pipeline"),
            pipeline_start_with_config: sym!("rs2_pipeline_start_with_config"),
            pipeline_stop: sym!("rs2_pipeline_stop"),
            delete_pipeline_profile: sym!("rs2_delete_pipeline_profile"),
            pipeline_wait_for_frames: sym!("rs2_pipeline_wait_for_frames"),
            create_align: sym!("rs2_create_align"),
            delete_processing_block: sym!("rs2_delete_processing_block"),
            create_frame_queue: sym!("rs2_create_frame_queue"),
            delete_frame_queue: sym!("rs2_delete_frame_queue"),
            start_processing_queue: sym!("rs2_start_processing_queue"),
            process_frame: sym!("rs2_process_frame"),
            wait_for_frame: sym!("rs2_wait_for_frame"),
            embedded_frames_count: sym!("rs2_embedded_frames_count"),
            extract_frame: sym!("rs2_extract_frame"),
            get_frame_stream_profile: sym!("rs2_get_frame_stream_profile"),
            get_stream_profile_data: sym!("rs2_get_stream_profile_data"),
            get_video_stream_intrinsics: sym!("rs2_get_video_stream_intrinsics"),
            get_frame_data: sym!("rs2_get_frame_data"),
            get_frame_data_size: sym!("rs2_get_frame_data_size"),
            get_frame_stride_in_bytes: sym!("rs2_get_frame_stride_in_bytes"),
            depth_frame_get_units: sym!("rs2_depth_frame_get_units"),
            release_frame: sym!("rs2_release_frame"),
            get_error_message: sym!("rs2_get_error_message"),
            get_failed_function: sym!("rs2_get_failed_function"),
            free_error: sym!("rs2_free_error"),
        })
    }

    /// Turns an `rs2_error` left by a call into a fault (and frees it); `Ok` if there is none.
    fn check(&self, e: Err, kind: Fault, what: &str) -> Result<(), DriverFault> {
        if e.is_null() {
            return Ok(());
        }
        // SAFETY: `e` is an error the library allocated; its strings live until it is freed.
        let (message, function) = unsafe {
            let m = c_str((self.get_error_message)(e));
            let f = c_str((self.get_failed_function)(e));
            (self.free_error)(e);
            (m, f)
        };
        Err(fault(
            kind,
            format!("realsense: {what}: {message} (in {function})"),
        ))
    }
}

/// Calls a librealsense2 function with a fresh error slot and checks it.
macro_rules! rs {
    ($api:expr, $kind:expr, $what:expr, $f:ident($($arg:expr),*)) => {{
        let mut e: Err = std::ptr::null_mut();
        // SAFETY: the arguments are live handles of this camera, as the function's header
        // declares them; `e` receives any error.
        let r = unsafe { ($api.$f)($($arg,)* &mut e) };
        $api.check(e, $kind, $what).map(|()| r)
    }};
}

/// A RealSense camera streaming through a pipeline.
pub struct RealsenseCamera {
    api: Api,
    context: *mut Opaque,
    pipeline: *mut Opaque,
    profile: *mut Opaque,
    align: *mut Opaque,
    queue: *mut Opaque,
    format: FrameHeader,
    describe: String,
    _lib: Library,
}

// SAFETY: the handles are used only through `&mut self`, from one thread at a time.
unsafe impl Send for RealsenseCamera {}

impl RealsenseCamera {
    /// Opens the RealSense with serial number `serial`, or the first one.
    pub fn open(serial: Option<&str>) -> Result<RealsenseCamera, DriverFault> {
        let (lib, name) = super::load_library(
            "realsense",
            "IMSL_REALSENSE_LIBRARY",
            &["librealsense2.so", "librealsense2.so.2"],
            "Intel's librealsense2 (https://github.com/IntelRealSense/librealsense, not in \
             Debian)",
        )?;
        let api = Api::load(&lib, &name)?;
        let mut cam = RealsenseCamera {
            api,
            context: std::ptr::null_mut(),
            pipeline: std::ptr::null_mut(),
            profile: std::ptr::null_mut(),
            align: std::ptr::null_mut(),
            queue: std::ptr::null_mut(),
            format: FrameHeader::default(),
            describe: String::new(),
            _lib: lib,
        };
        let a = &cam.api;
        cam.context = rs!(
            a,
            Fault::Device,
            "creating a context",
            create_context(RS2_API_VERSION)
        )?;
        let (serial, model) = cam.find_device(serial)?;
        cam.start(&serial)?;
        cam.describe = format!("realsense:{serial} ({model}, {name})");
        Ok(cam)
    }

    /// The serial number and name of the device to open.
    fn find_device(&self, wanted: Option<&str>) -> Result<(String, String), DriverFault> {
        let a = &self.api;
        let list = rs!(
            a,
            Fault::Device,
            "listing devices",
            query_devices(self.context)
        )?;
        let result = (|| {
            let n = rs!(a, Fault::Device, "counting devices", get_device_count(list))?;
            let mut serials = Vec::new();
            for i in 0..n {
                let dev = rs!(a, Fault::Device, "opening a device", create_device(list, i))?;
                let info = |field, what| {
                    rs!(a, Fault::Device, what, get_device_info(dev, field))
                        // SAFETY: the string belongs to the device, alive until deleted below.
                        .map(|p| unsafe { c_str(p) })
                };
                let serial = info(RS2_CAMERA_INFO_SERIAL_NUMBER, "reading a serial number");
                let model = info(RS2_CAMERA_INFO_NAME, "reading a device name");
                // SAFETY: the device is not used after this.
                unsafe { (a.delete_device)(dev) };
                let (serial, model) = (serial?, model?);
                if wanted.is_none_or(|w| w == serial) {
                    return Ok((serial, model));
                }
                serials.push(serial);
            }
            Err(fault(
                Fault::Disconnected,
                match wanted {
                    None => "realsense: no device found (is one plugged in, with USB access \
                             through Intel's udev rules?)"
                        .to_string(),
                    Some(w) if serials.is_empty() => {
                        format!("realsense: no device found (looking for serial {w})")
                    }
                    Some(w) => format!(
                        "realsense: no device with serial {w}; found {}",
                        serials.join(", ")
                    ),
                },
            ))
        })();
        // SAFETY: the list is not used after this.
        unsafe { (a.delete_device_list)(list) };
        result
    }

    fn start(&mut self, serial: &str) -> Result<(), DriverFault> {
        let a = &self.api;
        let c_serial = CString::new(serial)
            .map_err(|_| fault(Fault::Device, "realsense: a serial number with a NUL byte"))?;
        let config = rs!(a, Fault::Device, "creating a config", create_config())?;
        let started = (|| {
            rs!(
                a,
                Fault::Device,
                "choosing the device",
                config_enable_device(config, c_serial.as_ptr())
            )?;
            for (stream, format, what) in [
                (
                    RS2_STREAM_DEPTH,
                    RS2_FORMAT_Z16,
                    "enabling 640x480 Z16 depth",
                ),
                (
                    RS2_STREAM_COLOR,
                    RS2_FORMAT_RGB8,
                    "enabling 640x480 RGB8 colour",
                ),
            ] {
                rs!(
                    a,
                    Fault::Device,
                    what,
                    config_enable_stream(config, stream, -1, WIDTH, HEIGHT, format, FPS)
                )?;
            }
            let pipeline = rs!(
                a,
                Fault::Device,
                "creating a pipeline",
                create_pipeline(self.context)
            )?;
            self.pipeline = pipeline;
            self.profile = rs!(
                a,
                Fault::Disconnected,
                "starting the pipeline",
                pipeline_start_with_config(pipeline, config)
            )?;
            Ok::<(), DriverFault>(())
        })();
        // SAFETY: the pipeline keeps what it needs of the config.
        unsafe { (a.delete_config)(config) };
        started?;
        self.align = rs!(
            a,
            Fault::Device,
            "creating the align block",
            create_align(RS2_STREAM_COLOR)
        )?;
        self.queue = rs!(
            a,
            Fault::Device,
            "creating a frame queue",
            create_frame_queue(1)
        )?;
        rs!(
            a,
            Fault::Device,
            "starting the align block",
            start_processing_queue(self.align, self.queue)
        )?;
        // The format comes from the first aligned frame set's colour stream.
        let frames = self.aligned_frames()?;
        let format = self.with_frames(frames, |cam, depth, color| {
            let profile = rs!(
                cam.api,
                Fault::Device,
                "reading the colour profile",
                get_frame_stream_profile(color)
            )?;
            let mut i = Rs2Intrinsics::default();
            rs!(
                cam.api,
                Fault::Device,
                "reading the colour intrinsics",
                get_video_stream_intrinsics(profile, &mut i)
            )?;
            let _ = depth;
            Ok(frame_format(&i))
        })?;
        if format.width == 0 || format.height == 0 {
            return Err(fault(
                Fault::Device,
                format!(
                    "realsense: colour stream of {}x{}",
                    format.width, format.height
                ),
            ));
        }
        self.format = format;
        Ok(())
    }

    /// Waits for a frame set and aligns its depth to the colour stream.
    fn aligned_frames(&mut self) -> Result<*mut Opaque, DriverFault> {
        let a = &self.api;
        let set = rs!(
            a,
            Fault::Timeout,
            "waiting for frames",
            pipeline_wait_for_frames(self.pipeline, WAIT_MS)
        )?;
        // The align block takes the frame set.
        rs!(
            a,
            Fault::Device,
            "aligning depth to colour",
            process_frame(self.align, set)
        )?;
        rs!(
            a,
            Fault::Timeout,
            "waiting for the aligned frames",
            wait_for_frame(self.queue, WAIT_MS)
        )
    }

    /// Hands the depth and colour frames of the composite `frames` to `f`, then releases them.
    fn with_frames<R>(
        &mut self,
        frames: *mut Opaque,
        f: impl FnOnce(&mut Self, *mut Opaque, *mut Opaque) -> Result<R, DriverFault>,
    ) -> Result<R, DriverFault> {
        let mut found: [*mut Opaque; 2] = [std::ptr::null_mut(); 2];
        let mut extracted = Vec::new();
        let result = (|| {
            let a = &self.api;
            let n = rs!(
                a,
                Fault::Device,
                "counting frames",
                embedded_frames_count(frames)
            )?;
            for i in 0..n {
                let fr = rs!(
                    a,
                    Fault::Device,
                    "extracting a frame",
                    extract_frame(frames, i)
                )?;
                extracted.push(fr);
                let profile = rs!(
                    a,
                    Fault::Device,
                    "reading a profile",
                    get_frame_stream_profile(fr)
                )?;
                let (mut stream, mut format, mut index, mut uid, mut fps) = (0, 0, 0, 0, 0);
                rs!(
                    a,
                    Fault::Device,
                    "reading a profile",
                    get_stream_profile_data(
                        profile,
                        &mut stream,
                        &mut format,
                        &mut index,
                        &mut uid,
                        &mut fps
                    )
                )?;
                match (stream, format) {
                    (RS2_STREAM_DEPTH, RS2_FORMAT_Z16) => found[0] = fr,
                    (RS2_STREAM_COLOR, RS2_FORMAT_RGB8) => found[1] = fr,
                    _ => {}
                }
            }
            if found.iter().any(|f| f.is_null()) {
                return Err(fault(
                    Fault::Device,
                    "realsense: a frame set without Z16 depth and RGB8 colour",
                ));
            }
            Ok(())
        })();
        let result = result.and_then(|()| f(self, found[0], found[1]));
        // SAFETY: each extracted frame and the composite hold one reference each.
        unsafe {
            for fr in extracted {
                (self.api.release_frame)(fr);
            }
            (self.api.release_frame)(frames);
        }
        result
    }
}

/// The data of a video frame: bytes, stride.
fn frame_bytes<'f>(api: &Api, frame: *mut Opaque) -> Result<(&'f [u8], usize), DriverFault> {
    let data = rs!(
        api,
        Fault::Device,
        "reading frame data",
        get_frame_data(frame)
    )?;
    let size = rs!(
        api,
        Fault::Device,
        "reading frame data",
        get_frame_data_size(frame)
    )?;
    let stride = rs!(
        api,
        Fault::Device,
        "reading frame data",
        get_frame_stride_in_bytes(frame)
    )?;
    if data.is_null() || size <= 0 || stride <= 0 {
        return Err(fault(Fault::Device, "realsense: an empty frame"));
    }
    // SAFETY: the frame holds `size` bytes at `data` until it is released, which the caller
    // does after using the slice.
    Ok((
        unsafe { std::slice::from_raw_parts(data as *const u8, size as usize) },
        stride as usize,
    ))
}

impl CameraDriver for RealsenseCamera {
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
        convert::check_payload("realsense", payload, layout)?;
        let frames = self.aligned_frames()?;
        self.with_frames(frames, |cam, depth, color| {
            let size = |e: convert::FrameSizeError| fault(Fault::Device, format!("realsense: {e}"));
            let units = rs!(
                cam.api,
                Fault::Device,
                "reading the depth units",
                depth_frame_get_units(depth)
            )?;
            let (bytes, stride) = frame_bytes(&cam.api, depth)?;
            convert::copy_depth(bytes, stride, f64::from(units), layout, payload).map_err(size)?;
            let (bytes, stride) = frame_bytes(&cam.api, color)?;
            convert::copy_rgb(bytes, stride, layout, payload).map_err(size)?;
            Ok(())
        })?;
        *header = self.format;
        header.stamp.k = k;
        Ok(())
    }
}

impl Drop for RealsenseCamera {
    fn drop(&mut self) {
        let a = &self.api;
        // SAFETY: each handle is live (or null) and not used after this; the pipeline stops
        // before the blocks it feeds are deleted.
        unsafe {
            if !self.pipeline.is_null() && !self.profile.is_null() {
                let mut e: Err = std::ptr::null_mut();
                (a.pipeline_stop)(self.pipeline, &mut e);
                if !e.is_null() {
                    (a.free_error)(e);
                }
            }
            if !self.profile.is_null() {
                (a.delete_pipeline_profile)(self.profile);
            }
            if !self.align.is_null() {
                (a.delete_processing_block)(self.align);
            }
            if !self.queue.is_null() {
                (a.delete_frame_queue)(self.queue);
            }
            if !self.pipeline.is_null() {
                (a.delete_pipeline)(self.pipeline);
            }
            if !self.context.is_null() {
                (a.delete_context)(self.context);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::FrameRef;

    #[test]
    fn intrinsics_become_the_frame_format() {
        // A D435's colour stream at 640x480.
        let i = Rs2Intrinsics {
            width: 640,
            height: 480,
            ppx: 321.2,
            ppy: 242.7,
            fx: 615.4,
            fy: 615.6,
            model: 2,
            coeffs: [0.0; 5],
        };
        let f = frame_format(&i);
        assert_eq!((f.width, f.height, f.depth_scale), (640, 480, 0.001));
        assert_eq!(
            (f.fx as f32, f.fy as f32, f.cx as f32, f.cy as f32),
            (615.4, 615.6, 321.2, 242.7)
        );
    }

    #[test]
    fn z16_with_the_depth_units_becomes_millimetres() {
        let i = Rs2Intrinsics {
            width: 3,
            height: 1,
            ..Rs2Intrinsics::default()
        };
        let header = frame_format(&i);
        let layout = header.layout();
        let mut payload = vec![0u8; layout.len()];
        // The D400 default unit is 1 mm; the L515's 0.25 mm; 0.1 mm for short range.
        for (unit, raw, mm) in [
            (0.001f32, [1500u16, 0, 65535], [1500u16, 0, 65535]),
            (0.000_25, [4000, 2, 8], [1000, 1, 2]),
            (0.000_1, [12346, 0, 4], [1235, 0, 0]),
        ] {
            let src: Vec<u8> = raw.iter().flat_map(|v| v.to_ne_bytes()).collect();
            convert::copy_depth(&src, 6, f64::from(unit), layout, &mut payload).unwrap();
            let frame = FrameRef::new(&header, &payload);
            let got: Vec<u16> = (0..3).map(|x| frame.depth_raw(x, 0)).collect();
            assert_eq!(got, mm, "unit {unit}");
        }
    }

    #[test]
    fn a_missing_library_names_it_and_intel() {
        // SAFETY: only this test of the crate reads the variable.
        unsafe { std::env::set_var("IMSL_REALSENSE_LIBRARY", "/nonexistent/librealsense2.so") };
        let e = RealsenseCamera::open(None).err().expect("no such library");
        unsafe { std::env::remove_var("IMSL_REALSENSE_LIBRARY") };
        assert_eq!(e.fault, Fault::Disconnected);
        assert!(e.message.contains("/nonexistent/librealsense2.so"), "{e}");
        assert!(e.message.contains("Intel's librealsense2"), "{e}");
    }
}
