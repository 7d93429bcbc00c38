/* Worker pool; see workers.h.
 *
 * Shared state is the slot array, one slot per worker thread, guarded by
 * the pool mutex except for the cancel flag, an atomic_int the core polls
 * without locks.  Why a job stopped is kept beside it (stop_reason), so the
 * worker can record the right outcome: cancelled by the client, handed
 * back because the daemon drains, or abandoned because the lease was lost.
 */
#include "workers.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "adapt.h"
#include "manifest.h"
#include "meshio.h"
#include "paramjson.h"
#include "spectra.h"
#include "version.h"
#include "volume.h"

enum stop_reason { STOP_NONE = 0, STOP_CANCEL, STOP_SHUTDOWN, STOP_LOST };

struct slot {
    struct srv_workers *w;
    pthread_t thread;
    bool active;
    char job_id[37];
    int64_t tenant;
    int attempt;
    _Atomic int64_t lease_until_ms; /* as last renewed in the store */
    atomic_int cancel;
    atomic_int reason;
};

struct srv_workers {
    struct srv_workers_opts o;
    pthread_mutex_t mu;
    pthread_cond_t wake;    /* workers: a job may be queued, or stopping */
    pthread_cond_t idle;    /* drain: a job finished */
    pthread_cond_t hb_wake; /* heartbeat: stopping */
    bool stopping, joined;
    int nthreads_started;
    bool hb_started, listen_started;
    pthread_t hb_thread, listen_thread;
    bool store_down; /* the last claim failed: logged once, until one succeeds */
    struct slot *slots;
};

static void abs_deadline(struct timespec *ts, int64_t ms)
{
    clock_gettime(CLOCK_REALTIME, ts);
    ts->tv_sec += ms / 1000;
    ts->tv_nsec += (ms % 1000) * 1000000;
    if (ts->tv_nsec >= 1000000000) {
        ts->tv_sec++;
        ts->tv_nsec -= 1000000000;
    }
}

static double mono_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Job events carry the job and its tenant as fields of their own (the req
 * field is for HTTP request ids). */
static void job_event(struct srv_workers *w, enum srv_log_level lvl, const char *job,
                      int64_t tenant, const char *event, json_t *f)
{
    if (!f)
        f = json_object();
    if (f) {
        json_object_set_new(f, "job", json_string(job));
        json_object_set_new(f, "tenant", json_integer(tenant));
    }
    srv_log_event(w->o.log, lvl, NULL, event, f);
}

__attribute__((format(printf, 6, 7))) static void
job_eventf(struct srv_workers *w, enum srv_log_level lvl, const char *job, int64_t tenant,
           const char *event, const char *fmt, ...)
{
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    job_event(w, lvl, job, tenant, event, json_pack("{ss}", "msg", msg));
}

/* ---- fault injection (tests only) ----
 *
 * VOXTET_FAULT, read only when set, makes a worker fail on purpose so the
 * fault tests (tests/api/faults.sh, killpoints.sh) can drive the error paths of
 * the real daemon: "adapt" fails the core call as an internal error would,
 * "outputs" fails the output writing after the first file, and
 * "slow-outputs=MS" sleeps MS milliseconds before each output file to
 * widen the window in which a crash lands while outputs are written.
 * Unset (production), none of this runs. */
static int fault_ms(const char *name)
{
    const char *f = getenv("VOXTET_FAULT");
    size_t n = strlen(name);
    if (!f || strncmp(f, name, n) != 0 || (f[n] != '\0' && f[n] != '='))
        return -1;
    return f[n] == '=' ? atoi(f + n + 1) : 0;
}

/* ---- progress hook ---- */

struct run_ctx {
    struct slot *slot;
    int64_t last_ms;
    char *pending; /* latest stats not yet stored (rate limit) */
    struct srv_progress pending_p;
    char pending_phase[16];
};

