/* Job store tests, one suite run on both backends: a real SQLite file in a
 * fresh temporary directory, then a real PostgreSQL 15 server that the test
 * starts itself (tests/pg/pgtmp.sh: initdb and pg_ctl in a temporary
 * directory, as an unprivileged user, on a free loopback port) with an
 * empty schema per test.  Migrations, tenants, idempotency, and the worker
 * protocol (claim order, leases, attempt guards, reclaim with bounded
 * attempts, progress history), the token lifecycle, fair claims across
 * tenants with priorities and quotas; on PostgreSQL also concurrent
 * claimers (SKIP LOCKED: every job claimed once, one tenant or two), concurrent
 * rotations of one token (one current secret) and concurrent first opens
 * (migrations applied once) and concurrent webhook senders (every event
 * claimed once); the webhook outbox on both (events entered by the final
 * state's trigger and by rate-limited progress, claim, lease, fenced
 * record, the attempts listed, tenant scope, deletion with the job).
 * Times are passed explicitly, so every lease
 * decision is deterministic.  The PostgreSQL half is skipped, saying so,
 * only when the server binaries are absent. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <libpq-fe.h>
#include <pthread.h>
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "jobstore.h"

/* The PostgreSQL URL of the half being run; NULL: SQLite. */
static const char *pg_url;

struct fx {
    char dir[256];
    char db[300]; /* the store's target: a file or pg_url */
    struct srv_jobstore *s;
    int64_t t1, t2; /* two tenants */
};

/* The highest migration's number, the same in both backends' trees
 * (numbers may have gaps: migration_files() counts them). */
#define SCHEMA_VERSION 6

static const char *migrations(void)
{
    const char *d = getenv("VOXTET_MIGRATIONS_DIR");
    return d ? d : "migrations";
}

/* The number of NNN_*.sql files of the SQLite tree (the PostgreSQL tree
 * has the same numbers). */
static long migration_files(void)
{
    char cmd[400];
    snprintf(cmd, sizeof cmd, "ls '%s' | grep -c '^[0-9][0-9]*_.*\\.sql$'", migrations());
    FILE *p = popen(cmd, "r");
    long n = -1;
    assert_non_null(p);
    assert_int_equal(fscanf(p, "%ld", &n), 1);
    pclose(p);
    return n;
}

/* Runs SQL on the test database (PostgreSQL half only). */
static void pg_exec(const char *sql)
{
    PGconn *c = PQconnectdb(pg_url);
    assert_int_equal(PQstatus(c), CONNECTION_OK);
    PGresult *r = PQexec(c, sql);
    if (PQresultStatus(r) != PGRES_COMMAND_OK && PQresultStatus(r) != PGRES_TUPLES_OK)
        fail_msg("%s: %s", sql, PQerrorMessage(c));
    PQclear(r);
    PQfinish(c);
}

static long pg_count(const char *sql)
{
    PGconn *c = PQconnectdb(pg_url);
    assert_int_equal(PQstatus(c), CONNECTION_OK);
    PGresult *r = PQexec(c, sql);
    assert_int_equal(PQresultStatus(r), PGRES_TUPLES_OK);
    long v = atol(PQgetvalue(r, 0, 0));
    PQclear(r);
    PQfinish(c);
    return v;
}

static int setup(void **state)
{
    struct fx *f = calloc(1, sizeof *f);
    strcpy(f->dir, "/tmp/vt-jobstore-XXXXXX");
    assert_non_null(mkdtemp(f->dir));
    if (pg_url) {
        pg_exec("SET client_min_messages = warning; DROP SCHEMA public CASCADE; CREATE "
                "SCHEMA public");
        snprintf(f->db, sizeof f->db, "%s", pg_url);
    } else {
        snprintf(f->db, sizeof f->db, "%s/t.db", f->dir);
    }
    struct srv_error err;
    assert_int_equal(srv_jobstore_open(&f->s, f->db, migrations(), &err), SRV_OK);
    assert_int_equal(srv_jobstore_token_add(f->s, "alice", "h1", 1, &f->t1, &err),
                     SRV_OK);
    assert_int_equal(srv_jobstore_token_add(f->s, "bob", "h2", 1, &f->t2, &err), SRV_OK);
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    struct fx *f = *state;
    char cmd[400];
    srv_jobstore_close(f->s);
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", f->dir);
    assert_int_equal(system(cmd), 0);
    free(f);
    return 0;
}

static void add_volume(struct fx *f, int64_t tenant, const char *id)
{
    struct srv_volume_rec v = {.tenant = tenant,
                               .dims = {24, 24, 24},
                               .spacing_mm = {1, 1, 2},
                               .datatype = 16,
                               .nifti_version = 1,
                               .bytes = 1000,
                               .gz = true,
                               .created_ms = 5};
    strcpy(v.id, id);
    strcpy(v.sha256, "ab");
    assert_int_equal(srv_jobstore_volume_insert(f->s, &v, NULL), SRV_OK);
}

static void add_job(struct fx *f, int64_t tenant, const char *id, const char *vol,
                    const char *key, const char *hash, bool expect_existed)
{
    struct srv_job_new n = {.id = id,
                            .tenant = tenant,
                            .volume_id = vol,
                            .params = "{\"telm\":5}",
                            .outputs = "[\"vtu\"]",
                            .idem_key = key,
                            .request_hash = hash,
                            .now_ms = 10};
    struct srv_job_rec j;
    bool existed;
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, NULL), SRV_OK);
    assert_int_equal(existed, expect_existed);
    assert_int_equal(j.state, SRV_JOB_QUEUED);
    srv_job_rec_cleanup(&j);
}

/* A job of the given priority; the creation's status is returned. */
static enum srv_status new_job(struct fx *f, int64_t tenant, const char *id,
                               const char *vol, int priority, int64_t now)
{
    struct srv_job_new n = {.id = id,
                            .tenant = tenant,
                            .volume_id = vol,
                            .params = "{}",
                            .outputs = "[\"vtu\"]",
                            .now_ms = now,
                            .priority = priority};
    struct srv_job_rec j;
    bool existed;
    enum srv_status st = srv_jobstore_job_create(f->s, &n, &j, &existed, NULL);
    if (st == SRV_OK) {
        assert_int_equal(j.priority, priority);
        srv_job_rec_cleanup(&j);
    }
    return st;
}

/* Claims at `now`: the id into out ("" when none). */
static void claim_id(struct fx *f, int64_t now, char out[37])
{
    struct srv_job_rec j;
    bool found = false;
    assert_int_equal(srv_jobstore_claim(f->s, now, 60000, &j, &found, NULL), SRV_OK);
    out[0] = '\0';
    if (found) {
        strcpy(out, j.id);
        assert_int_equal(j.state, SRV_JOB_RUNNING);
        srv_job_rec_cleanup(&j);
    }
}

static void finish_ok(struct fx *f, const char *id, int64_t now)
{
    assert_int_equal(srv_jobstore_finish(f->s, id, 1, SRV_JOB_SUCCEEDED, NULL, now, NULL),
                     SRV_OK);
}

static void test_migrations(void **state)
{
    struct fx *f = *state;
    struct srv_error err;
    assert_int_equal(srv_jobstore_version(f->s), SCHEMA_VERSION);
    /* Reopening applies nothing and keeps the data. */
    struct srv_jobstore *s2;
    assert_int_equal(srv_jobstore_open(&s2, f->db, migrations(), &err), SRV_OK);
    assert_int_equal(srv_jobstore_version(s2), SCHEMA_VERSION);
    int64_t n = 0;
    assert_int_equal(srv_jobstore_token_count(s2, NULL, &n, &err), SRV_OK);
    assert_int_equal(n, 2);
    assert_int_equal(srv_jobstore_token_count(s2, "bob", &n, &err), SRV_OK);
    assert_int_equal(n, 1);
    srv_jobstore_close(s2);
    /* A schema from the future is refused rather than guessed at. */
    if (pg_url) {
        pg_exec("INSERT INTO voxtet_schema(version, name) VALUES (99, '099_future.sql')");
        assert_int_equal(srv_jobstore_open(&s2, f->db, migrations(), &err), SRV_EDB);
        assert_non_null(strstr(err.msg, "newer"));
        pg_exec("DELETE FROM voxtet_schema WHERE version = 99");
        /* One row per migration file, each applied once. */
        assert_int_equal(pg_count("SELECT count(*) FROM voxtet_schema"),
                         migration_files());
        return;
    }
    sqlite3 *db;
    assert_int_equal(sqlite3_open(f->db, &db), SQLITE_OK);
    assert_int_equal(sqlite3_exec(db, "PRAGMA user_version = 99", NULL, NULL, NULL),
                     SQLITE_OK);
    sqlite3_close(db);
    assert_int_equal(srv_jobstore_open(&s2, f->db, migrations(), &err), SRV_EDB);
    assert_non_null(strstr(err.msg, "newer"));
    /* WAL mode is persistent in the file. */
    assert_int_equal(sqlite3_open(f->db, &db), SQLITE_OK);
    sqlite3_stmt *st;
    assert_int_equal(sqlite3_prepare_v2(db, "PRAGMA journal_mode", -1, &st, NULL),
                     SQLITE_OK);
    assert_int_equal(sqlite3_step(st), SQLITE_ROW);
    assert_string_equal((const char *)sqlite3_column_text(st, 0), "wal");
    sqlite3_finalize(st);
    char back[64];
    snprintf(back, sizeof back, "PRAGMA user_version = %d", SCHEMA_VERSION);
    sqlite3_exec(db, back, NULL, NULL, NULL);
    sqlite3_close(db);
}

static void test_tokens(void **state)
{
    struct fx *f = *state;
    int64_t t = 0;
    assert_int_equal(srv_jobstore_token_find(f->s, "h2", &t, NULL), SRV_OK);
    assert_int_equal(t, f->t2);
    assert_int_equal(srv_jobstore_token_find(f->s, "nope", &t, NULL), SRV_ENOTFOUND);
    /* Hashes are unique: the same hash cannot become a second tenant. */
    assert_int_equal(srv_jobstore_token_add(f->s, "eve", "h1", 1, &t, NULL), SRV_EDB);
}

static void expect_auth(struct fx *f, const char *hash, int64_t now, int64_t tenant)
{
    int64_t t = -1;
    if (tenant < 0) {
        assert_int_equal(srv_jobstore_token_auth(f->s, hash, now, &t, NULL),
                         SRV_ENOTFOUND);
        return;
    }
    assert_int_equal(srv_jobstore_token_auth(f->s, hash, now, &t, NULL), SRV_OK);
    assert_int_equal(t, tenant);
}

/* Row i of the token list as of now. */
static struct srv_token_rec token_row(struct fx *f, int64_t now, size_t i, size_t count)
{
    struct srv_token_rec *a = NULL, r;
    size_t n = 0;
    assert_int_equal(srv_jobstore_token_list(f->s, now, &a, &n, NULL), SRV_OK);
    assert_int_equal(n, count);
    assert_true(i < n);
    r = a[i];
    free(a);
    return r;
}

/* Authentication, last use, rotation with a grace period, revocation by
 * id or name, one live token per name (migrations/002_tokens.sql). */
