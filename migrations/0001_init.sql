-- demsweep service schema. Times are Unix milliseconds.

CREATE TABLE tokens (
    id          INTEGER PRIMARY KEY,
    hash        TEXT NOT NULL UNIQUE,          -- SHA-256 hex of the bearer token
    role        TEXT NOT NULL CHECK (role IN ('submit', 'work', 'admin')),
    created_at  INTEGER NOT NULL
);

CREATE TABLE sweeps (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL,
    spec_json   TEXT NOT NULL,                 -- the SweepSpec as posted
    recompute   INTEGER NOT NULL DEFAULT 0,
    state       TEXT NOT NULL DEFAULT 'active' CHECK (state IN ('active', 'cancelled')),
    created_at  INTEGER NOT NULL
);

-- A finished simulation of one parameter point, shared by every run with the same identity.
CREATE TABLE results (
    id              INTEGER PRIMARY KEY,
    spec_hash       TEXT NOT NULL,
    solver_version  TEXT NOT NULL,
    metrics_json    TEXT NOT NULL,             -- run.json
    fit_json        TEXT NOT NULL,             -- fit.json, or {"error": reason}
    created_at      INTEGER NOT NULL
);
CREATE INDEX results_identity ON results (spec_hash, solver_version, id);

CREATE TABLE curves (
    result_id   INTEGER PRIMARY KEY REFERENCES results (id) ON DELETE CASCADE,
    csv         TEXT NOT NULL
);

CREATE TABLE workers (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    slots       INTEGER NOT NULL DEFAULT 1,
    threads     INTEGER NOT NULL DEFAULT 1,
    first_seen  INTEGER NOT NULL,
    last_seen   INTEGER NOT NULL
);

CREATE TABLE runs (
    id              INTEGER PRIMARY KEY,
    sweep_id        INTEGER NOT NULL REFERENCES sweeps (id),
    idx             INTEGER NOT NULL,          -- position in the sweep's Cartesian product
    params_json     TEXT NOT NULL,             -- the grid point
    spec_json       TEXT NOT NULL,             -- the full wire spec, defaults filled
    spec_hash       TEXT NOT NULL,
    solver_version  TEXT NOT NULL,
    state           TEXT NOT NULL CHECK (state IN ('queued', 'leased', 'done', 'failed', 'cancelled')),
    attempts        INTEGER NOT NULL DEFAULT 0, -- leases granted
    failures        INTEGER NOT NULL DEFAULT 0, -- failures reported by workers
    last_error      TEXT,
    cached          INTEGER NOT NULL DEFAULT 0, -- answered from an earlier result
    result_id       INTEGER REFERENCES results (id),
    lease_token     TEXT,                      -- the current lease, while leased
    lease_expires   INTEGER,
    worker_id       INTEGER REFERENCES workers (id),
    depth_m         REAL,
    target_depth_m  REAL,
    steps_done      INTEGER,
    steps_total     INTEGER,
    eta_s           REAL,
    created_at      INTEGER NOT NULL,
    updated_at      INTEGER NOT NULL,
    UNIQUE (sweep_id, idx)
);
CREATE INDEX runs_claim ON runs (state, lease_expires, id);
CREATE INDEX runs_identity ON runs (spec_hash, solver_version, state);
CREATE UNIQUE INDEX runs_lease ON runs (lease_token);

-- Every lease ever granted (the current one is runs.lease_token).
CREATE TABLE leases (
    token       TEXT PRIMARY KEY,
    run_id      INTEGER NOT NULL REFERENCES runs (id),
    worker_id   INTEGER REFERENCES workers (id),
    granted_at  INTEGER NOT NULL,
    ended_at    INTEGER,
    outcome     TEXT                           -- done | failed | released | cancelled | expired
);
CREATE INDEX leases_run ON leases (run_id);

-- The last checkpoint uploaded for a run (the whole solver state).
CREATE TABLE checkpoints (
    run_id      INTEGER PRIMARY KEY REFERENCES runs (id),
    data        BLOB NOT NULL,
    steps_done  INTEGER NOT NULL,
    created_at  INTEGER NOT NULL
);
