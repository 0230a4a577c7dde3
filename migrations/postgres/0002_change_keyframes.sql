-- The keyframes a change-log entry is about, so other nodes catch up by those keyframes instead
-- of reloading the map: the ids a batch added (`keyframes`), whose BoW vectors were written
-- under the active vocabulary (`indexed`) or that a cull removed (`culled`). NULL for changes
-- that need a reload (merged, vocabulary switched) and for entries written before this column.
ALTER TABLE map_changes ADD COLUMN keyframes BIGINT[];
