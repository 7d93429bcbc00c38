/* Replays the fuzz corpora and crash regressions in the ordinary debug
 * (ASan/UBSan) build, so `make test` re-checks every committed input with
 * no clang or libFuzzer: the five targets of tests/fuzz/ are compiled in
 * here with FUZZ_NO_ENTRY, and each file of tests/fuzz/corpus/NAME/ and
 * tests/fuzz/regressions/NAME/ goes through its target's fuzz_NAME(), whose
 * FUZZ_CHECK properties abort on a violation (and the sanitizers on a
 * memory error).  Besides not crashing, the seeds have known verdicts
 * (valid volumes and meshes accepted, a misspelt parameter refused),
 * checked by name, so a target that silently rejected everything would
 * fail here.  Paths are relative to the repository root, where
 * tests/run.sh runs.
 */
#include <dirent.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#define FUZZ_NO_ENTRY
#include "../fuzz/conn_fuzz.c"
#include "../fuzz/dicom_fuzz.c"
#include "../fuzz/http_fuzz.c"
#include "../fuzz/medit_fuzz.c"
#include "../fuzz/params_fuzz.c"
#include "../fuzz/volume_fuzz.c"

typedef int (*fuzz_fn)(const uint8_t *data, size_t n);

static uint8_t *slurp(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    uint8_t *buf = NULL;
    size_t cap = 0, len = 0;
    for (;;) {
        if (len == cap) {
            cap = cap ? 2 * cap : 4096;
            uint8_t *nb = realloc(buf, cap);
            assert_non_null(nb);
            buf = nb;
        }
        size_t k = fread(buf + len, 1, cap - len, f);
        len += k;
        if (k == 0)
            break;
    }
    fclose(f);
    *n = len;
    return buf;
}

/* Runs fn on every file of dir; returns the number of files, and of those
 * accepted in *accepted.  A missing directory counts as empty. */
static int replay_dir(const char *dir, fuzz_fn fn, int *accepted)
{
    DIR *d = opendir(dir);
    if (!d)
        return 0;
    int nfiles = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        if (e->d_name[0] == '.')
            continue;
        char path[512];
        snprintf(path, sizeof path, "%s/%s", dir, e->d_name);
        size_t n = 0;
        uint8_t *data = slurp(path, &n);
        assert_non_null(data);
        *accepted += fn(data, n);
        free(data);
        nfiles++;
    }
    closedir(d);
    return nfiles;
}

static int verdict(const char *path, fuzz_fn fn)
{
    size_t n = 0;
    uint8_t *data = slurp(path, &n);
    assert_non_null(data);
    int v = fn(data, n);
    free(data);
    return v;
}

static void replay(const char *name, fuzz_fn fn, int min_seeds)
{
    char dir[256];
    int acc = 0;
    snprintf(dir, sizeof dir, "tests/fuzz/corpus/%s", name);
    int ns = replay_dir(dir, fn, &acc);
    snprintf(dir, sizeof dir, "tests/fuzz/regressions/%s", name);
    int nr = replay_dir(dir, fn, &acc);
    print_message("%s: %d seeds, %d regressions, %d accepted\n", name, ns, nr, acc);
    assert_true(ns >= min_seeds);
}

