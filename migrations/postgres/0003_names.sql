-- Names and labels of jobs (labels as a JSON object), and the names of runs.
ALTER TABLE jobs ADD COLUMN name TEXT;
ALTER TABLE jobs ADD COLUMN labels TEXT;
ALTER TABLE runs ADD COLUMN name TEXT;
