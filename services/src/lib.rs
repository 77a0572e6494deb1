//! The imsl process set: the five services as thin shells over `imsl-common`, their iceoryx2
//! transport, and the `imsl` command line.

pub mod affinity;
pub mod cli;
pub mod clock;
pub mod commands;
pub mod config;
pub mod deploy;
pub mod devsim_kinect;
pub mod experiment;
#[cfg(test)]
mod fault_tests;
pub mod finish;
pub mod freerun;
pub mod health;
pub mod import;
pub mod inproc;
pub mod introspect;
pub mod introspect_latency;
pub mod launch;
pub mod memory;
pub mod monitor;
pub mod node;
pub mod node_outputs;
pub mod observe;
pub mod outputs;
pub mod placement;
pub mod plot;
pub mod ports;
pub mod record;
pub mod replay;
pub mod sd_notify;
pub mod service;
pub mod status;
pub mod supervisor;
pub mod timing;
pub mod transport;
