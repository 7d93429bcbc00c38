/* The job store's backend-neutral logic; see jobstore.h.  The backends
 * (store_sqlite.c, store_pg.c, contract in jobstore_db.h) hold only their
 * SQL texts and connection handling; everything that decides anything is
 * here, once: the state machine, fencing by attempt number, idempotency,
 * paging, tenant scoping, retries.
 *
 * Every call runs through in_tx(): take a connection from the pool, BEGIN
 * (SQLite: BEGIN IMMEDIATE, so a read-then-write transaction never fails
 * half-way on a lock upgrade) for writes, run the body, COMMIT, or ROLLBACK
 * on any failure; a conflict with a concurrent transaction (PostgreSQL
 * serialization failure, deadlock, a unique key raced by another node)
 * runs the whole body again, and so does a connection found dead before
 * anything was sent (the database restarted).  A body writes its results
 * into its own context only; the public function copies them out on
 * success, so a retried or failed body leaks nothing and reports nothing.
 *
 * The pool holds backend->pool_size connections (SQLite: one, serialised,
 * which rules out SQLITE_BUSY between our own threads; PostgreSQL: a few,
 * each used by one thread at a time, reconnected when found broken).
 */
#include "jobstore.h"

#include <dirent.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "jobstore_db.h"

#define POOL_MAX 16
#define TX_TRIES 4
/* Times a claim rolled back at a running limit tries again. */
#define CLAIM_TRIES 3

struct srv_jobstore {
    const struct srv_db_backend *be;
    char *target;
    pthread_mutex_t mu;
    pthread_cond_t freed;
    int nconn;
    struct srv_db *conn[POOL_MAX];
    bool busy[POOL_MAX];
    int version, applied;
    pthread_mutex_t lmu; /* the listening connection */
    struct srv_db *listener;
    /* Where the backend keeps no node table (one process per store): this
     * process's own record, under mu. */
    struct srv_node_rec self;
    bool have_self;
    struct srv_limits def;  /* the daemon's default limits (0: unlimited) */
    int64_t wh_progress_ms; /* webhook progress events: at most one per (0: none) */
    int64_t retain_ms;      /* of new volumes and jobs; 0: kept (set before use) */
};

static const char *const state_names[] = {"queued", "running", "succeeded", "failed",
                                          "cancelled"};

const char *srv_job_state_name(enum srv_job_state s)
{
    return (int)s >= 0 && s < SRV_JOB_NSTATES ? state_names[s] : "unknown";
}

int srv_job_state_parse(const char *name)
{
    for (int i = 0; name && i < SRV_JOB_NSTATES; i++)
        if (strcmp(name, state_names[i]) == 0)
            return i;
    return -1;
}

static const char *const priority_names[] = {"low", "normal", "high"};

const char *srv_priority_name(int priority)
{
    return priority >= SRV_PRIORITY_LOW && priority <= SRV_PRIORITY_HIGH
               ? priority_names[priority - SRV_PRIORITY_LOW]
               : "normal";
}

int srv_priority_parse(const char *name)
{
    for (int i = 0; name && i < 3; i++)
        if (strcmp(name, priority_names[i]) == 0)
            return SRV_PRIORITY_LOW + i;
    return -2;
}

int64_t srv_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* ---- pool and the transaction helper ---- */

static enum srv_status pool_get(struct srv_jobstore *s, int *slot, struct srv_error *err)
{
    pthread_mutex_lock(&s->mu);
    int i;
    for (;;) {
        for (i = 0; i < s->nconn && s->busy[i]; i++)
            ;
        if (i < s->nconn)
            break;
        pthread_cond_wait(&s->freed, &s->mu);
    }
    s->busy[i] = true;
    pthread_mutex_unlock(&s->mu);
    if (!s->conn[i]) {
        enum srv_status rc = s->be->connect(&s->conn[i], s->target, err);
        if (rc != SRV_OK) {
            s->conn[i] = NULL;
            pthread_mutex_lock(&s->mu);
            s->busy[i] = false;
            pthread_cond_signal(&s->freed);
            pthread_mutex_unlock(&s->mu);
            return rc;
        }
    }
    *slot = i;
    return SRV_OK;
}

static void pool_put(struct srv_jobstore *s, int slot)
{
    if (s->conn[slot] && s->be->broken(s->conn[slot])) {
        s->be->disconnect(s->conn[slot]);
        s->conn[slot] = NULL;
    }
    pthread_mutex_lock(&s->mu);
    s->busy[slot] = false;
    pthread_cond_signal(&s->freed);
    pthread_mutex_unlock(&s->mu);
}

struct tx {
    struct srv_jobstore *s;
    struct srv_db *c;
    bool sent; /* a statement reached the database */
};

typedef enum srv_status (*tx_body)(struct tx *t, void *ctx, struct srv_error *err);

/* TX_LAZY: a write whose loss in a database crash is harmless, committed
 * without waiting for the disk (a heartbeat: the lease is then shorter; a
 * progress row: the next one replaces it).  Claims, finishes and every
 * client-visible write are TX_WRITE. */
/* TX_ONE: a durable write of exactly one statement (autocommit where the
 * backend allows it). */
enum tx_mode { TX_READ, TX_WRITE, TX_LAZY, TX_ONE };

static enum srv_status in_tx(struct srv_jobstore *s, enum tx_mode mode, tx_body body,
                             void *ctx, struct srv_error *err)
{
    const struct srv_db_backend *be = s->be;
    for (int attempt = 1;; attempt++) {
        int slot;
        enum srv_status rc = pool_get(s, &slot, err);
        if (rc != SRV_OK)
            return rc;
        struct tx t = {s, s->conn[slot], false};
        bool write = mode != TX_READ && !(mode == TX_ONE && be->autocommit_single);
        if (write && (rc = be->begin(t.c, true, mode != TX_LAZY, err)) == SRV_OK)
            t.sent = true;
        if (!write && mode != TX_READ)
            t.sent = true; /* the statement itself may have reached the database */
        if (rc == SRV_OK)
            rc = body(&t, ctx, err);
        if (rc == SRV_OK && write)
            rc = be->commit(t.c, err);
        if (rc != SRV_OK && write)
            be->rollback(t.c);
        /* A dead connection is safe to retry only if no write can have
         * reached the database: reads always, writes when BEGIN failed. */
        bool lost = rc == SRV_EDB && be->broken(t.c) && !t.sent;
        bool again = attempt < TX_TRIES && rc == SRV_EDB && (lost || be->retryable(t.c));
        pool_put(s, slot);
        if (!again)
            return rc;
    }
}

static enum srv_status q_run(struct tx *t, enum srv_sql id, const struct srv_arg *a,
                             int na, struct srv_dbq **q, struct srv_error *err)
{
    if (!t->s->be->sql[id])
        return srv_error_set(err, SRV_EINVAL, "statement %d not in the %s backend", id,
                             t->s->be->name);
    return t->s->be->query(t->c, id, a, na, q, err);
}

/* Runs a statement to its end; *changes (may be NULL) receives the rows
 * it changed. */
