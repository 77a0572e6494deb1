//! The imsl wire protocol: the fixed-layout messages the five processes exchange, and the one
//! place that names every topic.
//!
//! Every message is `#[repr(C)]` plain data (no pointers, no heap, valid when copied byte for
//! byte) and carries a [`Stamp`] with the control cycle `k` and the protocol version. The
//! transport wraps these types for iceoryx2; this crate does not depend on it.
//!
//! Cycle `k`: the actuator reports the pose reached for command `k-1` ([`ActuatorState`]), the
//! camera delivers the frame taken there ([`FrameHeader`] plus an RGB-D payload laid out by
//! [`FrameLayout`]), feature extraction publishes a [`FeatureSet`], aspect inference a [`Belief`],
//! and the learner its update and [`Command`] `k`.

/// Version of this protocol; receivers reject messages of another version.
pub const PROTOCOL_VERSION: u32 = 1;
/// Most features one frame can carry.
pub const MAX_FEATURES: usize = 256;
/// Most aspects a belief can carry.
pub const MAX_ASPECTS: usize = 512;
/// Marks "no action" (cycle 0 has no preceding command).
pub const NO_ACTION: u32 = u32::MAX;

/// Marker for types that are safe to share as raw bytes between processes.
///
/// # Safety
/// Implementors are `#[repr(C)]`, contain no pointers, references or heap handles, and every
/// field is valid for any bit pattern a writer of the same type can produce.
pub unsafe trait PlainMessage: Copy + Send + 'static {}

/// Bits of [`Stamp::flags`].
///
/// Added within protocol version 1 (new bits, old meanings kept): [`NO_IMAGE`],
/// [`ACTION_FAILED`], [`RETRY`] and [`HOLD`]. A reader that knows only [`FAULT`] still skips a
/// faulted cycle, as before.
///
/// [`NO_IMAGE`]: flags::NO_IMAGE
/// [`ACTION_FAILED`]: flags::ACTION_FAILED
/// [`RETRY`]: flags::RETRY
/// [`HOLD`]: flags::HOLD
/// [`FAULT`]: flags::FAULT
pub mod flags {
    /// This cycle is no observation the learner counts: the action that led to it failed
    /// ([`ACTION_FAILED`]) or the camera delivered no image ([`NO_IMAGE`]), or both. Aspect
    /// inference leaves its aspects unchanged and the learner re-issues its pending command.
    pub const FAULT: u32 = 1;
    /// The learner has finished (habituated or reached its action budget); downstream stops.
    pub const DONE: u32 = 2;
    /// Aspect inference created a new aspect in this cycle.
    pub const NEW_ASPECT: u32 = 4;
    /// The camera driver faulted: the frame carries no image (its payload is not a picture);
    /// feature extraction passes it on with no features. Always set with [`FAULT`].
    pub const NO_IMAGE: u32 = 8;
    /// The actuator reported a fault for the command that led to this cycle: the commanded
    /// pose was not reached. Always set with [`FAULT`].
    pub const ACTION_FAILED: u32 = 16;
    /// On a command: re-issued after a faulted cycle, not a new action (the learner's counts,
    /// belief and action budget are unchanged).
    pub const RETRY: u32 = 32;
    /// On a command: do not move; report the current pose again so the camera can observe the
    /// outcome of the pending action (after a camera fault). `action` and `theta` name the
    /// pending action, or are [`super::NO_ACTION`] and NaN before the first one.
    pub const HOLD: u32 = 64;
}

/// The header every message starts with.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Stamp {
    /// Control cycle this message belongs to.
    pub k: u64,
    /// Nanoseconds on the publishing shell's clock when it published (0 where no clock is used).
    pub t_ns: u64,
    /// [`PROTOCOL_VERSION`] of the writer.
    pub version: u32,
    /// [`flags`] bits.
    pub flags: u32,
}

impl Stamp {
    /// A stamp for cycle `k` with no flags and no time.
    pub fn new(k: u64) -> Self {
        Stamp {
            k,
            t_ns: 0,
            version: PROTOCOL_VERSION,
            flags: 0,
        }
    }

    /// Whether `flag` is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

/// Why an actuator could not reach its commanded pose.
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Fault {
    /// The pose was reached.
    #[default]
    None = 0,
    /// The device did not confirm the move in time.
    Timeout = 1,
    /// The commanded pose lies beyond an axis limit.
    Limit = 2,
    /// The device is unplugged or stopped answering.
    Disconnected = 3,
    /// The device answered with an error.
    Device = 4,
}

impl Fault {
    /// The fault for a raw code; unknown codes read as [`Fault::Device`].
    pub fn from_code(code: u32) -> Self {
        match code {
            0 => Fault::None,
            1 => Fault::Timeout,
            2 => Fault::Limit,
            3 => Fault::Disconnected,
            _ => Fault::Device,
        }
    }
}

/// Actuator to camera: the pose reached after command `k-1`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActuatorState {
    pub stamp: Stamp,
    /// Pose reached (pan angle or turntable angle, radians).
    pub theta: f64,
    /// Pose that was commanded.
    pub commanded_theta: f64,
    /// Action index of command `k-1`, or [`NO_ACTION`] at cycle 0.
    pub action: u32,
    /// [`Fault`] code; `0` when the pose was reached.
    pub fault: u32,
}

