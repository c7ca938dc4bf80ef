//! torquelab: simulation of robot manipulators under model-based tracking control.
//!
//! The science (specs, models, controllers, trajectories, disturbances, the
//! simulation, sweep expansion, presets, the model library) is the
//! `torquelab-core` crate, re-exported here under the same module names. This
//! crate is the service around it: jobs on a worker pool, the SQLite store, the
//! shared PostgreSQL queue, the HTTP API and the CLI's output formats.

pub use torquelab_core::{
    control, defaults, disturbance, document, identify, inspect, job, league, library, model, presets, sim,
    spec, sweep, trajectory, tune,
};

pub mod cluster;
pub mod codec;
pub mod columnar;
pub mod http;
pub mod jobs;
pub mod logs;
pub mod node;
pub mod output;
pub mod results;
pub mod store;
