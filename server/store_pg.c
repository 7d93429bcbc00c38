/* The job store's PostgreSQL backend (libpq): its SQL and its connections;
 * the logic is in jobstore.c (contract: jobstore_db.h).
 *
 * Many voxtetd processes share one database, so this backend is where the
 * queue patterns of the PostgreSQL job queues live:
 *   - the claim is one UPDATE whose target row comes from the tokens in
 *     their fair order, each offering its first queued job through
 *     SELECT ... LIMIT 1 FOR UPDATE SKIP LOCKED (CLAIM_PICK): concurrent
 *     claimers never wait on each other and never get the same row;
 *   - every worker write is guarded by (id, attempts, state = 'running'),
 *     the attempt number acting as the fencing token;
 *   - a job becoming claimable sends NOTIFY voxtet_jobs inside its
 *     transaction (delivered at commit); idle nodes LISTEN on a connection
 *     of their own and wake at once, with the poll as the fallback;
 *   - migrations run under pg_advisory_lock, so nodes starting together
 *     apply each file once, and each file is one transaction together with
 *     its row in voxtet_schema.
 * Each connection prepares a statement the first time it runs it.  Values
 * travel as text (float8 prints its shortest exact form, so doubles round
 * trip).  Transactions are READ COMMITTED: every guarded UPDATE re-checks
 * its WHERE clause on the latest row version, which is what fencing needs.
 */
#include <libpq-fe.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "jobstore_db.h"

/* The class of the per-tenant claim locks (the two-key advisory lock
 * space, apart from the migration lock's single key): "vc" in ASCII. */
#define CLAIM_LOCK_CLASS "30307"
/* The key of the migration advisory lock: "vxtt" in ASCII. */
#define MIGRATE_LOCK_KEY 0x76787474

struct srv_dbq {
    struct srv_db *c;
    PGresult *res;
    int row, nrows;
    int64_t changes;
};

struct srv_db {
    PGconn *pg;
    bool prepared[SRV_SQL_N];
    bool listening;
    char sqlstate[6]; /* of the last failure */
    struct srv_dbq q;
};

#define VOL_COLS                                                                         \
    "id, seq, tenant, nx, ny, nz, dx, dy, dz, datatype, nifti_version, bytes, sha256, "  \
    "gz, created_ms, external_id, labels, expires_ms"
#define JOB_COLS                                                                         \
    "id, seq, tenant, volume_id, state, params, outputs, estimate_bytes, created_ms, "   \
    "started_ms, finished_ms, lease_until_ms, attempts, cancel_requested, error, "       \
    "progress, stage, nstages, iteration, phase, stats, external_id, labels, "           \
    "retain_ms, "                                                                        \
    "priority, output_bytes"
/* The job's webhook beside its columns (JOB_GET): a status poll then needs
 * no second lookup. */
#define JOB_WEBHOOK                                                                      \
    "(SELECT w.url FROM job_webhooks w WHERE w.job_id = jobs.id), "                      \
    "(SELECT w.events FROM job_webhooks w WHERE w.job_id = jobs.id)"
#define RUNNING_EXPIRED "state = 'running' AND ($2 <> 0 OR lease_until_ms < $1)"
/* The claim's choice (jobstore.h): the tokens with room under their
 * running limit ($3: the daemon's default), sorted fewest running per
 * share first, then the least recently served, then the id; each in turn
 * (the lateral join runs a nested loop over them in that order, and LIMIT
 * stops it at the first row) offers its first queued job by priority and
 * age that no other claimer holds.  A token with nothing queued, or whose
 * queued jobs are all being claimed right now, offers none and yields to
 * the next one instead of making the claimer wait; only the taken job is
 * locked.  Each subquery is one probe of a partial index (jobs_queue,
 * jobs_running, jobs_started); the tokens are the only scan (OFFSET 0
 * keeps the planner from inlining it, which would count the running jobs
 * twice).  The tokens are not first filtered for a queued job: that probe
 * of the queue's head, where concurrent claimers are updating rows, cost
 * more than the empty lateral probes of idle tokens (queue_bench, 8
 * claimers: 270-280 jobs/s with it, 300-320 without). */
