-- One set of job rules over both stores: the SQLite store keeps the same
-- counters and leases as the shared PostgreSQL queue, and its node's worker
-- claims runs from it as a worker claims from PostgreSQL.
ALTER TABLE jobs ADD COLUMN done INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN failed INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN started INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN ttl_s REAL;
-- The summary of an ended job (JSON), computed once by the first read after it ended.
ALTER TABLE jobs ADD COLUMN summary TEXT;
ALTER TABLE runs ADD COLUMN job_seq INTEGER;
ALTER TABLE runs ADD COLUMN lease_owner TEXT;
ALTER TABLE runs ADD COLUMN lease_expires_at REAL;
ALTER TABLE runs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;

UPDATE jobs SET
    done = (SELECT count(*) FROM runs WHERE runs.job_id = jobs.id AND runs.state NOT IN ('queued', 'running')),
    failed = (SELECT count(*) FROM runs WHERE runs.job_id = jobs.id AND runs.state = 'failed'),
    ttl_s = CASE WHEN expires_at IS NOT NULL THEN expires_at - finished_at END;
UPDATE jobs SET started = 1 WHERE done > 0;
UPDATE runs SET job_seq = (SELECT rowid FROM jobs WHERE jobs.id = runs.job_id);

-- Claiming takes the oldest job's first runs.
CREATE INDEX runs_claimable ON runs (job_seq, idx) WHERE state IN ('queued', 'running');
