/* Queue throughput of the job store on a shared database (make bench,
 * through tests/bench/cluster.sh):
 *
 *   queue_bench STORE MIGRATIONS_DIR NJOBS NODES...
 *
 * For each node count: NJOBS fresh queued jobs on a 16^3 volume record (a
 * tenant of their own; earlier rounds' jobs are all finished), then NODES stores (one per
 * node, each its own connection pool, as separate voxtetd processes have)
 * with WORKERS threads each drain the queue doing exactly the store work a
 * worker does per job: claim, one heartbeat, one progress row, finish.  The
 * meshing itself is left out: what is measured is what the queue adds to
 * every job.  Prints one table row per node count: jobs/s, claim latency
 * p50/p99, and the queue overhead per job (the four store calls, mean and
 * p99), against the 20 ms target.  QUEUE_TENANTS=T (default 1) spreads
 * each round's jobs over T tokens, round-robin, for the cost of the fair
 * claim's choice between tokens.
 */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "jobstore.h"

#define WORKERS 2
#define MAX_NODES 16

static double mono_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

static int cmp_dbl(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double pct(double *v, size_t n, double p)
{
    if (n == 0)
        return 0;
    qsort(v, n, sizeof *v, cmp_dbl);
    size_t i = (size_t)(p / 100.0 * (double)(n - 1) + 0.5);
    return v[i < n ? i : n - 1];
}

struct worker {
    struct srv_jobstore *s;
    double *claim_ms, *job_ms;
    size_t n, cap;
    int errors;
};

static void *drain(void *arg)
{
    struct worker *w = arg;
    for (;;) {
        struct srv_job_rec j;
        bool found = false, cancel = false;
        double t0 = mono_ms();
        int64_t now = srv_now_ms();
        if (srv_jobstore_claim(w->s, now, 30000, &j, &found, NULL) != SRV_OK) {
            w->errors++;
            continue;
        }
        double t1 = mono_ms();
        if (!found)
            break;
        struct srv_progress p = {.progress = 0.5,
                                 .stage = 0,
                                 .nstages = 1,
                                 .iteration = 1,
                                 .phase = "smooth",
                                 .stats = "{\"nv\":4913}",
                                 .now_ms = now};
        if (srv_jobstore_heartbeat(w->s, j.id, j.attempts, now + 30000, &cancel, NULL) !=
                SRV_OK ||
            srv_jobstore_progress_add(w->s, j.id, j.attempts, &p, NULL) != SRV_OK ||
            srv_jobstore_finish(w->s, j.id, j.attempts, SRV_JOB_SUCCEEDED, NULL,
                                srv_now_ms(), NULL) != SRV_OK)
            w->errors++;
        double t2 = mono_ms();
        srv_job_rec_cleanup(&j);
        if (w->n < w->cap) {
            w->claim_ms[w->n] = t1 - t0;
            w->job_ms[w->n] = t2 - t0;
            w->n++;
        }
    }
    return NULL;
}

#define MAX_TENANTS 64

static int reset(const char *store, const char *mig, int njobs, int ntenants, int round)
{
    struct srv_error err;
    struct srv_jobstore *s;
    if (srv_jobstore_open(&s, store, mig, &err) != SRV_OK) {
        fprintf(stderr, "queue_bench: %s\n", err.msg);
        return -1;
    }
    int64_t tenant[MAX_TENANTS];
    char hash[65];
    struct srv_volume_rec vols[MAX_TENANTS];
    struct srv_volume_rec v = {.dims = {16, 16, 16},
                               .spacing_mm = {1, 1, 1},
                               .datatype = 16,
                               .nifti_version = 1,
                               .bytes = 16384,
                               .gz = true,
                               .created_ms = 1};
    strcpy(v.sha256, "00");
    int rc = 0;
    for (int t = 0; rc == 0 && t < ntenants; t++) {
        char name[32]; /* a live token's name is unique: tokens per round */
        snprintf(name, sizeof name, "bench-%d-%d", round, t);
        snprintf(hash, sizeof hash, "bench-%lld-%d", (long long)srv_now_ms(), t);
        snprintf(v.id, sizeof v.id, "%08u-0000-4000-8%03d-%012u",
                 (unsigned)round % 100000000u, t, (unsigned)(srv_now_ms() % 1000000000));
        if (srv_jobstore_token_add(s, name, hash, 1, &tenant[t], &err) != SRV_OK)
            rc = -1;
        v.tenant = tenant[t];
        if (rc == 0 && srv_jobstore_volume_insert(s, &v, &err) != SRV_OK)
            rc = -1;
        vols[t] = v;
    }
    for (int i = 0; rc == 0 && i < njobs; i++) {
        char id[48];
        snprintf(id, sizeof id, "%08u-0000-4000-9000-%012d", (unsigned)round % 100000000u,
                 i % 1000000);
        struct srv_job_new n = {.id = id,
                                .tenant = tenant[i % ntenants],
                                .volume_id = vols[i % ntenants].id,
                                .params = "{\"telm\":5}",
                                .outputs = "[\"vtu\"]",
                                .now_ms = srv_now_ms()};
        struct srv_job_rec j;
        bool existed;
        if (srv_jobstore_job_create(s, &n, &j, &existed, &err) != SRV_OK)
            rc = -1;
        else
            srv_job_rec_cleanup(&j);
    }
    if (rc != 0)
        fprintf(stderr, "queue_bench: %s\n", err.msg);
    srv_jobstore_close(s);
    return rc;
}

int main(int argc, char **argv)
{
    if (argc < 5) {
        fprintf(stderr, "usage: queue_bench STORE MIGRATIONS_DIR NJOBS NODES...\n");
        return 2;
    }
    const char *store = argv[1], *mig = argv[2];
    int njobs = atoi(argv[3]);
    const char *tv = getenv("QUEUE_TENANTS");
    int ntenants = tv ? atoi(tv) : 1;
    if (ntenants < 1 || ntenants > MAX_TENANTS) {
        fprintf(stderr, "queue_bench: QUEUE_TENANTS from 1 to %d\n", MAX_TENANTS);
        return 2;
    }
    if (ntenants > 1)
        printf("# %d tokens, the jobs round-robin between them\n", ntenants);
    printf("%-6s %-8s %6s %8s %8s %9s %9s %12s %12s %7s\n", "nodes", "workers", "jobs",
           "seconds", "jobs/s", "claim_p50", "claim_p99", "overhead_avg", "overhead_p99",
           "target");
    int fails = 0;
    /* Rounds are numbered per run, so a second run on the same database
     * (cluster.sh runs three) names new tokens and new job ids. */
    int run = (int)(srv_now_ms() / 1000 % 1000000);
    for (int a = 4; a < argc; a++) {
        int nodes = atoi(argv[a]);
        if (nodes < 1 || nodes > MAX_NODES ||
            reset(store, mig, njobs, ntenants, run * 10 + a) != 0)
            return 1;
        struct srv_jobstore *s[MAX_NODES];
        struct worker w[MAX_NODES * WORKERS];
        pthread_t th[MAX_NODES * WORKERS];
        int nw = nodes * WORKERS;
        for (int k = 0; k < nodes; k++)
            if (srv_jobstore_open(&s[k], store, mig, NULL) != SRV_OK)
                return 1;
        for (int i = 0; i < nw; i++) {
            w[i] = (struct worker){s[i / WORKERS],
                                   calloc((size_t)njobs, sizeof(double)),
                                   calloc((size_t)njobs, sizeof(double)),
                                   0,
                                   (size_t)njobs,
                                   0};
        }
        double t0 = mono_ms();
        for (int i = 0; i < nw; i++)
            pthread_create(&th[i], NULL, drain, &w[i]);
        size_t total = 0;
        int errors = 0;
        for (int i = 0; i < nw; i++) {
            pthread_join(th[i], NULL);
            total += w[i].n;
            errors += w[i].errors;
        }
        double secs = (mono_ms() - t0) / 1e3;
        double *claim = malloc(total * sizeof *claim), *job = malloc(total * sizeof *job);
        size_t m = 0;
        double sum = 0;
        for (int i = 0; i < nw; i++) {
            for (size_t k = 0; k < w[i].n; k++, m++) {
                claim[m] = w[i].claim_ms[k];
                job[m] = w[i].job_ms[k];
                sum += job[m];
            }
            free(w[i].claim_ms);
            free(w[i].job_ms);
        }
        double avg = total ? sum / (double)total : 0;
        bool ok = total == (size_t)njobs && errors == 0 && avg < 20.0;
        fails += !ok;
        printf("%-6d %-8d %6zu %8.2f %8.1f %9.2f %9.2f %12.2f %12.2f %7s\n", nodes,
               WORKERS, total, secs, (double)total / secs, pct(claim, total, 50),
               pct(claim, total, 99), avg, pct(job, total, 99), ok ? "<20ms" : "MISS");
        if (errors)
            printf("# %d store errors\n", errors);
        free(claim);
        free(job);
        for (int k = 0; k < nodes; k++)
            srv_jobstore_close(s[k]);
    }
    return fails ? 1 : 0;
}
