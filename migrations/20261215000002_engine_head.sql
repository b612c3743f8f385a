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

-- The history of an engine is its completed trials in the order it was told them, which is the
-- order of their last revision.
CREATE INDEX trials_completed_in_order ON trials (mission_id, revision) WHERE status = 'completed';