static void test_token_lifecycle(void **state)
{
    struct fx *f = *state;
    int64_t t = 0;
    expect_auth(f, "h1", 1000, f->t1);
    expect_auth(f, "nope", 1000, -1);
    struct srv_token_rec r = token_row(f, 1000, 0, 2);
    assert_int_equal(r.id, f->t1);
    assert_string_equal(r.name, "alice");
    assert_string_equal(r.fingerprint, "h1");
    assert_int_equal(r.created_ms, 1);
    assert_int_equal(r.last_used_ms, 1000);
    assert_int_equal(r.revoked_ms, 0);
    assert_int_equal(r.old_secrets, 0);
    assert_int_equal(token_row(f, 1000, 1, 2).last_used_ms, 0); /* bob: never */
    /* The last use is written at most once a minute. */
    expect_auth(f, "h1", 60999, f->t1);
    assert_int_equal(token_row(f, 60999, 0, 2).last_used_ms, 1000);
    expect_auth(f, "h1", 61000, f->t1);
    assert_int_equal(token_row(f, 61000, 0, 2).last_used_ms, 61000);

    /* Rotation: the new secret at once, the old one for the grace period. */
    assert_int_equal(srv_jobstore_token_rotate(f->s, "alice", "abcdef0123456789", 100000,
                                               5000, &t, NULL),
                     SRV_OK);
    assert_int_equal(t, f->t1);
    r = token_row(f, 100000, 0, 2);
    assert_string_equal(r.fingerprint, "abcdef01");
    assert_int_equal(r.old_secrets, 1);
    expect_auth(f, "abcdef0123456789", 100000, f->t1);
    expect_auth(f, "h1", 104999, f->t1);
    expect_auth(f, "h1", 105000, -1);
    assert_int_equal(token_row(f, 105000, 0, 2).old_secrets, 0);
    /* No grace: the old secret is refused at once. */
    assert_int_equal(srv_jobstore_token_rotate(f->s, "alice", "x2", 200000, 0, &t, NULL),
                     SRV_OK);
    expect_auth(f, "abcdef0123456789", 200000, -1);
    expect_auth(f, "x2", 200000, f->t1);
    /* A later rotation shortens, never extends, an earlier grace period. */
    assert_int_equal(
        srv_jobstore_token_rotate(f->s, "alice", "x3", 300000, 1000000, &t, NULL),
        SRV_OK);
    assert_int_equal(srv_jobstore_token_rotate(f->s, "alice", "x4", 300001, 10, &t, NULL),
                     SRV_OK);
    expect_auth(f, "x2", 300010, f->t1);
    expect_auth(f, "x3", 300010, f->t1);
    expect_auth(f, "x2", 300011, -1);
    expect_auth(f, "x3", 300011, -1);
    expect_auth(f, "h1", 300000, -1); /* expired long ago: not revived */
    expect_auth(f, "x4", 300011, f->t1);
    assert_int_equal(srv_jobstore_token_rotate(f->s, "carol", "x5", 1, 0, &t, NULL),
                     SRV_ENOTFOUND);

    /* Revocation: by name (digits tried as an id first), then by id. */
    int64_t t42 = 0;
    assert_int_equal(srv_jobstore_token_add(f->s, "42", "h42", 400000, &t42, NULL),
                     SRV_OK);
    expect_auth(f, "h42", 400000, t42);
    assert_int_equal(srv_jobstore_token_revoke(f->s, "42", 400001, &t, NULL), SRV_OK);
    assert_int_equal(t, t42);
    expect_auth(f, "h42", 400001, -1);
    char id[32];
    snprintf(id, sizeof id, "%lld", (long long)f->t2);
    assert_int_equal(srv_jobstore_token_revoke(f->s, id, 400002, &t, NULL), SRV_OK);
    assert_int_equal(t, f->t2);
    expect_auth(f, "h2", 400002, -1);
    assert_int_equal(srv_jobstore_token_revoke(f->s, "bob", 400003, &t, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_token_revoke(f->s, id, 400003, &t, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_token_rotate(f->s, "bob", "x6", 400003, 0, &t, NULL),
                     SRV_ENOTFOUND);
    r = token_row(f, 400003, 1, 3);
    assert_string_equal(r.name, "bob");
    assert_int_equal(r.revoked_ms, 400002);
    assert_int_equal(token_row(f, 400003, 2, 3).revoked_ms, 400001);
    assert_int_equal(token_row(f, 400003, 0, 3).revoked_ms, 0);
    /* token_find keeps answering for the first secret, whatever happened. */
    assert_int_equal(srv_jobstore_token_find(f->s, "h2", &t, NULL), SRV_OK);
    assert_int_equal(t, f->t2);

    /* A name belongs to one live token: a revoked one frees it. */
    int64_t bob2 = 0;
    assert_int_equal(srv_jobstore_token_add(f->s, "bob", "h2b", 500000, &bob2, NULL),
                     SRV_OK);
    assert_true(bob2 != f->t2);
    expect_auth(f, "h2b", 500000, bob2);
    assert_int_equal(srv_jobstore_token_add(f->s, "alice", "h1b", 500000, &t, NULL),
                     SRV_EDB);
}

static void test_volumes_tenants_paging(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_volume(f, f->t1, "v2");
    add_volume(f, f->t1, "v3");
    add_volume(f, f->t2, "w1");
    struct srv_volume_rec v;
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v2", &v, NULL), SRV_OK);
    assert_int_equal(v.dims[2], 24);
    assert_true(v.spacing_mm[2] == 2.0);
    assert_true(v.gz);
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t2, "v2", &v, NULL), SRV_ENOTFOUND);
    struct srv_volume_rec *a;
    size_t n;
    assert_int_equal(srv_jobstore_volume_list(f->s, f->t1, 2, 0, &a, &n, NULL), SRV_OK);
    assert_int_equal(n, 2);
    assert_string_equal(a[0].id, "v3");
    assert_string_equal(a[1].id, "v2");
    int64_t cursor = a[1].seq;
    free(a);
    assert_int_equal(srv_jobstore_volume_list(f->s, f->t1, 2, cursor, &a, &n, NULL),
                     SRV_OK);
    assert_int_equal(n, 1);
    assert_string_equal(a[0].id, "v1");
    free(a);
    assert_int_equal(srv_jobstore_volume_delete(f->s, f->t2, "v1", NULL), SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_volume_delete(f->s, f->t1, "v1", NULL), SRV_OK);
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v1", &v, NULL), SRV_ENOTFOUND);
}

static void test_idempotency(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_volume(f, f->t2, "w1");
    add_job(f, f->t1, "j1", "v1", "k1", "hashA", false);
    add_job(f, f->t1, "j-other", "v1", "k1", "hashA", true); /* replay: same job */
    struct srv_job_new n = {.id = "j2",
                            .tenant = f->t1,
                            .volume_id = "v1",
                            .params = "{}",
                            .outputs = "[]",
                            .idem_key = "k1",
                            .request_hash = "hashB",
                            .now_ms = 11};
    struct srv_job_rec j;
    bool existed;
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, NULL),
                     SRV_EIDEMPOTENCY);
    /* Keys are per tenant: bob may use k1 for his own job. */
    add_job(f, f->t2, "j3", "w1", "k1", "hashB", false);
    /* Another tenant's volume does not exist for alice. */
    n.id = "j4";
    n.idem_key = NULL;
    n.volume_id = "w1";
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, NULL),
                     SRV_ENOTFOUND);
    struct srv_job_rec *a;
    size_t k;
    assert_int_equal(srv_jobstore_job_list(f->s, f->t1, -1, 10, 0, &a, &k, NULL), SRV_OK);
    assert_int_equal(k, 1);
    assert_string_equal(a[0].id, "j1");
    srv_job_rec_array_free(a, k);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t2, "j1", &j, NULL), SRV_ENOTFOUND);
}

static void test_claim_order_and_lease(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job(f, f->t1, "j1", "v1", NULL, NULL, false);
    add_job(f, f->t1, "j2", "v1", NULL, NULL, false);
    struct srv_job_rec j;
    bool found;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 30000, &j, &found, NULL), SRV_OK);
    assert_true(found);
    assert_string_equal(j.id, "j1"); /* oldest first */
    assert_int_equal(j.state, SRV_JOB_RUNNING);
    assert_int_equal(j.attempts, 1);
    assert_int_equal(j.lease_until_ms, 31000);
    assert_int_equal(j.started_ms, 1000);
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_claim(f->s, 1001, 30000, &j, &found, NULL), SRV_OK);
    assert_true(found);
    assert_string_equal(j.id, "j2");
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_claim(f->s, 1002, 30000, &j, &found, NULL), SRV_OK);
    assert_false(found);
    /* Heartbeat extends the lease; a reclaim before it ends does nothing. */
    bool cancel = true;
    assert_int_equal(srv_jobstore_heartbeat(f->s, "j1", 1, 60000, &cancel, NULL), SRV_OK);
    assert_false(cancel);
    int rq = -1, fl = -1;
    assert_int_equal(srv_jobstore_reclaim(f->s, 40000, false, 3, &rq, &fl, NULL), SRV_OK);
    assert_int_equal(rq, 1); /* only j2, whose lease ended at 31001 */
    assert_int_equal(fl, 0);
    assert_int_equal(srv_jobstore_job_get(f->s, -1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.state, SRV_JOB_RUNNING);
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_job_get(f->s, -1, "j2", &j, NULL), SRV_OK);
    assert_int_equal(j.state, SRV_JOB_QUEUED);
    assert_int_equal(j.attempts, 1);
    srv_job_rec_cleanup(&j);
    /* The volume cannot go while its jobs are alive. */
    assert_int_equal(srv_jobstore_volume_delete(f->s, f->t1, "v1", NULL), SRV_ECONFLICT);
    struct srv_volume_rec v;
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v1", &v, NULL), SRV_OK);
}

