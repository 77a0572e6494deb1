//! Kinect v1 through libfreenect (`freenect[:INDEX]`), loaded at run time: the 640x480 RGB and
//! 11-bit depth streams, the depth converted to millimetres ([`super::kinect`]).
//!
//! The library is `libfreenect.so.0.5` (Debian package `libfreenect0.5`), or the path in
//! `IMSL_FREENECT_LIBRARY`. Debian's fakenect (`/usr/lib/x86_64-linux-gnu/fakenect/
//! libfreenect.so.0.5`) is a drop-in library that replays the dump folder named by
//! `FAKENECT_PATH` instead of a device; this driver recognises it and checks the folder first,
//! because fakenect exits the process when it cannot read it.
//!
//! libfreenect hands frames to callbacks from inside `freenect_process_events`, on the calling
//! thread; the callbacks copy the frame into this driver's buffers before returning (the
//! library reuses its buffers). A capture waits for a colour and a depth frame that both arrive after the call
//! started (the free-running camera's first frames taken at the reported pose).
//!
//! The end of a fakenect dump: fakenect (0.5.3, Debian's) plays one line of `INDEX.txt` per
//! `freenect_process_events` call (`_timeout` is the same call) and, once the index is
//! exhausted, prints "No more lines" and returns -1 on every call; it does not loop. A -1 also
//! comes from a frame file it could not read whole, which uses up that line, so the driver
//! counts its calls: a -1 after every line of the index was handed out is the end. The dump
//! then cannot deliver again (its position is global to the process), so the camera reports the
//! end as its fault and sets [`FreenectCamera::end_signal`], which a run uses to stop with that
//! message rather than retrying the capture forever.

use super::kinect::{self, HEIGHT, WIDTH};
use imsl_common::driver::{CameraDriver, DriverFault};
use imsl_common::msg::{Fault, FrameHeader};
use libloading::Library;
use std::ffi::{c_int, c_void};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// `freenect_frame_mode` of libfreenect 0.5.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
struct FrameMode {
    reserved: u32,
    resolution: c_int,
    format: i32,
    bytes: i32,
    width: i16,
    height: i16,
    data_bits_per_pixel: i8,
    padding_bits_per_pixel: i8,
    framerate: i8,
    is_valid: i8,
}

const RESOLUTION_MEDIUM: c_int = 1;
const VIDEO_RGB: c_int = 0;
const DEPTH_11BIT: c_int = 0;
const DEVICE_CAMERA: c_int = 2;
/// How many event rounds a capture waits for its two frames (30 Hz streams; a round waits at
/// most [`EVENT_TIMEOUT_US`]).
const MAX_ROUNDS: usize = 200;
const EVENT_TIMEOUT_US: i64 = 50_000;

type Ctx = c_void;
type Dev = c_void;
type FrameCb = unsafe extern "C" fn(*mut Dev, *mut c_void, u32);

#[repr(C)]
struct Timeval {
    tv_sec: i64,
    tv_usec: i64,
}

/// The libfreenect functions this driver calls.
struct Api {
    init: unsafe extern "C" fn(*mut *mut Ctx, *mut c_void) -> c_int,
    shutdown: unsafe extern "C" fn(*mut Ctx) -> c_int,
    select_subdevices: unsafe extern "C" fn(*mut Ctx, c_int),
    num_devices: unsafe extern "C" fn(*mut Ctx) -> c_int,
    open_device: unsafe extern "C" fn(*mut Ctx, *mut *mut Dev, c_int) -> c_int,
    close_device: unsafe extern "C" fn(*mut Dev) -> c_int,
    set_depth_callback: unsafe extern "C" fn(*mut Dev, FrameCb),
    set_video_callback: unsafe extern "C" fn(*mut Dev, FrameCb),
    find_video_mode: unsafe extern "C" fn(c_int, c_int) -> FrameMode,
    find_depth_mode: unsafe extern "C" fn(c_int, c_int) -> FrameMode,
    set_video_mode: unsafe extern "C" fn(*mut Dev, FrameMode) -> c_int,
    set_depth_mode: unsafe extern "C" fn(*mut Dev, FrameMode) -> c_int,
    start_depth: unsafe extern "C" fn(*mut Dev) -> c_int,
    start_video: unsafe extern "C" fn(*mut Dev) -> c_int,
    stop_depth: unsafe extern "C" fn(*mut Dev) -> c_int,
    stop_video: unsafe extern "C" fn(*mut Dev) -> c_int,
    process_events_timeout: unsafe extern "C" fn(*mut Ctx, *mut Timeval) -> c_int,
    /// Whether this is fakenect (it lacks the device-listing functions of the real library).
    fake: bool,
}