static enum srv_status q_exec(struct tx *t, enum srv_sql id, const struct srv_arg *a,
                              int na, int64_t *changes, struct srv_error *err)
{
    struct srv_dbq *q = NULL;
    enum srv_status rc = q_run(t, id, a, na, &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while ((r = t->s->be->next(q, err)) > 0)
        ;
    if (r < 0)
        rc = SRV_EDB;
    else if (changes)
        *changes = t->s->be->changes(q);
    t->s->be->done(q);
    return rc;
}

/* Runs a statement and reads its first row into *q (left open: the caller
 * reads the columns and calls q_done); *found false when it has none (q is
 * then closed). */
static enum srv_status q_first(struct tx *t, enum srv_sql id, const struct srv_arg *a,
                               int na, struct srv_dbq **q, bool *found,
                               struct srv_error *err)
{
    enum srv_status rc = q_run(t, id, a, na, q, err);
    if (rc != SRV_OK)
        return rc;
    int r = t->s->be->next(*q, err);
    *found = r > 0;
    if (r <= 0) {
        t->s->be->done(*q);
        *q = NULL;
    }
    return r < 0 ? SRV_EDB : SRV_OK;
}

/* Runs a statement that must return a row, left open in *q (the caller
 * reads it and calls done); without one: `missing`, with the message fmt. */
__attribute__((format(printf, 8, 9))) static enum srv_status
q_one(struct tx *t, enum srv_sql id, const struct srv_arg *a, int na, struct srv_dbq **q,
      struct srv_error *err, enum srv_status missing, const char *fmt, ...)
{
    bool found = false;
    enum srv_status rc = q_first(t, id, a, na, q, &found, err);
    if (rc != SRV_OK || found)
        return rc;
    char why[200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(why, sizeof why, fmt, ap);
    va_end(ap);
    return srv_error_set(err, missing, "%s", why);
}

/* q_one for a statement whose answer is its first column (an id, a count,
 * a flag). */
static enum srv_status q_int(struct tx *t, enum srv_sql id, const struct srv_arg *a,
                             int na, int64_t *v, enum srv_status missing, const char *why,
                             struct srv_error *err)
{
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, id, a, na, &q, err, missing, "%s", why);
    if (rc != SRV_OK)
        return rc;
    *v = t->s->be->col_int(q, 0);
    t->s->be->done(q);
    return SRV_OK;
}

#define ARGS(...)                                                                        \
    (const struct srv_arg[]){__VA_ARGS__},                                               \
        (int)(sizeof((const struct srv_arg[]){__VA_ARGS__}) / sizeof(struct srv_arg))
#define I(v) srv_arg_int(v)
#define D(v) srv_arg_dbl(v)
#define T(v) srv_arg_text(v)

static char *col_strdup(const struct tx *t, struct srv_dbq *q, int i)
{
    const char *v = t->s->be->col_text(q, i);
    return v ? strdup(v) : NULL;
}

static void col_copy(const struct tx *t, struct srv_dbq *q, int i, char *dst, size_t cap)
{
    const char *v = t->s->be->col_text(q, i);
    snprintf(dst, cap, "%s", v ? v : "");
}

#define CI(q, i) t->s->be->col_int(q, i)
#define CD(q, i) t->s->be->col_dbl(q, i)

/* Room for one more row of a growing array *a (n used of *cap, elements
 * of `size` bytes). */
static enum srv_status grow(void **a, size_t *cap, size_t n, size_t size,
                            struct srv_error *err)
{
    if (n < *cap)
        return SRV_OK;
    size_t nc = *cap ? 2 * *cap : 16;
    void *na = realloc(*a, nc * size);
    if (!na)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    *a = na;
    *cap = nc;
    return SRV_OK;
}

/* ---- open and migrations ---- */

static int cmp_names(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

static char *read_text(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    char *buf = NULL;
    if (fseek(f, 0, SEEK_END) == 0) {
        long n = ftell(f);
        if (n >= 0 && fseek(f, 0, SEEK_SET) == 0 && (buf = malloc((size_t)n + 1))) {
            if (fread(buf, 1, (size_t)n, f) != (size_t)n) {
                free(buf);
                buf = NULL;
            } else {
                buf[n] = '\0';
            }
        }
    }
    fclose(f);
    return buf;
}

/* Applies dir's NNN_*.sql above the current version, in order, on c, with
 * the backend's migration lock held. */
static enum srv_status migrate_files(struct srv_jobstore *s, struct srv_db *c,
                                     const char *dir, struct srv_error *err)
{
    const struct srv_db_backend *be = s->be;
    DIR *d = opendir(dir);
    if (!d)
        return srv_error_set(err, SRV_EIO, "cannot open migrations directory %s", dir);
    char *names[256];
    size_t n = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL && n < 256) {
        size_t len = strlen(e->d_name);
        if (len > 8 && e->d_name[0] >= '0' && e->d_name[0] <= '9' &&
            strcmp(e->d_name + len - 4, ".sql") == 0)
            names[n++] = strdup(e->d_name);
    }
    closedir(d);
    qsort(names, n, sizeof names[0], cmp_names);
    int have = 0, last = 0;
    enum srv_status st = be->version(c, &have, err);
    for (size_t i = 0; st == SRV_OK && i < n; i++) {
        if (!names[i]) {
            st = srv_error_set(err, SRV_ENOMEM, "out of memory");
            break;
        }
        int v = atoi(names[i]);
        if (v <= last) {
            st = srv_error_set(err, SRV_EDB, "migration %s: duplicate version %d",
                               names[i], v);
            break;
        }
        last = v;
        if (v <= have)
            continue;
        char path[1600];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        char *sql = read_text(path);
        if (!sql) {
            st = srv_error_set(err, SRV_EIO, "cannot read migration %s", path);
            break;
        }
        struct srv_error e2 = {SRV_OK, ""};
        if ((st = be->apply(c, sql, v, names[i], &e2)) != SRV_OK)
            srv_error_set(err, st, "migration %.200s: %.300s", path, e2.msg);
        else
            s->applied++;
        free(sql);
    }
    if (st == SRV_OK && have > last)
        st = srv_error_set(err, SRV_EDB,
                           "database schema version %d is newer than the migrations (%d)",
                           have, last);
    if (st == SRV_OK)
        s->version = have > last ? have : last;
    for (size_t i = 0; i < n; i++)
        free(names[i]);
    return st;
}

static enum srv_status migrate(struct srv_jobstore *s, const char *dir,
                               struct srv_error *err)
{
    char sub[1200];
    snprintf(sub, sizeof sub, "%s%s%s", dir, s->be->migrations_subdir[0] ? "/" : "",
             s->be->migrations_subdir);
    int slot;
    enum srv_status st = pool_get(s, &slot, err);
    if (st != SRV_OK)
        return st;
    struct srv_db *c = s->conn[slot];
    if ((st = s->be->migrate_lock(c, true, err)) == SRV_OK) {
        st = migrate_files(s, c, sub, err);
        enum srv_status su = s->be->migrate_lock(c, false, st == SRV_OK ? err : NULL);
        if (st == SRV_OK)
            st = su;
    }
    pool_put(s, slot);
    return st;
}

bool srv_jobstore_is_url(const char *target)
{
    return strncmp(target, "postgresql://", 13) == 0 ||
           strncmp(target, "postgres://", 11) == 0;
}

enum srv_status srv_jobstore_open(struct srv_jobstore **out, const char *target,
                                  const char *migrations_dir, struct srv_error *err)
{
    struct srv_jobstore *s = calloc(1, sizeof *s);
    if (!s)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    s->be = srv_jobstore_is_url(target) ? &srv_db_pg : &srv_db_sqlite;
    pthread_mutex_init(&s->mu, NULL);
    pthread_mutex_init(&s->lmu, NULL);
    pthread_cond_init(&s->freed, NULL);
    s->nconn = s->be->pool_size < POOL_MAX ? s->be->pool_size : POOL_MAX;
    enum srv_status st;
    if (!(s->target = strdup(target))) {
        st = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    if ((st = migrate(s, migrations_dir, err)) != SRV_OK)
        goto fail;
    *out = s;
    return SRV_OK;
fail:
    srv_jobstore_close(s);
    return st;
}

void srv_jobstore_close(struct srv_jobstore *s)
{
    if (!s)
        return;
    for (int i = 0; i < s->nconn; i++)
        if (s->conn[i])
            s->be->disconnect(s->conn[i]);
    if (s->listener)
        s->be->disconnect(s->listener);
    pthread_cond_destroy(&s->freed);
    pthread_mutex_destroy(&s->lmu);
    pthread_mutex_destroy(&s->mu);
    free(s->target);
    free(s);
}

int srv_jobstore_version(struct srv_jobstore *s)
{
    return s->version;
}

int srv_jobstore_migrations_applied(struct srv_jobstore *s)
{
    return s->applied;
}

const char *srv_jobstore_backend(const struct srv_jobstore *s)
{
    return s->be->name;
}

bool srv_jobstore_shared(const struct srv_jobstore *s)
{
    return s->be->shared;
}

static enum srv_status ping_body(struct tx *t, void *ctx, struct srv_error *err)
{
    (void)ctx;
    int64_t v;
    return q_int(t, SRV_SQL_PING, NULL, 0, &v, SRV_EDB, "ping returned no row", err);
}

enum srv_status srv_jobstore_ping(struct srv_jobstore *s, struct srv_error *err)
{
    return in_tx(s, TX_READ, ping_body, NULL, err);
}

int srv_jobstore_wait(struct srv_jobstore *s, int timeout_ms)
{
    if (!s->be->wait)
        return -1;
    pthread_mutex_lock(&s->lmu);
    int r = -1;
    if (s->listener && s->be->broken(s->listener)) {
        s->be->disconnect(s->listener);
        s->listener = NULL;
    }
    if (s->listener || s->be->connect(&s->listener, s->target, NULL) == SRV_OK)
        r = s->be->wait(s->listener, timeout_ms);
    else
        s->listener = NULL;
    pthread_mutex_unlock(&s->lmu);
    return r;
}

/* ---- tokens ---- */

struct tok_ctx {
    const char *name, *hash; /* name: or the decimal id (revoke) */
    int64_t now, id, n;
    int64_t last_used, until; /* auth; rotate: the old secrets' deadline */
    bool admin;
};

static enum srv_status token_add_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    return q_int(t, SRV_SQL_TOKEN_ADD, ARGS(T(c->name), T(c->hash), I(c->now)), &c->id,
                 SRV_EDB, "token insert returned no id", err);
}

enum srv_status srv_jobstore_token_add(struct srv_jobstore *s, const char *name,
                                       const char *hash_hex, int64_t now_ms,
                                       int64_t *tenant, struct srv_error *err)
{
    struct tok_ctx c = {.name = name, .hash = hash_hex, .now = now_ms};
    enum srv_status rc = in_tx(s, TX_WRITE, token_add_body, &c, err);
    if (rc == SRV_OK)
        *tenant = c.id;
    return rc;
}

static enum srv_status token_find_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    return q_int(t, SRV_SQL_TOKEN_FIND, ARGS(T(c->hash)), &c->id, SRV_ENOTFOUND,
                 "unknown token", err);
}

enum srv_status srv_jobstore_token_find(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t *tenant, struct srv_error *err)
{
    struct tok_ctx c = {.hash = hash_hex};
    enum srv_status rc = in_tx(s, TX_READ, token_find_body, &c, err);
    if (rc == SRV_OK)
        *tenant = c.id;
    return rc;
}

static enum srv_status token_count_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    return q_int(t, SRV_SQL_TOKEN_COUNT, ARGS(T(c->name)), &c->n, SRV_EDB,
                 "token count returned no row", err);
}

enum srv_status srv_jobstore_token_count(struct srv_jobstore *s, const char *name,
                                         int64_t *n, struct srv_error *err)
{
    struct tok_ctx c = {.name = name};
    enum srv_status rc = in_tx(s, TX_READ, token_count_body, &c, err);
    if (rc == SRV_OK)
        *n = c.n;
    return rc;
}

static enum srv_status token_admin_get_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    int64_t v = 0;
    enum srv_status rc = q_int(t, SRV_SQL_TOKEN_ADMIN_GET, ARGS(I(c->id)), &v,
                               SRV_ENOTFOUND, "unknown token", err);
    c->admin = v != 0;
    return rc;
}

enum srv_status srv_jobstore_token_admin(struct srv_jobstore *s, int64_t tenant,
                                         bool *admin, struct srv_error *err)
{
    struct tok_ctx c = {.id = tenant};
    enum srv_status rc = in_tx(s, TX_READ, token_admin_get_body, &c, err);
    if (rc == SRV_OK)
        *admin = c.admin;
    return rc;
}

static enum srv_status token_admin_set_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    int64_t n = 0;
    enum srv_status rc =
        q_exec(t, SRV_SQL_TOKEN_ADMIN_SET, ARGS(I(c->id), I(c->admin)), &n, err);
    if (rc == SRV_OK && n == 0)
        rc = srv_error_set(err, SRV_ENOTFOUND, "unknown token");
    return rc;
}

enum srv_status srv_jobstore_token_set_admin(struct srv_jobstore *s, int64_t tenant,
                                             bool admin, struct srv_error *err)
{
    struct tok_ctx c = {.id = tenant, .admin = admin};
    return in_tx(s, TX_WRITE, token_admin_set_body, &c, err);
}

/* ---- token lifecycle (migrations/002_tokens.sql) ---- */

/* last_used_ms is written at the first use, then at most this often. */
#define TOKEN_TOUCH_MS 60000

static enum srv_status token_auth_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_TOKEN_AUTH, ARGS(T(c->hash), I(c->now)), &q,
                               err, SRV_ENOTFOUND, "unknown token");
    if (rc != SRV_OK)
        return rc;
    c->id = CI(q, 0);
    c->last_used = CI(q, 1);
    t->s->be->done(q);
    return SRV_OK;
}

static enum srv_status token_touch_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    return q_exec(t, SRV_SQL_TOKEN_TOUCH, ARGS(I(c->now), I(c->id)), NULL, err);
}

/* Records the use of token c->id when its last is older than a minute;
 * best effort: a busy database must not refuse the request. */
static void token_touch(struct srv_jobstore *s, struct tok_ctx *c)
{
    if (c->last_used == 0 || c->now - c->last_used >= TOKEN_TOUCH_MS)
        (void)in_tx(s, TX_ONE, token_touch_body, c, NULL);
}

enum srv_status srv_jobstore_token_auth(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t now_ms, int64_t *tenant,
                                        struct srv_error *err)
{
    struct tok_ctx c = {.hash = hash_hex, .now = now_ms};
    enum srv_status rc = in_tx(s, TX_READ, token_auth_body, &c, err);
    if (rc != SRV_OK)
        return rc;
    token_touch(s, &c);
    *tenant = c.id;
    return SRV_OK;
}

struct tok_list_ctx {
    int64_t now;
    struct srv_token_rec *a;
    size_t n, cap;
};

