/* GET /v1/openapi.json: the API's OpenAPI 3.1 document, built at run time
 * from what the daemon itself runs on, so it cannot drift from it:
 *
 *  - the paths and operations from the router's table (api_routes():
 *    method, path, query parameters, token, summary, statuses and bodies);
 *  - the job parameters (JobParams) from the core's descriptor table
 *    VT_PARAMS: key, type, enumeration names, default and description,
 *    and the ranges of vt_params_validate(), which is the one place that
 *    states them: each bound named by its refusal message is checked by
 *    calling the validator (through the JSON reader the API uses) just
 *    inside and just outside it, so the document states only the bounds
 *    the validator enforces, inclusive or exclusive as it enforces them;
 *  - the problem types (Problem) from api/problem.c's tables;
 *  - the response bodies from api/openapi.json, embedded in the binary at
 *    build time like the dashboard's files (api/ui.c).
 *
 * Built once (pthread_once) and served with an ETag.
 */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "http.h"
#include "paramjson.h"
#include "params.h"
#include "version.h"

__asm__(".section .rodata\n"
        ".balign 16\n"
        ".global api_openapi_base_start\n"
        "api_openapi_base_start:\n"
        ".incbin \"api/openapi.json\"\n"
        ".global api_openapi_base_end\n"
        "api_openapi_base_end:\n"
        ".byte 0\n"
        ".previous\n");
extern const char api_openapi_base_start[], api_openapi_base_end[];

#define PROBLEM_PREFIX "urn:voxtet:problem:"

/* ---- job parameters ---- */

/* Whether the API takes value v (a JSON number) for parameter d, every
 * other parameter at its default: the JSON reader, then the validator. */
static bool accepted(const struct vt_param_desc *d, double v, bool integer)
{
    struct vt_params p;
    vt_params_default(&p);
    json_t *x = integer ? json_integer((json_int_t)v) : json_real(v);
    json_t *obj = d->type == VT_PT_STAGES ? json_pack("{s[o]}", d->key, x)
                                          : json_pack("{so}", d->key, x);
    char msg[400];
    bool ok = obj && srv_params_from_json(obj, &p, msg, sizeof msg) == 0;
    json_decref(obj);
    struct vt_error ve;
    vt_error_clear(&ve);
    return ok && vt_params_validate(&p, &ve) == VT_OK;
}

/* The validator's refusal of an out-of-range value of d: NaN for a number
 * (or a stage), INT_MIN for an integer. */
static void refusal(const struct vt_param_desc *d, char *msg, size_t cap)
{
    struct vt_params p;
    vt_params_default(&p);
    char *field = (char *)&p + d->offset;
    if (d->type == VT_PT_DOUBLE) {
        *(double *)(void *)field = NAN;
    } else if (d->type == VT_PT_INT) {
        *(int *)(void *)field = INT_MIN;
    } else if (d->type == VT_PT_STAGES) {
        p.nstages = 1;
        p.stages[0] = NAN;
    }
    struct vt_error ve;
    vt_error_clear(&ve);
    msg[0] = '\0';
    if (vt_params_validate(&p, &ve) != VT_OK &&
        strncmp(ve.msg, d->key, strlen(d->key)) == 0)
        snprintf(msg, cap, "%s", ve.msg);
}

/* The largest integer in [lo, hi] the API takes, lo taken and the taken
 * values an interval (the JSON reader may cap what the validator allows). */
static double largest_int(const struct vt_param_desc *d, double lo, double hi)
{
    while (hi - lo > 1) {
        double mid = floor(lo + (hi - lo) / 2);
        if (accepted(d, mid, true))
            lo = mid;
        else
            hi = mid;
    }
    return accepted(d, hi, true) ? hi : lo;
}

/* Adds minimum / exclusiveMinimum / maximum / exclusiveMaximum to schema
 * for the range the validator enforces on d; nothing it does not. */
