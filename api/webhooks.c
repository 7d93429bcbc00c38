/* Completion callbacks on the API side: the "notify" member of a new job,
 * the payload of each event, and GET /v1/jobs/{id}/deliveries.
 *
 * A job's "notify" is {"url": "https://...", "events": [...]}, events
 * among succeeded, failed, cancelled and progress (default: the three
 * final ones).  It is checked before anything is stored: the shape (400
 * naming the member), the URL against the server's address policy (422
 * webhook-refused: server/webhook.h), and the token's signing secret (a
 * token without one cannot sign, 422).  Delivery itself is the senders'
 * (server/webhook.c).
 *
 * The payload follows Standard Webhooks: {"type": "job.succeeded",
 * "timestamp": the event's time, "data": {id, status, attempt, progress,
 * phase, error, stats summary, output links relative to this server,
 * self}}.  The stats summary is the few numbers a pipeline step decides
 * on (tets, vertices, elapsed_s, quality min and mean); the full
 * statistics are one GET away (data.self).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "http.h"

static const char *const kinds[] = {"succeeded", "failed", "cancelled", "progress"};
#define NKINDS 4

static bool bad_events(struct api_req *r, json_t *ev, int *bits, enum MHD_Result *rc)
{
    if (!json_is_array(ev) || json_array_size(ev) == 0) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "notify.events: expected a non-empty array of "
                                "\"succeeded\", \"failed\", \"cancelled\", \"progress\"");
        return true;
    }
    size_t i;
    json_t *v;
    json_array_foreach(ev, i, v)
    {
        int k = -1;
        for (int j = 0; j < NKINDS && json_is_string(v); j++)
            if (strcmp(json_string_value(v), kinds[j]) == 0)
                k = j;
        if (k < 0) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "notify.events[%zu]: unknown event (expected "
                                    "succeeded, failed, cancelled or progress)",
                                    i);
            return true;
        }
        if (*bits & (1 << k)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "notify.events[%zu]: \"%s\" is listed twice", i,
                                    kinds[k]);
            return true;
        }
        *bits |= 1 << k;
    }
    return false;
}

bool api_notify_parse(struct api_req *r, json_t *notify, const char **url, int *events,
                      enum MHD_Result *rc)
{
    if (!json_is_object(notify)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "notify: expected an object {\"url\": \"https://...\", "
                                "\"events\": [...]}");
        return false;
    }
    const char *key;
    json_t *v;
    json_object_foreach(notify, key, v)
    {
        if (strcmp(key, "url") != 0 && strcmp(key, "events") != 0) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "notify.%.100s: unknown field (expected url, events)",
                                    key);
            return false;
        }
    }
    json_t *u = json_object_get(notify, "url");
    if (!json_is_string(u)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "notify.url: required, a string (https://host/path)");
        return false;
    }
    int bits = 0;
    json_t *ev = json_object_get(notify, "events");
    if (!ev)
        bits = SRV_WH_SUCCEEDED | SRV_WH_FAILED | SRV_WH_CANCELLED;
    else if (bad_events(r, ev, &bits, rc))
        return false;
    if (!r->deps->webhooks) {
        *rc = api_problem_typed(r, 422, "webhook-refused", NULL,
                                "notify: this server does not send webhooks");
        return false;
    }
    char why[300];
    enum srv_webhook_url ck =
        srv_webhooks_check_url(r->deps->webhooks, json_string_value(u), why, sizeof why);
    if (ck == SRV_WH_URL_MALFORMED) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL, "notify.url: %s", why);
        return false;
    }
    if (ck != SRV_WH_URL_OK) {
        *rc = api_problem_typed(r, 422, "webhook-refused", NULL, "notify.url: %s", why);
        return false;
    }
    char secret[128] = "";
    struct srv_error err;
    enum srv_status st = srv_jobstore_token_webhook_secret(r->deps->store, r->tenant,
                                                           secret, sizeof secret, &err);
    if (st != SRV_OK) {
        *rc = api_problem_srv(r, st, &err, "token");
        return false;
    }
    if (!secret[0]) {
        *rc =
            api_problem_typed(r, 422, "webhook-refused", NULL,
                              "notify: this token has no webhook signing secret yet; an "
                              "operator makes one with 'voxtetd token webhook-secret "
                              "NAME'");
        return false;
    }
    *url = json_string_value(u);
    *events = bits;
    return true;
}

json_t *api_notify_doc(const char *url, int events)
{
    json_t *ev = json_array();
    for (int k = 0; ev && k < NKINDS; k++)
        if (events & (1 << k))
            json_array_append_new(ev, json_string(kinds[k]));
    return json_pack("{ss so}", "url", url, "events", ev);
}

/* The numbers of the job's latest statistics a receiver decides on. */
static json_t *stats_summary(const char *stats)
{
    json_t *st = stats ? json_loads(stats, 0, NULL) : NULL;
    if (!st)
        return json_null();
    json_t *q = json_object_get(st, "quality");
    json_t *s =
        json_pack("{sO? sO? sO? sO? sO?}", "tets", json_object_get(st, "tets"),
                  "vertices", json_object_get(st, "vertices"), "elapsed_s",
                  json_object_get(st, "elapsed_s"), "quality_min",
                  json_object_get(q, "min"), "quality_mean", json_object_get(q, "mean"));
    json_decref(st);
    return s ? s : json_null();
}

