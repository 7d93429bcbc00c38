/* The one place that decides what a failure looks like to a client: HTTP
 * statuses, RFC 9457 problem types and titles, and the mapping from the
 * server layer's statuses.  Details are written by the handlers and must
 * be client-safe; internal messages (paths, SQLite text) go to the log
 * with the request id, and the client gets the request id to quote. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "http.h"

#define TYPE_PREFIX "urn:voxtet:problem:"

struct problem {
    int status;
    const char *slug;
    const char *title;
};

/* Default type per status; specific slugs below share the status's title
 * unless listed. */
static const struct problem by_status[] = {
    {400, "bad-request", "Bad request"},
    {401, "unauthorized", "Missing or invalid bearer token"},
    {403, "forbidden", "Forbidden"},
    {404, "not-found", "Not found"},
    {405, "method-not-allowed", "Method not allowed"},
    {409, "conflict", "Conflict with the current state"},
    {410, "gone", "Deleted by the retention period"},
    {413, "payload-too-large", "Request body too large"},
    {415, "unsupported-media-type", "Unsupported media type"},
    {416, "range-not-satisfiable", "Range not satisfiable"},
    {417, "expectation-failed", "Expectation failed"},
    {422, "unprocessable", "Unprocessable request"},
    {429, "too-many-requests", "Too many requests"},
    {500, "internal", "Internal server error"},
    {501, "not-implemented", "Not implemented"},
    {503, "unavailable", "Service unavailable"},
    {507, "insufficient-storage", "Insufficient storage"},
};

static const struct problem by_slug[] = {
    {400, "malformed-json", "Malformed JSON"},
    {400, "invalid-parameter", "Invalid parameter"},
    {400, "ambiguous-request", "Ambiguous or malformed request framing"},
    {422, "invalid-volume", "Not a valid NIfTI volume"},
    {422, "job-too-large", "Job exceeds a configured limit"},
    {422, "target-unreachable", "No TELM gives the target tet count"},
    {422, "idempotency-key-reused", "Idempotency-Key reused with another request"},
    {422, "volume-too-large", "Volume exceeds a configured limit"},
    {422, "invalid-archive", "Not a usable zip or tar archive"},
    {422, "invalid-dicom-series", "Not a usable DICOM series"},
    {422, "several-series", "Several DICOM series: choose one"},
    {422, "quota-exceeded", "The token's stored-bytes quota is reached"},
    {429, "queue-quota-exceeded", "The token's queued-jobs quota is reached"},
    {422, "webhook-refused", "Webhook not accepted by this server"},
    {409, "external-id-taken", "external_id already used by this token"},
};

bool api_problem_type(size_t i, const char **slug, int *status, const char **title)
{
    const size_t ns = sizeof by_status / sizeof by_status[0];
    const size_t nk = sizeof by_slug / sizeof by_slug[0];
    const struct problem *p = i < ns        ? &by_status[i]
                              : i < ns + nk ? &by_slug[i - ns]
                                            : NULL;
    if (!p)
        return false;
    *slug = p->slug;
    *status = p->status;
    *title = p->title;
    return true;
}

static const struct problem *lookup(int status, const char *slug)
{
    if (slug)
        for (size_t i = 0; i < sizeof by_slug / sizeof by_slug[0]; i++)
            if (strcmp(by_slug[i].slug, slug) == 0)
                return &by_slug[i];
    for (size_t i = 0; i < sizeof by_status / sizeof by_status[0]; i++)
        if (by_status[i].status == status)
            return &by_status[i];
    for (size_t i = 0; i < sizeof by_status / sizeof by_status[0]; i++)
        if (by_status[i].status == 500)
            return &by_status[i];
    return &by_status[0];
}