static void store_progress(struct run_ctx *c, char *stats, const struct srv_progress *p)
{
    struct srv_workers *w = c->slot->w;
    struct srv_error err;
    struct srv_progress q = *p;
    q.stats = stats;
    enum srv_status st = srv_jobstore_progress_add(w->o.store, c->slot->job_id,
                                                   c->slot->attempt, &q, &err);
    if (st == SRV_ESTALE) {
        atomic_store(&c->slot->reason, STOP_LOST);
        atomic_store(&c->slot->cancel, 1);
    } else if (st != SRV_OK) {
        job_eventf(w, SRV_LOG_WARN, c->slot->job_id, c->slot->tenant,
                   "progress_store_failed", "%s", err.msg);
    }
    c->last_ms = p->now_ms;
}

static void flush_pending(struct run_ctx *c)
{
    if (!c->pending)
        return;
    c->pending_p.phase = c->pending_phase;
    store_progress(c, c->pending, &c->pending_p);
    free(c->pending);
    c->pending = NULL;
}

static void on_progress(const struct vt_stats *st, void *user)
{
    struct run_ctx *c = user;
    json_t *j = srv_stats_to_json(st);
    char *text = j ? json_dumps(j, JSON_COMPACT | JSON_PRESERVE_ORDER) : NULL;
    json_decref(j);
    if (!text)
        return;
    struct srv_progress p = {.progress = st->progress,
                             .stage = st->stage,
                             .nstages = st->nstages,
                             .iteration = st->iteration,
                             .phase = vt_phase_name(st->phase),
                             .now_ms = srv_now_ms()};
    free(c->pending);
    c->pending = NULL;
    if (p.now_ms - c->last_ms >= c->slot->w->o.progress_interval_ms ||
        st->phase == VT_PHASE_DONE) {
        store_progress(c, text, &p);
        free(text);
    } else {
        c->pending = text;
        c->pending_p = p;
        snprintf(c->pending_phase, sizeof c->pending_phase, "%s", p.phase);
    }
}

/* ---- one job ---- */

/* Image frame (mm) -> scanner: the NIfTI affine acts on voxel indices. */
static void frame_to_scanner(const struct vt_volume *vol, double xf[3][4])
{
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++)
            xf[r][c] = vol->affine[r][c] / vol->spacing_mm[c];
        xf[r][3] = vol->affine[r][3];
    }
}

static enum srv_status write_text_file(struct srv_workers *w, const char *job_id,
                                       const char *name, const char *text,
                                       struct srv_error *err)
{
    char final[1200];
    if (srv_files_job_output(w->o.files, job_id, name, final, sizeof final) != 0)
        return srv_error_set(err, SRV_EINVAL, "output path too long");
    return srv_files_write(w->o.files, final, text, strlen(text), err);
}

/* stats.json: the final statistics with what reproduces them: every
 * parameter as applied, the volume (its SHA-256 as uploaded) and the
 * daemon's version and build. */
static char *stats_document(const struct srv_job_rec *j, const struct vt_stats *fin,
                            const struct vt_params *p, const struct vt_volume *vol,
                            const char *volume_sha256)
{
    json_t *doc = json_pack(
        "{ss ss so so s{s[iii] s[fff] ss} s{ss ss si}}", "job_id", j->id, "volume_id",
        j->volume_id, "stats", srv_stats_to_json(fin), "params", srv_params_to_json(p),
        "volume", "dims", vol->nx, vol->ny, vol->nz, "spacing_mm", vol->spacing_mm[0],
        vol->spacing_mm[1], vol->spacing_mm[2], "sha256", volume_sha256, "voxtetd",
        "version", srv_version(), "build", srv_build(), "attempt", j->attempts);
    char *text = doc ? json_dumps(doc, JSON_INDENT(2) | JSON_PRESERVE_ORDER) : NULL;
    json_decref(doc);
    return text;
}

/* Writes every requested output and stats.json into DIR/jobs/ID.  The
 * cancel flag is read before each file: a job stopped while it writes its
 * outputs (a cancel, or a drain without grace) stops there with
 * SRV_ECANCELLED, as it would have in the adaptation. */