/// Camera to feature extraction: the header of an RGB-D frame; the pixels follow as a byte
/// payload laid out by [`FrameLayout`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameHeader {
    pub stamp: Stamp,
    pub width: u32,
    pub height: u32,
    /// Pinhole intrinsics in pixels.
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Metres per depth unit (0.001 for millimetres); depth 0 means no reading.
    pub depth_scale: f64,
    /// Pose the actuator reported for this frame.
    pub theta: f64,
    /// Action index that led to this frame, or [`NO_ACTION`].
    pub action: u32,
    /// The frame's place among the frames of cycle `k` ([`FrameHeader::seq`]): 0 for the first
    /// frame taken after the actuator reported the pose (the cycle's frame; every lockstep frame),
    /// 1, 2, ... for the later ones a free-running camera takes at the same pose. Writers that
    /// know nothing of it write 0, so the layout and [`PROTOCOL_VERSION`] are unchanged.
    pub _reserved: u32,
}

impl FrameHeader {
    /// Sequence number of this frame within its cycle: 0 is the cycle's frame.
    pub fn seq(&self) -> u32 {
        self._reserved
    }

    /// Sets the sequence number within the cycle.
    pub fn set_seq(&mut self, seq: u32) {
        self._reserved = seq;
    }

    /// The payload layout this header describes.
    pub fn layout(&self) -> FrameLayout {
        FrameLayout {
            width: self.width,
            height: self.height,
        }
    }
}

/// Layout of an RGB-D frame payload: `width*height*3` bytes of RGB (row-major, 8 bits per
/// channel), then `width*height` depth values as little-endian `u16`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameLayout {
    pub width: u32,
    pub height: u32,
}

impl FrameLayout {
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Bytes of the RGB plane.
    pub fn rgb_len(&self) -> usize {
        self.pixels() * 3
    }

    /// Bytes of the depth plane.
    pub fn depth_len(&self) -> usize {
        self.pixels() * 2
    }

    /// Bytes of the whole payload.
    pub fn len(&self) -> usize {
        self.rgb_len() + self.depth_len()
    }

    /// Whether the frame has no pixels.
    pub fn is_empty(&self) -> bool {
        self.pixels() == 0
    }

    /// Splits a payload into its RGB and depth planes.
    ///
    /// # Panics
    /// If `bytes` is shorter than [`FrameLayout::len`]; callers size payloads from this layout.
    pub fn split<'a>(&self, bytes: &'a [u8]) -> (&'a [u8], &'a [u8]) {
        let (rgb, rest) = bytes.split_at(self.rgb_len());
        (rgb, &rest[..self.depth_len()])
    }

    /// Splits a payload into its writable RGB and depth planes.
    ///
    /// # Panics
    /// If `bytes` is shorter than [`FrameLayout::len`].
    pub fn split_mut<'a>(&self, bytes: &'a mut [u8]) -> (&'a mut [u8], &'a mut [u8]) {
        let rgb_len = self.rgb_len();
        let depth_len = self.depth_len();
        let (rgb, rest) = bytes.split_at_mut(rgb_len);
        (rgb, &mut rest[..depth_len])
    }
}

/// A borrowed RGB-D frame: header and planes.
#[derive(Clone, Copy, Debug)]
pub struct FrameRef<'a> {
    pub header: &'a FrameHeader,
    pub rgb: &'a [u8],
    pub depth: &'a [u8],
}

impl<'a> FrameRef<'a> {
    /// A frame over a payload laid out as `header` says.
    pub fn new(header: &'a FrameHeader, payload: &'a [u8]) -> Self {
        let (rgb, depth) = header.layout().split(payload);
        FrameRef { header, rgb, depth }
    }

    /// Raw depth at pixel `(x, y)`.
    pub fn depth_raw(&self, x: u32, y: u32) -> u16 {
        let i = 2 * (y as usize * self.header.width as usize + x as usize);
        u16::from_le_bytes([self.depth[i], self.depth[i + 1]])
    }

    /// RGB at pixel `(x, y)`.
    pub fn rgb_at(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y as usize * self.header.width as usize + x as usize);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// One detected feature: a LoG blob with its colour and, where depth is valid, its 3D position.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Feature {
    /// Image position in pixels (x right, y down) and LoG scale.
    pub x: f32,
    pub y: f32,
    pub sigma: f32,
    /// Scale-normalized LoG response at the peak.
    pub response: f32,
    /// Mean colour inside the blob, each channel in [0, 1].
    pub rgb: [f32; 3],
    /// Position in the camera frame (metres; x right, y down, z forward); NaN without depth.
    pub xyz: [f32; 3],
}