static enum srv_status token_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_list_ctx *c = p;
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc = q_run(t, SRV_SQL_TOKEN_LIST, ARGS(I(c->now)), &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        if ((rc = grow((void **)&c->a, &c->cap, c->n, sizeof *c->a, err)) != SRV_OK)
            break;
        struct srv_token_rec *k = &c->a[c->n++];
        memset(k, 0, sizeof *k);
        k->id = CI(q, 0);
        col_copy(t, q, 1, k->name, sizeof k->name);
        k->created_ms = CI(q, 2);
        k->last_used_ms = CI(q, 3);
        k->revoked_ms = CI(q, 4);
        col_copy(t, q, 5, k->fingerprint, sizeof k->fingerprint);
        k->old_secrets = (int)CI(q, 6);
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_token_list(struct srv_jobstore *s, int64_t now_ms,
                                        struct srv_token_rec **out, size_t *n,
                                        struct srv_error *err)
{
    struct tok_list_ctx c = {.now = now_ms};
    enum srv_status rc = in_tx(s, TX_READ, token_list_body, &c, err);
    if (rc != SRV_OK) {
        free(c.a);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}

static bool all_digits(const char *t)
{
    if (!*t)
        return false;
    for (; *t; t++)
        if (*t < '0' || *t > '9')
            return false;
    return true;
}

/* The live token numbered (by_id) or named c->name, into c->id. */
static enum srv_status live_token(struct tx *t, struct tok_ctx *c, bool by_id,
                                  struct srv_error *err)
{
    enum srv_status rc =
        by_id ? q_int(t, SRV_SQL_TOKEN_LIVE_ID, ARGS(I(strtoll(c->name, NULL, 10))),
                      &c->id, SRV_ENOTFOUND, "", err)
              : q_int(t, SRV_SQL_TOKEN_LIVE_NAME, ARGS(T(c->name)), &c->id, SRV_ENOTFOUND,
                      "", err);
    if (rc == SRV_ENOTFOUND)
        srv_error_set(err, rc, "no live token %s", c->name);
    return rc;
}

static enum srv_status token_revoke_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    /* A name made of digits is looked up as a name when no id matches. */
    enum srv_status rc = SRV_ENOTFOUND;
    if (all_digits(c->name))
        rc = live_token(t, c, true, err);
    if (rc == SRV_ENOTFOUND)
        rc = live_token(t, c, false, err);
    if (rc != SRV_OK)
        return rc;
    return q_exec(t, SRV_SQL_TOKEN_REVOKE, ARGS(I(c->now), I(c->id)), NULL, err);
}

enum srv_status srv_jobstore_token_revoke(struct srv_jobstore *s, const char *which,
                                          int64_t now_ms, int64_t *id,
                                          struct srv_error *err)
{
    struct tok_ctx c = {.name = which, .now = now_ms};
    enum srv_status rc = in_tx(s, TX_WRITE, token_revoke_body, &c, err);
    if (rc == SRV_OK)
        *id = c.id;
    return rc;
}

static enum srv_status token_rotate_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    enum srv_status rc = live_token(t, c, false, err);
    if (rc != SRV_OK)
        return rc;
    /* The current secret and any still in a grace period end at the new
     * deadline at the latest. */
    if ((rc = q_exec(t, SRV_SQL_TOKEN_EXPIRE, ARGS(I(c->until), I(c->id)), NULL, err)) !=
        SRV_OK)
        return rc;
    return q_exec(t, SRV_SQL_TOKEN_SECRET_ADD, ARGS(T(c->hash), I(c->id), I(c->now)),
                  NULL, err);
}

enum srv_status srv_jobstore_token_rotate(struct srv_jobstore *s, const char *name,
                                          const char *hash_hex, int64_t now_ms,
                                          int64_t grace_ms, int64_t *id,
                                          struct srv_error *err)
{
    struct tok_ctx c = {
        .name = name, .hash = hash_hex, .now = now_ms, .until = now_ms + grace_ms};
    enum srv_status rc = in_tx(s, TX_WRITE, token_rotate_body, &c, err);
    if (rc == SRV_OK)
        *id = c.id;
    return rc;
}

/* ---- scheduling and quotas ---- */

void srv_jobstore_set_default_limits(struct srv_jobstore *s, const struct srv_limits *l)
{
    s->def = *l;
}

/* A stored limit column: NULL is SRV_LIMIT_DEFAULT. */
static int64_t col_limit(const struct tx *t, struct srv_dbq *q, int i)
{
    return t->s->be->is_null(q, i) ? SRV_LIMIT_DEFAULT : CI(q, i);
}

static struct srv_arg arg_limit(int64_t v)
{
    return v == SRV_LIMIT_DEFAULT ? srv_arg_text(NULL) : srv_arg_int(v);
}

static int64_t in_force(int64_t own, int64_t def)
{
    return own == SRV_LIMIT_DEFAULT ? def : own;
}

static enum srv_status limits_of(struct tx *t, int64_t tenant, struct srv_token_limits *l,
                                 struct srv_error *err)
{
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_TOKEN_LIMITS_GET, ARGS(I(tenant)), &q, err,
                               SRV_ENOTFOUND, "unknown token %lld", (long long)tenant);
    if (rc != SRV_OK)
        return rc;
    l->share = CI(q, 0);
    l->own.max_running = col_limit(t, q, 1);
    l->own.max_queued = col_limit(t, q, 2);
    l->own.max_bytes = col_limit(t, q, 3);
    t->s->be->done(q);
    return SRV_OK;
}

struct usage_ctx {
    int64_t tenant;
    struct srv_usage u;
};

static enum srv_status usage_body(struct tx *t, void *p, struct srv_error *err)
{
    struct usage_ctx *c = p;
    struct srv_usage *u = &c->u;
    int64_t tenant = c->tenant;
    const struct srv_limits *d = &t->s->def;
    struct srv_dbq *q;
    enum srv_status rc = limits_of(t, tenant, &u->attrs, err);
    if (rc != SRV_OK || (rc = q_one(t, SRV_SQL_USAGE, ARGS(I(tenant)), &q, err, SRV_EDB,
                                    "usage: no row")) != SRV_OK)
        return rc;
    u->running = CI(q, 0);
    u->queued = CI(q, 1);
    u->bytes = CI(q, 2);
    t->s->be->done(q);
    u->limit.max_running = in_force(u->attrs.own.max_running, d->max_running);
    u->limit.max_queued = in_force(u->attrs.own.max_queued, d->max_queued);
    u->limit.max_bytes = in_force(u->attrs.own.max_bytes, d->max_bytes);
    return SRV_OK;
}

enum srv_status srv_jobstore_usage(struct srv_jobstore *s, int64_t tenant,
                                   struct srv_usage *out, struct srv_error *err)
{
    struct usage_ctx c = {.tenant = tenant};
    enum srv_status rc = in_tx(s, TX_READ, usage_body, &c, err);
    if (rc == SRV_OK)
        *out = c.u;
    return rc;
}

/* The tenant's max_queued (when job) and max_bytes checks for one more job
 * or `add` more bytes, inside the creating transaction: with a limit in
 * force the token's row is locked first, so concurrent creations of the
 * token are counted one after the other. */
static enum srv_status quota_check(struct tx *t, int64_t tenant, bool job, int64_t add,
                                   struct srv_error *err)
{
    struct srv_usage u;
    enum srv_status rc = limits_of(t, tenant, &u.attrs, err);
    if (rc != SRV_OK)
        return rc;
    int64_t mq = job ? in_force(u.attrs.own.max_queued, t->s->def.max_queued) : 0;
    int64_t mb = in_force(u.attrs.own.max_bytes, t->s->def.max_bytes);
    if (mq <= 0 && mb <= 0)
        return SRV_OK;
    int64_t id = 0;
    struct srv_dbq *q;
    if ((rc = q_int(t, SRV_SQL_TOKEN_LOCK, ARGS(I(tenant)), &id, SRV_ENOTFOUND,
                    "unknown token", err)) != SRV_OK ||
        (rc = q_one(t, SRV_SQL_USAGE, ARGS(I(tenant)), &q, err, SRV_EDB,
                    "usage: no row")) != SRV_OK)
        return rc;
    int64_t queued = CI(q, 1), bytes = CI(q, 2);
    t->s->be->done(q);
    if (mq > 0 && queued >= mq)
        return srv_error_set(err, SRV_EQUOTA_QUEUED,
                             "token %lld has %lld queued jobs (limit %lld)",
                             (long long)tenant, (long long)queued, (long long)mq);
    /* A volume must fit; a job is refused once the limit is reached (its
     * outputs' size is not known before it runs). */
    if (mb > 0 && (job ? bytes >= mb : bytes + add > mb))
        return srv_error_set(err, SRV_EQUOTA_BYTES,
                             "token %lld stores %lld bytes, %lld more asked (limit %lld)",
                             (long long)tenant, (long long)bytes, (long long)add,
                             (long long)mb);
    return SRV_OK;
}

struct limits_ctx {
    const char *which;
    const struct srv_token_limits *set;
    struct srv_token_limits out;
};

static int64_t keep_or(int64_t set, int64_t have)
{
    return set == SRV_LIMIT_KEEP ? have : set;
}

static enum srv_status token_set_limits_body(struct tx *t, void *p, struct srv_error *err)
{
    struct limits_ctx *c = p;
    struct tok_ctx k = {.name = c->which};
    enum srv_status rc = SRV_ENOTFOUND;
    if (all_digits(c->which))
        rc = live_token(t, &k, true, err);
    if (rc == SRV_ENOTFOUND)
        rc = live_token(t, &k, false, err);
    if (rc != SRV_OK || (rc = limits_of(t, k.id, &c->out, err)) != SRV_OK)
        return rc;
    struct srv_token_limits *o = &c->out;
    o->share = keep_or(c->set->share, o->share);
    o->own.max_running = keep_or(c->set->own.max_running, o->own.max_running);
    o->own.max_queued = keep_or(c->set->own.max_queued, o->own.max_queued);
    o->own.max_bytes = keep_or(c->set->own.max_bytes, o->own.max_bytes);
    return q_exec(t, SRV_SQL_TOKEN_LIMITS_SET,
                  ARGS(I(k.id), I(o->share), arg_limit(o->own.max_running),
                       arg_limit(o->own.max_queued), arg_limit(o->own.max_bytes)),
                  NULL, err);
}

enum srv_status srv_jobstore_token_set_limits(struct srv_jobstore *s, const char *which,
                                              const struct srv_token_limits *set,
                                              struct srv_token_limits *out,
                                              struct srv_error *err)
{
    const int64_t *v[] = {&set->own.max_running, &set->own.max_queued,
                          &set->own.max_bytes};
    if (set->share != SRV_LIMIT_KEEP && (set->share < 1 || set->share > 1000000))
        return srv_error_set(err, SRV_EINVAL, "share: from 1 to 1000000");
    for (int i = 0; i < 3; i++)
        if (*v[i] < SRV_LIMIT_KEEP)
            return srv_error_set(err, SRV_EINVAL, "limit %lld out of range",
                                 (long long)*v[i]);
    struct limits_ctx c = {.which = which, .set = set};
    enum srv_status rc = in_tx(s, TX_WRITE, token_set_limits_body, &c, err);
    if (rc == SRV_OK && out)
        *out = c.out;
    return rc;
}

/* ---- volumes ---- */