static enum srv_status write_outputs(struct srv_workers *w, const struct srv_job_rec *j,
                                     const struct vt_volume *vol, const char *vol_sha256,
                                     const struct vt_params *p, const struct vt_mesh *m,
                                     const struct vt_stats *fin, const atomic_int *cancel,
                                     struct srv_error *err)
{
    /* every file of the job, for the manifest: 3 formats, mesh.sol, stats.json */
    char names[5][32];
    const char *name_ptrs[5];
    size_t nnames = 0;
    enum srv_status st = srv_files_make_job_dir(w->o.files, j->id, err);
    if (st != SRV_OK)
        return st;
    double xf[3][4];
    frame_to_scanner(vol, xf);
    size_t nt = (size_t)m->nt;
    double *q = malloc((nt ? nt : 1) * sizeof *q),
           *nc = malloc((nt ? nt : 1) * sizeof *nc);
    json_t *outs = json_loads(j->outputs, 0, NULL);
    if (!q || !nc || !json_is_array(outs)) {
        st = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    vt_mesh_cell_measures(m, q, nc);
    size_t i;
    json_t *v;
    json_array_foreach(outs, i, v)
    {
        char name[32], path[1200];
        snprintf(name, sizeof name, "mesh.%s", json_string_value(v));
        if (srv_files_job_output(w->o.files, j->id, name, path, sizeof path) != 0) {
            st = srv_error_set(err, SRV_EINVAL, "output path too long");
            goto fail;
        }
        struct vt_error ve;
        vt_error_clear(&ve);
        int slow = fault_ms("slow-outputs");
        if (slow > 0)
            nanosleep(&(struct timespec){slow / 1000, (slow % 1000) * 1000000L}, NULL);
        if (atomic_load(cancel)) {
            st = srv_error_set(err, SRV_ECANCELLED, "stopped before writing %s", name);
            goto fail;
        }
        if (i > 0 && fault_ms("outputs") >= 0) {
            st = srv_error_set(err, SRV_EIO, "writing %s: injected fault", name);
            goto fail;
        }
        if (vt_meshio_write(path, m, (const double(*)[4])xf, q, nc, &ve) != VT_OK) {
            st = srv_error_set(err, SRV_EIO, "writing %s: %s", name, ve.msg);
            goto fail;
        }
        if (nnames < 4)
            snprintf(names[nnames++], sizeof names[0], "%s", name);
        if (nnames < 4 && strcmp(name, "mesh.mesh") == 0)
            snprintf(names[nnames++], sizeof names[0], "mesh.sol");
    }
    snprintf(names[nnames++], sizeof names[0], "stats.json");
    for (size_t k = 0; k < nnames; k++)
        name_ptrs[k] = names[k];
    char *doc = stats_document(j, fin, p, vol, vol_sha256);
    if (!doc) {
        st = srv_error_set(err, SRV_ENOMEM, "out of memory");
        goto fail;
    }
    st = write_text_file(w, j->id, "stats.json", doc, err);
    free(doc);
    if (st != SRV_OK)
        goto fail;
    st = srv_manifest_write(w->o.files, j->id, name_ptrs, nnames, vol_sha256, j->attempts,
                            err);
    if (st != SRV_OK)
        goto fail;
    /* The writers renamed into the job directory: make the names durable. */
    char dir[1200];
    srv_files_job_dir(w->o.files, j->id, dir, sizeof dir);
    int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    /* One rule for the daemon's files: 0600 (the mesh writers of core/
     * make files others can read, as the offline tool wants). */
    DIR *dd = dfd >= 0 ? fdopendir(dup(dfd)) : NULL;
    for (struct dirent *e; dd && (e = readdir(dd)) != NULL;)
        if (e->d_name[0] != '.')
            (void)fchmodat(dfd, e->d_name, 0600, 0);
    if (dd)
        closedir(dd);
    if (dfd < 0 || fsync(dfd) != 0)
        st = srv_error_set(err, SRV_EIO, "fsync job directory: %s", strerror(errno));
    if (dfd >= 0)
        close(dfd);
fail:
    json_decref(outs);
    free(q);
    free(nc);
    return st;
}

/* The outputs' size from the manifest just written, for the token's
 * stored-bytes quota.  Best effort: a store that does not answer leaves
 * the job counted at 0 bytes (the finish that follows has its own retry). */
static void record_output_bytes(struct srv_workers *w, const struct srv_job_rec *j)
{
    json_t *m = srv_manifest_read(w->o.files, j->id);
    int64_t bytes = 0;
    size_t i;
    json_t *v;
    json_array_foreach(json_object_get(m, "files"), i, v)
    {
        bytes += (int64_t)json_integer_value(json_object_get(v, "bytes"));
    }
    json_decref(m);
    struct srv_error err;
    if (srv_jobstore_job_output_bytes(w->o.store, j->id, j->attempts, bytes, &err) !=
        SRV_OK)
        srv_logf(w->o.log, SRV_LOG_WARN, j->id, "job_output_bytes", "%s", err.msg);
}

static void finish(struct slot *s, const struct srv_job_rec *j, enum srv_job_state state,
                   const char *error, double t0)
{
    struct srv_workers *w = s->w;
    struct srv_error err;
    enum srv_status st = srv_jobstore_finish(w->o.store, j->id, j->attempts, state, error,
                                             srv_now_ms(), &err);
    /* The database is unreachable: the outputs are on disk under their final
     * names, so keep trying to commit them for as long as the lease (kept
     * alive by the heartbeat whenever the database answers) says the job is
     * ours.  Past it, another node may run the job again; its outputs then
     * replace these, file by file, and only its commit is visible. */
    if (st == SRV_EDB)
        srv_logf(w->o.log, SRV_LOG_WARN, j->id, "job_finish_retrying", "%s", err.msg);
    while (st == SRV_EDB && srv_now_ms() < atomic_load(&s->lease_until_ms)) {
        struct timespec ts = {0, 200 * 1000000};
        nanosleep(&ts, NULL);
        st = srv_jobstore_finish(w->o.store, j->id, j->attempts, state, error,
                                 srv_now_ms(), &err);
    }
    if (st == SRV_OK) {
        srv_metrics_job_duration(w->o.metrics, srv_job_state_name(state), mono_s() - t0);
        json_t *f = json_pack("{ss si sf}", "status", srv_job_state_name(state),
                              "attempt", j->attempts, "seconds", mono_s() - t0);
        if (f && error)
            json_object_set_new(f, "error", json_string(error));
        job_event(w, state == SRV_JOB_FAILED ? SRV_LOG_WARN : SRV_LOG_INFO, j->id,
                  j->tenant, "job_finished", f);
    } else {
        job_eventf(w, SRV_LOG_WARN, j->id, j->tenant, "job_finish_dropped", "%s",
                   err.msg);
        /* Outputs of a job deleted while it ran would be orphans; but when a
         * newer attempt owns the job, the files are (or will be) its own. */
        struct srv_job_rec now;
        memset(&now, 0, sizeof now);
        if (st == SRV_ESTALE &&
            srv_jobstore_job_get(w->o.store, -1, j->id, &now, NULL) == SRV_ENOTFOUND)
            srv_files_remove_job(w->o.files, j->id);
        else if (st == SRV_ESTALE)
            srv_job_rec_cleanup(&now);
    }
}

/* Reads the job's volume and parameters; on failure a client-safe reason. */
static int prepare(struct srv_workers *w, const struct srv_job_rec *j,
                   struct vt_volume **vol, struct vt_params *p, struct vt_spectrum **sp,
                   char vol_sha256[65], char *why, size_t cap)
{
    struct srv_volume_rec vr;
    if (srv_jobstore_volume_get(w->o.store, j->tenant, j->volume_id, &vr, NULL) !=
        SRV_OK) {
        snprintf(why, cap, "the volume of this job no longer exists");
        return -1;
    }
    memcpy(vol_sha256, vr.sha256, 65);
    char path[1200];
    srv_files_volume_path(w->o.files, vr.id, vr.gz, path, sizeof path);
    struct vt_volume_read_opts ro = {.t_index = 0, .max_voxels = w->o.max_voxels};
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_volume_read(vol, path, &ro, &ve) != VT_OK) {
        /* The reason reaches the client as the job's error: no paths. */
        char *at = strstr(ve.msg, path);
        if (at)
            memmove(at, at + strlen(path), strlen(at + strlen(path)) + 1);
        job_eventf(w, SRV_LOG_ERROR, j->id, j->tenant, "volume_read_failed", "%s",
                   ve.msg);
        snprintf(why, cap, "reading the volume: %s", ve.msg);
        return -1;
    }
    vt_params_default(p);
    json_t *pj = json_loads(j->params, 0, NULL);
    int rc = srv_params_from_json(pj, p, why, cap);
    json_decref(pj);
    if (rc == 0 && vt_params_validate(p, &ve) != VT_OK) {
        snprintf(why, cap, "%s", ve.msg);
        rc = -1;
    }
    if (rc != 0) {
        vt_volume_destroy(*vol);
        *vol = NULL;
    }
    /* a target_tets job solves its TELM on the cached spectrum, and a
     * stage fitted on the mesh takes its density from it (rebuilt by the
     * adaptation itself when it cannot be read) */
    if (rc == 0 && (p->target_tets > 0 || vt_params_fits_mesh(p)) &&
        srv_spectra_load(w->o.files, vr.id, vr.gz, p->hessian_rings, w->o.max_voxels, sp,
                         NULL) != SRV_OK)
        *sp = NULL;
    return rc;
}

