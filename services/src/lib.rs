//! The imsl process set: the five services as thin shells over `imsl-common`, and the `imsl`
//! command line, grouped in folders by role. Their transport is the `imsl-transport` crate.

pub mod cli;
pub mod experiment;
pub mod introspect;
pub mod node;
pub mod report;
pub mod run;
pub mod supervise;
pub mod tools;

// The former flat module paths, kept while the code moves over to the folders above.
pub use cli::commands;
pub use imsl_transport as transport;
pub use introspect::latency as introspect_latency;
pub use introspect::observe;
pub use node::entry as service;
pub use node::outputs as node_outputs;
pub use node::{affinity, clock, freerun, placement, ports, sd_notify, timing};
pub use report::{finish, monitor, outputs, plot};
pub use run::{config, inproc, launch, record, replay, status};
pub use supervise::{deploy, health, supervisor};
pub use tools::{devsim_kinect, import};