static void read_volume(const struct tx *t, struct srv_dbq *q, struct srv_volume_rec *v)
{
    memset(v, 0, sizeof *v);
    col_copy(t, q, 0, v->id, sizeof v->id);
    v->seq = CI(q, 1);
    v->tenant = CI(q, 2);
    for (int d = 0; d < 3; d++) {
        v->dims[d] = (int)CI(q, 3 + d);
        v->spacing_mm[d] = CD(q, 6 + d);
    }
    v->datatype = (int)CI(q, 9);
    v->nifti_version = (int)CI(q, 10);
    v->bytes = CI(q, 11);
    col_copy(t, q, 12, v->sha256, sizeof v->sha256);
    v->gz = CI(q, 13) != 0;
    v->created_ms = CI(q, 14);
    col_copy(t, q, 15, v->external_id, sizeof v->external_id);
    col_copy(t, q, 16, v->labels, sizeof v->labels);
    v->expires_ms = CI(q, 17);
}

/* Binds text that may be empty as SQL NULL, a time that may be 0 too. */
static struct srv_arg text_or_null(const char *v)
{
    return srv_arg_text(v && *v ? v : NULL);
}

static struct srv_arg ms_or_null(int64_t v)
{
    return v > 0 ? srv_arg_int(v) : srv_arg_text(NULL);
}

/* SRV_ECONFLICT when the tenant has a row (statement by) with external_id. */
static enum srv_status external_free(struct tx *t, enum srv_sql by, int64_t tenant,
                                     const char *external_id, const char *what,
                                     struct srv_error *err)
{
    if (!external_id || !*external_id)
        return SRV_OK;
    struct srv_dbq *q;
    bool found = false;
    enum srv_status rc = q_first(t, by, ARGS(I(tenant), T(external_id)), &q, &found, err);
    if (rc != SRV_OK || !found)
        return rc;
    char id[37];
    col_copy(t, q, 0, id, sizeof id);
    t->s->be->done(q);
    return srv_error_set(err, SRV_ECONFLICT, "external_id is taken by %s %s", what, id);
}

static enum srv_status volume_insert_body(struct tx *t, void *p, struct srv_error *err)
{
    const struct srv_volume_rec *v = p;
    int64_t expires = v->expires_ms;
    if (expires <= 0 && t->s->retain_ms > 0)
        expires = v->created_ms + t->s->retain_ms;
    enum srv_status rc = quota_check(t, v->tenant, false, v->bytes, err);
    if (rc == SRV_OK)
        rc = external_free(t, SRV_SQL_VOL_BY_EXTERNAL, v->tenant, v->external_id,
                           "volume", err);
    if (rc == SRV_OK)
        rc = q_exec(t, SRV_SQL_VOL_INSERT,
                    ARGS(T(v->id), I(v->tenant), I(v->dims[0]), I(v->dims[1]),
                         I(v->dims[2]), D(v->spacing_mm[0]), D(v->spacing_mm[1]),
                         D(v->spacing_mm[2]), I(v->datatype), I(v->nifti_version),
                         I(v->bytes), T(v->sha256), I(v->gz), I(v->created_ms)),
                    NULL, err);
    if (rc == SRV_OK && (v->external_id[0] || v->labels[0] || expires > 0))
        rc = q_exec(t, SRV_SQL_VOL_META,
                    ARGS(T(v->id), text_or_null(v->external_id), text_or_null(v->labels),
                         ms_or_null(expires)),
                    NULL, err);
    return rc;
}

enum srv_status srv_jobstore_volume_insert(struct srv_jobstore *s,
                                           const struct srv_volume_rec *v,
                                           struct srv_error *err)
{
    return in_tx(s, TX_WRITE, volume_insert_body, (void *)v, err);
}

struct vol_ctx {
    int64_t tenant, before;
    const char *id;
    int limit;
    struct srv_volume_rec one, *a;
    size_t n;
};

static enum srv_status volume_get_body(struct tx *t, void *p, struct srv_error *err)
{
    struct vol_ctx *c = p;
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_VOL_GET, ARGS(T(c->id), I(c->tenant)), &q, err,
                               SRV_ENOTFOUND, "no volume %s", c->id);
    if (rc != SRV_OK)
        return rc;
    read_volume(t, q, &c->one);
    t->s->be->done(q);
    return SRV_OK;
}

enum srv_status srv_jobstore_volume_get(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_volume_rec *out,
                                        struct srv_error *err)
{
    struct vol_ctx c = {.tenant = tenant, .id = id};
    enum srv_status rc = in_tx(s, TX_READ, volume_get_body, &c, err);
    if (rc == SRV_OK)
        *out = c.one;
    return rc;
}

static enum srv_status volume_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct vol_ctx *c = p;
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc = q_run(t, SRV_SQL_VOL_LIST,
                               ARGS(I(c->tenant), I(c->before), I(c->limit)), &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while ((r = t->s->be->next(q, err)) > 0 && c->n < (size_t)c->limit)
        read_volume(t, q, &c->a[c->n++]);
    t->s->be->done(q);
    return r < 0 ? SRV_EDB : SRV_OK;
}

enum srv_status srv_jobstore_volume_list(struct srv_jobstore *s, int64_t tenant,
                                         int limit, int64_t before,
                                         struct srv_volume_rec **out, size_t *n,
                                         struct srv_error *err)
{
    struct vol_ctx c = {
        .tenant = tenant, .before = before, .limit = limit < 1 ? 1 : limit};
    if (!(c.a = calloc((size_t)c.limit, sizeof *c.a)))
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    enum srv_status rc = in_tx(s, TX_READ, volume_list_body, &c, err);
    if (rc != SRV_OK) {
        free(c.a);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}

struct vol_find_ctx {
    const struct srv_list_filter *f;
    struct srv_volume_rec *a;
    size_t n;
};

static enum srv_status volume_find_body(struct tx *t, void *p, struct srv_error *err)
{
    struct vol_find_ctx *c = p;
    const struct srv_list_filter *f = c->f;
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc =
        q_run(t, SRV_SQL_VOL_FIND,
              ARGS(I(f->tenant), I(f->before), I(f->limit), text_or_null(f->external_id),
                   text_or_null(f->labels)),
              &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while ((r = t->s->be->next(q, err)) > 0 && c->n < (size_t)f->limit)
        read_volume(t, q, &c->a[c->n++]);
    t->s->be->done(q);
    return r < 0 ? SRV_EDB : SRV_OK;
}

enum srv_status srv_jobstore_volume_find(struct srv_jobstore *s,
                                         const struct srv_list_filter *f,
                                         struct srv_volume_rec **out, size_t *n,
                                         struct srv_error *err)
{
    struct srv_list_filter g = *f;
    g.limit = f->limit < 1 ? 1 : f->limit;
    struct vol_find_ctx c = {.f = &g};
    if (!(c.a = calloc((size_t)g.limit, sizeof *c.a)))
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    enum srv_status rc = in_tx(s, TX_READ, volume_find_body, &c, err);
    if (rc != SRV_OK) {
        free(c.a);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}

static enum srv_status volume_delete_body(struct tx *t, void *p, struct srv_error *err)
{
    struct vol_ctx *c = p;
    int64_t active = 0, n = 0;
    enum srv_status rc = q_int(t, SRV_SQL_VOL_ACTIVE_JOBS, ARGS(T(c->id), I(c->tenant)),
                               &active, SRV_EDB, "volume use: no row", err);
    if (rc != SRV_OK)
        return rc;
    if ((rc = q_exec(t, SRV_SQL_VOL_DELETE, ARGS(T(c->id), I(c->tenant)), &n, err)) !=
        SRV_OK)
        return rc;
    if (n == 0)
        return srv_error_set(err, SRV_ENOTFOUND, "no volume %s", c->id);
    if (active > 0)
        return srv_error_set(err, SRV_ECONFLICT,
                             "volume is used by %lld queued or running job(s)",
                             (long long)active);
    return SRV_OK;
}

enum srv_status srv_jobstore_volume_delete(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, struct srv_error *err)
{
    struct vol_ctx c = {.tenant = tenant, .id = id};
    return in_tx(s, TX_WRITE, volume_delete_body, &c, err);
}

/* ---- jobs ---- */

void srv_job_rec_cleanup(struct srv_job_rec *j)
{
    if (!j)
        return;
    free(j->params);
    free(j->outputs);
    free(j->error);
    free(j->stats);
    free(j->external_id);
    free(j->labels);
    free(j->notify_url);
    j->params = j->outputs = j->error = j->stats = NULL;
    j->external_id = j->labels = j->notify_url = NULL;
}

void srv_job_rec_array_free(struct srv_job_rec *a, size_t n)
{
    if (!a)
        return;
    for (size_t i = 0; i < n; i++)
        srv_job_rec_cleanup(&a[i]);
    free(a);
}

/* The columns of JOB_COLS (store_*.c) that read_job reads. */
#define JOB_NCOLS 26

static enum srv_status read_job(const struct tx *t, struct srv_dbq *q,
                                struct srv_job_rec *j)
{
    memset(j, 0, sizeof *j);
    col_copy(t, q, 0, j->id, sizeof j->id);
    j->seq = CI(q, 1);
    j->tenant = CI(q, 2);
    col_copy(t, q, 3, j->volume_id, sizeof j->volume_id);
    int sv = srv_job_state_parse(t->s->be->col_text(q, 4));
    j->state = sv < 0 ? SRV_JOB_FAILED : (enum srv_job_state)sv;
    j->params = col_strdup(t, q, 5);
    j->outputs = col_strdup(t, q, 6);
    j->estimate_bytes = CD(q, 7);
    j->created_ms = CI(q, 8);
    j->started_ms = CI(q, 9);
    j->finished_ms = CI(q, 10);
    j->lease_until_ms = CI(q, 11);
    j->attempts = (int)CI(q, 12);
    j->cancel_requested = CI(q, 13) != 0;
    j->error = col_strdup(t, q, 14);
    j->progress = CD(q, 15);
    j->stage = (int)CI(q, 16);
    j->nstages = (int)CI(q, 17);
    j->iteration = (int)CI(q, 18);
    col_copy(t, q, 19, j->phase, sizeof j->phase);
    j->stats = col_strdup(t, q, 20);
    j->external_id = col_strdup(t, q, 21);
    j->labels = col_strdup(t, q, 22);
    j->retain_ms = CI(q, 23);
    if (j->retain_ms > 0 && j->finished_ms > 0 && srv_job_state_final(j->state))
        j->expires_ms = j->finished_ms + j->retain_ms;
    j->priority = (int)CI(q, 24);
    j->output_bytes = CI(q, 25);
    if (!j->params || !j->outputs) {
        srv_job_rec_cleanup(j);
        return SRV_ENOMEM;
    }
    return SRV_OK;
}

/* A job and its webhook (JOB_GET's columns, store_*.c: the webhook's
 * follow JOB_COLS). */
static enum srv_status read_job_webhook(const struct tx *t, struct srv_dbq *q,
                                        struct srv_job_rec *out, struct srv_error *err)
{
    if (read_job(t, q, out) != SRV_OK)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    const char *url = t->s->be->col_text(q, JOB_NCOLS);
    out->notify_events = (int)CI(q, JOB_NCOLS + 1);
    if (url && !(out->notify_url = strdup(url))) {
        srv_job_rec_cleanup(out);
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    }
    return SRV_OK;
}

/* Loads one job by id (and tenant when >= 0) into *out. */
static enum srv_status load_job(struct tx *t, int64_t tenant, const char *id,
                                struct srv_job_rec *out, struct srv_error *err)
{
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_JOB_GET, ARGS(T(id), I(tenant)), &q, err,
                               SRV_ENOTFOUND, "no job %s", id);
    if (rc != SRV_OK)
        return rc;
    rc = read_job_webhook(t, q, out, err);
    t->s->be->done(q);
    return rc;
}

static enum srv_status job_state_of(struct tx *t, int64_t tenant, const char *id,
                                    enum srv_job_state *state, struct srv_error *err)
{
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_JOB_STATE, ARGS(T(id), I(tenant)), &q, err,
                               SRV_ENOTFOUND, "no job %s", id);
    if (rc != SRV_OK)
        return rc;
    int v = srv_job_state_parse(t->s->be->col_text(q, 0));
    *state = v < 0 ? SRV_JOB_FAILED : (enum srv_job_state)v;
    t->s->be->done(q);
    return SRV_OK;
}

/* Wakes the idle workers of every node sharing the store (a no-op where
 * the backend has no notification). */
static enum srv_status notify(struct tx *t, struct srv_error *err)
{
    return t->s->be->sql[SRV_SQL_NOTIFY] ? q_exec(t, SRV_SQL_NOTIFY, NULL, 0, NULL, err)
                                         : SRV_OK;
}

struct job_ctx {
    const struct srv_job_new *n;
    int64_t tenant, now, lease, before, lease_until;
    const char *id;
    int attempt, state, limit;
    struct srv_job_rec one, *a;
    size_t k;
    bool existed, found, cancel, over;
    bool clock; /* a claim: now read inside the transaction (SRV_NOW_IN_TX) */
    enum srv_job_state st;
    char **rows;
    size_t cap;
};

static enum srv_status job_create_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    const struct srv_job_new *n = c->n;
    struct srv_dbq *q;
    bool found = false;
    enum srv_status rc;
    srv_job_rec_cleanup(&c->one);
    c->existed = false;
    if (n->idem_key) {
        if ((rc = q_first(t, SRV_SQL_JOB_IDEM, ARGS(I(n->tenant), T(n->idem_key)), &q,
                          &found, err)) != SRV_OK)
            return rc;
        if (found) {
            char id[37], hash[65];
            col_copy(t, q, 0, id, sizeof id);
            col_copy(t, q, 1, hash, sizeof hash);
            t->s->be->done(q);
            if (!n->request_hash || strcmp(hash, n->request_hash) != 0)
                return srv_error_set(err, SRV_EIDEMPOTENCY,
                                     "Idempotency-Key was used for a different request");
            c->existed = true;
            return load_job(t, n->tenant, id, &c->one, err);
        }
    }
    if ((rc = q_first(t, SRV_SQL_VOL_OWNED, ARGS(T(n->volume_id), I(n->tenant)), &q,
                      &found, err)) != SRV_OK)
        return rc;
    if (!found)
        return srv_error_set(err, SRV_ENOTFOUND, "no volume %s", n->volume_id);
    t->s->be->done(q);
    if ((rc = quota_check(t, n->tenant, true, 0, err)) != SRV_OK)
        return rc;
    if ((rc = external_free(t, SRV_SQL_JOB_BY_EXTERNAL, n->tenant, n->external_id, "job",
                            err)) != SRV_OK)
        return rc;
    int64_t retain = n->retain_ms == 0 ? t->s->retain_ms : n->retain_ms;
    rc = q_exec(t, SRV_SQL_JOB_INSERT,
                ARGS(T(n->id), I(n->tenant), T(n->volume_id), T(n->params), T(n->outputs),
                     T(n->idem_key), T(n->request_hash), D(n->estimate_bytes),
                     I(n->now_ms), I(n->priority)),
                NULL, err);
    if (rc == SRV_OK && n->notify_url)
        rc = q_exec(t, SRV_SQL_WH_SET,
                    ARGS(T(n->id), T(n->notify_url), I(n->notify_events)), NULL, err);
    if (rc == SRV_OK &&
        ((n->external_id && *n->external_id) || (n->labels && *n->labels) || retain > 0))
        rc = q_exec(t, SRV_SQL_JOB_META,
                    ARGS(T(n->id), text_or_null(n->external_id), text_or_null(n->labels),
                         ms_or_null(retain)),
                    NULL, err);
    if (rc == SRV_OK && (rc = notify(t, err)) == SRV_OK)
        rc = load_job(t, n->tenant, n->id, &c->one, err);
    return rc;
}

