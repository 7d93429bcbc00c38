/* Metrics registry; see metrics.h.  A small fixed table of (method, route,
 * code) cells is enough: routes are a few dozen templates and codes a
 * dozen values; a cell that does not fit is counted under the last one.
 * Latency is kept per (method, route), the same templates. */
#include "metrics.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "version.h"

#define MAX_CELLS 256
#define MAX_ROUTES 64
#define MAX_BUCKETS 16

/* Job run times: from half a second to an hour. */
static const double job_le[] = {0.5, 1, 2, 5, 10, 30, 60, 120, 300, 600, 1800, 3600};
/* Request latency: a status poll takes about a millisecond, an upload or
 * a job creation (which reads the volume and estimates) seconds. */
static const double http_le[] = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1,
                                 0.25,  0.5,    1,     2.5,  5,     10};
/* Queue wait: none on an idle server, hours behind a long batch. */
static const double wait_le[] = {0.05, 0.1, 0.5, 1,    5,    10,   30,
                                 60,   300, 900, 1800, 3600, 7200, 14400};
#define NLE(a) (sizeof(a) / sizeof(a)[0])
static const char *const outcomes[3] = {"succeeded", "failed", "cancelled"};

/* One histogram: counts per bucket (not cumulative; the last is +Inf). */
struct hist {
    uint64_t b[MAX_BUCKETS + 1];
    double sum;
    uint64_t count;
};

static void hist_add(struct hist *h, const double *le, size_t nle, double v)
{
    size_t k = 0;
    while (k < nle && v > le[k])
        k++;
    h->b[k]++;
    h->sum += v;
    h->count++;
}

struct cell {
    const char *method, *route;
    int code;
    uint64_t n;
};

struct route_lat {
    const char *method, *route;
    struct hist h;
};

struct srv_metrics {
    pthread_mutex_t mu;
    struct cell cells[MAX_CELLS];
    int ncells;
    struct route_lat lat[MAX_ROUTES];
    int nlat;
    struct hist job[3];
    struct hist wait;
    uint64_t reclaims;
    uint64_t retained_jobs, retained_volumes; /* deleted by retention */
    double start_time_s;                      /* process start, seconds since the epoch */
};

/* The process's start from /proc (field 22 of /proc/self/stat, clock ticks
 * after boot, plus btime of /proc/stat), as process_start_time_seconds
 * means it; the time of this call when /proc says nothing. */
static double process_start_s(void)
{
    double now = (double)time(NULL);
    FILE *f = fopen("/proc/self/stat", "r");
    char line[1024];
    size_t n = f ? fread(line, 1, sizeof line - 1, f) : 0;
    if (f)
        fclose(f);
    line[n] = '\0';
    const char *p = strrchr(line, ')'); /* the command name may hold spaces */
    unsigned long long ticks = 0;
    int field = 2;
    for (; p && *p && field < 22; p++)
        if (*p == ' ')
            field++;
    if (!p || sscanf(p, "%llu", &ticks) != 1)
        return now;
    f = fopen("/proc/stat", "r");
    unsigned long long btime = 0;
    while (f && fgets(line, sizeof line, f))
        if (sscanf(line, "btime %llu", &btime) == 1)
            break;
    if (f)
        fclose(f);
    long hz = sysconf(_SC_CLK_TCK);
    if (!btime || hz <= 0)
        return now;
    return (double)btime + (double)ticks / (double)hz;
}

/* Resident set size from /proc/self/statm (pages), or -1. */
static double resident_bytes(void)
{
    FILE *f = fopen("/proc/self/statm", "r");
    unsigned long long size = 0, rss = 0;
    int k = f ? fscanf(f, "%llu %llu", &size, &rss) : 0;
    if (f)
        fclose(f);
    long page = sysconf(_SC_PAGESIZE);
    return k == 2 && page > 0 ? (double)rss * (double)page : -1;
}

enum srv_status srv_metrics_create(struct srv_metrics **out)
{
    struct srv_metrics *m = calloc(1, sizeof *m);
    if (!m)
        return SRV_ENOMEM;
    pthread_mutex_init(&m->mu, NULL);
    m->start_time_s = process_start_s();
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
                      int code, double seconds)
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
    for (i = 0; i < m->nlat; i++)
        if (strcmp(m->lat[i].route, route) == 0 && strcmp(m->lat[i].method, method) == 0)
            break;
    if (i == m->nlat && m->nlat < MAX_ROUTES) {
        m->lat[i].method = method;
        m->lat[i].route = route;
        m->nlat++;
    }
    if (i < m->nlat)
        hist_add(&m->lat[i].h, http_le, NLE(http_le), seconds);
    pthread_mutex_unlock(&m->mu);
}

void srv_metrics_job_duration(struct srv_metrics *m, const char *outcome, double seconds)
{
    if (!m)
        return;
    int o = 0;
    while (o < 2 && strcmp(outcomes[o], outcome) != 0)
        o++;
    pthread_mutex_lock(&m->mu);
    hist_add(&m->job[o], job_le, NLE(job_le), seconds);
    pthread_mutex_unlock(&m->mu);
}

void srv_metrics_queue_wait(struct srv_metrics *m, double seconds)
{
    if (!m)
        return;
    pthread_mutex_lock(&m->mu);
    hist_add(&m->wait, wait_le, NLE(wait_le), seconds < 0 ? 0 : seconds);
    pthread_mutex_unlock(&m->mu);
}

