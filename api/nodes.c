/* GET /v1/nodes: the voxtetd processes sharing the job store, for an admin
 * token only (403 for any other).  A node is "alive" while its heartbeat
 * renewed last_seen within three lease periods; a node that stopped or
 * died stays listed (with alive false) so an operator sees what went away.
 * With the SQLite store the list is this process alone. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "http.h"

/* Heartbeats come every min(lease/3, 1 s); three leases of silence is dead. */
static bool node_alive(const struct api_req *r, const struct srv_node_rec *n, int64_t now)
{
    return now - n->last_seen_ms <= 3 * (int64_t)r->deps->cfg->lease_s * 1000;
}

enum MHD_Result api_nodes_list(struct api_req *r)
{
    struct srv_error err;
    bool admin = false;
    enum srv_status st =
        srv_jobstore_token_admin(r->deps->store, r->tenant, &admin, &err);
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "nodes");
    if (!admin)
        return api_problem(r, 403, NULL, "listing the nodes needs an admin token");
    struct srv_node_rec *a = NULL;
    size_t n = 0;
    if ((st = srv_jobstore_node_list(r->deps->store, &a, &n, &err)) != SRV_OK)
        return api_problem_srv(r, st, &err, "nodes");
    int64_t now = srv_now_ms();
    json_t *items = json_array();
    for (size_t i = 0; items && i < n; i++)
        json_array_append_new(
            items,
            json_pack("{ss ss si ss so so si sb sb}", "id", a[i].id, "host", a[i].host,
                      "pid", a[i].pid, "listen", a[i].listen, "started",
                      api_time(a[i].started_ms), "last_seen", api_time(a[i].last_seen_ms),
                      "running", a[i].running, "alive", node_alive(r, &a[i], now), "self",
                      r->deps->node_id && strcmp(a[i].id, r->deps->node_id) == 0));
    free(a);
    json_t *body = items ? json_pack("{ss so}", "store",
                                     srv_jobstore_backend(r->deps->store), "nodes", items)
                         : NULL;
    if (!body)
        return api_problem(r, 500, NULL, "out of memory");
    return api_reply_json(r, 200, body, NULL, NULL);
}
