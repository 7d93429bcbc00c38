/* The job store's backend contract: what jobstore.c (the backend-neutral
 * logic) needs from a database, and nothing more.  Private to the job store:
 * only jobstore.c and the backends (store_sqlite.c, store_pg.c) include it.
 *
 * A backend is a table of SQL texts, one per statement the store runs
 * (SRV_SQL_LIST below; NULL where the backend has no such statement), and
 * the connection handling to run them: connect, begin/commit/rollback, run
 * a statement with typed arguments and walk its rows, apply migrations.
 * Every decision (which statement, what a row count means, fencing by
 * attempt, idempotency, paging, tenant scoping, retries) is taken in
 * jobstore.c, once for all backends.
 *
 * A connection is used by one thread at a time (jobstore.c's pool hands it
 * out).  Arguments are bound, never formatted into SQL.
 */
#ifndef SRV_JOBSTORE_DB_H
#define SRV_JOBSTORE_DB_H

#include <stdbool.h>
#include <stdint.h>

#include "error.h"

/* Every statement the store runs.  Each row of the result, its columns and
 * the arguments' order are the same in every backend. */
#define SRV_SQL_LIST                                                                     \
    X(PING)               /* -> one row */                                               \
    X(TOKEN_ADD)          /* name, hash, created -> id */                                \
    X(TOKEN_FIND)         /* hash -> id */                                               \
    X(TOKEN_COUNT)        /* name or NULL -> count */                                    \
    X(TOKEN_ADMIN_GET)    /* id -> admin */                                              \
    X(TOKEN_ADMIN_SET)    /* id, admin */                                                \
    X(TOKEN_AUTH)         /* hash, now -> id, last_used (valid secret, live token) */    \
    X(TOKEN_TOUCH)        /* now, id */                                                  \
    X(TOKEN_LIST)         /* now -> id, name, created, last_used, revoked, fp, old */    \
    X(TOKEN_LIVE_ID)      /* id -> id (not revoked) */                                   \
    X(TOKEN_LIVE_NAME)    /* name -> id (not revoked) */                                 \
    X(TOKEN_REVOKE)       /* now, id */                                                  \
    X(TOKEN_EXPIRE)       /* until, id: its secrets valid past until end then */         \
    X(TOKEN_SECRET_ADD)   /* hash, id, now: the new current secret */                    \
    X(VOL_INSERT)         /* id, tenant, nx..dz, datatype, version, bytes, sha, gz, t */ \
    X(VOL_GET)            /* id, tenant -> VOL_COLS */                                   \
    X(VOL_LIST)           /* tenant, before, limit -> VOL_COLS */                        \
    X(VOL_ACTIVE_JOBS)    /* id, tenant -> count */                                      \
    X(VOL_DELETE)         /* id, tenant */                                               \
    X(VOL_OWNED)          /* id, tenant -> 1 (PostgreSQL: holds the row FOR SHARE) */    \
    X(VOL_META)           /* id, external_id, labels, expires */                         \
    X(VOL_BY_EXTERNAL)    /* tenant, external_id -> id */                                \
    X(VOL_FIND)           /* tenant, before, limit, external_id, labels -> VOL_COLS */   \
    X(JOB_GET)            /* id, tenant (< 0: any) -> JOB_COLS */                        \
    X(JOB_GET_AUTH)       /* hash, now, id -> JOB_COLS, webhook, token id, last used */  \
    X(JOB_IDEM)           /* tenant, key -> id, request_hash */                          \
    X(JOB_INSERT)         /* id, tenant, volume, params, outputs, key, hash, est, t */   \
    X(JOB_LIST)           /* tenant, state or NULL, before, limit -> JOB_COLS */         \
    X(JOB_STATE)          /* id, tenant (< 0: any) -> state */                           \
    X(JOB_CANCEL_QUEUED)  /* now, id */                                                  \
    X(JOB_CANCEL_RUNNING) /* id */                                                       \
    X(JOB_DELETE)         /* id, tenant */                                               \
    X(JOB_META)           /* id, external_id, labels, retain_ms */                       \
    X(JOB_BY_EXTERNAL)    /* tenant, external_id -> id */                                \
    X(JOB_FIND)           /* tenant, state, before, limit, ext, vol, labels -> COLS */   \
    X(SWEEP_JOBS)         /* now, limit -> id, tenant (finished, retention passed) */    \
    X(SWEEP_JOB_DELETE)   /* id, now (re-checks) */                                      \
    X(SWEEP_VOLUMES)      /* now, limit -> id, tenant (expired, unused) */               \
    X(SWEEP_VOL_DELETE)   /* id, now (re-checks) */                                      \
    X(EXPIRED_INSERT)     /* id, kind, tenant, now */                                    \
    X(EXPIRED_PENDING)    /* limit -> id, kind, tenant, deleted (files not removed) */   \
    X(EXPIRED_DONE)       /* id, now */                                                  \
    X(EXPIRED_GET)        /* id, tenant, kind -> deleted */                              \
    X(PROGRESS_LIST)      /* id -> stats */                                              \
    X(COUNTS)             /* -> state, count */                                          \
    X(CLAIM) /* lease_until, now, max_running -> JOB_COLS, [limit] (one, fair) */        \
    X(PROGRESS_DROP_OLD) /* id (NULL: CLAIM drops them itself) */                        \
    X(CLAIM_SERIALIZE)   /* tenant: its lock (NULL: serial claims) */                    \
    X(CLAIM_OVER)        /* tenant, seq, limit -> 1 when its others running reach it */  \
    X(HEARTBEAT)         /* lease_until, id, attempt -> cancel_requested */              \
    X(PROGRESS_UPDATE)   /* progress, stage, nstages, iteration, phase, stats, id, a */  \
    X(PROGRESS_INSERT)   /* id, attempt, now, stats */                                   \
    X(FINISH)            /* state, error, now, progress floor, id, attempt */            \
    X(RELEASE)           /* id, attempt */                                               \
    X(RECLAIM_CANCEL)    /* now, all_running */                                          \
    X(RECLAIM_FAIL)      /* now, all_running, max_attempts, reason */                    \
    X(RECLAIM_REQUEUE)   /* now, all_running */                                          \
    X(WH_SET)            /* job, url, events: the job's webhook */                       \
    X(WH_TARGET)         /* job -> url, events, token's webhook secret */                \
    X(WH_PROGRESS_ADD)   /* job, attempt, now, min interval: rate-limited event */       \
    X(WH_SUPERSEDE)      /* job: its pending progress events but the newest */           \
    X(WH_CLAIM)          /* now, lease_until -> WH_COLS (one due event) */               \
    X(WH_RECORD)         /* state, next, body, seq, attempts (guarded) */                \
    X(WH_ATTEMPT_ADD)    /* seq, n, at, duration, status, error, next */                 \
    X(WH_LIST)           /* job -> event, its attempts (LEFT JOIN) in order */           \
    X(WH_SECRET_SET)     /* secret, id: the token's webhook secret */                    \
    X(WH_SECRET_GET)     /* id -> secret */                                              \
    X(NOTIFY)            /* wakes idle workers of every node (NULL: none) */             \
    X(NODE_UPSERT)       /* id, host, pid, listen, started, now, running */              \
    X(NODE_SEEN)         /* id, now, running */                                          \
    X(NODE_LIST)         /* -> id, host, pid, listen, started, last_seen, running */     \
    X(TOKEN_LIMITS_GET)  /* id -> share, max_running, max_queued, max_bytes (NULL) */    \
    X(TOKEN_LIMITS_SET)  /* id, share, max_running, max_queued, max_bytes */             \
    X(TOKEN_LOCK)        /* id -> id; the row locked until the end (quota checks) */     \
    X(USAGE)             /* tenant -> running, queued, bytes (volumes + outputs) */      \
    X(JOB_OUTPUT_BYTES)  /* bytes, id, attempt (guarded) */

