-- Client ids a session sent and had acknowledged whose keyframes the map does not hold: culled
-- later, or dropped by the novelty gate (a revisit, or a saturated place). A retry of an
-- acknowledged batch must be a no-op whatever happened since, so these count as duplicates.
CREATE TABLE retired_client_ids (
    map_id     INTEGER NOT NULL,
    session_id INTEGER NOT NULL,
    client_id  TEXT    NOT NULL,
    -- 'culled' | 'revisit' | 'saturated'
    reason     TEXT    NOT NULL,
    PRIMARY KEY (map_id, session_id, client_id)
) STRICT, WITHOUT ROWID;