static void add_range(const struct vt_param_desc *d, json_t *schema)
{
    char msg[600];
    refusal(d, msg, sizeof msg);
    const char *rule = strstr(msg, "must be ");
    if (!rule)
        return;
    rule += 8;
    char op[3] = "";
    double lo, hi;
    int ilo, ihi;
    bool integer = d->type == VT_PT_INT;
    if (integer && sscanf(rule, "an integer from %d to %d", &ilo, &ihi) == 2) {
        lo = ilo;
        hi = ihi;
        if (accepted(d, lo, true) && !accepted(d, lo - 1, true))
            json_object_set_new(schema, "minimum", json_integer((json_int_t)lo));
        if (accepted(d, lo, true)) {
            double top = accepted(d, hi, true) ? hi : largest_int(d, lo, hi);
            if (!accepted(d, top + 1, true))
                json_object_set_new(schema, "maximum", json_integer((json_int_t)top));
        }
        return;
    }
    if (integer || sscanf(rule, "%2[<>=] %lf and <= %lf", op, &lo, &hi) != 3)
        return;
    if (accepted(d, lo, false) && !accepted(d, nextafter(lo, -INFINITY), false))
        json_object_set_new(schema, "minimum", json_real(lo));
    else if (!accepted(d, lo, false) && accepted(d, nextafter(lo, INFINITY), false))
        json_object_set_new(schema, "exclusiveMinimum", json_real(lo));
    if (accepted(d, hi, false) && !accepted(d, nextafter(hi, INFINITY), false))
        json_object_set_new(schema, "maximum", json_real(hi));
    else if (!accepted(d, hi, false) && accepted(d, nextafter(hi, -INFINITY), false))
        json_object_set_new(schema, "exclusiveMaximum", json_real(hi));
}

/* Whether x lies in the range add_range put on schema r. */
static bool in_range(const json_t *r, double x)
{
    const json_t *b;
    if ((b = json_object_get(r, "minimum")) && !(x >= json_number_value(b)))
        return false;
    if ((b = json_object_get(r, "exclusiveMinimum")) && !(x > json_number_value(b)))
        return false;
    if ((b = json_object_get(r, "maximum")) && !(x <= json_number_value(b)))
        return false;
    if ((b = json_object_get(r, "exclusiveMaximum")) && !(x < json_number_value(b)))
        return false;
    return true;
}

static json_t *param_schema(const struct vt_param_desc *d, json_t *def)
{
    json_t *s = json_object();
    switch (d->type) {
    case VT_PT_DOUBLE: {
        /* a default outside the range is a special value the validator
         * takes besides it (first_stage -1: automatic) */
        json_object_set_new(s, "type", json_string("number"));
        json_t *r = json_object();
        add_range(d, r);
        if (json_is_number(def) && !in_range(r, json_number_value(def)) &&
            accepted(d, json_number_value(def), false))
            json_object_set_new(s, "anyOf",
                                json_pack("[{sO} o]", "const", def, json_incref(r)));
        else
            json_object_update(s, r);
        json_decref(r);
        break;
    }
    case VT_PT_INT:
        json_object_set_new(s, "type", json_string("integer"));
        add_range(d, s);
        break;
    case VT_PT_BOOL:
        json_object_set_new(s, "type", json_string("boolean"));
        break;
    case VT_PT_ENUM: {
        json_t *names = json_array();
        for (int k = 0; d->enum_names[k]; k++)
            json_array_append_new(names, json_string(d->enum_names[k]));
        json_object_set_new(s, "type", json_string("string"));
        json_object_set_new(s, "enum", names);
        break;
    }
    case VT_PT_STAGES: {
        json_t *item = json_pack("{ss}", "type", "number");
        add_range(d, item);
        json_object_set_new(s, "type", json_string("array"));
        json_object_set_new(s, "items", item);
        json_object_set_new(s, "maxItems", json_integer(VT_MAX_STAGES));
        break;
    }
    }
    if (def)
        json_object_set(s, "default", def);
    json_object_set_new(s, "description", json_string(d->doc));
    return s;
}

