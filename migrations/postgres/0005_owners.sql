-- Who submitted a job (its token's name), so that admission counts a token's
-- unfinished jobs and the CPU-seconds they still hold under the submission
-- lock, reading only that token's unfinished jobs through this index.
ALTER TABLE jobs ADD COLUMN owner TEXT;
UPDATE jobs SET owner = (labels::jsonb) ->> 'token' WHERE labels IS NOT NULL;
CREATE INDEX jobs_unfinished_by_owner ON jobs (owner)
    WHERE owner IS NOT NULL AND done < total AND NOT cancelled;
