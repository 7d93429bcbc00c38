/* libFuzzer target: job parameters from JSON, as POST /v1/jobs takes them:
 * the "params" object through srv_params_from_json() over the defaults,
 * then vt_params_validate().
 *
 * The input is any byte string given to jansson (so the fuzzer reaches the
 * parameter code with objects of every shape).  Properties: a refusal has
 * a message naming a field ("params.KEY: ..."); an accepted and valid set
 * survives a round trip, srv_params_to_json() then srv_params_from_json()
 * on fresh defaults giving the same document, which is what the server
 * relies on when it stores the parameters as applied and reads them back
 * in the worker.
 */
#include <jansson.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fuzz_util.h"
#include "paramjson.h"
#include "params.h"

static int fuzz_params(const uint8_t *data, size_t n)
{
    json_t *obj = json_loadb((const char *)data, n, JSON_REJECT_DUPLICATES, NULL);
    if (!obj)
        return 0;
    struct vt_params p;
    vt_params_default(&p);
    char msg[400] = "";
    int ok = 0;
    if (srv_params_from_json(obj, &p, msg, sizeof msg) != 0) {
        FUZZ_CHECK(strncmp(msg, "params", 6) == 0 && strlen(msg) > 8);
        goto done;
    }
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_params_validate(&p, &ve) != VT_OK) {
        FUZZ_CHECK(ve.code == VT_EPARAM && ve.msg[0] != '\0');
        goto done;
    }
    json_t *a = srv_params_to_json(&p);
    FUZZ_CHECK(a != NULL);
    struct vt_params q;
    vt_params_default(&q);
    char msg2[400] = "";
    FUZZ_CHECK(srv_params_from_json(a, &q, msg2, sizeof msg2) == 0);
    FUZZ_CHECK(vt_params_validate(&q, NULL) == VT_OK);
    json_t *b = srv_params_to_json(&q);
    char *sa = json_dumps(a, JSON_SORT_KEYS | JSON_COMPACT);
    char *sb = json_dumps(b, JSON_SORT_KEYS | JSON_COMPACT);
    FUZZ_CHECK(sa && sb && strcmp(sa, sb) == 0);
    free(sa);
    free(sb);
    json_decref(a);
    json_decref(b);
    ok = 1;
done:
    json_decref(obj);
    return ok;
}

#ifndef FUZZ_NO_ENTRY
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n)
{
    fuzz_params(data, n);
    return 0;
}
#endif