/// Feature extraction to aspect inference: the features of frame `k`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureSet {
    pub stamp: Stamp,
    /// Pose the actuator reported for the frame.
    pub theta: f64,
    /// Action index that led to the frame, or [`NO_ACTION`].
    pub action: u32,
    /// Number of valid entries in `features`.
    pub count: u32,
    pub features: [Feature; MAX_FEATURES],
}

impl Default for FeatureSet {
    fn default() -> Self {
        FeatureSet {
            stamp: Stamp::default(),
            theta: 0.0,
            action: NO_ACTION,
            count: 0,
            features: [Feature::default(); MAX_FEATURES],
        }
    }
}

impl FeatureSet {
    /// The valid features.
    pub fn features(&self) -> &[Feature] {
        &self.features[..self.count as usize]
    }
}

/// Aspect inference to learner: the belief P(s | z_k) over the aspects known so far.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Belief {
    pub stamp: Stamp,
    /// Pose the actuator reported for the frame (for monitoring and evaluation only).
    pub theta: f64,
    /// Action index that led to this observation, or [`NO_ACTION`].
    pub action: u32,
    /// Number of aspects known; `probs[..count]` is the belief and sums to 1.
    pub count: u32,
    pub probs: [f64; MAX_ASPECTS],
}

impl Default for Belief {
    fn default() -> Self {
        Belief {
            stamp: Stamp::default(),
            theta: 0.0,
            action: NO_ACTION,
            count: 0,
            probs: [0.0; MAX_ASPECTS],
        }
    }
}

impl Belief {
    /// The belief over the known aspects.
    pub fn probs(&self) -> &[f64] {
        &self.probs[..self.count as usize]
    }
}

/// Learner to actuator: command `k`, with the learner's progress for monitors.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    pub stamp: Stamp,
    /// Action index into the action bins.
    pub action: u32,
    /// Aspects known after the update of cycle `k`.
    pub aspects: u32,
    /// The action's parameter (target pan or turntable angle, radians).
    pub theta: f64,
    /// M1: the largest residual reward after the update.
    pub m1: f64,
    /// M2 over aspects after the update: minimum, median and maximum.
    pub m2_min: f64,
    pub m2_median: f64,
    pub m2_max: f64,
}

// SAFETY: each type is `#[repr(C)]`, holds only integers, floats and arrays of them.
unsafe impl PlainMessage for ActuatorState {}
unsafe impl PlainMessage for FrameHeader {}
unsafe impl PlainMessage for FeatureSet {}
unsafe impl PlainMessage for Belief {}
unsafe impl PlainMessage for Command {}

/// The topics of a run, in pipeline order. Each is the iceoryx2 service `imsl/<run>/<name>`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Topic {
    ActuatorState,
    Frame,
    Features,
    Belief,
    Command,
}

impl Topic {
    /// Every topic, in pipeline order.
    pub const ALL: [Topic; 5] = [
        Topic::ActuatorState,
        Topic::Frame,
        Topic::Features,
        Topic::Belief,
        Topic::Command,
    ];

    /// The topic's name inside a run.
    pub fn name(self) -> &'static str {
        match self {
            Topic::ActuatorState => "actuator_state",
            Topic::Frame => "frame",
            Topic::Features => "features",
            Topic::Belief => "belief",
            Topic::Command => "command",
        }
    }

    /// The topic named `name`, if any.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The full service name of this topic in run `run`.
    pub fn service_name(self, run: &str) -> String {
        format!("imsl/{run}/{}", self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_layout_splits_planes() {
        let layout = FrameLayout {
            width: 4,
            height: 2,
        };
        assert_eq!(layout.len(), 4 * 2 * 5);
        let mut bytes = vec![0u8; layout.len()];
        let (rgb, depth) = layout.split_mut(&mut bytes);
        rgb[3 * 5] = 9;
        depth[2 * 5..2 * 5 + 2].copy_from_slice(&1234u16.to_le_bytes());
        let header = FrameHeader {
            width: 4,
            height: 2,
            ..Default::default()
        };
        let frame = FrameRef::new(&header, &bytes);
        assert_eq!(frame.rgb_at(1, 1), [9, 0, 0]);
        assert_eq!(frame.depth_raw(1, 1), 1234);
    }

    #[test]
    fn topics_name_services_per_run() {
        assert_eq!(Topic::Frame.service_name("r1"), "imsl/r1/frame");
        for t in Topic::ALL {
            assert_eq!(Topic::from_name(t.name()), Some(t));
        }
    }
}
