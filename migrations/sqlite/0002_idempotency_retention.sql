-- Idempotency keys of submissions, and the time to live of finished jobs.
ALTER TABLE jobs ADD COLUMN idempotency_key TEXT;
ALTER TABLE jobs ADD COLUMN request_hash TEXT;
ALTER TABLE jobs ADD COLUMN finished_at REAL;
ALTER TABLE jobs ADD COLUMN expires_at REAL;
CREATE UNIQUE INDEX jobs_idempotency_key ON jobs(idempotency_key) WHERE idempotency_key IS NOT NULL;

-- Jobs removed by retention, so that their ids answer 410 Gone rather than 404.
CREATE TABLE expired_jobs (
    id          TEXT PRIMARY KEY,
    expired_at  REAL NOT NULL
);
