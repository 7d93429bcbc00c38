/* The libmicrohttpd glue: route table, request lifecycle, authentication,
 * body intake, reply helpers, access log and request metrics.
 *
 * Lifecycle of a request (MHD calls the access handler repeatedly):
 *  1. first call, headers only: match the route (404 / 405), authenticate
 *     (401), and check what can be checked before the body is read
 *     (Content-Type 415, Content-Length 413); a failure is answered at once,
 *     so a client sending "Expect: 100-continue" never uploads in vain;
 *  2. calls with body data: JSON is buffered up to API_MAX_JSON_BODY, an
 *     upload is streamed to a temporary file (api/volumes.c);
 *  3. the last call (no data): the handler runs and replies;
 *  4. the completion callback writes the access log line (route template,
 *     status, duration; never the body or client-supplied names), counts the
 *     request and frees it.
 * MHD runs a pool of polling threads; handlers are re-entrant and share
 * nothing but the thread-safe store, workers, metrics and log.
 */
#include <arpa/inet.h>
#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netinet/in.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#include <uuid/uuid.h>

#include "http.h"
#include "parse.h"
#include "token.h"
#include "ui.h"

struct api_server {
    struct MHD_Daemon *d;
    struct api_deps *deps;
    char *tls_cert, *tls_key;
    MHD_socket quiesced_fd;
    struct api_guard *guard;
};

#define OUTPUT_TYPES "application/octet-stream,text/plain,application/json"
#define UI_TYPES "text/html,text/javascript,text/css,image/svg+xml"
/* The digests only for jobs finished by a build that wrote their manifest;
 * Content-Digest with 200 only (a 206 carries a part). */
#define OUTPUT_HEADERS "ETag;Accept-Ranges;Repr-Digest?;Content-Encoding?;Vary?"

static const struct api_route routes[] = {
    {"GET", "/healthz", api_health_live, API_BODY_NONE, false, NULL, "getHealth",
     "Liveness: the process answers (the database is not touched)", "200:Health"},
    {"GET", "/readyz", api_health_ready, API_BODY_NONE, false, NULL, "getReady",
     "Readiness: the job store answers and the daemon is not draining", "200:Health 503"},
    {"GET", "/metrics", api_health_metrics, API_BODY_NONE, false, NULL, "getMetrics",
     "Prometheus metrics, text format 0.0.4 (a token only with --metrics-auth)",
     "200:text/plain 401"},
    {"POST", "/v1/volumes", api_volumes_create, API_BODY_UPLOAD, true,
     "series external_id label*", "createVolume",
     "Upload a volume: NIfTI-1/2 (.nii, .nii.gz) as the raw body, or one DICOM series "
     "as a zip or tar; the caller's external_id and labels as query parameters",
     "201:Volume;Location 409 413 415 422 503 507"},
    {"GET", "/v1/quota", api_quota_get, API_BODY_NONE, true, NULL, "getQuota",
     "The token's scheduling share, its quotas (running jobs, queued jobs, stored "
     "bytes) and what it uses of them",
     "200:Quota"},
    {"GET", "/v1/volumes", api_volumes_list, API_BODY_NONE, true,
     "external_id label* limit cursor", "listVolumes",
     "The token's volumes, newest first, optionally those with an external_id or "
     "labels",
     "200:VolumeList"},
    {"GET", "/v1/volumes/{}", api_volumes_get, API_BODY_NONE, true, NULL, "getVolume",
     "One volume", "200:Volume 404 410"},
    {"DELETE", "/v1/volumes/{}", api_volumes_delete, API_BODY_NONE, true, NULL,
     "deleteVolume", "Delete a volume no queued or running job uses", "204 404 409 410"},
    {"POST", "/v1/jobs", api_jobs_create, API_BODY_JSON, true, "dry_run", "createJob",
     "Queue a meshing job (201; 200 for a replayed Idempotency-Key), or with "
     "dry_run=true validate it and answer the estimate without queuing",
     "201:Job;Location;ETag 200:Job|DryRun;Location?;ETag? 404 409 410 422 "
     "429;Retry-After 503;Retry-After"},
    {"GET", "/v1/jobs", api_jobs_list, API_BODY_NONE, true,
     "status external_id volume_id label* limit cursor", "listJobs",
     "The token's jobs, newest first, optionally filtered (304 while none changed)",
     "200:JobList;ETag 304;ETag"},
    {"GET", "/v1/jobs/{}", api_jobs_get, API_BODY_NONE, true, NULL, "getJob",
     "One job: status, progress, latest statistics, outputs",
     "200:Job;ETag 304;ETag 404 410"},
    {"DELETE", "/v1/jobs/{}", api_jobs_delete, API_BODY_NONE, true, NULL, "deleteJob",
     "Delete a job and its outputs (a running one is stopped)", "204 404 410"},
    {"GET", "/v1/jobs/{}/progress", api_jobs_progress, API_BODY_NONE, true, NULL,
     "getJobProgress", "The statistics after every phase of the current attempt",
     "200:Progress 404 410"},
    {"POST", "/v1/jobs/{}/cancel", api_jobs_cancel, API_BODY_JSON, true, NULL,
     "cancelJob", "Cancel a queued or running job", "202:Job;ETag 404 409 410"},
    {"GET", "/v1/jobs/{}/outputs/{}", api_outputs_get, API_BODY_NONE, true, NULL,
     "getJobOutput",
     "Download an output of a succeeded job (Range, ETag, Content-Digest; gzip for "
     "the ASCII formats)",
     "200:" OUTPUT_TYPES ";Content-Digest?;" OUTPUT_HEADERS " 206:" OUTPUT_TYPES
     ";Content-Range;" OUTPUT_HEADERS " 304;ETag 404 409 410 416;Content-Range"},
    {"GET", "/v1/jobs/{}/deliveries", api_jobs_deliveries, API_BODY_NONE, true, NULL,
     "getJobDeliveries",
     "The job's webhook events and every delivery attempt of each (status, time, next "
     "attempt)",
     "200:DeliveryList 404"},
    {"GET", "/v1/nodes", api_nodes_list, API_BODY_NONE, true, NULL, "listNodes",
     "The voxtetd processes sharing the job store (an admin token only)",
     "200:NodeList 403"},
    /* the dashboard (api/ui.h) */
    {"GET", "/", api_ui_index, API_BODY_NONE, false, NULL, "getDashboard",
     "The web dashboard's page", "200:text/html;ETag 304;ETag"},
    {"GET", "/ui/{}", api_ui_asset, API_BODY_NONE, false, NULL, "getDashboardFile",
     "A file of the web dashboard", "200:" UI_TYPES ";ETag 304;ETag 404"},
    {"GET", "/v1/params", api_params_list, API_BODY_NONE, true, NULL, "listParams",
     "The job parameters: key, type, default, description", "200:ParamList"},
    {"GET", "/v1/version", api_version_get, API_BODY_NONE, true, NULL, "getVersion",
     "The daemon's version and build", "200:Version"},
    {"GET", "/v1/openapi.json", api_openapi_get, API_BODY_NONE, false, NULL, "getOpenAPI",
     "This document", "200:application/json;ETag 304;ETag"},
    {"GET", "/v1/jobs/{}/preview.png", api_preview_png, API_BODY_NONE, true,
     "axis at colour", "getJobPreview",
     "A slice of the job's mesh over the image (succeeded jobs)",
     "200:image/png;ETag 304;ETag 404 409 410"},
    {"GET", "/v1/jobs/{}/surface.bin", api_surface_bin, API_BODY_NONE, true, "clip at",
     "getJobSurface",
     "The boundary of the mesh's tets below a plane, as little-endian arrays (api/ui.h)",
     "200:application/octet-stream;ETag 304;ETag 404 409 410"},
};
#define NROUTES (sizeof routes / sizeof routes[0])

