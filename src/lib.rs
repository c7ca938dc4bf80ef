//! torquelab: simulation of robot manipulators under model-based tracking control.
//!
//! The core of the crate is the controller of the paper "A computed torque
//! controller for uncertain robotic manipulator systems: Fuzzy approach":
//! computed torque control (CTC) on a nominal model plus an adaptive fuzzy
//! compensator that learns the lumped uncertainty online. Around it: the
//! baselines it is compared with, disturbances, trajectories, integrators,
//! recording and metrics.
//!
//! The science modules (`model`, `control`, `trajectory`, `disturbance`, `sim`)
//! do no I/O and know nothing of HTTP.

// Numerical kernels index several parallel arrays by joint; zipped iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod cluster;
pub mod control;
pub mod disturbance;
pub mod http;
pub mod jobs;
pub mod library;
pub mod model;
pub mod output;
pub mod presets;
pub mod sim;
pub mod spec;
pub mod store;
pub mod sweep;
pub mod trajectory;
