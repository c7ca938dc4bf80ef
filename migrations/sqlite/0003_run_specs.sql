-- Runs are fixed at submission: every run's spec as accepted, and the limits
-- it was accepted under, so that a restart after an upgrade runs exactly what
-- was accepted (never a new planning of the stored request). Jobs written
-- before this migration have no specs; their unfinished runs are planned again
-- from the request at start, as before.
ALTER TABLE runs ADD COLUMN spec TEXT;
ALTER TABLE jobs ADD COLUMN max_steps INTEGER;
ALTER TABLE jobs ADD COLUMN max_rules INTEGER;
ALTER TABLE jobs ADD COLUMN max_samples INTEGER;
