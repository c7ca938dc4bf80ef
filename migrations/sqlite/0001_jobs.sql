-- Jobs and their runs. A job keeps the request it was expanded from, so that
-- its runs can be planned again after a restart (expansion is deterministic).
CREATE TABLE jobs (
    id          TEXT PRIMARY KEY,
    kind        TEXT NOT NULL,
    created_at  REAL NOT NULL,     -- seconds since the Unix epoch
    request     TEXT NOT NULL,     -- the JobRequest, as JSON
    total       INTEGER NOT NULL,
    cancelled   INTEGER NOT NULL DEFAULT 0
);

CREATE TABLE runs (
    job_id      TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    idx         INTEGER NOT NULL,
    parameters  TEXT NOT NULL,     -- JSON list of {pointer, value}
    state       TEXT NOT NULL,     -- queued until it finishes: completed, diverged, cancelled, failed
    message     TEXT,
    metrics     TEXT,              -- JSON
    result      BLOB,              -- the SimulationResult as JSON, zstd-compressed
    PRIMARY KEY (job_id, idx)
);