enum srv_status srv_jobstore_job_create(struct srv_jobstore *s,
                                        const struct srv_job_new *n,
                                        struct srv_job_rec *out, bool *existed,
                                        struct srv_error *err)
{
    struct job_ctx c = {.n = n};
    *existed = false;
    enum srv_status rc = in_tx(s, TX_WRITE, job_create_body, &c, err);
    if (rc != SRV_OK) {
        srv_job_rec_cleanup(&c.one);
        return rc;
    }
    *out = c.one;
    *existed = c.existed;
    return SRV_OK;
}

static enum srv_status job_get_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    return load_job(t, c->tenant, c->id, &c->one, err);
}

enum srv_status srv_jobstore_job_get(struct srv_jobstore *s, int64_t tenant,
                                     const char *id, struct srv_job_rec *out,
                                     struct srv_error *err)
{
    struct job_ctx c = {.tenant = tenant, .id = id};
    enum srv_status rc = in_tx(s, TX_READ, job_get_body, &c, err);
    if (rc == SRV_OK)
        *out = c.one;
    return rc;
}

struct job_auth_ctx {
    struct tok_ctx tok;
    const char *id;
    bool token_ok;
    struct srv_job_rec one;
};

static enum srv_status job_get_auth_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_auth_ctx *c = p;
    struct srv_dbq *q;
    c->token_ok = false;
    enum srv_status rc =
        q_one(t, SRV_SQL_JOB_GET_AUTH, ARGS(T(c->tok.hash), I(c->tok.now), T(c->id)), &q,
              err, SRV_ENOTFOUND, "unknown token");
    if (rc != SRV_OK)
        return rc;
    c->token_ok = true;
    c->tok.id = CI(q, JOB_NCOLS + 2);
    c->tok.last_used = CI(q, JOB_NCOLS + 3);
    rc = t->s->be->is_null(q, 0) ? srv_error_set(err, SRV_ENOTFOUND, "no job %s", c->id)
                                 : read_job_webhook(t, q, &c->one, err);
    t->s->be->done(q);
    return rc;
}

enum srv_status srv_jobstore_job_get_auth(struct srv_jobstore *s, const char *hash_hex,
                                          int64_t now_ms, const char *id, bool *token_ok,
                                          int64_t *tenant, struct srv_job_rec *out,
                                          struct srv_error *err)
{
    struct job_auth_ctx c = {.tok = {.hash = hash_hex, .now = now_ms}, .id = id};
    enum srv_status rc = in_tx(s, TX_READ, job_get_auth_body, &c, err);
    *token_ok = c.token_ok;
    if (!c.token_ok)
        return rc;
    token_touch(s, &c.tok);
    *tenant = c.tok.id;
    if (rc == SRV_OK)
        *out = c.one;
    return rc;
}

static enum srv_status job_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    struct srv_dbq *q = NULL;
    const char *state =
        c->state >= 0 ? srv_job_state_name((enum srv_job_state)c->state) : NULL;
    for (size_t i = 0; i < c->k; i++)
        srv_job_rec_cleanup(&c->a[i]);
    c->k = 0;
    enum srv_status rc =
        q_run(t, SRV_SQL_JOB_LIST,
              ARGS(I(c->tenant), T(state), I(c->before), I(c->limit)), &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0 && c->k < (size_t)c->limit) {
        if (read_job(t, q, &c->a[c->k]) != SRV_OK)
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        else
            c->k++;
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_job_list(struct srv_jobstore *s, int64_t tenant, int state,
                                      int limit, int64_t before, struct srv_job_rec **out,
                                      size_t *n, struct srv_error *err)
{
    struct job_ctx c = {.tenant = tenant,
                        .state = state,
                        .before = before,
                        .limit = limit < 1 ? 1 : limit};
    if (!(c.a = calloc((size_t)c.limit, sizeof *c.a)))
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    enum srv_status rc = in_tx(s, TX_READ, job_list_body, &c, err);
    if (rc != SRV_OK) {
        srv_job_rec_array_free(c.a, c.k);
        return rc;
    }
    *out = c.a;
    *n = c.k;
    return SRV_OK;
}

struct job_find_ctx {
    const struct srv_list_filter *f;
    struct srv_job_rec *a;
    size_t k;
};

static enum srv_status job_find_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_find_ctx *c = p;
    const struct srv_list_filter *f = c->f;
    struct srv_dbq *q = NULL;
    const char *state =
        f->state >= 0 ? srv_job_state_name((enum srv_job_state)f->state) : NULL;
    for (size_t i = 0; i < c->k; i++)
        srv_job_rec_cleanup(&c->a[i]);
    c->k = 0;
    enum srv_status rc = q_run(t, SRV_SQL_JOB_FIND,
                               ARGS(I(f->tenant), T(state), I(f->before), I(f->limit),
                                    text_or_null(f->external_id),
                                    text_or_null(f->volume_id), text_or_null(f->labels)),
                               &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0 && c->k < (size_t)f->limit) {
        if (read_job(t, q, &c->a[c->k]) != SRV_OK)
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        else
            c->k++;
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_job_find(struct srv_jobstore *s,
                                      const struct srv_list_filter *f,
                                      struct srv_job_rec **out, size_t *n,
                                      struct srv_error *err)
{
    struct srv_list_filter g = *f;
    g.limit = f->limit < 1 ? 1 : f->limit;
    struct job_find_ctx c = {.f = &g};
    if (!(c.a = calloc((size_t)g.limit, sizeof *c.a)))
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    enum srv_status rc = in_tx(s, TX_READ, job_find_body, &c, err);
    if (rc != SRV_OK) {
        srv_job_rec_array_free(c.a, c.k);
        return rc;
    }
    *out = c.a;
    *n = c.k;
    return SRV_OK;
}

static enum srv_status job_cancel_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    enum srv_status rc = job_state_of(t, c->tenant, c->id, &c->st, err);
    if (rc != SRV_OK)
        return rc;
    if (c->st == SRV_JOB_QUEUED) {
        rc = q_exec(t, SRV_SQL_JOB_CANCEL_QUEUED, ARGS(I(c->now), T(c->id)), NULL, err);
        c->st = SRV_JOB_CANCELLED;
    } else if (c->st == SRV_JOB_RUNNING) {
        rc = q_exec(t, SRV_SQL_JOB_CANCEL_RUNNING, ARGS(T(c->id)), NULL, err);
    }
    return rc;
}

enum srv_status srv_jobstore_job_cancel(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, int64_t now_ms,
                                        enum srv_job_state *state, struct srv_error *err)
{
    struct job_ctx c = {.tenant = tenant, .id = id, .now = now_ms};
    enum srv_status rc = in_tx(s, TX_WRITE, job_cancel_body, &c, err);
    if (rc == SRV_OK)
        *state = c.st;
    return rc;
}

static enum srv_status job_delete_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    int64_t n = 0;
    enum srv_status rc =
        q_exec(t, SRV_SQL_JOB_DELETE, ARGS(T(c->id), I(c->tenant)), &n, err);
    if (rc == SRV_OK && n == 0)
        rc = srv_error_set(err, SRV_ENOTFOUND, "no job %s", c->id);
    return rc;
}