void srv_metrics_retention(struct srv_metrics *m, int jobs, int volumes)
{
    if (!m || (jobs <= 0 && volumes <= 0))
        return;
    pthread_mutex_lock(&m->mu);
    m->retained_jobs += (uint64_t)(jobs > 0 ? jobs : 0);
    m->retained_volumes += (uint64_t)(volumes > 0 ? volumes : 0);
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

/* One histogram's series: name_bucket{labels,le=...} cumulative, then
 * name_sum and name_count; labels is "" or 'k="v",' pairs ending in ','. */
static void add_hist(struct buf *b, const char *name, const char *labels,
                     const struct hist *h, const double *le, size_t nle)
{
    uint64_t cum = 0;
    for (size_t k = 0; k < nle; k++) {
        cum += h->b[k];
        add(b, "%s_bucket{%sle=\"%g\"} %llu\n", name, labels, le[k],
            (unsigned long long)cum);
    }
    cum += h->b[nle];
    add(b, "%s_bucket{%sle=\"+Inf\"} %llu\n", name, labels, (unsigned long long)cum);
    /* the same labels without the trailing comma, and no braces for none */
    int n = (int)strlen(labels);
    const char *open = n ? "{" : "", *close = n ? "}" : "";
    add(b, "%s_sum%s%.*s%s %.6f\n%s_count%s%.*s%s %llu\n", name, open, n ? n - 1 : 0,
        labels, close, h->sum, name, open, n ? n - 1 : 0, labels, close,
        (unsigned long long)h->count);
}

/* A label value as the text format wants it: \\, \" and \n escaped. */
static void label_value(char *out, size_t cap, const char *v)
{
    size_t o = 0;
    for (; *v && o + 3 < cap; v++) {
        if (*v == '\\' || *v == '"') {
            out[o++] = '\\';
            out[o++] = *v;
        } else if (*v == '\n') {
            out[o++] = '\\';
            out[o++] = 'n';
        } else {
            out[o++] = *v;
        }
    }
    out[o] = '\0';
}

char *srv_metrics_render(struct srv_metrics *m, const char *extra)
{
    struct buf b = {malloc(4096), 0, 4096, 0};
    if (!b.s)
        return NULL;
    b.s[0] = '\0';
    if (extra)
        add(&b, "%s", extra);
    char version[128], build[256], labels[320];
    label_value(version, sizeof version, srv_version());
    label_value(build, sizeof build, srv_build());
    add(&b,
        "# HELP voxtet_build_info The version and build (git describe) of this "
        "voxtetd.\n# TYPE voxtet_build_info gauge\n"
        "voxtet_build_info{version=\"%s\",build=\"%s\"} 1\n",
        version, build);
    double rss = resident_bytes();
    if (rss >= 0)
        add(&b,
            "# HELP process_resident_memory_bytes Resident memory size in bytes.\n"
            "# TYPE process_resident_memory_bytes gauge\n"
            "process_resident_memory_bytes %.0f\n",
            rss);
    pthread_mutex_lock(&m->mu);
    add(&b,
        "# HELP process_start_time_seconds Start time of the process since unix epoch "
        "in seconds.\n# TYPE process_start_time_seconds gauge\n"
        "process_start_time_seconds %.2f\n",
        m->start_time_s);
    add(&b, "# HELP voxtet_http_requests_total HTTP requests by route and status code.\n"
            "# TYPE voxtet_http_requests_total counter\n");
    for (int i = 0; i < m->ncells; i++)
        add(&b,
            "voxtet_http_requests_total{method=\"%s\",route=\"%s\",code=\"%d\"} %llu\n",
            m->cells[i].method, m->cells[i].route, m->cells[i].code,
            (unsigned long long)m->cells[i].n);
    add(&b, "# HELP voxtet_http_request_duration_seconds Time from a request's first "
            "byte to the end of its reply, by route.\n"
            "# TYPE voxtet_http_request_duration_seconds histogram\n");
    for (int i = 0; i < m->nlat; i++) {
        snprintf(labels, sizeof labels, "method=\"%s\",route=\"%s\",", m->lat[i].method,
                 m->lat[i].route);
        add_hist(&b, "voxtet_http_request_duration_seconds", labels, &m->lat[i].h,
                 http_le, NLE(http_le));
    }
    add(&b, "# HELP voxtet_job_duration_seconds Run time of finished job attempts.\n"
            "# TYPE voxtet_job_duration_seconds histogram\n");
    for (int o = 0; o < 3; o++) {
        snprintf(labels, sizeof labels, "outcome=\"%s\",", outcomes[o]);
        add_hist(&b, "voxtet_job_duration_seconds", labels, &m->job[o], job_le,
                 NLE(job_le));
    }
    add(&b, "# HELP voxtet_queue_wait_seconds Time from a job's creation to its first "
            "claim by a worker.\n# TYPE voxtet_queue_wait_seconds histogram\n");
    add_hist(&b, "voxtet_queue_wait_seconds", "", &m->wait, wait_le, NLE(wait_le));
    add(&b,
        "# HELP voxtet_lease_reclaims_total Jobs taken back from lost workers.\n"
        "# TYPE voxtet_lease_reclaims_total counter\nvoxtet_lease_reclaims_total %llu\n",
        (unsigned long long)m->reclaims);
    add(&b,
        "# HELP voxtet_retention_deleted_total Jobs and volumes this process deleted "
        "when their retention period had passed.\n"
        "# TYPE voxtet_retention_deleted_total counter\n"
        "voxtet_retention_deleted_total{kind=\"job\"} %llu\n"
        "voxtet_retention_deleted_total{kind=\"volume\"} %llu\n",
        (unsigned long long)m->retained_jobs, (unsigned long long)m->retained_volumes);
    pthread_mutex_unlock(&m->mu);
    if (b.oom) {
        free(b.s);
        return NULL;
    }
    return b.s;
}
