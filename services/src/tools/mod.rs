//! Tools around runs: importing datasets into recordings (`imsl import`) and the simulated
//! Kinect device (`imsl devsim kinect`).

pub mod devsim_kinect;
pub mod import;
