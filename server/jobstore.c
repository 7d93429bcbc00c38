/* SQLite implementation of the job store; see jobstore.h.
 *
 * One connection, serialised by a mutex: the store's statements are short
 * (point lookups and single-row updates on indexed columns), so a single
 * writer costs nothing measurable at this service's request rates and rules
 * out SQLITE_BUSY between our own threads.  busy_timeout still covers other
 * processes (an operator's sqlite3 shell, `voxtetd token create`).
 *
 * Every write runs inside BEGIN IMMEDIATE ... COMMIT, taking the write lock
 * up front so a read-then-write transaction can never fail half-way with
 * a lock upgrade error.  Every statement is prepared, bound and finalized
 * on every path (the `fail:` blocks below); no value is ever formatted into
 * SQL text.
 */
#include "jobstore.h"

#include <dirent.h>
#include <pthread.h>
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

struct srv_jobstore {
    sqlite3 *db;
    pthread_mutex_t mu;
};

static const char *const state_names[] = {"queued", "running", "succeeded", "failed",
                                          "cancelled"};

const char *srv_job_state_name(enum srv_job_state s)
{
    return (int)s >= 0 && s < SRV_JOB_NSTATES ? state_names[s] : "unknown";
}

int srv_job_state_parse(const char *name)
{
    for (int i = 0; i < SRV_JOB_NSTATES; i++)
        if (strcmp(name, state_names[i]) == 0)
            return i;
    return -1;
}

int64_t srv_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* ---- small helpers ---- */

static enum srv_status db_fail(struct srv_jobstore *s, struct srv_error *err,
                               const char *what)
{
    return srv_error_set(err, SRV_EDB, "%s: %s", what, sqlite3_errmsg(s->db));
}

static enum srv_status exec(struct srv_jobstore *s, const char *sql,
                            struct srv_error *err)
{
    char *msg = NULL;
    if (sqlite3_exec(s->db, sql, NULL, NULL, &msg) != SQLITE_OK) {
        enum srv_status st =
            srv_error_set(err, SRV_EDB, "%s", msg ? msg : "sqlite error");
        sqlite3_free(msg);
        return st;
    }
    return SRV_OK;
}

static enum srv_status prep(struct srv_jobstore *s, const char *sql, sqlite3_stmt **st,
                            struct srv_error *err)
{
    if (sqlite3_prepare_v2(s->db, sql, -1, st, NULL) != SQLITE_OK) {
        *st = NULL;
        return db_fail(s, err, "prepare");
    }
    return SRV_OK;
}

static enum srv_status begin(struct srv_jobstore *s, struct srv_error *err)
{
    return exec(s, "BEGIN IMMEDIATE", err);
}

static enum srv_status commit(struct srv_jobstore *s, struct srv_error *err)
{
    return exec(s, "COMMIT", err);
}

static void rollback(struct srv_jobstore *s)
{
    if (!sqlite3_get_autocommit(s->db))
        sqlite3_exec(s->db, "ROLLBACK", NULL, NULL, NULL);
}

static void bind_text(sqlite3_stmt *st, int i, const char *v)
{
    if (v)
        sqlite3_bind_text(st, i, v, -1, SQLITE_TRANSIENT);
    else
        sqlite3_bind_null(st, i);
}

static char *col_strdup(sqlite3_stmt *st, int i)
{
    const unsigned char *t = sqlite3_column_text(st, i);
    return t ? strdup((const char *)t) : NULL;
}

static void col_copy(sqlite3_stmt *st, int i, char *dst, size_t cap)
{
    const unsigned char *t = sqlite3_column_text(st, i);
    snprintf(dst, cap, "%s", t ? (const char *)t : "");
}