static void test_attempt_guard(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job(f, f->t1, "j1", "v1", NULL, NULL, false);
    struct srv_job_rec j;
    bool found, cancel;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 5000, &j, &found, NULL), SRV_OK);
    srv_job_rec_cleanup(&j);
    struct srv_progress p = {.progress = 0.25,
                             .stage = 0,
                             .nstages = 1,
                             .iteration = 1,
                             .phase = "smooth",
                             .stats = "{\"nv\":10}",
                             .now_ms = 1100};
    assert_int_equal(srv_jobstore_progress_add(f->s, "j1", 1, &p, NULL), SRV_OK);
    /* Worker 1 stalls; its lease expires and worker 2 takes attempt 2. */
    assert_int_equal(srv_jobstore_reclaim(f->s, 7000, false, 3, NULL, NULL, NULL),
                     SRV_OK);
    assert_int_equal(srv_jobstore_claim(f->s, 7001, 5000, &j, &found, NULL), SRV_OK);
    assert_true(found);
    assert_int_equal(j.attempts, 2);
    assert_int_equal(j.started_ms, 1000); /* first start is kept */
    srv_job_rec_cleanup(&j);
    /* Every write of the stale attempt is refused. */
    struct srv_error err;
    assert_int_equal(srv_jobstore_heartbeat(f->s, "j1", 1, 99999, &cancel, &err),
                     SRV_ESTALE);
    assert_int_equal(srv_jobstore_progress_add(f->s, "j1", 1, &p, NULL), SRV_ESTALE);
    assert_int_equal(srv_jobstore_finish(f->s, "j1", 1, SRV_JOB_FAILED, "x", 8000, NULL),
                     SRV_ESTALE);
    assert_int_equal(srv_jobstore_release(f->s, "j1", 1, NULL), SRV_ESTALE);
    /* The history restarted with attempt 2 (attempt 1's row is gone). */
    char **rows;
    size_t n;
    assert_int_equal(srv_jobstore_progress_list(f->s, f->t1, "j1", &rows, &n, NULL),
                     SRV_OK);
    assert_int_equal(n, 0);
    srv_strings_free(rows, n);
    /* Progress never decreases, rows keep their order. */
    p.progress = 0.5;
    p.stats = "{\"nv\":1}";
    assert_int_equal(srv_jobstore_progress_add(f->s, "j1", 2, &p, NULL), SRV_OK);
    p.progress = 0.3;
    p.stats = "{\"nv\":2}";
    p.phase = "refine";
    assert_int_equal(srv_jobstore_progress_add(f->s, "j1", 2, &p, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_true(j.progress == 0.5);
    assert_string_equal(j.phase, "refine");
    assert_string_equal(j.stats, "{\"nv\":2}");
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_progress_list(f->s, f->t1, "j1", &rows, &n, NULL),
                     SRV_OK);
    assert_int_equal(n, 2);
    assert_string_equal(rows[0], "{\"nv\":1}");
    assert_string_equal(rows[1], "{\"nv\":2}");
    srv_strings_free(rows, n);
    assert_int_equal(srv_jobstore_progress_list(f->s, f->t2, "j1", &rows, &n, NULL),
                     SRV_ENOTFOUND);
    /* The owner finishes. */
    assert_int_equal(
        srv_jobstore_finish(f->s, "j1", 2, SRV_JOB_SUCCEEDED, NULL, 9000, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.state, SRV_JOB_SUCCEEDED);
    assert_true(j.progress == 1.0);
    assert_int_equal(j.finished_ms, 9000);
    assert_int_equal(j.lease_until_ms, 0);
    srv_job_rec_cleanup(&j);
    /* A finished job is no longer anyone's to write. */
    assert_int_equal(srv_jobstore_finish(f->s, "j1", 2, SRV_JOB_FAILED, "x", 9500, NULL),
                     SRV_ESTALE);
    assert_int_equal(
        srv_jobstore_finish(f->s, "j1", 2, SRV_JOB_RUNNING, NULL, 9500, NULL),
        SRV_EINVAL);
}

static void test_reclaim_bounded(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job(f, f->t1, "j1", "v1", NULL, NULL, false);
    struct srv_job_rec j;
    bool found;
    int rq, fl;
    for (int attempt = 1; attempt <= 2; attempt++) {
        assert_int_equal(srv_jobstore_claim(f->s, 1000, 60000, &j, &found, NULL), SRV_OK);
        assert_true(found);
        assert_int_equal(j.attempts, attempt);
        srv_job_rec_cleanup(&j);
        /* Start-up reclaim: every running job, lease or not. */
        assert_int_equal(srv_jobstore_reclaim(f->s, 1001, true, 2, &rq, &fl, NULL),
                         SRV_OK);
        assert_int_equal(rq, attempt == 1 ? 1 : 0);
        assert_int_equal(fl, attempt == 1 ? 0 : 1);
    }
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.state, SRV_JOB_FAILED);
    assert_non_null(j.error);
    assert_non_null(strstr(j.error, "2 times"));
    srv_job_rec_cleanup(&j);
    int64_t c[SRV_JOB_NSTATES];
    assert_int_equal(srv_jobstore_counts(f->s, c, NULL), SRV_OK);
    assert_int_equal(c[SRV_JOB_FAILED], 1);
    assert_int_equal(c[SRV_JOB_QUEUED] + c[SRV_JOB_RUNNING], 0);
}

static void test_cancel_and_delete(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job(f, f->t1, "j1", "v1", NULL, NULL, false);
    add_job(f, f->t1, "j2", "v1", NULL, NULL, false);
    struct srv_job_rec j;
    bool found, cancel = false;
    enum srv_job_state st;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 60000, &j, &found, NULL), SRV_OK);
    srv_job_rec_cleanup(&j);
    /* Queued: cancelled at once, never claimed. */
    assert_int_equal(srv_jobstore_job_cancel(f->s, f->t1, "j2", 1100, &st, NULL), SRV_OK);
    assert_int_equal(st, SRV_JOB_CANCELLED);
    assert_int_equal(srv_jobstore_claim(f->s, 1200, 60000, &j, &found, NULL), SRV_OK);
    assert_false(found);
    /* Running: flagged; the heartbeat tells the worker. */
    assert_int_equal(srv_jobstore_job_cancel(f->s, f->t2, "j1", 1100, &st, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_job_cancel(f->s, f->t1, "j1", 1100, &st, NULL), SRV_OK);
    assert_int_equal(st, SRV_JOB_RUNNING);
    assert_int_equal(srv_jobstore_heartbeat(f->s, "j1", 1, 70000, &cancel, NULL), SRV_OK);
    assert_true(cancel);
    /* Deleting it under the worker makes the worker's next write stale. */
    assert_int_equal(srv_jobstore_job_delete(f->s, f->t2, "j1", NULL), SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_job_delete(f->s, f->t1, "j1", NULL), SRV_OK);
    assert_int_equal(srv_jobstore_heartbeat(f->s, "j1", 1, 70000, &cancel, NULL),
                     SRV_ESTALE);
    assert_int_equal(
        srv_jobstore_finish(f->s, "j1", 1, SRV_JOB_CANCELLED, NULL, 2000, NULL),
        SRV_ESTALE);
    /* Only a cancelled job remains: the volume may go now. */
    assert_int_equal(srv_jobstore_volume_delete(f->s, f->t1, "v1", NULL), SRV_OK);
}

static void test_release(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job(f, f->t1, "j1", "v1", NULL, NULL, false);
    struct srv_job_rec j;
    bool found;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 60000, &j, &found, NULL), SRV_OK);
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_release(f->s, "j1", 1, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_claim(f->s, 2000, 60000, &j, &found, NULL), SRV_OK);
    assert_true(found);
    assert_int_equal(j.attempts, 2);
    srv_job_rec_cleanup(&j);
}

/* ---- concurrency (PostgreSQL half) ---- */

#define NCLAIMERS 4
#define NJOBS 60

struct claimer {
    struct srv_jobstore *s;
    int got[NJOBS];
    int n;
    int errors;
};

static void *claim_loop(void *arg)
{
    struct claimer *c = arg;
    for (;;) {
        struct srv_job_rec j;
        bool found = false;
        if (srv_jobstore_claim(c->s, 1000, 60000, &j, &found, NULL) != SRV_OK) {
            c->errors++;
            continue;
        }
        if (!found)
            break;
        c->got[c->n++] = atoi(j.id + 1);
        srv_job_rec_cleanup(&j);
    }
    return NULL;
}

/* Four stores (as four nodes) claim 60 jobs at once: each job exactly once,
 * and the claims themselves never fail (SKIP LOCKED: no waiting, no
 * conflict to retry). */
static void concurrent_claims(struct fx *f, int ntenants)
{
    assert_non_null(pg_url);
    add_volume(f, f->t1, "v1");
    add_volume(f, f->t2, "v2");
    char id[16];
    for (int i = 0; i < NJOBS; i++) {
        snprintf(id, sizeof id, "j%d", i);
        if (i % ntenants)
            add_job(f, f->t2, id, "v2", NULL, NULL, false);
        else
            add_job(f, f->t1, id, "v1", NULL, NULL, false);
    }
    struct claimer c[NCLAIMERS];
    pthread_t th[NCLAIMERS];
    memset(c, 0, sizeof c);
    for (int k = 0; k < NCLAIMERS; k++) {
        assert_int_equal(srv_jobstore_open(&c[k].s, f->db, migrations(), NULL), SRV_OK);
        assert_int_equal(pthread_create(&th[k], NULL, claim_loop, &c[k]), 0);
    }
    int seen[NJOBS] = {0}, total = 0;
    for (int k = 0; k < NCLAIMERS; k++) {
        pthread_join(th[k], NULL);
        assert_int_equal(c[k].errors, 0);
        for (int i = 0; i < c[k].n; i++)
            seen[c[k].got[i]]++;
        total += c[k].n;
        srv_jobstore_close(c[k].s);
    }
    assert_int_equal(total, NJOBS);
    for (int i = 0; i < NJOBS; i++)
        assert_int_equal(seen[i], 1);
    int64_t counts[SRV_JOB_NSTATES];
    assert_int_equal(srv_jobstore_counts(f->s, counts, NULL), SRV_OK);
    assert_int_equal(counts[SRV_JOB_RUNNING], NJOBS);
}

static void test_concurrent_claims(void **state)
{
    concurrent_claims(*state, 1);
}

/* The same with the jobs of two tenants: the fair order's lateral pick
 * skips the rows other claimers hold, token by token. */
static void test_concurrent_fair_claims(void **state)
{
    concurrent_claims(*state, 2);
}

struct limited {
    pthread_barrier_t *go;
    struct srv_jobstore *s;
    bool found;
    int errors;
    char id[40];
};

static void *claim_once(void *arg)
{
    struct limited *l = arg;
    struct srv_job_rec j;
    l->found = false;
    pthread_barrier_wait(l->go);
    if (srv_jobstore_claim(l->s, 1000, 60000, &j, &l->found, NULL) != SRV_OK)
        l->errors++;
    else if (l->found) {
        snprintf(l->id, sizeof l->id, "%s", j.id);
        srv_job_rec_cleanup(&j);
    }
    return NULL;
}

/* Four stores (as four nodes) claim at the same moment, round after round,
 * for a token that may run 2 jobs and has 16 queued: each round exactly 2
 * claims succeed, however the claims interleave (two claims that start
 * together must not both take the last place). */
static void test_concurrent_running_limit(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va");
    struct srv_token_limits lim = {SRV_LIMIT_KEEP, {2, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}};
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &lim, NULL, NULL),
                     SRV_OK);
    char id[16];
    for (int i = 0; i < 16; i++) {
        snprintf(id, sizeof id, "j%d", i);
        assert_int_equal(new_job(f, f->t1, id, "va", SRV_PRIORITY_NORMAL, 10 + i),
                         SRV_OK);
    }
    pthread_barrier_t go;
    pthread_barrier_init(&go, NULL, NCLAIMERS);
    struct limited l[NCLAIMERS];
    memset(l, 0, sizeof l);
    for (int k = 0; k < NCLAIMERS; k++) {
        l[k].go = &go;
        assert_int_equal(srv_jobstore_open(&l[k].s, f->db, migrations(), NULL), SRV_OK);
    }
    for (int round = 0; round < 8; round++) {
        pthread_t th[NCLAIMERS];
        for (int k = 0; k < NCLAIMERS; k++)
            assert_int_equal(pthread_create(&th[k], NULL, claim_once, &l[k]), 0);
        int got = 0;
        for (int k = 0; k < NCLAIMERS; k++) {
            pthread_join(th[k], NULL);
            assert_int_equal(l[k].errors, 0);
            got += l[k].found;
        }
        assert_int_equal(got, 2);
        struct srv_usage u;
        assert_int_equal(srv_jobstore_usage(f->s, f->t1, &u, NULL), SRV_OK);
        assert_int_equal(u.running, 2);
        for (int k = 0; k < NCLAIMERS; k++)
            if (l[k].found)
                finish_ok(f, l[k].id, 2000 + round);
    }
    for (int k = 0; k < NCLAIMERS; k++)
        srv_jobstore_close(l[k].s);
    pthread_barrier_destroy(&go);
}

#define NROUNDS 10

struct rotator {
    pthread_barrier_t *go;
    struct srv_jobstore *s;
    int k, round, errors;
};