static double mono_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Matches url against pattern, capturing {} segments. */
static bool match(const char *pattern, const char *url, char arg[2][64])
{
    int na = 0;
    const char *p = pattern, *u = url;
    while (*p && *u) {
        if (p[0] == '{' && p[1] == '}') {
            const char *end = strchr(u, '/');
            size_t n = end ? (size_t)(end - u) : strlen(u);
            if (n == 0 || n >= 64 || na >= 2)
                return false;
            memcpy(arg[na], u, n);
            arg[na][n] = '\0';
            na++;
            u += n;
            p += 2;
        } else if (*p == *u) {
            p++;
            u++;
        } else {
            return false;
        }
    }
    return *p == '\0' && *u == '\0';
}

const char *api_header(struct api_req *r, const char *name)
{
    return MHD_lookup_connection_value(r->conn, MHD_HEADER_KIND, name);
}

const char *api_query(struct api_req *r, const char *name)
{
    return MHD_lookup_connection_value(r->conn, MHD_GET_ARGUMENT_KIND, name);
}

enum MHD_Result api_reply(struct api_req *r, int status, struct MHD_Response *resp)
{
    MHD_add_response_header(resp, "X-Request-Id", r->id);
    if (r->close)
        MHD_add_response_header(resp, MHD_HTTP_HEADER_CONNECTION, "close");
    api_guard_busy(r->guard, r->gc);
    enum MHD_Result rc = MHD_queue_response(r->conn, (unsigned int)status, resp);
    MHD_destroy_response(resp);
    r->status = status;
    r->replied = true;
    return rc;
}

/* The reply text of body (stolen): indented, in insertion order, ending
 * with a newline (the buffer is sized n + 1); NULL when out of memory. */