#define CLAIM_PICK                                                                       \
    "SELECT j.seq FROM (SELECT a.id FROM (SELECT k.id, k.share, "                        \
    "coalesce(k.max_running, $3) AS lim, (SELECT count(*) FROM jobs r WHERE r.tenant = " \
    "k.id AND r.state = 'running') AS running, coalesce((SELECT s.started_ms FROM jobs " \
    "s WHERE s.tenant = k.id AND s.started_ms IS NOT NULL ORDER BY s.started_ms DESC "   \
    "LIMIT 1), 0) AS served FROM tokens k OFFSET 0) a WHERE a.lim = 0 OR a.running < "   \
    "a.lim "                                                                             \
    "ORDER BY a.running::float8 / a.share, a.served, a.id) t CROSS JOIN LATERAL "        \
    "(SELECT q.seq FROM jobs q WHERE q.tenant = t.id AND q.state = 'queued' ORDER BY "   \
    "q.priority DESC, q.seq LIMIT 1 FOR UPDATE SKIP LOCKED) j LIMIT 1"
#define WH_COLS "seq, id, job_id, type, job_attempt, created_ms, attempts, body"
/* The row has every label of the JSON object at argument a (jsonb
 * containment; the GIN index of migration 005 serves it). */
#define LABELS_MATCH(a) "(" a "::text IS NULL OR labels::jsonb @> " a "::jsonb)"
#define FINAL_STATE "state IN ('succeeded', 'failed', 'cancelled')"
#define NOT_IN_USE                                                                       \
    "NOT EXISTS (SELECT 1 FROM jobs j WHERE j.volume_id = volumes.id AND "               \
    "j.state IN ('queued', 'running'))"

