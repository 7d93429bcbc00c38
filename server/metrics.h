/* In-process counters for GET /metrics (Prometheus text format 0.0.4).
 *
 * HTTP requests are counted by route template (never the raw path, so ids
 * do not explode the label space) and status code; job durations go into a
 * fixed-bucket histogram; lease reclaims are a counter.  Jobs by status and
 * the queue depth are read from the job store at scrape time by the caller.
 * All functions are thread-safe.
 */
#ifndef SRV_METRICS_H
#define SRV_METRICS_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"

struct srv_metrics;

enum srv_status srv_metrics_create(struct srv_metrics **out);
void srv_metrics_destroy(struct srv_metrics *m);

/* route is a static string (the route template); method likewise. */
void srv_metrics_http(struct srv_metrics *m, const char *method, const char *route,
                      int code);
void srv_metrics_job_duration(struct srv_metrics *m, const char *outcome, double seconds);
void srv_metrics_reclaims(struct srv_metrics *m, int n);

/* Appends the metrics text to a malloc'ed string (caller frees); NULL when
 * out of memory.  `extra` (may be NULL) is prepended verbatim. */
char *srv_metrics_render(struct srv_metrics *m, const char *extra);

#endif
