/* The job store: tokens, volumes, jobs and their progress history, and the
 * nodes that share them.
 *
 * This header is the only thing the API layer and the workers know about
 * persistence.  jobstore.c implements it once, backend-neutral (state
 * machine, fencing, idempotency, paging, tenant scoping, the transaction
 * helper); two backends hold only their SQL and connection handling
 * (contract in jobstore_db.h):
 *   - store_sqlite.c: one SQLite file in the data directory (WAL,
 *     synchronous=FULL so a commit is on disk before the client hears 201,
 *     BEGIN IMMEDIATE for every write); one daemon per data directory.
 *     The default.
 *   - store_pg.c: one PostgreSQL database (libpq) shared by any number of
 *     voxtetd nodes that also share the data directory: claims with
 *     FOR UPDATE SKIP LOCKED, LISTEN/NOTIFY to wake idle workers,
 *     migrations under an advisory lock, a registry of nodes.
 * srv_jobstore_open picks the backend from its target: a postgresql:// or
 * postgres:// URL, else a SQLite file path.
 *
 * Jobs move queued -> running -> succeeded | failed | cancelled, and
 * running -> queued when a lease is reclaimed or a draining worker hands a
 * job back.  A worker owns a job through (id, attempt): claim increments
 * `attempts` and sets a lease; every later write of that worker carries
 * the attempt and matches `WHERE id = ? AND attempt = ? AND state =
 * 'running'`, so a worker whose lease was reclaimed can never overwrite a
 * newer attempt (it gets SRV_ESTALE and stops).
 *
 * Tenants: every client-facing lookup takes the tenant (token id); a row of
 * another tenant is SRV_ENOTFOUND, indistinguishable from a missing one.
 * Worker-side calls are not tenant-scoped.
 *
 * Volumes and jobs carry the client's external_id (unique per tenant and
 * kind) and labels, which the listings filter on; and a retention: a
 * volume's expires_ms, a job's retain_ms after it finished.  The sweep
 * deletes what has passed it and keeps an `expired` row (id, tenant, kind,
 * date) so that the API can tell "deleted by retention" (410) from "never
 * existed" (404); files are removed after the rows, idempotently.
 *
 * Thread safety: one srv_jobstore may be used from any number of threads;
 * calls run on a small pool of connections (SQLite: one, serialised).
 * Times are milliseconds since the epoch.
 */
#ifndef SRV_JOBSTORE_H
#define SRV_JOBSTORE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "error.h"

enum srv_job_state {
    SRV_JOB_QUEUED = 0,
    SRV_JOB_RUNNING,
    SRV_JOB_SUCCEEDED,
    SRV_JOB_FAILED,
    SRV_JOB_CANCELLED,
    SRV_JOB_NSTATES
};

/* "queued", ...; srv_job_state_parse returns -1 for an unknown name. */
const char *srv_job_state_name(enum srv_job_state s);
int srv_job_state_parse(const char *name);
static inline bool srv_job_state_final(enum srv_job_state s)
{
    return s >= SRV_JOB_SUCCEEDED;
}

struct srv_jobstore;

/* True when target names a PostgreSQL database (postgresql:// or
 * postgres://). */
bool srv_jobstore_is_url(const char *target);

/* Opens the store at target (a SQLite file, created if needed, or a
 * PostgreSQL URL) and applies every migration whose NNN exceeds the
 * schema version, in order, each in one transaction that also records it:
 * SQLite migrations_dir/NNN_*.sql with PRAGMA user_version; PostgreSQL
 * migrations_dir/postgresql/NNN_*.sql with a row in voxtet_schema, the
 * whole run under an advisory lock so nodes starting at once apply each
 * file once.  A database newer than the migrations is refused (SRV_EDB). */
enum srv_status srv_jobstore_open(struct srv_jobstore **out, const char *target,
                                  const char *migrations_dir, struct srv_error *err);
void srv_jobstore_close(struct srv_jobstore *s);

