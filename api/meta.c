/* The caller's ids and labels, and the 410 of retention; see meta.h.
 *
 * Labels are kept as compact JSON with sorted keys, so equal sets are
 * equal texts (the idempotency hash of a job covers them) and the stores'
 * filters read them as they are.  A refusal names the field and the rule,
 * never the value, because the value may come from a patient record.
 */
#include "meta.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static bool id_char(unsigned char c)
{
    return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
           c == '.' || c == '_' || c == '-' || c == ':';
}

bool api_meta_external_id(struct api_req *r, const char *where, const char *v, char *out,
                          enum MHD_Result *rc)
{
    size_t n = v ? strlen(v) : 0;
    bool ok = n >= 1 && n <= SRV_EXTERNAL_ID_MAX;
    for (size_t i = 0; ok && i < n; i++)
        ok = id_char((unsigned char)v[i]);
    if (!ok) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "%s: 1 to %d characters of A-Z a-z 0-9 . _ - : (got %zu "
                                "characters%s)",
                                where, SRV_EXTERNAL_ID_MAX, n,
                                n >= 1 && n <= SRV_EXTERNAL_ID_MAX ? ", one not allowed"
                                                                   : "");
        return false;
    }
    memcpy(out, v, n + 1);
    return true;
}

/* NULL when k (n bytes) is a label key; else what is wrong with it. */
static const char *key_problem(const char *k, size_t n)
{
    if (n < 1 || n > SRV_LABEL_KEY_MAX)
        return "a key has 1 to 63 characters";
    unsigned char c0 = (unsigned char)k[0];
    if (!((c0 >= 'A' && c0 <= 'Z') || (c0 >= 'a' && c0 <= 'z') ||
          (c0 >= '0' && c0 <= '9')))
        return "a key starts with a letter or digit";
    for (size_t i = 0; i < n; i++)
        if (!id_char((unsigned char)k[i]) || k[i] == ':')
            return "a key is made of A-Z a-z 0-9 . _ -";
    return NULL;
}

/* NULL when v (n bytes, valid UTF-8) is a label value; else the rule. */
static const char *value_problem(const char *v, size_t n)
{
    if (n > SRV_LABEL_VALUE_MAX)
        return "a value has at most 128 bytes of UTF-8";
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)v[i];
        /* C0, DEL, and C1 (U+0080..U+009F, encoded C2 80..C2 9F) */
        if (c < 0x20 || c == 0x7f ||
            (c == 0xc2 && i + 1 < n && (unsigned char)v[i + 1] >= 0x80 &&
             (unsigned char)v[i + 1] <= 0x9f))
            return "a value has no control characters";
    }
    return NULL;
}

/* obj as the stored text: compact, sorted keys; "" when empty. */
static bool labels_text(struct api_req *r, json_t *obj, char *out, enum MHD_Result *rc)
{
    out[0] = '\0';
    if (json_object_size(obj) == 0)
        return true;
    char *text = json_dumps(obj, JSON_COMPACT | JSON_SORT_KEYS);
    size_t n = text ? strlen(text) : 0;
    if (!text || n >= SRV_LABELS_TEXT_MAX) {
        free(text);
        *rc = api_problem(r, 500, NULL, "out of memory");
        return false;
    }
    memcpy(out, text, n + 1);
    free(text);
    return true;
}

bool api_meta_labels_json(struct api_req *r, json_t *labels, char *out,
                          enum MHD_Result *rc)
{
    out[0] = '\0';
    if (!labels || json_is_null(labels))
        return true;
    if (!json_is_object(labels)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "labels: expected an object of strings (key: value)");
        return false;
    }
    if (json_object_size(labels) > SRV_LABELS_MAX) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "labels: at most %d labels (got %zu)", SRV_LABELS_MAX,
                                json_object_size(labels));
        return false;
    }
    const char *k;
    json_t *v;
    json_object_foreach(labels, k, v)
    {
        const char *why = key_problem(k, strlen(k));
        if (why) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "labels: %s (key of %zu characters)", why, strlen(k));
            return false;
        }
        if (!json_is_string(v)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "labels.%s: expected a string", k);
            return false;
        }
        if ((why = value_problem(json_string_value(v), json_string_length(v))) != NULL) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL, "labels.%s: %s", k,
                                    why);
            return false;
        }
    }
    return labels_text(r, labels, out, rc);
}

struct label_scan {
    json_t *obj;
    char why[200];
};

