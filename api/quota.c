/* GET /v1/quota: what the calling token may use and uses now, and the
 * refusals when a quota is reached (server/jobstore.h, "scheduling and
 * quotas"):
 *
 *   {"share": 1,
 *    "running":      {"used": 1, "limit": 2,    "from": "token"},
 *    "queued":       {"used": 3, "limit": null, "from": "server"},
 *    "stored_bytes": {"used": 5, "limit": 9,    "from": "server"}}
 *
 * limit null is unlimited; "from" says whether the token's own limit
 * (voxtetd token set) or the daemon's default (--quota-*) is in force.
 * Over a quota: a job beyond max_queued is 429 queue-quota-exceeded with
 * Retry-After; an upload or job beyond max_bytes is 422 quota-exceeded;
 * a token at max_running keeps its jobs queued while other tokens' run.
 * Each refusal carries the quota's name, the usage and the limit. */
#include <stdio.h>

#include "http.h"

/* A hint, not a promise: about how long a queued job takes to start
 * elsewhere on a busy server. */
#define QUOTA_RETRY_S "30"

static json_t *quota_item(int64_t used, int64_t limit, int64_t own)
{
    return json_pack("{sI so ss}", "used", (json_int_t)used, "limit",
                     limit > 0 ? json_integer(limit) : json_null(), "from",
                     own == SRV_LIMIT_DEFAULT ? "server" : "token");
}

enum MHD_Result api_quota_get(struct api_req *r)
{
    struct srv_usage u;
    struct srv_error err;
    enum srv_status st = srv_jobstore_usage(r->deps->store, r->tenant, &u, &err);
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "quota");
    json_t *doc = json_pack(
        "{sI so so so}", "share", (json_int_t)u.attrs.share, "running",
        quota_item(u.running, u.limit.max_running, u.attrs.own.max_running), "queued",
        quota_item(u.queued, u.limit.max_queued, u.attrs.own.max_queued), "stored_bytes",
        quota_item(u.bytes, u.limit.max_bytes, u.attrs.own.max_bytes));
    if (!doc)
        return api_problem(r, 500, NULL, "out of memory");
    return api_reply_json(r, 200, doc, NULL, NULL);
}

static enum MHD_Result refuse_bytes(struct api_req *r, const struct srv_usage *u,
                                    int64_t adding)
{
    json_t *ext =
        json_pack("{ss sI sI}", "quota", "stored_bytes", "used", (json_int_t)u->bytes,
                  "limit", (json_int_t)u->limit.max_bytes);
    if (ext && adding > 0)
        json_object_set_new(ext, "adding", json_integer(adding));
    if (adding > 0)
        return api_problem_typed(
            r, 422, "quota-exceeded", ext,
            "this token stores %lld bytes (volumes and job outputs) of its %lld; the "
            "%lld bytes of this volume do not fit: delete volumes or jobs first "
            "(GET /v1/quota)",
            (long long)u->bytes, (long long)u->limit.max_bytes, (long long)adding);
    return api_problem_typed(
        r, 422, "quota-exceeded", ext,
        "this token stores %lld bytes (volumes and job outputs), its limit is %lld: "
        "delete volumes or jobs before queuing more (GET /v1/quota)",
        (long long)u->bytes, (long long)u->limit.max_bytes);
}

enum MHD_Result api_quota_refuse(struct api_req *r, enum srv_status st, int64_t adding)
{
    struct srv_usage u;
    struct srv_error err;
    enum srv_status ust = srv_jobstore_usage(r->deps->store, r->tenant, &u, &err);
    if (ust != SRV_OK)
        return api_problem_srv(r, ust, &err, "quota");
    if (st == SRV_EQUOTA_BYTES)
        return refuse_bytes(r, &u, adding);
    char detail[300];
    snprintf(detail, sizeof detail,
             "this token has %lld queued jobs, its limit is %lld: send this one again "
             "once some have started (GET /v1/quota)",
             (long long)u.queued, (long long)u.limit.max_queued);
    struct MHD_Response *resp = api_problem_build(
        r, 429, "queue-quota-exceeded",
        json_pack("{ss sI sI}", "quota", "queued", "used", (json_int_t)u.queued, "limit",
                  (json_int_t)u.limit.max_queued),
        detail);
    if (!resp)
        return MHD_NO;
    MHD_add_response_header(resp, "Retry-After", QUOTA_RETRY_S);
    return api_reply(r, 429, resp);
}

bool api_quota_upload_refused(struct api_req *r, int64_t adding, enum MHD_Result *rc)
{
    struct srv_usage u;
    if (srv_jobstore_usage(r->deps->store, r->tenant, &u, NULL) != SRV_OK ||
        u.limit.max_bytes <= 0 || u.bytes + adding <= u.limit.max_bytes)
        return false;
    *rc = refuse_bytes(r, &u, adding);
    return true;
}