/* Schema version after open, and how many migrations this open applied. */
int srv_jobstore_version(struct srv_jobstore *s);
int srv_jobstore_migrations_applied(struct srv_jobstore *s);

/* "sqlite" or "postgresql"; shared: several processes use the store. */
const char *srv_jobstore_backend(const struct srv_jobstore *s);
bool srv_jobstore_shared(const struct srv_jobstore *s);

/* A trivial query: is the database usable? */
enum srv_status srv_jobstore_ping(struct srv_jobstore *s, struct srv_error *err);

/* Waits up to timeout_ms for a job to become claimable anywhere (another
 * node queued or released one): 1 when woken, 0 on timeout, -1 when the
 * backend cannot tell (SQLite: the API wakes its own workers) or the
 * database is unreachable.  One caller at a time is enough (it wakes the
 * local pool); concurrent callers are serialised. */
int srv_jobstore_wait(struct srv_jobstore *s, int timeout_ms);

/* ---- tokens ---- */

/* Stores a token hash under a name; *tenant receives the new tenant id. */
enum srv_status srv_jobstore_token_add(struct srv_jobstore *s, const char *name,
                                       const char *hash_hex, int64_t now_ms,
                                       int64_t *tenant, struct srv_error *err);
/* Tenant of the hash a token was created with, or SRV_ENOTFOUND; ignores
 * revocation and rotation (authentication uses srv_jobstore_token_auth). */
enum srv_status srv_jobstore_token_find(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t *tenant, struct srv_error *err);
/* Number of tokens whose name is `name` (NULL: all). */
enum srv_status srv_jobstore_token_count(struct srv_jobstore *s, const char *name,
                                         int64_t *n, struct srv_error *err);
/* The admin flag of a tenant's token (reads the cluster's state, e.g.
 * GET /v1/nodes); SRV_ENOTFOUND for an unknown tenant. */
enum srv_status srv_jobstore_token_admin(struct srv_jobstore *s, int64_t tenant,
                                         bool *admin, struct srv_error *err);
enum srv_status srv_jobstore_token_set_admin(struct srv_jobstore *s, int64_t tenant,
                                             bool admin, struct srv_error *err);

/* Token lifecycle (migrations/002_tokens.sql).  A token has secrets: the
 * current one and, after a rotation, older ones valid until their grace
 * period ends; a revoked token accepts none. */

/* Tenant of a secret's hash that is valid at now_ms (token not revoked,
 * secret current or within its grace period), or SRV_ENOTFOUND.  Records
 * the use in last_used_ms (written at most once a minute). */
enum srv_status srv_jobstore_token_auth(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t now_ms, int64_t *tenant,
                                        struct srv_error *err);

struct srv_token_rec {
    int64_t id;
    char name[128];
    char fingerprint[9]; /* first 8 hex digits of the current secret's SHA-256 */
    int64_t created_ms, last_used_ms, revoked_ms; /* 0: never */
    int old_secrets;                              /* rotated ones still valid */
};

/* Every token, oldest first, as of now_ms; *out is malloc'ed (free()). */
enum srv_status srv_jobstore_token_list(struct srv_jobstore *s, int64_t now_ms,
                                        struct srv_token_rec **out, size_t *n,
                                        struct srv_error *err);

/* Revokes the live token whose id (decimal) or name is `which`: every one
 * of its secrets is refused from now on.  SRV_ENOTFOUND when none. */
enum srv_status srv_jobstore_token_revoke(struct srv_jobstore *s, const char *which,
                                          int64_t now_ms, int64_t *id,
                                          struct srv_error *err);

/* Gives the live token `name` the new current secret hash_hex; its other
 * secrets stay valid for grace_ms more (0: refused at once).  SRV_ENOTFOUND
 * when no live token has that name. */
enum srv_status srv_jobstore_token_rotate(struct srv_jobstore *s, const char *name,
                                          const char *hash_hex, int64_t now_ms,
                                          int64_t grace_ms, int64_t *id,
                                          struct srv_error *err);

