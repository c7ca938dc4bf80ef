-- A league now tunes each cell once per optimiser seed (its `seeds`, default 3). A league
-- stored before had one tune per cell: its request says so, so that it replays as planned.
UPDATE jobs SET request = jsonb_set(request::jsonb, '{seeds}', '1'::jsonb)::text
WHERE kind = 'league' AND NOT (request::jsonb ? 'seeds');
