-- The generic vocabulary lifemap ships (src/generic_vocabulary) is a map's vocabulary until it
-- has its own: a third `source`. SQLite cannot alter a CHECK constraint, so the table is rebuilt
-- (nothing references it; its rows are copied unchanged).
CREATE TABLE vocabularies_new (
    map_id        INTEGER NOT NULL REFERENCES maps(map_id) ON DELETE CASCADE,
    vocabulary_id INTEGER NOT NULL,
    k             INTEGER NOT NULL,
    levels        INTEGER NOT NULL,
    words         INTEGER NOT NULL,
    source        TEXT    NOT NULL CHECK (source IN ('trained', 'imported', 'generic')),
    active        INTEGER NOT NULL DEFAULT 0,
    created_at    REAL    NOT NULL,
    tree          BLOB    NOT NULL,
    PRIMARY KEY (map_id, vocabulary_id)
) STRICT;
INSERT INTO vocabularies_new SELECT map_id, vocabulary_id, k, levels, words, source, active,
    created_at, tree FROM vocabularies;
DROP TABLE vocabularies;
ALTER TABLE vocabularies_new RENAME TO vocabularies;