static void *rotate_one(void *arg)
{
    struct rotator *r = arg;
    char hash[32];
    int64_t id;
    snprintf(hash, sizeof hash, "r%d-%d", r->k, r->round);
    pthread_barrier_wait(r->go);
    if (srv_jobstore_token_rotate(r->s, "alice", hash, 1000 + r->round, 0, &id, NULL) !=
        SRV_OK)
        r->errors++;
    return NULL;
}

/* Four stores (as four nodes) rotate one token at the same moment, ten
 * times: every rotation succeeds and after each round the token has
 * exactly one current secret (the rotation locks the live token's row, so
 * the rotations of a round run one after the other). */
static void test_concurrent_rotations(void **state)
{
    struct fx *f = *state;
    assert_non_null(pg_url);
    pthread_barrier_t go;
    pthread_barrier_init(&go, NULL, NCLAIMERS);
    struct rotator r[NCLAIMERS];
    pthread_t th[NCLAIMERS];
    for (int k = 0; k < NCLAIMERS; k++) {
        r[k] = (struct rotator){&go, NULL, k, 0, 0};
        assert_int_equal(srv_jobstore_open(&r[k].s, f->db, migrations(), NULL), SRV_OK);
    }
    char current[160];
    snprintf(current, sizeof current,
             "SELECT count(*) FROM token_secrets WHERE token_id = %lld AND expires_ms IS "
             "NULL",
             (long long)f->t1);
    for (int round = 0; round < NROUNDS; round++) {
        for (int k = 0; k < NCLAIMERS; k++) {
            r[k].round = round;
            assert_int_equal(pthread_create(&th[k], NULL, rotate_one, &r[k]), 0);
        }
        for (int k = 0; k < NCLAIMERS; k++) {
            pthread_join(th[k], NULL);
            assert_int_equal(r[k].errors, 0);
        }
        assert_int_equal(pg_count(current), 1);
    }
    for (int k = 0; k < NCLAIMERS; k++)
        srv_jobstore_close(r[k].s);
    pthread_barrier_destroy(&go);
    char all[160];
    snprintf(all, sizeof all, "SELECT count(*) FROM token_secrets WHERE token_id = %lld",
             (long long)f->t1);
    assert_int_equal(pg_count(all), 1 + NCLAIMERS * NROUNDS);
}

struct opener {
    pthread_barrier_t *go;
    struct srv_jobstore *s;
    enum srv_status rc;
};

static void *open_one(void *arg)
{
    struct opener *o = arg;
    pthread_barrier_wait(o->go);
    o->rc = srv_jobstore_open(&o->s, pg_url, migrations(), NULL);
    return NULL;
}

/* Four first opens at the same moment on an empty database: all succeed,
 * every migration applied exactly once in total (the advisory lock). */
static void test_concurrent_migrations(void **state)
{
    (void)state;
    assert_non_null(pg_url);
    pg_exec("SET client_min_messages = warning; DROP SCHEMA public CASCADE; CREATE "
            "SCHEMA public");
    pthread_barrier_t go;
    pthread_barrier_init(&go, NULL, NCLAIMERS);
    struct opener o[NCLAIMERS];
    pthread_t th[NCLAIMERS];
    for (int k = 0; k < NCLAIMERS; k++) {
        o[k] = (struct opener){&go, NULL, SRV_EDB};
        assert_int_equal(pthread_create(&th[k], NULL, open_one, &o[k]), 0);
    }
    int applied = 0;
    for (int k = 0; k < NCLAIMERS; k++) {
        pthread_join(th[k], NULL);
        assert_int_equal(o[k].rc, SRV_OK);
        assert_int_equal(srv_jobstore_version(o[k].s), SCHEMA_VERSION);
        applied += srv_jobstore_migrations_applied(o[k].s);
        srv_jobstore_close(o[k].s);
    }
    pthread_barrier_destroy(&go);
    assert_int_equal(applied, migration_files());
    assert_int_equal(pg_count("SELECT count(*) FROM voxtet_schema"), migration_files());
}

/* Nodes register and are listed (PostgreSQL); SQLite lists only itself. */
/* A volume v of tenant with the caller's external_id and labels ("" for
 * none); SRV_OK or what the insert says. */
static enum srv_status add_volume_meta(struct fx *f, int64_t tenant, const char *id,
                                       const char *ext, const char *labels,
                                       int64_t created)
{
    struct srv_volume_rec v = {.tenant = tenant,
                               .dims = {8, 8, 8},
                               .spacing_mm = {1, 1, 1},
                               .datatype = 16,
                               .nifti_version = 1,
                               .bytes = 10,
                               .created_ms = created};
    snprintf(v.id, sizeof v.id, "%s", id);
    strcpy(v.sha256, "cd");
    snprintf(v.external_id, sizeof v.external_id, "%s", ext);
    snprintf(v.labels, sizeof v.labels, "%s", labels);
    struct srv_error err = {SRV_OK, ""};
    enum srv_status st = srv_jobstore_volume_insert(f->s, &v, &err);
    if (st != SRV_OK && st != SRV_ECONFLICT)
        print_error("volume insert: %s\n", err.msg);
    return st;
}

static enum srv_status add_job_meta(struct fx *f, int64_t tenant, const char *id,
                                    const char *vol, const char *ext, const char *labels,
                                    int64_t retain_ms)
{
    struct srv_job_new n = {.id = id,
                            .tenant = tenant,
                            .volume_id = vol,
                            .params = "{}",
                            .outputs = "[\"vtu\"]",
                            .now_ms = 10,
                            .external_id = ext,
                            .labels = labels,
                            .retain_ms = retain_ms};
    struct srv_job_rec j;
    bool existed;
    enum srv_status st = srv_jobstore_job_create(f->s, &n, &j, &existed, NULL);
    if (st == SRV_OK)
        srv_job_rec_cleanup(&j);
    return st;
}

/* The ids a job filter finds, newest first, space-separated. */
static void find_jobs(struct fx *f, const struct srv_list_filter *flt, char *out,
                      size_t cap)
{
    struct srv_job_rec *a = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_job_find(f->s, flt, &a, &n, NULL), SRV_OK);
    out[0] = '\0';
    for (size_t i = 0; i < n; i++)
        snprintf(out + strlen(out), cap - strlen(out), "%s%s", i ? " " : "", a[i].id);
    srv_job_rec_array_free(a, n);
}

static void find_volumes(struct fx *f, const struct srv_list_filter *flt, char *out,
                         size_t cap)
{
    struct srv_volume_rec *a = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_volume_find(f->s, flt, &a, &n, NULL), SRV_OK);
    out[0] = '\0';
    for (size_t i = 0; i < n; i++)
        snprintf(out + strlen(out), cap - strlen(out), "%s%s", i ? " " : "", a[i].id);
    free(a);
}

static void test_external_ids_and_labels(void **state)
{
    struct fx *f = *state;
    char got[256];
    /* external_id: unique per tenant and per kind, free in another tenant */
    assert_int_equal(add_volume_meta(f, f->t1, "v1", "ACC-1", "{\"site\":\"a\"}", 5),
                     SRV_OK);
    assert_int_equal(add_volume_meta(f, f->t1, "v2", "ACC-1", "", 6), SRV_ECONFLICT);
    assert_int_equal(add_volume_meta(f, f->t2, "v2", "ACC-1", "", 6), SRV_OK);
    assert_int_equal(add_volume_meta(f, f->t1, "v3", "", "{\"site\":\"b\"}", 7), SRV_OK);
    struct srv_volume_rec v;
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v1", &v, NULL), SRV_OK);
    assert_string_equal(v.external_id, "ACC-1");
    assert_string_equal(v.labels, "{\"site\":\"a\"}");
    assert_int_equal(v.expires_ms, 0); /* no retention set: kept */
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v3", &v, NULL), SRV_OK);
    assert_string_equal(v.external_id, "");
    struct srv_list_filter vf = {.tenant = f->t1, .state = -1, .limit = 10};
    find_volumes(f, &vf, got, sizeof got);
    assert_string_equal(got, "v3 v1");
    vf.external_id = "ACC-1";
    find_volumes(f, &vf, got, sizeof got);
    assert_string_equal(got, "v1");
    vf.external_id = NULL;
    vf.labels = "{\"site\":\"b\"}";
    find_volumes(f, &vf, got, sizeof got);
    assert_string_equal(got, "v3");
    vf.tenant = f->t2; /* another tenant's labels are not seen */
    find_volumes(f, &vf, got, sizeof got);
    assert_string_equal(got, "");

    /* jobs: external_id conflicts (the volume's id does not count), filters */
    const char *l1 = "{\"a\":\"1\",\"b\":\"x:y z\"}", *l2 = "{\"a\":\"1\"}";
    assert_int_equal(add_job_meta(f, f->t1, "j1", "v1", "ACC-1", l1, 0), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t1, "j2", "v1", "ACC-1", NULL, 0), SRV_ECONFLICT);
    assert_int_equal(add_job_meta(f, f->t1, "j2", "v3", "ACC-2", l2, 0), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t1, "j3", "v1", NULL, NULL, 0), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t2, "j4", "v2", "ACC-1", l1, 0), SRV_OK);
    struct srv_job_rec j;
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_string_equal(j.external_id, "ACC-1");
    assert_non_null(strstr(j.labels, "\"x:y z\""));
    assert_int_equal(j.expires_ms, 0);
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j3", &j, NULL), SRV_OK);
    assert_null(j.external_id);
    assert_null(j.labels);
    srv_job_rec_cleanup(&j);
    struct srv_list_filter jf = {.tenant = f->t1, .state = -1, .limit = 10};
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j3 j2 j1");
    jf.labels = l2; /* a:1, which j1 and j2 have */
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j2 j1");
    jf.labels = "{\"a\":\"1\",\"b\":\"x:y z\"}"; /* both labels: AND */
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j1");
    jf.labels = "{\"a\":\"2\"}";
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "");
    jf.labels = NULL;
    jf.volume_id = "v1";
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j3 j1");
    jf.external_id = "ACC-1"; /* and volume_id */
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j1");
    jf.volume_id = NULL;
    jf.external_id = NULL;
    jf.state = SRV_JOB_QUEUED;
    jf.limit = 1; /* paging with a filter: the next page starts below the last seq */
    jf.labels = l2;
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j2");
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j2", &j, NULL), SRV_OK);
    jf.before = j.seq;
    srv_job_rec_cleanup(&j);
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "j1");
    jf.state = SRV_JOB_SUCCEEDED;
    find_jobs(f, &jf, got, sizeof got);
    assert_string_equal(got, "");
    /* a key with dots, a value with quotes, a backslash and UTF-8 */
    const char *odd = "{\"study.arm\":\"a\\\"b\\\\ \u00e9\"}";
    assert_int_equal(add_job_meta(f, f->t1, "j5", "v3", NULL, odd, 0), SRV_OK);
    struct srv_list_filter of = {
        .tenant = f->t1, .state = -1, .limit = 10, .labels = odd};
    find_jobs(f, &of, got, sizeof got);
    assert_string_equal(got, "j5");
    of.labels = "{\"study.arm\":\"a\\\"b\"}";
    find_jobs(f, &of, got, sizeof got);
    assert_string_equal(got, "");
    of.labels = "{\"study\":\"a\"}"; /* not a path into the value */
    find_jobs(f, &of, got, sizeof got);
    assert_string_equal(got, "");
}

