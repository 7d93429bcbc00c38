/* Connection guard: head deadline, minimum body rate, log cap per client.
 * See guard.h for the design. */
#include "guard.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum phase { PHASE_HEAD, PHASE_BODY, PHASE_BUSY };

struct api_guard_conn {
    struct api_guard_conn *prev, *next;
    int fd;
    char addr[48];
    enum phase phase;
    double since;         /* start of the phase (HEAD) or of the rate window (BODY) */
    int64_t window_bytes; /* body bytes in the current window */
    bool killed;
};

#define LOG_SLOTS 256

struct log_slot {
    char addr[48];
    int64_t minute;
    int lines;
    int suppressed;
};

struct api_guard {
    struct api_guard_opts o;
    pthread_mutex_t mu;
    pthread_cond_t cv;
    pthread_t thread;
    bool stop;
    struct api_guard_conn *head;
    int64_t n_head_timeouts, n_slow_bodies;
    struct log_slot slots[LOG_SLOTS];
};

static double mono_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void addr_text(const struct sockaddr *sa, char out[48])
{
    out[0] = '\0';
    if (!sa) {
        strcpy(out, "-");
    } else if (sa->sa_family == AF_INET) {
        inet_ntop(AF_INET, &((const struct sockaddr_in *)(const void *)sa)->sin_addr, out,
                  48);
    } else if (sa->sa_family == AF_INET6) {
        inet_ntop(AF_INET6, &((const struct sockaddr_in6 *)(const void *)sa)->sin6_addr,
                  out, 48);
    } else {
        strcpy(out, "?");
    }
}

static uint32_t hash_text(const char *s)
{
    uint32_t h = 2166136261u;
    for (; *s; s++)
        h = (h ^ (unsigned char)*s) * 16777619u;
    return h;
}

/* Caller holds g->mu. */
static bool log_ok_locked(struct api_guard *g, const char *addr, int *suppressed)
{
    *suppressed = 0;
    if (g->o.log_lines_per_client <= 0)
        return true;
    int64_t minute = (int64_t)time(NULL) / 60;
    struct log_slot *s = &g->slots[hash_text(addr) % LOG_SLOTS];
    if (strcmp(s->addr, addr) != 0) {
        memset(s, 0, sizeof *s);
        snprintf(s->addr, sizeof s->addr, "%s", addr);
    }
    if (s->minute != minute) {
        s->minute = minute;
        s->lines = 0;
    }
    if (s->lines >= g->o.log_lines_per_client) {
        s->suppressed++;
        return false;
    }
    s->lines++;
    *suppressed = s->suppressed;
    s->suppressed = 0;
    return true;
}

bool api_guard_log_ok(struct api_guard *g, const struct sockaddr *addr, int *suppressed)
{
    *suppressed = 0;
    if (!g)
        return true;
    char a[48];
    addr_text(addr, a);
    pthread_mutex_lock(&g->mu);
    bool ok = log_ok_locked(g, a, suppressed);
    pthread_mutex_unlock(&g->mu);
    return ok;
}

/* Caller holds g->mu: shuts the socket down and logs why (capped). */
static void kill_locked(struct api_guard *g, struct api_guard_conn *c, const char *why,
                        double waited)
{
    c->killed = true;
    shutdown(c->fd, SHUT_RDWR);
    int sup = 0;
    if (log_ok_locked(g, c->addr, &sup)) {
        json_t *f =
            json_pack("{ss ss sf}", "reason", why, "client", c->addr, "waited_s", waited);
        if (f && sup)
            json_object_set_new(f, "lines_left_out", json_integer(sup));
        srv_log_event(g->o.log, SRV_LOG_WARN, NULL, "connection_dropped", f);
    }
}

static void scan_locked(struct api_guard *g, double now)
{
    double limit = g->o.head_timeout_s;
    for (struct api_guard_conn *c = g->head; c; c = c->next) {
        if (c->killed)
            continue;
        double waited = now - c->since;
        if (c->phase == PHASE_HEAD && waited > limit) {
            g->n_head_timeouts++;
            kill_locked(g, c, "request head not complete in time", waited);
        } else if (c->phase == PHASE_BODY && g->o.min_body_rate > 0 && waited >= limit) {
            if ((double)c->window_bytes < (double)g->o.min_body_rate * waited) {
                g->n_slow_bodies++;
                kill_locked(g, c, "request body slower than the minimum rate", waited);
            } else {
                c->since = now;
                c->window_bytes = 0;
            }
        }
    }
}

static void *scan_main(void *arg)
{
    struct api_guard *g = arg;
    pthread_mutex_lock(&g->mu);
    while (!g->stop) {
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        ts.tv_nsec += 200 * 1000 * 1000;
        if (ts.tv_nsec >= 1000000000) {
            ts.tv_sec++;
            ts.tv_nsec -= 1000000000;
        }
        pthread_cond_timedwait(&g->cv, &g->mu, &ts);
        if (!g->stop)
            scan_locked(g, mono_s());
    }
    pthread_mutex_unlock(&g->mu);
    return NULL;
}

