/* The retention sweeper's thread; see sweeper.h. */
#include "sweeper.h"

#include <errno.h>
#include <pthread.h>
#include <stdbool.h>
#include <stdlib.h>
#include <time.h>

/* Rows per transaction: a sweep holds the write lock (SQLite) for one
 * batch only, so requests are never kept waiting behind a long backlog. */
#define BATCH 50

struct srv_sweeper {
    struct srv_sweeper_opts o;
    pthread_t th;
    pthread_mutex_t mu;
    pthread_cond_t cv;
    bool stop;
};

enum srv_status srv_sweeper_round(const struct srv_sweeper_opts *o, int64_t now_ms,
                                  int *deleted, int *removed, struct srv_error *err)
{
    int nd = 0, nr = 0, nj = 0, nv = 0;
    enum srv_status st;
    do {
        nj = nv = 0;
        st = srv_jobstore_sweep(o->store, now_ms, BATCH, &nj, &nv, err);
        nd += nj + nv;
        srv_metrics_retention(o->metrics, nj, nv);
    } while (st == SRV_OK && (nj == BATCH || nv == BATCH));
    /* Files of this round's rows and of any round a crash cut short. */
    for (bool more = st == SRV_OK; more;) {
        struct srv_expired_rec *a = NULL;
        size_t n = 0;
        if ((st = srv_jobstore_expired_pending(o->store, BATCH, &a, &n, err)) != SRV_OK)
            break;
        for (size_t i = 0; i < n && st == SRV_OK; i++) {
            if (a[i].volume)
                srv_files_remove_volume(o->files, a[i].id);
            else
                srv_files_remove_job(o->files, a[i].id);
            if ((st = srv_jobstore_expired_done(o->store, a[i].id, srv_now_ms(), err)) ==
                SRV_OK)
                nr++;
        }
        free(a);
        more = st == SRV_OK && n == BATCH;
    }
    if (deleted)
        *deleted = nd;
    if (removed)
        *removed = nr;
    return st;
}

static void *run(void *arg)
{
    struct srv_sweeper *s = arg;
    pthread_mutex_lock(&s->mu);
    while (!s->stop) {
        pthread_mutex_unlock(&s->mu);
        int nd = 0, nr = 0;
        struct srv_error err;
        srv_error_clear(&err);
        enum srv_status st = srv_sweeper_round(&s->o, srv_now_ms(), &nd, &nr, &err);
        if (st != SRV_OK)
            srv_logf(s->o.log, SRV_LOG_WARN, NULL, "retention_sweep_failed", "%s",
                     err.msg);
        else if (nd || nr)
            srv_log_event(s->o.log, SRV_LOG_INFO, NULL, "retention_swept",
                          json_pack("{si si}", "deleted", nd, "files_removed", nr));
        struct timespec until;
        clock_gettime(CLOCK_REALTIME, &until);
        int64_t ns = until.tv_nsec + (s->o.period_ms % 1000) * 1000000;
        until.tv_sec += (time_t)(s->o.period_ms / 1000 + ns / 1000000000);
        until.tv_nsec = (long)(ns % 1000000000);
        pthread_mutex_lock(&s->mu);
        while (!s->stop && pthread_cond_timedwait(&s->cv, &s->mu, &until) != ETIMEDOUT)
            ;
    }
    pthread_mutex_unlock(&s->mu);
    return NULL;
}

enum srv_status srv_sweeper_start(struct srv_sweeper **out,
                                  const struct srv_sweeper_opts *o, struct srv_error *err)
{
    struct srv_sweeper *s = calloc(1, sizeof *s);
    if (!s)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    s->o = *o;
    if (s->o.period_ms < 100)
        s->o.period_ms = 100;
    pthread_mutex_init(&s->mu, NULL);
    pthread_cond_init(&s->cv, NULL);
    if (pthread_create(&s->th, NULL, run, s) != 0) {
        pthread_cond_destroy(&s->cv);
        pthread_mutex_destroy(&s->mu);
        free(s);
        return srv_error_set(err, SRV_ENOMEM, "cannot start the retention sweeper");
    }
    *out = s;
    return SRV_OK;
}

void srv_sweeper_stop(struct srv_sweeper *s)
{
    if (!s)
        return;
    pthread_mutex_lock(&s->mu);
    s->stop = true;
    pthread_cond_signal(&s->cv);
    pthread_mutex_unlock(&s->mu);
    pthread_join(s->th, NULL);
    pthread_cond_destroy(&s->cv);
    pthread_mutex_destroy(&s->mu);
    free(s);
}