static json_t *job_params_schema(void)
{
    struct vt_params p;
    vt_params_default(&p);
    json_t *defaults = srv_params_to_json(&p);
    json_t *props = json_object();
    for (size_t i = 0; i < VT_NPARAMS; i++)
        json_object_set_new(
            props, VT_PARAMS[i].key,
            param_schema(&VT_PARAMS[i], json_object_get(defaults, VT_PARAMS[i].key)));
    json_decref(defaults);
    return json_pack("{ss sb so ss}", "type", "object", "additionalProperties", 0,
                     "properties", props, "description",
                     "Job parameters (core/params.h); each one left out takes its "
                     "default. Rules across fields: hmin <= hmax when both are set; "
                     "0 for hmin, hmax and coarse_spacing means automatic from the "
                     "volume.");
}

/* ---- problems ---- */

static json_t *problem_schema(void)
{
    json_t *types = json_array();
    const char *slug, *title;
    int status;
    char type[96];
    for (size_t i = 0; api_problem_type(i, &slug, &status, &title); i++) {
        snprintf(type, sizeof type, PROBLEM_PREFIX "%s", slug);
        json_array_append_new(types, json_string(type));
    }
    return json_pack(
        "{ss s[sssss] s{s{ss so} s{ss} s{ss} s{ss} s{ss}} ss}", "type", "object",
        "required", "type", "title", "status", "detail", "request_id", "properties",
        "type", "type", "string", "enum", types, "title", "type", "string", "status",
        "type", "integer", "detail", "type", "string", "request_id", "type", "string",
        "description",
        "RFC 9457 problem details. Some problems add members: allow (405), estimate "
        "and limit (job-too-large), size (416), series (several-series), quota, used "
        "and limit, with adding for an upload (quota-exceeded, queue-quota-exceeded), "
        "existing_id and existing (external-id-taken), deleted (410, gone).");
}

/* "Problem: urn:...:a, urn:...:b" for the types a status can carry. */
static void problem_description(int want, char *out, size_t cap)
{
    const char *slug, *title;
    int status;
    size_t n = (size_t)snprintf(out, cap, "Problem:");
    for (size_t i = 0; api_problem_type(i, &slug, &status, &title); i++)
        if (status == want && n < cap)
            n += (size_t)snprintf(out + n, cap - n, "%s %s (%s)", n > 8 ? ";" : "", slug,
                                  title);
}

/* ---- operations ---- */

struct query_doc {
    const char *name;
    const char *schema; /* JSON text */
    const char *description;
};

static const struct query_doc query_docs[] = {
    {"status",
     "{\"type\":\"string\",\"enum\":[\"queued\",\"running\",\"succeeded\","
     "\"failed\",\"cancelled\"]}",
     "only the jobs in this state"},
    {"limit", "{\"type\":\"integer\",\"minimum\":1,\"maximum\":100,\"default\":20}",
     "items per page"},
    {"cursor", "{\"type\":\"string\"}", "the next_cursor of the previous page"},
    {"series", "{\"type\":\"string\"}",
     "the SeriesInstanceUID to take from an archive with several series"},
    {"dry_run", "{\"type\":\"string\",\"enum\":[\"true\",\"false\",\"1\",\"0\"]}",
     "true: validate and estimate the job, store nothing"},
    {"axis", "{\"type\":\"string\",\"enum\":[\"x\",\"y\",\"z\"],\"default\":\"z\"}",
     "the axis normal to the slice"},
    {"at", "{\"type\":\"number\",\"minimum\":0,\"maximum\":1,\"default\":0.5}",
     "the slice or plane position, a fraction of the box"},
    {"colour",
     "{\"type\":\"string\",\"enum\":[\"plain\",\"quality\",\"nonconformity\"],"
     "\"default\":\"plain\"}",
     "fill of the cut tets"},
    {"clip",
     "{\"type\":\"string\",\"enum\":[\"none\",\"x\",\"y\",\"z\"],\"default\":\"none\"}",
     "the axis normal to the clip plane; none: the whole box"},
    {"external_id",
     "{\"type\":\"string\",\"minLength\":1,\"maxLength\":128,"
     "\"pattern\":\"^[A-Za-z0-9._:-]+$\"}",
     "the caller's own id: on an upload, the volume's (unique per token, 409 "
     "external-id-taken otherwise); on a list, only the item that has it"},
    {"volume_id", "{\"type\":\"string\",\"format\":\"uuid\"}",
     "only the jobs of this volume"},
    /* repeatable (label* in the route table): an array, one per label */
    {"label",
     "{\"type\":\"array\",\"maxItems\":16,\"items\":{\"type\":\"string\","
     "\"pattern\":\"^[A-Za-z0-9][A-Za-z0-9._-]{0,62}:\"}}",
     "KEY:VALUE, repeatable: on an upload, the volume's labels; on a list, only the "
     "items with every one of them (AND); a key once"},
};

