-- The summary of a job that has ended (JSON), computed by the first read after
-- its last run finished and kept, so that later reads do not read every run.
ALTER TABLE jobs ADD COLUMN summary TEXT;