enum srv_status srv_jobstore_job_delete(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_error *err)
{
    struct job_ctx c = {.tenant = tenant, .id = id};
    return in_tx(s, TX_WRITE, job_delete_body, &c, err);
}

void srv_strings_free(char **a, size_t n)
{
    if (!a)
        return;
    for (size_t i = 0; i < n; i++)
        free(a[i]);
    free(a);
}

/* Runs statement `id` on a job's rows (its only argument the job id),
 * after the job's state lookup has scoped it to the tenant. */
static enum srv_status job_rows(struct tx *t, int64_t tenant, const char *job_id,
                                enum srv_sql id, struct srv_dbq **q,
                                struct srv_error *err)
{
    enum srv_job_state state;
    enum srv_status rc = job_state_of(t, tenant, job_id, &state, err);
    return rc != SRV_OK ? rc : q_run(t, id, ARGS(T(job_id)), q, err);
}

static enum srv_status progress_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    srv_strings_free(c->rows, c->k);
    c->rows = NULL;
    c->k = c->cap = 0;
    struct srv_dbq *q = NULL;
    enum srv_status rc = job_rows(t, c->tenant, c->id, SRV_SQL_PROGRESS_LIST, &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        if ((rc = grow((void **)&c->rows, &c->cap, c->k, sizeof *c->rows, err)) != SRV_OK)
            break;
        if (!(c->rows[c->k] = col_strdup(t, q, 0)))
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        else
            c->k++;
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_progress_list(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, char ***rows, size_t *n,
                                           struct srv_error *err)
{
    struct job_ctx c = {.tenant = tenant, .id = id};
    /* The state check only scopes the tenant; the rows come from one
     * statement, so a claim between the two shows the new attempt's rows. */
    enum srv_status rc = in_tx(s, TX_READ, progress_list_body, &c, err);
    if (rc != SRV_OK) {
        srv_strings_free(c.rows, c.k);
        return rc;
    }
    *rows = c.rows;
    *n = c.k;
    return SRV_OK;
}

struct counts_ctx {
    int64_t c[SRV_JOB_NSTATES];
};

static enum srv_status counts_body(struct tx *t, void *p, struct srv_error *err)
{
    struct counts_ctx *c = p;
    struct srv_dbq *q = NULL;
    memset(c->c, 0, sizeof c->c);
    enum srv_status rc = q_run(t, SRV_SQL_COUNTS, NULL, 0, &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while ((r = t->s->be->next(q, err)) > 0) {
        int v = srv_job_state_parse(t->s->be->col_text(q, 0));
        if (v >= 0)
            c->c[v] = CI(q, 1);
    }
    t->s->be->done(q);
    return r < 0 ? SRV_EDB : SRV_OK;
}

enum srv_status srv_jobstore_counts(struct srv_jobstore *s,
                                    int64_t counts[SRV_JOB_NSTATES],
                                    struct srv_error *err)
{
    struct counts_ctx c;
    enum srv_status rc = in_tx(s, TX_READ, counts_body, &c, err);
    for (int i = 0; i < SRV_JOB_NSTATES; i++)
        counts[i] = rc == SRV_OK ? c.c[i] : 0;
    return rc;
}

/* ---- worker side ---- */

static enum srv_status claim_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    struct srv_dbq *q;
    srv_job_rec_cleanup(&c->one);
    c->found = false;
    if (c->clock)
        c->now = srv_now_ms();
    /* One statement picks the next job in the fair order that no other
     * transaction holds and makes it ours: no two nodes ever claim the
     * same row. */
    enum srv_status rc = q_first(
        t, SRV_SQL_CLAIM, ARGS(I(c->now + c->lease), I(c->now), I(t->s->def.max_running)),
        &q, &c->found, err);
    if (rc != SRV_OK || !c->found)
        return rc;
    rc = read_job(t, q, &c->one) == SRV_OK
             ? SRV_OK
             : srv_error_set(err, SRV_ENOMEM, "out of memory");
    bool serial = !t->s->be->sql[SRV_SQL_CLAIM_SERIALIZE];
    int64_t token_limit = serial ? 0 : CI(q, JOB_NCOLS);
    t->s->be->done(q);
    if (rc == SRV_OK && t->s->be->sql[SRV_SQL_PROGRESS_DROP_OLD])
        rc = q_exec(t, SRV_SQL_PROGRESS_DROP_OLD, ARGS(T(c->one.id)), NULL, err);
    if (rc != SRV_OK || serial || token_limit <= 0)
        return rc;
    /* Where claims run side by side, a limited token's running jobs are
     * counted again under its lock (store_pg.c); over the limit, the claim
     * rolls back. */
    int64_t over = 0;
    rc = q_exec(t, SRV_SQL_CLAIM_SERIALIZE, ARGS(I(c->one.tenant)), NULL, err);
    if (rc == SRV_OK)
        rc = q_int(t, SRV_SQL_CLAIM_OVER,
                   ARGS(I(c->one.tenant), I(c->one.seq), I(token_limit)), &over, SRV_EDB,
                   "no running count", err);
    if (rc == SRV_OK && over) {
        c->over = true;
        rc = srv_error_set(err, SRV_ECONFLICT, "the token is at its running limit");
    }
    return rc;
}

enum srv_status srv_jobstore_claim(struct srv_jobstore *s, int64_t now_ms,
                                   int64_t lease_ms, struct srv_job_rec *out, bool *found,
                                   struct srv_error *err)
{
    struct job_ctx c = {
        .now = now_ms, .lease = lease_ms, .clock = now_ms == SRV_NOW_IN_TX};
    *found = false;
    enum tx_mode mode =
        s->be->sql[SRV_SQL_PROGRESS_DROP_OLD] || s->be->sql[SRV_SQL_CLAIM_SERIALIZE]
            ? TX_WRITE
            : TX_ONE;
    enum srv_status rc;
    /* A claim rolled back at a running limit tries again: the claim that
     * beat it has committed, so the fair order passes that tenant by now. */
    for (int tries = 0;; tries++) {
        c.over = false;
        rc = in_tx(s, mode, claim_body, &c, err);
        if (!c.over || tries == CLAIM_TRIES)
            break;
        srv_error_clear(err);
    }
    if (c.over) {
        srv_job_rec_cleanup(&c.one);
        srv_error_clear(err);
        return SRV_OK;
    }
    if (rc != SRV_OK) {
        srv_job_rec_cleanup(&c.one);
        return rc;
    }
    if (c.found)
        *out = c.one;
    *found = c.found;
    return SRV_OK;
}

#define STALE_MSG "attempt no longer owns the job"

static enum srv_status stale(struct srv_error *err)
{
    return srv_error_set(err, SRV_ESTALE, STALE_MSG);
}

static enum srv_status heartbeat_body(struct tx *t, void *p, struct srv_error *err)
{
    struct job_ctx *c = p;
    struct srv_dbq *q;
    enum srv_status rc =
        q_one(t, SRV_SQL_HEARTBEAT, ARGS(I(c->lease_until), T(c->id), I(c->attempt)), &q,
              err, SRV_ESTALE, STALE_MSG);
    if (rc != SRV_OK)
        return rc;
    c->cancel = CI(q, 0) != 0;
    t->s->be->done(q);
    return SRV_OK;
}

enum srv_status srv_jobstore_heartbeat(struct srv_jobstore *s, const char *id,
                                       int attempt, int64_t lease_until_ms, bool *cancel,
                                       struct srv_error *err)
{
    struct job_ctx c = {.id = id, .attempt = attempt, .lease_until = lease_until_ms};
    enum srv_status rc = in_tx(s, TX_LAZY, heartbeat_body, &c, err);
    if (rc == SRV_OK)
        *cancel = c.cancel;
    return rc;
}

/* A progress event for a job that asked for them, unless one was entered
 * less than the interval ago; it supersedes the job's pending one. */
static enum srv_status webhook_progress(struct tx *t, const char *id, int attempt,
                                        int64_t now, struct srv_error *err)
{
    int64_t n = 0;
    enum srv_status rc =
        q_exec(t, SRV_SQL_WH_PROGRESS_ADD,
               ARGS(T(id), I(attempt), I(now), I(t->s->wh_progress_ms)), &n, err);
    if (rc == SRV_OK && n > 0)
        rc = q_exec(t, SRV_SQL_WH_SUPERSEDE, ARGS(T(id)), NULL, err);
    return rc;
}

struct prog_ctx {
    const char *id;
    int attempt;
    const struct srv_progress *p;
};

static enum srv_status progress_add_body(struct tx *t, void *ctx, struct srv_error *err)
{
    const struct prog_ctx *c = ctx;
    const struct srv_progress *p = c->p;
    int64_t n = 0;
    enum srv_status rc =
        q_exec(t, SRV_SQL_PROGRESS_UPDATE,
               ARGS(D(p->progress), I(p->stage), I(p->nstages), I(p->iteration),
                    T(p->phase), T(p->stats), T(c->id), I(c->attempt)),
               &n, err);
    if (rc != SRV_OK)
        return rc;
    if (n == 0)
        return stale(err);
    rc =
        q_exec(t, SRV_SQL_PROGRESS_INSERT,
               ARGS(T(c->id), I(c->attempt), I(p->now_ms), T(p->stats ? p->stats : "{}")),
               NULL, err);
    if (rc == SRV_OK && t->s->wh_progress_ms > 0)
        rc = webhook_progress(t, c->id, c->attempt, p->now_ms, err);
    return rc;
}

enum srv_status srv_jobstore_progress_add(struct srv_jobstore *s, const char *id,
                                          int attempt, const struct srv_progress *p,
                                          struct srv_error *err)
{
    struct prog_ctx c = {id, attempt, p};
    return in_tx(s, TX_LAZY, progress_add_body, &c, err);
}

/* One guarded UPDATE: SRV_ESTALE when the attempt no longer matches. */
struct guard_ctx {
    enum srv_sql sql;
    const struct srv_arg *a;
    int na;
    bool wake; /* the job goes back to the queue: wake the idle workers */
};

static enum srv_status guarded_body(struct tx *t, void *p, struct srv_error *err)
{
    const struct guard_ctx *c = p;
    int64_t n = 0;
    enum srv_status rc = q_exec(t, c->sql, c->a, c->na, &n, err);
    if (rc == SRV_OK && n == 0)
        rc = stale(err);
    if (rc == SRV_OK && c->wake)
        rc = notify(t, err);
    return rc;
}

enum srv_status srv_jobstore_finish(struct srv_jobstore *s, const char *id, int attempt,
                                    enum srv_job_state state, const char *error,
                                    int64_t now_ms, struct srv_error *err)
{
    if (!srv_job_state_final(state))
        return srv_error_set(err, SRV_EINVAL, "finish: %s is not a final state",
                             srv_job_state_name(state));
    struct guard_ctx c = {SRV_SQL_FINISH,
                          ARGS(T(srv_job_state_name(state)), T(error), I(now_ms),
                               D(state == SRV_JOB_SUCCEEDED ? 1.0 : 0.0), T(id),
                               I(attempt)),
                          false};
    return in_tx(s, TX_ONE, guarded_body, &c, err);
}

enum srv_status srv_jobstore_job_output_bytes(struct srv_jobstore *s, const char *id,
                                              int attempt, int64_t bytes,
                                              struct srv_error *err)
{
    struct guard_ctx c = {SRV_SQL_JOB_OUTPUT_BYTES, ARGS(I(bytes), T(id), I(attempt)),
                          false};
    return in_tx(s, TX_ONE, guarded_body, &c, err);
}

enum srv_status srv_jobstore_release(struct srv_jobstore *s, const char *id, int attempt,
                                     struct srv_error *err)
{
    struct guard_ctx c = {SRV_SQL_RELEASE, ARGS(T(id), I(attempt)), true};
    return in_tx(s, TX_WRITE, guarded_body, &c, err);
}

struct reclaim_ctx {
    int64_t now;
    bool all;
    int max_attempts;
    int64_t nq, nf;
};

static enum srv_status reclaim_body(struct tx *t, void *p, struct srv_error *err)
{
    struct reclaim_ctx *c = p;
    char reason[128];
    snprintf(reason, sizeof reason,
             "abandoned: the worker was lost %d times (limit of attempts reached)",
             c->max_attempts);
    /* A job whose cancellation was requested is not worth resuming. */
    enum srv_status rc =
        q_exec(t, SRV_SQL_RECLAIM_CANCEL, ARGS(I(c->now), I(c->all)), NULL, err);
    if (rc == SRV_OK)
        rc = q_exec(t, SRV_SQL_RECLAIM_FAIL,
                    ARGS(I(c->now), I(c->all), I(c->max_attempts), T(reason)), &c->nf,
                    err);
    if (rc == SRV_OK)
        rc = q_exec(t, SRV_SQL_RECLAIM_REQUEUE, ARGS(I(c->now), I(c->all)), &c->nq, err);
    if (rc == SRV_OK && c->nq > 0)
        rc = notify(t, err);
    return rc;
}

enum srv_status srv_jobstore_reclaim(struct srv_jobstore *s, int64_t now_ms,
                                     bool all_running, int max_attempts, int *requeued,
                                     int *failed, struct srv_error *err)
{
    struct reclaim_ctx c = {now_ms, all_running, max_attempts, 0, 0};
    enum srv_status rc = in_tx(s, TX_WRITE, reclaim_body, &c, err);
    if (rc == SRV_OK) {
        if (requeued)
            *requeued = (int)c.nq;
        if (failed)
            *failed = (int)c.nf;
    }
    return rc;
}

/* ---- webhooks ---- */

void srv_jobstore_webhook_progress_ms(struct srv_jobstore *s, int64_t interval_ms)
{
    s->wh_progress_ms = interval_ms > 0 ? interval_ms : 0;
}

void srv_webhook_event_cleanup(struct srv_webhook_event *e)
{
    if (!e)
        return;
    free(e->body);
    e->body = NULL;
}

struct wh_ctx {
    int64_t now, lease_until, tenant;
    const char *job_id;
    struct srv_webhook_event ev;
    bool found;
    const struct srv_webhook_event *e;
    const struct srv_webhook_result *r;
    int64_t changed;
    char *url, *secret;
    size_t url_cap, secret_cap;
    int events;
    struct srv_webhook_event_rec *a;
    size_t n, cap;
};

static enum srv_status wh_claim_body(struct tx *t, void *p, struct srv_error *err)
{
    struct wh_ctx *c = p;
    struct srv_dbq *q;
    srv_webhook_event_cleanup(&c->ev);
    memset(&c->ev, 0, sizeof c->ev);
    enum srv_status rc = q_first(t, SRV_SQL_WH_CLAIM, ARGS(I(c->now), I(c->lease_until)),
                                 &q, &c->found, err);
    if (rc != SRV_OK || !c->found)
        return rc;
    struct srv_webhook_event *e = &c->ev;
    e->seq = CI(q, 0);
    col_copy(t, q, 1, e->id, sizeof e->id);
    col_copy(t, q, 2, e->job_id, sizeof e->job_id);
    col_copy(t, q, 3, e->type, sizeof e->type);
    e->job_attempt = (int)CI(q, 4);
    e->created_ms = CI(q, 5);
    e->attempt = (int)CI(q, 6);
    e->body = col_strdup(t, q, 7);
    bool oom = !t->s->be->is_null(q, 7) && !e->body;
    t->s->be->done(q);
    return oom ? srv_error_set(err, SRV_ENOMEM, "out of memory") : SRV_OK;
}

enum srv_status srv_jobstore_webhook_claim(struct srv_jobstore *s, int64_t now_ms,
                                           int64_t lease_until_ms,
                                           struct srv_webhook_event *out, bool *found,
                                           struct srv_error *err)
{
    struct wh_ctx c = {.now = now_ms, .lease_until = lease_until_ms};
    *found = false;
    enum srv_status rc = in_tx(s, TX_ONE, wh_claim_body, &c, err);
    if (rc != SRV_OK) {
        srv_webhook_event_cleanup(&c.ev);
        return rc;
    }
    if (c.found)
        *out = c.ev;
    *found = c.found;
    return SRV_OK;
}

static enum srv_status wh_target_body(struct tx *t, void *p, struct srv_error *err)
{
    struct wh_ctx *c = p;
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_WH_TARGET, ARGS(T(c->job_id)), &q, err,
                               SRV_ENOTFOUND, "job %s has no webhook", c->job_id);
    if (rc != SRV_OK)
        return rc;
    col_copy(t, q, 0, c->url, c->url_cap);
    c->events = (int)CI(q, 1);
    col_copy(t, q, 2, c->secret, c->secret_cap);
    t->s->be->done(q);
    return SRV_OK;
}