static char *json_reply_text(json_t *body, size_t *n)
{
    char *text = body ? json_dumps(body, JSON_INDENT(2) | JSON_PRESERVE_ORDER) : NULL;
    json_decref(body);
    if (!text)
        return NULL;
    *n = strlen(text);
    text[*n] = '\n'; /* replaces the NUL */
    *n += 1;
    return text;
}

static enum MHD_Result reply_json_text(struct api_req *r, int status, char *text,
                                       size_t n, const char *etag, const char *location)
{
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(n, text, MHD_RESPMEM_MUST_FREE);
    if (!resp) {
        free(text);
        return MHD_NO;
    }
    MHD_add_response_header(resp, "Content-Type", "application/json");
    MHD_add_response_header(resp, "Cache-Control", "no-cache");
    if (etag)
        MHD_add_response_header(resp, "ETag", etag);
    if (location)
        MHD_add_response_header(resp, "Location", location);
    return api_reply(r, status, resp);
}

enum MHD_Result api_reply_json(struct api_req *r, int status, json_t *body,
                               const char *etag, const char *location)
{
    size_t n = 0;
    char *text = json_reply_text(body, &n);
    if (!text)
        return api_problem(r, 500, NULL, "out of memory building the reply");
    return reply_json_text(r, status, text, n, etag, location);
}

enum MHD_Result api_reply_json_tagged(struct api_req *r, int status, json_t *body,
                                      const char *location)
{
    size_t n = 0;
    char *text = json_reply_text(body, &n);
    if (!text)
        return api_problem(r, 500, NULL, "out of memory building the reply");
    char etag[40];
    api_etag(text, n, etag);
    if (status == 200 && api_etag_match(api_header(r, "If-None-Match"), etag)) {
        free(text);
        struct MHD_Response *resp =
            MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
        if (!resp)
            return MHD_NO;
        MHD_add_response_header(resp, "ETag", etag);
        return api_reply(r, 304, resp);
    }
    return reply_json_text(r, status, text, n, etag, location);
}

enum MHD_Result api_reply_empty(struct api_req *r, int status)
{
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
    if (!resp)
        return MHD_NO;
    return api_reply(r, status, resp);
}

/* The hash of the request's bearer token; false after the 401. */
static bool bearer_hash(struct api_req *r, char hash[65], enum MHD_Result *rc)
{
    char token[256];
    if (srv_token_from_header(api_header(r, "Authorization"), token, sizeof token) != 0) {
        *rc = api_problem(r, 401, NULL,
                          "send the header 'Authorization: Bearer TOKEN' "
                          "(tokens are made with 'voxtetd token create --name NAME')");
        return false;
    }
    srv_token_hash(token, hash);
    return true;
}

static enum MHD_Result unknown_token(struct api_req *r)
{
    return api_problem(r, 401, NULL, "the bearer token is not known to this server");
}

static bool authenticate(struct api_req *r, enum MHD_Result *rc)
{
    char hash[65];
    if (!bearer_hash(r, hash, rc))
        return false;
    struct srv_error err;
    enum srv_status st =
        srv_jobstore_token_auth(r->deps->store, hash, srv_now_ms(), &r->tenant, &err);
    if (st == SRV_ENOTFOUND) {
        *rc = unknown_token(r);
        return false;
    }
    if (st != SRV_OK) {
        *rc = api_problem_srv(r, st, &err, "authentication");
        return false;
    }
    return true;
}

/* authenticate() for a status poll (GET /v1/jobs/{id}): the token and
 * the job in one statement, the job kept for api_jobs_get.  A poll is the
 * request a client repeats most, and on a shared database each statement
 * is a round trip. */
static bool authenticate_job(struct api_req *r, enum MHD_Result *rc)
{
    char hash[65];
    if (!bearer_hash(r, hash, rc))
        return false;
    struct srv_error err;
    struct srv_job_rec j;
    bool token_ok = false;
    enum srv_status st = srv_jobstore_job_get_auth(
        r->deps->store, hash, srv_now_ms(), r->arg[0], &token_ok, &r->tenant, &j, &err);
    if (!token_ok && st == SRV_ENOTFOUND) {
        *rc = unknown_token(r);
        return false;
    }
    if (st != SRV_OK && st != SRV_ENOTFOUND) {
        *rc = api_problem_srv(r, st, &err, token_ok ? "job" : "authentication");
        return false;
    }
    if (st == SRV_OK && !(r->job = malloc(sizeof *r->job))) {
        srv_job_rec_cleanup(&j);
        *rc = api_problem(r, 500, NULL, "out of memory");
        return false;
    }
    if (st == SRV_OK)
        *r->job = j;
    r->job_read = true;
    r->job_st = st;
    return true;
}

/* Media type of the request without parameters, compared case-insensitively. */
static bool content_type_is(struct api_req *r, const char *want)
{
    const char *ct = api_header(r, "Content-Type");
    if (!ct)
        return false;
    size_t n = strlen(want);
    return strncasecmp(ct, want, n) == 0 &&
           (ct[n] == '\0' || ct[n] == ';' || ct[n] == ' ');
}