/* ---- scheduling and quotas (migrations/006_scheduling.sql) ----
 *
 * The claim is fair across tokens: of the tokens with queued jobs and
 * fewer running jobs than their max_running, the one with the fewest
 * running jobs per unit of share, ties to the one whose latest job started
 * longest ago (never: first), then the lowest id; inside it, the highest
 * priority, then the oldest job.  max_queued and max_bytes are checked by
 * job creation and volume insertion in their own transaction (the
 * tenant's row locked where the backend needs it: every creation of a
 * token with such a limit is checked against the ones before it).  The
 * running limit is read by the claim statement: exact with SQLite (one
 * writer); on PostgreSQL claimers running at the same instant on other
 * connections read the same count, so a token may briefly exceed it by
 * one less than the number of such claimers.  Stored bytes are the token's volumes
 * plus the outputs of its jobs (recorded when each succeeds). */

/* A limit's value: a count or bytes; 0 unlimited; in a token's own
 * attributes SRV_LIMIT_DEFAULT follows the daemon's default, and in an
 * update SRV_LIMIT_KEEP leaves it as it is. */
#define SRV_LIMIT_DEFAULT (-1)
#define SRV_LIMIT_KEEP (-2)

struct srv_limits {
    int64_t max_running, max_queued, max_bytes;
};

/* A token's scheduling attributes: share (>= 1; SRV_LIMIT_KEEP in an
 * update) and its own limits (SRV_LIMIT_DEFAULT: the daemon's). */
struct srv_token_limits {
    int64_t share;
    struct srv_limits own;
};

/* What a token uses against what it may use (the limits in force, the
 * daemon's defaults applied). */
struct srv_usage {
    struct srv_token_limits attrs; /* as stored */
    struct srv_limits limit;       /* in force; 0 unlimited */
    int64_t running, queued, bytes;
};

/* The daemon-wide defaults of the limits (0 unlimited, the initial
 * value); set once, before the store is shared between threads. */
void srv_jobstore_set_default_limits(struct srv_jobstore *s, const struct srv_limits *l);

/* Sets the live token `which` (decimal id or name) attributes, each field
 * SRV_LIMIT_KEEP to leave it; *out (may be NULL) receives them as stored.
 * SRV_ENOTFOUND when no live token matches, SRV_EINVAL for a value out of
 * range (share < 1, a limit < -1). */
enum srv_status srv_jobstore_token_set_limits(struct srv_jobstore *s, const char *which,
                                              const struct srv_token_limits *set,
                                              struct srv_token_limits *out,
                                              struct srv_error *err);

/* The tenant's attributes, limits in force and usage. */
enum srv_status srv_jobstore_usage(struct srv_jobstore *s, int64_t tenant,
                                   struct srv_usage *out, struct srv_error *err);

/* Records the size of the outputs of (id, attempt) while it runs (before
 * it is finished as succeeded).  Guarded: SRV_ESTALE. */
enum srv_status srv_jobstore_job_output_bytes(struct srv_jobstore *s, const char *id,
                                              int attempt, int64_t bytes,
                                              struct srv_error *err);

/* ---- the caller's own ids and labels ---- */

/* Bounds of what the store keeps (migrations/005_ids_retention.sql); the
 * API validates against them (api/meta.c).  external_id is unique per
 * tenant among its volumes, and among its jobs; labels are a JSON object
 * of strings, kept as compact text ("" in a record: none). */
#define SRV_EXTERNAL_ID_MAX 128
#define SRV_LABELS_MAX 16
#define SRV_LABEL_KEY_MAX 63
#define SRV_LABEL_VALUE_MAX 128 /* bytes of UTF-8 */
/* The stored text of the largest label set, escaped as JSON, with room
 * for the separators a database may print back. */
#define SRV_LABELS_TEXT_MAX                                                              \
    (SRV_LABELS_MAX * (SRV_LABEL_KEY_MAX + 2 * SRV_LABEL_VALUE_MAX + 8) + 8)

/* What a listing keeps (the jobs' or the volumes' own page); NULL or < 0
 * fields do not filter. */
