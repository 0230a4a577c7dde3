-- Each growth sample also says which session's batch it follows and that session's own totals,
-- so the dashboard can draw keyframes against distance per session (flat when the bounds work).
-- NULL in samples written before this migration.
ALTER TABLE map_growth ADD COLUMN session_id INTEGER;
ALTER TABLE map_growth ADD COLUMN session_distance_m REAL;
ALTER TABLE map_growth ADD COLUMN session_keyframes INTEGER;

-- The dashboard reads relocalization attempts by time (last hour, last day, latency over time).
CREATE INDEX reloc_attempts_at ON reloc_attempts (map_id, at);