fn fault(kind: Fault, msg: impl Into<String>) -> DriverFault {
    DriverFault::new(kind, msg)
}

impl Api {
    fn load(lib: &Library, name: &str) -> Result<Api, DriverFault> {
        macro_rules! sym {
            ($n:literal) => {
                // SAFETY: the symbol is libfreenect 0.5's function of this name; its C
                // signature is the field's type.
                *unsafe { lib.get(concat!($n, "\0").as_bytes()) }.map_err(|e| {
                    fault(Fault::Device, format!("freenect: {name} lacks {}: {e}", $n))
                })?
            };
        }
        // SAFETY: only probes whether the symbol exists.
        let fake =
            unsafe { lib.get::<*const c_void>(b"freenect_list_device_attributes\0") }.is_err();
        Ok(Api {
            init: sym!("freenect_init"),
            shutdown: sym!("freenect_shutdown"),
            select_subdevices: sym!("freenect_select_subdevices"),
            num_devices: sym!("freenect_num_devices"),
            open_device: sym!("freenect_open_device"),
            close_device: sym!("freenect_close_device"),
            set_depth_callback: sym!("freenect_set_depth_callback"),
            set_video_callback: sym!("freenect_set_video_callback"),
            find_video_mode: sym!("freenect_find_video_mode"),
            find_depth_mode: sym!("freenect_find_depth_mode"),
            set_video_mode: sym!("freenect_set_video_mode"),
            set_depth_mode: sym!("freenect_set_depth_mode"),
            start_depth: sym!("freenect_start_depth"),
            start_video: sym!("freenect_start_video"),
            stop_depth: sym!("freenect_stop_depth"),
            stop_video: sym!("freenect_stop_video"),
            process_events_timeout: sym!("freenect_process_events_timeout"),
            fake,
        })
    }
}

/// Frames copied out of the callbacks.
struct Buffers {
    rgb: Vec<u8>,
    depth: Vec<u16>,
    rgb_new: bool,
    depth_new: bool,
}

unsafe extern "C" fn on_video(dev: *mut Dev, data: *mut c_void, _timestamp: u32) {
    // SAFETY: the library passes a complete RGB frame of the mode set.
    unsafe {
        with_buffers(dev, |b| {
            let n = b.rgb.len();
            b.rgb
                .copy_from_slice(std::slice::from_raw_parts(data as *const u8, n));
            b.rgb_new = true;
        })
    }
}

unsafe extern "C" fn on_depth(dev: *mut Dev, data: *mut c_void, _timestamp: u32) {
    // SAFETY: as for `on_video`; an 11-bit depth frame is one native-endian u16 per pixel,
    // not necessarily aligned (fakenect hands out a pointer into the file it read).
    unsafe {
        with_buffers(dev, |b| {
            let n = b.depth.len();
            let bytes = std::slice::from_raw_parts(data as *const u8, 2 * n);
            for (d, raw) in b.depth.iter_mut().zip(bytes.chunks_exact(2)) {
                *d = u16::from_ne_bytes([raw[0], raw[1]]);
            }
            b.depth_new = true;
        })
    }
}