static void run_job(struct slot *s, const struct srv_job_rec *j)
{
    struct srv_workers *w = s->w;
    double t0 = mono_s();
    char why[600];
    struct vt_volume *vol = NULL;
    struct vt_mesh *mesh = NULL;
    struct vt_params p;
    struct vt_spectrum *sp = NULL;
    char vol_sha256[65];
    job_event(w, SRV_LOG_INFO, j->id, j->tenant, "job_started",
              json_pack("{si}", "attempt", j->attempts));
    if (prepare(w, j, &vol, &p, &sp, vol_sha256, why, sizeof why) != 0) {
        finish(s, j, SRV_JOB_FAILED, why, t0);
        return;
    }
    struct run_ctx ctx = {.slot = s, .last_ms = 0};
    struct vt_adapt_hooks hooks = {on_progress, &ctx, &s->cancel, sp};
    struct vt_stats fin;
    memset(&fin, 0, sizeof fin);
    struct vt_error ve;
    vt_error_clear(&ve);
    enum vt_status st = VT_ECANCELLED;
    if (!j->cancel_requested && !atomic_load(&s->cancel)) {
        if (fault_ms("adapt") >= 0)
            st = vt_error_set(&ve, VT_EINTERNAL, "injected fault (VOXTET_FAULT=adapt)");
        else
            st = vt_adapt_run(vol, &p, &hooks, &mesh, &fin, &ve);
    }
    flush_pending(&ctx);
    struct srv_error err;
    srv_error_clear(&err);
    enum srv_status ws = SRV_OK;
    if (st == VT_OK && atomic_load(&s->reason) != STOP_LOST) {
        ws = write_outputs(w, j, vol, vol_sha256, &p, mesh, &fin, &s->cancel, &err);
        if (ws != SRV_OK)
            srv_files_remove_job(w->o.files, j->id);
        if (ws == SRV_ECANCELLED)
            st = VT_ECANCELLED;
    }
    int reason = atomic_load(&s->reason);
    if (reason == STOP_LOST) {
        job_eventf(w, SRV_LOG_WARN, j->id, j->tenant, "job_abandoned",
                   "attempt %d lost the job (reclaimed or deleted)", j->attempts);
    } else if (st == VT_ECANCELLED && reason == STOP_SHUTDOWN) {
        if (srv_jobstore_release(w->o.store, j->id, j->attempts, &err) == SRV_OK)
            job_eventf(w, SRV_LOG_INFO, j->id, j->tenant, "job_released",
                       "handed back to the queue by a draining worker");
    } else if (st == VT_ECANCELLED) {
        finish(s, j, SRV_JOB_CANCELLED, NULL, t0);
    } else if (st != VT_OK) {
        snprintf(why, sizeof why, "%s: %s", vt_status_message(st), ve.msg);
        finish(s, j, SRV_JOB_FAILED, why, t0);
    } else if (ws == SRV_OK) {
        record_output_bytes(w, j);
        finish(s, j, SRV_JOB_SUCCEEDED, NULL, t0);
    } else {
        job_eventf(w, SRV_LOG_ERROR, j->id, j->tenant, "job_outputs_failed", "%s",
                   err.msg);
        /* A full disk is the one cause the operator can act on at once. */
        finish(s, j, SRV_JOB_FAILED,
               strstr(err.msg, strerror(ENOSPC)) || strstr(err.msg, strerror(EFBIG))
                   ? "the outputs could not be written: no space left on the "
                     "server's data disk"
                   : "the outputs could not be written",
               t0);
    }
    vt_mesh_destroy(mesh);
    vt_spectrum_destroy(sp);
    vt_volume_destroy(vol);
}