static int64_t content_length(struct api_req *r)
{
    const char *cl = api_header(r, "Content-Length");
    if (!cl)
        return -1;
    char *end;
    long long v = strtoll(cl, &end, 10);
    return *end || v < 0 ? -1 : v;
}

/* The framing and identity headers of a request, counted. */
struct head_scan {
    int host, content_length, transfer_encoding, authorization, expect;
    const char *te, *expect_value;
};

static enum MHD_Result scan_header(void *cls, enum MHD_ValueKind kind, const char *key,
                                   const char *value)
{
    struct head_scan *h = cls;
    (void)kind;
    if (strcasecmp(key, "Host") == 0) {
        h->host++;
    } else if (strcasecmp(key, "Content-Length") == 0) {
        h->content_length++;
    } else if (strcasecmp(key, "Transfer-Encoding") == 0) {
        h->transfer_encoding++;
        h->te = value;
    } else if (strcasecmp(key, "Authorization") == 0) {
        h->authorization++;
    } else if (strcasecmp(key, "Expect") == 0) {
        h->expect++;
        h->expect_value = value;
    }
    return MHD_YES;
}

/* The request target as sent: no raw space or control byte, and no
 * percent-encoded control byte (%00 would cut the decoded path short). */
static const char *bad_target(const char *raw)
{
    if (!raw)
        return NULL;
    for (const unsigned char *p = (const unsigned char *)raw; *p; p++) {
        if (*p <= 0x20 || *p == 0x7f)
            return "a space or control byte";
        if (p[0] == '%' && p[1] && p[2]) {
            int hi = p[1] >= '0' && p[1] <= '9' ? p[1] - '0' : -1;
            bool ctl = (hi == 0 || hi == 1) && isxdigit(p[2]);
            if (p[1] == '7' && (p[2] == 'f' || p[2] == 'F'))
                ctl = true;
            if (ctl)
                return p[1] == '0' && p[2] == '0' ? "an encoded NUL (%00)"
                                                  : "an encoded control byte";
        }
    }
    return NULL;
}

/* Refuses what a proxy in front could read differently from us: more than
 * one Content-Length, Content-Length with Transfer-Encoding, a transfer
 * coding other than chunked, several Host or Authorization headers, no
 * Host in HTTP/1.1, an Expect other than 100-continue, a target with
 * control bytes.  Framing errors also close the connection, so no byte of
 * an ambiguous body is ever read as the next request.  false after a reply. */
static bool check_framing(struct api_req *r, const char *version, enum MHD_Result *rc)
{
    struct head_scan h;
    memset(&h, 0, sizeof h);
    MHD_get_connection_values(r->conn, MHD_HEADER_KIND, scan_header, &h);
    const char *why = bad_target(r->raw_uri);
    if (why) {
        r->close = true;
        *rc = api_problem_typed(r, 400, "ambiguous-request", NULL,
                                "the request target contains %s", why);
        return false;
    }
    if (h.content_length > 1 || (h.content_length && h.transfer_encoding) ||
        h.transfer_encoding > 1) {
        r->close = true;
        *rc = api_problem_typed(r, 400, "ambiguous-request", NULL, "%s",
                                h.transfer_encoding
                                    ? "send either Content-Length or Transfer-Encoding: "
                                      "chunked, once, not both"
                                    : "send Content-Length once");
        return false;
    }
    if (h.transfer_encoding) {
        const char *te = h.te;
        size_t n = strlen(te);
        while (*te == ' ' || *te == '\t')
            te++, n--;
        while (n && (te[n - 1] == ' ' || te[n - 1] == '\t'))
            n--;
        if (n != 7 || strncasecmp(te, "chunked", 7) != 0) {
            r->close = true;
            *rc = api_problem(r, 501, NULL,
                              "Transfer-Encoding: only 'chunked' is supported");
            return false;
        }
    }
    bool v11 = version && strcmp(version, MHD_HTTP_VERSION_1_1) == 0;
    if (h.host > 1 || (v11 && h.host == 0)) {
        r->close = true;
        *rc = api_problem_typed(r, 400, "ambiguous-request", NULL, "%s",
                                h.host ? "send the Host header once"
                                       : "an HTTP/1.1 request needs a Host header");
        return false;
    }
    if (h.authorization > 1) {
        r->close = true;
        *rc = api_problem_typed(r, 400, "ambiguous-request", NULL,
                                "send the Authorization header once");
        return false;
    }
    if (h.expect > 1 || (h.expect && strcasecmp(h.expect_value, "100-continue") != 0)) {
        r->close = true;
        *rc = api_problem(r, 417, NULL, "Expect: only '100-continue' is supported");
        return false;
    }
    return true;
}

