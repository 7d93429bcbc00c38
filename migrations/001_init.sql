-- voxtetd job store, version 1.
-- Times are integer milliseconds since the Unix epoch (UTC); 0/NULL = unset.
-- A token is a tenant: volumes and jobs belong to the token that made them.

CREATE TABLE tokens (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    hash TEXT NOT NULL UNIQUE,          -- SHA-256 of the token, hex; never the token
    created_ms INTEGER NOT NULL
);

CREATE TABLE volumes (
    seq INTEGER PRIMARY KEY,            -- insertion order, for paging
    id TEXT NOT NULL UNIQUE,            -- UUID
    tenant INTEGER NOT NULL REFERENCES tokens(id),
    nx INTEGER NOT NULL, ny INTEGER NOT NULL, nz INTEGER NOT NULL,
    dx REAL NOT NULL, dy REAL NOT NULL, dz REAL NOT NULL,
    datatype INTEGER NOT NULL,
    nifti_version INTEGER NOT NULL,
    bytes INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    gz INTEGER NOT NULL,                -- stored as .nii.gz (1) or .nii (0)
    created_ms INTEGER NOT NULL
);
CREATE INDEX volumes_tenant ON volumes(tenant, seq);

CREATE TABLE jobs (
    seq INTEGER PRIMARY KEY,            -- creation order: queue order and paging
    id TEXT NOT NULL UNIQUE,
    tenant INTEGER NOT NULL REFERENCES tokens(id),
    volume_id TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed',
                                         'cancelled')),
    params TEXT NOT NULL,               -- JSON, defaults filled in
    outputs TEXT NOT NULL,              -- JSON array of requested formats
    idem_key TEXT,
    request_hash TEXT,                  -- SHA-256 of the canonical request
    estimate_bytes REAL NOT NULL DEFAULT 0,
    created_ms INTEGER NOT NULL,
    started_ms INTEGER,
    finished_ms INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0,
    lease_until_ms INTEGER,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    progress REAL NOT NULL DEFAULT 0,
    stage INTEGER NOT NULL DEFAULT 0,
    nstages INTEGER NOT NULL DEFAULT 0,
    iteration INTEGER NOT NULL DEFAULT 0,
    phase TEXT,
    stats TEXT                          -- latest statistics, JSON
);
CREATE UNIQUE INDEX jobs_idem ON jobs(tenant, idem_key) WHERE idem_key IS NOT NULL;
CREATE INDEX jobs_state ON jobs(state, seq);
CREATE INDEX jobs_tenant ON jobs(tenant, seq);
CREATE INDEX jobs_volume ON jobs(volume_id, state);

-- Statistics after every phase of the current attempt, in order.
CREATE TABLE progress (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    attempt INTEGER NOT NULL,
    n INTEGER NOT NULL,
    created_ms INTEGER NOT NULL,
    stats TEXT NOT NULL,
    PRIMARY KEY (job_id, attempt, n)
);
