/* The HTTP API of voxtetd: starting and stopping the libmicrohttpd daemon
 * that serves the /v1 routes, /healthz, /readyz and /metrics.
 *
 * The caller (server/voxtetd.c) owns every dependency in struct api_deps
 * and keeps them alive until api_server_stop() has returned.
 */
#ifndef API_API_H
#define API_API_H

#include <stdatomic.h>
#include <stdbool.h>

#include "config.h"
#include "error.h"
#include "files.h"
#include "jobstore.h"
#include "log.h"
#include "metrics.h"
#include "webhook.h"
#include "workers.h"

struct api_deps {
    const struct srv_config *cfg;
    struct srv_jobstore *store;
    struct srv_files *files;
    struct srv_workers *workers; /* may be NULL: jobs stay queued */
    struct srv_metrics *metrics;
    struct srv_log *log;
    const char *node_id; /* this process in GET /v1/nodes and /metrics */
    atomic_int draining; /* set by the caller on SIGTERM: /readyz answers 503 */

    /* NULL: jobs may not ask for webhooks (notify is refused) */
    struct srv_webhooks *webhooks;
};

struct api_server;

/* Binds cfg->listen and starts serving.  SRV_EIO when the address cannot
 * be bound (message names it), SRV_EINVAL for an unusable TLS key pair. */
enum srv_status api_server_start(struct api_server **out, struct api_deps *deps,
                                 struct srv_error *err);

/* Whether cfg->listen can be bound now (nothing else listens there), so
 * the daemon can refuse to start before it creates anything on disk.
 * SRV_EINVAL for an address that is not numeric IPv4, SRV_EIO when busy. */
enum srv_status api_server_check_listen(const struct srv_config *c,
                                        struct srv_error *err);

/* The payload of a webhook event (api/webhooks.c), for the senders of
 * server/webhook.h (srv_webhook_body_fn; ctx unused). */
char *api_webhook_body(const struct srv_job_rec *j, const struct srv_webhook_event *e,
                       void *ctx);

/* The bound TCP port (useful with port 0 in cfg->listen). */
unsigned int api_server_port(const struct api_server *s);

/* Stops accepting new connections; requests in flight continue. */
void api_server_quiesce(struct api_server *s);

/* Finishes and frees the server; NULL accepted. */
void api_server_stop(struct api_server *s);

#endif