/* An absolute-form target (RFC 9112, 3.2.2: "http://host/path") is served
 * as its path. */
static const char *origin_form(const char *url)
{
    size_t skip = 0;
    if (strncasecmp(url, "http://", 7) == 0)
        skip = 7;
    else if (strncasecmp(url, "https://", 8) == 0)
        skip = 8;
    if (!skip)
        return url;
    const char *slash = strchr(url + skip, '/');
    return slash ? slash : "/";
}

struct query_scan {
    const char *allowed;
    char bad[64];
    bool twice;
    char seen[8][16];
    int nseen;
};

/* 0: w is not in the space-separated list; 1: it is; 2: it is, marked
 * repeatable ("label*"). */
static int word_in(const char *list, const char *w)
{
    size_t n = strlen(w);
    for (const char *p = list; p && *p;) {
        const char *e = strchr(p, ' ');
        size_t m = e ? (size_t)(e - p) : strlen(p);
        if (m >= n && strncmp(p, w, n) == 0 && (m == n || (m == n + 1 && p[n] == '*')))
            return m == n ? 1 : 2;
        p = e ? e + 1 : NULL;
    }
    return 0;
}

static enum MHD_Result scan_query(void *cls, enum MHD_ValueKind kind, const char *key,
                                  const char *value)
{
    struct query_scan *q = cls;
    (void)kind;
    (void)value;
    if (q->bad[0])
        return MHD_NO;
    int how = word_in(q->allowed, key);
    if (!how || strlen(key) >= sizeof q->seen[0]) {
        snprintf(q->bad, sizeof q->bad, "%.60s", key);
        return MHD_NO;
    }
    if (how == 2)
        return MHD_YES; /* repeatable: the handler reads every one */
    for (int i = 0; i < q->nseen; i++)
        if (strcmp(q->seen[i], key) == 0) {
            snprintf(q->bad, sizeof q->bad, "%s", key);
            q->twice = true;
            return MHD_NO;
        }
    if (q->nseen < 8)
        snprintf(q->seen[q->nseen++], sizeof q->seen[0], "%s", key);
    return MHD_YES;
}

/* Every query parameter must be one the route takes, once: a filter the
 * server would ignore must not look applied.  false after a reply. */
static bool check_query(struct api_req *r, enum MHD_Result *rc)
{
    struct query_scan q;
    memset(&q, 0, sizeof q);
    q.allowed = r->route->query;
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, scan_query, &q);
    if (!q.bad[0])
        return true;
    if (q.twice)
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "%s: given more than once", q.bad);
    else if (r->route->query) {
        char takes[160]; /* the list without the repeatable marks */
        size_t k = 0;
        for (const char *p = r->route->query; *p && k + 1 < sizeof takes; p++)
            if (*p != '*')
                takes[k++] = *p;
        takes[k] = '\0';
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "%s: unknown query parameter (this list takes %s)", q.bad,
                                takes);
    } else
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "%s: unknown query parameter (this route takes none)",
                                q.bad);
    return false;
}

/* Step 1 of the lifecycle; false when a reply was queued. */
static bool begin(struct api_req *r, const char *url, enum MHD_Result *rc)
{
    url = origin_form(url);
    const char *m = strcmp(r->method, "HEAD") == 0 ? "GET" : r->method;
    char allow[80] = "";
    for (size_t i = 0; i < NROUTES; i++) {
        char arg[2][64];
        if (!match(routes[i].pattern, url, arg))
            continue;
        if (strcmp(routes[i].method, m) == 0) {
            r->route = &routes[i];
            memcpy(r->arg, arg, sizeof arg);
            api_uuid_normalize(r->arg[0]);
            break;
        }
        size_t n = strlen(allow);
        snprintf(allow + n, sizeof allow - n, "%s%s", n ? ", " : "", routes[i].method);
    }
    if (!r->route) {
        if (!allow[0]) {
            *rc = api_problem(r, 404, NULL, "no route for this path");
            return false;
        }
        char a2[96];
        snprintf(a2, sizeof a2, "%s%s", allow, strstr(allow, "GET") ? ", HEAD" : "");
        json_t *ext = json_pack("{ss}", "allow", a2);
        *rc = api_problem(r, 405, ext, "%s is not allowed here; allowed: %s", r->method,
                          a2);
        return false;
    }
    bool need_auth = r->route->auth || (r->route->handler == api_health_metrics &&
                                        r->deps->cfg->metrics_auth);
    bool poll = r->route->handler == api_jobs_get && api_is_uuid(r->arg[0]);
    if (need_auth && !(poll ? authenticate_job(r, rc) : authenticate(r, rc)))
        return false;
    if (!check_query(r, rc))
        return false;
    int64_t cl = content_length(r);
    if (r->route->body == API_BODY_JSON) {
        /* A body announced by length or by chunked encoding must be JSON. */
        bool has_body = cl > 0 || (cl < 0 && api_header(r, "Transfer-Encoding") != NULL);
        if (has_body && !content_type_is(r, "application/json")) {
            *rc = api_problem(r, 415, NULL,
                              "send the body as Content-Type: application/json");
            return false;
        }
        if (cl > API_MAX_JSON_BODY) {
            *rc = api_problem(r, 413, NULL, "a JSON body may have at most %d bytes",
                              API_MAX_JSON_BODY);
            return false;
        }
    } else if (r->route->body == API_BODY_UPLOAD) {
        return api_volumes_upload_begin(r, rc);
    }
    return true;
}

