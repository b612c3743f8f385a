-- Missions, their team versions, trials and per-task observations.
-- The engine state (`missions.state`) is the serialised ask/tell engine after the last write:
-- maps (data + hyper-parameters), strategy state (zooming balls, radii, pull counts), counters
-- from which every random stream is derived. Everything else is the record of what happened.

CREATE TABLE missions (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    name             TEXT NOT NULL,
    strategy         TEXT NOT NULL,
    horizon          INTEGER NOT NULL CHECK (horizon > 0),
    max_pending      INTEGER NOT NULL CHECK (max_pending > 0),
    seed             TEXT NOT NULL,            -- u64, as decimal text
    spec             TEXT NOT NULL,            -- the creation request, normalised (JSON)
    state            TEXT NOT NULL,            -- the engine (JSON)
    revision         INTEGER NOT NULL,         -- bumped by every write to the mission
    team_version     INTEGER NOT NULL,
    trials_completed INTEGER NOT NULL DEFAULT 0,
    best_total       REAL,
    created_at       TEXT NOT NULL,
    updated_at       TEXT NOT NULL
) STRICT;

CREATE TABLE teams (
    mission_id   INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    version      INTEGER NOT NULL,
    team         TEXT NOT NULL,                -- species and traits (JSON)
    first_trial  INTEGER NOT NULL,             -- number of the first trial run with it
    created_at   TEXT NOT NULL,
    PRIMARY KEY (mission_id, version)
) STRICT;

CREATE TABLE trials (
    mission_id   INTEGER NOT NULL REFERENCES missions (id) ON DELETE CASCADE,
    number       INTEGER NOT NULL,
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
    PRIMARY KEY (mission_id, number)
) STRICT;

CREATE INDEX trials_by_status ON trials (mission_id, status, number);
CREATE INDEX trials_by_revision ON trials (mission_id, revision);

CREATE TABLE observations (
    mission_id   INTEGER NOT NULL,
    trial_number INTEGER NOT NULL,
    task         INTEGER NOT NULL,
    task_name    TEXT NOT NULL,
    reward       REAL NOT NULL,
    PRIMARY KEY (mission_id, trial_number, task),
    FOREIGN KEY (mission_id, trial_number) REFERENCES trials (mission_id, number) ON DELETE CASCADE
) STRICT;
