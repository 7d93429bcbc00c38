/* Tests of the server's small modules: SHA-256 against the FIPS 180-4
 * example vectors (and every split of a streamed message), bearer-token
 * parsing and hashing, configuration precedence (defaults < environment <
 * flags) and its error messages, and parameter JSON parsing, which must
 * name the offending field. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "config.h"
#include "paramjson.h"
#include "sha256.h"
#include "token.h"

static void test_sha256_vectors(void **state)
{
    (void)state;
    char hex[65];
    srv_sha256_hex("", 0, hex);
    assert_string_equal(
        hex, "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
    srv_sha256_hex("abc", 3, hex);
    assert_string_equal(
        hex, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    const char *m448 = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    srv_sha256_hex(m448, strlen(m448), hex);
    assert_string_equal(
        hex, "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
    /* One million 'a', streamed in uneven pieces. */
    struct srv_sha256 s;
    uint8_t d[32];
    char buf[997];
    memset(buf, 'a', sizeof buf);
    srv_sha256_init(&s);
    size_t left = 1000000;
    while (left) {
        size_t k = left < sizeof buf ? left : sizeof buf;
        srv_sha256_update(&s, buf, k);
        left -= k;
    }
    srv_sha256_final(&s, d);
    srv_hex(d, 32, hex);
    assert_string_equal(
        hex, "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

static void test_sha256_splits(void **state)
{
    (void)state;
    /* 130 bytes cover every padding case (nbuf < 56, >= 56, block edges). */
    char msg[130], want[65], got[65];
    for (int i = 0; i < 130; i++)
        msg[i] = (char)(i * 7 + 3);
    for (size_t n = 0; n <= sizeof msg; n++) {
        srv_sha256_hex(msg, n, want);
        for (size_t cut = 0; cut <= n; cut += 13) {
            struct srv_sha256 s;
            uint8_t d[32];
            srv_sha256_init(&s);
            srv_sha256_update(&s, msg, cut);
            srv_sha256_update(&s, msg + cut, n - cut);
            srv_sha256_final(&s, d);
            srv_hex(d, 32, got);
            assert_string_equal(got, want);
        }
    }
}

static void test_tokens(void **state)
{
    (void)state;
    char t1[SRV_TOKEN_LEN + 1], t2[SRV_TOKEN_LEN + 1], out[128], h[65];
    assert_int_equal(srv_token_generate(t1, NULL), SRV_OK);
    assert_int_equal(srv_token_generate(t2, NULL), SRV_OK);
    assert_int_equal(strlen(t1), SRV_TOKEN_LEN);
    assert_memory_equal(t1, "vtk_", 4);
    assert_string_not_equal(t1, t2);
    srv_token_hash("abc", h);
    assert_string_equal(
        h, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    assert_int_equal(srv_token_from_header("Bearer  vtk_x ", out, sizeof out), 0);
    assert_string_equal(out, "vtk_x");
    assert_int_equal(srv_token_from_header("bearer vtk_y", out, sizeof out), 0);
    assert_string_equal(out, "vtk_y");
    assert_int_equal(srv_token_from_header("Basic dXNlcg==", out, sizeof out), -1);
    assert_int_equal(srv_token_from_header("Bearer ", out, sizeof out), -1);
    assert_int_equal(srv_token_from_header(NULL, out, sizeof out), -1);
    assert_int_equal(srv_token_from_header("Bearer 0123456789", out, 5), -1);
}

static void test_config(void **state)
{
    (void)state;
    struct srv_config c;
    struct srv_error err;
    srv_config_default(&c);
    assert_string_equal(c.listen, "127.0.0.1:8080");
    assert_string_equal(c.data_dir, "./var");
    assert_true(c.workers >= 1);
    setenv("VOXTET_WORKERS", "3", 1);
    setenv("VOXTET_LISTEN", "127.0.0.1:9000", 1);
    char *argv[] = {"voxtetd", "--listen", "127.0.0.1:9100", "--max-upload-mb=7", NULL};
    assert_int_equal(srv_config_load(&c, 4, argv, 1, &err), SRV_OK);
    assert_int_equal(c.workers, 3); /* from the environment */
    assert_string_equal(c.listen_host, "127.0.0.1");
    assert_int_equal(c.listen_port, 9100); /* the flag wins */
    assert_int_equal(c.max_upload_mb, 7);
    unsetenv("VOXTET_LISTEN");
    setenv("VOXTET_WORKERS", "0", 1);
    srv_config_default(&c);
    assert_int_equal(srv_config_load(&c, 1, argv, 1, &err), SRV_EUSAGE);
    assert_non_null(strstr(err.msg, "VOXTET_WORKERS"));
    unsetenv("VOXTET_WORKERS");
    char *bad1[] = {"voxtetd", "--nope", NULL};
    assert_int_equal(srv_config_load(&c, 2, bad1, 1, &err), SRV_EUSAGE);
    assert_non_null(strstr(err.msg, "--nope"));
    char *bad2[] = {"voxtetd", "--workers", NULL};
    assert_int_equal(srv_config_load(&c, 2, bad2, 1, &err), SRV_EUSAGE);
    assert_non_null(strstr(err.msg, "missing value"));
    char *bad3[] = {"voxtetd", "--listen", "localhost", NULL};
    assert_int_equal(srv_config_load(&c, 3, bad3, 1, &err), SRV_EUSAGE);
    char *bad4[] = {"voxtetd", "--tls-cert", "a.pem", NULL};
    srv_config_default(&c);
    assert_int_equal(srv_config_load(&c, 3, bad4, 1, &err), SRV_EUSAGE);
    assert_non_null(strstr(err.msg, "--tls-key"));
}

static int parse(const char *text, struct vt_params *p, char *msg)
{
    json_t *j = json_loads(text, 0, NULL);
    assert_non_null(j);
    vt_params_default(p);
    int rc = srv_params_from_json(j, p, msg, 400);
    json_decref(j);
    return rc;
}

static void test_params_json(void **state)
{
    (void)state;
    struct vt_params p, q;
    char msg[400];
    assert_int_equal(parse("{\"telm\": 2, \"iso\": true, \"initial\": \"dual\", "
                           "\"stages\": [10, 5, 2.5], \"swap_max\": 7}",
                           &p, msg),
                     0);
    assert_true(p.telm == 2.0 && p.iso && p.initial == VT_INITIAL_DUAL);
    assert_int_equal(p.nstages, 3);
    assert_true(p.stages[2] == 2.5);
    assert_int_equal(p.swap_max, 7);
    assert_true(p.stretch == 20.0); /* untouched default */
    assert_int_equal(parse("{\"telmm\": 2}", &p, msg), -1);
    assert_string_equal(msg, "params.telmm: unknown parameter");
    assert_int_equal(parse("{\"telm\": \"2\"}", &p, msg), -1);
    assert_string_equal(msg, "params.telm: expected a number, got string");
    assert_int_equal(parse("{\"swap_max\": 2.5}", &p, msg), -1);
    assert_string_equal(msg, "params.swap_max: expected an integer, got 2.5");
    /* A whole float is the integer (encoders write 3.0 for 3). */
    assert_int_equal(parse("{\"swap_max\": 3.0}", &p, msg), 0);
    assert_int_equal(p.swap_max, 3);
    assert_int_equal(parse("{\"iso\": 1}", &p, msg), -1);
    assert_string_equal(msg, "params.iso: expected a boolean, got integer");
    assert_int_equal(parse("{\"initial\": \"fine\"}", &p, msg), -1);
    assert_string_equal(msg, "params.initial: must be one of 'coarse', 'dual'");
    assert_int_equal(parse("{\"stages\": [1, \"x\"]}", &p, msg), -1);
    assert_string_equal(msg, "params.stages[1]: expected a number, got string");
    assert_int_equal(parse("{\"stages\": [1,1,1,1,1,1,1,1,1]}", &p, msg), -1);
    assert_non_null(strstr(msg, "at most 8"));
    /* Round trip: every field survives to_json -> from_json. */
    assert_int_equal(
        parse("{\"telm\": 3.25, \"metric_source\": \"mesh\", \"stages\": [4]}", &p, msg),
        0);
    json_t *j = srv_params_to_json(&p);
    assert_non_null(j);
    assert_int_equal(json_object_size(j), VT_NPARAMS);
    vt_params_default(&q);
    assert_int_equal(srv_params_from_json(j, &q, msg, sizeof msg), 0);
    json_decref(j);
    assert_memory_equal(&p, &q, sizeof p);
}

static void test_stats_json(void **state)
{
    (void)state;
    struct vt_stats st;
    memset(&st, 0, sizeof st);
    st.nv = 10;
    st.nt = 27;
    st.len_mean = NAN; /* an empty statistic must not produce invalid JSON */
    st.q_min = 0.25;
    st.phase = VT_PHASE_REFINE;
    st.progress = 0.5;
    json_t *j = srv_stats_to_json(&st);
    assert_non_null(j);
    assert_int_equal(json_integer_value(json_object_get(j, "tets")), 27);
    assert_true(json_is_null(json_object_get(json_object_get(j, "edge_length"), "mean")));
    assert_true(json_real_value(json_object_get(json_object_get(j, "quality"), "min")) ==
                0.25);
    assert_string_equal(json_string_value(json_object_get(j, "phase")), "refine");
    char *text = json_dumps(j, 0);
    assert_non_null(text);
    assert_null(strstr(text, "nan"));
    free(text);
    json_decref(j);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_sha256_vectors), cmocka_unit_test(test_sha256_splits),
        cmocka_unit_test(test_tokens),         cmocka_unit_test(test_config),
        cmocka_unit_test(test_params_json),    cmocka_unit_test(test_stats_json),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
