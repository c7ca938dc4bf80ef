//! The job layer: many runs of one request, over a store.
//!
//! - [`vocab`]: the shared words (states, progress, rows, finished records, errors);
//! - [`executor`]: the worker pool and what runs on it (one spec until it ends or is stopped);
//! - [`store`]: the interface of a job database, with two implementations,
//!   [`crate::store::SqliteStore`] (a node's own, or in memory) and
//!   [`crate::cluster::Cluster`] (PostgreSQL, shared by nodes);
//! - [`rules`]: the job rules written once over any store ([`Jobs`]);
//! - [`admission`]: whether a request may be queued (validation, cost, quotas), in one call;
//! - [`worker`]: the loop that claims runs from a store and runs them on the executor;
//! - [`summary`]: statistics across a job's runs;
//! - [`tuning`]: driving tune jobs (appending generations, pruning) over any store.
//!
//! No HTTP here; the service maps these types to responses. Nothing here
//! imports [`crate::cluster`] or [`crate::store`]: they implement [`store::JobStore`].

pub mod admission;
pub mod executor;
pub mod pool;
pub mod rules;
pub mod store;
pub mod study;
pub mod study_worker;
mod summary;
pub mod table;
pub mod tuning;
mod vocab;
pub mod worker;

pub use admission::{JobLimits, NotAdmitted};
pub use executor::{Executor, Stats, simulate};
pub use rules::{Jobs, MAX_ATTEMPTS, RunResult, work_for};
pub use summary::{MetricSummary, Summary};
pub use vocab::*;
