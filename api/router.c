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

struct api_server {
    struct MHD_Daemon *d;
    struct api_deps *deps;
    char *tls_cert, *tls_key;
    MHD_socket quiesced_fd;
};

static const struct api_route routes[] = {
    {"GET", "/healthz", api_health_live, API_BODY_NONE, false},
    {"GET", "/readyz", api_health_ready, API_BODY_NONE, false},
    {"GET", "/metrics", api_health_metrics, API_BODY_NONE, false},
    {"POST", "/v1/volumes", api_volumes_create, API_BODY_UPLOAD, true},
    {"GET", "/v1/volumes", api_volumes_list, API_BODY_NONE, true},
    {"GET", "/v1/volumes/{}", api_volumes_get, API_BODY_NONE, true},
    {"DELETE", "/v1/volumes/{}", api_volumes_delete, API_BODY_NONE, true},
    {"POST", "/v1/jobs", api_jobs_create, API_BODY_JSON, true},
    {"GET", "/v1/jobs", api_jobs_list, API_BODY_NONE, true},
    {"GET", "/v1/jobs/{}", api_jobs_get, API_BODY_NONE, true},
    {"DELETE", "/v1/jobs/{}", api_jobs_delete, API_BODY_NONE, true},
    {"GET", "/v1/jobs/{}/progress", api_jobs_progress, API_BODY_NONE, true},
    {"POST", "/v1/jobs/{}/cancel", api_jobs_cancel, API_BODY_JSON, true},
    {"GET", "/v1/jobs/{}/outputs/{}", api_outputs_get, API_BODY_NONE, true},
    {"GET", "/v1/nodes", api_nodes_list, API_BODY_NONE, true},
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
    enum MHD_Result rc = MHD_queue_response(r->conn, (unsigned int)status, resp);
    MHD_destroy_response(resp);
    r->status = status;
    r->replied = true;
    return rc;
}

enum MHD_Result api_reply_json(struct api_req *r, int status, json_t *body,
                               const char *etag, const char *location)
{
    char *text = body ? json_dumps(body, JSON_INDENT(2) | JSON_PRESERVE_ORDER) : NULL;
    json_decref(body);
    if (!text)
        return api_problem(r, 500, NULL, "out of memory building the reply");
    size_t n = strlen(text);
    text[n] = '\n'; /* replaces the NUL: the buffer is sized n + 1 */
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(n + 1, text, MHD_RESPMEM_MUST_FREE);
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

enum MHD_Result api_reply_empty(struct api_req *r, int status)
{
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
    if (!resp)
        return MHD_NO;
    return api_reply(r, status, resp);
}

static bool authenticate(struct api_req *r, enum MHD_Result *rc)
{
    char token[256], hash[65];
    if (srv_token_from_header(api_header(r, "Authorization"), token, sizeof token) != 0) {
        *rc = api_problem(r, 401, NULL,
                          "send the header 'Authorization: Bearer TOKEN' "
                          "(tokens are made with 'voxtetd token create --name NAME')");
        return false;
    }
    srv_token_hash(token, hash);
    struct srv_error err;
    enum srv_status st = srv_jobstore_token_find(r->deps->store, hash, &r->tenant, &err);
    if (st == SRV_ENOTFOUND) {
        *rc = api_problem(r, 401, NULL, "the bearer token is not known to this server");
        return false;
    }
    if (st != SRV_OK) {
        *rc = api_problem_srv(r, st, &err, "authentication");
        return false;
    }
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

/* Step 1 of the lifecycle; false when a reply was queued. */
static bool begin(struct api_req *r, const char *url, enum MHD_Result *rc)
{
    const char *m = strcmp(r->method, "HEAD") == 0 ? "GET" : r->method;
    char allow[80] = "";
    for (size_t i = 0; i < NROUTES; i++) {
        char arg[2][64];
        if (!match(routes[i].pattern, url, arg))
            continue;
        if (strcmp(routes[i].method, m) == 0) {
            r->route = &routes[i];
            memcpy(r->arg, arg, sizeof arg);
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
    if (need_auth && !authenticate(r, rc))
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

static enum MHD_Result on_access(void *cls, struct MHD_Connection *conn, const char *url,
                                 const char *method, const char *version,
                                 const char *data, size_t *size, void **con_cls)
{
    struct api_server *s = cls;
    struct api_req *r = *con_cls;
    (void)version;
    if (!r) {
        r = calloc(1, sizeof *r);
        if (!r)
            return MHD_NO;
        *con_cls = r;
        r->deps = s->deps;
        r->conn = conn;
        r->up_fd = -1;
        r->t0 = mono_s();
        snprintf(r->method, sizeof r->method, "%s", method);
        uuid_t u;
        char full[37];
        uuid_generate_random(u);
        uuid_unparse_lower(u, full);
        snprintf(r->id, sizeof r->id, "%.8s%.4s%.4s", full, full + 9, full + 14);
        enum MHD_Result rc = MHD_YES;
        if (!begin(r, url, &rc))
            return rc;
        return MHD_YES;
    }
    if (r->replied) {
        *size = 0;
        return MHD_YES;
    }
    if (*size) {
        if (r->route->body == API_BODY_JSON)
            take_json(r, data, *size);
        else if (r->route->body == API_BODY_UPLOAD)
            api_volumes_upload_data(r, data, *size);
        /* a body on a body-less route is ignored */
        *size = 0;
        return MHD_YES;
    }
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
    (void)conn;
    if (!r)
        return;
    const char *route = r->route ? r->route->pattern : "unmatched";
    const char *method = r->route ? r->route->method : "other";
    srv_metrics_http(s->deps->metrics, method, route, r->status);
    json_t *f = json_pack("{ss ss si sf}", "method", r->method, "route", route, "status",
                          r->status, "ms", floor((mono_s() - r->t0) * 1e6) / 1e3);
    if (f && r->tenant)
        json_object_set_new(f, "tenant", json_integer(r->tenant));
    if (f && toe != MHD_REQUEST_TERMINATED_COMPLETED_OK)
        json_object_set_new(f, "aborted", json_integer((json_int_t)toe));
    srv_log_event(s->deps->log, r->status >= 500 ? SRV_LOG_WARN : SRV_LOG_INFO, r->id,
                  "http", f);
    api_volumes_upload_cleanup(r);
    free(r->body);
    free(r);
    *con_cls = NULL;
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
    struct api_server *s = cls;
    char msg[512];
    vsnprintf(msg, sizeof msg, fmt, ap);
    size_t n = strlen(msg);
    while (n && (msg[n - 1] == '\n' || msg[n - 1] == '\r'))
        msg[--n] = '\0';
    srv_logf(s->deps->log, SRV_LOG_WARN, NULL, "httpd", "%s", msg);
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
    s->d = MHD_start_daemon(flags, (uint16_t)c->listen_port, NULL, NULL, on_access, s,
                            MHD_OPTION_EXTERNAL_LOGGER, mhd_log, s, MHD_OPTION_SOCK_ADDR,
                            (struct sockaddr *)&sa, MHD_OPTION_THREAD_POOL_SIZE,
                            (unsigned int)c->http_threads, MHD_OPTION_NOTIFY_COMPLETED,
                            on_completed, s, MHD_OPTION_CONNECTION_TIMEOUT,
                            (unsigned int)120, MHD_OPTION_ARRAY, tls, MHD_OPTION_END);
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
    free(s->tls_cert);
    free(s->tls_key);
    free(s);
}

bool api_route_match(const char *pattern, const char *url, char arg[2][64])
{
    return match(pattern, url, arg);
}