static void take_json(struct api_req *r, const char *data, size_t n)
{
    if (r->body_too_large)
        return;
    if (r->body_len + n > API_MAX_JSON_BODY) {
        r->body_too_large = true;
        free(r->body);
        r->body = NULL;
        r->body_len = r->body_cap = 0;
        return;
    }
    if (r->body_len + n + 1 > r->body_cap) {
        size_t cap = r->body_cap ? r->body_cap : 4096;
        while (cap < r->body_len + n + 1)
            cap *= 2;
        char *nb = realloc(r->body, cap);
        if (!nb) {
            r->body_too_large = true;
            return;
        }
        r->body = nb;
        r->body_cap = cap;
    }
    memcpy(r->body + r->body_len, data, n);
    r->body_len += n;
    r->body[r->body_len] = '\0';
}

static struct api_req *new_req(struct api_server *s, struct MHD_Connection *conn)
{
    struct api_req *r = calloc(1, sizeof *r);
    if (!r)
        return NULL;
    r->deps = s->deps;
    r->conn = conn;
    r->up_fd = -1;
    r->t0 = mono_s();
    r->guard = s->guard;
    r->gc = api_guard_conn_of(conn);
    uuid_t u;
    char full[37];
    uuid_generate_random(u);
    uuid_unparse_lower(u, full);
    snprintf(r->id, sizeof r->id, "%.8s%.4s%.4s", full, full + 9, full + 14);
    return r;
}

/* A client's X-Request-Id (1 to 64 of A-Z a-z 0-9 . _ -) becomes the
 * request id, so its logs and ours can be joined; a W3C traceparent
 * ("00-" 32 hex "-" 16 hex "-" 2 hex) gives the trace id logged with it. */
static void adopt_ids(struct api_req *r)
{
    const char *x = api_header(r, "X-Request-Id");
    size_t n = x ? strlen(x) : 0;
    bool ok = n >= 1 && n <= 64;
    for (size_t i = 0; ok && i < n; i++)
        ok = isalnum((unsigned char)x[i]) || x[i] == '.' || x[i] == '_' || x[i] == '-';
    if (ok)
        snprintf(r->id, sizeof r->id, "%s", x);
    const char *t = api_header(r, "traceparent");
    ok = t && strlen(t) == 55 && t[2] == '-' && t[35] == '-' && t[52] == '-';
    for (int i = 3; ok && i < 35; i++)
        ok = isxdigit((unsigned char)t[i]) && !isupper((unsigned char)t[i]);
    if (ok && strspn(t + 3, "0") < 32)
        snprintf(r->trace_id, sizeof r->trace_id, "%.32s", t + 3);
}

/* MHD_OPTION_URI_LOG_CALLBACK: called with the request line's target as
 * sent, before the headers are read; the request record starts here so
 * the raw target can be checked and every request MHD refuses by itself
 * (malformed headers) still reaches on_completed for the log and metrics. */
static void *on_uri(void *cls, const char *uri, struct MHD_Connection *conn)
{
    struct api_req *r = new_req(cls, conn);
    if (r && uri)
        r->raw_uri = strndup(uri, 16384);

    return r;
}

static bool announces_body(struct api_req *r)
{
    return content_length(r) > 0 || api_header(r, "Transfer-Encoding") != NULL;
}

static enum MHD_Result on_access(void *cls, struct MHD_Connection *conn, const char *url,
                                 const char *method, const char *version,
                                 const char *data, size_t *size, void **con_cls)
{
    struct api_server *s = cls;
    struct api_req *r = *con_cls;
    if (!r) {
        r = new_req(s, conn);
        if (!r)
            return MHD_NO;
        *con_cls = r;
    }
    if (!r->started) {
        r->started = true;
        snprintf(r->method, sizeof r->method, "%s", method);
        adopt_ids(r);
        api_guard_head_done(r->guard, r->gc, announces_body(r));
        enum MHD_Result rc = MHD_YES;
        if (!check_framing(r, version, &rc) || !begin(r, url, &rc))
            return rc;
        return MHD_YES;
    }
    if (r->replied) {
        *size = 0;
        return MHD_YES;
    }
    if (*size) {
        api_guard_body(r->guard, r->gc, *size);
        if (r->route->body == API_BODY_JSON)
            take_json(r, data, *size);
        else if (r->route->body == API_BODY_UPLOAD)
            api_volumes_upload_data(r, data, *size);
        /* a body on a body-less route is ignored */
        *size = 0;
        return MHD_YES;
    }
    api_guard_busy(r->guard, r->gc);
    if (r->body_too_large)
        return api_problem(r, 413, NULL, "a JSON body may have at most %d bytes",
                           API_MAX_JSON_BODY);
    enum MHD_Result rc = r->route->handler(r);
    if (!r->replied)
        rc = api_problem(r, 500, NULL, "the handler did not reply");
    return rc;
}

