-- voxtet job store, version 5: the caller's own ids and labels, and retention.
--
-- external_id is the client's id of a volume or job (an accession number's
-- pseudonym, say), unique per token among its volumes and among its jobs;
-- labels are a JSON object of strings.  Both are the client's data: the
-- daemon never logs them.
--
-- Retention: a volume may be deleted once expires_ms has passed and no
-- queued or running job uses it; a finished job once finished_ms +
-- retain_ms has (NULL: kept).  The sweeper deletes the row and records it
-- in expired, so the API answers 410 Gone with the date; files_removed_ms
-- is set once its files are gone (NULL: still to do, by any node).

ALTER TABLE volumes ADD COLUMN external_id TEXT;
ALTER TABLE volumes ADD COLUMN labels TEXT;
ALTER TABLE volumes ADD COLUMN expires_ms INTEGER;
ALTER TABLE jobs ADD COLUMN external_id TEXT;
ALTER TABLE jobs ADD COLUMN labels TEXT;
ALTER TABLE jobs ADD COLUMN retain_ms INTEGER;

CREATE UNIQUE INDEX volumes_external_id ON volumes(tenant, external_id)
    WHERE external_id IS NOT NULL;
CREATE UNIQUE INDEX jobs_external_id ON jobs(tenant, external_id)
    WHERE external_id IS NOT NULL;
CREATE INDEX volumes_expires ON volumes(expires_ms) WHERE expires_ms IS NOT NULL;
CREATE INDEX jobs_expires ON jobs(finished_ms + retain_ms) WHERE retain_ms IS NOT NULL;

CREATE TABLE expired (
    id TEXT PRIMARY KEY,                -- the volume's or job's id
    kind TEXT NOT NULL CHECK (kind IN ('volume', 'job')),
    tenant INTEGER NOT NULL,
    deleted_ms INTEGER NOT NULL,
    files_removed_ms INTEGER
);
CREATE INDEX expired_pending ON expired(deleted_ms) WHERE files_removed_ms IS NULL;
