/* Worker pool tests with the real core engine on a small sphere volume, a
 * real SQLite store and data directory in a temporary folder:
 *  - a queued job runs to `succeeded` with every output complete on disk
 *    and a progress history that starts at init, ends at done and never
 *    decreases;
 *  - a job cancelled while queued is never started;
 *  - a job reclaimed under a running worker (its lease taken away) is
 *    abandoned by the stale attempt and finished by attempt 2;
 *  - draining with no grace hands a running job back to the queue;
 *  - a job whose volume cannot be read fails with a reason free of paths.
 * Waits poll the store with a deadline; no assertion depends on timing
 * beyond "within 60 s". */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "files.h"
#include "jobstore.h"
#include "volume.h"
#include "workers.h"

struct fx {
    char dir[256];
    struct srv_files *files;
    struct srv_jobstore *store;
    struct srv_workers *w;
    int64_t tenant;
};

static void write_sphere(struct fx *f, const char *id, int n)
{
    struct vt_volume *vol;
    double h = 3.0 / n, sp[3] = {h, h, h};
    assert_int_equal(vt_volume_create(&vol, n, n, n, sp), VT_OK);
    for (int k = 0; k < n; k++)
        for (int j = 0; j < n; j++)
            for (int i = 0; i < n; i++) {
                double x = (i + 0.5) * h - 1.5, y = (j + 0.5) * h - 1.5,
                       z = (k + 0.5) * h - 1.5;
                vol->data[i + n * (j + n * k)] = x * x + y * y + z * z <= 1 ? 1.0f : 0.0f;
            }
    vt_volume_update_range(vol);
    char path[1200];
    srv_files_volume_path(f->files, id, false, path, sizeof path);
    assert_int_equal(vt_volume_write(vol, path, NULL), VT_OK);
    vt_volume_destroy(vol);
    struct srv_volume_rec v = {.tenant = f->tenant,
                               .dims = {n, n, n},
                               .spacing_mm = {h, h, h},
                               .datatype = 16,
                               .nifti_version = 1,
                               .bytes = 1,
                               .gz = false,
                               .created_ms = 1};
    strcpy(v.id, id);
    strcpy(v.sha256, "-");
    assert_int_equal(srv_jobstore_volume_insert(f->store, &v, NULL), SRV_OK);
}

static void add_job(struct fx *f, const char *id, const char *vol, const char *params)
{
    struct srv_job_new n = {.id = id,
                            .tenant = f->tenant,
                            .volume_id = vol,
                            .params = params,
                            .outputs = "[\"vtu\",\"msh\",\"mesh\"]",
                            .now_ms = srv_now_ms()};
    struct srv_job_rec j;
    bool existed;
    assert_int_equal(srv_jobstore_job_create(f->store, &n, &j, &existed, NULL), SRV_OK);
    srv_job_rec_cleanup(&j);
}

static void start(struct fx *f)
{
    struct srv_workers_opts o = {.store = f->store,
                                 .files = f->files,
                                 .nworkers = 1,
                                 .lease_ms = 30000,
                                 .max_attempts = 3,
                                 .progress_interval_ms = 0};
    assert_int_equal(srv_workers_start(&f->w, &o, NULL), SRV_OK);
}

static int setup(void **state)
{
    struct fx *f = calloc(1, sizeof *f);
    strcpy(f->dir, "/tmp/vt-workers-XXXXXX");
    assert_non_null(mkdtemp(f->dir));
    assert_int_equal(srv_files_open(&f->files, f->dir, true, NULL), SRV_OK);
    char db[1200];
    srv_files_db_path(f->files, db, sizeof db);
    const char *mig = getenv("VOXTET_MIGRATIONS_DIR");
    assert_int_equal(srv_jobstore_open(&f->store, db, mig ? mig : "migrations", NULL),
                     SRV_OK);
    assert_int_equal(srv_jobstore_token_add(f->store, "t", "h", 1, &f->tenant, NULL),
                     SRV_OK);
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    struct fx *f = *state;
    srv_workers_destroy(f->w);
    srv_jobstore_close(f->store);
    srv_files_close(f->files);
    char cmd[400];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", f->dir);
    assert_int_equal(system(cmd), 0);
    free(f);
    return 0;
}

static void sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* Polls until the job is in state s (or any final state when s < 0). */
static enum srv_job_state wait_state(struct fx *f, const char *id, int s, int *attempts)
{
    struct srv_job_rec j;
    for (int t = 0; t < 6000; t++) {
        assert_int_equal(srv_jobstore_job_get(f->store, -1, id, &j, NULL), SRV_OK);
        enum srv_job_state st = j.state;
        if (attempts)
            *attempts = j.attempts;
        srv_job_rec_cleanup(&j);
        if ((s >= 0 && (int)st == s) || (s < 0 && srv_job_state_final(st)))
            return st;
        sleep_ms(10);
    }
    fail_msg("job %s did not reach state %d", id, s);
    return SRV_JOB_FAILED;
}

static bool nonempty(struct fx *f, const char *job, const char *name)
{
    char p[1200];
    struct stat sb;
    srv_files_job_output(f->files, job, name, p, sizeof p);
    return stat(p, &sb) == 0 && sb.st_size > 0;
}