static void on_completed(void *cls, struct MHD_Connection *conn, void **con_cls,
                         enum MHD_RequestTerminationCode toe)
{
    struct api_server *s = cls;
    struct api_req *r = *con_cls;
    if (!r)
        return;
    const char *route = r->route ? r->route->pattern : "unmatched";
    const char *method = r->route ? r->route->method : "other";
    if (!r->replied) {
        /* The HTTP library answered by itself (its own error page, for a
         * head or chunked body it cannot parse), or the client left. */
        const union MHD_ConnectionInfo *ci =
            MHD_get_connection_info(conn, MHD_CONNECTION_INFO_HTTP_STATUS);
        r->status = ci ? (int)ci->http_status : 0;
    }
    if (!r->started) {
        route = "unparsed";
        snprintf(r->method, sizeof r->method, "-");
    }
    srv_metrics_http(s->deps->metrics, method, route, r->status, mono_s() - r->t0);
    api_guard_request_done(r->guard, r->gc);
    bool quiet =
        r->status < 400 && r->started && toe == MHD_REQUEST_TERMINATED_COMPLETED_OK;
    int sup = 0;
    const union MHD_ConnectionInfo *ai =
        MHD_get_connection_info(conn, MHD_CONNECTION_INFO_CLIENT_ADDRESS);
    if (quiet || api_guard_log_ok(r->guard, ai ? ai->client_addr : NULL, &sup)) {
        json_t *f =
            json_pack("{ss ss si sf}", "method", r->method, "route", route, "status",
                      r->status, "ms", floor((mono_s() - r->t0) * 1e6) / 1e3);
        if (f && r->tenant)
            json_object_set_new(f, "tenant", json_integer(r->tenant));
        if (f && r->trace_id[0])
            json_object_set_new(f, "trace_id", json_string(r->trace_id));
        if (f && toe != MHD_REQUEST_TERMINATED_COMPLETED_OK)
            json_object_set_new(f, "aborted", json_integer((json_int_t)toe));
        if (f && sup)
            json_object_set_new(f, "lines_left_out", json_integer(sup));
        srv_log_event(s->deps->log, r->status >= 500 ? SRV_LOG_WARN : SRV_LOG_INFO, r->id,
                      "http", f);
    }
    api_volumes_upload_cleanup(r);
    if (r->job) {
        srv_job_rec_cleanup(r->job);
        free(r->job);
    }
    free(r->raw_uri);
    free(r->body);
    free(r);
    *con_cls = NULL;
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
    struct api_server *s = cls;
    int sup = 0;
    if (!api_guard_log_ok(s->guard, NULL, &sup))
        return;
    char msg[512];
    vsnprintf(msg, sizeof msg, fmt, ap);
    size_t n = strlen(msg);
    while (n && (msg[n - 1] == '\n' || msg[n - 1] == '\r'))
        msg[--n] = '\0';
    json_t *f = json_pack("{ss}", "msg", msg);
    if (f && sup)
        json_object_set_new(f, "lines_left_out", json_integer(sup));
    srv_log_event(s->deps->log, SRV_LOG_WARN, NULL, "httpd", f);
}

static char *slurp(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    char *buf = NULL;
    if (fseek(f, 0, SEEK_END) == 0) {
        long n = ftell(f);
        if (n > 0 && n < (1 << 20) && fseek(f, 0, SEEK_SET) == 0 &&
            (buf = malloc((size_t)n + 1)) != NULL) {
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

/* MHD_start_daemon() fails the same way for a busy address and for a
 * key pair GnuTLS refuses; a bind of our own tells the two apart. */
static bool can_bind(const struct sockaddr_in *sa)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return false;
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    bool ok = bind(fd, (const struct sockaddr *)sa, sizeof *sa) == 0;
    close(fd);
    return ok;
}

enum srv_status api_server_check_listen(const struct srv_config *c, struct srv_error *err)
{
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)c->listen_port);
    if (inet_pton(AF_INET, c->listen_host, &sa.sin_addr) != 1)
        return srv_error_set(err, SRV_EINVAL,
                             "--listen: '%s' is not a numeric IPv4 address",
                             c->listen_host);
    if (!can_bind(&sa))
        return srv_error_set(err, SRV_EIO, "cannot listen on %s (address in use?)",
                             c->listen);
    return SRV_OK;
}

