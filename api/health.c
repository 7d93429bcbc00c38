/* /healthz (alive: no database access, so a slow disk never makes the
 * orchestrator kill a healthy process), /readyz (database reachable and not
 * draining; 503 otherwise), /metrics (Prometheus text format) and
 * /v1/version (what this daemon is, for provenance). */
#include <jansson.h>
#include <microhttpd.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/statvfs.h>
#include <zlib.h>

#include "http.h"
#include "version.h"

enum MHD_Result api_health_live(struct api_req *r)
{
    return api_reply_json(r, 200, json_pack("{ss}", "status", "ok"), NULL, NULL);
}

enum MHD_Result api_health_ready(struct api_req *r)
{
    if (atomic_load(&r->deps->draining))
        return api_problem(r, 503, NULL, "the server is shutting down");
    struct srv_error err;
    if (srv_jobstore_ping(r->deps->store, &err) != SRV_OK) {
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "readyz_db", "%s", err.msg);
        return api_problem(r, 503, NULL, "the job store is not reachable");
    }
    return api_reply_json(r, 200, json_pack("{ss}", "status", "ready"), NULL, NULL);
}

enum MHD_Result api_health_metrics(struct api_req *r)
{
    int64_t counts[SRV_JOB_NSTATES];
    struct srv_error err;
    char head[8192];
    size_t n = 0;
    if (srv_jobstore_counts(r->deps->store, counts, &err) != SRV_OK)
        return api_problem_srv(r, SRV_EDB, &err, "metrics");
    n += (size_t)snprintf(head + n, sizeof head - n,
                          "# HELP voxtet_jobs Jobs in the store by status.\n"
                          "# TYPE voxtet_jobs gauge\n");
    for (int s = 0; s < SRV_JOB_NSTATES; s++)
        n += (size_t)snprintf(
            head + n, sizeof head - n, "voxtet_jobs{status=\"%s\"} %lld\n",
            srv_job_state_name((enum srv_job_state)s), (long long)counts[s]);
    n += (size_t)snprintf(head + n, sizeof head - n,
                          "# HELP voxtet_queue_depth Jobs waiting for a worker.\n"
                          "# TYPE voxtet_queue_depth gauge\nvoxtet_queue_depth %lld\n"
                          "# HELP voxtet_workers_busy Jobs running in this process.\n"
                          "# TYPE voxtet_workers_busy gauge\nvoxtet_workers_busy %d\n"
                          "# HELP voxtet_draining 1 while shutting down.\n"
                          "# TYPE voxtet_draining gauge\nvoxtet_draining %d\n",
                          (long long)counts[SRV_JOB_QUEUED],
                          srv_workers_running(r->deps->workers),
                          atomic_load(&r->deps->draining) ? 1 : 0);
    /* What an upload or a job's outputs can still use: the blocks an
     * unprivileged writer may take (f_bavail), as df reports them. */
    struct statvfs vfs;
    if (statvfs(r->deps->cfg->data_dir, &vfs) == 0)
        n += (size_t)snprintf(
            head + n, sizeof head - n,
            "# HELP voxtet_data_disk_free_bytes Free bytes on the data directory's file "
            "system (available to the daemon).\n"
            "# TYPE voxtet_data_disk_free_bytes gauge\nvoxtet_data_disk_free_bytes %.0f\n"
            "# HELP voxtet_data_disk_size_bytes Size of the data directory's file "
            "system.\n"
            "# TYPE voxtet_data_disk_size_bytes gauge\nvoxtet_data_disk_size_bytes "
            "%.0f\n",
            (double)vfs.f_bavail * (double)vfs.f_frsize,
            (double)vfs.f_blocks * (double)vfs.f_frsize);
    /* The cluster as the store sees it: every registered node, and whether
     * its heartbeat is recent (three leases). */
    struct srv_node_rec *nodes = NULL;
    size_t nn = 0;
    if (srv_jobstore_node_list(r->deps->store, &nodes, &nn, &err) != SRV_OK)
        return api_problem_srv(r, SRV_EDB, &err, "metrics");
    int64_t now = srv_now_ms(), alive = 0;
    for (size_t i = 0; i < nn; i++)
        alive += now - nodes[i].last_seen_ms <= 3 * (int64_t)r->deps->cfg->lease_s * 1000;
    n += (size_t)snprintf(head + n, sizeof head - n,
                          "# HELP voxtet_nodes_alive Nodes with a recent heartbeat.\n"
                          "# TYPE voxtet_nodes_alive gauge\nvoxtet_nodes_alive %lld\n"
                          "# HELP voxtet_node_running Jobs running per node (last "
                          "heartbeat).\n# TYPE voxtet_node_running gauge\n",
                          (long long)alive);
    for (size_t i = 0; i < nn && n < sizeof head - 400; i++)
        n += (size_t)snprintf(
            head + n, sizeof head - n,
            "voxtet_node_running{node=\"%s\",host=\"%.64s\",self=\"%d\"} "
            "%d\n",
            nodes[i].id, nodes[i].host,
            r->deps->node_id && strcmp(nodes[i].id, r->deps->node_id) == 0,
            nodes[i].running);
    free(nodes);
    char *text = srv_metrics_render(r->deps->metrics, head);
    if (!text)
        return api_problem(r, 500, NULL, "out of memory");
    struct MHD_Response *resp =
        MHD_create_response_from_buffer(strlen(text), text, MHD_RESPMEM_MUST_FREE);
    if (!resp) {
        free(text);
        return MHD_NO;
    }
    MHD_add_response_header(resp, "Content-Type",
                            "text/plain; version=0.0.4; charset=utf-8");
    return api_reply(r, 200, resp);
}

enum MHD_Result api_version_get(struct api_req *r)
{
    return api_reply_json(
        r, 200,
        json_pack("{ss ss ss ss si s{ss ss ss}}", "name", "voxtetd", "version",
                  srv_version(), "build", srv_build(), "api", "v1", "schema_version",
                  srv_jobstore_version(r->deps->store), "libraries", "libmicrohttpd",
                  MHD_get_version(), "jansson", JANSSON_VERSION, "zlib", zlibVersion()),
        NULL, NULL);
}
