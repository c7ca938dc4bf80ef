-- Jobs shared by API nodes and workers (see src/cluster/mod.rs).
-- Times are seconds since the Unix epoch from the database's clock, so that
-- nodes with skewed clocks agree on leases and expiry.

CREATE TABLE jobs (
    seq             BIGSERIAL        NOT NULL UNIQUE,
    id              TEXT             PRIMARY KEY,
    kind            TEXT             NOT NULL,
    created_at      DOUBLE PRECISION NOT NULL,
    request         TEXT             NOT NULL,
    total           INTEGER          NOT NULL,
    -- Runs finished in any way, and those that failed.
    done            INTEGER          NOT NULL DEFAULT 0,
    failed          INTEGER          NOT NULL DEFAULT 0,
    started         BOOLEAN          NOT NULL DEFAULT FALSE,
    cancelled       BOOLEAN          NOT NULL DEFAULT FALSE,
    -- The submitting node's limits, which its workers apply.
    max_steps       BIGINT           NOT NULL,
    max_rules       BIGINT           NOT NULL,
    max_samples     BIGINT           NOT NULL,
    ttl_s           DOUBLE PRECISION,
    finished_at     DOUBLE PRECISION,
    expires_at      DOUBLE PRECISION,
    idempotency_key TEXT             UNIQUE,
    request_hash    TEXT
);

CREATE TABLE runs (
    job_id           TEXT    NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    job_seq          BIGINT  NOT NULL,
    idx              INTEGER NOT NULL,
    parameters       TEXT    NOT NULL,
    spec             TEXT    NOT NULL,
    -- queued, running, completed, diverged, cancelled or failed.
    state            TEXT    NOT NULL DEFAULT 'queued',
    lease_owner      TEXT,
    lease_expires_at TIMESTAMPTZ,
    attempts         INTEGER NOT NULL DEFAULT 0,
    finished_by      TEXT,
    message          TEXT,
    metrics          TEXT,
    result           BYTEA,
    PRIMARY KEY (job_id, idx)
);

-- Results are zstd-compressed already: store them out of line without recompressing.
ALTER TABLE runs ALTER COLUMN result SET STORAGE EXTERNAL;

-- Claiming takes the oldest job's first runs.
CREATE INDEX runs_claimable ON runs (job_seq, idx) WHERE state IN ('queued', 'running');
CREATE INDEX runs_by_lease_owner ON runs (lease_owner) WHERE state = 'running';

-- Retention deletes finished jobs past their time to live.
CREATE INDEX jobs_by_expiry ON jobs (expires_at) WHERE expires_at IS NOT NULL;

CREATE TABLE expired_jobs (
    id         TEXT             PRIMARY KEY,
    expired_at DOUBLE PRECISION NOT NULL
);