enum srv_status srv_jobstore_webhook_target(struct srv_jobstore *s, const char *job_id,
                                            char *url, size_t url_cap, int *events,
                                            char *secret, size_t secret_cap,
                                            struct srv_error *err)
{
    struct wh_ctx c = {.job_id = job_id,
                       .url = url,
                       .url_cap = url_cap,
                       .secret = secret,
                       .secret_cap = secret_cap};
    enum srv_status rc = in_tx(s, TX_READ, wh_target_body, &c, err);
    if (rc == SRV_OK)
        *events = c.events;
    return rc;
}

static enum srv_status wh_record_body(struct tx *t, void *p, struct srv_error *err)
{
    struct wh_ctx *c = p;
    const struct srv_webhook_event *e = c->e;
    const struct srv_webhook_result *r = c->r;
    /* The attempt happened whoever owns the event now: its row goes in
     * either way (once: a replayed record changes nothing). */
    enum srv_status rc = q_exec(
        t, SRV_SQL_WH_ATTEMPT_ADD,
        ARGS(I(e->seq), I(e->attempt), I(r->at_ms), I(r->duration_ms), I(r->http_status),
             T(r->error),
             I(r->state && strcmp(r->state, SRV_WH_PENDING) == 0 ? r->next_ms : 0)),
        NULL, err);
    if (rc != SRV_OK)
        return rc;
    return q_exec(t, SRV_SQL_WH_RECORD,
                  ARGS(T(r->state), I(r->next_ms), T(r->body), I(e->seq), I(e->attempt)),
                  &c->changed, err);
}

enum srv_status srv_jobstore_webhook_record(struct srv_jobstore *s,
                                            const struct srv_webhook_event *e,
                                            const struct srv_webhook_result *r,
                                            struct srv_error *err)
{
    if (!r->state ||
        (strcmp(r->state, SRV_WH_DELIVERED) != 0 &&
         strcmp(r->state, SRV_WH_GAVE_UP) != 0 && strcmp(r->state, SRV_WH_PENDING) != 0))
        return srv_error_set(err, SRV_EINVAL, "webhook record: bad state");
    struct wh_ctx c = {.e = e, .r = r};
    enum srv_status rc = in_tx(s, TX_WRITE, wh_record_body, &c, err);
    if (rc == SRV_OK && c.changed == 0)
        rc = srv_error_set(err, SRV_ESTALE, "webhook event %s: claimed again since",
                           e->id);
    return rc;
}

void srv_webhook_event_recs_free(struct srv_webhook_event_rec *a, size_t n)
{
    if (!a)
        return;
    for (size_t i = 0; i < n; i++)
        free(a[i].attempts);
    free(a);
}

/* Appends attempt columns 7.. of the current row to event *v. */
static enum srv_status wh_add_attempt(const struct tx *t, struct srv_dbq *q,
                                      struct srv_webhook_event_rec *v,
                                      struct srv_error *err)
{
    size_t cap = v->nattempts; /* grown one by one: a handful per event */
    void *na = realloc(v->attempts, (cap + 1) * sizeof *v->attempts);
    if (!na)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    v->attempts = na;
    struct srv_webhook_attempt_rec *a = &v->attempts[v->nattempts++];
    memset(a, 0, sizeof *a);
    a->n = (int)CI(q, 7);
    a->at_ms = CI(q, 8);
    a->duration_ms = CI(q, 9);
    a->http_status = (int)CI(q, 10);
    col_copy(t, q, 11, a->error, sizeof a->error);
    a->next_ms = CI(q, 12);
    return SRV_OK;
}

