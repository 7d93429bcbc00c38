-- voxtetd job store on PostgreSQL, version 1: the tables of
-- migrations/001_init.sql, plus the registry of the nodes sharing the store.
-- Times are integer milliseconds since the Unix epoch (UTC); 0/NULL = unset.
-- A token is a tenant: volumes and jobs belong to the token that made them.

CREATE TABLE tokens (
    id BIGSERIAL PRIMARY KEY,
    name TEXT NOT NULL,
    hash TEXT NOT NULL UNIQUE,          -- SHA-256 of the token, hex; never the token
    created_ms BIGINT NOT NULL
);

CREATE TABLE volumes (
    seq BIGSERIAL PRIMARY KEY,          -- insertion order, for paging
    id TEXT NOT NULL UNIQUE,            -- UUID
    tenant BIGINT NOT NULL REFERENCES tokens(id),
    nx INTEGER NOT NULL, ny INTEGER NOT NULL, nz INTEGER NOT NULL,
    dx DOUBLE PRECISION NOT NULL, dy DOUBLE PRECISION NOT NULL, dz DOUBLE PRECISION NOT NULL,
    datatype INTEGER NOT NULL,
    nifti_version INTEGER NOT NULL,
    bytes BIGINT NOT NULL,
    sha256 TEXT NOT NULL,
    gz INTEGER NOT NULL,                -- stored as .nii.gz (1) or .nii (0)
    created_ms BIGINT NOT NULL
);
CREATE INDEX volumes_tenant ON volumes(tenant, seq);

CREATE TABLE jobs (
    seq BIGSERIAL PRIMARY KEY,          -- creation order: queue order and paging
    id TEXT NOT NULL UNIQUE,
    tenant BIGINT NOT NULL REFERENCES tokens(id),
    volume_id TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed',
                                         'cancelled')),
    params TEXT NOT NULL,               -- JSON, defaults filled in
    outputs TEXT NOT NULL,              -- JSON array of requested formats
    idem_key TEXT,
    request_hash TEXT,                  -- SHA-256 of the canonical request
    estimate_bytes DOUBLE PRECISION NOT NULL DEFAULT 0,
    created_ms BIGINT NOT NULL,
    started_ms BIGINT,
    finished_ms BIGINT,
    attempts INTEGER NOT NULL DEFAULT 0,
    lease_until_ms BIGINT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    progress DOUBLE PRECISION NOT NULL DEFAULT 0,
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
-- The claim scans only the queue, however long the history.
CREATE INDEX jobs_queued ON jobs(seq) WHERE state = 'queued';

-- Statistics after every phase of the current attempt, in order.
CREATE TABLE progress (
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    attempt INTEGER NOT NULL,
    n INTEGER NOT NULL,
    created_ms BIGINT NOT NULL,
    stats TEXT NOT NULL,
    PRIMARY KEY (job_id, attempt, n)
);

-- voxtetd processes sharing this store: each registers at start and
-- renews last_seen_ms with its heartbeat.
CREATE TABLE nodes (
    id TEXT PRIMARY KEY,
    host TEXT NOT NULL,
    pid INTEGER NOT NULL,
    listen TEXT NOT NULL,
    started_ms BIGINT NOT NULL,
    last_seen_ms BIGINT NOT NULL,
    running INTEGER NOT NULL DEFAULT 0  -- jobs running on the node
);