/* One step of a statement expected to finish (DML); SRV_EDB otherwise. */
static enum srv_status step_done(struct srv_jobstore *s, sqlite3_stmt *st,
                                 struct srv_error *err)
{
    int rc = sqlite3_step(st);
    return rc == SQLITE_DONE ? SRV_OK : db_fail(s, err, "step");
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

static enum srv_status apply_migration(struct srv_jobstore *s, const char *path,
                                       int version, struct srv_error *err)
{
    char *sql = read_text(path);
    if (!sql)
        return srv_error_set(err, SRV_EIO, "cannot read migration %s", path);
    char pragma[64];
    snprintf(pragma, sizeof pragma, "PRAGMA user_version = %d", version);
    struct srv_error e2 = {SRV_OK, ""};
    enum srv_status st = begin(s, &e2);
    if (st == SRV_OK && (st = exec(s, sql, &e2)) == SRV_OK &&
        (st = exec(s, pragma, &e2)) == SRV_OK)
        st = commit(s, &e2);
    if (st != SRV_OK) {
        rollback(s);
        srv_error_set(err, st, "migration %.200s: %.300s", path, e2.msg);
    }
    free(sql);
    return st;
}

static enum srv_status migrate(struct srv_jobstore *s, const char *dir,
                               struct srv_error *err)
{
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
    enum srv_status st = SRV_OK;
    int have = srv_jobstore_version(s), last = 0;
    for (size_t i = 0; i < n; i++) {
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
        char path[1200];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        if ((st = apply_migration(s, path, v, err)) != SRV_OK)
            break;
    }
    if (st == SRV_OK && have > last)
        st = srv_error_set(err, SRV_EDB,
                           "database schema version %d is newer than the migrations (%d)",
                           have, last);
    for (size_t i = 0; i < n; i++)
        free(names[i]);
    return st;
}

enum srv_status srv_jobstore_open(struct srv_jobstore **out, const char *db_path,
                                  const char *migrations_dir, struct srv_error *err)
{
    enum srv_status st;
    struct srv_jobstore *s = calloc(1, sizeof *s);
    if (!s)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    pthread_mutex_init(&s->mu, NULL);
    int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX;
    if (sqlite3_open_v2(db_path, &s->db, flags, NULL) != SQLITE_OK) {
        st = srv_error_set(err, SRV_EDB, "open %s: %s", db_path,
                           s->db ? sqlite3_errmsg(s->db) : "out of memory");
        goto fail;
    }
    sqlite3_busy_timeout(s->db, 5000);
    if ((st = exec(s, "PRAGMA journal_mode = WAL", err)) != SRV_OK ||
        (st = exec(s, "PRAGMA synchronous = FULL", err)) != SRV_OK ||
        (st = exec(s, "PRAGMA foreign_keys = ON", err)) != SRV_OK)
        goto fail;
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
    sqlite3_close(s->db);
    pthread_mutex_destroy(&s->mu);
    free(s);
}

int srv_jobstore_version(struct srv_jobstore *s)
{
    sqlite3_stmt *st;
    int v = -1;
    if (sqlite3_prepare_v2(s->db, "PRAGMA user_version", -1, &st, NULL) != SQLITE_OK)
        return -1;
    if (sqlite3_step(st) == SQLITE_ROW)
        v = sqlite3_column_int(st, 0);
    sqlite3_finalize(st);
    return v;
}

enum srv_status srv_jobstore_ping(struct srv_jobstore *s, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = prep(s, "SELECT count(*) FROM tokens", &st, err);
    if (rc == SRV_OK && sqlite3_step(st) != SQLITE_ROW)
        rc = db_fail(s, err, "ping");
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

/* ---- tokens ---- */

enum srv_status srv_jobstore_token_add(struct srv_jobstore *s, const char *name,
                                       const char *hash_hex, int64_t now_ms,
                                       int64_t *tenant, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    if ((rc = prep(s, "INSERT INTO tokens(name, hash, created_ms) VALUES (?, ?, ?)", &st,
                   err)) != SRV_OK)
        goto fail;
    bind_text(st, 1, name);
    bind_text(st, 2, hash_hex);
    sqlite3_bind_int64(st, 3, now_ms);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    *tenant = sqlite3_last_insert_rowid(s->db);
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_token_find(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t *tenant, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = prep(s, "SELECT id FROM tokens WHERE hash = ?", &st, err);
    if (rc == SRV_OK) {
        bind_text(st, 1, hash_hex);
        int r = sqlite3_step(st);
        if (r == SQLITE_ROW)
            *tenant = sqlite3_column_int64(st, 0);
        else if (r == SQLITE_DONE)
            rc = srv_error_set(err, SRV_ENOTFOUND, "unknown token");
        else
            rc = db_fail(s, err, "token lookup");
    }
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_token_count(struct srv_jobstore *s, const char *name,
                                         int64_t *n, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        prep(s, "SELECT count(*) FROM tokens WHERE ?1 IS NULL OR name = ?1", &st, err);
    if (rc == SRV_OK) {
        bind_text(st, 1, name);
        if (sqlite3_step(st) == SQLITE_ROW)
            *n = sqlite3_column_int64(st, 0);
        else
            rc = db_fail(s, err, "token count");
    }
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

/* ---- volumes ---- */

#define VOL_COLS                                                                         \
    "id, seq, tenant, nx, ny, nz, dx, dy, dz, datatype, nifti_version, bytes, sha256, "  \
    "gz, "                                                                               \
    "created_ms"

static void read_volume(sqlite3_stmt *st, struct srv_volume_rec *v)
{
    memset(v, 0, sizeof *v);
    col_copy(st, 0, v->id, sizeof v->id);
    v->seq = sqlite3_column_int64(st, 1);
    v->tenant = sqlite3_column_int64(st, 2);
    for (int d = 0; d < 3; d++) {
        v->dims[d] = sqlite3_column_int(st, 3 + d);
        v->spacing_mm[d] = sqlite3_column_double(st, 6 + d);
    }
    v->datatype = sqlite3_column_int(st, 9);
    v->nifti_version = sqlite3_column_int(st, 10);
    v->bytes = sqlite3_column_int64(st, 11);
    col_copy(st, 12, v->sha256, sizeof v->sha256);
    v->gz = sqlite3_column_int(st, 13) != 0;
    v->created_ms = sqlite3_column_int64(st, 14);
}

enum srv_status srv_jobstore_volume_insert(struct srv_jobstore *s,
                                           const struct srv_volume_rec *v,
                                           struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    rc = prep(s,
              "INSERT INTO volumes(id, tenant, nx, ny, nz, dx, dy, dz, datatype, "
              "nifti_version, bytes, sha256, gz, created_ms) "
              "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    bind_text(st, 1, v->id);
    sqlite3_bind_int64(st, 2, v->tenant);
    for (int d = 0; d < 3; d++) {
        sqlite3_bind_int(st, 3 + d, v->dims[d]);
        sqlite3_bind_double(st, 6 + d, v->spacing_mm[d]);
    }
    sqlite3_bind_int(st, 9, v->datatype);
    sqlite3_bind_int(st, 10, v->nifti_version);
    sqlite3_bind_int64(st, 11, v->bytes);
    bind_text(st, 12, v->sha256);
    sqlite3_bind_int(st, 13, v->gz);
    sqlite3_bind_int64(st, 14, v->created_ms);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_volume_get(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_volume_rec *out,
                                        struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        prep(s, "SELECT " VOL_COLS " FROM volumes WHERE id = ? AND tenant = ?", &st, err);
    if (rc == SRV_OK) {
        bind_text(st, 1, id);
        sqlite3_bind_int64(st, 2, tenant);
        int r = sqlite3_step(st);
        if (r == SQLITE_ROW)
            read_volume(st, out);
        else if (r == SQLITE_DONE)
            rc = srv_error_set(err, SRV_ENOTFOUND, "no volume %s", id);
        else
            rc = db_fail(s, err, "volume get");
    }
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_volume_list(struct srv_jobstore *s, int64_t tenant,
                                         int limit, int64_t before,
                                         struct srv_volume_rec **out, size_t *n,
                                         struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    struct srv_volume_rec *a = NULL;
    size_t k = 0;
    if (limit < 1)
        limit = 1;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = prep(s,
                              "SELECT " VOL_COLS " FROM volumes WHERE tenant = ? AND "
                              "(? <= 0 OR seq < ?) ORDER BY seq DESC LIMIT ?",
                              &st, err);
    if (rc != SRV_OK)
        goto fail;
    sqlite3_bind_int64(st, 1, tenant);
    sqlite3_bind_int64(st, 2, before);
    sqlite3_bind_int64(st, 3, before);
    sqlite3_bind_int(st, 4, limit);
    a = calloc((size_t)limit, sizeof *a);
    if (!a) {
        rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    int r;
    while ((r = sqlite3_step(st)) == SQLITE_ROW && k < (size_t)limit)
        read_volume(st, &a[k++]);
    if (r != SQLITE_DONE && r != SQLITE_ROW)
        rc = db_fail(s, err, "volume list");
fail:
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    if (rc != SRV_OK) {
        free(a);
        return rc;
    }
    *out = a;
    *n = k;
    return SRV_OK;
}

enum srv_status srv_jobstore_volume_delete(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    if ((rc = prep(s,
                   "SELECT count(*) FROM jobs WHERE volume_id = ? AND tenant = ? AND "
                   "state IN ('queued', 'running')",
                   &st, err)) != SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    if (sqlite3_step(st) != SQLITE_ROW) {
        rc = db_fail(s, err, "volume use");
        goto fail;
    }
    int64_t active = sqlite3_column_int64(st, 0);
    sqlite3_finalize(st);
    st = NULL;
    if ((rc = prep(s, "DELETE FROM volumes WHERE id = ? AND tenant = ?", &st, err)) !=
        SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if (sqlite3_changes(s->db) == 0) {
        rc = srv_error_set(err, SRV_ENOTFOUND, "no volume %s", id);
        goto fail;
    }
    if (active > 0) {
        rc = srv_error_set(err, SRV_ECONFLICT,
                           "volume is used by %lld queued or running job(s)",
                           (long long)active);
        goto fail;
    }
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

/* ---- jobs ---- */

#define JOB_COLS                                                                         \
    "id, seq, tenant, volume_id, state, params, outputs, estimate_bytes, created_ms, "   \
    "started_ms, finished_ms, lease_until_ms, attempts, cancel_requested, error, "       \
    "progress, stage, nstages, iteration, phase, stats"

void srv_job_rec_cleanup(struct srv_job_rec *j)
{
    if (!j)
        return;
    free(j->params);
    free(j->outputs);
    free(j->error);
    free(j->stats);
    j->params = j->outputs = j->error = j->stats = NULL;
}

void srv_job_rec_array_free(struct srv_job_rec *a, size_t n)
{
    if (!a)
        return;
    for (size_t i = 0; i < n; i++)
        srv_job_rec_cleanup(&a[i]);
    free(a);
}

static enum srv_status read_job(sqlite3_stmt *st, struct srv_job_rec *j)
{
    memset(j, 0, sizeof *j);
    col_copy(st, 0, j->id, sizeof j->id);
    j->seq = sqlite3_column_int64(st, 1);
    j->tenant = sqlite3_column_int64(st, 2);
    col_copy(st, 3, j->volume_id, sizeof j->volume_id);
    const unsigned char *state = sqlite3_column_text(st, 4);
    int sv = state ? srv_job_state_parse((const char *)state) : -1;
    j->state = sv < 0 ? SRV_JOB_FAILED : (enum srv_job_state)sv;
    j->params = col_strdup(st, 5);
    j->outputs = col_strdup(st, 6);
    j->estimate_bytes = sqlite3_column_double(st, 7);
    j->created_ms = sqlite3_column_int64(st, 8);
    j->started_ms = sqlite3_column_int64(st, 9);
    j->finished_ms = sqlite3_column_int64(st, 10);
    j->lease_until_ms = sqlite3_column_int64(st, 11);
    j->attempts = sqlite3_column_int(st, 12);
    j->cancel_requested = sqlite3_column_int(st, 13) != 0;
    j->error = col_strdup(st, 14);
    j->progress = sqlite3_column_double(st, 15);
    j->stage = sqlite3_column_int(st, 16);
    j->nstages = sqlite3_column_int(st, 17);
    j->iteration = sqlite3_column_int(st, 18);
    col_copy(st, 19, j->phase, sizeof j->phase);
    j->stats = col_strdup(st, 20);
    if (!j->params || !j->outputs) {
        srv_job_rec_cleanup(j);
        return SRV_ENOMEM;
    }
    return SRV_OK;
}

/* Loads one job by id (and tenant when >= 0); caller holds the mutex. */
static enum srv_status load_job(struct srv_jobstore *s, int64_t tenant, const char *id,
                                struct srv_job_rec *out, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc =
        prep(s, "SELECT " JOB_COLS " FROM jobs WHERE id = ? AND (? < 0 OR tenant = ?)",
             &st, err);
    if (rc != SRV_OK)
        return rc;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    sqlite3_bind_int64(st, 3, tenant);
    int r = sqlite3_step(st);
    if (r == SQLITE_ROW)
        rc = read_job(st, out) == SRV_OK
                 ? SRV_OK
                 : srv_error_set(err, SRV_ENOMEM, "out of memory");
    else if (r == SQLITE_DONE)
        rc = srv_error_set(err, SRV_ENOTFOUND, "no job %s", id);
    else
        rc = db_fail(s, err, "job get");
    sqlite3_finalize(st);
    return rc;
}

/* Finds the job id of (tenant, idem_key) and its request hash; caller holds
 * the mutex.  *found false when none. */
static enum srv_status find_idem(struct srv_jobstore *s, int64_t tenant, const char *key,
                                 char id[37], char hash[65], bool *found,
                                 struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc =
        prep(s, "SELECT id, request_hash FROM jobs WHERE tenant = ? AND idem_key = ?",
             &st, err);
    if (rc != SRV_OK)
        return rc;
    sqlite3_bind_int64(st, 1, tenant);
    bind_text(st, 2, key);
    int r = sqlite3_step(st);
    *found = r == SQLITE_ROW;
    if (r == SQLITE_ROW) {
        col_copy(st, 0, id, 37);
        col_copy(st, 1, hash, 65);
    } else if (r != SQLITE_DONE) {
        rc = db_fail(s, err, "idempotency lookup");
    }
    sqlite3_finalize(st);
    return rc;
}

static enum srv_status volume_owned(struct srv_jobstore *s, int64_t tenant,
                                    const char *id, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc =
        prep(s, "SELECT 1 FROM volumes WHERE id = ? AND tenant = ?", &st, err);
    if (rc != SRV_OK)
        return rc;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    int r = sqlite3_step(st);
    if (r == SQLITE_DONE)
        rc = srv_error_set(err, SRV_ENOTFOUND, "no volume %s", id);
    else if (r != SQLITE_ROW)
        rc = db_fail(s, err, "volume lookup");
    sqlite3_finalize(st);
    return rc;
}

enum srv_status srv_jobstore_job_create(struct srv_jobstore *s,
                                        const struct srv_job_new *n,
                                        struct srv_job_rec *out, bool *existed,
                                        struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    *existed = false;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    if (n->idem_key) {
        char id[37], hash[65];
        bool found;
        if ((rc = find_idem(s, n->tenant, n->idem_key, id, hash, &found, err)) != SRV_OK)
            goto fail;
        if (found) {
            if (!n->request_hash || strcmp(hash, n->request_hash) != 0) {
                rc = srv_error_set(err, SRV_EIDEMPOTENCY,
                                   "Idempotency-Key was used for a different request");
                goto fail;
            }
            if ((rc = load_job(s, n->tenant, id, out, err)) != SRV_OK)
                goto fail;
            *existed = true;
            rc = commit(s, err);
            goto fail;
        }
    }
    if ((rc = volume_owned(s, n->tenant, n->volume_id, err)) != SRV_OK)
        goto fail;
    rc = prep(s,
              "INSERT INTO jobs(id, tenant, volume_id, state, params, outputs, idem_key, "
              "request_hash, estimate_bytes, created_ms) "
              "VALUES (?, ?, ?, 'queued', ?, ?, ?, ?, ?, ?)",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    bind_text(st, 1, n->id);
    sqlite3_bind_int64(st, 2, n->tenant);
    bind_text(st, 3, n->volume_id);
    bind_text(st, 4, n->params);
    bind_text(st, 5, n->outputs);
    bind_text(st, 6, n->idem_key);
    bind_text(st, 7, n->request_hash);
    sqlite3_bind_double(st, 8, n->estimate_bytes);
    sqlite3_bind_int64(st, 9, n->now_ms);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if ((rc = load_job(s, n->tenant, n->id, out, err)) != SRV_OK)
        goto fail;
    if ((rc = commit(s, err)) != SRV_OK)
        srv_job_rec_cleanup(out);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_job_get(struct srv_jobstore *s, int64_t tenant,
                                     const char *id, struct srv_job_rec *out,
                                     struct srv_error *err)
{
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = load_job(s, tenant, id, out, err);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_job_list(struct srv_jobstore *s, int64_t tenant, int state,
                                      int limit, int64_t before, struct srv_job_rec **out,
                                      size_t *n, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    struct srv_job_rec *a = NULL;
    size_t k = 0;
    if (limit < 1)
        limit = 1;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = prep(s,
                              "SELECT " JOB_COLS " FROM jobs WHERE tenant = ? AND "
                              "(?2 IS NULL OR state = ?2) AND (?3 <= 0 OR seq < ?3) "
                              "ORDER BY seq DESC LIMIT ?4",
                              &st, err);
    if (rc != SRV_OK)
        goto fail;
    sqlite3_bind_int64(st, 1, tenant);
    bind_text(st, 2, state >= 0 ? srv_job_state_name((enum srv_job_state)state) : NULL);
    sqlite3_bind_int64(st, 3, before);
    sqlite3_bind_int(st, 4, limit);
    a = calloc((size_t)limit, sizeof *a);
    if (!a) {
        rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    int r;
    while ((r = sqlite3_step(st)) == SQLITE_ROW && k < (size_t)limit) {
        if (read_job(st, &a[k]) != SRV_OK) {
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
            goto fail;
        }
        k++;
    }
    if (r != SQLITE_DONE && r != SQLITE_ROW)
        rc = db_fail(s, err, "job list");
fail:
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    if (rc != SRV_OK) {
        srv_job_rec_array_free(a, k);
        return rc;
    }
    *out = a;
    *n = k;
    return SRV_OK;
}

static enum srv_status job_state_of(struct srv_jobstore *s, int64_t tenant,
                                    const char *id, enum srv_job_state *state,
                                    struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc = prep(
        s, "SELECT state FROM jobs WHERE id = ? AND (? < 0 OR tenant = ?)", &st, err);
    if (rc != SRV_OK)
        return rc;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    sqlite3_bind_int64(st, 3, tenant);
    int r = sqlite3_step(st);
    if (r == SQLITE_ROW) {
        int v = srv_job_state_parse((const char *)sqlite3_column_text(st, 0));
        *state = v < 0 ? SRV_JOB_FAILED : (enum srv_job_state)v;
    } else if (r == SQLITE_DONE) {
        rc = srv_error_set(err, SRV_ENOTFOUND, "no job %s", id);
    } else {
        rc = db_fail(s, err, "job state");
    }
    sqlite3_finalize(st);
    return rc;
}

enum srv_status srv_jobstore_job_cancel(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, int64_t now_ms,
                                        enum srv_job_state *state, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    if ((rc = job_state_of(s, tenant, id, state, err)) != SRV_OK)
        goto fail;
    if (*state == SRV_JOB_QUEUED) {
        rc = prep(s,
                  "UPDATE jobs SET state = 'cancelled', finished_ms = ?, "
                  "cancel_requested = 1 WHERE id = ?",
                  &st, err);
        if (rc != SRV_OK)
            goto fail;
        sqlite3_bind_int64(st, 1, now_ms);
        bind_text(st, 2, id);
        *state = SRV_JOB_CANCELLED;
    } else if (*state == SRV_JOB_RUNNING) {
        if ((rc = prep(s, "UPDATE jobs SET cancel_requested = 1 WHERE id = ?", &st,
                       err)) != SRV_OK)
            goto fail;
        bind_text(st, 1, id);
    }
    if (st && (rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_job_delete(struct srv_jobstore *s, int64_t tenant,
                                        const char *id, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    if ((rc = prep(s, "DELETE FROM jobs WHERE id = ? AND tenant = ?", &st, err)) !=
        SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    sqlite3_bind_int64(st, 2, tenant);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if (sqlite3_changes(s->db) == 0) {
        rc = srv_error_set(err, SRV_ENOTFOUND, "no job %s", id);
        goto fail;
    }
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

void srv_strings_free(char **a, size_t n)
{
    if (!a)
        return;
    for (size_t i = 0; i < n; i++)
        free(a[i]);
    free(a);
}

enum srv_status srv_jobstore_progress_list(struct srv_jobstore *s, int64_t tenant,
                                           const char *id, char ***rows, size_t *n,
                                           struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    char **a = NULL;
    size_t k = 0, cap = 0;
    enum srv_job_state state;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = job_state_of(s, tenant, id, &state, err);
    if (rc != SRV_OK)
        goto fail;
    rc = prep(s,
              "SELECT p.stats FROM progress p JOIN jobs j ON j.id = p.job_id "
              "WHERE p.job_id = ? AND p.attempt = j.attempts ORDER BY p.n",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    int r;
    while ((r = sqlite3_step(st)) == SQLITE_ROW) {
        if (k == cap) {
            size_t nc = cap ? 2 * cap : 16;
            char **na = realloc(a, nc * sizeof *na);
            if (!na) {
                rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
                goto fail;
            }
            a = na;
            cap = nc;
        }
        if (!(a[k] = col_strdup(st, 0))) {
            rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
            goto fail;
        }
        k++;
    }
    if (r != SQLITE_DONE)
        rc = db_fail(s, err, "progress list");
fail:
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    if (rc != SRV_OK) {
        srv_strings_free(a, k);
        return rc;
    }
    *rows = a;
    *n = k;
    return SRV_OK;
}

enum srv_status srv_jobstore_counts(struct srv_jobstore *s,
                                    int64_t counts[SRV_JOB_NSTATES],
                                    struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    for (int i = 0; i < SRV_JOB_NSTATES; i++)
        counts[i] = 0;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        prep(s, "SELECT state, count(*) FROM jobs GROUP BY state", &st, err);
    if (rc == SRV_OK) {
        int r;
        while ((r = sqlite3_step(st)) == SQLITE_ROW) {
            int v = srv_job_state_parse((const char *)sqlite3_column_text(st, 0));
            if (v >= 0)
                counts[v] = sqlite3_column_int64(st, 1);
        }
        if (r != SQLITE_DONE)
            rc = db_fail(s, err, "counts");
    }
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

/* ---- worker side ---- */

enum srv_status srv_jobstore_claim(struct srv_jobstore *s, int64_t now_ms,
                                   int64_t lease_ms, struct srv_job_rec *out, bool *found,
                                   struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    char id[37];
    *found = false;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    rc = prep(s, "SELECT id FROM jobs WHERE state = 'queued' ORDER BY seq LIMIT 1", &st,
              err);
    if (rc != SRV_OK)
        goto fail;
    int r = sqlite3_step(st);
    if (r == SQLITE_DONE) {
        rc = commit(s, err);
        goto fail;
    }
    if (r != SQLITE_ROW) {
        rc = db_fail(s, err, "claim select");
        goto fail;
    }
    col_copy(st, 0, id, sizeof id);
    sqlite3_finalize(st);
    st = NULL;
    rc = prep(s,
              "UPDATE jobs SET state = 'running', attempts = attempts + 1, "
              "lease_until_ms = ?, started_ms = COALESCE(started_ms, ?), error = NULL "
              "WHERE id = ? AND state = 'queued'",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    sqlite3_bind_int64(st, 1, now_ms + lease_ms);
    sqlite3_bind_int64(st, 2, now_ms);
    bind_text(st, 3, id);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    sqlite3_finalize(st);
    st = NULL;
    rc = prep(s,
              "DELETE FROM progress WHERE job_id = ?1 AND attempt < "
              "(SELECT attempts FROM jobs WHERE id = ?1)",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if ((rc = load_job(s, -1, id, out, err)) != SRV_OK)
        goto fail;
    if ((rc = commit(s, err)) != SRV_OK) {
        srv_job_rec_cleanup(out);
        goto fail;
    }
    *found = true;
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

/* Runs one guarded UPDATE (parameters bound by bind()); SRV_ESTALE when no
 * row matched.  Caller holds the mutex, not a transaction. */
typedef void (*binder)(sqlite3_stmt *st, const void *ctx);

static enum srv_status guarded_update(struct srv_jobstore *s, const char *sql,
                                      binder bind, const void *ctx, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        return rc;
    if ((rc = prep(s, sql, &st, err)) != SRV_OK)
        goto fail;
    bind(st, ctx);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if (sqlite3_changes(s->db) == 0) {
        rc = srv_error_set(err, SRV_ESTALE, "attempt no longer owns the job");
        goto fail;
    }
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    return rc;
}

struct hb_ctx {
    const char *id;
    int attempt;
    int64_t lease_until;
};

static void bind_hb(sqlite3_stmt *st, const void *p)
{
    const struct hb_ctx *c = p;
    sqlite3_bind_int64(st, 1, c->lease_until);
    bind_text(st, 2, c->id);
    sqlite3_bind_int(st, 3, c->attempt);
}

enum srv_status srv_jobstore_heartbeat(struct srv_jobstore *s, const char *id,
                                       int attempt, int64_t lease_until_ms, bool *cancel,
                                       struct srv_error *err)
{
    struct hb_ctx c = {id, attempt, lease_until_ms};
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        guarded_update(s,
                       "UPDATE jobs SET lease_until_ms = ? WHERE id = ? AND "
                       "attempts = ? AND state = 'running'",
                       bind_hb, &c, err);
    if (rc == SRV_OK && (rc = prep(s, "SELECT cancel_requested FROM jobs WHERE id = ?",
                                   &st, err)) == SRV_OK) {
        bind_text(st, 1, id);
        if (sqlite3_step(st) == SQLITE_ROW)
            *cancel = sqlite3_column_int(st, 0) != 0;
        else
            rc = db_fail(s, err, "heartbeat");
    }
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_progress_add(struct srv_jobstore *s, const char *id,
                                          int attempt, const struct srv_progress *p,
                                          struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    rc = prep(s,
              "UPDATE jobs SET progress = max(progress, ?), stage = ?, nstages = ?, "
              "iteration = ?, phase = ?, stats = ? "
              "WHERE id = ? AND attempts = ? AND state = 'running'",
              &st, err);
    if (rc != SRV_OK)
        goto fail;
    sqlite3_bind_double(st, 1, p->progress);
    sqlite3_bind_int(st, 2, p->stage);
    sqlite3_bind_int(st, 3, p->nstages);
    sqlite3_bind_int(st, 4, p->iteration);
    bind_text(st, 5, p->phase);
    bind_text(st, 6, p->stats);
    bind_text(st, 7, id);
    sqlite3_bind_int(st, 8, attempt);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    if (sqlite3_changes(s->db) == 0) {
        rc = srv_error_set(err, SRV_ESTALE, "attempt no longer owns the job");
        goto fail;
    }
    sqlite3_finalize(st);
    st = NULL;
    rc = prep(
        s,
        "INSERT INTO progress(job_id, attempt, n, created_ms, stats) VALUES (?1, ?2, "
        "(SELECT count(*) FROM progress WHERE job_id = ?1 AND attempt = ?2), ?3, ?4)",
        &st, err);
    if (rc != SRV_OK)
        goto fail;
    bind_text(st, 1, id);
    sqlite3_bind_int(st, 2, attempt);
    sqlite3_bind_int64(st, 3, p->now_ms);
    bind_text(st, 4, p->stats ? p->stats : "{}");
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

struct fin_ctx {
    const char *id;
    int attempt;
    const char *state;
    const char *error;
    int64_t now;
    double progress_floor;
};

static void bind_fin(sqlite3_stmt *st, const void *p)
{
    const struct fin_ctx *c = p;
    bind_text(st, 1, c->state);
    bind_text(st, 2, c->error);
    sqlite3_bind_int64(st, 3, c->now);
    sqlite3_bind_double(st, 4, c->progress_floor);
    bind_text(st, 5, c->id);
    sqlite3_bind_int(st, 6, c->attempt);
}

enum srv_status srv_jobstore_finish(struct srv_jobstore *s, const char *id, int attempt,
                                    enum srv_job_state state, const char *error,
                                    int64_t now_ms, struct srv_error *err)
{
    if (!srv_job_state_final(state))
        return srv_error_set(err, SRV_EINVAL, "finish: %s is not a final state",
                             srv_job_state_name(state));
    struct fin_ctx c = {id,    attempt, srv_job_state_name(state),
                        error, now_ms,  state == SRV_JOB_SUCCEEDED ? 1.0 : 0.0};
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = guarded_update(
        s,
        "UPDATE jobs SET state = ?, error = ?, finished_ms = ?, lease_until_ms = NULL, "
        "progress = max(progress, ?) WHERE id = ? AND attempts = ? AND state = 'running'",
        bind_fin, &c, err);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

static void bind_rel(sqlite3_stmt *st, const void *p)
{
    const struct hb_ctx *c = p;
    bind_text(st, 1, c->id);
    sqlite3_bind_int(st, 2, c->attempt);
}

enum srv_status srv_jobstore_release(struct srv_jobstore *s, const char *id, int attempt,
                                     struct srv_error *err)
{
    struct hb_ctx c = {id, attempt, 0};
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        guarded_update(s,
                       "UPDATE jobs SET state = 'queued', lease_until_ms = "
                       "NULL WHERE id = ? AND attempts = ? AND state = "
                       "'running'",
                       bind_rel, &c, err);
    pthread_mutex_unlock(&s->mu);
    return rc;
}

enum srv_status srv_jobstore_reclaim(struct srv_jobstore *s, int64_t now_ms,
                                     bool all_running, int max_attempts, int *requeued,
                                     int *failed, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    int nq = 0, nf = 0;
    char reason[128];
    snprintf(reason, sizeof reason,
             "abandoned: the worker was lost %d times (limit of attempts reached)",
             max_attempts);
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    /* A job whose cancellation was requested is not worth resuming. */
    static const char *const sql[3] = {
        "UPDATE jobs SET state = 'cancelled', finished_ms = ?1, lease_until_ms = NULL "
        "WHERE state = 'running' AND cancel_requested = 1 AND (?2 OR lease_until_ms < "
        "?1)",
        "UPDATE jobs SET state = 'failed', finished_ms = ?1, lease_until_ms = NULL, "
        "error = ?4 WHERE state = 'running' AND (?2 OR lease_until_ms < ?1) "
        "AND attempts >= ?3",
        "UPDATE jobs SET state = 'queued', lease_until_ms = NULL "
        "WHERE state = 'running' AND (?2 OR lease_until_ms < ?1)"};
    for (int i = 0; i < 3; i++) {
        if ((rc = prep(s, sql[i], &st, err)) != SRV_OK)
            goto fail;
        sqlite3_bind_int64(st, 1, now_ms);
        sqlite3_bind_int(st, 2, all_running);
        if (i == 1) {
            sqlite3_bind_int(st, 3, max_attempts);
            bind_text(st, 4, reason);
        }
        if ((rc = step_done(s, st, err)) != SRV_OK)
            goto fail;
        if (i == 1)
            nf = sqlite3_changes(s->db);
        if (i == 2)
            nq = sqlite3_changes(s->db);
        sqlite3_finalize(st);
        st = NULL;
    }
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    if (rc == SRV_OK) {
        if (requeued)
            *requeued = nq;
        if (failed)
            *failed = nf;
    }
    return rc;
}

/* ---- token lifecycle (migrations/002_tokens.sql) ---- */

enum srv_status srv_jobstore_token_auth(struct srv_jobstore *s, const char *hash_hex,
                                        int64_t now_ms, int64_t *tenant,
                                        struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    int64_t id = 0, last = 0;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        prep(s,
             "SELECT t.id, coalesce(t.last_used_ms, 0) FROM token_secrets k "
             "JOIN tokens t ON t.id = k.token_id WHERE k.hash = ?1 "
             "AND t.revoked_ms IS NULL "
             "AND (k.expires_ms IS NULL OR k.expires_ms > ?2)",
             &st, err);
    if (rc != SRV_OK)
        goto done;
    bind_text(st, 1, hash_hex);
    sqlite3_bind_int64(st, 2, now_ms);
    int r = sqlite3_step(st);
    if (r == SQLITE_ROW) {
        id = sqlite3_column_int64(st, 0);
        last = sqlite3_column_int64(st, 1);
    } else if (r == SQLITE_DONE) {
        rc = srv_error_set(err, SRV_ENOTFOUND, "unknown token");
    } else {
        rc = db_fail(s, err, "token lookup");
    }
    sqlite3_finalize(st);
    st = NULL;
    if (rc == SRV_OK && now_ms - last >= 60000 &&
        prep(s, "UPDATE tokens SET last_used_ms = ?1 WHERE id = ?2", &st, NULL) ==
            SRV_OK) {
        /* Best effort: a busy database must not refuse the request. */
        sqlite3_bind_int64(st, 1, now_ms);
        sqlite3_bind_int64(st, 2, id);
        sqlite3_step(st);
    }
done:
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    if (rc == SRV_OK)
        *tenant = id;
    return rc;
}

enum srv_status srv_jobstore_token_list(struct srv_jobstore *s, int64_t now_ms,
                                        struct srv_token_rec **out, size_t *n,
                                        struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    struct srv_token_rec *a = NULL;
    size_t na = 0, cap = 0;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc =
        prep(s,
             "SELECT t.id, t.name, t.created_ms, coalesce(t.last_used_ms, 0), "
             "coalesce(t.revoked_ms, 0), "
             "(SELECT substr(k.hash, 1, 8) FROM token_secrets k WHERE k.token_id = t.id "
             " AND k.expires_ms IS NULL ORDER BY k.created_ms DESC LIMIT 1), "
             "(SELECT count(*) FROM token_secrets k WHERE k.token_id = t.id "
             " AND k.expires_ms > ?1) "
             "FROM tokens t ORDER BY t.id",
             &st, err);
    if (rc == SRV_OK)
        sqlite3_bind_int64(st, 1, now_ms);
    int r;
    while (rc == SRV_OK && (r = sqlite3_step(st)) == SQLITE_ROW) {
        if (na == cap) {
            cap = cap ? 2 * cap : 16;
            struct srv_token_rec *b = realloc(a, cap * sizeof *a);
            if (!b) {
                rc = srv_error_set(err, SRV_ENOMEM, "out of memory");
                break;
            }
            a = b;
        }
        struct srv_token_rec *t = &a[na++];
        memset(t, 0, sizeof *t);
        t->id = sqlite3_column_int64(st, 0);
        const unsigned char *nm = sqlite3_column_text(st, 1);
        snprintf(t->name, sizeof t->name, "%s", nm ? (const char *)nm : "");
        t->created_ms = sqlite3_column_int64(st, 2);
        t->last_used_ms = sqlite3_column_int64(st, 3);
        t->revoked_ms = sqlite3_column_int64(st, 4);
        const unsigned char *fp = sqlite3_column_text(st, 5);
        snprintf(t->fingerprint, sizeof t->fingerprint, "%s", fp ? (const char *)fp : "");
        t->old_secrets = sqlite3_column_int(st, 6);
    }
    if (rc == SRV_OK && r != SQLITE_DONE)
        rc = db_fail(s, err, "token list");
    sqlite3_finalize(st);
    pthread_mutex_unlock(&s->mu);
    if (rc != SRV_OK) {
        free(a);
        return rc;
    }
    *out = a;
    *n = na;
    return SRV_OK;
}

/* Caller holds s->mu inside a transaction: the live token named or
 * numbered `which`. */
static enum srv_status live_token(struct srv_jobstore *s, const char *which, bool by_id,
                                  int64_t *id, struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    enum srv_status rc =
        prep(s,
             by_id ? "SELECT id FROM tokens WHERE revoked_ms IS NULL AND id = ?1"
                   : "SELECT id FROM tokens WHERE revoked_ms IS NULL AND name = ?1",
             &st, err);
    if (rc != SRV_OK)
        return rc;
    if (by_id)
        sqlite3_bind_int64(st, 1, strtoll(which, NULL, 10));
    else
        bind_text(st, 1, which);
    int r = sqlite3_step(st);
    if (r == SQLITE_ROW)
        *id = sqlite3_column_int64(st, 0);
    else if (r == SQLITE_DONE)
        rc = srv_error_set(err, SRV_ENOTFOUND, "no live token %s", which);
    else
        rc = db_fail(s, err, "token lookup");
    sqlite3_finalize(st);
    return rc;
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

enum srv_status srv_jobstore_token_revoke(struct srv_jobstore *s, const char *which,
                                          int64_t now_ms, int64_t *id,
                                          struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    int64_t tid = 0;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK)
        goto fail;
    /* A name made of digits is looked up as a name when no id matches. */
    rc = SRV_ENOTFOUND;
    if (all_digits(which))
        rc = live_token(s, which, true, &tid, err);
    if (rc == SRV_ENOTFOUND)
        rc = live_token(s, which, false, &tid, err);
    if (rc != SRV_OK)
        goto fail;
    if ((rc = prep(s, "UPDATE tokens SET revoked_ms = ?1 WHERE id = ?2", &st, err)) !=
        SRV_OK)
        goto fail;
    sqlite3_bind_int64(st, 1, now_ms);
    sqlite3_bind_int64(st, 2, tid);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    if (rc == SRV_OK)
        *id = tid;
    return rc;
}

enum srv_status srv_jobstore_token_rotate(struct srv_jobstore *s, const char *name,
                                          const char *hash_hex, int64_t now_ms,
                                          int64_t grace_ms, int64_t *id,
                                          struct srv_error *err)
{
    sqlite3_stmt *st = NULL;
    int64_t tid = 0;
    pthread_mutex_lock(&s->mu);
    enum srv_status rc = begin(s, err);
    if (rc != SRV_OK || (rc = live_token(s, name, false, &tid, err)) != SRV_OK)
        goto fail;
    /* The current secret and any still in a grace period end at the new
     * deadline at the latest. */
    if ((rc = prep(s,
                   "UPDATE token_secrets SET expires_ms = ?1 WHERE token_id = ?2 AND "
                   "(expires_ms IS NULL OR expires_ms > ?1)",
                   &st, err)) != SRV_OK)
        goto fail;
    sqlite3_bind_int64(st, 1, now_ms + grace_ms);
    sqlite3_bind_int64(st, 2, tid);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    sqlite3_finalize(st);
    st = NULL;
    if ((rc =
             prep(s,
                  "INSERT INTO token_secrets(hash, token_id, created_ms) VALUES (?1, ?2, "
                  "?3)",
                  &st, err)) != SRV_OK)
        goto fail;
    bind_text(st, 1, hash_hex);
    sqlite3_bind_int64(st, 2, tid);
    sqlite3_bind_int64(st, 3, now_ms);
    if ((rc = step_done(s, st, err)) != SRV_OK)
        goto fail;
    rc = commit(s, err);
fail:
    sqlite3_finalize(st);
    if (rc != SRV_OK)
        rollback(s);
    pthread_mutex_unlock(&s->mu);
    if (rc == SRV_OK)
        *id = tid;
    return rc;
}
