//! The imsl zenoh bridge: the one crate that names zenoh. A bridge runs on each host of a run
//! split over hosts and forwards the topics that cross hosts between the host's iceoryx2 domain
//! (through `imsl_transport`'s ports) and zenoh key expressions `imsl/<run>/<topic>`.
//!
//! - Lossless and in order: reliable zenoh publishers with `CongestionControl::Block`, one per
//!   topic, fed by one thread in the order the local subscribers deliver.
//! - Each message once: the receiving bridge drops a message whose stamp (`k`, flags) it has
//!   forwarded already, or whose `k` is older than one it forwarded.
//! - Nothing lost on a link fault: each bridge answers queries for the last message it sent per
//!   topic, and queries its peers' last messages whenever a peer's liveliness token appears
//!   (start-up, a restarted bridge, a link that came back); the stages drop duplicates.
//! - A frame is read from its shared-memory sample and serialized once ([`codec`]), compressed
//!   as [`Compress`] says.

mod bridge;
pub mod codec;
pub mod config;
mod error;

pub use bridge::{LINK_FILE, LinkState, run_bridge};
pub use codec::Compress;
pub use config::{BridgeConfig, LinkConfig, TlsFiles, is_loopback, key_of, token_of};
pub use error::BridgeError;
