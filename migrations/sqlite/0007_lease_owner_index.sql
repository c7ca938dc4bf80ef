-- Renewing a worker's leases reads only the runs it holds. Without this index the
-- renewal scanned the whole runs table, reading each row's lease_owner past its
-- result (overflow pages), once per run written, so a sweep's cost grew with the
-- runs the database held. The shared PostgreSQL queue has the same index.
CREATE INDEX runs_by_lease_owner ON runs (lease_owner) WHERE state = 'running';