struct srv_list_filter {
    int64_t tenant;
    int state; /* jobs only; < 0: any */
    int limit;
    int64_t before;          /* seq; <= 0: from the newest */
    const char *external_id; /* exact */
    const char *volume_id;   /* jobs only */
    const char *labels;      /* JSON object: rows having every one of its labels */
};

/* ---- volumes ---- */

struct srv_volume_rec {
    char id[37];
    int64_t seq;
    int64_t tenant;
    int dims[3];
    double spacing_mm[3];
    int datatype, nifti_version;
    int64_t bytes;
    char sha256[65];
    bool gz;
    int64_t created_ms;
    char external_id[SRV_EXTERNAL_ID_MAX + 1]; /* "" : none */
    char labels[SRV_LABELS_TEXT_MAX];          /* JSON object text, "": none */
    int64_t expires_ms; /* retention: deleted once unused after this; 0: kept */
};

/* Records a volume; its expires_ms is created_ms plus the store's
 * retention (srv_jobstore_set_retention) unless v sets one.  An
 * external_id another volume of the tenant has: SRV_ECONFLICT.
 * SRV_EQUOTA_BYTES when the tenant's stored bytes and this volume's would
 * exceed its max_bytes. */
enum srv_status srv_jobstore_volume_insert(struct srv_jobstore *s,
                                           const struct srv_volume_rec *v,
                                           struct srv_error *err);
enum srv_status srv_jobstore_volume_get(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_volume_rec *out,
                                        struct srv_error *err);
/* Newest first, at most limit rows with seq < before (before <= 0: from the
 * newest).  *out is malloc'ed (free()), *n its length. */
enum srv_status srv_jobstore_volume_list(struct srv_jobstore *s, int64_t tenant,
                                         int limit, int64_t before,
                                         struct srv_volume_rec **out, size_t *n,
                                         struct srv_error *err);
/* As volume_list, with the filter's external_id and labels. */
enum srv_status srv_jobstore_volume_find(struct srv_jobstore *s,
                                         const struct srv_list_filter *f,
                                         struct srv_volume_rec **out, size_t *n,
                                         struct srv_error *err);
/* Deletes the row; SRV_ECONFLICT while a queued or running job uses it. */
enum srv_status srv_jobstore_volume_delete(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, struct srv_error *err);

/* ---- jobs ---- */

struct srv_job_rec {
    char id[37];
    int64_t seq;
    int64_t tenant;
    char volume_id[37];
    enum srv_job_state state;
    char *params;  /* JSON object text, defaults filled in (owned) */
    char *outputs; /* JSON array text of requested formats (owned) */
    double estimate_bytes;
    int64_t created_ms, started_ms, finished_ms, lease_until_ms; /* 0 = unset */
    int attempts;
    bool cancel_requested;
    char *error; /* failure reason or NULL (owned) */
    double progress;
    int stage, nstages, iteration;
    char phase[16];
    char *stats;        /* latest statistics JSON or NULL (owned) */
    char *external_id;  /* or NULL (owned) */
    char *labels;       /* JSON object text or NULL (owned) */
    int64_t retain_ms;  /* kept this long after finishing; 0: kept */
    int64_t expires_ms; /* finished + retain_ms once finished; else 0 */
    int priority;       /* SRV_PRIORITY_* */
    int64_t output_bytes;
    /* The job's webhook (NULL: none), read with the job by
     * srv_jobstore_job_get and srv_jobstore_job_create; the lists and the
     * worker's claim leave it NULL (srv_jobstore_webhook_target). */
    char *notify_url; /* (owned) */
    int notify_events;
};

/* A job's priority inside its token's queue; 0 is the default. */
#define SRV_PRIORITY_LOW (-1)
#define SRV_PRIORITY_NORMAL 0
#define SRV_PRIORITY_HIGH 1
/* "low", "normal", "high"; srv_priority_parse returns -2 for another name. */
const char *srv_priority_name(int priority);
int srv_priority_parse(const char *name);

