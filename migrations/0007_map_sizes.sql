-- Per-map sizes kept by the writes themselves (triggers, in the writing transaction), so a
-- metrics scrape or the fleet page reads one row per map instead of counting tables. Exact
-- across rollbacks and crashes because they commit with the rows they count.
CREATE TABLE map_sizes (
    map_id         INTEGER PRIMARY KEY,
    sessions       INTEGER NOT NULL DEFAULT 0,
    keyframes      INTEGER NOT NULL DEFAULT 0,
    -- Bytes of the keyframe rows' pose, camera, keypoints, descriptors and observations.
    keyframe_bytes INTEGER NOT NULL DEFAULT 0,
    map_points     INTEGER NOT NULL DEFAULT 0,
    places         INTEGER NOT NULL DEFAULT 0,
    experiences    INTEGER NOT NULL DEFAULT 0
) STRICT;

-- Relocalization attempts per map and outcome.
CREATE TABLE map_attempts (
    map_id   INTEGER NOT NULL,
    status   TEXT    NOT NULL,
    attempts INTEGER NOT NULL,
    PRIMARY KEY (map_id, status)
) STRICT, WITHOUT ROWID;

INSERT INTO map_sizes (map_id, sessions, keyframes, keyframe_bytes, map_points, places, experiences)
SELECT m.map_id,
       (SELECT COUNT(*) FROM sessions s WHERE s.map_id = m.map_id),
       (SELECT COUNT(*) FROM keyframes k WHERE k.map_id = m.map_id),
       (SELECT COALESCE(SUM(length(pose) + length(camera) + length(keypoints) +
               length(descriptors) + length(observations)), 0) FROM keyframes k WHERE k.map_id = m.map_id),
       (SELECT COUNT(*) FROM map_points p WHERE p.map_id = m.map_id),
       (SELECT COUNT(*) FROM places p WHERE p.map_id = m.map_id),
       (SELECT COUNT(*) FROM experiences e WHERE e.map_id = m.map_id)
FROM maps m;

INSERT INTO map_attempts (map_id, status, attempts)
SELECT map_id, status, COUNT(*) FROM reloc_attempts GROUP BY map_id, status;

CREATE TRIGGER map_sizes_map_created AFTER INSERT ON maps BEGIN
    INSERT INTO map_sizes (map_id) VALUES (NEW.map_id);
END;
CREATE TRIGGER map_sizes_map_deleted AFTER DELETE ON maps BEGIN
    DELETE FROM map_sizes WHERE map_id = OLD.map_id;
    DELETE FROM map_attempts WHERE map_id = OLD.map_id;
END;

CREATE TRIGGER map_sizes_session_added AFTER INSERT ON sessions BEGIN
    UPDATE map_sizes SET sessions = sessions + 1 WHERE map_id = NEW.map_id;
END;
CREATE TRIGGER map_sizes_session_removed AFTER DELETE ON sessions BEGIN
    UPDATE map_sizes SET sessions = sessions - 1 WHERE map_id = OLD.map_id;
END;

CREATE TRIGGER map_sizes_keyframe_added AFTER INSERT ON keyframes BEGIN
    UPDATE map_sizes SET keyframes = keyframes + 1,
        keyframe_bytes = keyframe_bytes + length(NEW.pose) + length(NEW.camera) +
            length(NEW.keypoints) + length(NEW.descriptors) + length(NEW.observations)
    WHERE map_id = NEW.map_id;
END;
CREATE TRIGGER map_sizes_keyframe_removed AFTER DELETE ON keyframes BEGIN
    UPDATE map_sizes SET keyframes = keyframes - 1,
        keyframe_bytes = keyframe_bytes - length(OLD.pose) - length(OLD.camera) -
            length(OLD.keypoints) - length(OLD.descriptors) - length(OLD.observations)
    WHERE map_id = OLD.map_id;
END;
CREATE TRIGGER map_sizes_keyframe_resized
AFTER UPDATE OF pose, camera, keypoints, descriptors, observations ON keyframes BEGIN
    UPDATE map_sizes SET keyframe_bytes = keyframe_bytes
        + length(NEW.pose) + length(NEW.camera) + length(NEW.keypoints) + length(NEW.descriptors) + length(NEW.observations)
        - length(OLD.pose) - length(OLD.camera) - length(OLD.keypoints) - length(OLD.descriptors) - length(OLD.observations)
    WHERE map_id = NEW.map_id;
END;

CREATE TRIGGER map_sizes_point_added AFTER INSERT ON map_points BEGIN
    UPDATE map_sizes SET map_points = map_points + 1 WHERE map_id = NEW.map_id;
END;
CREATE TRIGGER map_sizes_point_removed AFTER DELETE ON map_points BEGIN
    UPDATE map_sizes SET map_points = map_points - 1 WHERE map_id = OLD.map_id;
END;

CREATE TRIGGER map_sizes_place_added AFTER INSERT ON places BEGIN
    UPDATE map_sizes SET places = places + 1 WHERE map_id = NEW.map_id;
END;
CREATE TRIGGER map_sizes_place_removed AFTER DELETE ON places BEGIN
    UPDATE map_sizes SET places = places - 1 WHERE map_id = OLD.map_id;
END;

CREATE TRIGGER map_sizes_experience_added AFTER INSERT ON experiences BEGIN
    UPDATE map_sizes SET experiences = experiences + 1 WHERE map_id = NEW.map_id;
END;
CREATE TRIGGER map_sizes_experience_removed AFTER DELETE ON experiences BEGIN
    UPDATE map_sizes SET experiences = experiences - 1 WHERE map_id = OLD.map_id;
END;

CREATE TRIGGER map_attempts_logged AFTER INSERT ON reloc_attempts BEGIN
    INSERT INTO map_attempts (map_id, status, attempts) VALUES (NEW.map_id, NEW.status, 1)
    ON CONFLICT (map_id, status) DO UPDATE SET attempts = attempts + 1;
END;
CREATE TRIGGER map_attempts_removed AFTER DELETE ON reloc_attempts BEGIN
    UPDATE map_attempts SET attempts = attempts - 1 WHERE map_id = OLD.map_id AND status = OLD.status;
END;
