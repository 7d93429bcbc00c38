/* Internal contract of the api/ files: one request, its route, and the
 * reply helpers every handler uses.  Not for use outside api/.
 *
 * A handler runs once the whole request is in (the JSON body buffered, an
 * upload streamed to a temporary file) and must reply exactly once through
 * one of the api_reply_* functions, which also record the status for the
 * access log and the metrics.
 */
#ifndef API_HTTP_H
#define API_HTTP_H

#include <jansson.h>
#include <microhttpd.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "api.h"
#include "guard.h"
#include "sha256.h"

#define API_MAX_JSON_BODY (1024 * 1024)

enum api_body { API_BODY_NONE, API_BODY_JSON, API_BODY_UPLOAD };

struct api_req;
typedef enum MHD_Result (*api_handler)(struct api_req *r);

/* One route, and what GET /v1/openapi.json says of it (api/openapi.c). */
struct api_route {
    const char *method;
    const char *pattern; /* "/v1/jobs/{}/outputs/{}": {} is one path segment */
    api_handler handler;
    enum api_body body;
    bool auth;         /* needs a bearer token */
    const char *query; /* accepted query parameters, space-separated, each at most
                          once unless marked repeatable ("label*"); NULL: none */
    const char *op;    /* operationId */
    const char *summary;
    /* The statuses the handler answers, space-separated, each "CODE" (a
     * problem, or no body) or "CODE:BODY", BODY being a schema of
     * api/openapi.json ("Job", "Job|DryRun": one of them) or media types
     * ("image/png", "text/plain,application/json"), then the headers it
     * sends, each after a ';' ("200:Job;ETag", "304;ETag"; "Vary?": not
     * always).  The router's own refusals (400, 401, 413, 415, 500) and
     * X-Request-Id are added by the generator. */
    const char *replies;
};

/* The router's table, for the OpenAPI document: *n routes. */
const struct api_route *api_routes(size_t *n);

struct api_req {
    struct api_deps *deps;
    struct MHD_Connection *conn;
    char id[72];       /* request id: the client's X-Request-Id when usable, else ours;
                          sent back as X-Request-Id */
    char trace_id[33]; /* W3C traceparent's trace id, or "" */
    char method[12];
    const struct api_route *route;
    char arg[2][64]; /* the {} segments of the path (a UUID in lowercase) */
    char cursor[37]; /* ?cursor= in lowercase (api_paging) */
    int64_t tenant;  /* token's tenant when route->auth */
    /* GET /v1/jobs/{id}: the job, read with the token in one statement
     * (job_read; job_st SRV_OK with *job, or SRV_ENOTFOUND) */
    bool job_read;
    enum srv_status job_st;
    struct srv_job_rec *job;
    double t0;
    int status; /* reply status, 0 before the reply */
    bool replied;
    bool started;            /* the access handler has seen this request */
    bool close;              /* answer with "Connection: close" (framing in doubt) */
    char *raw_uri;           /* the request target as sent (before unescaping), or NULL */
    struct api_guard *guard; /* the server's connection guard, or NULL */
    struct api_guard_conn *gc; /* the connection's deadline record, or NULL */
    /* JSON body */
    char *body;
    size_t body_len, body_cap;
    bool body_too_large;
    /* upload */
    int up_fd;
    char up_path[1200];
    struct srv_sha256 up_sha;
    int64_t up_bytes;
    int64_t up_limit;
    unsigned char up_head[540]; /* first bytes: magic and, if plain, the header */
    bool up_too_many_voxels;    /* plain header says more than --max-voxels */
    int64_t up_voxels;
    bool up_failed;    /* a write error; answered with 500 */
    bool up_no_space;  /* ... because the disk is full: 507 */
    bool up_too_large; /* over up_limit: the rest is discarded, 413 at the end */
    bool up_bad_magic; /* first bytes are not NIfTI or gzip: discarded, 422 */
    int up_archive;    /* 0: NIfTI; API_ARCHIVE_ZIP or _TAR: a DICOM series */
};

#define API_ARCHIVE_ZIP 1
#define API_ARCHIVE_TAR 2

/* Header value of the request or NULL. */
const char *api_header(struct api_req *r, const char *name);
/* Query-string argument or NULL. */
const char *api_query(struct api_req *r, const char *name);

/* Queues resp (destroyed here) with the X-Request-Id header. */
enum MHD_Result api_reply(struct api_req *r, int status, struct MHD_Response *resp);
/* JSON reply; body is stolen.  etag and location may be NULL. */
enum MHD_Result api_reply_json(struct api_req *r, int status, json_t *body,
                               const char *etag, const char *location);
/* The same with an ETag over the reply's own bytes, and for a 200 a 304
 * without body when If-None-Match names it (one serialisation, so a
 * poller's answer costs one dump of the document). */
enum MHD_Result api_reply_json_tagged(struct api_req *r, int status, json_t *body,
                                      const char *location);
/* 204 No Content. */
enum MHD_Result api_reply_empty(struct api_req *r, int status);

/* RFC 9457 problem (api/problem.c).  The detail must be client-safe: no
 * paths, SQL or pointers.  ext (may be NULL, stolen) adds members. */
enum MHD_Result api_problem(struct api_req *r, int status, json_t *ext, const char *fmt,
                            ...) __attribute__((format(printf, 4, 5)));
/* As api_problem with a specific problem type slug (see api/problem.c). */
enum MHD_Result api_problem_typed(struct api_req *r, int status, const char *slug,
                                  json_t *ext, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));