static enum srv_status wh_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct wh_ctx *c = p;
    srv_webhook_event_recs_free(c->a, c->n);
    c->a = NULL;
    c->n = c->cap = 0;
    struct srv_dbq *q = NULL;
    enum srv_status rc = job_rows(t, c->tenant, c->job_id, SRV_SQL_WH_LIST, &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        const char *id = t->s->be->col_text(q, 0);
        if (c->n == 0 || strcmp(c->a[c->n - 1].id, id ? id : "") != 0) {
            if ((rc = grow((void **)&c->a, &c->cap, c->n, sizeof *c->a, err)) != SRV_OK)
                break;
            struct srv_webhook_event_rec *v = &c->a[c->n++];
            memset(v, 0, sizeof *v);
            col_copy(t, q, 0, v->id, sizeof v->id);
            col_copy(t, q, 1, v->type, sizeof v->type);
            col_copy(t, q, 2, v->state, sizeof v->state);
            v->job_attempt = (int)CI(q, 3);
            v->created_ms = CI(q, 4);
            v->next_ms = CI(q, 5);
            v->attempts_claimed = (int)CI(q, 6);
        }
        if (!t->s->be->is_null(q, 7))
            rc = wh_add_attempt(t, q, &c->a[c->n - 1], err);
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_webhook_list(struct srv_jobstore *s, int64_t tenant,
                                          const char *job_id,
                                          struct srv_webhook_event_rec **out, size_t *n,
                                          struct srv_error *err)
{
    struct wh_ctx c = {.tenant = tenant, .job_id = job_id};
    enum srv_status rc = in_tx(s, TX_READ, wh_list_body, &c, err);
    if (rc != SRV_OK) {
        srv_webhook_event_recs_free(c.a, c.n);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}

static enum srv_status wh_secret_get_body(struct tx *t, void *p, struct srv_error *err)
{
    struct wh_ctx *c = p;
    struct srv_dbq *q;
    enum srv_status rc = q_one(t, SRV_SQL_WH_SECRET_GET, ARGS(I(c->tenant)), &q, err,
                               SRV_ENOTFOUND, "unknown token");
    if (rc != SRV_OK)
        return rc;
    col_copy(t, q, 0, c->secret, c->secret_cap);
    t->s->be->done(q);
    return SRV_OK;
}

enum srv_status srv_jobstore_token_webhook_secret(struct srv_jobstore *s, int64_t tenant,
                                                  char *secret, size_t cap,
                                                  struct srv_error *err)
{
    struct wh_ctx c = {.tenant = tenant, .secret = secret, .secret_cap = cap};
    return in_tx(s, TX_READ, wh_secret_get_body, &c, err);
}

static enum srv_status wh_secret_set_body(struct tx *t, void *p, struct srv_error *err)
{
    struct tok_ctx *c = p;
    enum srv_status rc = live_token(t, c, false, err);
    if (rc != SRV_OK)
        return rc;
    return q_exec(t, SRV_SQL_WH_SECRET_SET, ARGS(T(c->hash), I(c->id)), NULL, err);
}

enum srv_status srv_jobstore_token_set_webhook_secret(struct srv_jobstore *s,
                                                      const char *name,
                                                      const char *secret, int64_t *id,
                                                      struct srv_error *err)
{
    struct tok_ctx c = {.name = name, .hash = secret};
    enum srv_status rc = in_tx(s, TX_WRITE, wh_secret_set_body, &c, err);
    if (rc == SRV_OK)
        *id = c.id;
    return rc;
}

/* ---- retention ---- */

void srv_jobstore_set_retention(struct srv_jobstore *s, int64_t retain_ms)
{
    s->retain_ms = retain_ms > 0 ? retain_ms : 0;
}

struct sweep_ctx {
    int64_t now;
    int limit;
    int64_t nj, nv;
    struct srv_expired_rec *a; /* candidates, then the pending list */
    size_t n, cap;
};

/* The first two columns (id, tenant) of every row of a candidate query. */
static enum srv_status sweep_candidates(struct tx *t, struct sweep_ctx *c,
                                        enum srv_sql id, bool volume,
                                        struct srv_error *err)
{
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc = q_run(t, id, ARGS(I(c->now), I(c->limit)), &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        if ((rc = grow((void **)&c->a, &c->cap, c->n, sizeof *c->a, err)) != SRV_OK)
            break;
        struct srv_expired_rec *e = &c->a[c->n++];
        memset(e, 0, sizeof *e);
        col_copy(t, q, 0, e->id, sizeof e->id);
        e->tenant = CI(q, 1);
        e->volume = volume;
        e->deleted_ms = c->now;
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

/* Deletes each candidate its statement still finds expired (the row may
 * have changed since it was listed) and records it as expired. */
static enum srv_status sweep_delete(struct tx *t, struct sweep_ctx *c, enum srv_sql del,
                                    int64_t *count, struct srv_error *err)
{
    enum srv_status rc = SRV_OK;
    for (size_t i = 0; rc == SRV_OK && i < c->n; i++) {
        const struct srv_expired_rec *e = &c->a[i];
        int64_t n = 0;
        rc = q_exec(t, del, ARGS(T(e->id), I(c->now)), &n, err);
        if (rc == SRV_OK && n == 1) {
            rc = q_exec(
                t, SRV_SQL_EXPIRED_INSERT,
                ARGS(T(e->id), T(e->volume ? "volume" : "job"), I(e->tenant), I(c->now)),
                NULL, err);
            (*count)++;
        }
    }
    return rc;
}

static enum srv_status sweep_body(struct tx *t, void *p, struct srv_error *err)
{
    struct sweep_ctx *c = p;
    c->nj = c->nv = 0;
    /* Jobs first: a volume whose last jobs expire now can go in the same
     * sweep. */
    enum srv_status rc = sweep_candidates(t, c, SRV_SQL_SWEEP_JOBS, false, err);
    if (rc == SRV_OK)
        rc = sweep_delete(t, c, SRV_SQL_SWEEP_JOB_DELETE, &c->nj, err);
    if (rc == SRV_OK)
        rc = sweep_candidates(t, c, SRV_SQL_SWEEP_VOLUMES, true, err);
    if (rc == SRV_OK)
        rc = sweep_delete(t, c, SRV_SQL_SWEEP_VOL_DELETE, &c->nv, err);
    return rc;
}

enum srv_status srv_jobstore_sweep(struct srv_jobstore *s, int64_t now_ms, int limit,
                                   int *jobs, int *volumes, struct srv_error *err)
{
    struct sweep_ctx c = {.now = now_ms, .limit = limit < 1 ? 1 : limit};
    enum srv_status rc = in_tx(s, TX_WRITE, sweep_body, &c, err);
    free(c.a);
    if (rc == SRV_OK) {
        *jobs = (int)c.nj;
        *volumes = (int)c.nv;
    }
    return rc;
}

static enum srv_status expired_pending_body(struct tx *t, void *p, struct srv_error *err)
{
    struct sweep_ctx *c = p;
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc = q_run(t, SRV_SQL_EXPIRED_PENDING, ARGS(I(c->limit)), &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        if ((rc = grow((void **)&c->a, &c->cap, c->n, sizeof *c->a, err)) != SRV_OK)
            break;
        struct srv_expired_rec *e = &c->a[c->n++];
        memset(e, 0, sizeof *e);
        col_copy(t, q, 0, e->id, sizeof e->id);
        const char *kind = t->s->be->col_text(q, 1);
        e->volume = kind && strcmp(kind, "volume") == 0;
        e->tenant = CI(q, 2);
        e->deleted_ms = CI(q, 3);
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_expired_pending(struct srv_jobstore *s, int limit,
                                             struct srv_expired_rec **out, size_t *n,
                                             struct srv_error *err)
{
    struct sweep_ctx c = {.limit = limit < 1 ? 1 : limit};
    enum srv_status rc = in_tx(s, TX_READ, expired_pending_body, &c, err);
    if (rc != SRV_OK) {
        free(c.a);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}

struct expired_ctx {
    const char *id;
    int64_t tenant, now, deleted;
    bool volume;
};

static enum srv_status expired_done_body(struct tx *t, void *p, struct srv_error *err)
{
    struct expired_ctx *c = p;
    return q_exec(t, SRV_SQL_EXPIRED_DONE, ARGS(T(c->id), I(c->now)), NULL, err);
}

enum srv_status srv_jobstore_expired_done(struct srv_jobstore *s, const char *id,
                                          int64_t now_ms, struct srv_error *err)
{
    struct expired_ctx c = {.id = id, .now = now_ms};
    return in_tx(s, TX_ONE, expired_done_body, &c, err);
}

static enum srv_status expired_get_body(struct tx *t, void *p, struct srv_error *err)
{
    struct expired_ctx *c = p;
    return q_int(t, SRV_SQL_EXPIRED_GET,
                 ARGS(T(c->id), I(c->tenant), T(c->volume ? "volume" : "job")),
                 &c->deleted, SRV_ENOTFOUND, "never expired", err);
}

enum srv_status srv_jobstore_expired_get(struct srv_jobstore *s, int64_t tenant,
                                         const char *id, bool volume, int64_t *deleted_ms,
                                         struct srv_error *err)
{
    struct expired_ctx c = {.id = id, .tenant = tenant, .volume = volume};
    enum srv_status rc = in_tx(s, TX_READ, expired_get_body, &c, err);
    if (rc == SRV_OK)
        *deleted_ms = c.deleted;
    return rc;
}

/* ---- nodes ---- */

static enum srv_status node_upsert_body(struct tx *t, void *p, struct srv_error *err)
{
    const struct srv_node_rec *n = p;
    return q_exec(t, SRV_SQL_NODE_UPSERT,
                  ARGS(T(n->id), T(n->host), I(n->pid), T(n->listen), I(n->started_ms),
                       I(n->last_seen_ms), I(n->running)),
                  NULL, err);
}

enum srv_status srv_jobstore_node_register(struct srv_jobstore *s,
                                           const struct srv_node_rec *n,
                                           struct srv_error *err)
{
    if (!s->be->sql[SRV_SQL_NODE_UPSERT]) {
        pthread_mutex_lock(&s->mu);
        s->self = *n;
        s->have_self = true;
        pthread_mutex_unlock(&s->mu);
        return SRV_OK;
    }
    return in_tx(s, TX_WRITE, node_upsert_body, (void *)n, err);
}

struct node_ctx {
    const char *id;
    int64_t now;
    int running;
    struct srv_node_rec *a;
    size_t n, cap;
};

static enum srv_status node_seen_body(struct tx *t, void *p, struct srv_error *err)
{
    struct node_ctx *c = p;
    int64_t n = 0;
    enum srv_status rc =
        q_exec(t, SRV_SQL_NODE_SEEN, ARGS(T(c->id), I(c->now), I(c->running)), &n, err);
    if (rc == SRV_OK && n == 0)
        rc = srv_error_set(err, SRV_ENOTFOUND, "node %s is not registered", c->id);
    return rc;
}

enum srv_status srv_jobstore_node_seen(struct srv_jobstore *s, const char *id,
                                       int64_t now_ms, int running, struct srv_error *err)
{
    if (!s->be->sql[SRV_SQL_NODE_SEEN]) {
        pthread_mutex_lock(&s->mu);
        if (s->have_self && strcmp(s->self.id, id) == 0) {
            s->self.last_seen_ms = now_ms;
            s->self.running = running;
        }
        pthread_mutex_unlock(&s->mu);
        return SRV_OK;
    }
    struct node_ctx c = {.id = id, .now = now_ms, .running = running};
    return in_tx(s, TX_LAZY, node_seen_body, &c, err);
}

static enum srv_status node_list_body(struct tx *t, void *p, struct srv_error *err)
{
    struct node_ctx *c = p;
    struct srv_dbq *q = NULL;
    c->n = 0;
    enum srv_status rc = q_run(t, SRV_SQL_NODE_LIST, NULL, 0, &q, err);
    if (rc != SRV_OK)
        return rc;
    int r = 0;
    while (rc == SRV_OK && (r = t->s->be->next(q, err)) > 0) {
        if ((rc = grow((void **)&c->a, &c->cap, c->n, sizeof *c->a, err)) != SRV_OK)
            break;
        struct srv_node_rec *n = &c->a[c->n++];
        memset(n, 0, sizeof *n);
        col_copy(t, q, 0, n->id, sizeof n->id);
        col_copy(t, q, 1, n->host, sizeof n->host);
        n->pid = (int)CI(q, 2);
        col_copy(t, q, 3, n->listen, sizeof n->listen);
        n->started_ms = CI(q, 4);
        n->last_seen_ms = CI(q, 5);
        n->running = (int)CI(q, 6);
    }
    t->s->be->done(q);
    return rc == SRV_OK && r < 0 ? SRV_EDB : rc;
}

enum srv_status srv_jobstore_node_list(struct srv_jobstore *s, struct srv_node_rec **out,
                                       size_t *n, struct srv_error *err)
{
    struct node_ctx c = {0};
    enum srv_status rc = SRV_OK;
    if (!s->be->sql[SRV_SQL_NODE_LIST]) {
        pthread_mutex_lock(&s->mu);
        if (s->have_self && (c.a = malloc(sizeof *c.a))) {
            c.a[0] = s->self;
            c.n = 1;
        } else if (s->have_self) {
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        }
        pthread_mutex_unlock(&s->mu);
    } else {
        rc = in_tx(s, TX_READ, node_list_body, &c, err);
    }
    if (rc != SRV_OK) {
        free(c.a);
        return rc;
    }
    *out = c.a;
    *n = c.n;
    return SRV_OK;
}
