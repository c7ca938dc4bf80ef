-- A shard's values in a table of their own. SQLite writes a row whole on every update and reads
-- through a row's earlier columns to reach later ones, so with the values (8 bytes a value, tens
-- to hundreds of kB a shard, in overflow pages) inside `shards`, each claim, lease renewal,
-- commit and view of a shard copied them again: a view of a 10^6-run study read 16 MB.
CREATE TABLE shard_values (
    job_id TEXT    NOT NULL,
    shard  INTEGER NOT NULL,
    vals   BLOB    NOT NULL,
    PRIMARY KEY (job_id, shard),
    FOREIGN KEY (job_id, shard) REFERENCES shards (job_id, shard) ON DELETE CASCADE
);
INSERT INTO shard_values (job_id, shard, vals) SELECT job_id, shard, vals FROM shards;
ALTER TABLE shards DROP COLUMN vals;