/* ---- threads ---- */

/* Every thread of the pool runs until destroy sets stopping. */
static bool stopping(struct srv_workers *w)
{
    pthread_mutex_lock(&w->mu);
    bool stop = w->stopping;
    pthread_mutex_unlock(&w->mu);
    return stop;
}

/* Jobs are batch work and HTTP is interactive: on a machine with as many
 * busy workers as cores, equal priorities make status polls queue behind
 * the adaptation (p99 87 ms at 3,600 requests/s from 64 clients on 2
 * cores; the same run gave 1.6 times the throughput at nice 10).  A
 * worker thread therefore lowers its own priority (Linux nice is per
 * thread, and the core's helper threads inherit it); jobs lose nothing
 * when the API is idle.  Best effort: failure changes nothing else. */
#define WORKER_NICE 10

static void *worker_main(void *arg)
{
    struct slot *s = arg;
    struct srv_workers *w = s->w;
    errno = 0;
    int cur = getpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid));
    if (errno == 0 && cur < WORKER_NICE)
        (void)setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), WORKER_NICE);
    while (!stopping(w)) {
        struct srv_job_rec j;
        bool found = false;
        struct srv_error err;
        /* Claim and publish under the pool mutex, so drain never misses a job
         * that was claimed just as it set `stopping`. */
        pthread_mutex_lock(&w->mu);
        enum srv_status cst = SRV_OK;
        if (!w->stopping &&
            (cst = srv_jobstore_claim(w->o.store, SRV_NOW_IN_TX, w->o.lease_ms, &j,
                                      &found, &err)) != SRV_OK) {
            /* The store is unreachable: no claims until it answers again. */
            if (!w->store_down)
                srv_logf(w->o.log, SRV_LOG_ERROR, NULL, "claim_failed", "%s", err.msg);
            w->store_down = true;
            found = false;
        } else if (!w->stopping && w->store_down) {
            srv_logf(w->o.log, SRV_LOG_INFO, NULL, "claim_resumed",
                     "the job store answers again");
            w->store_down = false;
        }
        if (found) {
            if (j.attempts == 1 && j.started_ms >= j.created_ms)
                srv_metrics_queue_wait(w->o.metrics,
                                       (double)(j.started_ms - j.created_ms) / 1000.0);
            s->active = true;
            snprintf(s->job_id, sizeof s->job_id, "%s", j.id);
            s->tenant = j.tenant;
            s->attempt = j.attempts;
            atomic_store(&s->lease_until_ms, j.lease_until_ms);
            atomic_store(&s->cancel, 0);
            atomic_store(&s->reason, STOP_NONE);
        } else if (!w->stopping) {
            /* Woken by the API of this process or by the store's listener
             * (another node queued a job); the timeout is the fallback. */
            struct timespec ts;
            abs_deadline(&ts, cst == SRV_OK ? 500 : 1000);
            pthread_cond_timedwait(&w->wake, &w->mu, &ts);
        }
        pthread_mutex_unlock(&w->mu);
        if (!found)
            continue;
        run_job(s, &j);
        srv_job_rec_cleanup(&j);
        pthread_mutex_lock(&w->mu);
        s->active = false;
        s->job_id[0] = '\0';
        pthread_cond_broadcast(&w->idle);
        pthread_mutex_unlock(&w->mu);
    }
    return NULL;
}