static const char *const sql[SRV_SQL_N] = {
    [SRV_SQL_PING] = "SELECT 1",
    [SRV_SQL_TOKEN_ADD] =
        "INSERT INTO tokens(name, hash, created_ms) VALUES ($1, $2, $3) RETURNING id",
    [SRV_SQL_TOKEN_FIND] = "SELECT id FROM tokens WHERE hash = $1",
    [SRV_SQL_TOKEN_COUNT] = "SELECT count(*) FROM tokens WHERE $1::text IS NULL OR "
                            "name = $1",
    [SRV_SQL_TOKEN_ADMIN_GET] = "SELECT admin FROM tokens WHERE id = $1",
    [SRV_SQL_TOKEN_ADMIN_SET] = "UPDATE tokens SET admin = $2 WHERE id = $1",
    [SRV_SQL_TOKEN_AUTH] =
        "SELECT t.id, coalesce(t.last_used_ms, 0) FROM token_secrets k "
        "JOIN tokens t ON t.id = k.token_id WHERE k.hash = $1 AND t.revoked_ms IS NULL "
        "AND (k.expires_ms IS NULL OR k.expires_ms > $2)",
    [SRV_SQL_TOKEN_TOUCH] = "UPDATE tokens SET last_used_ms = $1 WHERE id = $2",
    /* The current secret's fingerprint; the rotated secrets still valid. */
    [SRV_SQL_TOKEN_LIST] =
        "SELECT t.id, t.name, t.created_ms, coalesce(t.last_used_ms, 0), "
        "coalesce(t.revoked_ms, 0), "
        "(SELECT substr(k.hash, 1, 8) FROM token_secrets k WHERE k.token_id = t.id "
        "AND k.expires_ms IS NULL ORDER BY k.created_ms DESC LIMIT 1), "
        "(SELECT count(*) FROM token_secrets k WHERE k.token_id = t.id "
        "AND k.expires_ms > $1) FROM tokens t ORDER BY t.id",
    /* Revocation and rotation lock the live token's row: concurrent ones
     * (other nodes, operators) run one after the other and re-read it, so a
     * token keeps one current secret and is revoked once. */
    [SRV_SQL_TOKEN_LIVE_ID] =
        "SELECT id FROM tokens WHERE revoked_ms IS NULL AND id = $1 FOR UPDATE",
    [SRV_SQL_TOKEN_LIVE_NAME] =
        "SELECT id FROM tokens WHERE revoked_ms IS NULL AND name = $1 FOR UPDATE",
    [SRV_SQL_TOKEN_REVOKE] = "UPDATE tokens SET revoked_ms = $1 WHERE id = $2",
    [SRV_SQL_TOKEN_EXPIRE] =
        "UPDATE token_secrets SET expires_ms = $1 WHERE token_id = $2 "
        "AND (expires_ms IS NULL OR expires_ms > $1)",
    [SRV_SQL_TOKEN_SECRET_ADD] =
        "INSERT INTO token_secrets(hash, token_id, created_ms) VALUES ($1, $2, $3)",
    [SRV_SQL_VOL_INSERT] =
        "INSERT INTO volumes(id, tenant, nx, ny, nz, dx, dy, dz, datatype, "
        "nifti_version, bytes, sha256, gz, created_ms) "
        "VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14)",
    [SRV_SQL_VOL_GET] = "SELECT " VOL_COLS " FROM volumes WHERE id = $1 AND tenant = $2",
    [SRV_SQL_VOL_LIST] = "SELECT " VOL_COLS " FROM volumes WHERE tenant = $1 AND "
                         "($2 <= 0 OR seq < $2) ORDER BY seq DESC LIMIT $3",
    [SRV_SQL_VOL_ACTIVE_JOBS] = "SELECT count(*) FROM jobs WHERE volume_id = $1 AND "
                                "tenant = $2 AND state IN ('queued', 'running')",
    [SRV_SQL_VOL_DELETE] = "DELETE FROM volumes WHERE id = $1 AND tenant = $2",
    /* Held until the job is in: a sweeper (SWEEP_VOLUMES, FOR UPDATE SKIP
     * LOCKED) passes this volume by, and one that holds it first makes
     * this wait, then find no row. */
    [SRV_SQL_VOL_OWNED] = "SELECT 1 FROM volumes WHERE id = $1 AND tenant = $2 FOR SHARE",
    [SRV_SQL_VOL_META] =
        "UPDATE volumes SET external_id = $2, labels = $3, expires_ms = $4::bigint "
        "WHERE id = $1",
    [SRV_SQL_VOL_BY_EXTERNAL] =
        "SELECT id FROM volumes WHERE tenant = $1 AND external_id = $2",
    [SRV_SQL_VOL_FIND] =
        "SELECT " VOL_COLS " FROM volumes WHERE tenant = $1 AND "
        "($2 <= 0 OR seq < $2) AND ($4::text IS NULL OR external_id = $4) "
        "AND " LABELS_MATCH("$5") " ORDER BY seq DESC LIMIT $3",
    [SRV_SQL_JOB_GET] = "SELECT " JOB_COLS ", " JOB_WEBHOOK
                        " FROM jobs WHERE id = $1 AND ($2 < 0 OR tenant = $2)",
    /* TOKEN_AUTH and JOB_GET in one: no row for an unknown token, a row
     * of NULL job columns for a job the token does not see */
    [SRV_SQL_JOB_GET_AUTH] =
        "WITH tok AS (SELECT t.id AS tid, coalesce(t.last_used_ms, 0) AS tlu "
        "FROM token_secrets k JOIN tokens t ON t.id = k.token_id WHERE k.hash = $1 "
        "AND t.revoked_ms IS NULL AND (k.expires_ms IS NULL OR k.expires_ms > $2)) "
        "SELECT " JOB_COLS ", " JOB_WEBHOOK ", tok.tid, tok.tlu FROM tok "
        "LEFT JOIN jobs ON jobs.id = $3 AND jobs.tenant = tok.tid",
    [SRV_SQL_JOB_IDEM] = "SELECT id, request_hash FROM jobs WHERE tenant = $1 AND "
                         "idem_key = $2",
    [SRV_SQL_JOB_INSERT] =
        "INSERT INTO jobs(id, tenant, volume_id, state, params, outputs, idem_key, "
        "request_hash, estimate_bytes, created_ms, priority) "
        "VALUES ($1, $2, $3, 'queued', $4, $5, $6, $7, $8, $9, $10)",
    [SRV_SQL_JOB_LIST] = "SELECT " JOB_COLS " FROM jobs WHERE tenant = $1 AND "
                         "($2::text IS NULL OR state = $2) AND ($3 <= 0 OR seq < $3) "
                         "ORDER BY seq DESC LIMIT $4",
    [SRV_SQL_JOB_STATE] =
        "SELECT state FROM jobs WHERE id = $1 AND ($2 < 0 OR tenant = $2)",
    [SRV_SQL_JOB_CANCEL_QUEUED] =
        "UPDATE jobs SET state = 'cancelled', finished_ms = $1, "
        "cancel_requested = 1 WHERE id = $2",
    [SRV_SQL_JOB_CANCEL_RUNNING] = "UPDATE jobs SET cancel_requested = 1 WHERE id = $1",
    [SRV_SQL_JOB_DELETE] = "DELETE FROM jobs WHERE id = $1 AND tenant = $2",
    [SRV_SQL_JOB_META] =
        "UPDATE jobs SET external_id = $2, labels = $3, retain_ms = $4::bigint "
        "WHERE id = $1",
    [SRV_SQL_JOB_BY_EXTERNAL] =
        "SELECT id FROM jobs WHERE tenant = $1 AND external_id = $2",
    [SRV_SQL_JOB_FIND] =
        "SELECT " JOB_COLS " FROM jobs WHERE tenant = $1 AND ($2::text IS NULL OR "
        "state = $2) AND ($3 <= 0 OR seq < $3) AND ($5::text IS NULL OR external_id = "
        "$5) "
        "AND ($6::text IS NULL OR volume_id = $6) AND " LABELS_MATCH(
            "$7") " ORDER BY seq DESC LIMIT $4",
    /* Several nodes sweep: each takes rows no other holds. */
    [SRV_SQL_SWEEP_JOBS] =
        "SELECT id, tenant FROM jobs WHERE " FINAL_STATE
        " AND retain_ms IS NOT NULL AND finished_ms + retain_ms <= $1 "
        "ORDER BY finished_ms + retain_ms LIMIT $2 FOR UPDATE SKIP LOCKED",
    [SRV_SQL_SWEEP_JOB_DELETE] = "DELETE FROM jobs WHERE id = $1 AND " FINAL_STATE
                                 " AND finished_ms + retain_ms <= $2",
    [SRV_SQL_SWEEP_VOLUMES] =
        "SELECT id, tenant FROM volumes WHERE expires_ms <= $1 AND " NOT_IN_USE
        " ORDER BY expires_ms LIMIT $2 FOR UPDATE OF volumes SKIP LOCKED",
    /* A new statement, so it sees every job committed while the row was
     * being locked. */
    [SRV_SQL_SWEEP_VOL_DELETE] =
        "DELETE FROM volumes WHERE id = $1 AND expires_ms <= $2 AND " NOT_IN_USE,
    [SRV_SQL_EXPIRED_INSERT] =
        "INSERT INTO expired(id, kind, tenant, deleted_ms) VALUES ($1, $2, $3, $4)",
    [SRV_SQL_EXPIRED_PENDING] =
        "SELECT id, kind, tenant, deleted_ms FROM expired WHERE files_removed_ms IS NULL "
        "ORDER BY deleted_ms LIMIT $1",
    [SRV_SQL_EXPIRED_DONE] = "UPDATE expired SET files_removed_ms = $2 WHERE id = $1",
    [SRV_SQL_EXPIRED_GET] =
        "SELECT deleted_ms FROM expired WHERE id = $1 AND tenant = $2 AND kind = $3",
    [SRV_SQL_PROGRESS_LIST] =
        "SELECT p.stats FROM progress p JOIN jobs j ON j.id = p.job_id "
        "WHERE p.job_id = $1 AND p.attempt = j.attempts ORDER BY p.n",
    [SRV_SQL_COUNTS] = "SELECT state, count(*) FROM jobs GROUP BY state",
    /* One statement: take the next queued row in the fair order that
     * nobody holds, make it ours, drop the progress rows of earlier
     * attempts, return it. */
    [SRV_SQL_CLAIM] =
        "WITH c AS (UPDATE jobs SET state = 'running', attempts = attempts + 1, "
        "lease_until_ms = $1, started_ms = COALESCE(started_ms, $2), error = NULL "
        "WHERE seq = (" CLAIM_PICK ") RETURNING *), "
        "d AS (DELETE FROM progress p USING c WHERE p.job_id = c.id AND "
        "p.attempt < c.attempts) SELECT " JOB_COLS
        ", (SELECT coalesce(k.max_running, $3) "
        "FROM tokens k WHERE k.id = c.tenant) FROM c",
    [SRV_SQL_PROGRESS_DROP_OLD] = NULL,
    /* Two claims that start together both count the tenant's running jobs
     * without the other's (neither has committed), and both may take one:
     * the limit would be overshot.  So a claim of a limited tenant's job
     * then takes the tenant's lock (held to its commit) and counts again in
     * a new snapshot, which holds the claims committed before it; over the
     * limit, it rolls back.  The claim returns the token's limit after its
     * job's columns: unlimited tenants skip both statements. */
    [SRV_SQL_CLAIM_SERIALIZE] = "SELECT pg_advisory_xact_lock(" CLAIM_LOCK_CLASS
                                ", ($1::bigint % 2147483647)::int)",
    [SRV_SQL_CLAIM_OVER] = "SELECT CASE WHEN count(*) >= $3 THEN 1 ELSE 0 END FROM jobs "
                           "WHERE tenant = $1 AND state = 'running' AND seq <> $2",
    [SRV_SQL_HEARTBEAT] =
        "UPDATE jobs SET lease_until_ms = $1 WHERE id = $2 AND "
        "attempts = $3 AND state = 'running' RETURNING cancel_requested",
    [SRV_SQL_PROGRESS_UPDATE] =
        "UPDATE jobs SET progress = GREATEST(progress, $1), stage = $2, nstages = $3, "
        "iteration = $4, phase = $5, stats = $6 "
        "WHERE id = $7 AND attempts = $8 AND state = 'running'",
    [SRV_SQL_PROGRESS_INSERT] =
        "INSERT INTO progress(job_id, attempt, n, created_ms, stats) VALUES ($1, $2, "
        "(SELECT count(*) FROM progress WHERE job_id = $1 AND attempt = $2), $3, $4)",
    [SRV_SQL_FINISH] = "UPDATE jobs SET state = $1, error = $2, finished_ms = $3, "
                       "lease_until_ms = NULL, progress = GREATEST(progress, $4) "
                       "WHERE id = $5 AND attempts = $6 AND state = 'running'",
    [SRV_SQL_RELEASE] = "UPDATE jobs SET state = 'queued', lease_until_ms = NULL "
                        "WHERE id = $1 AND attempts = $2 AND state = 'running'",
    [SRV_SQL_RECLAIM_CANCEL] = "UPDATE jobs SET state = 'cancelled', finished_ms = $1, "
                               "lease_until_ms = NULL WHERE cancel_requested = 1 "
                               "AND " RUNNING_EXPIRED,
    [SRV_SQL_RECLAIM_FAIL] =
        "UPDATE jobs SET state = 'failed', finished_ms = $1, "
        "lease_until_ms = NULL, error = $4 WHERE " RUNNING_EXPIRED " AND attempts >= $3",
    [SRV_SQL_RECLAIM_REQUEUE] =
        "UPDATE jobs SET state = 'queued', lease_until_ms = NULL WHERE " RUNNING_EXPIRED,
    /* webhooks (migrations/postgresql/004_webhooks.sql) */
    [SRV_SQL_WH_SET] =
        "INSERT INTO job_webhooks(job_id, url, events) VALUES ($1, $2, $3)",
    [SRV_SQL_WH_TARGET] =
        "SELECT w.url, w.events, t.webhook_secret FROM job_webhooks w "
        "JOIN jobs j ON j.id = w.job_id JOIN tokens t ON t.id = j.tenant "
        "WHERE w.job_id = $1",
    [SRV_SQL_WH_PROGRESS_ADD] =
        "INSERT INTO webhook_events(id, job_id, type, job_attempt, created_ms, next_ms) "
        "SELECT 'msg_' || replace(gen_random_uuid()::text, '-', ''), $1, 'progress', $2, "
        "$3, $3 FROM job_webhooks w WHERE w.job_id = $1 AND (w.events & 8) <> 0 AND "
        "NOT EXISTS (SELECT 1 FROM webhook_events e WHERE e.job_id = $1 AND "
        "e.type = 'progress' AND e.created_ms > $3 - $4)",
    [SRV_SQL_WH_SUPERSEDE] =
        "UPDATE webhook_events SET state = 'superseded' WHERE job_id = $1 AND "
        "type = 'progress' AND state = 'pending' AND "
        "seq < (SELECT max(seq) FROM webhook_events WHERE job_id = $1)",
    /* The due event no other node holds (SKIP LOCKED), leased to this
     * sender: the lease keeps other nodes away while it sends outside any
     * transaction, the attempt count fences its record. */
    [SRV_SQL_WH_CLAIM] =
        "UPDATE webhook_events SET attempts = attempts + 1, lease_until_ms = $2 "
        "WHERE seq = (SELECT seq FROM webhook_events WHERE state = 'pending' AND "
        "next_ms <= $1 AND (lease_until_ms IS NULL OR lease_until_ms <= $1) "
        "ORDER BY next_ms, seq LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING " WH_COLS,
    [SRV_SQL_WH_RECORD] =
        "UPDATE webhook_events SET state = CASE WHEN state = 'superseded' THEN state "
        "ELSE $1 END, next_ms = CASE WHEN $2 > 0 THEN $2 ELSE next_ms END, "
        "lease_until_ms = NULL, "
        "body = coalesce(body, $3) WHERE seq = $4 AND attempts = $5",
    [SRV_SQL_WH_ATTEMPT_ADD] =
        "INSERT INTO webhook_attempts(event_seq, n, at_ms, duration_ms, http_status, "
        "error, next_ms) VALUES ($1, $2, $3, $4, NULLIF($5, 0), $6, NULLIF($7, 0)) "
        "ON CONFLICT DO NOTHING",
    [SRV_SQL_WH_LIST] =
        "SELECT e.id, e.type, e.state, e.job_attempt, e.created_ms, e.next_ms, "
        "e.attempts, a.n, a.at_ms, a.duration_ms, a.http_status, a.error, a.next_ms "
        "FROM webhook_events e LEFT JOIN webhook_attempts a ON a.event_seq = e.seq "
        "WHERE e.job_id = $1 ORDER BY e.seq, a.n",
    [SRV_SQL_WH_SECRET_SET] = "UPDATE tokens SET webhook_secret = $1 WHERE id = $2",
    [SRV_SQL_WH_SECRET_GET] = "SELECT webhook_secret FROM tokens WHERE id = $1",
    [SRV_SQL_NOTIFY] = "SELECT pg_notify('voxtet_jobs', '')",
    [SRV_SQL_NODE_UPSERT] =
        "INSERT INTO nodes(id, host, pid, listen, started_ms, last_seen_ms, running) "
        "VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (id) DO UPDATE SET "
        "host = EXCLUDED.host, pid = EXCLUDED.pid, listen = EXCLUDED.listen, "
        "started_ms = EXCLUDED.started_ms, last_seen_ms = EXCLUDED.last_seen_ms, "
        "running = EXCLUDED.running",
    [SRV_SQL_NODE_SEEN] =
        "UPDATE nodes SET last_seen_ms = $2, running = $3 WHERE id = $1",
    [SRV_SQL_NODE_LIST] =
        "SELECT id, host, pid, listen, started_ms, last_seen_ms, running "
        "FROM nodes ORDER BY started_ms, id",
    [SRV_SQL_TOKEN_LIMITS_GET] =
        "SELECT share, max_running, max_queued, max_bytes FROM tokens WHERE id = $1",
    /* NULL arguments bind as text: the casts accept both. */
    [SRV_SQL_TOKEN_LIMITS_SET] =
        "UPDATE tokens SET share = $2::bigint, max_running = $3::bigint, "
        "max_queued = $4::bigint, max_bytes = $5::bigint WHERE id = $1",
    /* Creations of one token with a quota run one after the other, each
     * seeing the jobs and volumes of the ones before (the lock does not
     * conflict with the key-share locks of concurrent inserts' foreign
     * keys, nor with readers). */
    [SRV_SQL_TOKEN_LOCK] = "SELECT id FROM tokens WHERE id = $1 FOR NO KEY UPDATE",
    [SRV_SQL_USAGE] =
        "SELECT (SELECT count(*) FROM jobs WHERE tenant = $1 AND state = 'running'), "
        "(SELECT count(*) FROM jobs WHERE tenant = $1 AND state = 'queued'), "
        "(SELECT coalesce(sum(bytes), 0) FROM volumes WHERE tenant = $1) + "
        "(SELECT coalesce(sum(output_bytes), 0) FROM jobs WHERE tenant = $1)",
    [SRV_SQL_JOB_OUTPUT_BYTES] = "UPDATE jobs SET output_bytes = $1 WHERE id = $2 AND "
                                 "attempts = $3 AND state = 'running'",
};