thread_local! {
    /// The buffers of the camera whose events this thread is processing: libfreenect calls
    /// the callbacks from inside `freenect_process_events`, on the calling thread.
    static CURRENT: std::cell::Cell<*mut Buffers> = const { std::cell::Cell::new(std::ptr::null_mut()) };
}

unsafe fn with_buffers(_dev: *mut Dev, f: impl FnOnce(&mut Buffers)) {
    let b = CURRENT.with(|c| c.get());
    // SAFETY: set by `capture` to its own live buffers for the duration of the event call
    // that runs this callback, and cleared after it.
    if let Some(b) = unsafe { b.as_mut() } {
        f(b);
    }
}

/// Set once a fakenect dump has been played to its end: why the camera can deliver no more
/// frames (one line, without the `freenect: ` prefix of the driver's fault).
pub type DumpEnd = Arc<OnceLock<String>>;

/// The fakenect dump being replayed, and how far.
struct Dump {
    path: PathBuf,
    /// Lines of its `INDEX.txt`, as fakenect reads them (one per event call).
    entries: u64,
    /// Event calls made so far.
    calls: u64,
    end: DumpEnd,
}

/// A Kinect v1 camera.
pub struct FreenectCamera {
    api: Api,
    ctx: *mut Ctx,
    dev: *mut Dev,
    buffers: Box<Buffers>,
    index: u32,
    describe: String,
    /// With fakenect: the dump it replays.
    dump: Option<Dump>,
    // Keeps the library loaded while its functions are in use; dropped last.
    _lib: Library,
}

// SAFETY: the context and device are used only through `&mut self`, from one thread at a time.
unsafe impl Send for FreenectCamera {}

impl FreenectCamera {
    /// Opens Kinect number `index` (0 is the first).
    pub fn open(index: u32) -> Result<FreenectCamera, DriverFault> {
        let (lib, name) = super::load_library(
            "freenect",
            "IMSL_FREENECT_LIBRARY",
            &["libfreenect.so.0.5", "libfreenect.so"],
            "the Debian package libfreenect0.5",
        )?;
        let api = Api::load(&lib, &name)?;
        let dump = if api.fake {
            Some(check_fakenect_path()?)
        } else {
            None
        };
        let mut ctx = std::ptr::null_mut();
        // SAFETY: libfreenect initialisation with the default USB context.
        if unsafe { (api.init)(&mut ctx, std::ptr::null_mut()) } < 0 || ctx.is_null() {
            return Err(fault(
                Fault::Disconnected,
                "freenect: cannot initialise libfreenect (no USB access?)",
            ));
        }
        // SAFETY: `ctx` is the live context just made.
        let n = unsafe {
            (api.select_subdevices)(ctx, DEVICE_CAMERA);
            (api.num_devices)(ctx)
        };
        if n <= 0 || index >= n as u32 {
            // SAFETY: the context is not used after this.
            unsafe { (api.shutdown)(ctx) };
            return Err(fault(
                Fault::Disconnected,
                if n <= 0 {
                    "freenect: no Kinect found (is one plugged in, with USB access?)".to_string()
                } else {
                    format!("freenect: no Kinect with index {index}: {n} found")
                },
            ));
        }
        let mut dev = std::ptr::null_mut();
        // SAFETY: `index` is below the device count.
        if unsafe { (api.open_device)(ctx, &mut dev, index as c_int) } < 0 || dev.is_null() {
            unsafe { (api.shutdown)(ctx) };
            return Err(fault(
                Fault::Disconnected,
                format!("freenect: cannot open Kinect {index} (in use, or no USB access?)"),
            ));
        }
        let pixels = (WIDTH * HEIGHT) as usize;
        let mut cam = FreenectCamera {
            api,
            ctx,
            dev,
            buffers: Box::new(Buffers {
                rgb: vec![0; 3 * pixels],
                depth: vec![kinect::RAW_NO_DEPTH; pixels],
                rgb_new: false,
                depth_new: false,
            }),
            index,
            describe: format!("freenect:{index} ({name})"),
            dump,
            _lib: lib,
        };
        cam.start()?;
        Ok(cam)
    }

