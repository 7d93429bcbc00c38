/* In-process counters for GET /metrics (Prometheus text format 0.0.4).
 *
 * HTTP requests are counted by route template (never the raw path, so ids
 * do not explode the label space) and status code, and timed into a
 * latency histogram by route; job durations and the time jobs waited in
 * the queue go into fixed-bucket histograms; lease reclaims are a counter.
 * The render adds what the process itself knows at scrape time: the build
 * (voxtet_build_info), resident memory and start time (process_*, read
 * from /proc).  Jobs by status, the queue depth and the data disk are read
 * by the caller.  All functions are thread-safe.
 */
#ifndef SRV_METRICS_H
#define SRV_METRICS_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"

struct srv_metrics;

enum srv_status srv_metrics_create(struct srv_metrics **out);
void srv_metrics_destroy(struct srv_metrics *m);

/* route is a static string (the route template); method likewise.  seconds:
 * from the first byte of the request to the end of the reply. */
void srv_metrics_http(struct srv_metrics *m, const char *method, const char *route,
                      int code, double seconds);
void srv_metrics_job_duration(struct srv_metrics *m, const char *outcome, double seconds);
/* A job's first claim: the seconds from its creation to that claim. */
void srv_metrics_queue_wait(struct srv_metrics *m, double seconds);
void srv_metrics_reclaims(struct srv_metrics *m, int n);
/* Jobs and volumes the retention sweeper deleted (server/sweeper.h). */
void srv_metrics_retention(struct srv_metrics *m, int jobs, int volumes);

/* Appends the metrics text to a malloc'ed string (caller frees); NULL when
 * out of memory.  `extra` (may be NULL) is prepended verbatim. */
char *srv_metrics_render(struct srv_metrics *m, const char *extra);

#endif
