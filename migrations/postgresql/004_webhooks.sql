-- voxtetd job store on PostgreSQL, version 4 (as migrations/004_webhooks.sql):
-- completion callbacks (webhooks).
--
-- A job may name a URL to notify (job_webhooks: the URL and which events,
-- bits 1 succeeded, 2 failed, 4 cancelled, 8 progress).  Its events wait
-- in an outbox (webhook_events) until a sender of any node claims them
-- (FOR UPDATE SKIP LOCKED, then a lease, so two nodes never send the same
-- attempt); every delivery attempt is a row of webhook_attempts.  A final
-- state enters its event through the trigger below, in the same
-- transaction as the state change; progress events are entered by the job
-- store, at most one per job per --webhook-progress-seconds.  A newer
-- event of a job supersedes its pending progress event.  Deleting a job
-- deletes its events and their attempts.
--
-- Each token has the secret its events are signed with (Standard
-- Webhooks, "whsec_" + base64): HMAC needs the key itself, so unlike the
-- token's own secrets it is stored as is.

ALTER TABLE tokens ADD COLUMN webhook_secret TEXT;

CREATE TABLE job_webhooks (
    job_id TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
    url TEXT NOT NULL,
    events INTEGER NOT NULL
);

CREATE TABLE webhook_events (
    seq BIGSERIAL PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,              -- webhook-id: the same for every attempt
    job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    type TEXT NOT NULL CHECK (type IN ('succeeded', 'failed', 'cancelled', 'progress')),
    job_attempt INTEGER NOT NULL,         -- the job's attempt the event is about
    created_ms BIGINT NOT NULL,
    state TEXT NOT NULL DEFAULT 'pending'
        CHECK (state IN ('pending', 'delivered', 'failed', 'superseded')),
    attempts INTEGER NOT NULL DEFAULT 0,  -- delivery attempts claimed so far
    next_ms BIGINT NOT NULL,              -- when the next attempt is due
    lease_until_ms BIGINT,                -- a sender holds it until then
    body TEXT                             -- the payload, fixed at the first attempt
);
CREATE INDEX webhook_events_due ON webhook_events(next_ms) WHERE state = 'pending';
CREATE INDEX webhook_events_job ON webhook_events(job_id, seq);

CREATE TABLE webhook_attempts (
    event_seq BIGINT NOT NULL REFERENCES webhook_events(seq) ON DELETE CASCADE,
    n INTEGER NOT NULL,                   -- 1, 2, ...
    at_ms BIGINT NOT NULL,
    duration_ms BIGINT NOT NULL,
    http_status INTEGER,                  -- NULL: no answer (error says why)
    error TEXT,
    next_ms BIGINT,                       -- the retry's due time; NULL: none
    PRIMARY KEY (event_seq, n)
);

CREATE FUNCTION jobs_webhook_final() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    t BIGINT := coalesce(NEW.finished_ms,
                         (extract(epoch FROM clock_timestamp()) * 1000)::BIGINT);
BEGIN
    UPDATE webhook_events SET state = 'superseded'
        WHERE job_id = NEW.id AND type = 'progress' AND state = 'pending';
    INSERT INTO webhook_events(id, job_id, type, job_attempt, created_ms, next_ms)
        SELECT 'msg_' || replace(gen_random_uuid()::text, '-', ''), NEW.id, NEW.state,
               NEW.attempts, t, t
        FROM job_webhooks w
        WHERE w.job_id = NEW.id AND (w.events & CASE NEW.state WHEN 'succeeded' THEN 1
                                                 WHEN 'failed' THEN 2 ELSE 4 END) <> 0;
    RETURN NULL;
END;
$$;
CREATE TRIGGER jobs_webhook_final AFTER UPDATE OF state ON jobs FOR EACH ROW
    WHEN (NEW.state IN ('succeeded', 'failed', 'cancelled') AND OLD.state <> NEW.state)
    EXECUTE FUNCTION jobs_webhook_final();
