-- A job's predicted cost at submission and the CPU-seconds its runs have used
-- (the integration time of each finished run, added as it is recorded).
ALTER TABLE jobs ADD COLUMN estimated_cpu_s REAL;
ALTER TABLE jobs ADD COLUMN used_cpu_s REAL NOT NULL DEFAULT 0;
