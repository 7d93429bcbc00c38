/* Job store tests on a real SQLite file in a fresh temporary directory:
 * migrations, tenants, idempotency, and the worker protocol (claim order,
 * leases, attempt guards, reclaim with bounded attempts, progress history).
 * Times are passed explicitly, so every lease decision is deterministic. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "jobstore.h"

struct fx {
    char dir[256];
    char db[300];
    struct srv_jobstore *s;
    int64_t t1, t2; /* two tenants */
};

static const char *migrations(void)
{
    const char *d = getenv("VOXTET_MIGRATIONS_DIR");
    return d ? d : "migrations";
}

static int setup(void **state)
{
    struct fx *f = calloc(1, sizeof *f);
    strcpy(f->dir, "/tmp/vt-jobstore-XXXXXX");
    assert_non_null(mkdtemp(f->dir));
    snprintf(f->db, sizeof f->db, "%s/t.db", f->dir);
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

static void test_migrations(void **state)
{
    struct fx *f = *state;
    struct srv_error err;
    assert_int_equal(srv_jobstore_version(f->s), 2);
    /* Reopening applies nothing and keeps the data. */
    struct srv_jobstore *s2;
    assert_int_equal(srv_jobstore_open(&s2, f->db, migrations(), &err), SRV_OK);
    assert_int_equal(srv_jobstore_version(s2), 2);
    int64_t n = 0;
    assert_int_equal(srv_jobstore_token_count(s2, NULL, &n, &err), SRV_OK);
    assert_int_equal(n, 2);
    assert_int_equal(srv_jobstore_token_count(s2, "bob", &n, &err), SRV_OK);
    assert_int_equal(n, 1);
    srv_jobstore_close(s2);
    /* A schema from the future is refused rather than guessed at. */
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
    sqlite3_exec(db, "PRAGMA user_version = 2", NULL, NULL, NULL);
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

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup_teardown(test_migrations, setup, teardown),
        cmocka_unit_test_setup_teardown(test_tokens, setup, teardown),
        cmocka_unit_test_setup_teardown(test_volumes_tenants_paging, setup, teardown),
        cmocka_unit_test_setup_teardown(test_idempotency, setup, teardown),
        cmocka_unit_test_setup_teardown(test_claim_order_and_lease, setup, teardown),
        cmocka_unit_test_setup_teardown(test_attempt_guard, setup, teardown),
        cmocka_unit_test_setup_teardown(test_reclaim_bounded, setup, teardown),
        cmocka_unit_test_setup_teardown(test_cancel_and_delete, setup, teardown),
        cmocka_unit_test_setup_teardown(test_release, setup, teardown),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
