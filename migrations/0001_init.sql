-- lifemap schema v1. Every table's key leads with map_id: maps are the unit a cluster shards by.
-- Rows per 1000-feature keyframe: 1 keyframe row (all per-feature arrays as little-endian BLOBs),
-- one row per *new* landmark (depth points live in the keyframe row), one BoW row and one
-- posting row per distinct word (inserted through json_each: one bound value per batch). Layouts of every
-- BLOB are documented in src/codec.rs and ARCHITECTURE.md.

CREATE TABLE maps (
    map_id        INTEGER PRIMARY KEY,
    name          TEXT    NOT NULL UNIQUE,
    created_at    REAL    NOT NULL,
    -- Per-map id counters: ids are allocated inside the writing transaction.
    next_session  INTEGER NOT NULL DEFAULT 1,
    next_keyframe INTEGER NOT NULL DEFAULT 1,
    next_point    INTEGER NOT NULL DEFAULT 1,
    -- Per-map settings (culling thresholds, gate parameters) as a JSON object; defaults in code.
    settings      TEXT    NOT NULL DEFAULT '{}'
) STRICT;

CREATE TABLE sessions (
    map_id        INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    session_id    INTEGER NOT NULL,
    robot         TEXT    NOT NULL,
    label         TEXT,
    state         TEXT    NOT NULL CHECK (state IN ('open', 'closed', 'merged')),
    -- T_map←session (pose BLOB, 56 B) when the session lives in the map frame, else NULL.
    map_from_session BLOB,
    created_at    REAL    NOT NULL,
    PRIMARY KEY (map_id, session_id)
) STRICT, WITHOUT ROWID;

-- Keyframes carry their per-feature arrays inline: keypoints (13 B each), descriptors (32 B each),
-- observations (4 B each: the map point each keypoint observes, 0 for none) and depth (4 B each:
-- points the server makes from depth are stored as that depth, relative to their keyframe). A rowid table,
-- because rows are tens of KB (SQLite keeps WITHOUT ROWID for small rows).
CREATE TABLE keyframes (
    map_id       INTEGER NOT NULL,
    keyframe_id  INTEGER NOT NULL,
    session_id   INTEGER NOT NULL,
    client_id    TEXT    NOT NULL,
    timestamp    REAL    NOT NULL,
    pose         BLOB    NOT NULL,   -- T_session←camera
    camera       BLOB    NOT NULL,
    n_features   INTEGER NOT NULL,
    -- Small, often-read columns first: SQLite reaches a column by walking the row's overflow
    -- chain, so reading `observations` at start-up must not drag 45 KB of descriptors along.
    observations BLOB    NOT NULL,
    depth        BLOB,              -- n × f32 (NaN = none); NULL when no keypoint has depth
    keypoints    BLOB    NOT NULL,
    descriptors  BLOB    NOT NULL,
    PRIMARY KEY (map_id, keyframe_id),
    UNIQUE (map_id, session_id, client_id),
    FOREIGN KEY (map_id, session_id) REFERENCES sessions(map_id, session_id) ON DELETE CASCADE
) STRICT;

-- 3-D map points. `local_id` is the client's session-local landmark id (NULL for points the server
-- made from depth). `observers` = number of distinct keyframes observing the point, maintained on
-- every upload, cull, merge and delete so that culling never has to scan.
CREATE TABLE map_points (
    map_id     INTEGER NOT NULL,
    point_id   INTEGER NOT NULL,
    session_id INTEGER NOT NULL,
    local_id   INTEGER,
    position   BLOB    NOT NULL,     -- 3 × f64 LE, session (or map) frame of `session_id`
    observers  INTEGER NOT NULL DEFAULT 0 CHECK (observers >= 0),
    PRIMARY KEY (map_id, point_id),
    FOREIGN KEY (map_id, session_id) REFERENCES sessions(map_id, session_id) ON DELETE CASCADE
) STRICT, WITHOUT ROWID;
CREATE UNIQUE INDEX map_points_local ON map_points (map_id, session_id, local_id)
    WHERE local_id IS NOT NULL;

