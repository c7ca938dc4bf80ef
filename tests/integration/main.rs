//! The integration test binary: one binary, one module per area.

mod allocations;
mod cli;
mod cluster;
mod common;
mod conformance;
mod controllers;
mod convergence;
mod cost;
mod dashboard;
mod durability;
mod gates;
mod layering;
mod league;
mod library;
mod lifecycle;
mod openapi;
mod paper;
mod physics;
mod postgres;
mod python;
mod quota;
mod serial;
mod service;
mod tls;
mod tuning;
mod validation;
