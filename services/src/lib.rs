//! The imsl process set: the five services as thin shells over `imsl-common`, their iceoryx2
//! transport, and the `imsl` command line.

pub mod cli;
pub mod commands;
pub mod config;
pub mod experiment;
#[cfg(test)]
mod fault_tests;
pub mod finish;
pub mod inproc;
pub mod monitor;
pub mod node;
pub mod outputs;
pub mod plot;
pub mod ports;
pub mod service;
pub mod supervisor;
pub mod transport;