static const struct query_doc *query_doc(const char *name, size_t n)
{
    for (size_t i = 0; i < sizeof query_docs / sizeof query_docs[0]; i++)
        if (strlen(query_docs[i].name) == n && strncmp(query_docs[i].name, name, n) == 0)
            return &query_docs[i];
    return NULL;
}

/* The name of a {} segment from the segment before it. */
static const char *path_param_name(const char *prev, size_t n)
{
    if (n == 7 && strncmp(prev, "volumes", 7) == 0)
        return "volume_id";
    if (n == 4 && strncmp(prev, "jobs", 4) == 0)
        return "job_id";
    return "name";
}

static json_t *path_param(const char *name)
{
    json_t *schema = json_pack("{ss}", "type", "string");
    const char *doc = "the name of a file";
    if (strcmp(name, "name") != 0) {
        json_object_set_new(schema, "format", json_string("uuid"));
        doc = strcmp(name, "job_id") == 0 ? "a job's id" : "a volume's id";
    }
    return json_pack("{ss ss sb so ss}", "name", name, "in", "path", "required", 1,
                     "schema", schema, "description", doc);
}

/* "/v1/jobs/{}/outputs/{}" -> "/v1/jobs/{job_id}/outputs/{name}", and the
 * path parameters appended to params.  false when it does not fit. */
static bool openapi_path(const char *pattern, char *out, size_t cap, json_t *params)
{
    size_t o = 0, prev_n = 0;
    const char *prev = "";
    out[0] = '\0';
    for (const char *p = pattern; *p == '/';) {
        const char *seg = p + 1;
        size_t n = strcspn(seg, "/");
        int k;
        if (n == 2 && seg[0] == '{' && seg[1] == '}') {
            const char *name = path_param_name(prev, prev_n);
            k = snprintf(out + o, cap - o, "/{%s}", name);
            json_array_append_new(params, path_param(name));
        } else {
            k = snprintf(out + o, cap - o, "/%.*s", (int)n, seg);
        }
        if (k < 0 || (size_t)k >= cap - o)
            return false;
        o += (size_t)k;
        prev = seg;
        prev_n = n;
        p = seg + n;
    }
    return o > 0;
}

static const char *status_text(int status)
{
    switch (status) {
    case 200:
        return "OK";
    case 201:
        return "Created";
    case 202:
        return "Accepted";
    case 204:
        return "No Content";
    case 206:
        return "Partial Content";
    case 304:
        return "Not Modified (If-None-Match matched the ETag)";
    }
    return "";
}

/* The items of a sep-separated list of n bytes, each after prefix, as an
 * array of strings. */
static json_t *split_list(const char *list, size_t n, char sep, const char *prefix)
{
    json_t *out = json_array();
    for (const char *p = list; p < list + n;) {
        const char *e = memchr(p, sep, (size_t)(list + n - p));
        size_t k = e ? (size_t)(e - p) : (size_t)(list + n - p);
        char item[128];
        snprintf(item, sizeof item, "%s%.*s", prefix, (int)k, p);
        json_array_append_new(out, json_string(item));
        p += k + 1;
    }
    return out;
}