    /// The signal set when the fakenect dump this camera replays has ended (never set for a
    /// device). Every capture after that fails with the same message.
    pub fn end_signal(&self) -> DumpEnd {
        match &self.dump {
            Some(dump) => dump.end.clone(),
            None => DumpEnd::default(),
        }
    }

    fn start(&mut self) -> Result<(), DriverFault> {
        let a = &self.api;
        // SAFETY: the device is open; the modes come from the library.
        unsafe {
            let video = (a.find_video_mode)(RESOLUTION_MEDIUM, VIDEO_RGB);
            let depth = (a.find_depth_mode)(RESOLUTION_MEDIUM, DEPTH_11BIT);
            check_mode(&video, 3, "colour")?;
            check_mode(&depth, 2, "depth")?;
            if (a.set_video_mode)(self.dev, video) < 0 || (a.set_depth_mode)(self.dev, depth) < 0 {
                return Err(fault(
                    Fault::Device,
                    "freenect: cannot set the stream modes",
                ));
            }
            (a.set_video_callback)(self.dev, on_video);
            (a.set_depth_callback)(self.dev, on_depth);
            if (a.start_video)(self.dev) < 0 || (a.start_depth)(self.dev) < 0 {
                return Err(fault(
                    Fault::Disconnected,
                    format!("freenect: Kinect {} does not start streaming", self.index),
                ));
            }
        }
        Ok(())
    }
}

/// Checks a mode is the 640x480 stream of `bytes_per_pixel` this driver copies.
fn check_mode(mode: &FrameMode, bytes_per_pixel: i32, what: &str) -> Result<(), DriverFault> {
    let pixels = (WIDTH * HEIGHT) as i32;
    if mode.is_valid == 0
        || mode.width as u32 != WIDTH
        || mode.height as u32 != HEIGHT
        || mode.bytes < pixels * bytes_per_pixel
    {
        return Err(fault(
            Fault::Device,
            format!("freenect: no 640x480 {what} mode ({mode:?})"),
        ));
    }
    Ok(())
}

/// The number of lines fakenect reads from an index: one per `\n`, plus a last line without
/// one.
fn index_entries(text: &[u8]) -> u64 {
    let newlines = text.iter().filter(|&&b| b == b'\n').count() as u64;
    newlines + u64::from(text.last().is_some_and(|&b| b != b'\n'))
}

/// Fakenect exits the process when `FAKENECT_PATH` or its index is missing: check first, and
/// count the index's entries.
fn check_fakenect_path() -> Result<Dump, DriverFault> {
    let path = std::env::var_os("FAKENECT_PATH").ok_or_else(|| {
        fault(
            Fault::Disconnected,
            "freenect: the fakenect library replays a dump, but FAKENECT_PATH is not set",
        )
    })?;
    let index = Path::new(&path).join("INDEX.txt");
    if !index.is_file() {
        return Err(fault(
            Fault::Disconnected,
            format!(
                "freenect: FAKENECT_PATH has no fakenect dump ({} is missing)",
                index.display()
            ),
        ));
    }
    let text = std::fs::read(&index).map_err(|e| {
        fault(
            Fault::Disconnected,
            format!("freenect: cannot read {}: {e}", index.display()),
        )
    })?;
    Ok(Dump {
        path: PathBuf::from(path),
        entries: index_entries(&text),
        calls: 0,
        end: DumpEnd::default(),
    })
}

impl CameraDriver for FreenectCamera {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn format(&self) -> FrameHeader {
        kinect::format()
    }

