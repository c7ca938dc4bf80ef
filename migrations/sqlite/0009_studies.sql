-- Studies: sweeps and Monte Carlo studies kept as columns and shards, not a row per run.
-- The job keeps its columns once (the base spec and the pointers of each parameter, JSON);
-- each shard keeps its runs' values (f64 little-endian, run after run), its lease, and once
-- committed the key and SHA-256 of its Parquet object in the results store and its mergeable
-- statistics (JSON). A shard is queued, running, committed, or skipped (its job was cancelled
-- before it ran).
ALTER TABLE jobs ADD COLUMN study TEXT;
CREATE TABLE shards (
    job_id           TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    shard            INTEGER NOT NULL,
    job_seq          INTEGER NOT NULL,
    first            INTEGER NOT NULL,
    count            INTEGER NOT NULL,
    vals             BLOB NOT NULL,
    state            TEXT NOT NULL DEFAULT 'queued',
    lease_owner      TEXT,
    lease_expires_at REAL,
    attempts         INTEGER NOT NULL DEFAULT 0,
    object           TEXT,
    checksum         TEXT,
    stats            TEXT,
    failed           INTEGER,
    cpu_s            REAL,
    PRIMARY KEY (job_id, shard)
);
-- Claiming takes the oldest job's first shards.
CREATE INDEX shards_claimable ON shards (job_seq, shard) WHERE state IN ('queued', 'running');
CREATE INDEX shards_by_lease_owner ON shards (lease_owner) WHERE state = 'running';