/* The body of a "CODE:BODY" reply: schemas joined by '|', or media types
 * joined by ','. */
static json_t *reply_content(const char *body, size_t n)
{
    json_t *content = json_object();
    size_t i;
    json_t *v;
    if (memchr(body, '/', n)) {
        json_t *types = split_list(body, n, ',', "");
        json_array_foreach(types, i, v)
        {
            json_object_set_new(content, json_string_value(v), json_object());
        }
        json_decref(types);
        return content;
    }
    json_t *refs = json_array();
    json_t *names = split_list(body, n, '|', "#/components/schemas/");
    json_array_foreach(names, i, v)
    {
        json_array_append_new(refs, json_pack("{sO}", "$ref", v));
    }
    json_decref(names);
    json_t *schema = json_array_size(refs) == 1 ? json_incref(json_array_get(refs, 0))
                                                : json_pack("{sO}", "oneOf", refs);
    json_decref(refs);
    json_object_set_new(content, "application/json", json_pack("{so}", "schema", schema));
    return content;
}

static int cmp_int(const void *a, const void *b)
{
    return *(const int *)a - *(const int *)b;
}

struct header_doc {
    const char *name, *description;
};

static const struct header_doc header_docs[] = {
    {"X-Request-Id",
     "the request's id (the client's X-Request-Id when usable): quote it"},
    {"WWW-Authenticate", "Bearer realm=\"voxtet\""},
    {"ETag", "strong validator: send it as If-None-Match to get 304 while unchanged"},
    {"Location", "the path of the resource created (or found again)"},
    {"Retry-After", "seconds to wait before sending the request again"},
    {"Content-Digest", "sha-256=:BASE64: of this message's content (RFC 9530)"},
    {"Repr-Digest", "sha-256=:BASE64: of the whole representation (RFC 9530)"},
    {"Content-Encoding", "gzip, for an ASCII format when Accept-Encoding takes it"},
    {"Vary", "Accept-Encoding (the ASCII formats)"},
    {"Accept-Ranges", "bytes"},
    {"Content-Range", "bytes FIRST-LAST/SIZE (206), bytes */SIZE (416)"},
};

/* Adds the headers of a ';'-separated list of n bytes ("ETag;Vary?": a
 * trailing '?' when not always sent) to headers; false for a name the
 * table does not document. */
static bool add_headers(json_t *headers, const char *list, size_t n)
{
    json_t *names = split_list(list, n, ';', "");
    size_t i;
    json_t *v;
    bool ok = true;
    json_array_foreach(names, i, v)
    {
        char name[64];
        snprintf(name, sizeof name, "%s", json_string_value(v));
        size_t len = strlen(name);
        bool optional = len && name[len - 1] == '?';
        if (optional)
            name[len - 1] = '\0';
        const struct header_doc *h = NULL;
        for (size_t k = 0; k < sizeof header_docs / sizeof header_docs[0]; k++)
            if (strcmp(header_docs[k].name, name) == 0)
                h = &header_docs[k];
        if (!h) {
            ok = false;
            continue;
        }
        json_object_set_new(headers, name,
                            json_pack("{ss sb s{ss}}", "description", h->description,
                                      "required", !optional, "schema", "type", "string"));
    }
    json_decref(names);
    return ok;
}

/* One entry of a route's replies: "CODE[:BODY][;HEADER...]". */
struct reply {
    int code;
    const char *body, *hdrs;
    size_t blen, hlen;
};

