-- voxtet job store on PostgreSQL, version 5 (as
-- migrations/005_ids_retention.sql): the caller's own ids and labels, and
-- retention.
--
-- external_id is the client's id of a volume or job, unique per token among
-- its volumes and among its jobs; labels are a JSON object of strings
-- (text, read as jsonb by the filters and their GIN index).  Both are the
-- client's data: the daemon never logs them.
--
-- Retention: a volume may be deleted once expires_ms has passed and no
-- queued or running job uses it; a finished job once finished_ms +
-- retain_ms has (NULL: kept).  A sweeper (any node) deletes the row and
-- records it in expired, so the API answers 410 Gone with the date;
-- files_removed_ms is set once its files are gone (NULL: still to do).

ALTER TABLE volumes ADD COLUMN external_id TEXT;
ALTER TABLE volumes ADD COLUMN labels TEXT;
ALTER TABLE volumes ADD COLUMN expires_ms BIGINT;
ALTER TABLE jobs ADD COLUMN external_id TEXT;
ALTER TABLE jobs ADD COLUMN labels TEXT;
ALTER TABLE jobs ADD COLUMN retain_ms BIGINT;

CREATE UNIQUE INDEX volumes_external_id ON volumes(tenant, external_id)
    WHERE external_id IS NOT NULL;
CREATE UNIQUE INDEX jobs_external_id ON jobs(tenant, external_id)
    WHERE external_id IS NOT NULL;
CREATE INDEX jobs_labels ON jobs USING gin ((labels::jsonb)) WHERE labels IS NOT NULL;
CREATE INDEX volumes_labels ON volumes USING gin ((labels::jsonb))
    WHERE labels IS NOT NULL;
CREATE INDEX volumes_expires ON volumes(expires_ms) WHERE expires_ms IS NOT NULL;
CREATE INDEX jobs_expires ON jobs((finished_ms + retain_ms)) WHERE retain_ms IS NOT NULL;

CREATE TABLE expired (
    id TEXT PRIMARY KEY,                -- the volume's or job's id
    kind TEXT NOT NULL CHECK (kind IN ('volume', 'job')),
    tenant BIGINT NOT NULL,
    deleted_ms BIGINT NOT NULL,
    files_removed_ms BIGINT
);
CREATE INDEX expired_pending ON expired(deleted_ms) WHERE files_removed_ms IS NULL;