enum srv_sql {
#define X(name) SRV_SQL_##name,
    SRV_SQL_LIST
#undef X
        SRV_SQL_N
};

enum srv_arg_type { SRV_ARG_NULL = 0, SRV_ARG_INT, SRV_ARG_DBL, SRV_ARG_TEXT };

struct srv_arg {
    enum srv_arg_type t;
    int64_t i;
    double d;
    const char *s;
};

static inline struct srv_arg srv_arg_int(int64_t v)
{
    return (struct srv_arg){SRV_ARG_INT, v, 0, NULL};
}
static inline struct srv_arg srv_arg_dbl(double v)
{
    return (struct srv_arg){SRV_ARG_DBL, 0, v, NULL};
}
/* NULL text binds SQL NULL. */
static inline struct srv_arg srv_arg_text(const char *v)
{
    return (struct srv_arg){v ? SRV_ARG_TEXT : SRV_ARG_NULL, 0, 0, v};
}

struct srv_db;  /* one connection */
struct srv_dbq; /* one statement being run */

struct srv_db_backend {
    const char *name; /* "sqlite", "postgresql" */
    bool shared;      /* many processes share the store (no data-dir lock) */
    int pool_size;    /* connections worth opening per process */
    /* A single statement is atomic and durable on its own (PostgreSQL
     * autocommit): one-statement writes skip BEGIN/COMMIT, two round trips
     * fewer.  SQLite keeps BEGIN IMMEDIATE for every write. */
    bool autocommit_single;
    const char *const *sql; /* [SRV_SQL_N] */

