//! The SQLite job store (rusqlite, bundled). [`SqliteStore`] is a node's own job
//! database (or one in memory): jobs, every run's spec, state and metrics, and
//! each result in the `TLR1` encoding, with the same counters and leases as
//! the shared PostgreSQL queue, so that one set of rules ([`crate::jobs::Jobs`])
//! and one worker loop serve both. Schema changes are versioned migrations
//! (`migrations/sqlite/`, applied in order at open, tracked by SQLite's
//! `user_version`), so a database written by an older version opens in a newer one.

mod sqlite;

use rusqlite_migration::{M, Migrations};

pub use crate::jobs::StoreError;
pub use sqlite::SqliteStore;

/// The schema's migrations, oldest first. Append; never edit a released one.
pub const MIGRATIONS: &[&str] = &[
    include_str!("../../migrations/sqlite/0001_jobs.sql"),
    include_str!("../../migrations/sqlite/0002_idempotency_retention.sql"),
    include_str!("../../migrations/sqlite/0003_run_specs.sql"),
    include_str!("../../migrations/sqlite/0004_claims.sql"),
    include_str!("../../migrations/sqlite/0005_names.sql"),
    include_str!("../../migrations/sqlite/0006_costs.sql"),
    include_str!("../../migrations/sqlite/0007_lease_owner_index.sql"),
    include_str!("../../migrations/sqlite/0008_owners.sql"),
    include_str!("../../migrations/sqlite/0009_studies.sql"),
    include_str!("../../migrations/sqlite/0010_league_seeds.sql"),
    include_str!("../../migrations/sqlite/0011_shard_values.sql"),
];

/// Migrations `0..count` (tests open a database written by an older version with it).
pub fn migrations(count: usize) -> Migrations<'static> {
    Migrations::new(MIGRATIONS[..count].iter().map(|sql| M::up(sql)).collect())
}