static void test_job_succeeds(void **state)
{
    struct fx *f = *state;
    write_sphere(f, "v1", 12);
    add_job(f, "j1", "v1", "{\"telm\":5}");
    start(f);
    srv_workers_notify(f->w);
    assert_int_equal(wait_state(f, "j1", -1, NULL), SRV_JOB_SUCCEEDED);
    const char *names[] = {"mesh.vtu", "mesh.msh", "mesh.mesh", "mesh.sol", "stats.json"};
    for (int i = 0; i < 5; i++)
        assert_true(nonempty(f, "j1", names[i]));
    char **rows;
    size_t n;
    assert_int_equal(
        srv_jobstore_progress_list(f->store, f->tenant, "j1", &rows, &n, NULL), SRV_OK);
    assert_true(n >= 3);
    double last = -1;
    for (size_t i = 0; i < n; i++) {
        json_t *r = json_loads(rows[i], 0, NULL);
        assert_non_null(r);
        double p = json_real_value(json_object_get(r, "progress"));
        assert_true(p >= last);
        last = p;
        const char *ph = json_string_value(json_object_get(r, "phase"));
        if (i == 0)
            assert_string_equal(ph, "init");
        if (i == n - 1)
            assert_string_equal(ph, "done");
        json_decref(r);
    }
    assert_true(last == 1.0);
    srv_strings_free(rows, n);
    /* the worker commits the job's end before it frees the job's memory
     * and marks its slot idle: give it that moment */
    for (int i = 0; i < 1000 && srv_workers_running(f->w) != 0; i++)
        usleep(10000);
    assert_int_equal(srv_workers_running(f->w), 0);
}

static void test_cancelled_while_queued(void **state)
{
    struct fx *f = *state;
    write_sphere(f, "v1", 8);
    add_job(f, "j1", "v1", "{}");
    enum srv_job_state st;
    assert_int_equal(srv_jobstore_job_cancel(f->store, f->tenant, "j1", 5, &st, NULL),
                     SRV_OK);
    add_job(f, "j2", "v1", "{}");
    start(f);
    srv_workers_notify(f->w);
    assert_int_equal(wait_state(f, "j2", -1, NULL), SRV_JOB_SUCCEEDED);
    int attempts = -1;
    assert_int_equal(wait_state(f, "j1", -1, &attempts), SRV_JOB_CANCELLED);
    assert_int_equal(attempts, 0); /* never claimed */
}

static void test_stale_attempt_abandons(void **state)
{
    struct fx *f = *state;
    write_sphere(f, "v1", 20);
    add_job(f, "j1", "v1", "{\"telm\":2}");
    start(f);
    srv_workers_notify(f->w);
    wait_state(f, "j1", SRV_JOB_RUNNING, NULL);
    /* Take the lease away as if it had expired: the running worker's next
     * guarded write fails, it abandons attempt 1, then claims attempt 2. */
    int rq = 0;
    assert_int_equal(
        srv_jobstore_reclaim(f->store, INT64_MAX / 2, false, 3, &rq, NULL, NULL), SRV_OK);
    assert_int_equal(rq, 1);
    int attempts = 0;
    assert_int_equal(wait_state(f, "j1", -1, &attempts), SRV_JOB_SUCCEEDED);
    assert_int_equal(attempts, 2);
    assert_true(nonempty(f, "j1", "mesh.vtu"));
}

static void test_drain_releases(void **state)
{
    struct fx *f = *state;
    write_sphere(f, "v1", 24);
    add_job(f, "j1", "v1", "{\"telm\":2}");
    start(f);
    srv_workers_notify(f->w);
    wait_state(f, "j1", SRV_JOB_RUNNING, NULL);
    srv_workers_drain(f->w, 0);
    struct srv_job_rec j;
    assert_int_equal(srv_jobstore_job_get(f->store, -1, "j1", &j, NULL), SRV_OK);
    assert_int_equal(j.state, SRV_JOB_QUEUED);
    assert_int_equal(j.attempts, 1);
    srv_job_rec_cleanup(&j);
    srv_workers_drain(f->w, 0); /* idempotent */
}

static void test_unreadable_volume_fails(void **state)
{
    struct fx *f = *state;
    write_sphere(f, "v1", 8);
    add_job(f, "j1", "v1", "{}");
    char path[1200];
    srv_files_volume_path(f->files, "v1", false, path, sizeof path);
    FILE *fp = fopen(path, "wb"); /* truncated to a broken header */
    assert_non_null(fp);
    fputs("not a nifti file", fp);
    fclose(fp);
    start(f);
    srv_workers_notify(f->w);
    assert_int_equal(wait_state(f, "j1", -1, NULL), SRV_JOB_FAILED);
    struct srv_job_rec j;
    assert_int_equal(srv_jobstore_job_get(f->store, -1, "j1", &j, NULL), SRV_OK);
    assert_non_null(j.error);
    assert_non_null(strstr(j.error, "reading the volume"));
    assert_null(strstr(j.error, f->dir)); /* no path reaches a client */
    srv_job_rec_cleanup(&j);
    assert_false(nonempty(f, "j1", "mesh.vtu"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup_teardown(test_job_succeeds, setup, teardown),
        cmocka_unit_test_setup_teardown(test_cancelled_while_queued, setup, teardown),
        cmocka_unit_test_setup_teardown(test_stale_attempt_abandons, setup, teardown),
        cmocka_unit_test_setup_teardown(test_drain_releases, setup, teardown),
        cmocka_unit_test_setup_teardown(test_unreadable_volume_fails, setup, teardown),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