/* Records a failure of res (may be NULL) and its SQLSTATE. */
static enum srv_status fail(struct srv_db *c, const PGresult *res, struct srv_error *err,
                            const char *what)
{
    const char *state = res ? PQresultErrorField(res, PG_DIAG_SQLSTATE) : NULL;
    snprintf(c->sqlstate, sizeof c->sqlstate, "%s", state ? state : "");
    const char *msg = res ? PQresultErrorMessage(res) : "";
    if (!msg || !*msg)
        msg = PQerrorMessage(c->pg);
    char clean[400];
    snprintf(clean, sizeof clean, "%s", msg ? msg : "");
    clean[strcspn(clean, "\n")] = '\0';
    return srv_error_set(err, SRV_EDB, "%s: %s", what, clean);
}

/* Runs a command without parameters (BEGIN, a migration file...). */
static enum srv_status exec(struct srv_db *c, const char *text, struct srv_error *err)
{
    PGresult *res = PQexec(c->pg, text);
    ExecStatusType s = PQresultStatus(res);
    enum srv_status st = s == PGRES_COMMAND_OK || s == PGRES_TUPLES_OK
                             ? SRV_OK
                             : fail(c, res, err, "postgresql");
    PQclear(res);
    return st;
}

static void db_disconnect(struct srv_db *c)
{
    if (!c)
        return;
    PQclear(c->q.res);
    PQfinish(c->pg);
    free(c);
}

