-- The engine is no longer stored whole after every write. The record (trials, observations,
-- team versions, demonstrations) is the truth; `missions.head` holds the small rest: the counters
-- every random stream derives from, each map's hyper-parameters and jitter, the strategy's small
-- state (JSON, versioned by its `format`). A zooming strategy's arms (CMTAB's balls, IA's
-- per-task balls) are rows of `arms`, written only when they change. Everything else (the GP
-- factors, CMTAB's neighbourhoods and final candidates) is rebuilt when an engine is loaded.
--
-- Databases of the previous format keep each mission's whole engine in `legacy_states` until
-- the daemon converts it at start-up (it then deletes the row).

ALTER TABLE missions ADD COLUMN head TEXT;

CREATE TABLE arms (
    mission_id INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    key        INTEGER NOT NULL,
    arm        TEXT NOT NULL,                -- {center, radius, pulls} (JSON)
    PRIMARY KEY (mission_id, key)
) STRICT, WITHOUT ROWID;

CREATE TABLE legacy_states (
    mission_id INTEGER PRIMARY KEY NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    state      TEXT NOT NULL
) STRICT;

INSERT INTO legacy_states (mission_id, state) SELECT id, state FROM missions;

ALTER TABLE missions DROP COLUMN state;

-- Pages a write touches: the mission row, the trial row, the revision index and (for zooming
-- strategies) the arms that changed. Per-task rewards live in the trial row only (the
-- `observations` table repeated them and was never read). A trial's rowid is its key,
-- `mission_id * 2^32 + number`: a mission's trials are one range of rowids, found and appended
-- without a key index (so trials hold no foreign key either: deleting a mission deletes that
-- range, and a trial is only ever inserted by a write that updates its mission's row in the same
-- transaction). A mission's pending trials are listed in its row (at most `max_pending`), so no
-- status index is written either. An engine's history is its completed trials in the order of
-- their last revision.

DROP TABLE observations;

ALTER TABLE missions ADD COLUMN pending TEXT NOT NULL DEFAULT '[]';  -- numbers of its pending trials (JSON)

CREATE TABLE trials_keyed (
    key          INTEGER PRIMARY KEY,          -- mission_id * 2^32 + number
    mission_id   INTEGER NOT NULL,
    number       INTEGER NOT NULL CHECK (number BETWEEN 1 AND 4294967295),
    status       TEXT NOT NULL CHECK (status IN ('pending', 'completed', 'abandoned')),
    source       TEXT NOT NULL CHECK (source IN ('suggested', 'external')),
    team_version INTEGER NOT NULL,
    allocation   TEXT NOT NULL,                -- tasks x species (JSON)
    aggregate    TEXT NOT NULL,                -- tasks x traits, raw units (JSON)
    prediction   TEXT NOT NULL,                -- per task {mean, std} at proposal time (JSON)
    target       TEXT,                         -- normalised target, if the strategy had one (JSON)
    reason       TEXT NOT NULL,
    rewards      TEXT,                         -- per task (JSON), once completed
    total        REAL,
    revision     INTEGER NOT NULL,             -- mission revision of the trial's last change
    created_at   TEXT NOT NULL,
    completed_at TEXT,
    CHECK (key = mission_id * 4294967296 + number)
) STRICT;

INSERT INTO trials_keyed SELECT mission_id * 4294967296 + number, mission_id, number, status, source,
    team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision,
    created_at, completed_at FROM trials;

DROP TABLE trials;

ALTER TABLE trials_keyed RENAME TO trials;

CREATE INDEX trials_by_revision ON trials (mission_id, revision);

UPDATE missions SET pending = (
    SELECT json_group_array(number) FROM (
        SELECT number FROM trials WHERE mission_id = missions.id AND status = 'pending' ORDER BY number
    )
);
