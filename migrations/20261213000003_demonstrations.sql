-- Demonstrations uploaded to a mission: past trials of possibly other teams. `body` is the
-- canonical JSON of the demonstration (team, allocation, per-task rewards); an upload of the
-- same demonstration again is recognised by it and not counted twice.
CREATE TABLE demonstrations (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id  INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    body        TEXT NOT NULL,
    created_at  TEXT NOT NULL,
    UNIQUE (mission_id, body)
) STRICT;