static enum srv_status db_connect(struct srv_db **out, const char *url,
                                  struct srv_error *err)
{
    struct srv_db *c = calloc(1, sizeof *c);
    if (!c)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    c->q.c = c;
    /* A dead server must not hang a request for the kernel's TCP timeout. */
    const char *keys[] = {"dbname", "connect_timeout", "application_name", NULL};
    const char *vals[] = {url, "3", "voxtetd", NULL};
    c->pg = PQconnectdbParams(keys, vals, 1);
    if (!c->pg || PQstatus(c->pg) != CONNECTION_OK) {
        char msg[300];
        snprintf(msg, sizeof msg, "%s", c->pg ? PQerrorMessage(c->pg) : "out of memory");
        msg[strcspn(msg, "\n")] = '\0';
        db_disconnect(c);
        return srv_error_set(err, SRV_EDB, "connect to PostgreSQL: %s", msg);
    }
    enum srv_status st = exec(c, "SET client_min_messages = warning", err);
    if (st != SRV_OK) {
        db_disconnect(c);
        return st;
    }
    *out = c;
    return SRV_OK;
}

static bool db_broken(struct srv_db *c)
{
    return PQstatus(c->pg) != CONNECTION_OK;
}

static enum srv_status db_migrate_lock(struct srv_db *c, bool lock, struct srv_error *err)
{
    char text[96];
    snprintf(text, sizeof text, "SELECT pg_advisory_%s(%d)", lock ? "lock" : "unlock",
             MIGRATE_LOCK_KEY);
    enum srv_status st = exec(c, text, err);
    if (st == SRV_OK && lock)
        st =
            exec(c,
                 "CREATE TABLE IF NOT EXISTS voxtet_schema (version INTEGER PRIMARY KEY, "
                 "name TEXT NOT NULL, applied_at TIMESTAMPTZ NOT NULL DEFAULT now())",
                 err);
    return st;
}