enum srv_status api_guard_create(struct api_guard **out, const struct api_guard_opts *o,
                                 struct srv_error *err)
{
    struct api_guard *g = calloc(1, sizeof *g);
    if (!g)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    g->o = *o;
    if (g->o.head_timeout_s <= 0)
        g->o.head_timeout_s = 1;
    pthread_mutex_init(&g->mu, NULL);
    pthread_cond_init(&g->cv, NULL);
    if (pthread_create(&g->thread, NULL, scan_main, g) != 0) {
        pthread_cond_destroy(&g->cv);
        pthread_mutex_destroy(&g->mu);
        free(g);
        return srv_error_set(err, SRV_EIO, "cannot start the connection guard thread");
    }
    *out = g;
    return SRV_OK;
}

void api_guard_destroy(struct api_guard *g)
{
    if (!g)
        return;
    pthread_mutex_lock(&g->mu);
    g->stop = true;
    pthread_cond_signal(&g->cv);
    pthread_mutex_unlock(&g->mu);
    pthread_join(g->thread, NULL);
    /* MHD has closed every connection (and dropped its record) by now. */
    while (g->head) {
        struct api_guard_conn *c = g->head;
        g->head = c->next;
        free(c);
    }
    pthread_cond_destroy(&g->cv);
    pthread_mutex_destroy(&g->mu);
    free(g);
}

void api_guard_notify(void *cls, struct MHD_Connection *conn, void **socket_context,
                      enum MHD_ConnectionNotificationCode code)
{
    struct api_guard *g = cls;
    if (code == MHD_CONNECTION_NOTIFY_STARTED) {
        struct api_guard_conn *c = calloc(1, sizeof *c);
        *socket_context = c;
        if (!c)
            return;
        const union MHD_ConnectionInfo *fi =
            MHD_get_connection_info(conn, MHD_CONNECTION_INFO_CONNECTION_FD);
        const union MHD_ConnectionInfo *ai =
            MHD_get_connection_info(conn, MHD_CONNECTION_INFO_CLIENT_ADDRESS);
        c->fd = fi ? fi->connect_fd : -1;
        addr_text(ai ? ai->client_addr : NULL, c->addr);
        c->phase = PHASE_HEAD;
        c->since = mono_s();
        if (c->fd < 0) {
            /* Nothing to shut down: not tracked. */
            free(c);
            *socket_context = NULL;
            return;
        }
        pthread_mutex_lock(&g->mu);
        c->next = g->head;
        if (g->head)
            g->head->prev = c;
        g->head = c;
        pthread_mutex_unlock(&g->mu);
    } else if (code == MHD_CONNECTION_NOTIFY_CLOSED) {
        struct api_guard_conn *c = *socket_context;
        if (!c)
            return;
        pthread_mutex_lock(&g->mu);
        if (c->prev)
            c->prev->next = c->next;
        else
            g->head = c->next;
        if (c->next)
            c->next->prev = c->prev;
        pthread_mutex_unlock(&g->mu);
        free(c);
        *socket_context = NULL;
    }
}

struct api_guard_conn *api_guard_conn_of(struct MHD_Connection *conn)
{
    const union MHD_ConnectionInfo *ci =
        MHD_get_connection_info(conn, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
    return ci ? (struct api_guard_conn *)ci->socket_context : NULL;
}

static void set_phase(struct api_guard *g, struct api_guard_conn *c, enum phase p)
{
    if (!g || !c)
        return;
    pthread_mutex_lock(&g->mu);
    c->phase = p;
    c->since = mono_s();
    c->window_bytes = 0;
    pthread_mutex_unlock(&g->mu);
}

void api_guard_head_done(struct api_guard *g, struct api_guard_conn *c, bool has_body)
{
    set_phase(g, c, has_body ? PHASE_BODY : PHASE_BUSY);
}

void api_guard_body(struct api_guard *g, struct api_guard_conn *c, size_t n)
{
    if (!g || !c)
        return;
    pthread_mutex_lock(&g->mu);
    c->window_bytes += (int64_t)n;
    pthread_mutex_unlock(&g->mu);
}

void api_guard_busy(struct api_guard *g, struct api_guard_conn *c)
{
    set_phase(g, c, PHASE_BUSY);
}

void api_guard_request_done(struct api_guard *g, struct api_guard_conn *c)
{
    set_phase(g, c, PHASE_HEAD);
}

void api_guard_counts(struct api_guard *g, int64_t *head_timeouts, int64_t *slow_bodies)
{
    *head_timeouts = *slow_bodies = 0;
    if (!g)
        return;
    pthread_mutex_lock(&g->mu);
    *head_timeouts = g->n_head_timeouts;
    *slow_bodies = g->n_slow_bodies;
    pthread_mutex_unlock(&g->mu);
}
