/* Tests of what the server says about itself and its outputs: the metrics
 * text (histograms cumulative, +Inf equal to the count, sums, the queue
 * wait clamped at 0, the build info line), the output manifest (sizes and
 * SHA-256 of the files as written, the lookup, a missing file refused with
 * nothing written) and the durable write under it (no temporary left). */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "files.h"
#include "manifest.h"
#include "metrics.h"
#include "sha256.h"
#include "version.h"

/* The value of the line of text that starts with `series` + " ". */
static double value_of(const char *text, const char *series)
{
    size_t n = strlen(series);
    for (const char *p = text; p && *p; p = strchr(p, '\n') ? strchr(p, '\n') + 1 : NULL)
        if (strncmp(p, series, n) == 0 && p[n] == ' ')
            return atof(p + n + 1);
    return -1;
}

static void test_metrics_histograms(void **state)
{
    (void)state;
    struct srv_metrics *m = NULL;
    assert_int_equal(srv_metrics_create(&m), SRV_OK);
    srv_metrics_http(m, "GET", "/v1/jobs/{}", 200, 0.0005);
    srv_metrics_http(m, "GET", "/v1/jobs/{}", 304, 0.003);
    srv_metrics_http(m, "GET", "/v1/jobs/{}", 200, 20.0);
    srv_metrics_http(m, "POST", "/v1/jobs", 201, 0.2);
    srv_metrics_queue_wait(m, -0.5); /* a clock step: counted as no wait */
    srv_metrics_queue_wait(m, 12.0);
    char *t = srv_metrics_render(m, NULL);
    assert_non_null(t);
#define H "voxtet_http_request_duration_seconds"
#define JOB "method=\"GET\",route=\"/v1/jobs/{}\""
    assert_true(value_of(t, H "_bucket{" JOB ",le=\"0.001\"}") == 1);
    assert_true(value_of(t, H "_bucket{" JOB ",le=\"0.0025\"}") == 1);
    assert_true(value_of(t, H "_bucket{" JOB ",le=\"0.005\"}") == 2);
    assert_true(value_of(t, H "_bucket{" JOB ",le=\"10\"}") == 2);
    assert_true(value_of(t, H "_bucket{" JOB ",le=\"+Inf\"}") == 3);
    assert_true(value_of(t, H "_count{" JOB "}") == 3);
    assert_float_equal(value_of(t, H "_sum{" JOB "}"), 20.0035, 1e-6);
    assert_true(value_of(t, H "_count{method=\"POST\",route=\"/v1/jobs\"}") == 1);
    assert_true(value_of(t, "voxtet_http_requests_total{" JOB ",code=\"200\"}") == 2);
    assert_true(value_of(t, "voxtet_queue_wait_seconds_bucket{le=\"0.05\"}") == 1);
    assert_true(value_of(t, "voxtet_queue_wait_seconds_bucket{le=\"10\"}") == 1);
    assert_true(value_of(t, "voxtet_queue_wait_seconds_bucket{le=\"30\"}") == 2);
    assert_true(value_of(t, "voxtet_queue_wait_seconds_count") == 2);
    assert_float_equal(value_of(t, "voxtet_queue_wait_seconds_sum"), 12.0, 1e-9);
    char bi[256];
    snprintf(bi, sizeof bi, "voxtet_build_info{version=\"%s\",build=\"%s\"}",
             srv_version(), srv_build());
    assert_true(value_of(t, bi) == 1);
    assert_true(value_of(t, "process_resident_memory_bytes") > 1e6);
    assert_true(value_of(t, "process_start_time_seconds") > 1.7e9);
    assert_non_null(strstr(t, "# TYPE " H " histogram\n"));
    assert_non_null(strstr(t, "# TYPE voxtet_queue_wait_seconds histogram\n"));
#undef H
#undef JOB
    free(t);
    srv_metrics_destroy(m);
}

static void write_file(const char *path, const char *text)
{
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    fputs(text, f);
    fclose(f);
}

static int count_entries(const char *dir)
{
    DIR *d = opendir(dir);
    int n = 0;
    for (struct dirent *e; d && (e = readdir(d)) != NULL;)
        n += e->d_name[0] != '.';
    if (d)
        closedir(d);
    return n;
}

static void test_manifest(void **state)
{
    (void)state;
    char root[] = "/tmp/vt-manifest-XXXXXX";
    assert_non_null(mkdtemp(root));
    struct srv_files *f = NULL;
    struct srv_error err;
    assert_int_equal(srv_files_open(&f, root, false, &err), SRV_OK);
    const char *job = "0b7a3f5e-5c1e-4f4e-9d59-3f2c9a1b2c3d";
    assert_null(srv_manifest_read(f, job));
    assert_int_equal(srv_files_make_job_dir(f, job, &err), SRV_OK);
    char pa[1200], pb[1200];
    srv_files_job_output(f, job, "mesh.msh", pa, sizeof pa);
    srv_files_job_output(f, job, "stats.json", pb, sizeof pb);
    write_file(pa, "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n");
    assert_int_equal(srv_files_write(f, pb, "{}\n", 3, &err), SRV_OK);
    char tmpdir[1200];
    snprintf(tmpdir, sizeof tmpdir, "%s/tmp", root);
    assert_int_equal(count_entries(tmpdir), 0);

    const char *missing[] = {"mesh.msh", "mesh.vtu"};
    assert_int_equal(srv_manifest_write(f, job, missing, 2, "ab", 1, &err), SRV_EIO);
    assert_null(srv_manifest_read(f, job));

    const char *names[] = {"mesh.msh", "stats.json"};
    char vol[65];
    srv_sha256_hex("volume", 6, vol);
    assert_int_equal(srv_manifest_write(f, job, names, 2, vol, 2, &err), SRV_OK);
    json_t *m = srv_manifest_read(f, job);
    assert_non_null(m);
    const char *text = "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n";
    char hex[65];
    srv_sha256_hex(text, strlen(text), hex);
    json_t *e = srv_manifest_file(m, "mesh.msh");
    assert_non_null(e);
    assert_int_equal(json_integer_value(json_object_get(e, "bytes")), strlen(text));
    assert_string_equal(json_string_value(json_object_get(e, "sha256")), hex);
    srv_sha256_hex("{}\n", 3, hex);
    e = srv_manifest_file(m, "stats.json");
    assert_int_equal(json_integer_value(json_object_get(e, "bytes")), 3);
    assert_string_equal(json_string_value(json_object_get(e, "sha256")), hex);
    assert_null(srv_manifest_file(m, "mesh.vtu"));
    assert_string_equal(json_string_value(json_object_get(m, "volume_sha256")), vol);
    json_t *by = json_object_get(m, "voxtetd");
    assert_string_equal(json_string_value(json_object_get(by, "build")), srv_build());
    assert_int_equal(json_integer_value(json_object_get(by, "attempt")), 2);
    json_decref(m);

    int64_t bytes = 0;
    assert_int_equal(srv_file_sha256(pa, hex, &bytes, &err), SRV_OK);
    assert_int_equal(bytes, strlen(text));
    assert_int_equal(srv_file_sha256("/nonexistent/x", hex, &bytes, &err), SRV_EIO);
    srv_files_remove_job(f, job);
    srv_files_close(f);
    char cmd[1300];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", root);
    assert_int_equal(system(cmd), 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_metrics_histograms),
        cmocka_unit_test(test_manifest),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
