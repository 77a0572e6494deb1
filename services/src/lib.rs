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