static size_t parse_replies(const struct api_route *rt, struct reply *out, size_t cap)
{
    size_t nc = 0;
    for (const char *p = rt->replies; p && *p && nc < cap;) {
        size_t k = strcspn(p, " ");
        const char *semi = memchr(p, ';', k), *colon = memchr(p, ':', k);
        const char *bend = semi ? semi : p + k;
        out[nc] = (struct reply){.code = atoi(p)};
        if (colon && colon < bend) {
            out[nc].body = colon + 1;
            out[nc].blen = (size_t)(bend - colon - 1);
        }
        if (semi) {
            out[nc].hdrs = semi + 1;
            out[nc].hlen = (size_t)(p + k - semi - 1);
        }
        nc++;
        p += k;
        while (*p == ' ')
            p++;
    }
    return nc;
}

/* The responses of a route: its own replies and the router's refusals,
 * each with the headers it sends; NULL for a header nobody documented. */
static json_t *responses(const struct api_route *rt)
{
    struct reply rp[32];
    size_t nc = parse_replies(rt, rp, 27);
    bool json = rt->body == API_BODY_JSON;
    int extra[5] = {400, 500, rt->auth ? 401 : 0, json ? 413 : 0, json ? 415 : 0};
    for (int e = 0; e < 5; e++) {
        bool have = !extra[e];
        for (size_t i = 0; i < nc; i++)
            have = have || rp[i].code == extra[e];
        if (!have)
            rp[nc++] = (struct reply){.code = extra[e]};
    }
    /* sort by status, keeping each status's bodies together */
    int order[32];
    for (size_t i = 0; i < nc; i++)
        order[i] = rp[i].code * 64 + (int)i;
    qsort(order, nc, sizeof order[0], cmp_int);
    json_t *out = json_object();
    bool ok = true;
    for (size_t oi = 0; oi < nc; oi++) {
        const struct reply *y = &rp[order[oi] % 64];
        char key[8], desc[600];
        snprintf(key, sizeof key, "%d", y->code);
        if (json_object_get(out, key))
            continue;
        json_t *resp, *headers = json_object();
        add_headers(headers, "X-Request-Id", 12);
        if (y->code >= 400) {
            problem_description(y->code, desc, sizeof desc);
            resp = json_pack("{ss s{s{s{ss}}}}", "description", desc, "content",
                             "application/problem+json", "schema", "$ref",
                             "#/components/schemas/Problem");
            if (y->code == 401)
                add_headers(headers, "WWW-Authenticate", 16);
        } else {
            resp = json_pack("{ss}", "description", status_text(y->code));
            if (y->body)
                json_object_set_new(resp, "content", reply_content(y->body, y->blen));
        }
        if (y->hdrs)
            ok = add_headers(headers, y->hdrs, y->hlen) && ok;
        json_object_set_new(resp, "headers", headers);
        json_object_set_new(out, key, resp);
    }
    if (!ok) {
        json_decref(out);
        return NULL;
    }
    return out;
}

static json_t *request_body(const struct api_route *rt)
{
    if (rt->body == API_BODY_UPLOAD)
        return json_pack(
            "{sb ss s{s{} s{} s{} s{}}}", "required", 1, "description",
            "the file as the raw body: NIfTI (application/octet-stream), or a DICOM "
            "series as application/zip or application/x-tar (plain or compressed)",
            "content", "application/octet-stream", "application/gzip", "application/zip",
            "application/x-tar");
    if (rt->body != API_BODY_JSON)
        return NULL;
    if (rt->handler == api_jobs_create)
        return json_pack("{sb s{s{s{ss}}}}", "required", 1, "content", "application/json",
                         "schema", "$ref", "#/components/schemas/JobRequest");
    return json_pack("{sb ss s{s{s{ss}}}}", "required", 0, "description",
                     "an optional JSON object; its members are not read", "content",
                     "application/json", "schema", "type", "object");
}