/* Claims the oldest queued job and finishes it at t as succeeded. */
static void run_one(struct fx *f, const char *want, int64_t t)
{
    struct srv_job_rec j;
    bool found = false;
    assert_int_equal(srv_jobstore_claim(f->s, t, 60000, &j, &found, NULL), SRV_OK);
    assert_true(found);
    assert_string_equal(j.id, want);
    assert_int_equal(
        srv_jobstore_finish(f->s, j.id, j.attempts, SRV_JOB_SUCCEEDED, NULL, t, NULL),
        SRV_OK);
    srv_job_rec_cleanup(&j);
}

static void test_retention_sweep(void **state)
{
    struct fx *f = *state;
    int nj = -1, nv = -1;
    srv_jobstore_set_retention(f->s, 1000);
    assert_int_equal(add_volume_meta(f, f->t1, "v1", "", "", 100), SRV_OK);
    assert_int_equal(add_volume_meta(f, f->t1, "v2", "", "", 100), SRV_OK);
    struct srv_volume_rec v;
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v1", &v, NULL), SRV_OK);
    assert_int_equal(v.expires_ms, 1100);
    /* j1: the store's retention; j2: its own (5 s); j3: kept for ever (< 0) */
    assert_int_equal(add_job_meta(f, f->t1, "j1", "v1", NULL, NULL, 0), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t1, "j2", "v1", NULL, NULL, 5000), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t1, "j3", "v2", NULL, NULL, -1), SRV_OK);
    struct srv_job_rec j;
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.retain_ms, 1000);
    assert_int_equal(j.expires_ms, 0); /* not finished: no date yet */
    srv_job_rec_cleanup(&j);
    run_one(f, "j1", 2000);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.expires_ms, 3000);
    srv_job_rec_cleanup(&j);
    /* t = 2500: nothing expired but the volumes, which queued jobs use */
    assert_int_equal(srv_jobstore_sweep(f->s, 2500, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj + nv, 0);
    /* t = 3000: j1 goes; v1 stays (j2 is queued on it), v2 too (j3) */
    assert_int_equal(srv_jobstore_sweep(f->s, 3000, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj, 1);
    assert_int_equal(nv, 0);
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j1", &j, NULL), SRV_ENOTFOUND);
    int64_t when = 0;
    assert_int_equal(srv_jobstore_expired_get(f->s, f->t1, "j1", false, &when, NULL),
                     SRV_OK);
    assert_int_equal(when, 3000);
    assert_int_equal(srv_jobstore_expired_get(f->s, f->t2, "j1", false, &when, NULL),
                     SRV_ENOTFOUND); /* tenants stay apart */
    assert_int_equal(srv_jobstore_expired_get(f->s, f->t1, "j1", true, &when, NULL),
                     SRV_ENOTFOUND); /* a job is not a volume */
    assert_int_equal(srv_jobstore_expired_get(f->s, f->t1, "j2", false, &when, NULL),
                     SRV_ENOTFOUND);
    /* j2 runs (v1 still in use), then finishes: v1 unused, swept at once;
     * j2 itself 5 s after finishing */
    struct srv_job_rec r;
    bool found = false;
    assert_int_equal(srv_jobstore_claim(f->s, 4000, 60000, &r, &found, NULL), SRV_OK);
    assert_string_equal(r.id, "j2");
    assert_int_equal(srv_jobstore_sweep(f->s, 4100, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj + nv, 0);
    assert_int_equal(
        srv_jobstore_finish(f->s, "j2", r.attempts, SRV_JOB_SUCCEEDED, NULL, 4200, NULL),
        SRV_OK);
    srv_job_rec_cleanup(&r);
    assert_int_equal(srv_jobstore_sweep(f->s, 4300, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj, 0);
    assert_int_equal(nv, 1);
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "v1", &v, NULL), SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_expired_get(f->s, f->t1, "v1", true, &when, NULL),
                     SRV_OK);
    assert_int_equal(when, 4300);
    assert_int_equal(srv_jobstore_sweep(f->s, 9199, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj, 0);
    assert_int_equal(srv_jobstore_sweep(f->s, 9200, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj, 1);
    /* j3 is kept: finished, swept far in the future, still there */
    run_one(f, "j3", 10000);
    assert_int_equal(srv_jobstore_sweep(f->s, INT64_C(1) << 50, 10, &nj, &nv, NULL),
                     SRV_OK);
    assert_int_equal(nj, 0);
    assert_int_equal(nv, 1); /* v2, unused now */
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "j3", &j, NULL), SRV_OK);
    assert_int_equal(j.expires_ms, 0);
    srv_job_rec_cleanup(&j);
    /* the files to remove: j1, v1, j2, v2 in deletion order, each until done */
    struct srv_expired_rec *a = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_expired_pending(f->s, 10, &a, &n, NULL), SRV_OK);
    assert_int_equal(n, 4);
    assert_string_equal(a[0].id, "j1");
    assert_false(a[0].volume);
    assert_string_equal(a[1].id, "v1");
    assert_true(a[1].volume);
    assert_int_equal(a[1].tenant, f->t1);
    free(a);
    assert_int_equal(srv_jobstore_expired_done(f->s, "j1", 20000, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_expired_done(f->s, "j1", 20001, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_expired_pending(f->s, 2, &a, &n, NULL), SRV_OK);
    assert_int_equal(n, 2);
    assert_string_equal(a[0].id, "v1");
    free(a);
    /* a deleted job's external_id is free again */
    assert_int_equal(add_volume_meta(f, f->t1, "v9", "", "", 100000), SRV_OK);
    assert_int_equal(add_job_meta(f, f->t1, "j9", "v9", "GONE-1", NULL, 10), SRV_OK);
    run_one(f, "j9", 100000);
    assert_int_equal(srv_jobstore_sweep(f->s, 100010, 10, &nj, &nv, NULL), SRV_OK);
    assert_int_equal(nj, 1);
    assert_int_equal(add_job_meta(f, f->t1, "j10", "v9", "GONE-1", NULL, 0), SRV_OK);
}

#define NSWEEPERS 4
#define NEXPIRED 60

struct sweeper_arg {
    struct srv_jobstore *s;
    int jobs, volumes, errors;
};

static void *sweep_loop(void *p)
{
    struct sweeper_arg *c = p;
    for (int round = 0; round < 40; round++) {
        int nj = 0, nv = 0;
        if (srv_jobstore_sweep(c->s, 1000000, 7, &nj, &nv, NULL) != SRV_OK)
            c->errors++;
        c->jobs += nj;
        c->volumes += nv;
    }
    return NULL;
}

/* Several nodes sweeping at once: every expired row deleted and recorded
 * once. */
static void test_concurrent_sweeps(void **state)
{
    struct fx *f = *state;
    assert_non_null(pg_url);
    srv_jobstore_set_retention(f->s, 10);
    char id[16];
    for (int i = 0; i < NEXPIRED; i++) {
        snprintf(id, sizeof id, "v%d", i);
        assert_int_equal(add_volume_meta(f, f->t1, id, "", "", 100), SRV_OK);
    }
    assert_int_equal(add_job_meta(f, f->t1, "j0", "v0", NULL, NULL, 0), SRV_OK);
    run_one(f, "j0", 200);
    struct sweeper_arg c[NSWEEPERS];
    pthread_t th[NSWEEPERS];
    memset(c, 0, sizeof c);
    for (int k = 0; k < NSWEEPERS; k++) {
        assert_int_equal(srv_jobstore_open(&c[k].s, f->db, migrations(), NULL), SRV_OK);
        assert_int_equal(pthread_create(&th[k], NULL, sweep_loop, &c[k]), 0);
    }
    int jobs = 0, volumes = 0;
    for (int k = 0; k < NSWEEPERS; k++) {
        pthread_join(th[k], NULL);
        assert_int_equal(c[k].errors, 0);
        jobs += c[k].jobs;
        volumes += c[k].volumes;
        srv_jobstore_close(c[k].s);
    }
    assert_int_equal(jobs, 1);
    assert_int_equal(volumes, NEXPIRED);
    assert_int_equal(pg_count("SELECT count(*) FROM expired"), NEXPIRED + 1);
    assert_int_equal(pg_count("SELECT count(*) FROM volumes"), 0);
}

static void test_nodes(void **state)
{
    struct fx *f = *state;
    struct srv_node_rec a = {.id = "node-a",
                             .host = "h1",
                             .pid = 10,
                             .listen = "l:1",
                             .started_ms = 100,
                             .last_seen_ms = 100};
    struct srv_node_rec b = a;
    strcpy(b.id, "node-b");
    b.started_ms = b.last_seen_ms = 200;
    assert_int_equal(srv_jobstore_node_register(f->s, &a, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_node_register(f->s, &b, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_node_seen(f->s, "node-b", 300, 2, NULL), SRV_OK);
    struct srv_node_rec *l = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_node_list(f->s, &l, &n, NULL), SRV_OK);
    if (pg_url) {
        assert_int_equal(n, 2);
        assert_string_equal(l[0].id, "node-a");
        assert_string_equal(l[1].id, "node-b");
        assert_int_equal(l[1].last_seen_ms, 300);
        assert_int_equal(l[1].running, 2);
        assert_int_equal(srv_jobstore_node_seen(f->s, "nope", 300, 0, NULL),
                         SRV_ENOTFOUND);
    } else {
        assert_int_equal(n, 1);
        assert_string_equal(l[0].id, "node-b");
        assert_int_equal(l[0].last_seen_ms, 300);
    }
    free(l);
    /* The admin flag of tokens. */
    bool admin = true;
    assert_int_equal(srv_jobstore_token_admin(f->s, f->t1, &admin, NULL), SRV_OK);
    assert_false(admin);
    assert_int_equal(srv_jobstore_token_set_admin(f->s, f->t1, true, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_token_admin(f->s, f->t1, &admin, NULL), SRV_OK);
    assert_true(admin);
    assert_int_equal(srv_jobstore_token_admin(f->s, f->t2, &admin, NULL), SRV_OK);
    assert_false(admin);
    assert_int_equal(srv_jobstore_token_set_admin(f->s, 9999, true, NULL), SRV_ENOTFOUND);
}

/* One worker (each job finished before the next claim): alice queued 4
 * jobs before bob queued 2, and the claims alternate between them (fewest
 * running, then the least recently served) instead of draining alice's
 * first; with jobs running, the token with fewer running ones goes first,
 * weighted by share. */
static void test_fair_claim(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va");
    add_volume(f, f->t2, "vb");
    const char *a[] = {"a1", "a2", "a3", "a4"}, *b[] = {"b1", "b2"};
    for (int i = 0; i < 4; i++)
        assert_int_equal(new_job(f, f->t1, a[i], "va", SRV_PRIORITY_NORMAL, 10 + i),
                         SRV_OK);
    for (int i = 0; i < 2; i++)
        assert_int_equal(new_job(f, f->t2, b[i], "vb", SRV_PRIORITY_NORMAL, 20 + i),
                         SRV_OK);
    const char *want[] = {"a1", "b1", "a2", "b2", "a3", "a4"};
    char got[37];
    for (int i = 0; i < 6; i++) {
        claim_id(f, 1000 + i, got);
        assert_string_equal(got, want[i]);
        finish_ok(f, got, 1000 + i);
    }
    claim_id(f, 2000, got);
    assert_string_equal(got, "");
    /* Jobs left running (several workers): the token with fewer running
     * goes first; with share 3, alice's running jobs weigh a third. */
    for (int i = 0; i < 4; i++) {
        char id[16];
        snprintf(id, sizeof id, "c%d", i);
        assert_int_equal(new_job(f, f->t1, id, "va", SRV_PRIORITY_NORMAL, 30 + i),
                         SRV_OK);
        snprintf(id, sizeof id, "d%d", i);
        assert_int_equal(new_job(f, f->t2, id, "vb", SRV_PRIORITY_NORMAL, 40 + i),
                         SRV_OK);
    }
    claim_id(f, 3000, got); /* both 0 running; bob's latest start is older */
    assert_string_equal(got, "d0");
    claim_id(f, 3001, got); /* alice 0 running, bob 1 */
    assert_string_equal(got, "c0");
    claim_id(f, 3002, got); /* 1 and 1; bob served before alice */
    assert_string_equal(got, "d1");
    claim_id(f, 3003, got); /* alice 1, bob 2 */
    assert_string_equal(got, "c1");
    struct srv_token_limits l = {3, {SRV_LIMIT_KEEP, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}},
                            out;
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, &out, NULL),
                     SRV_OK);
    assert_int_equal(out.share, 3);
    assert_int_equal(out.own.max_running, SRV_LIMIT_DEFAULT);
    claim_id(f, 3004, got); /* alice 2/3, bob 2/1 */
    assert_string_equal(got, "c2");
    claim_id(f, 3005, got); /* alice 3/3 = 1 < bob 2 */
    assert_string_equal(got, "c3");
    claim_id(f, 3006, got); /* alice has none left */
    assert_string_equal(got, "d2");
}

/* Inside a tenant: high before normal before low, then creation order;
 * a priority never jumps another tenant's turn. */
static void test_priority(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va");
    add_volume(f, f->t2, "vb");
    assert_int_equal(new_job(f, f->t1, "low1", "va", SRV_PRIORITY_LOW, 10), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "norm1", "va", SRV_PRIORITY_NORMAL, 11), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "high1", "va", SRV_PRIORITY_HIGH, 12), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "norm2", "va", SRV_PRIORITY_NORMAL, 13), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "high2", "va", SRV_PRIORITY_HIGH, 14), SRV_OK);
    assert_int_equal(new_job(f, f->t2, "blow", "vb", SRV_PRIORITY_LOW, 15), SRV_OK);
    const char *want[] = {"high1", "blow", "high2", "norm1", "norm2", "low1"};
    char got[37];
    for (int i = 0; i < 6; i++) {
        claim_id(f, 1000 + i, got);
        assert_string_equal(got, want[i]);
        finish_ok(f, got, 1000 + i);
    }
    struct srv_job_rec j;
    assert_int_equal(srv_jobstore_job_get(f->s, f->t1, "high1", &j, NULL), SRV_OK);
    assert_int_equal(j.priority, SRV_PRIORITY_HIGH);
    srv_job_rec_cleanup(&j);
    assert_string_equal(srv_priority_name(SRV_PRIORITY_LOW), "low");
    assert_int_equal(srv_priority_parse("high"), SRV_PRIORITY_HIGH);
    assert_int_equal(srv_priority_parse("urgent"), -2);
}

