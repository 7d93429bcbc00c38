-- voxtetd job store on PostgreSQL, version 3 (as migrations/003_token_admin.sql):
-- administrator tokens may read the cluster's state (GET /v1/nodes).

ALTER TABLE tokens ADD COLUMN admin INTEGER NOT NULL DEFAULT 0;