char *api_webhook_body(const struct srv_job_rec *j, const struct srv_webhook_event *e,
                       void *ctx)
{
    (void)ctx;
    char type[32], self[64];
    snprintf(type, sizeof type, "job.%s", e->type);
    snprintf(self, sizeof self, "/v1/jobs/%s", j->id);
    /* The status the event reports: a progress event's job is running;
     * a final event's is the state that made it. */
    const char *status = strcmp(e->type, "progress") == 0 ? "running" : e->type;
    json_t *doc = json_pack(
        "{ss so s{ss ss ss si sf ss? ss? so so ss}}", "type", type, "timestamp",
        api_time(e->created_ms), "data", "id", j->id, "status", status, "volume_id",
        j->volume_id, "attempt", e->job_attempt, "progress", j->progress, "phase",
        j->phase[0] ? j->phase : NULL, "error", j->error, "stats",
        stats_summary(j->stats), "outputs", api_job_output_links(j), "self", self);
    char *text = doc ? json_dumps(doc, JSON_COMPACT | JSON_PRESERVE_ORDER) : NULL;
    json_decref(doc);
    return text;
}

static json_t *attempt_doc(const struct srv_webhook_attempt_rec *a)
{
    return json_pack("{si so si so so so}", "attempt", a->n, "at", api_time(a->at_ms),
                     "duration_ms", (int)a->duration_ms, "http_status",
                     a->http_status ? json_integer(a->http_status) : json_null(), "error",
                     a->error[0] ? json_string(a->error) : json_null(), "next_attempt",
                     api_time(a->next_ms));
}

enum MHD_Result api_jobs_deliveries(struct api_req *r)
{
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "job: not found");
    struct srv_webhook_event_rec *a = NULL;
    size_t n = 0;
    struct srv_error err;
    enum srv_status st =
        srv_jobstore_webhook_list(r->deps->store, r->tenant, r->arg[0], &a, &n, &err);
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "job");
    json_t *items = json_array();
    for (size_t i = 0; items && i < n; i++) {
        json_t *att = json_array();
        for (size_t k = 0; att && k < a[i].nattempts; k++)
            json_array_append_new(att, attempt_doc(&a[i].attempts[k]));
        bool pending = strcmp(a[i].state, SRV_WH_PENDING) == 0;
        char type[32];
        snprintf(type, sizeof type, "job.%s", a[i].type);
        json_array_append_new(
            items,
            json_pack("{ss ss ss si so so so}", "event_id", a[i].id, "type", type,
                      "status", a[i].state, "job_attempt", a[i].job_attempt, "created",
                      api_time(a[i].created_ms), "next_attempt",
                      pending ? api_time(a[i].next_ms) : json_null(), "attempts", att));
    }
    srv_webhook_event_recs_free(a, n);
    char url[2048], secret[128];
    int events = 0;
    json_t *notify =
        srv_jobstore_webhook_target(r->deps->store, r->arg[0], url, sizeof url, &events,
                                    secret, sizeof secret, NULL) == SRV_OK
            ? api_notify_doc(url, events)
            : json_null();
    return api_reply_json(r, 200,
                          json_pack("{ss so sI so}", "job_id", r->arg[0], "notify",
                                    notify, "count", (json_int_t)n, "items", items),
                          NULL, NULL);
}
