/* Metrics registry; see metrics.h.  A small fixed table of (method, route,
 * code) cells is enough: routes are a dozen templates and codes a dozen
 * values; a cell that does not fit is counted under code 0 ("other"). */
#include "metrics.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_CELLS 256
#define NBUCKETS 12

static const double bucket_le[NBUCKETS] = {0.5, 1,   2,   5,   10,   30,
                                           60,  120, 300, 600, 1800, 3600};
static const char *const outcomes[3] = {"succeeded", "failed", "cancelled"};

struct cell {
    const char *method, *route;
    int code;
    uint64_t n;
};

struct srv_metrics {
    pthread_mutex_t mu;
    struct cell cells[MAX_CELLS];
    int ncells;
    uint64_t hist[3][NBUCKETS + 1];
    double hist_sum[3];
    uint64_t hist_count[3];
    uint64_t reclaims;
};

enum srv_status srv_metrics_create(struct srv_metrics **out)
{
    struct srv_metrics *m = calloc(1, sizeof *m);
    if (!m)
        return SRV_ENOMEM;
    pthread_mutex_init(&m->mu, NULL);
    *out = m;
    return SRV_OK;
}

void srv_metrics_destroy(struct srv_metrics *m)
{
    if (!m)
        return;
    pthread_mutex_destroy(&m->mu);
    free(m);
}

void srv_metrics_http(struct srv_metrics *m, const char *method, const char *route,
                      int code)
{
    if (!m)
        return;
    pthread_mutex_lock(&m->mu);
    int i;
    for (i = 0; i < m->ncells; i++)
        if (m->cells[i].code == code && strcmp(m->cells[i].route, route) == 0 &&
            strcmp(m->cells[i].method, method) == 0)
            break;
    if (i == m->ncells) {
        if (m->ncells < MAX_CELLS) {
            m->cells[m->ncells++] = (struct cell){method, route, code, 0};
        } else {
            i = MAX_CELLS - 1; /* saturated: fold into the last cell */
        }
    }
    m->cells[i].n++;
    pthread_mutex_unlock(&m->mu);
}

void srv_metrics_job_duration(struct srv_metrics *m, const char *outcome, double seconds)
{
    if (!m)
        return;
    int o = 0;
    while (o < 2 && strcmp(outcomes[o], outcome) != 0)
        o++;
    int b = 0;
    while (b < NBUCKETS && seconds > bucket_le[b])
        b++;
    pthread_mutex_lock(&m->mu);
    m->hist[o][b]++;
    m->hist_sum[o] += seconds;
    m->hist_count[o]++;
    pthread_mutex_unlock(&m->mu);
}

void srv_metrics_reclaims(struct srv_metrics *m, int n)
{
    if (!m || n <= 0)
        return;
    pthread_mutex_lock(&m->mu);
    m->reclaims += (uint64_t)n;
    pthread_mutex_unlock(&m->mu);
}

struct buf {
    char *s;
    size_t n, cap;
    int oom;
};

static void add(struct buf *b, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));

static void add(struct buf *b, const char *fmt, ...)
{
    if (b->oom)
        return;
    for (;;) {
        va_list ap;
        va_start(ap, fmt);
        int k = vsnprintf(b->s + b->n, b->cap - b->n, fmt, ap);
        va_end(ap);
        if (k < 0) {
            b->oom = 1;
            return;
        }
        if ((size_t)k < b->cap - b->n) {
            b->n += (size_t)k;
            return;
        }
        size_t nc = 2 * b->cap + (size_t)k;
        char *ns = realloc(b->s, nc);
        if (!ns) {
            b->oom = 1;
            return;
        }
        b->s = ns;
        b->cap = nc;
    }
}

char *srv_metrics_render(struct srv_metrics *m, const char *extra)
{
    struct buf b = {malloc(4096), 0, 4096, 0};
    if (!b.s)
        return NULL;
    b.s[0] = '\0';
    if (extra)
        add(&b, "%s", extra);
    pthread_mutex_lock(&m->mu);
    add(&b, "# HELP voxtet_http_requests_total HTTP requests by route and status code.\n"
            "# TYPE voxtet_http_requests_total counter\n");
    for (int i = 0; i < m->ncells; i++)
        add(&b,
            "voxtet_http_requests_total{method=\"%s\",route=\"%s\",code=\"%d\"} %llu\n",
            m->cells[i].method, m->cells[i].route, m->cells[i].code,
            (unsigned long long)m->cells[i].n);
    add(&b, "# HELP voxtet_job_duration_seconds Run time of finished job attempts.\n"
            "# TYPE voxtet_job_duration_seconds histogram\n");
    for (int o = 0; o < 3; o++) {
        uint64_t cum = 0;
        for (int k = 0; k < NBUCKETS; k++) {
            cum += m->hist[o][k];
            add(&b, "voxtet_job_duration_seconds_bucket{outcome=\"%s\",le=\"%g\"} %llu\n",
                outcomes[o], bucket_le[k], (unsigned long long)cum);
        }
        cum += m->hist[o][NBUCKETS];
        add(&b, "voxtet_job_duration_seconds_bucket{outcome=\"%s\",le=\"+Inf\"} %llu\n",
            outcomes[o], (unsigned long long)cum);
        add(&b, "voxtet_job_duration_seconds_sum{outcome=\"%s\"} %.6f\n", outcomes[o],
            m->hist_sum[o]);
        add(&b, "voxtet_job_duration_seconds_count{outcome=\"%s\"} %llu\n", outcomes[o],
            (unsigned long long)m->hist_count[o]);
    }
    add(&b,
        "# HELP voxtet_lease_reclaims_total Jobs taken back from lost workers.\n"
        "# TYPE voxtet_lease_reclaims_total counter\nvoxtet_lease_reclaims_total %llu\n",
        (unsigned long long)m->reclaims);
    pthread_mutex_unlock(&m->mu);
    if (b.oom) {
        free(b.s);
        return NULL;
    }
    return b.s;
}
