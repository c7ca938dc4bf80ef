//! torquelab-core: the science of torquelab, with no I/O and no service in it.
//!
//! The controller of the paper "A computed torque controller for uncertain
//! robotic manipulator systems: Fuzzy approach" (computed torque control on a
//! nominal model plus an adaptive fuzzy compensator that learns the lumped
//! uncertainty online), the baselines it is compared with, arm models (the
//! paper's elbow in closed form, DH and URDF serial chains), disturbances,
//! trajectories, integrators, recording and metrics; the expansion of sweeps
//! and Monte Carlo studies into runs; presets and the model library.
//!
//! Invariant: this crate depends on no async runtime, web framework or
//! database (checked by `tests/integration/layering.rs` in the service crate);
//! its OpenAPI schemas are behind the `openapi` feature.

// Numerical kernels index several parallel arrays by joint; zipped iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod control;
pub mod defaults;
pub mod disturbance;
pub mod document;
pub mod identify;
pub mod inspect;
pub mod job;
pub mod league;
pub mod library;
pub mod measure;
pub mod model;
pub mod presets;
pub mod sim;
pub mod spec;
pub mod sweep;
pub mod trajectory;
pub mod tune;