/* A tenant at its running limit is passed over (its jobs wait, the other
 * tenant's run, and the queue reads as empty while it is the only one);
 * a finished job makes room.  The daemon's default applies to a token
 * without its own limit; a token's 0 is unlimited. */
/* SRV_NOW_IN_TX: the claim stamps the clock as read inside its
 * transaction, so a job that waits for a finishing one never starts before
 * it finished; the lease runs from the same time. */
static void test_claim_clock_in_tx(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va");
    assert_int_equal(new_job(f, f->t1, "a1", "va", 0, 10), SRV_OK);
    struct srv_job_rec j;
    bool found = false;
    int64_t before = srv_now_ms();
    assert_int_equal(srv_jobstore_claim(f->s, SRV_NOW_IN_TX, 60000, &j, &found, NULL),
                     SRV_OK);
    int64_t after = srv_now_ms();
    assert_true(found);
    assert_true(j.started_ms >= before && j.started_ms <= after);
    assert_int_equal(j.lease_until_ms, j.started_ms + 60000);
    srv_job_rec_cleanup(&j);
}

static void test_running_limit(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va");
    add_volume(f, f->t2, "vb");
    struct srv_token_limits l = {SRV_LIMIT_KEEP, {1, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}};
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, NULL, NULL),
                     SRV_OK);
    assert_int_equal(new_job(f, f->t1, "a1", "va", 0, 10), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "a2", "va", 0, 11), SRV_OK);
    assert_int_equal(new_job(f, f->t2, "b1", "vb", 0, 12), SRV_OK);
    char got[37];
    claim_id(f, 1000, got);
    assert_string_equal(got, "a1");
    claim_id(f, 1001, got);
    assert_string_equal(got, "b1");
    claim_id(f, 1002, got); /* a2 waits: alice runs 1 of 1 */
    assert_string_equal(got, "");
    struct srv_usage u;
    assert_int_equal(srv_jobstore_usage(f->s, f->t1, &u, NULL), SRV_OK);
    assert_int_equal(u.running, 1);
    assert_int_equal(u.queued, 1);
    assert_int_equal(u.limit.max_running, 1);
    finish_ok(f, "a1", 1003);
    claim_id(f, 1004, got);
    assert_string_equal(got, "a2");
    /* Default 1 for both; bob's own 0 lifts it for bob only. */
    srv_jobstore_set_default_limits(f->s, &(struct srv_limits){1, 0, 0});
    l.own.max_running = SRV_LIMIT_DEFAULT;
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, NULL, NULL),
                     SRV_OK);
    l.own.max_running = 0;
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "bob", &l, NULL, NULL), SRV_OK);
    assert_int_equal(new_job(f, f->t1, "a3", "va", 0, 20), SRV_OK);
    assert_int_equal(new_job(f, f->t2, "b2", "vb", 0, 21), SRV_OK);
    assert_int_equal(new_job(f, f->t2, "b3", "vb", 0, 22), SRV_OK);
    claim_id(f, 1005, got); /* alice at the default 1 (a2 runs) */
    assert_string_equal(got, "b2");
    claim_id(f, 1006, got); /* bob 2 running, unlimited */
    assert_string_equal(got, "b3");
    claim_id(f, 1007, got);
    assert_string_equal(got, "");
    assert_int_equal(srv_jobstore_usage(f->s, f->t2, &u, NULL), SRV_OK);
    assert_int_equal(u.limit.max_running, 0);
    assert_int_equal(u.attrs.own.max_running, 0);
    assert_int_equal(u.running, 3);
}

/* Queued jobs and stored bytes: refused at the limit inside the creating
 * transaction (a replayed Idempotency-Key still answers its job); outputs
 * count with volumes; deleting makes room; bad values and unknown tokens. */
static void test_quotas(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "va"); /* 1000 bytes */
    struct srv_token_limits l = {SRV_LIMIT_KEEP, {SRV_LIMIT_KEEP, 2, 2500}};
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, NULL, NULL),
                     SRV_OK);
    add_job(f, f->t1, "k1", "va", "key1", "h1", false);
    assert_int_equal(new_job(f, f->t1, "a2", "va", 0, 11), SRV_OK);
    struct srv_error err;
    struct srv_job_new n = {.id = "a3",
                            .tenant = f->t1,
                            .volume_id = "va",
                            .params = "{}",
                            .outputs = "[\"vtu\"]",
                            .now_ms = 12};
    struct srv_job_rec j;
    bool existed;
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, &err),
                     SRV_EQUOTA_QUEUED);
    assert_non_null(strstr(err.msg, "2 queued"));
    add_job(f, f->t1, "k1", "va", "key1", "h1", true); /* the replay is no new job */
    /* bob has no limit */
    add_volume(f, f->t2, "vb");
    for (int i = 0; i < 3; i++) {
        char id[16];
        snprintf(id, sizeof id, "b%d", i);
        assert_int_equal(new_job(f, f->t2, id, "vb", 0, 20 + i), SRV_OK);
    }
    /* Running jobs are not queued: one more fits. */
    char got[37];
    claim_id(f, 1000, got);
    assert_string_equal(got, "k1");
    assert_int_equal(new_job(f, f->t1, "a3", "va", 0, 13), SRV_OK);
    /* Bytes: 1000 stored; a second volume of 1000 fits 2500, a third not. */
    struct srv_volume_rec v = {.tenant = f->t1,
                               .dims = {2, 2, 2},
                               .spacing_mm = {1, 1, 1},
                               .datatype = 16,
                               .nifti_version = 1,
                               .bytes = 1000,
                               .gz = true,
                               .created_ms = 5};
    strcpy(v.sha256, "ab");
    strcpy(v.id, "va2");
    assert_int_equal(srv_jobstore_volume_insert(f->s, &v, NULL), SRV_OK);
    strcpy(v.id, "va3");
    assert_int_equal(srv_jobstore_volume_insert(f->s, &v, &err), SRV_EQUOTA_BYTES);
    assert_int_equal(srv_jobstore_volume_get(f->s, f->t1, "va3", &v, NULL),
                     SRV_ENOTFOUND);
    /* Outputs count: k1's 600 bytes reach 2600 >= 2500: no new job. */
    assert_int_equal(srv_jobstore_job_output_bytes(f->s, "k1", 1, 600, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_job_output_bytes(f->s, "k1", 2, 600, NULL), SRV_ESTALE);
    finish_ok(f, "k1", 1001);
    struct srv_usage u;
    assert_int_equal(srv_jobstore_usage(f->s, f->t1, &u, NULL), SRV_OK);
    assert_int_equal(u.bytes, 2600);
    assert_int_equal(u.queued, 2);
    assert_int_equal(u.limit.max_bytes, 2500);
    assert_int_equal(u.limit.max_queued, 2);
    assert_int_equal(srv_jobstore_job_delete(f->s, f->t1, "a2", NULL), SRV_OK);
    n.id = "a4";
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, &err),
                     SRV_EQUOTA_BYTES);
    /* Deleting the succeeded job frees its outputs' bytes. */
    assert_int_equal(srv_jobstore_job_delete(f->s, f->t1, "k1", NULL), SRV_OK);
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, &err), SRV_OK);
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_usage(f->s, f->t1, &u, NULL), SRV_OK);
    assert_int_equal(u.bytes, 2000);
    /* The daemon's defaults apply to bob, whose own limits are unset. */
    srv_jobstore_set_default_limits(f->s, &(struct srv_limits){0, 3, 0});
    assert_int_equal(new_job(f, f->t2, "b9", "vb", 0, 30), SRV_EQUOTA_QUEUED);
    assert_int_equal(srv_jobstore_usage(f->s, f->t2, &u, NULL), SRV_OK);
    assert_int_equal(u.limit.max_queued, 3);
    assert_int_equal(u.attrs.own.max_queued, SRV_LIMIT_DEFAULT);
    /* Bad values, unknown tokens. */
    l = (struct srv_token_limits){0, {SRV_LIMIT_KEEP, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}};
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, NULL, NULL),
                     SRV_EINVAL);
    l = (struct srv_token_limits){SRV_LIMIT_KEEP, {-3, SRV_LIMIT_KEEP, SRV_LIMIT_KEEP}};
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "alice", &l, NULL, NULL),
                     SRV_EINVAL);
    l.own.max_running = 1;
    assert_int_equal(srv_jobstore_token_set_limits(f->s, "nobody", &l, NULL, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_usage(f->s, 9999, &u, NULL), SRV_ENOTFOUND);
}