static void *heartbeat_main(void *arg)
{
    struct srv_workers *w = arg;
    int64_t period = w->o.lease_ms / 3 < 1000 ? w->o.lease_ms / 3 : 1000;
    int64_t last_reclaim = srv_now_ms();
    pthread_mutex_lock(&w->mu);
    while (!w->joined) {
        struct timespec ts;
        abs_deadline(&ts, period);
        pthread_cond_timedwait(&w->hb_wake, &w->mu, &ts);
        if (w->joined)
            break;
        for (int i = 0; i < w->o.nworkers; i++) {
            struct slot *s = &w->slots[i];
            if (!s->active)
                continue;
            bool cancel = false;
            struct srv_error err;
            int64_t until = srv_now_ms() + w->o.lease_ms;
            enum srv_status st = srv_jobstore_heartbeat(w->o.store, s->job_id, s->attempt,
                                                        until, &cancel, &err);
            if (st == SRV_OK)
                atomic_store(&s->lease_until_ms, until);
            if (st == SRV_ESTALE) {
                atomic_store(&s->reason, STOP_LOST);
                atomic_store(&s->cancel, 1);
            } else if (st == SRV_OK && cancel && atomic_load(&s->reason) == STOP_NONE) {
                atomic_store(&s->reason, STOP_CANCEL);
                atomic_store(&s->cancel, 1);
            }
        }
        int64_t now = srv_now_ms();
        if (w->o.node_id) {
            int running = 0;
            for (int i = 0; i < w->o.nworkers; i++)
                running += w->slots[i].active;
            (void)srv_jobstore_node_seen(w->o.store, w->o.node_id, now, running, NULL);
        }
        /* Any live node takes back the jobs of a node that died. */
        if (now - last_reclaim >= w->o.lease_ms) {
            int rq = 0, fl = 0;
            if (srv_jobstore_reclaim(w->o.store, now, false, w->o.max_attempts, &rq, &fl,
                                     NULL) == SRV_OK &&
                rq + fl > 0) {
                srv_metrics_reclaims(w->o.metrics, rq + fl);
                srv_logf(w->o.log, SRV_LOG_WARN, NULL, "lease_reclaim",
                         "%d job(s) requeued, %d failed after expired leases", rq, fl);
                pthread_cond_broadcast(&w->wake);
            }
            last_reclaim = now;
        }
    }
    pthread_mutex_unlock(&w->mu);
    return NULL;
}