static enum srv_status db_version(struct srv_db *c, int *v, struct srv_error *err)
{
    PGresult *res = PQexec(c->pg, "SELECT COALESCE(max(version), 0) FROM voxtet_schema");
    enum srv_status st = SRV_OK;
    if (PQresultStatus(res) == PGRES_TUPLES_OK && PQntuples(res) == 1)
        *v = atoi(PQgetvalue(res, 0, 0));
    else
        st = fail(c, res, err, "schema version");
    PQclear(res);
    return st;
}

static void db_rollback(struct srv_db *c)
{
    if (PQtransactionStatus(c->pg) != PQTRANS_IDLE) {
        PGresult *res = PQexec(c->pg, "ROLLBACK");
        PQclear(res);
    }
}

static enum srv_status db_apply(struct srv_db *c, const char *text, int version,
                                const char *name, struct srv_error *err)
{
    char v[16];
    snprintf(v, sizeof v, "%d", version);
    const char *params[2] = {v, name};
    enum srv_status st = exec(c, "BEGIN", err);
    if (st == SRV_OK)
        st = exec(c, text, err);
    if (st == SRV_OK) {
        PGresult *res = PQexecParams(
            c->pg, "INSERT INTO voxtet_schema(version, name) VALUES ($1::int, $2)", 2,
            NULL, params, NULL, NULL, 0);
        if (PQresultStatus(res) != PGRES_COMMAND_OK)
            st = fail(c, res, err, "schema version");
        PQclear(res);
    }
    if (st == SRV_OK)
        st = exec(c, "COMMIT", err);
    if (st != SRV_OK)
        db_rollback(c);
    return st;
}

