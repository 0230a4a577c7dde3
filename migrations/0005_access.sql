-- Access control (issue 16): API tokens, the session each robot token created, and the audit log.
--
-- A token's secret is never stored: only its SHA-256 (a 256-bit random secret needs no slow KDF).
-- `maps` is the scope: the JSON text "*" for every map, or a JSON array of map ids. Revoking sets
-- `revoked_at`; the row stays so the audit log keeps naming who did what.
CREATE TABLE tokens (
    token_id    INTEGER PRIMARY KEY AUTOINCREMENT,
    name        TEXT    NOT NULL,
    role        TEXT    NOT NULL CHECK (role IN ('robot', 'operator', 'viewer', 'admin')),
    maps        TEXT    NOT NULL,
    created_at  REAL    NOT NULL,
    expires_at  REAL,
    revoked_at  REAL,
    secret_hash BLOB    NOT NULL UNIQUE CHECK (length(secret_hash) = 32)
) STRICT;

-- The token that created a session (NULL: created without one, or before access control). A
-- robot token may upload only into sessions it owns.
ALTER TABLE sessions ADD COLUMN owner_token INTEGER;

-- Every operator and admin request that may change data, with its outcome. `token_id` NULL is
-- the server's LIFEMAP_ADMIN_TOKEN (or no access control); `token_name` is kept as it was then.
CREATE TABLE audit_log (
    audit_id    INTEGER PRIMARY KEY AUTOINCREMENT,
    at          REAL    NOT NULL,
    token_id    INTEGER,
    token_name  TEXT    NOT NULL,
    role        TEXT    NOT NULL,
    method      TEXT    NOT NULL,
    route       TEXT    NOT NULL,
    map_id      INTEGER,
    request_id  TEXT,
    status      INTEGER NOT NULL
) STRICT;