/* On a shared store: waits for the store's notifications (a job queued or
 * handed back on any node) and wakes an idle worker at once. */
static void *listen_main(void *arg)
{
    struct srv_workers *w = arg;
    while (!stopping(w)) {
        int r = srv_jobstore_wait(w->o.store, 200);
        if (r > 0) {
            pthread_mutex_lock(&w->mu);
            pthread_cond_broadcast(&w->wake);
            pthread_mutex_unlock(&w->mu);
        } else if (r < 0) {
            struct timespec ts = {0, 200 * 1000000};
            nanosleep(&ts, NULL);
        }
    }
    return NULL;
}

enum srv_status srv_workers_start(struct srv_workers **out,
                                  const struct srv_workers_opts *o, struct srv_error *err)
{
    struct srv_workers *w = calloc(1, sizeof *w);
    if (!w)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    w->o = *o;
    if (w->o.nworkers < 1)
        w->o.nworkers = 1;
    if (w->o.lease_ms < 300)
        w->o.lease_ms = 300;
    pthread_mutex_init(&w->mu, NULL);
    pthread_cond_init(&w->wake, NULL);
    pthread_cond_init(&w->idle, NULL);
    pthread_cond_init(&w->hb_wake, NULL);
    w->slots = calloc((size_t)w->o.nworkers, sizeof *w->slots);
    if (!w->slots) {
        srv_workers_destroy(w);
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    }
    for (int i = 0; i < w->o.nworkers; i++) {
        w->slots[i].w = w;
        atomic_init(&w->slots[i].cancel, 0);
        atomic_init(&w->slots[i].reason, STOP_NONE);
        atomic_init(&w->slots[i].lease_until_ms, 0);
    }
    for (int i = 0; i < w->o.nworkers; i++) {
        if (pthread_create(&w->slots[i].thread, NULL, worker_main, &w->slots[i]) != 0) {
            srv_workers_destroy(w);
            return srv_error_set(err, SRV_ENOMEM, "cannot start worker threads");
        }
        w->nthreads_started++;
    }
    if (pthread_create(&w->hb_thread, NULL, heartbeat_main, w) != 0) {
        srv_workers_destroy(w);
        return srv_error_set(err, SRV_ENOMEM, "cannot start the heartbeat thread");
    }
    w->hb_started = true;
    if (srv_jobstore_shared(w->o.store)) {
        if (pthread_create(&w->listen_thread, NULL, listen_main, w) != 0) {
            srv_workers_destroy(w);
            return srv_error_set(err, SRV_ENOMEM, "cannot start the listener thread");
        }
        w->listen_started = true;
    }
    *out = w;
    return SRV_OK;
}