static enum srv_status db_begin(struct srv_db *c, bool write, bool durable,
                                struct srv_error *err)
{
    c->sqlstate[0] = '\0';
    if (!write)
        return exec(c, "BEGIN READ ONLY", err);
    return exec(c, durable ? "BEGIN" : "BEGIN; SET LOCAL synchronous_commit = off", err);
}

static enum srv_status db_commit(struct srv_db *c, struct srv_error *err)
{
    return exec(c, "COMMIT", err);
}

static bool db_retryable(struct srv_db *c)
{
    /* serialization_failure, deadlock_detected, unique_violation (an
     * Idempotency-Key raced by another node: the retry finds its job). */
    return strcmp(c->sqlstate, "40001") == 0 || strcmp(c->sqlstate, "40P01") == 0 ||
           strcmp(c->sqlstate, "23505") == 0;
}

static Oid arg_oid(enum srv_arg_type t)
{
    /* pg_type OIDs of int8, float8, text; SQL NULL binds as text. */
    return t == SRV_ARG_INT ? 20 : t == SRV_ARG_DBL ? 701 : 25;
}

#define MAX_ARGS 16

static enum srv_status db_query(struct srv_db *c, enum srv_sql id,
                                const struct srv_arg *a, int na, struct srv_dbq **out,
                                struct srv_error *err)
{
    char name[16], buf[MAX_ARGS][32];
    const char *vals[MAX_ARGS];
    Oid types[MAX_ARGS];
    if (na > MAX_ARGS)
        return srv_error_set(err, SRV_EINVAL, "statement %d: too many arguments", id);
    snprintf(name, sizeof name, "vt%d", (int)id);
    for (int i = 0; i < na; i++) {
        types[i] = arg_oid(a[i].t);
        switch (a[i].t) {
        case SRV_ARG_INT:
            snprintf(buf[i], sizeof buf[i], "%lld", (long long)a[i].i);
            vals[i] = buf[i];
            break;
        case SRV_ARG_DBL:
            snprintf(buf[i], sizeof buf[i], "%.17g", a[i].d);
            vals[i] = buf[i];
            break;
        case SRV_ARG_TEXT:
            vals[i] = a[i].s;
            break;
        default:
            vals[i] = NULL;
        }
    }
    c->sqlstate[0] = '\0';
    if (!c->prepared[id]) {
        PGresult *res = PQprepare(c->pg, name, sql[id], na, types);
        enum srv_status st = PQresultStatus(res) == PGRES_COMMAND_OK
                                 ? SRV_OK
                                 : fail(c, res, err, "prepare");
        PQclear(res);
        if (st != SRV_OK)
            return st;
        c->prepared[id] = true;
    }
    PGresult *res = PQexecPrepared(c->pg, name, na, vals, NULL, NULL, 0);
    ExecStatusType s = PQresultStatus(res);
    if (s != PGRES_TUPLES_OK && s != PGRES_COMMAND_OK) {
        enum srv_status st = fail(c, res, err, "query");
        PQclear(res);
        return st;
    }
    struct srv_dbq *q = &c->q;
    PQclear(q->res);
    q->res = res;
    q->row = -1;
    q->nrows = PQntuples(res);
    const char *n = PQcmdTuples(res);
    q->changes = n && *n ? atoll(n) : 0;
    *out = q;
    return SRV_OK;
}

