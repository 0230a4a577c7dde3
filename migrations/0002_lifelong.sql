-- Lifelong bounds (issue 5): which place and experience each keyframe witnesses, so that culling
-- can count witnesses with an index lookup and never removes the last keyframe of an experience.
-- Both are NULL for keyframes whose session is not (yet) in the map frame.
ALTER TABLE keyframes ADD COLUMN place_id INTEGER;
ALTER TABLE keyframes ADD COLUMN experience_id INTEGER;
CREATE INDEX keyframes_experience ON keyframes (map_id, experience_id)
    WHERE experience_id IS NOT NULL;
CREATE INDEX experiences_place ON experiences (map_id, place_id);

-- The map's size when each relocalization ran, so the dashboard can fit the query cost per
-- keyframe c_q (latency against size, a least-squares slope through the origin).
ALTER TABLE reloc_attempts ADD COLUMN map_keyframes INTEGER;

-- Distance each session has driven (from its uploaded poses, stored or not) and its last
-- position, so "keyframes against distance driven" survives culling and dropped revisits.
ALTER TABLE sessions ADD COLUMN distance_m REAL NOT NULL DEFAULT 0;
ALTER TABLE sessions ADD COLUMN last_position BLOB;

-- One sample per upload batch: total distance driven on the map and stored keyframes after it.
CREATE TABLE map_growth (
    map_id     INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    sample_id  INTEGER NOT NULL,
    at         REAL    NOT NULL,
    distance_m REAL    NOT NULL,
    keyframes  INTEGER NOT NULL,
    PRIMARY KEY (map_id, sample_id)
) STRICT;