/* Frees the owned strings; the struct itself is the caller's. NULL ok. */
void srv_job_rec_cleanup(struct srv_job_rec *j);

struct srv_job_new {
    const char *id; /* fresh UUID */
    int64_t tenant;
    const char *volume_id;
    const char *params;       /* JSON text */
    const char *outputs;      /* JSON text */
    const char *idem_key;     /* Idempotency-Key or NULL */
    const char *request_hash; /* hash of the canonical request (with idem_key) */
    double estimate_bytes;
    int64_t now_ms;
    int priority;            /* SRV_PRIORITY_*; 0: normal */
    const char *notify_url;  /* webhook URL or NULL (migrations/004_webhooks.sql) */
    int notify_events;       /* enum srv_webhook_kind bits */
    const char *external_id; /* or NULL; unique per tenant among its jobs */
    const char *labels;      /* JSON object text or NULL */
    int64_t retain_ms;       /* 0: the store's retention; < 0: kept */
};

/* Creates a queued job in one transaction.  The volume must belong to the
 * tenant (SRV_ENOTFOUND).  With an idempotency key already used by the
 * tenant: same request_hash -> *out is that job and *existed = true; other
 * hash -> SRV_EIDEMPOTENCY.  An external_id another job of the tenant has:
 * SRV_ECONFLICT (srv_jobstore_job_find names that job).  Quotas (a replay
 * is never refused): SRV_EQUOTA_QUEUED when the tenant's queued jobs are at
 * its max_queued, SRV_EQUOTA_BYTES when its stored bytes are at its
 * max_bytes. */
enum srv_status srv_jobstore_job_create(struct srv_jobstore *s,
                                        const struct srv_job_new *n,
                                        struct srv_job_rec *out, bool *existed,
                                        struct srv_error *err);

/* tenant < 0: any tenant (worker side). */
enum srv_status srv_jobstore_job_get(struct srv_jobstore *s, int64_t tenant,
                                     const char *id, struct srv_job_rec *out,
                                     struct srv_error *err);

/* srv_jobstore_token_auth and srv_jobstore_job_get (for the token's
 * tenant) in one statement, for status polls.  *token_ok says whether the
 * token is valid (else SRV_ENOTFOUND, and *tenant and *out are left);
 * then *tenant is its tenant, and SRV_ENOTFOUND means no such job. */
enum srv_status srv_jobstore_job_get_auth(struct srv_jobstore *s, const char *hash_hex,
                                          int64_t now_ms, const char *id, bool *token_ok,
                                          int64_t *tenant, struct srv_job_rec *out,
                                          struct srv_error *err);

/* Newest first; state < 0: any; paging as for volumes.  *out is an array of
 * *n records, freed with srv_job_rec_array_free. */
enum srv_status srv_jobstore_job_list(struct srv_jobstore *s, int64_t tenant, int state,
                                      int limit, int64_t before, struct srv_job_rec **out,
                                      size_t *n, struct srv_error *err);
void srv_job_rec_array_free(struct srv_job_rec *a, size_t n);
/* As job_list, with every filter of f. */
enum srv_status srv_jobstore_job_find(struct srv_jobstore *s,
                                      const struct srv_list_filter *f,
                                      struct srv_job_rec **out, size_t *n,
                                      struct srv_error *err);

/* Cancels: queued -> cancelled at once; running -> cancel_requested (the
 * worker stops and records cancelled); final states unchanged.  *state
 * receives the state after the call. */
enum srv_status srv_jobstore_job_cancel(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, int64_t now_ms,
                                        enum srv_job_state *state, struct srv_error *err);

/* Deletes the job and its progress rows; a worker still running it finds
 * its next guarded write SRV_ESTALE. */
enum srv_status srv_jobstore_job_delete(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_error *err);

/* Statistics rows of the job's current attempt, in order: *rows is a
 * malloc'ed array of *n malloc'ed JSON strings (srv_strings_free). */
enum srv_status srv_jobstore_progress_list(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, char ***rows, size_t *n,
                                           struct srv_error *err);
