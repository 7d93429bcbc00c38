-- voxtetd job store, version 3: administrator tokens.
-- An admin token may read the cluster's state (GET /v1/nodes); it is
-- still an ordinary tenant for volumes and jobs.

ALTER TABLE tokens ADD COLUMN admin INTEGER NOT NULL DEFAULT 0;