/* The problem response itself, for callers that add headers (416's
 * Content-Range); ext is stolen.  NULL when out of memory. */
struct MHD_Response *api_problem_build(struct api_req *r, int status, const char *slug,
                                       json_t *ext, const char *detail);
/* A server-layer failure: maps the status to HTTP, logs err->msg with the
 * request id, and sends a generic detail (what is safe to say). */
enum MHD_Result api_problem_srv(struct api_req *r, enum srv_status st,
                                const struct srv_error *err, const char *what);
/* The HTTP status for a server-layer status. */
int api_status_for_srv(enum srv_status st);

/* The problem types of api/problem.c, i from 0 until it returns false:
 * the slug ("invalid-parameter"), its status and title. */
bool api_problem_type(size_t i, const char **slug, int *status, const char **title);

/* The names of the job outputs (api/outputs.c), i from 0; NULL after the last. */
const char *api_output_name(size_t i);

/* JSON helpers (api/json.c). */
json_t *api_time(int64_t ms);    /* RFC 3339 UTC string, null for 0 */
bool api_is_uuid(const char *s); /* canonical lowercase 8-4-4-4-12 */
void api_new_uuid(char out[37]);
/* A UUID in any letter case (RFC 9562 compares them case-insensitively)
 * is rewritten in place in the canonical lowercase form; true if s is one. */
bool api_uuid_normalize(char *s);
/* Strong ETag of a byte string: a quoted SHA-256 prefix into out[40]. */
void api_etag(const char *data, size_t n, char out[40]);
/* true when an If-None-Match header value matches etag. */
bool api_etag_match(const char *if_none_match, const char *etag);
/* Parses limit (1..100, default def) and cursor (absent: NULL).  A cursor
 * is opaque to clients: the id of the last item of the previous page, so
 * it says nothing about other tokens' rows and is only found among the
 * caller's own; the handler resolves it.  On a bad value replies 400 and
 * returns false. */
bool api_paging(struct api_req *r, int def, int *limit, const char **cursor,
                enum MHD_Result *rc);

/* Quota refusals (api/quota.c): the problem for a store status
 * SRV_EQUOTA_QUEUED (429 with Retry-After) or SRV_EQUOTA_BYTES (422), with
 * the token's usage and limit; `adding` is the size of the volume being
 * stored (0 for a job). */
enum MHD_Result api_quota_refuse(struct api_req *r, enum srv_status st, int64_t adding);
/* The 422 for an upload of `adding` bytes that cannot fit the token's
 * stored-bytes quota, checked before the body is read; false when it fits
 * (or no limit applies, or the usage cannot be read: the store decides). */
bool api_quota_upload_refused(struct api_req *r, int64_t adding, enum MHD_Result *rc);
/* A job's output links, name -> path (api/jobs.c); empty unless it
 * succeeded. */
json_t *api_job_output_links(const struct srv_job_rec *j);

/* Webhooks (api/webhooks.c): validates a new job's "notify" member (the
 * URL borrowed from it, the event bits); false after replying.  And its
 * canonical form, {"url", "events"} in a fixed order. */
bool api_notify_parse(struct api_req *r, json_t *notify, const char **url, int *events,
                      enum MHD_Result *rc);
json_t *api_notify_doc(const char *url, int events);
enum MHD_Result api_jobs_deliveries(struct api_req *r);

/* The JSON document of a stored volume (api/volumes.c). */
json_t *api_volume_doc(const struct srv_volume_rec *v);
/* Replaces *v, just recorded, by the store's record (its expires_ms);
 * leaves it as it is when the read fails. */
void api_volume_reread(struct api_req *r, struct srv_volume_rec *v);

/* DICOM uploads (api/dicom.c): the archive kind of a Content-Type (0 when
 * it is not application/zip or application/x-tar), and the handler that
 * turns the uploaded archive into a volume. */
int api_dicom_archive_kind(const char *content_type);
enum MHD_Result api_dicom_create(struct api_req *r);

/* Handlers. */
enum MHD_Result api_volumes_create(struct api_req *r);
enum MHD_Result api_volumes_get(struct api_req *r);
enum MHD_Result api_volumes_list(struct api_req *r);
enum MHD_Result api_volumes_delete(struct api_req *r);
enum MHD_Result api_jobs_create(struct api_req *r);
enum MHD_Result api_jobs_get(struct api_req *r);
enum MHD_Result api_jobs_list(struct api_req *r);
enum MHD_Result api_jobs_progress(struct api_req *r);
enum MHD_Result api_jobs_cancel(struct api_req *r);
enum MHD_Result api_jobs_delete(struct api_req *r);
enum MHD_Result api_outputs_get(struct api_req *r);
enum MHD_Result api_health_live(struct api_req *r);
enum MHD_Result api_health_ready(struct api_req *r);
enum MHD_Result api_health_metrics(struct api_req *r);
enum MHD_Result api_nodes_list(struct api_req *r);
enum MHD_Result api_version_get(struct api_req *r);
enum MHD_Result api_openapi_get(struct api_req *r);
enum MHD_Result api_quota_get(struct api_req *r);

/* Upload plumbing used by the router for API_BODY_UPLOAD routes
 * (api/volumes.c): called on the first call (headers only) to check the
 * request up front; returns false after replying. */
bool api_volumes_upload_begin(struct api_req *r, enum MHD_Result *rc);
void api_volumes_upload_data(struct api_req *r, const char *data, size_t n);
void api_volumes_upload_cleanup(struct api_req *r);

#endif