static void test_volume(void **state)
{
    (void)state;
    replay("volume", fuzz_volume, 2);
    assert_int_equal(verdict("tests/fuzz/corpus/volume/sphere5.nii", fuzz_volume), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/volume/sphere6.nii.gz", fuzz_volume), 1);
    /* Empty and one-byte files are refused with a message, not a crash. */
    assert_int_equal(fuzz_volume((const uint8_t *)"", 0), 0);
    assert_int_equal(fuzz_volume((const uint8_t *)"\x1f", 1), 0);
}

static void test_medit(void **state)
{
    (void)state;
    replay("medit", fuzz_medit, 4);
    assert_int_equal(verdict("tests/fuzz/corpus/medit/one_tet.mesh", fuzz_medit), 1);
    assert_int_equal(
        verdict("tests/fuzz/corpus/medit/one_tet_tensor_sol.txt", fuzz_medit), 1);
    assert_int_equal(
        verdict("tests/fuzz/corpus/medit/one_tet_scalar_sol.txt", fuzz_medit), 1);
    assert_int_equal(
        verdict("tests/fuzz/corpus/medit/two_tets_comments.mesh", fuzz_medit), 1);
    static const char bad[] =
        "MeshVersionFormatted 2\nDimension 3\nVertices\n1\n0 0 0 0\n"
        "Tetrahedra\n1\n1 2 3 4 0\nEnd\n";
    assert_int_equal(fuzz_medit((const uint8_t *)bad, sizeof bad - 1), 0);
}

static void test_params(void **state)
{
    (void)state;
    replay("params", fuzz_params, 5);
    assert_int_equal(verdict("tests/fuzz/corpus/params/telm.json", fuzz_params), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/params/stages.json", fuzz_params), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/params/empty.json", fuzz_params), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/params/unknown.json", fuzz_params), 0);
    static const char neg[] = "{\"telm\": -1}";
    assert_int_equal(fuzz_params((const uint8_t *)neg, sizeof neg - 1), 0);
}

static void test_http(void **state)
{
    (void)state;
    replay("http", fuzz_http, 9);
    /* The Range parser on the cases the properties single out. */
    int64_t lo = 0, hi = 0;
    assert_int_equal(api_parse_range("bytes=0-99", 1000, &lo, &hi), 1);
    assert_true(lo == 0 && hi == 99);
    assert_int_equal(api_parse_range("bytes=-200", 1000, &lo, &hi), 1);
    assert_true(lo == 800 && hi == 999);
    assert_int_equal(api_parse_range("bytes=990-5000", 1000, &lo, &hi), 1);
    assert_true(lo == 990 && hi == 999);
    assert_int_equal(api_parse_range("bytes=1000-", 1000, &lo, &hi), -1);
    assert_int_equal(api_parse_range("bytes=0-1,4-5", 1000, &lo, &hi), 0);
    assert_int_equal(api_parse_range("bytes=5-4", 1000, &lo, &hi), 0);
    assert_int_equal(api_parse_range("bytes=-0", 1000, &lo, &hi), -1);
    char arg[2][64];
    assert_true(
        api_route_match("/v1/jobs/{}/outputs/{}", "/v1/jobs/a/outputs/mesh.vtu", arg));
    assert_string_equal(arg[0], "a");
    assert_string_equal(arg[1], "mesh.vtu");
    assert_false(api_route_match("/v1/jobs/{}", "/v1/jobs/", arg));
    assert_false(api_route_match("/v1/jobs/{}", "/v1/jobs/a/b", arg));
}

static void test_conn(void **state)
{
    (void)state;
    replay("conn", fuzz_conn, 8);
    assert_int_equal(verdict("tests/fuzz/corpus/conn/healthz", fuzz_conn), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/conn/smuggle_cl", fuzz_conn), 1);
    /* Nothing sent: the server closes without an answer. */
    assert_int_equal(fuzz_conn((const uint8_t *)"", 0), 0);
    conn_fuzz_teardown();
}

static void test_dicom(void **state)
{
    (void)state;
    replay("dicom", fuzz_dicom, 3);
    assert_int_equal(verdict("tests/fuzz/corpus/dicom/two_slices.bin", fuzz_dicom), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/dicom/enhanced.bin", fuzz_dicom), 1);
    assert_int_equal(verdict("tests/fuzz/corpus/dicom/gap.bin", fuzz_dicom), 0);
    assert_int_equal(fuzz_dicom((const uint8_t *)"", 0), 0);
    assert_int_equal(fuzz_dicom((const uint8_t *)"\x03\xff\xff", 3), 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_volume), cmocka_unit_test(test_medit),
        cmocka_unit_test(test_params), cmocka_unit_test(test_http),
        cmocka_unit_test(test_conn),   cmocka_unit_test(test_dicom),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