-- Vocabulary trees (versioned per map). `tree` is the flat node array (src/codec.rs).
CREATE TABLE vocabularies (
    map_id        INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    vocabulary_id INTEGER NOT NULL,
    k             INTEGER NOT NULL,
    levels        INTEGER NOT NULL,
    words         INTEGER NOT NULL,
    source        TEXT    NOT NULL CHECK (source IN ('trained', 'imported')),
    active        INTEGER NOT NULL DEFAULT 0,
    created_at    REAL    NOT NULL,
    tree          BLOB    NOT NULL,
    PRIMARY KEY (map_id, vocabulary_id)
) STRICT;

-- A keyframe's bag of words under one vocabulary: n × (u32 word, f32 weight), sorted by word.
CREATE TABLE bow_vectors (
    map_id        INTEGER NOT NULL,
    keyframe_id   INTEGER NOT NULL,
    vocabulary_id INTEGER NOT NULL,
    words         BLOB    NOT NULL,
    PRIMARY KEY (map_id, keyframe_id, vocabulary_id),
    FOREIGN KEY (map_id, keyframe_id) REFERENCES keyframes(map_id, keyframe_id) ON DELETE CASCADE
) STRICT;

-- The inverted index: word → (keyframe, weight). Rebuilt into memory at start (scan in key order
-- gives each word's posting list contiguously).
CREATE TABLE postings (
    map_id        INTEGER NOT NULL,
    vocabulary_id INTEGER NOT NULL,
    word          INTEGER NOT NULL,
    keyframe_id   INTEGER NOT NULL,
    weight        REAL    NOT NULL,
    PRIMARY KEY (map_id, vocabulary_id, word, keyframe_id)
) STRICT, WITHOUT ROWID;

-- Places (a spatial cell × heading bin in the map frame) and their experiences (distinct
-- appearances, each represented by keyframes).
CREATE TABLE places (
    map_id      INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    place_id    INTEGER NOT NULL,
    cell_x      INTEGER NOT NULL,
    cell_y      INTEGER NOT NULL,
    heading_bin INTEGER NOT NULL,
    visits      INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (map_id, place_id),
    UNIQUE (map_id, cell_x, cell_y, heading_bin)
) STRICT;

CREATE TABLE experiences (
    map_id        INTEGER NOT NULL,
    experience_id INTEGER NOT NULL,
    place_id      INTEGER NOT NULL,
    keyframe_id   INTEGER NOT NULL,
    session_id    INTEGER NOT NULL,
    created_at    REAL    NOT NULL,
    visits        INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (map_id, experience_id),
    FOREIGN KEY (map_id, place_id) REFERENCES places(map_id, place_id) ON DELETE CASCADE
) STRICT;

-- Every relocalization attempt, for per-region health dashboards.
CREATE TABLE reloc_attempts (
    map_id          INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    attempt_id      INTEGER NOT NULL,
    at              REAL    NOT NULL,
    session_id      INTEGER,
    status          TEXT    NOT NULL,
    keyframe_id     INTEGER,
    region_x        INTEGER,
    region_y        INTEGER,
    inliers         INTEGER NOT NULL,
    correspondences INTEGER NOT NULL,
    latency_us      INTEGER NOT NULL,
    PRIMARY KEY (map_id, attempt_id)
) STRICT;

-- Long jobs (vocabulary training, re-indexing, merges) with progress and a JSON report.
-- The external job id is "<map_id>-<job_id>" so that jobs shard with their map too.
CREATE TABLE jobs (
    map_id     INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    job_id     INTEGER NOT NULL,
    kind       TEXT    NOT NULL,
    state      TEXT    NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    progress   REAL    NOT NULL DEFAULT 0,
    report     TEXT,
    created_at REAL    NOT NULL,
    updated_at REAL    NOT NULL,
    PRIMARY KEY (map_id, job_id)
) STRICT;