void srv_strings_free(char **a, size_t n);

/* Jobs per state and the tenant-independent totals for /metrics. */
enum srv_status srv_jobstore_counts(struct srv_jobstore *s,
                                    int64_t counts[SRV_JOB_NSTATES],
                                    struct srv_error *err);

/* ---- worker side ---- */

/* now_ms of srv_jobstore_claim: the clock read inside the claim's
 * transaction (on SQLite once it holds the write lock, so after any finish
 * it sees; on PostgreSQL at its start, before the statement that sees the
 * finishes committed by then). */
#define SRV_NOW_IN_TX INT64_MIN

/* Claims the next queued job in the fair order above (tokens at their
 * running limit passed over) that no concurrent claimer holds, in one
 * statement and one transaction: state running,
 * attempts + 1, lease until now + lease_ms, started set on first claim,
 * progress rows of earlier attempts dropped.  *found = false when the
 * queue is empty (SRV_OK).  A worker passes SRV_NOW_IN_TX: a time read
 * before the call can be older than the finish of a job whose slot the
 * claim takes, when the claim waited for the finishing transaction's
 * lock (a job of a token at one running job then started 1 ms before the
 * one before it finished). */
enum srv_status srv_jobstore_claim(struct srv_jobstore *s, int64_t now_ms,
                                   int64_t lease_ms, struct srv_job_rec *out, bool *found,
                                   struct srv_error *err);

/* Renews the lease of (id, attempt); *cancel receives cancel_requested.
 * SRV_ESTALE when that attempt no longer owns the job. */
enum srv_status srv_jobstore_heartbeat(struct srv_jobstore *s, const char *id,
                                       int attempt, int64_t lease_until_ms, bool *cancel,
                                       struct srv_error *err);

struct srv_progress {
    double progress; /* stored as max(stored, this): never decreases */
    int stage, nstages, iteration;
    const char *phase;
    const char *stats; /* JSON text */
    int64_t now_ms;
};

/* Appends a statistics row and updates the job's latest view (guarded). */
enum srv_status srv_jobstore_progress_add(struct srv_jobstore *s, const char *id,
                                          int attempt, const struct srv_progress *p,
                                          struct srv_error *err);

/* Records a final state (succeeded, failed or cancelled) for (id, attempt),
 * with an error text for failed jobs (NULL otherwise); succeeded sets
 * progress to 1.  Guarded: SRV_ESTALE when the attempt lost the job. */
enum srv_status srv_jobstore_finish(struct srv_jobstore *s, const char *id, int attempt,
                                    enum srv_job_state state, const char *error,
                                    int64_t now_ms, struct srv_error *err);

/* Hands a running job back to the queue (draining worker).  Guarded. */
enum srv_status srv_jobstore_release(struct srv_jobstore *s, const char *id, int attempt,
                                     struct srv_error *err);

/* Running jobs whose lease ended before now_ms (all running jobs when
 * all_running, which is right at start-up of a non-shared store because
 * the data-directory lock proves no other process holds one; never on a
 * shared store) go back to queued, or to failed with
 * a reason once they have used max_attempts attempts.  Counts in *requeued
 * and *failed (either may be NULL). */
enum srv_status srv_jobstore_reclaim(struct srv_jobstore *s, int64_t now_ms,
                                     bool all_running, int max_attempts, int *requeued,
                                     int *failed, struct srv_error *err);

/* ---- webhooks (migrations/004_webhooks.sql) ----
 *
 * A job created with a notify URL (srv_job_new.notify_url) has its events
 * put in an outbox by the store itself, in the transaction that makes
 * them happen: a final state (whatever statement set it) and, with
 * srv_jobstore_webhook_progress_ms set, progress at most once per that
 * interval per job.  Senders (server/webhook.c) claim due events, send
 * them outside any transaction, and record each attempt; the claim leases
 * the event (and on PostgreSQL skips rows other nodes are claiming), and
 * the record is fenced by the attempt number, as for jobs. */