static int db_next(struct srv_dbq *q, struct srv_error *err)
{
    (void)err;
    if (q->row + 1 >= q->nrows)
        return 0;
    q->row++;
    return 1;
}

static bool db_is_null(struct srv_dbq *q, int col)
{
    return PQgetisnull(q->res, q->row, col) != 0;
}

static int64_t db_col_int(struct srv_dbq *q, int col)
{
    return db_is_null(q, col) ? 0 : strtoll(PQgetvalue(q->res, q->row, col), NULL, 10);
}

static double db_col_dbl(struct srv_dbq *q, int col)
{
    return db_is_null(q, col) ? 0 : strtod(PQgetvalue(q->res, q->row, col), NULL);
}

static const char *db_col_text(struct srv_dbq *q, int col)
{
    return db_is_null(q, col) ? NULL : PQgetvalue(q->res, q->row, col);
}

static int64_t db_changes(struct srv_dbq *q)
{
    return q->changes;
}

static void db_done(struct srv_dbq *q)
{
    if (!q)
        return;
    PQclear(q->res);
    q->res = NULL;
}

static int db_wait(struct srv_db *c, int timeout_ms)
{
    if (!c->listening) {
        if (exec(c, "LISTEN voxtet_jobs", NULL) != SRV_OK)
            return -1;
        c->listening = true;
    }
    int got = 0;
    PGnotify *n;
    for (int round = 0; round < 2 && !got; round++) {
        if (PQconsumeInput(c->pg) == 0)
            return -1;
        while ((n = PQnotifies(c->pg)) != NULL) {
            got = 1;
            PQfreemem(n);
        }
        if (got || round == 1)
            break;
        struct pollfd p = {.fd = PQsocket(c->pg), .events = POLLIN};
        if (p.fd < 0)
            return -1;
        int r = poll(&p, 1, timeout_ms);
        if (r < 0)
            return -1;
        if (r == 0)
            return 0;
    }
    return got;
}

const struct srv_db_backend srv_db_pg = {
    .name = "postgresql",
    .shared = true,
    .pool_size = 6,
    .autocommit_single = true,
    .sql = sql,
    .connect = db_connect,
    .disconnect = db_disconnect,
    .broken = db_broken,
    .migrations_subdir = "postgresql",
    .migrate_lock = db_migrate_lock,
    .version = db_version,
    .apply = db_apply,
    .begin = db_begin,
    .commit = db_commit,
    .rollback = db_rollback,
    .retryable = db_retryable,
    .query = db_query,
    .next = db_next,
    .is_null = db_is_null,
    .col_int = db_col_int,
    .col_dbl = db_col_dbl,
    .col_text = db_col_text,
    .changes = db_changes,
    .done = db_done,
    .wait = db_wait,
};
