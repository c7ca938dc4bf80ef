-- Studies: sweeps and Monte Carlo studies kept as columns and shards (see
-- migrations/sqlite/0009_studies.sql and src/jobs/study.rs). The results live in the results
-- store (S3-compatible object storage for a cluster); a shard's row keeps its object's key and
-- SHA-256 and its mergeable statistics.
ALTER TABLE jobs ADD COLUMN study TEXT;
CREATE TABLE shards (
    job_id           TEXT             NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    shard            INTEGER          NOT NULL,
    job_seq          BIGINT           NOT NULL,
    first            INTEGER          NOT NULL,
    count            INTEGER          NOT NULL,
    vals             BYTEA            NOT NULL,
    -- queued, running, committed or skipped.
    state            TEXT             NOT NULL DEFAULT 'queued',
    lease_owner      TEXT,
    lease_expires_at TIMESTAMPTZ,
    attempts         INTEGER          NOT NULL DEFAULT 0,
    committed_by     TEXT,
    object           TEXT,
    checksum         TEXT,
    stats            TEXT,
    failed           INTEGER,
    cpu_s            DOUBLE PRECISION,
    PRIMARY KEY (job_id, shard)
);
CREATE INDEX shards_claimable ON shards (job_seq, shard) WHERE state IN ('queued', 'running');
CREATE INDEX shards_by_lease_owner ON shards (lease_owner) WHERE state = 'running';