/* Event kinds as bits of srv_job_new.notify_events, and their names
 * ("succeeded", "failed", "cancelled", "progress"). */
enum srv_webhook_kind {
    SRV_WH_SUCCEEDED = 1,
    SRV_WH_FAILED = 2,
    SRV_WH_CANCELLED = 4,
    SRV_WH_PROGRESS = 8,
};
#define SRV_WH_ALL 15

/* States of an event in the outbox. */
#define SRV_WH_PENDING "pending"
#define SRV_WH_DELIVERED "delivered"
#define SRV_WH_GAVE_UP "failed"
#define SRV_WH_SUPERSEDED "superseded"

/* Progress events of a job are entered at most once per interval_ms
 * (0, the default: never).  Set before the workers start. */
void srv_jobstore_webhook_progress_ms(struct srv_jobstore *s, int64_t interval_ms);

/* One event claimed for delivery. */
struct srv_webhook_event {
    int64_t seq;
    char id[64]; /* the webhook-id */
    char job_id[37];
    char type[16];   /* succeeded, failed, cancelled, progress */
    int job_attempt; /* the job's attempt it reports */
    int64_t created_ms;
    int attempt; /* this delivery attempt, 1-based: the fencing token */
    char *body;  /* the payload fixed by an earlier attempt, or NULL (owned) */
};
void srv_webhook_event_cleanup(struct srv_webhook_event *e);

/* Claims the due event (state pending, next attempt <= now_ms, no live
 * lease) that is due first: its attempt count + 1 and a lease until
 * lease_until_ms.  *found false when none is due. */
enum srv_status srv_jobstore_webhook_claim(struct srv_jobstore *s, int64_t now_ms,
                                           int64_t lease_until_ms,
                                           struct srv_webhook_event *out, bool *found,
                                           struct srv_error *err);

/* Where a job's events go: its URL, event bits, and its token's webhook
 * secret (secret[0] == '\0' when the token has none).  SRV_ENOTFOUND when
 * the job has no webhook (or is gone). */
enum srv_status srv_jobstore_webhook_target(struct srv_jobstore *s, const char *job_id,
                                            char *url, size_t url_cap, int *events,
                                            char *secret, size_t secret_cap,
                                            struct srv_error *err);

/* The outcome of one delivery attempt. */
struct srv_webhook_result {
    int64_t at_ms, duration_ms;
    int http_status;   /* 0: no HTTP answer */
    const char *error; /* NULL, or why it failed (no answer, refused address...) */
    int64_t next_ms;   /* the retry's due time; 0: no retry */
    const char *state; /* SRV_WH_DELIVERED, SRV_WH_GAVE_UP or SRV_WH_PENDING */
    const char *body;  /* the payload sent (kept for the later attempts) or NULL */
};

/* Records attempt e->attempt of event e->seq and the event's new state.
 * Fenced: when another sender has claimed the event since (this one's
 * lease ran out), the attempt row is still recorded but the event is left
 * to the newer claim, and the answer is SRV_ESTALE. */
enum srv_status srv_jobstore_webhook_record(struct srv_jobstore *s,
                                            const struct srv_webhook_event *e,
                                            const struct srv_webhook_result *r,
                                            struct srv_error *err);

/* One delivery attempt as listed; and one event with its attempts. */
struct srv_webhook_attempt_rec {
    int n;
    int64_t at_ms, duration_ms;
    int http_status; /* 0: none */
    char error[256]; /* "" when none */
    int64_t next_ms; /* 0: none */
};
struct srv_webhook_event_rec {
    char id[64];
    char type[16];
    char state[16];
    int job_attempt;
    int64_t created_ms, next_ms;
    int attempts_claimed;
    struct srv_webhook_attempt_rec *attempts; /* owned */
    size_t nattempts;
};
void srv_webhook_event_recs_free(struct srv_webhook_event_rec *a, size_t n);

/* A job's events, oldest first, each with its attempts in order; tenant
 * scoped as srv_jobstore_job_get (SRV_ENOTFOUND).  *out is freed with
 * srv_webhook_event_recs_free. */