static json_t *operation(const struct api_route *rt, json_t *path_params)
{
    json_t *params = json_deep_copy(path_params);
    for (const char *p = rt->query; p && *p;) {
        size_t k = strcspn(p, " ");
        bool many = k > 1 && p[k - 1] == '*'; /* repeatable */
        const struct query_doc *q = query_doc(p, many ? k - 1 : k);
        json_t *schema = q ? json_loads(q->schema, 0, NULL) : NULL;
        if (!schema) {
            json_decref(params);
            return NULL; /* a query parameter nobody documented */
        }
        json_t *param = json_pack("{ss ss so ss}", "name", q->name, "in", "query",
                                  "schema", schema, "description", q->description);
        if (many) {
            json_object_set_new(param, "style", json_string("form"));
            json_object_set_new(param, "explode", json_true());
        }
        json_array_append_new(params, param);
        p += k;
        while (*p == ' ')
            p++;
    }
    json_t *security = rt->auth ? json_pack("[{s[]}]", "bearer")
                       : rt->handler == api_health_metrics
                           ? json_pack("[{}{s[]}]", "bearer")
                           : json_array();
    json_t *op =
        json_pack("{ss ss so so so}", "operationId", rt->op, "summary", rt->summary,
                  "security", security, "parameters", params, "responses", responses(rt));
    json_t *rb = request_body(rt);
    if (op && rb)
        json_object_set_new(op, "requestBody", rb);
    return op;
}

static json_t *paths(void)
{
    size_t n;
    const struct api_route *rt = api_routes(&n);
    json_t *out = json_object();
    for (size_t i = 0; out && i < n; i++) {
        char path[256];
        json_t *pp = json_array();
        json_t *op = NULL;
        if (openapi_path(rt[i].pattern, path, sizeof path, pp))
            op = operation(&rt[i], pp);
        json_decref(pp);
        if (!op) {
            json_decref(out);
            return NULL;
        }
        char method[12];
        size_t k = 0;
        for (; rt[i].method[k] && k + 1 < sizeof method; k++)
            method[k] = (char)(rt[i].method[k] | 0x20); /* ASCII lower case */
        method[k] = '\0';
        json_t *item = json_object_get(out, path);
        if (!item) {
            item = json_object();
            json_object_set_new(out, path, item);
        }
        json_object_set_new(item, method, op);
    }
    return out;
}

/* ---- the document ---- */

static char *doc_text;
static char doc_etag[40];
static pthread_once_t doc_once = PTHREAD_ONCE_INIT;

static void build(void)
{
    json_error_t je;
    json_t *doc =
        json_loadb(api_openapi_base_start,
                   (size_t)(api_openapi_base_end - api_openapi_base_start), 0, &je);
    json_t *schemas = json_object_get(json_object_get(doc, "components"), "schemas");
    json_t *ps = paths();
    if (!json_is_object(schemas) || !ps) {
        json_decref(ps);
        json_decref(doc);
        return;
    }
    json_t *info = json_object_get(doc, "info");
    json_object_set_new(info, "version", json_string(srv_version()));
    json_object_set_new(schemas, "JobParams", job_params_schema());
    json_object_set_new(schemas, "Problem", problem_schema());
    json_object_set_new(doc, "paths", ps);
    doc_text = json_dumps(doc, JSON_INDENT(1) | JSON_PRESERVE_ORDER);
    json_decref(doc);
    if (doc_text)
        api_etag(doc_text, strlen(doc_text), doc_etag);
}

enum MHD_Result api_openapi_get(struct api_req *r)
{
    pthread_once(&doc_once, build);
    if (!doc_text)
        return api_problem(r, 500, NULL, "the OpenAPI document could not be built");
    bool fresh = api_etag_match(api_header(r, "If-None-Match"), doc_etag);
    struct MHD_Response *resp = MHD_create_response_from_buffer(
        fresh ? 0 : strlen(doc_text), doc_text, MHD_RESPMEM_PERSISTENT);
    if (!resp)
        return MHD_NO;
    if (!fresh)
        MHD_add_response_header(resp, "Content-Type", "application/json");
    MHD_add_response_header(resp, "ETag", doc_etag);
    MHD_add_response_header(resp, "Cache-Control", "no-cache");
    return api_reply(r, fresh ? 304 : 200, resp);
}