struct MHD_Response *api_problem_build(struct api_req *r, int status, const char *slug,
                                       json_t *ext, const char *detail)
{
    const struct problem *p = lookup(status, slug);
    char type[96];
    snprintf(type, sizeof type, TYPE_PREFIX "%s", p->slug);
    json_t *body = json_pack("{ss ss si ss ss}", "type", type, "title", p->title,
                             "status", status, "detail", detail, "request_id", r->id);
    if (body && json_is_object(ext))
        json_object_update_missing(body, ext);
    json_decref(ext);
    char *text = body ? json_dumps(body, JSON_COMPACT | JSON_PRESERVE_ORDER) : NULL;
    json_decref(body);
    const char *out =
        text ? text : "{\"status\":500,\"title\":\"Internal server error\"}";
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(strlen(out), (void *)out, MHD_RESPMEM_MUST_COPY);
    free(text);
    if (!resp)
        return NULL;
    MHD_add_response_header(resp, "Content-Type", "application/problem+json");
    if (status == 401)
        MHD_add_response_header(resp, "WWW-Authenticate", "Bearer realm=\"voxtet\"");
    return resp;
}

static enum MHD_Result send_problem(struct api_req *r, int status, const char *slug,
                                    json_t *ext, const char *fmt, va_list ap)
{
    char detail[1024];
    vsnprintf(detail, sizeof detail, fmt, ap);
    const char *allow = NULL;
    if (status == 405 && json_is_object(ext))
        allow = json_string_value(json_object_get(ext, "allow"));
    char allow_copy[128] = "";
    if (allow)
        snprintf(allow_copy, sizeof allow_copy, "%s", allow);
    struct MHD_Response *resp = api_problem_build(r, status, slug, ext, detail);
    if (!resp)
        return MHD_NO;
    if (allow_copy[0])
        MHD_add_response_header(resp, "Allow", allow_copy);
    return api_reply(r, status, resp);
}

enum MHD_Result api_problem(struct api_req *r, int status, json_t *ext, const char *fmt,
                            ...)
{
    va_list ap;
    va_start(ap, fmt);
    enum MHD_Result rc = send_problem(r, status, NULL, ext, fmt, ap);
    va_end(ap);
    return rc;
}

enum MHD_Result api_problem_typed(struct api_req *r, int status, const char *slug,
                                  json_t *ext, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    enum MHD_Result rc = send_problem(r, status, slug, ext, fmt, ap);
    va_end(ap);
    return rc;
}

int api_status_for_srv(enum srv_status st)
{
    switch (st) {
    case SRV_OK:
        return 200;
    case SRV_ENOTFOUND:
        return 404;
    case SRV_ECONFLICT:
    case SRV_ESTALE:
        return 409;
    case SRV_EIDEMPOTENCY:
    case SRV_EQUOTA_BYTES:
        return 422;
    case SRV_EQUOTA_QUEUED:
        return 429;
    case SRV_EINVAL:
    case SRV_EUSAGE:
        return 400;
    case SRV_ELOCKED:
        return 503;
    default:
        return 500;
    }
}

enum MHD_Result api_problem_srv(struct api_req *r, enum srv_status st,
                                const struct srv_error *err, const char *what)
{
    if (st == SRV_EQUOTA_QUEUED || st == SRV_EQUOTA_BYTES)
        return api_quota_refuse(r, st, 0);
    int status = api_status_for_srv(st);
    if (status >= 500)
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "internal_error", "%s: %s (%s)",
                 what, err ? err->msg : "", srv_status_name(st));
    switch (status) {
    case 404:
        return api_problem(r, 404, NULL, "%s: not found", what);
    case 409:
        return api_problem(r, 409, NULL, "%s: %s", what, srv_status_message(st));
    case 422:
        return api_problem_typed(r, 422, "idempotency-key-reused", NULL,
                                 "the Idempotency-Key was already used with a different "
                                 "request body; use a new key for a new request");
    case 503:
        return api_problem(r, 503, NULL, "%s: service unavailable", what);
    default:
        return api_problem(
            r, status, NULL,
            "%s failed on the server; quote request id %s when reporting it", what,
            r->id);
    }
}