enum srv_status api_server_start(struct api_server **out, struct api_deps *deps,
                                 struct srv_error *err)
{
    const struct srv_config *c = deps->cfg;
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)c->listen_port);
    if (inet_pton(AF_INET, c->listen_host, &sa.sin_addr) != 1)
        return srv_error_set(err, SRV_EINVAL,
                             "--listen: '%s' is not a numeric IPv4 address",
                             c->listen_host);
    struct api_server *s = calloc(1, sizeof *s);
    if (!s)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    s->deps = deps;
    s->quiesced_fd = MHD_INVALID_SOCKET;
    unsigned int flags =
        MHD_USE_AUTO | MHD_USE_INTERNAL_POLLING_THREAD | MHD_USE_ERROR_LOG | MHD_USE_ITC;
    if (c->tls_cert[0]) {
        s->tls_cert = slurp(c->tls_cert);
        s->tls_key = slurp(c->tls_key);
        if (!s->tls_cert || !s->tls_key) {
            api_server_stop(s);
            return srv_error_set(err, SRV_EINVAL, "cannot read --tls-cert / --tls-key");
        }
        flags |= MHD_USE_TLS;
    }
    struct MHD_OptionItem tls[] = {
        {s->tls_cert ? MHD_OPTION_HTTPS_MEM_CERT : MHD_OPTION_END, 0, s->tls_cert},
        {s->tls_key ? MHD_OPTION_HTTPS_MEM_KEY : MHD_OPTION_END, 0, s->tls_key},
        {MHD_OPTION_END, 0, NULL}};
    struct api_guard_opts go = {.head_timeout_s = c->head_timeout_s,
                                .min_body_rate = c->min_body_rate,
                                .log_lines_per_client = c->log_lines_per_client,
                                .log = deps->log};
    enum srv_status gst = api_guard_create(&s->guard, &go, err);
    if (gst != SRV_OK) {
        api_server_stop(s);
        return gst;
    }
    /* The total is shared out among the pool's threads by MHD. */
    unsigned int total = (unsigned int)c->max_connections;
    if (total < (unsigned int)c->http_threads)
        total = (unsigned int)c->http_threads;
    s->d = MHD_start_daemon(
        flags, (uint16_t)c->listen_port, NULL, NULL, on_access, s,
        MHD_OPTION_EXTERNAL_LOGGER, mhd_log, s, MHD_OPTION_SOCK_ADDR,
        (struct sockaddr *)&sa, MHD_OPTION_THREAD_POOL_SIZE,
        (unsigned int)c->http_threads, MHD_OPTION_NOTIFY_COMPLETED, on_completed, s,
        MHD_OPTION_NOTIFY_CONNECTION, api_guard_notify, s->guard,
        MHD_OPTION_URI_LOG_CALLBACK, on_uri, s, MHD_OPTION_CONNECTION_LIMIT, total,
        MHD_OPTION_PER_IP_CONNECTION_LIMIT, (unsigned int)c->max_connections_per_client,
        MHD_OPTION_CONNECTION_TIMEOUT, (unsigned int)c->idle_timeout_s, MHD_OPTION_ARRAY,
        tls, MHD_OPTION_END);
    if (!s->d) {
        bool tls_bad = s->tls_cert && can_bind(&sa);
        api_server_stop(s);
        if (tls_bad)
            return srv_error_set(err, SRV_EINVAL,
                                 "the TLS key pair was refused: the key does not match "
                                 "the certificate or a file is not PEM (see the httpd "
                                 "log line)");
        return srv_error_set(err, SRV_EIO, "cannot listen on %s (address in use?)",
                             c->listen);
    }
    *out = s;
    return SRV_OK;
}

unsigned int api_server_port(const struct api_server *s)
{
    const union MHD_DaemonInfo *di =
        s && s->d ? MHD_get_daemon_info(s->d, MHD_DAEMON_INFO_BIND_PORT) : NULL;
    return di ? di->port : 0;
}

void api_server_quiesce(struct api_server *s)
{
    if (s && s->d && s->quiesced_fd == MHD_INVALID_SOCKET)
        s->quiesced_fd = MHD_quiesce_daemon(s->d);
}

void api_server_stop(struct api_server *s)
{
    if (!s)
        return;
    if (s->d)
        MHD_stop_daemon(s->d);
    if (s->quiesced_fd != MHD_INVALID_SOCKET)
        close(s->quiesced_fd);
    api_guard_destroy(s->guard);
    free(s->tls_cert);
    free(s->tls_key);
    free(s);
}

const struct api_route *api_routes(size_t *n)
{
    *n = NROUTES;
    return routes;
}

bool api_route_match(const char *pattern, const char *url, char arg[2][64])
{
    return match(pattern, url, arg);
}