enum srv_status srv_jobstore_webhook_list(struct srv_jobstore *s, int64_t tenant,
                                          const char *job_id,
                                          struct srv_webhook_event_rec **out, size_t *n,
                                          struct srv_error *err);

/* The webhook secret of a tenant's token into secret (secret[0] == '\0'
 * when none); SRV_ENOTFOUND for an unknown tenant. */
enum srv_status srv_jobstore_token_webhook_secret(struct srv_jobstore *s, int64_t tenant,
                                                  char *secret, size_t cap,
                                                  struct srv_error *err);

/* Gives the live token `name` a new webhook secret; *id receives its id.
 * SRV_ENOTFOUND when no live token has that name. */
enum srv_status srv_jobstore_token_set_webhook_secret(struct srv_jobstore *s,
                                                      const char *name,
                                                      const char *secret, int64_t *id,
                                                      struct srv_error *err);
/* ---- retention ---- */

/* The retention of new volumes and of new jobs that name none (0: kept
 * forever); set once after open, before the store is shared by threads. */
void srv_jobstore_set_retention(struct srv_jobstore *s, int64_t retain_ms);

/* One sweep, in one transaction: up to limit finished jobs whose
 * finished + retain_ms has passed, and up to limit volumes past expires_ms
 * that no queued or running job uses, are deleted and recorded as expired
 * (id, tenant, kind, deletion time) with their files still to remove.  On
 * a shared store concurrent sweepers take disjoint rows (SKIP LOCKED), and
 * a job being created holds its volume's row, so a volume is never swept
 * from under a new job.  Counts in *jobs and *volumes. */
enum srv_status srv_jobstore_sweep(struct srv_jobstore *s, int64_t now_ms, int limit,
                                   int *jobs, int *volumes, struct srv_error *err);

struct srv_expired_rec {
    char id[37];
    bool volume; /* else a job */
    int64_t tenant;
    int64_t deleted_ms;
};

/* Expired rows whose files are still to be removed, oldest first, at most
 * limit; *out malloc'ed (free()).  Removing the files is idempotent, so
 * two nodes may both do it; srv_jobstore_expired_done records it. */
enum srv_status srv_jobstore_expired_pending(struct srv_jobstore *s, int limit,
                                             struct srv_expired_rec **out, size_t *n,
                                             struct srv_error *err);
enum srv_status srv_jobstore_expired_done(struct srv_jobstore *s, const char *id,
                                          int64_t now_ms, struct srv_error *err);

/* When the tenant's job (volume: true, its volume) `id` was deleted by
 * retention: *deleted_ms, or SRV_ENOTFOUND when it never was. */
enum srv_status srv_jobstore_expired_get(struct srv_jobstore *s, int64_t tenant,
                                         const char *id, bool volume, int64_t *deleted_ms,
                                         struct srv_error *err);

/* ---- nodes ---- */

struct srv_node_rec {
    char id[64];    /* unique per process run */
    char host[256]; /* gethostname() */
    int pid;
    char listen[128]; /* HOST:PORT it serves */
    int64_t started_ms, last_seen_ms;
    int running; /* jobs running there at last_seen_ms */
};

/* Registers (or re-registers) a node; a non-shared store keeps just this
 * process's record in memory. */
enum srv_status srv_jobstore_node_register(struct srv_jobstore *s,
                                           const struct srv_node_rec *n,
                                           struct srv_error *err);
/* Renews last_seen_ms and the running count (the worker heartbeat). */
enum srv_status srv_jobstore_node_seen(struct srv_jobstore *s, const char *id,
                                       int64_t now_ms, int running,
                                       struct srv_error *err);
/* Every registered node, oldest first; *out malloc'ed (free()). */
enum srv_status srv_jobstore_node_list(struct srv_jobstore *s, struct srv_node_rec **out,
                                       size_t *n, struct srv_error *err);

/* Milliseconds since the epoch. */
int64_t srv_now_ms(void);

#endif
