-- voxtet job store on PostgreSQL, schema version 6 (as
-- migrations/006_scheduling.sql): fair scheduling, priority and quotas.
-- (Versions 4 and 5 belong to other changes; a store may skip numbers.)
--
-- The claim no longer takes the oldest queued job of all tokens: it picks
-- the token (tenant) with the fewest running jobs per unit of `share`,
-- ties going to the token served least recently (its latest started job),
-- then that token's first job by priority and creation order that no
-- other claimer holds (FOR UPDATE SKIP LOCKED, as before).  A token whose
-- running jobs reach its max_running is passed over; max_queued and
-- max_bytes refuse new jobs and uploads (the API answers 429 and 422).
-- A limit that is NULL follows the daemon's default (--quota-running,
-- --quota-queued, --quota-bytes); 0 is unlimited.

ALTER TABLE tokens ADD COLUMN share INTEGER NOT NULL DEFAULT 1 CHECK (share >= 1);
ALTER TABLE tokens ADD COLUMN max_running BIGINT CHECK (max_running >= 0);
ALTER TABLE tokens ADD COLUMN max_queued BIGINT CHECK (max_queued >= 0);
ALTER TABLE tokens ADD COLUMN max_bytes BIGINT CHECK (max_bytes >= 0);

-- -1 low, 0 normal, 1 high: the claim takes the highest first.
ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0
    CHECK (priority BETWEEN -1 AND 1);
-- The size of the job's output files (its manifest), recorded when it
-- succeeds; counted against the token's max_bytes with its volumes.
ALTER TABLE jobs ADD COLUMN output_bytes BIGINT NOT NULL DEFAULT 0;

-- A token's queue in claim order (replaces jobs_queued, the FIFO claim's);
-- its running jobs; its latest start.
CREATE INDEX jobs_queue ON jobs(tenant, priority DESC, seq) WHERE state = 'queued';
DROP INDEX jobs_queued;
CREATE INDEX jobs_running ON jobs(tenant) WHERE state = 'running';
CREATE INDEX jobs_started ON jobs(tenant, started_ms) WHERE started_ms IS NOT NULL;