/* ---- webhooks (migrations/004_webhooks.sql) ---- */

static void add_job_notify(struct fx *f, const char *id, const char *vol, int events)
{
    struct srv_job_new n = {.id = id,
                            .tenant = f->t1,
                            .volume_id = vol,
                            .params = "{}",
                            .outputs = "[\"vtu\"]",
                            .now_ms = 10,
                            .notify_url = "https://receiver.example/hook",
                            .notify_events = events};
    struct srv_job_rec j;
    bool existed;
    assert_int_equal(srv_jobstore_job_create(f->s, &n, &j, &existed, NULL), SRV_OK);
    srv_job_rec_cleanup(&j);
}

/* The job's events as "type:state" joined by spaces. */
static void events_of(struct fx *f, const char *job, char *out, size_t cap)
{
    struct srv_webhook_event_rec *a = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_webhook_list(f->s, f->t1, job, &a, &n, NULL), SRV_OK);
    out[0] = '\0';
    for (size_t i = 0; i < n; i++)
        snprintf(out + strlen(out), cap - strlen(out), "%s%s:%s", i ? " " : "", a[i].type,
                 a[i].state);
    srv_webhook_event_recs_free(a, n);
}

static void claim_one(struct fx *f, int64_t now, struct srv_webhook_event *e, bool want)
{
    bool found = !want;
    assert_int_equal(srv_jobstore_webhook_claim(f->s, now, now + 10000, e, &found, NULL),
                     SRV_OK);
    assert_int_equal(found, want);
}

static void test_webhook_secrets_and_targets(void **state)
{
    struct fx *f = *state;
    char sec[128] = "x", url[256];
    int64_t id = 0;
    int ev = 0;
    assert_int_equal(
        srv_jobstore_token_webhook_secret(f->s, f->t1, sec, sizeof sec, NULL), SRV_OK);
    assert_string_equal(sec, ""); /* none until one is set */
    assert_int_equal(
        srv_jobstore_token_set_webhook_secret(f->s, "alice", "whsec_a", &id, NULL),
        SRV_OK);
    assert_int_equal(id, f->t1);
    assert_int_equal(
        srv_jobstore_token_webhook_secret(f->s, f->t1, sec, sizeof sec, NULL), SRV_OK);
    assert_string_equal(sec, "whsec_a");
    assert_int_equal(
        srv_jobstore_token_webhook_secret(f->s, f->t2, sec, sizeof sec, NULL), SRV_OK);
    assert_string_equal(sec, "");
    assert_int_equal(srv_jobstore_token_webhook_secret(f->s, 9999, sec, sizeof sec, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(
        srv_jobstore_token_set_webhook_secret(f->s, "nobody", "whsec_b", &id, NULL),
        SRV_ENOTFOUND);
    add_volume(f, f->t1, "v1");
    add_job_notify(f, "jw", "v1", SRV_WH_SUCCEEDED | SRV_WH_PROGRESS);
    add_job(f, f->t1, "jn", "v1", NULL, NULL, false);
    assert_int_equal(srv_jobstore_webhook_target(f->s, "jw", url, sizeof url, &ev, sec,
                                                 sizeof sec, NULL),
                     SRV_OK);
    assert_string_equal(url, "https://receiver.example/hook");
    assert_int_equal(ev, SRV_WH_SUCCEEDED | SRV_WH_PROGRESS);
    assert_string_equal(sec, "whsec_a");
    assert_int_equal(srv_jobstore_webhook_target(f->s, "jn", url, sizeof url, &ev, sec,
                                                 sizeof sec, NULL),
                     SRV_ENOTFOUND);
}

/* The status poll's read (srv_jobstore_job_get_auth): the token and the
 * job in one statement give what the token check and the job read give
 * apart, and an unknown or revoked token reads nothing. */
static void test_job_get_auth(void **state)
{
    struct fx *f = *state;
    add_volume(f, f->t1, "v1");
    add_job_notify(f, "jw", "v1", SRV_WH_SUCCEEDED | SRV_WH_PROGRESS);
    add_job(f, f->t1, "jn", "v1", NULL, NULL, false);
    struct srv_job_rec a, b;
    bool ok = false;
    int64_t tenant = -7;
    const char *ids[] = {"jw", "jn"};
    for (int i = 0; i < 2; i++) {
        assert_int_equal(
            srv_jobstore_job_get_auth(f->s, "h1", 100, ids[i], &ok, &tenant, &a, NULL),
            SRV_OK);
        assert_true(ok);
        assert_int_equal(tenant, f->t1);
        assert_int_equal(srv_jobstore_job_get(f->s, f->t1, ids[i], &b, NULL), SRV_OK);
        assert_string_equal(a.id, b.id);
        assert_int_equal(a.tenant, b.tenant);
        assert_string_equal(a.volume_id, b.volume_id);
        assert_int_equal(a.state, b.state);
        assert_string_equal(a.params, b.params);
        assert_string_equal(a.outputs, b.outputs);
        assert_int_equal(a.created_ms, b.created_ms);
        assert_int_equal(a.notify_events, b.notify_events);
        if (i == 0) {
            assert_non_null(a.notify_url);
            assert_string_equal(a.notify_url, b.notify_url);
        } else {
            assert_null(a.notify_url);
            assert_null(b.notify_url);
        }
        srv_job_rec_cleanup(&a);
        srv_job_rec_cleanup(&b);
    }
    /* another tenant's job: the token is good, the job is not its */
    tenant = -7;
    assert_int_equal(
        srv_jobstore_job_get_auth(f->s, "h2", 100, "jw", &ok, &tenant, &a, NULL),
        SRV_ENOTFOUND);
    assert_true(ok);
    assert_int_equal(tenant, f->t2);
    assert_int_equal(
        srv_jobstore_job_get_auth(f->s, "h1", 100, "nothing", &ok, &tenant, &a, NULL),
        SRV_ENOTFOUND);
    assert_true(ok);
    assert_int_equal(tenant, f->t1);
    /* an unknown token */
    tenant = -7;
    assert_int_equal(
        srv_jobstore_job_get_auth(f->s, "h9", 100, "jw", &ok, &tenant, &a, NULL),
        SRV_ENOTFOUND);
    assert_false(ok);
    assert_int_equal(tenant, -7);
    /* a revoked one */
    int64_t id;
    assert_int_equal(srv_jobstore_token_revoke(f->s, "alice", 200, &id, NULL), SRV_OK);
    assert_int_equal(
        srv_jobstore_job_get_auth(f->s, "h1", 300, "jw", &ok, &tenant, &a, NULL),
        SRV_ENOTFOUND);
    assert_false(ok);
}

/* The outbox through one event's life: progress rate-limited and
 * superseded, the final state's event from the trigger, claim and lease,
 * a retry, a lease that runs out, fenced records, the attempts listed. */
static void test_webhook_outbox(void **state)
{
    struct fx *f = *state;
    char ev[512];
    struct srv_webhook_event e, late;
    srv_jobstore_webhook_progress_ms(f->s, 1000);
    add_volume(f, f->t1, "v1");
    add_job_notify(f, "jw", "v1", SRV_WH_SUCCEEDED | SRV_WH_PROGRESS);
    add_job(f, f->t1, "jn", "v1", NULL, NULL, false);
    claim_one(f, 100, &e, false); /* nothing yet */
    struct srv_job_rec j;
    bool found;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 60000, &j, &found, NULL), SRV_OK);
    assert_string_equal(j.id, "jw");
    srv_job_rec_cleanup(&j);
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 60000, &j, &found, NULL), SRV_OK);
    assert_string_equal(j.id, "jn");
    srv_job_rec_cleanup(&j);
    int64_t prog_at[] = {2000, 2500, 2999, 3100};
    for (int i = 0; i < 4; i++) {
        struct srv_progress p = {.progress = 0.1 * (i + 1),
                                 .phase = "refine",
                                 .stats = "{}",
                                 .now_ms = prog_at[i]};
        assert_int_equal(srv_jobstore_progress_add(f->s, "jw", 1, &p, NULL), SRV_OK);
        assert_int_equal(srv_jobstore_progress_add(f->s, "jn", 1, &p, NULL), SRV_OK);
    }
    /* 2000 and 3100 entered (2500, 2999 within the second); the newer
     * supersedes the older. */
    events_of(f, "jw", ev, sizeof ev);
    assert_string_equal(ev, "progress:superseded progress:pending");
    events_of(f, "jn", ev, sizeof ev);
    assert_string_equal(ev, ""); /* no webhook, no events */
    assert_int_equal(
        srv_jobstore_finish(f->s, "jw", 1, SRV_JOB_SUCCEEDED, NULL, 4000, NULL), SRV_OK);
    assert_int_equal(
        srv_jobstore_finish(f->s, "jn", 1, SRV_JOB_SUCCEEDED, NULL, 4000, NULL), SRV_OK);
    events_of(f, "jw", ev, sizeof ev);
    assert_string_equal(ev, "progress:superseded progress:superseded succeeded:pending");
    claim_one(f, 3999, &e, false); /* due at its event's time, 4000 */
    claim_one(f, 4000, &e, true);
    assert_string_equal(e.type, "succeeded");
    assert_string_equal(e.job_id, "jw");
    assert_int_equal(e.attempt, 1);
    assert_int_equal(e.job_attempt, 1);
    assert_int_equal(e.created_ms, 4000);
    assert_null(e.body);
    assert_memory_equal(e.id, "msg_", 4);
    assert_null(strchr(e.id, '.')); /* the signed content is id.timestamp.body */
    struct srv_webhook_event again;
    claim_one(f, 4001, &again, false); /* leased */
    struct srv_webhook_result r = {.at_ms = 4000,
                                   .duration_ms = 12,
                                   .http_status = 500,
                                   .next_ms = 5000,
                                   .state = SRV_WH_PENDING,
                                   .body = "{\"b\":1}"};
    assert_int_equal(srv_jobstore_webhook_record(f->s, &e, &r, NULL), SRV_OK);
    srv_webhook_event_cleanup(&e);
    claim_one(f, 4999, &e, false);
    claim_one(f, 5000, &late, true); /* attempt 2, then its sender is lost */
    assert_int_equal(late.attempt, 2);
    assert_string_equal(late.body, "{\"b\":1}"); /* the body of the first attempt */
    claim_one(f, 5000 + 10000, &e, true);        /* the lease ran out: attempt 3 */
    assert_int_equal(e.attempt, 3);
    r = (struct srv_webhook_result){
        .at_ms = 15000, .duration_ms = 3, .http_status = 200, .state = SRV_WH_DELIVERED};
    assert_int_equal(srv_jobstore_webhook_record(f->s, &e, &r, NULL), SRV_OK);
    /* The lost sender comes back: its attempt is recorded, the event is not
     * its to change any more. */
    r = (struct srv_webhook_result){.at_ms = 5000,
                                    .duration_ms = 15000,
                                    .error = "Timeout was reached",
                                    .next_ms = 20000,
                                    .state = SRV_WH_PENDING};
    assert_int_equal(srv_jobstore_webhook_record(f->s, &late, &r, NULL), SRV_ESTALE);
    r.state = "bogus";
    assert_int_equal(srv_jobstore_webhook_record(f->s, &late, &r, NULL), SRV_EINVAL);
    srv_webhook_event_cleanup(&late);
    srv_webhook_event_cleanup(&e);
    claim_one(f, 100000, &e, false);
    struct srv_webhook_event_rec *a = NULL;
    size_t n = 0;
    assert_int_equal(srv_jobstore_webhook_list(f->s, f->t1, "jw", &a, &n, NULL), SRV_OK);
    assert_int_equal(n, 3);
    const struct srv_webhook_event_rec *s3 = &a[2];
    assert_string_equal(s3->state, SRV_WH_DELIVERED);
    assert_int_equal(s3->attempts_claimed, 3);
    assert_int_equal(s3->nattempts, 3);
    assert_int_equal(s3->attempts[0].n, 1);
    assert_int_equal(s3->attempts[0].http_status, 500);
    assert_int_equal(s3->attempts[0].next_ms, 5000);
    assert_int_equal(s3->attempts[0].duration_ms, 12);
    assert_string_equal(s3->attempts[0].error, "");
    assert_int_equal(s3->attempts[1].n, 2);
    assert_int_equal(s3->attempts[1].http_status, 0);
    assert_string_equal(s3->attempts[1].error, "Timeout was reached");
    assert_int_equal(s3->attempts[2].n, 3);
    assert_int_equal(s3->attempts[2].http_status, 200);
    assert_int_equal(s3->attempts[2].next_ms, 0);
    assert_int_equal(a[0].nattempts, 0); /* superseded before any attempt */
    srv_webhook_event_recs_free(a, n);
    /* Tenant scope; and the events go with their job. */
    assert_int_equal(srv_jobstore_webhook_list(f->s, f->t2, "jw", &a, &n, NULL),
                     SRV_ENOTFOUND);
    assert_int_equal(srv_jobstore_job_delete(f->s, f->t1, "jw", NULL), SRV_OK);
    assert_int_equal(srv_jobstore_webhook_list(f->s, f->t1, "jw", &a, &n, NULL),
                     SRV_ENOTFOUND);
    if (pg_url)
        assert_int_equal(pg_count("SELECT count(*) FROM webhook_events") +
                             pg_count("SELECT count(*) FROM webhook_attempts"),
                         0);
}

