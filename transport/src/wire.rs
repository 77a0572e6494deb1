//! How the plain `#[repr(C)]` messages of `imsl_common::msg` travel through iceoryx2: the
//! [`Wire`] newtype, the stable type names both ends agree on, and the topic of each type.

use iceoryx2::prelude::ZeroCopySend;
use imsl_common::msg::{
    ActuatorState, Belief, Command, FeatureSet, FrameHeader, PlainMessage, Stamp, Topic,
};
use std::fmt::Debug;

/// A message type that can travel through the transport (as a payload or a user header).
///
/// # Safety
/// Besides [`PlainMessage`], the all-zero bit pattern must be a valid value (publishers
/// zero-initialise loans in place), which holds for the protocol's integer-and-float messages.
pub unsafe trait WireType: PlainMessage + Debug {
    /// The type name iceoryx2 compares when a port connects. It is fixed here (instead of
    /// `core::any::type_name`, which depends on the crate path and compiler) so that every binary
    /// of the same protocol version agrees, and it carries the protocol version so that
    /// incompatible binaries refuse to connect instead of misreading bytes.
    const TYPE_NAME: &'static str;

    /// The message's [`Stamp`].
    fn stamp(&self) -> &Stamp;
    /// The message's [`Stamp`], to fill in (the shells set `t_ns` just before a send).
    fn stamp_mut(&mut self) -> &mut Stamp;
}

/// A fixed-size message published on its own topic.
pub trait Message: WireType {
    /// The topic this message type is published on.
    const TOPIC: Topic;
}

/// A message as iceoryx2 sees it: the same bytes, with a stable type name.
#[repr(transparent)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wire<T>(pub T);

// SAFETY: `Wire<T>` is `repr(transparent)` over a `PlainMessage`, which is `#[repr(C)]` plain
// data without pointers, references or heap handles, valid in every process that maps the memory.
// Both ends of a service use the same `TYPE_NAME` only for the same Rust type (and iceoryx2 also
// compares size and alignment).
unsafe impl<T: WireType> ZeroCopySend for Wire<T> {
    unsafe fn type_name() -> &'static str {
        T::TYPE_NAME
    }
}

// SAFETY (all five impls): the types hold only integers, floats and arrays of them, so the
// all-zero pattern is a valid value.
unsafe impl WireType for ActuatorState {
    const TYPE_NAME: &'static str = "imsl/v1/ActuatorState";
    fn stamp(&self) -> &Stamp {
        &self.stamp
    }
    fn stamp_mut(&mut self) -> &mut Stamp {
        &mut self.stamp
    }
}
unsafe impl WireType for FrameHeader {
    const TYPE_NAME: &'static str = "imsl/v1/FrameHeader";
    fn stamp(&self) -> &Stamp {
        &self.stamp
    }
    fn stamp_mut(&mut self) -> &mut Stamp {
        &mut self.stamp
    }
}
unsafe impl WireType for FeatureSet {
    const TYPE_NAME: &'static str = "imsl/v1/FeatureSet";
    fn stamp(&self) -> &Stamp {
        &self.stamp
    }
    fn stamp_mut(&mut self) -> &mut Stamp {
        &mut self.stamp
    }
}
unsafe impl WireType for Belief {
    const TYPE_NAME: &'static str = "imsl/v1/Belief";
    fn stamp(&self) -> &Stamp {
        &self.stamp
    }
    fn stamp_mut(&mut self) -> &mut Stamp {
        &mut self.stamp
    }
}
unsafe impl WireType for Command {
    const TYPE_NAME: &'static str = "imsl/v1/Command";
    fn stamp(&self) -> &Stamp {
        &self.stamp
    }
    fn stamp_mut(&mut self) -> &mut Stamp {
        &mut self.stamp
    }
}

impl Message for ActuatorState {
    const TOPIC: Topic = Topic::ActuatorState;
}
impl Message for FeatureSet {
    const TOPIC: Topic = Topic::Features;
}
impl Message for Belief {
    const TOPIC: Topic = Topic::Belief;
}
impl Message for Command {
    const TOPIC: Topic = Topic::Command;
}

#[cfg(test)]
mod tests {
    use super::*;
    use imsl_common::msg::PROTOCOL_VERSION;

    fn name_of<T: ZeroCopySend>() -> &'static str {
        // SAFETY: only reads the name.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    #[test]
    fn type_names_are_stable_and_carry_the_protocol_version() {
        let version = format!("/v{PROTOCOL_VERSION}/");
        let names = [
            name_of::<Wire<ActuatorState>>(),
            name_of::<Wire<FrameHeader>>(),
            name_of::<Wire<FeatureSet>>(),
            name_of::<Wire<Belief>>(),
            name_of::<Wire<Command>>(),
        ];
        for name in names {
            assert!(name.contains(&version), "{name} lacks {version}");
        }
        let mut unique = names.to_vec();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
        assert_eq!(name_of::<Wire<Command>>(), "imsl/v1/Command");
    }

    #[test]
    fn topics_of_message_types_are_distinct() {
        let topics = [
            ActuatorState::TOPIC,
            FeatureSet::TOPIC,
            Belief::TOPIC,
            Command::TOPIC,
            Topic::Frame,
        ];
        for (i, a) in topics.iter().enumerate() {
            for b in &topics[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn wire_has_the_layout_of_the_message() {
        assert_eq!(size_of::<Wire<FeatureSet>>(), size_of::<FeatureSet>());
        assert_eq!(align_of::<Wire<FeatureSet>>(), align_of::<FeatureSet>());
    }
}
