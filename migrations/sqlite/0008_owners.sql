-- Who submitted a job (its token's name), so that admission counts a token's
-- unfinished jobs and the CPU-seconds they still hold in the insert's own
-- transaction, reading only that token's unfinished jobs through this index
-- (before, the handler paged through every job the token had ever submitted).
ALTER TABLE jobs ADD COLUMN owner TEXT;
UPDATE jobs SET owner = json_extract(labels, '$.token') WHERE labels IS NOT NULL;
CREATE INDEX jobs_unfinished_by_owner ON jobs (owner)
    WHERE owner IS NOT NULL AND done < total AND cancelled = 0;
