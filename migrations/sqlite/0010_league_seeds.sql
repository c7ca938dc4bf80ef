-- A league now tunes each cell once per optimiser seed (its `seeds`, default 3). A league
-- stored before had one tune per cell: its request says so, so that it replays as planned.
UPDATE jobs SET request = json_set(request, '$.seeds', 1)
WHERE kind = 'league' AND json_type(request, '$.seeds') IS NULL;