static enum MHD_Result scan_label(void *cls, enum MHD_ValueKind kind, const char *key,
                                  const char *value)
{
    struct label_scan *s = cls;
    (void)kind;
    if (strcmp(key, "label") != 0)
        return MHD_YES;
    const char *colon = value ? strchr(value, ':') : NULL;
    if (!colon) {
        snprintf(s->why, sizeof s->why, "label: expected KEY:VALUE");
        return MHD_NO;
    }
    size_t kn = (size_t)(colon - value);
    const char *why = key_problem(value, kn);
    if (why) {
        snprintf(s->why, sizeof s->why, "label: %s (key of %zu characters)", why, kn);
        return MHD_NO;
    }
    char k[SRV_LABEL_KEY_MAX + 1];
    memcpy(k, value, kn);
    k[kn] = '\0';
    if (json_object_get(s->obj, k)) {
        snprintf(
            s->why, sizeof s->why,
            "label: the key %s is given twice (a volume or job has one value per key)",
            k);
        return MHD_NO;
    }
    json_t *js = json_string(colon + 1); /* NULL when not valid UTF-8 */
    why = js ? value_problem(colon + 1, strlen(colon + 1)) : "a value is UTF-8";
    if (why) {
        json_decref(js);
        snprintf(s->why, sizeof s->why, "label %s: %s", k, why);
        return MHD_NO;
    }
    json_object_set_new(s->obj, k, js);
    if (json_object_size(s->obj) > SRV_LABELS_MAX) {
        snprintf(s->why, sizeof s->why, "label: at most %d labels", SRV_LABELS_MAX);
        return MHD_NO;
    }
    return MHD_YES;
}

bool api_meta_labels_query(struct api_req *r, char *out, enum MHD_Result *rc)
{
    struct label_scan s = {.obj = json_object()};
    out[0] = '\0';
    if (!s.obj) {
        *rc = api_problem(r, 500, NULL, "out of memory");
        return false;
    }
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, scan_label, &s);
    bool ok = !s.why[0];
    if (!ok)
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL, "%s", s.why);
    else
        ok = labels_text(r, s.obj, out, rc);
    json_decref(s.obj);
    return ok;
}

json_t *api_meta_labels_doc(const char *text)
{
    json_t *o = text && *text ? json_loads(text, 0, NULL) : NULL;
    return json_is_object(o) ? o : (json_decref(o), json_object());
}

bool api_meta_retain_days(struct api_req *r, json_t *v, int64_t *ms, enum MHD_Result *rc)
{
    double d = json_is_number(v) ? json_number_value(v) : NAN;
    /* 36500 days, about a century: far beyond any record-keeping rule,
     * and the milliseconds stay exact in a double. */
    if (!(d > 0 && d <= 36500)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "retain_days: a number of days > 0 and <= 36500 "
                                "(fractions allowed)");
        return false;
    }
    double m = ceil(d * 86400000.0);
    *ms = m < 1 ? 1 : (int64_t)m;
    return true;
}

bool api_meta_gone(struct api_req *r, bool volume, const char *id, const char *what,
                   enum MHD_Result *rc)
{
    int64_t deleted = 0;
    if (!api_is_uuid(id) || srv_jobstore_expired_get(r->deps->store, r->tenant, id,
                                                     volume, &deleted, NULL) != SRV_OK)
        return false;
    json_t *when = api_time(deleted);
    char date[40];
    snprintf(date, sizeof date, "%s", json_string_value(when));
    *rc = api_problem_typed(r, 410, NULL, json_pack("{so}", "deleted", when),
                            "%s: deleted on %s by the server's retention period%s", what,
                            date, volume ? "" : " (with its outputs)");
    return true;
}

enum MHD_Result api_meta_missing(struct api_req *r, bool volume, const char *id,
                                 enum srv_status st, const struct srv_error *err,
                                 const char *what)
{
    enum MHD_Result rc;
    if (st == SRV_ENOTFOUND && api_meta_gone(r, volume, id, what, &rc))
        return rc;
    return api_problem_srv(r, st, err, what);
}

enum MHD_Result api_meta_taken(struct api_req *r, bool volume, const char *external_id)
{
    struct srv_list_filter f = {
        .tenant = r->tenant, .state = -1, .limit = 1, .external_id = external_id};
    char id[37] = "";
    size_t n = 0;
    if (volume) {
        struct srv_volume_rec *a = NULL;
        if (srv_jobstore_volume_find(r->deps->store, &f, &a, &n, NULL) == SRV_OK && n)
            snprintf(id, sizeof id, "%s", a[0].id);
        free(a);
    } else {
        struct srv_job_rec *a = NULL;
        if (srv_jobstore_job_find(r->deps->store, &f, &a, &n, NULL) == SRV_OK && n)
            snprintf(id, sizeof id, "%s", a[0].id);
        srv_job_rec_array_free(a, n);
    }
    const char *kind = volume ? "volume" : "job";
    if (!id[0]) /* deleted in between: the request may simply be sent again */
        return api_problem_typed(r, 409, "external-id-taken", NULL,
                                 "external_id: another %s of this token had it a moment "
                                 "ago; send the request again",
                                 kind);
    char href[64];
    snprintf(href, sizeof href, "/v1/%ss/%s", kind, id);
    return api_problem_typed(r, 409, "external-id-taken",
                             json_pack("{ss ss}", "existing_id", id, "existing", href),
                             "external_id: %s %s of this token already has it", kind, id);
}
