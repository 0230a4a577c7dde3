-- The novelty gate's hysteresis state per session (issue 5): the session whose experience last
-- verified one of this session's keyframes (NULL: none) and how many unverified keyframes have
-- followed it. Written in each gated batch's transaction, read with the session, so the gate's
-- decisions do not depend on batch boundaries or on a server restart between batches.
ALTER TABLE sessions ADD COLUMN gate_owner INTEGER;
ALTER TABLE sessions ADD COLUMN gate_misses INTEGER NOT NULL DEFAULT 0;