void srv_workers_notify(struct srv_workers *w)
{
    if (!w)
        return;
    pthread_mutex_lock(&w->mu);
    pthread_cond_signal(&w->wake);
    pthread_mutex_unlock(&w->mu);
}

bool srv_workers_cancel(struct srv_workers *w, const char *job_id)
{
    bool hit = false;
    if (!w)
        return false;
    pthread_mutex_lock(&w->mu);
    for (int i = 0; i < w->o.nworkers; i++) {
        struct slot *s = &w->slots[i];
        if (s->active && strcmp(s->job_id, job_id) == 0) {
            if (atomic_load(&s->reason) == STOP_NONE)
                atomic_store(&s->reason, STOP_CANCEL);
            atomic_store(&s->cancel, 1);
            hit = true;
        }
    }
    pthread_mutex_unlock(&w->mu);
    return hit;
}

int srv_workers_running(struct srv_workers *w)
{
    int n = 0;
    if (!w)
        return 0;
    pthread_mutex_lock(&w->mu);
    for (int i = 0; i < w->o.nworkers; i++)
        n += w->slots[i].active;
    pthread_mutex_unlock(&w->mu);
    return n;
}

void srv_workers_drain(struct srv_workers *w, int64_t grace_ms)
{
    if (!w)
        return;
    pthread_mutex_lock(&w->mu);
    if (w->joined) {
        pthread_mutex_unlock(&w->mu);
        return;
    }
    w->stopping = true;
    pthread_cond_broadcast(&w->wake);
    struct timespec ts;
    abs_deadline(&ts, grace_ms);
    for (;;) {
        int running = 0;
        for (int i = 0; i < w->o.nworkers; i++)
            running += w->slots[i].active;
        if (!running || pthread_cond_timedwait(&w->idle, &w->mu, &ts) == ETIMEDOUT)
            break;
    }
    for (int i = 0; i < w->o.nworkers; i++) {
        struct slot *s = &w->slots[i];
        if (s->active) {
            if (atomic_load(&s->reason) == STOP_NONE)
                atomic_store(&s->reason, STOP_SHUTDOWN);
            atomic_store(&s->cancel, 1);
        }
    }
    pthread_mutex_unlock(&w->mu);
    for (int i = 0; i < w->nthreads_started; i++)
        pthread_join(w->slots[i].thread, NULL);
    if (w->listen_started)
        pthread_join(w->listen_thread, NULL);
    w->listen_started = false;
    pthread_mutex_lock(&w->mu);
    w->joined = true;
    pthread_cond_broadcast(&w->hb_wake);
    pthread_mutex_unlock(&w->mu);
    if (w->hb_started)
        pthread_join(w->hb_thread, NULL);
    w->hb_started = false;
}

void srv_workers_destroy(struct srv_workers *w)
{
    if (!w)
        return;
    srv_workers_drain(w, 0);
    pthread_cond_destroy(&w->wake);
    pthread_cond_destroy(&w->idle);
    pthread_cond_destroy(&w->hb_wake);
    pthread_mutex_destroy(&w->mu);
    free(w->slots);
    free(w);
}
