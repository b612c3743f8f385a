-- API tokens. The secret is shown once at creation and never stored: a row keeps its public
-- part (`public_id`, the secret's prefix, to find the row) and the SHA-256 of the whole secret.
-- A token is limited to the missions in `token_missions` when `limited` is 1 (possibly none,
-- once they are deleted); otherwise it reaches every mission its scope allows.
CREATE TABLE tokens (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    name         TEXT NOT NULL UNIQUE,
    public_id    TEXT NOT NULL UNIQUE,
    hash         TEXT NOT NULL,
    scope        TEXT NOT NULL CHECK (scope IN ('read', 'write', 'admin')),
    limited      INTEGER NOT NULL CHECK (limited IN (0, 1)),
    created_at   TEXT NOT NULL,
    last_used_at TEXT,
    revoked_at   TEXT
) STRICT;

CREATE TABLE token_missions (
    token_id   INTEGER NOT NULL REFERENCES tokens (id) ON DELETE CASCADE,
    mission_id INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    PRIMARY KEY (token_id, mission_id)
) STRICT;
