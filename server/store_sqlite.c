/* The job store's SQLite backend: its SQL and its connection; the logic is
 * in jobstore.c (contract: jobstore_db.h).
 *
 * One file (WAL, synchronous=FULL so a commit is on disk before the client
 * hears 201, busy_timeout for other processes such as an operator's shell
 * or `voxtetd token create`), one connection per process (pool_size 1):
 * the statements are short point lookups and single-row updates, so a
 * single writer costs nothing measurable at this service's request rates.
 * Writes run in BEGIN IMMEDIATE.  Each statement is prepared once per
 * connection and reset after use.  The schema version is PRAGMA
 * user_version; the data-directory lock keeps a second daemon away, so
 * migrations need no lock of their own.
 */
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "jobstore_db.h"

struct srv_dbq {
    struct srv_db *c;
    sqlite3_stmt *st;
    int rc;     /* result of the last step */
    bool fresh; /* the first step is done and not yet returned by next() */
};

struct srv_db {
    sqlite3 *db;
    struct srv_dbq q[SRV_SQL_N];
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
#define RUNNING_EXPIRED "state = 'running' AND (?2 OR lease_until_ms < ?1)"
/* The claim's choice (jobstore.h): the tokens with a queued job and room
 * under their running limit (?3: the daemon's default), fewest running
 * per share first, then the least recently served, then the id; the
 * first job of that token by priority and age.  Each subquery is one
 * probe of a partial index (jobs_queue, jobs_running, jobs_started). */
#define CLAIM_PICK                                                                       \
    "SELECT (SELECT q.seq FROM jobs q WHERE q.tenant = t.id AND q.state = 'queued' "     \
    "ORDER BY q.priority DESC, q.seq LIMIT 1) FROM (SELECT k.id, k.share, "              \
    "coalesce(k.max_running, ?3) AS lim, (SELECT count(*) FROM jobs r WHERE r.tenant = " \
    "k.id AND r.state = 'running') AS running, coalesce((SELECT s.started_ms FROM jobs " \
    "s WHERE s.tenant = k.id AND s.started_ms IS NOT NULL ORDER BY s.started_ms DESC "   \
    "LIMIT 1), 0) AS served FROM tokens k WHERE EXISTS (SELECT 1 FROM jobs q WHERE "     \
    "q.tenant = k.id AND q.state = 'queued')) t WHERE t.lim = 0 OR t.running < t.lim "   \
    "ORDER BY t.running * 1.0 / t.share, t.served, t.id LIMIT 1"
#define WH_COLS "seq, id, job_id, type, job_attempt, created_ms, attempts, body"
/* The row (of table t) has every label of the JSON object at argument a:
 * no label of the filter is missing or different (keys are [A-Za-z0-9._-],
 * so they can be quoted in a JSON path as they are). */
#define LABELS_MATCH(t, a)                                                               \
    "NOT EXISTS (SELECT 1 FROM json_each(" a ") f WHERE json_extract(coalesce(" t        \
    ".labels, '{}'), '$.\"' || f.key || '\"') IS NOT f.value)"
#define FINAL_STATE "state IN ('succeeded', 'failed', 'cancelled')"
#define NOT_IN_USE                                                                       \
    "NOT EXISTS (SELECT 1 FROM jobs j WHERE j.volume_id = volumes.id AND "               \
    "j.state IN ('queued', 'running'))"

static const char *const sql[SRV_SQL_N] = {
    [SRV_SQL_PING] = "SELECT count(*) FROM tokens",
    [SRV_SQL_TOKEN_ADD] =
        "INSERT INTO tokens(name, hash, created_ms) VALUES (?, ?, ?) RETURNING id",
    [SRV_SQL_TOKEN_FIND] = "SELECT id FROM tokens WHERE hash = ?",
    [SRV_SQL_TOKEN_COUNT] = "SELECT count(*) FROM tokens WHERE ?1 IS NULL OR name = ?1",
    [SRV_SQL_TOKEN_ADMIN_GET] = "SELECT admin FROM tokens WHERE id = ?",
    [SRV_SQL_TOKEN_ADMIN_SET] = "UPDATE tokens SET admin = ?2 WHERE id = ?1",
    [SRV_SQL_TOKEN_AUTH] =
        "SELECT t.id, coalesce(t.last_used_ms, 0) FROM token_secrets k "
        "JOIN tokens t ON t.id = k.token_id WHERE k.hash = ?1 AND t.revoked_ms IS NULL "
        "AND (k.expires_ms IS NULL OR k.expires_ms > ?2)",
    [SRV_SQL_TOKEN_TOUCH] = "UPDATE tokens SET last_used_ms = ?1 WHERE id = ?2",
    /* The current secret's fingerprint; the rotated secrets still valid. */
    [SRV_SQL_TOKEN_LIST] =
        "SELECT t.id, t.name, t.created_ms, coalesce(t.last_used_ms, 0), "
        "coalesce(t.revoked_ms, 0), "
        "(SELECT substr(k.hash, 1, 8) FROM token_secrets k WHERE k.token_id = t.id "
        "AND k.expires_ms IS NULL ORDER BY k.created_ms DESC LIMIT 1), "
        "(SELECT count(*) FROM token_secrets k WHERE k.token_id = t.id "
        "AND k.expires_ms > ?1) FROM tokens t ORDER BY t.id",
    [SRV_SQL_TOKEN_LIVE_ID] =
        "SELECT id FROM tokens WHERE revoked_ms IS NULL AND id = ?1",
    [SRV_SQL_TOKEN_LIVE_NAME] =
        "SELECT id FROM tokens WHERE revoked_ms IS NULL AND name = ?1",
    [SRV_SQL_TOKEN_REVOKE] = "UPDATE tokens SET revoked_ms = ?1 WHERE id = ?2",
    [SRV_SQL_TOKEN_EXPIRE] =
        "UPDATE token_secrets SET expires_ms = ?1 WHERE token_id = ?2 "
        "AND (expires_ms IS NULL OR expires_ms > ?1)",
    [SRV_SQL_TOKEN_SECRET_ADD] =
        "INSERT INTO token_secrets(hash, token_id, created_ms) VALUES (?1, ?2, ?3)",
    [SRV_SQL_VOL_INSERT] =
        "INSERT INTO volumes(id, tenant, nx, ny, nz, dx, dy, dz, datatype, "
        "nifti_version, bytes, sha256, gz, created_ms) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
    [SRV_SQL_VOL_GET] = "SELECT " VOL_COLS " FROM volumes WHERE id = ? AND tenant = ?",
    [SRV_SQL_VOL_LIST] = "SELECT " VOL_COLS " FROM volumes WHERE tenant = ?1 AND "
                         "(?2 <= 0 OR seq < ?2) ORDER BY seq DESC LIMIT ?3",
    [SRV_SQL_VOL_ACTIVE_JOBS] = "SELECT count(*) FROM jobs WHERE volume_id = ? AND "
                                "tenant = ? AND state IN ('queued', 'running')",
    [SRV_SQL_VOL_DELETE] = "DELETE FROM volumes WHERE id = ? AND tenant = ?",
    [SRV_SQL_VOL_OWNED] = "SELECT 1 FROM volumes WHERE id = ? AND tenant = ?",
    [SRV_SQL_VOL_META] =
        "UPDATE volumes SET external_id = ?2, labels = ?3, expires_ms = ?4 WHERE id = ?1",
    [SRV_SQL_VOL_BY_EXTERNAL] =
        "SELECT id FROM volumes WHERE tenant = ?1 AND external_id = ?2",
    [SRV_SQL_VOL_FIND] =
        "SELECT " VOL_COLS " FROM volumes WHERE tenant = ?1 AND "
        "(?2 <= 0 OR seq < ?2) AND (?4 IS NULL OR external_id = ?4) "
        "AND (?5 IS NULL OR " LABELS_MATCH("volumes", "?5") ") "
                                                            "ORDER BY seq DESC LIMIT ?3",
    [SRV_SQL_JOB_GET] = "SELECT " JOB_COLS ", " JOB_WEBHOOK
                        " FROM jobs WHERE id = ?1 AND (?2 < 0 OR tenant = ?2)",
    /* TOKEN_AUTH and JOB_GET in one: no row for an unknown token, a row
     * of NULL job columns for a job the token does not see */
    [SRV_SQL_JOB_GET_AUTH] =
        "WITH tok AS (SELECT t.id AS tid, coalesce(t.last_used_ms, 0) AS tlu "
        "FROM token_secrets k JOIN tokens t ON t.id = k.token_id WHERE k.hash = ?1 "
        "AND t.revoked_ms IS NULL AND (k.expires_ms IS NULL OR k.expires_ms > ?2)) "
        "SELECT " JOB_COLS ", " JOB_WEBHOOK ", tok.tid, tok.tlu FROM tok "
        "LEFT JOIN jobs ON jobs.id = ?3 AND jobs.tenant = tok.tid",
    [SRV_SQL_JOB_IDEM] = "SELECT id, request_hash FROM jobs WHERE tenant = ? AND "
                         "idem_key = ?",
    [SRV_SQL_JOB_INSERT] =
        "INSERT INTO jobs(id, tenant, volume_id, state, params, outputs, idem_key, "
        "request_hash, estimate_bytes, created_ms, priority) "
        "VALUES (?, ?, ?, 'queued', ?, ?, ?, ?, ?, ?, ?)",
    [SRV_SQL_JOB_LIST] = "SELECT " JOB_COLS " FROM jobs WHERE tenant = ?1 AND "
                         "(?2 IS NULL OR state = ?2) AND (?3 <= 0 OR seq < ?3) "
                         "ORDER BY seq DESC LIMIT ?4",
    [SRV_SQL_JOB_STATE] =
        "SELECT state FROM jobs WHERE id = ?1 AND (?2 < 0 OR tenant = ?2)",
    [SRV_SQL_JOB_CANCEL_QUEUED] = "UPDATE jobs SET state = 'cancelled', finished_ms = ?, "
                                  "cancel_requested = 1 WHERE id = ?",
    [SRV_SQL_JOB_CANCEL_RUNNING] = "UPDATE jobs SET cancel_requested = 1 WHERE id = ?",
    [SRV_SQL_JOB_DELETE] = "DELETE FROM jobs WHERE id = ? AND tenant = ?",
    [SRV_SQL_JOB_META] =
        "UPDATE jobs SET external_id = ?2, labels = ?3, retain_ms = ?4 WHERE id = ?1",
    [SRV_SQL_JOB_BY_EXTERNAL] =
        "SELECT id FROM jobs WHERE tenant = ?1 AND external_id = ?2",
    [SRV_SQL_JOB_FIND] =
        "SELECT " JOB_COLS " FROM jobs WHERE tenant = ?1 AND (?2 IS NULL OR state = ?2) "
        "AND (?3 <= 0 OR seq < ?3) AND (?5 IS NULL OR external_id = ?5) "
        "AND (?6 IS NULL OR volume_id = ?6) AND (?7 IS NULL OR " LABELS_MATCH(
            "jobs", "?7") ") ORDER BY seq DESC LIMIT ?4",
    [SRV_SQL_SWEEP_JOBS] = "SELECT id, tenant FROM jobs WHERE " FINAL_STATE
                           " AND retain_ms IS NOT NULL AND finished_ms + retain_ms <= ?1 "
                           "ORDER BY finished_ms + retain_ms LIMIT ?2",
    [SRV_SQL_SWEEP_JOB_DELETE] = "DELETE FROM jobs WHERE id = ?1 AND " FINAL_STATE
                                 " AND finished_ms + retain_ms <= ?2",
    [SRV_SQL_SWEEP_VOLUMES] =
        "SELECT id, tenant FROM volumes WHERE expires_ms <= ?1 AND " NOT_IN_USE
        " ORDER BY expires_ms LIMIT ?2",
    [SRV_SQL_SWEEP_VOL_DELETE] =
        "DELETE FROM volumes WHERE id = ?1 AND expires_ms <= ?2 AND " NOT_IN_USE,
    [SRV_SQL_EXPIRED_INSERT] =
        "INSERT INTO expired(id, kind, tenant, deleted_ms) VALUES (?1, ?2, ?3, ?4)",
    [SRV_SQL_EXPIRED_PENDING] =
        "SELECT id, kind, tenant, deleted_ms FROM expired WHERE files_removed_ms IS NULL "
        "ORDER BY deleted_ms LIMIT ?1",
    [SRV_SQL_EXPIRED_DONE] = "UPDATE expired SET files_removed_ms = ?2 WHERE id = ?1",
    [SRV_SQL_EXPIRED_GET] =
        "SELECT deleted_ms FROM expired WHERE id = ?1 AND tenant = ?2 AND kind = ?3",
    [SRV_SQL_PROGRESS_LIST] =
        "SELECT p.stats FROM progress p JOIN jobs j ON j.id = p.job_id "
        "WHERE p.job_id = ? AND p.attempt = j.attempts ORDER BY p.n",
    [SRV_SQL_COUNTS] = "SELECT state, count(*) FROM jobs GROUP BY state",
    [SRV_SQL_CLAIM] =
        "UPDATE jobs SET state = 'running', attempts = attempts + 1, "
        "lease_until_ms = ?1, started_ms = COALESCE(started_ms, ?2), error = NULL "
        "WHERE seq = (" CLAIM_PICK ") RETURNING " JOB_COLS,
    [SRV_SQL_PROGRESS_DROP_OLD] = "DELETE FROM progress WHERE job_id = ?1 AND attempt < "
                                  "(SELECT attempts FROM jobs WHERE id = ?1)",
    /* One writer at a time: a claim always sees the others' running jobs. */
    [SRV_SQL_CLAIM_SERIALIZE] = NULL,
    [SRV_SQL_CLAIM_OVER] = NULL,
    [SRV_SQL_HEARTBEAT] = "UPDATE jobs SET lease_until_ms = ? WHERE id = ? AND "
                          "attempts = ? AND state = 'running' RETURNING cancel_requested",
    [SRV_SQL_PROGRESS_UPDATE] =
        "UPDATE jobs SET progress = max(progress, ?), stage = ?, nstages = ?, "
        "iteration = ?, phase = ?, stats = ? "
        "WHERE id = ? AND attempts = ? AND state = 'running'",
    [SRV_SQL_PROGRESS_INSERT] =
        "INSERT INTO progress(job_id, attempt, n, created_ms, stats) VALUES (?1, ?2, "
        "(SELECT count(*) FROM progress WHERE job_id = ?1 AND attempt = ?2), ?3, ?4)",
    [SRV_SQL_FINISH] =
        "UPDATE jobs SET state = ?, error = ?, finished_ms = ?, lease_until_ms = NULL, "
        "progress = max(progress, ?) WHERE id = ? AND attempts = ? AND state = 'running'",
    [SRV_SQL_RELEASE] = "UPDATE jobs SET state = 'queued', lease_until_ms = NULL "
                        "WHERE id = ? AND attempts = ? AND state = 'running'",
    [SRV_SQL_RECLAIM_CANCEL] = "UPDATE jobs SET state = 'cancelled', finished_ms = ?1, "
                               "lease_until_ms = NULL WHERE cancel_requested = 1 "
                               "AND " RUNNING_EXPIRED,
    [SRV_SQL_RECLAIM_FAIL] =
        "UPDATE jobs SET state = 'failed', finished_ms = ?1, "
        "lease_until_ms = NULL, error = ?4 WHERE " RUNNING_EXPIRED " AND attempts >= ?3",
    [SRV_SQL_RECLAIM_REQUEUE] =
        "UPDATE jobs SET state = 'queued', lease_until_ms = NULL WHERE " RUNNING_EXPIRED,
    /* webhooks (migrations/004_webhooks.sql) */
    [SRV_SQL_WH_SET] =
        "INSERT INTO job_webhooks(job_id, url, events) VALUES (?1, ?2, ?3)",
    [SRV_SQL_WH_TARGET] =
        "SELECT w.url, w.events, t.webhook_secret FROM job_webhooks w "
        "JOIN jobs j ON j.id = w.job_id JOIN tokens t ON t.id = j.tenant "
        "WHERE w.job_id = ?1",
    [SRV_SQL_WH_PROGRESS_ADD] =
        "INSERT INTO webhook_events(id, job_id, type, job_attempt, created_ms, next_ms) "
        "SELECT 'msg_' || lower(hex(randomblob(16))), ?1, 'progress', ?2, ?3, ?3 "
        "FROM job_webhooks w WHERE w.job_id = ?1 AND (w.events & 8) <> 0 AND NOT EXISTS "
        "(SELECT 1 FROM webhook_events e WHERE e.job_id = ?1 AND e.type = 'progress' "
        "AND e.created_ms > ?3 - ?4)",
    [SRV_SQL_WH_SUPERSEDE] =
        "UPDATE webhook_events SET state = 'superseded' WHERE job_id = ?1 AND "
        "type = 'progress' AND state = 'pending' AND "
        "seq < (SELECT max(seq) FROM webhook_events WHERE job_id = ?1)",
    [SRV_SQL_WH_CLAIM] =
        "UPDATE webhook_events SET attempts = attempts + 1, lease_until_ms = ?2 "
        "WHERE seq = (SELECT seq FROM webhook_events WHERE state = 'pending' AND "
        "next_ms <= ?1 AND (lease_until_ms IS NULL OR lease_until_ms <= ?1) "
        "ORDER BY next_ms, seq LIMIT 1) RETURNING " WH_COLS,
    [SRV_SQL_WH_RECORD] =
        "UPDATE webhook_events SET state = CASE WHEN state = 'superseded' THEN state "
        "ELSE ?1 END, next_ms = CASE WHEN ?2 > 0 THEN ?2 ELSE next_ms END, "
        "lease_until_ms = NULL, "
        "body = coalesce(body, ?3) WHERE seq = ?4 AND attempts = ?5",
    [SRV_SQL_WH_ATTEMPT_ADD] =
        "INSERT INTO webhook_attempts(event_seq, n, at_ms, duration_ms, http_status, "
        "error, next_ms) VALUES (?1, ?2, ?3, ?4, NULLIF(?5, 0), ?6, NULLIF(?7, 0)) "
        "ON CONFLICT DO NOTHING",
    [SRV_SQL_WH_LIST] =
        "SELECT e.id, e.type, e.state, e.job_attempt, e.created_ms, e.next_ms, "
        "e.attempts, a.n, a.at_ms, a.duration_ms, a.http_status, a.error, a.next_ms "
        "FROM webhook_events e LEFT JOIN webhook_attempts a ON a.event_seq = e.seq "
        "WHERE e.job_id = ?1 ORDER BY e.seq, a.n",
    [SRV_SQL_WH_SECRET_SET] = "UPDATE tokens SET webhook_secret = ?1 WHERE id = ?2",
    [SRV_SQL_WH_SECRET_GET] = "SELECT webhook_secret FROM tokens WHERE id = ?1",
    [SRV_SQL_TOKEN_LIMITS_GET] =
        "SELECT share, max_running, max_queued, max_bytes FROM tokens WHERE id = ?1",
    [SRV_SQL_TOKEN_LIMITS_SET] = "UPDATE tokens SET share = ?2, max_running = ?3, "
                                 "max_queued = ?4, max_bytes = ?5 WHERE id = ?1",
    /* BEGIN IMMEDIATE already holds the only write lock. */
    [SRV_SQL_TOKEN_LOCK] = "SELECT id FROM tokens WHERE id = ?1",
    [SRV_SQL_USAGE] =
        "SELECT (SELECT count(*) FROM jobs WHERE tenant = ?1 AND state = 'running'), "
        "(SELECT count(*) FROM jobs WHERE tenant = ?1 AND state = 'queued'), "
        "(SELECT coalesce(sum(bytes), 0) FROM volumes WHERE tenant = ?1) + "
        "(SELECT coalesce(sum(output_bytes), 0) FROM jobs WHERE tenant = ?1)",
    [SRV_SQL_JOB_OUTPUT_BYTES] = "UPDATE jobs SET output_bytes = ?1 WHERE id = ?2 AND "
                                 "attempts = ?3 AND state = 'running'",
};

static enum srv_status fail(struct srv_db *c, struct srv_error *err, const char *what)
{
    return srv_error_set(err, SRV_EDB, "%s: %s", what, sqlite3_errmsg(c->db));
}

static enum srv_status exec(struct srv_db *c, const char *text, struct srv_error *err)
{
    char *msg = NULL;
    if (sqlite3_exec(c->db, text, NULL, NULL, &msg) != SQLITE_OK) {
        enum srv_status st =
            srv_error_set(err, SRV_EDB, "%s", msg ? msg : "sqlite error");
        sqlite3_free(msg);
        return st;
    }
    return SRV_OK;
}

static void db_disconnect(struct srv_db *c)
{
    if (!c)
        return;
    for (int i = 0; i < SRV_SQL_N; i++)
        sqlite3_finalize(c->q[i].st);
    sqlite3_close(c->db);
    free(c);
}

static enum srv_status db_connect(struct srv_db **out, const char *path,
                                  struct srv_error *err)
{
    struct srv_db *c = calloc(1, sizeof *c);
    if (!c)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    enum srv_status st;
    int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX;
    if (sqlite3_open_v2(path, &c->db, flags, NULL) != SQLITE_OK) {
        st = srv_error_set(err, SRV_EDB, "open %s: %s", path,
                           c->db ? sqlite3_errmsg(c->db) : "out of memory");
        goto fail;
    }
    sqlite3_busy_timeout(c->db, 5000);
    if ((st = exec(c, "PRAGMA journal_mode = WAL", err)) != SRV_OK ||
        (st = exec(c, "PRAGMA synchronous = FULL", err)) != SRV_OK ||
        (st = exec(c, "PRAGMA foreign_keys = ON", err)) != SRV_OK)
        goto fail;
    for (int i = 0; i < SRV_SQL_N; i++)
        c->q[i].c = c;
    *out = c;
    return SRV_OK;
fail:
    db_disconnect(c);
    return st;
}

static bool db_broken(struct srv_db *c)
{
    (void)c;
    return false;
}

static enum srv_status db_migrate_lock(struct srv_db *c, bool lock, struct srv_error *err)
{
    (void)c, (void)lock, (void)err;
    return SRV_OK;
}

static enum srv_status db_version(struct srv_db *c, int *v, struct srv_error *err)
{
    sqlite3_stmt *st;
    if (sqlite3_prepare_v2(c->db, "PRAGMA user_version", -1, &st, NULL) != SQLITE_OK)
        return fail(c, err, "schema version");
    enum srv_status rc = SRV_OK;
    if (sqlite3_step(st) == SQLITE_ROW)
        *v = sqlite3_column_int(st, 0);
    else
        rc = fail(c, err, "schema version");
    sqlite3_finalize(st);
    return rc;
}

static void db_rollback(struct srv_db *c)
{
    if (!sqlite3_get_autocommit(c->db))
        sqlite3_exec(c->db, "ROLLBACK", NULL, NULL, NULL);
}

static enum srv_status db_apply(struct srv_db *c, const char *text, int version,
                                const char *name, struct srv_error *err)
{
    (void)name;
    char pragma[64];
    snprintf(pragma, sizeof pragma, "PRAGMA user_version = %d", version);
    enum srv_status st = exec(c, "BEGIN IMMEDIATE", err);
    if (st == SRV_OK && (st = exec(c, text, err)) == SRV_OK &&
        (st = exec(c, pragma, err)) == SRV_OK)
        st = exec(c, "COMMIT", err);
    if (st != SRV_OK)
        db_rollback(c);
    return st;
}

static enum srv_status db_begin(struct srv_db *c, bool write, bool durable,
                                struct srv_error *err)
{
    (void)durable; /* one file, one writer: every commit is synchronous=FULL */
    return exec(c, write ? "BEGIN IMMEDIATE" : "BEGIN", err);
}

static enum srv_status db_commit(struct srv_db *c, struct srv_error *err)
{
    return exec(c, "COMMIT", err);
}

static bool db_retryable(struct srv_db *c)
{
    (void)c;
    return false;
}

static enum srv_status db_query(struct srv_db *c, enum srv_sql id,
                                const struct srv_arg *a, int na, struct srv_dbq **out,
                                struct srv_error *err)
{
    struct srv_dbq *q = &c->q[id];
    if (!q->st && sqlite3_prepare_v3(c->db, sql[id], -1, SQLITE_PREPARE_PERSISTENT,
                                     &q->st, NULL) != SQLITE_OK) {
        q->st = NULL;
        return fail(c, err, "prepare");
    }
    for (int i = 0; i < na; i++) {
        switch (a[i].t) {
        case SRV_ARG_INT:
            sqlite3_bind_int64(q->st, i + 1, a[i].i);
            break;
        case SRV_ARG_DBL:
            sqlite3_bind_double(q->st, i + 1, a[i].d);
            break;
        case SRV_ARG_TEXT:
            sqlite3_bind_text(q->st, i + 1, a[i].s, -1, SQLITE_TRANSIENT);
            break;
        default:
            sqlite3_bind_null(q->st, i + 1);
        }
    }
    q->rc = sqlite3_step(q->st);
    if (q->rc != SQLITE_ROW && q->rc != SQLITE_DONE) {
        enum srv_status st = fail(c, err, "step");
        sqlite3_reset(q->st);
        sqlite3_clear_bindings(q->st);
        return st;
    }
    q->fresh = true;
    *out = q;
    return SRV_OK;
}

static int db_next(struct srv_dbq *q, struct srv_error *err)
{
    if (!q->fresh && q->rc == SQLITE_ROW)
        q->rc = sqlite3_step(q->st);
    q->fresh = false;
    if (q->rc == SQLITE_ROW)
        return 1;
    if (q->rc == SQLITE_DONE)
        return 0;
    fail(q->c, err, "step");
    return -SRV_EDB;
}

static bool db_is_null(struct srv_dbq *q, int col)
{
    return sqlite3_column_type(q->st, col) == SQLITE_NULL;
}

static int64_t db_col_int(struct srv_dbq *q, int col)
{
    return sqlite3_column_int64(q->st, col);
}

static double db_col_dbl(struct srv_dbq *q, int col)
{
    return sqlite3_column_double(q->st, col);
}

static const char *db_col_text(struct srv_dbq *q, int col)
{
    return (const char *)sqlite3_column_text(q->st, col);
}

static int64_t db_changes(struct srv_dbq *q)
{
    return sqlite3_changes(q->c->db);
}

static void db_done(struct srv_dbq *q)
{
    if (!q)
        return;
    sqlite3_reset(q->st);
    sqlite3_clear_bindings(q->st);
}

const struct srv_db_backend srv_db_sqlite = {
    .name = "sqlite",
    .shared = false,
    .pool_size = 1,
    .autocommit_single = false,
    .sql = sql,
    .connect = db_connect,
    .disconnect = db_disconnect,
    .broken = db_broken,
    .migrations_subdir = "",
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
    .wait = NULL,
};
