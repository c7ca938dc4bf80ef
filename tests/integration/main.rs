//! The integration test binary: one binary, one module per area.

mod common;
mod controllers;
mod convergence;
mod paper;
mod physics;
mod validation;