    enum srv_status (*connect)(struct srv_db **out, const char *target,
                               struct srv_error *err);
    void (*disconnect)(struct srv_db *c);
    /* True when the connection is gone and must be replaced. */
    bool (*broken)(struct srv_db *c);

    /* Migrations: migrations_dir/NNN_*.sql in the backend's subdirectory
     * (subdir, "" for the top level).  lock/unlock bracket the whole run
     * (several processes starting at once apply each file once);
     * version is the applied level; apply runs one file and records its
     * version in one transaction. */
    const char *migrations_subdir;
    enum srv_status (*migrate_lock)(struct srv_db *c, bool lock, struct srv_error *err);
    enum srv_status (*version)(struct srv_db *c, int *v, struct srv_error *err);
    enum srv_status (*apply)(struct srv_db *c, const char *sql, int version,
                             const char *name, struct srv_error *err);

    /* write: take the write lock up front (SQLite BEGIN IMMEDIATE).
     * durable false: the commit may return before it is on disk (PostgreSQL
     * synchronous_commit off; a crash loses at most the last few such
     * commits, never corrupts); for writes whose loss is harmless. */
    enum srv_status (*begin)(struct srv_db *c, bool write, bool durable,
                             struct srv_error *err);
    enum srv_status (*commit)(struct srv_db *c, struct srv_error *err);
    void (*rollback)(struct srv_db *c);
    /* True when the last failure was a conflict with a concurrent
     * transaction (serialization, deadlock, unique key raced): the whole
     * transaction is worth running again. */
    bool (*retryable)(struct srv_db *c);

    /* Runs statement id; rows are then read with next/col_*, and done()
     * frees it on every path. */
    enum srv_status (*query)(struct srv_db *c, enum srv_sql id, const struct srv_arg *a,
                             int na, struct srv_dbq **q, struct srv_error *err);
    /* 1: a row is current; 0: no more rows; SRV_EDB (< 0 as -SRV_EDB). */
    int (*next)(struct srv_dbq *q, struct srv_error *err);
    bool (*is_null)(struct srv_dbq *q, int col);
    int64_t (*col_int)(struct srv_dbq *q, int col);
    double (*col_dbl)(struct srv_dbq *q, int col);
    const char *(*col_text)(struct srv_dbq *q, int col); /* NULL for SQL NULL */
    int64_t (*changes)(struct srv_dbq *q); /* rows changed by a DML statement */
    void (*done)(struct srv_dbq *q);

    /* Waits up to timeout_ms for a NOTIFY on its own listening connection
     * (NULL: the backend has none).  1 notified, 0 timeout, < 0 error. */
    int (*wait)(struct srv_db *c, int timeout_ms);
};

extern const struct srv_db_backend srv_db_sqlite;
extern const struct srv_db_backend srv_db_pg;

#endif