    fn capture(
        &mut self,
        k: u64,
        _theta: f64,
        header: &mut FrameHeader,
        payload: &mut [u8],
    ) -> Result<(), DriverFault> {
        super::convert::check_payload("freenect", payload, kinect::format().layout())?;
        self.buffers.rgb_new = false;
        self.buffers.depth_new = false;
        let buffers: *mut Buffers = &mut *self.buffers;
        CURRENT.with(|c| c.set(buffers));
        let result = self.pump(buffers);
        CURRENT.with(|c| c.set(std::ptr::null_mut()));
        result?;
        *header = kinect::format();
        header.stamp.k = k;
        kinect::write_payload(&self.buffers.rgb, &self.buffers.depth, payload);
        Ok(())
    }
}

impl FreenectCamera {
    /// Processes events until a new colour and a new depth frame have arrived in `buffers`
    /// (this camera's buffers, written by the callbacks, so read through the pointer).
    fn pump(&mut self, buffers: *mut Buffers) -> Result<(), DriverFault> {
        if let Some(end) = self.dump.as_ref().and_then(|d| d.end.get()) {
            return Err(fault(Fault::Disconnected, format!("freenect: {end}")));
        }
        let mut rounds = 0;
        loop {
            // SAFETY: `buffers` points at this camera's boxed buffers, alive for the whole
            // call; the callbacks set the flags through it, so they are read anew each round.
            let done = unsafe {
                std::ptr::read_volatile(&(*buffers).rgb_new)
                    && std::ptr::read_volatile(&(*buffers).depth_new)
            };
            if done {
                break;
            }
            if rounds == MAX_ROUNDS {
                return Err(fault(
                    Fault::Timeout,
                    format!("freenect: Kinect {} delivered no frame pair", self.index),
                ));
            }
            rounds += 1;
            let mut tv = Timeval {
                tv_sec: 0,
                tv_usec: EVENT_TIMEOUT_US,
            };
            // SAFETY: the context is live; the callbacks run inside and write the buffers
            // `CURRENT` points at.
            let status = unsafe { (self.api.process_events_timeout)(self.ctx, &mut tv) };
            if let Some(dump) = &mut self.dump {
                dump.calls += 1;
            }
            if status < 0 {
                return Err(self.events_failed());
            }
        }
        Ok(())
    }

    /// The fault for an event call that failed: the end of a fakenect dump (also signalled),
    /// an entry of it fakenect could not read, or a device that stopped.
    fn events_failed(&mut self) -> DriverFault {
        let Some(dump) = &mut self.dump else {
            return fault(
                Fault::Disconnected,
                format!(
                    "freenect: Kinect {} stopped streaming (unplugged?)",
                    self.index
                ),
            );
        };
        if dump.calls > dump.entries {
            let end = format!(
                "the fakenect dump {} has ended: fakenect played all {} entries of its \
                 INDEX.txt and has no more frames",
                dump.path.display(),
                dump.entries
            );
            let _ = dump.end.set(end.clone());
            return fault(Fault::Disconnected, format!("freenect: {end}"));
        }
        fault(
            Fault::Device,
            format!(
                "freenect: fakenect could not read entry {} of {}",
                dump.calls,
                dump.path.join("INDEX.txt").display()
            ),
        )
    }
}

impl Drop for FreenectCamera {
    fn drop(&mut self) {
        // SAFETY: the device and context are live and not used after this.
        unsafe {
            (self.api.stop_video)(self.dev);
            (self.api.stop_depth)(self.dev);
            (self.api.close_device)(self.dev);
            (self.api.shutdown)(self.ctx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_entries_count_lines_as_fakenect_reads_them() {
        assert_eq!(index_entries(b""), 0);
        assert_eq!(index_entries(b"d-0-0-.pgm\nr-0-0-.ppm\n"), 2);
        // A last line without a newline is still read.
        assert_eq!(index_entries(b"d-0-0-.pgm\nr-0-0-.ppm"), 2);
        // An empty line is one call (fakenect returns -1 for it and goes on).
        assert_eq!(index_entries(b"a\n\nb\n"), 3);
    }
}