/* Every way a job reaches a final state enters its event, when the job
 * asked for that kind: a cancel while queued, a reclaim that gives up, a
 * worker's failure; a kind not asked for enters nothing. */
static void test_webhook_final_states(void **state)
{
    struct fx *f = *state;
    char ev[256];
    add_volume(f, f->t1, "v1");
    add_job_notify(f, "jc", "v1", SRV_WH_CANCELLED);
    add_job_notify(f, "jx", "v1", SRV_WH_FAILED); /* cancelled: not asked for */
    add_job_notify(f, "jr", "v1", SRV_WH_FAILED);
    add_job_notify(f, "jf", "v1", SRV_WH_ALL);
    enum srv_job_state st;
    assert_int_equal(srv_jobstore_job_cancel(f->s, f->t1, "jc", 500, &st, NULL), SRV_OK);
    assert_int_equal(srv_jobstore_job_cancel(f->s, f->t1, "jx", 500, &st, NULL), SRV_OK);
    events_of(f, "jc", ev, sizeof ev);
    assert_string_equal(ev, "cancelled:pending");
    events_of(f, "jx", ev, sizeof ev);
    assert_string_equal(ev, "");
    struct srv_job_rec j;
    bool found;
    assert_int_equal(srv_jobstore_claim(f->s, 1000, 1000, &j, &found, NULL), SRV_OK);
    assert_string_equal(j.id, "jr");
    srv_job_rec_cleanup(&j);
    int rq = 0, fl = 0;
    assert_int_equal(srv_jobstore_reclaim(f->s, 5000, false, 1, &rq, &fl, NULL), SRV_OK);
    assert_int_equal(fl, 1);
    events_of(f, "jr", ev, sizeof ev);
    assert_string_equal(ev, "failed:pending");
    assert_int_equal(srv_jobstore_claim(f->s, 6000, 1000, &j, &found, NULL), SRV_OK);
    assert_string_equal(j.id, "jf");
    srv_job_rec_cleanup(&j);
    assert_int_equal(
        srv_jobstore_finish(f->s, "jf", 1, SRV_JOB_FAILED, "bad volume", 7000, NULL),
        SRV_OK);
    events_of(f, "jf", ev, sizeof ev);
    assert_string_equal(ev, "failed:pending");
    /* Due in the order of their events: the cancel at 500 first. */
    struct srv_webhook_event e;
    claim_one(f, 10000, &e, true);
    assert_string_equal(e.job_id, "jc");
    assert_int_equal(e.job_attempt, 0);
    assert_int_equal(e.created_ms, 500);
    srv_webhook_event_cleanup(&e);
}

#define NEVENTS 40

struct wh_claimer {
    struct srv_jobstore *s;
    int64_t got[NEVENTS];
    int n, errors;
};

static void *wh_claim_loop(void *arg)
{
    struct wh_claimer *c = arg;
    while (c->n < NEVENTS) {
        struct srv_webhook_event e;
        bool found = false;
        if (srv_jobstore_webhook_claim(c->s, 100000, 200000, &e, &found, NULL) !=
            SRV_OK) {
            c->errors++;
            continue;
        }
        if (!found)
            break;
        c->got[c->n++] = e.seq;
        srv_webhook_event_cleanup(&e);
    }
    return NULL;
}

/* Four stores (as four nodes' senders) claim 40 due events at once: each
 * is claimed exactly once (SKIP LOCKED and the lease), no claim fails. */
static void test_concurrent_webhook_claims(void **state)
{
    struct fx *f = *state;
    assert_non_null(pg_url);
    add_volume(f, f->t1, "v1");
    char id[16];
    enum srv_job_state st;
    for (int i = 0; i < NEVENTS; i++) {
        snprintf(id, sizeof id, "j%d", i);
        add_job_notify(f, id, "v1", SRV_WH_CANCELLED);
        assert_int_equal(srv_jobstore_job_cancel(f->s, f->t1, id, 10 + i, &st, NULL),
                         SRV_OK);
    }
    struct wh_claimer c[NCLAIMERS];
    pthread_t th[NCLAIMERS];
    memset(c, 0, sizeof c);
    for (int k = 0; k < NCLAIMERS; k++) {
        assert_int_equal(srv_jobstore_open(&c[k].s, f->db, migrations(), NULL), SRV_OK);
        assert_int_equal(pthread_create(&th[k], NULL, wh_claim_loop, &c[k]), 0);
    }
    int total = 0;
    int64_t all[NEVENTS * NCLAIMERS];
    for (int k = 0; k < NCLAIMERS; k++) {
        pthread_join(th[k], NULL);
        assert_int_equal(c[k].errors, 0);
        for (int i = 0; i < c[k].n; i++)
            all[total++] = c[k].got[i];
        srv_jobstore_close(c[k].s);
    }
    assert_int_equal(total, NEVENTS);
    for (int i = 0; i < total; i++)
        for (int k = i + 1; k < total; k++)
            assert_true(all[i] != all[k]);
    assert_int_equal(pg_count("SELECT count(*) FROM webhook_events WHERE attempts = 1"),
                     NEVENTS);
}

#define COMMON_TESTS                                                                     \
    cmocka_unit_test_setup_teardown(test_migrations, setup, teardown),                   \
        cmocka_unit_test_setup_teardown(test_tokens, setup, teardown),                   \
        cmocka_unit_test_setup_teardown(test_token_lifecycle, setup, teardown),          \
        cmocka_unit_test_setup_teardown(test_volumes_tenants_paging, setup, teardown),   \
        cmocka_unit_test_setup_teardown(test_idempotency, setup, teardown),              \
        cmocka_unit_test_setup_teardown(test_claim_order_and_lease, setup, teardown),    \
        cmocka_unit_test_setup_teardown(test_attempt_guard, setup, teardown),            \
        cmocka_unit_test_setup_teardown(test_reclaim_bounded, setup, teardown),          \
        cmocka_unit_test_setup_teardown(test_cancel_and_delete, setup, teardown),        \
        cmocka_unit_test_setup_teardown(test_release, setup, teardown),                  \
        cmocka_unit_test_setup_teardown(test_nodes, setup, teardown),                    \
        cmocka_unit_test_setup_teardown(test_fair_claim, setup, teardown),               \
        cmocka_unit_test_setup_teardown(test_priority, setup, teardown),                 \
        cmocka_unit_test_setup_teardown(test_running_limit, setup, teardown),            \
        cmocka_unit_test_setup_teardown(test_claim_clock_in_tx, setup, teardown),        \
        cmocka_unit_test_setup_teardown(test_quotas, setup, teardown),                   \
        cmocka_unit_test_setup_teardown(test_webhook_secrets_and_targets, setup,         \
                                        teardown),                                       \
        cmocka_unit_test_setup_teardown(test_webhook_outbox, setup, teardown),           \
        cmocka_unit_test_setup_teardown(test_job_get_auth, setup, teardown),             \
        cmocka_unit_test_setup_teardown(test_webhook_final_states, setup, teardown),     \
        cmocka_unit_test_setup_teardown(test_external_ids_and_labels, setup, teardown),  \
        cmocka_unit_test_setup_teardown(test_retention_sweep, setup, teardown)

int main(void)
{
    const struct CMUnitTest sqlite_tests[] = {COMMON_TESTS};
    const struct CMUnitTest pg_tests[] = {
        COMMON_TESTS,
        cmocka_unit_test_setup_teardown(test_concurrent_claims, setup, teardown),
        cmocka_unit_test_setup_teardown(test_concurrent_fair_claims, setup, teardown),
        cmocka_unit_test_setup_teardown(test_concurrent_running_limit, setup, teardown),
        cmocka_unit_test_setup_teardown(test_concurrent_rotations, setup, teardown),
        cmocka_unit_test_setup_teardown(test_concurrent_webhook_claims, setup, teardown),
        cmocka_unit_test(test_concurrent_migrations),
        cmocka_unit_test_setup_teardown(test_concurrent_sweeps, setup, teardown),
    };
    int rc = cmocka_run_group_tests_name("jobstore_sqlite", sqlite_tests, NULL, NULL);
    const char *tool = getenv("VOXTET_PGTMP");
    char cmd[600], url[300] = "", dir[64] = "/tmp/vt-jobstore-pg-XXXXXX";
    if (!tool)
        tool = "tests/pg/pgtmp.sh";
    snprintf(cmd, sizeof cmd, "sh %s available", tool);
    if (system(cmd) != 0) {
        printf("SKIP jobstore_postgresql: the PostgreSQL 15 server binaries "
               "(/usr/lib/postgresql/15/bin) are not installed; deploy/deps.sh "
               "installs postgresql-15\n");
        return rc;
    }
    if (!mkdtemp(dir))
        return 1;
    snprintf(cmd, sizeof cmd, "sh %s start %s/pg", tool, dir);
    FILE *p = popen(cmd, "r");
    bool started =
        p && fgets(url, sizeof url, p) && strncmp(url, "postgresql://", 13) == 0;
    if (p)
        pclose(p);
    url[strcspn(url, "\n")] = '\0';
    if (!started) {
        fprintf(stderr, "jobstore_postgresql: could not start a PostgreSQL server\n");
        rc = 1;
    } else {
        pg_url = url;
        rc |= cmocka_run_group_tests_name("jobstore_postgresql", pg_tests, NULL, NULL);
    }
    snprintf(cmd, sizeof cmd, "sh %s stop %s/pg; rm -rf %s", tool, dir, dir);
    if (system(cmd) != 0)
        rc = 1;
    return rc;
}
