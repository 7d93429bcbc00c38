/* The DICOM C-STORE receiver: AE table, spools, assembly; see dicomrecv.h.
 *
 * Threads: the network threads (dicomscp.cc) call the hooks below, which
 * touch only the pending list under r->m; the assembler thread takes a
 * quiet series off the list and does the slow part (reading, storing,
 * queueing) without the lock.  A series with an image being written
 * (inflight > 0) is never quiet.
 */
#include "dicomrecv.h"

#include <jansson.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <uuid/uuid.h>

#include "adapt.h"
#include "dicom.h"
#include "dicomscp.h"
#include "dicomstore.h"
#include "paramjson.h"
#include "sha256.h"
#include "token.h"

#define MAX_PENDING 64
#define MAX_AES 256

struct ae_entry {
    char aet[17];
    int64_t tenant;
    bool has_job;
    struct vt_params params;
    char *outputs; /* JSON array text */
};

struct pending {
    char aet[17];
    char uid[65];
    char dir[1200];
    int nimages; /* file names handed out */
    int nstored; /* images written */
    int inflight;
    int64_t last_ms;
};

struct srv_dicom_recv {
    struct srv_dicom_recv_deps d;
    struct ae_entry aes[MAX_AES];
    int naes;
    struct srv_dicom_scp *scp;
    pthread_mutex_t m;
    struct pending pend[MAX_PENDING];
    int npend;
    pthread_t assembler;
    bool assembler_started;
    atomic_bool stop;
};

static const struct ae_entry *find_ae(const struct srv_dicom_recv *r, const char *aet)
{
    for (int i = 0; i < r->naes; i++)
        if (strcmp(r->aes[i].aet, aet) == 0)
            return &r->aes[i];
    return NULL;
}

/* ---------------------------------------------------------- configuration */

static enum srv_status load_param_set(json_t *set, const char *name, struct ae_entry *e,
                                      struct srv_error *err)
{
    char msg[400];
    if (!json_is_object(set))
        return srv_error_set(err, SRV_EUSAGE, "param_sets.%s: expected an object", name);
    vt_params_default(&e->params);
    if (srv_params_from_json(json_object_get(set, "params"), &e->params, msg, sizeof msg))
        return srv_error_set(err, SRV_EUSAGE, "param_sets.%s: %s", name, msg);
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_params_validate(&e->params, &ve) != VT_OK)
        return srv_error_set(err, SRV_EUSAGE, "param_sets.%s: params.%s", name, ve.msg);
    json_t *outs = json_object_get(set, "outputs");
    if (!outs)
        outs = json_pack("[s]", "vtu");
    else
        json_incref(outs);
    size_t i;
    json_t *o;
    bool ok = json_is_array(outs) && json_array_size(outs) > 0;
    json_array_foreach(outs, i, o)
    {
        const char *s = json_string_value(o);
        ok = ok && s && (!strcmp(s, "vtu") || !strcmp(s, "msh") || !strcmp(s, "mesh"));
    }
    if (ok)
        e->outputs = json_dumps(outs, JSON_COMPACT);
    json_decref(outs);
    if (!ok)
        return srv_error_set(err, SRV_EUSAGE,
                             "param_sets.%s.outputs: expected a non-empty array of "
                             "\"vtu\", \"msh\", \"mesh\"",
                             name);
    if (!e->outputs)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    e->has_job = true;
    return SRV_OK;
}

static enum srv_status load_ae(struct srv_dicom_recv *r, json_t *sets, const char *aet,
                               json_t *v, struct srv_error *err)
{
    if (r->naes >= MAX_AES)
        return srv_error_set(err, SRV_EUSAGE, "calling_aes: at most %d", MAX_AES);
    size_t n = strlen(aet);
    if (n < 1 || n > 16)
        return srv_error_set(err, SRV_EUSAGE,
                             "calling_aes: '%.20s' is not 1 to 16 "
                             "characters",
                             aet);
    struct ae_entry *e = &r->aes[r->naes];
    memset(e, 0, sizeof *e);
    snprintf(e->aet, sizeof e->aet, "%s", aet);
    const char *tok = json_string_value(json_object_get(v, "token"));
    if (!tok)
        return srv_error_set(err, SRV_EUSAGE, "calling_aes.%s.token: required", aet);
    char hash[65];
    srv_token_hash(tok, hash);
    enum srv_status st = srv_jobstore_token_find(r->d.store, hash, &e->tenant, err);
    if (st == SRV_ENOTFOUND)
        return srv_error_set(err, SRV_EUSAGE,
                             "calling_aes.%s.token: not a token of this "
                             "server",
                             aet);
    if (st != SRV_OK)
        return st;
    json_t *ps = json_object_get(v, "param_set");
    if (ps) {
        const char *name = json_string_value(ps);
        json_t *set = name ? json_object_get(sets, name) : NULL;
        if (!set)
            return srv_error_set(err, SRV_EUSAGE,
                                 "calling_aes.%s.param_set: no parameter set '%.40s'",
                                 aet, name ? name : "?");
        if ((st = load_param_set(set, name, e, err)) != SRV_OK) {
            free(e->outputs);
            return st;
        }
    }
    r->naes++;
    return SRV_OK;
}

static enum srv_status load_config(struct srv_dicom_recv *r, struct srv_error *err)
{
    const char *path = r->d.cfg->dicom_ae_config;
    if (!path[0])
        return SRV_OK; /* no AE allowed: every association is rejected */
    json_error_t je;
    json_t *root = json_load_file(path, 0, &je);
    if (!root)
        return srv_error_set(err, SRV_EUSAGE, "--dicom-ae-config %s: line %d: %s", path,
                             je.line, je.text);
    enum srv_status st = SRV_OK;
    json_t *aes = json_object_get(root, "calling_aes");
    json_t *sets = json_object_get(root, "param_sets");
    const char *k;
    json_t *v;
    if (!json_is_object(aes)) {
        st = srv_error_set(err, SRV_EUSAGE,
                           "--dicom-ae-config %s: calling_aes: expected "
                           "an object",
                           path);
        goto done;
    }
    json_object_foreach(aes, k, v)
    {
        if ((st = load_ae(r, sets, k, v, err)) != SRV_OK)
            goto done;
    }
done:
    json_decref(root);
    return st;
}

/* ------------------------------------------------------------------ hooks */

static bool hook_ae_allowed(void *ctx, const char *aet)
{
    return find_ae(ctx, aet) != NULL;
}

static struct pending *find_pending(struct srv_dicom_recv *r, const char *aet,
                                    const char *uid)
{
    for (int i = 0; i < r->npend; i++)
        if (!strcmp(r->pend[i].aet, aet) && !strcmp(r->pend[i].uid, uid))
            return &r->pend[i];
    return NULL;
}

static bool hook_image_path(void *ctx, const char *aet, const char *uid, char *path,
                            size_t cap)
{
    struct srv_dicom_recv *r = ctx;
    bool ok = false;
    pthread_mutex_lock(&r->m);
    struct pending *p = find_pending(r, aet, uid);
    if (!p && r->npend < MAX_PENDING && strlen(uid) < sizeof p->uid) {
        struct srv_error err;
        p = &r->pend[r->npend];
        memset(p, 0, sizeof *p);
        if (srv_dicom_tempdir(r->d.cfg->data_dir, p->dir, sizeof p->dir, &err) ==
            SRV_OK) {
            snprintf(p->aet, sizeof p->aet, "%s", aet);
            snprintf(p->uid, sizeof p->uid, "%s", uid);
            r->npend++;
        } else {
            srv_logf(r->d.log, SRV_LOG_ERROR, NULL, "dicom_spool_failed", "%s", err.msg);
            p = NULL;
        }
    }
    if (p && p->nimages < 100000) {
        int n = snprintf(path, cap, "%s/%06d.dcm", p->dir, p->nimages);
        if (n > 0 && (size_t)n < cap) {
            p->nimages++;
            p->inflight++;
            p->last_ms = srv_now_ms();
            ok = true;
        }
    }
    pthread_mutex_unlock(&r->m);
    return ok;
}

static void hook_image_done(void *ctx, const char *aet, const char *uid, const char *path,
                            bool ok)
{
    struct srv_dicom_recv *r = ctx;
    (void)path;
    pthread_mutex_lock(&r->m);
    struct pending *p = find_pending(r, aet, uid);
    if (p) {
        p->inflight--;
        p->nstored += ok;
        p->last_ms = srv_now_ms();
    }
    pthread_mutex_unlock(&r->m);
}

static void hook_log(void *ctx, bool error, const char *event, const char *msg)
{
    struct srv_dicom_recv *r = ctx;
    srv_logf(r->d.log, error ? SRV_LOG_ERROR : SRV_LOG_INFO, NULL, event, "%s", msg);
}

/* --------------------------------------------------------------- assembly */

/* Queues the AE's job for a stored volume; logs what happened. */
static void queue_job(struct srv_dicom_recv *r, const struct ae_entry *ae,
                      const struct vt_volume *vol, const struct srv_volume_rec *v)
{
    struct vt_params p = ae->params;
    vt_params_resolve(&p, vol);
    struct vt_estimate est;
    struct vt_error ve;
    memset(&est, 0, sizeof est);
    vt_error_clear(&ve);
    double limit = (double)r->d.cfg->max_job_memory_mb * 1048576.0;
    if (vt_adapt_estimate(vol, &p, &est, &ve) != VT_OK || !(est.peak_bytes <= limit)) {
        srv_log_event(r->d.log, SRV_LOG_WARN, NULL, "dicom_job_refused",
                      json_pack("{ss ss sf}", "volume_id", v->id, "reason",
                                ve.msg[0] ? ve.msg : "over --max-job-memory-mb",
                                "estimate_mb", est.peak_bytes / 1048576.0));
        return;
    }
    json_t *pj = srv_params_to_json(&p);
    char *params = pj ? json_dumps(pj, JSON_COMPACT | JSON_PRESERVE_ORDER) : NULL;
    json_decref(pj);
    char id[37], hash[65], seed[80];
    uuid_t u;
    uuid_generate_random(u);
    uuid_unparse_lower(u, id);
    snprintf(seed, sizeof seed, "dicom:%s", v->id);
    srv_sha256_hex(seed, strlen(seed), hash);
    struct srv_job_new n = {.id = id,
                            .tenant = v->tenant,
                            .volume_id = v->id,
                            .params = params,
                            .outputs = ae->outputs,
                            .request_hash = hash,
                            .estimate_bytes = est.peak_bytes,
                            .now_ms = srv_now_ms()};
    struct srv_job_rec j;
    bool existed = false;
    struct srv_error err;
    enum srv_status st =
        params ? srv_jobstore_job_create(r->d.store, &n, &j, &existed, &err) : SRV_ENOMEM;
    free(params);
    if (st != SRV_OK) {
        srv_logf(r->d.log, SRV_LOG_ERROR, NULL, "dicom_job_failed", "%s",
                 st == SRV_ENOMEM ? "out of memory" : err.msg);
        return;
    }
    if (r->d.workers)
        srv_workers_notify(r->d.workers);
    srv_log_event(r->d.log, SRV_LOG_INFO, NULL, "job_created",
                  json_pack("{ss ss ss sf}", "job_id", j.id, "volume_id", v->id, "source",
                            "dicom", "estimate_mb", est.peak_bytes / 1048576.0));
    srv_job_rec_cleanup(&j);
}

static void assemble(struct srv_dicom_recv *r, const struct pending *p)
{
    const struct ae_entry *ae = find_ae(r, p->aet);
    struct vt_dicom_opts o = {.series_uid = p->uid, .max_voxels = r->d.cfg->max_voxels};
    struct vt_dicom_info info;
    struct vt_error ve;
    struct vt_volume *vol = NULL;
    vt_error_clear(&ve);
    enum vt_status vst = vt_dicom_read(&vol, p->dir, &o, &info, &ve);
    srv_dicom_rmdir(p->dir);
    if (vst != VT_OK || !ae) {
        /* the reader's message names slices and spool files, never a header
         * value; the spool path is left out */
        char *at = strstr(ve.msg, p->dir);
        srv_log_event(r->d.log, SRV_LOG_WARN, NULL, "dicom_series_refused",
                      json_pack("{ss si ss}", "calling_aet", p->aet, "images", p->nstored,
                                "reason",
                                at ? "the spool directory cannot be read" : ve.msg));
        vt_dicom_info_cleanup(&info);
        vt_volume_destroy(vol);
        return;
    }
    struct srv_volume_rec v;
    memset(&v, 0, sizeof v);
    struct srv_error err;
    bool no_space = false;
    enum srv_status st =
        srv_dicom_store(r->d.files, r->d.store, vol, ae->tenant, &v, &no_space, &err);
    if (st != SRV_OK) {
        srv_logf(r->d.log, SRV_LOG_ERROR, NULL, "dicom_store_failed", "%s",
                 no_space ? "no space left on the data disk" : err.msg);
    } else {
        srv_log_event(r->d.log, SRV_LOG_INFO, NULL, "volume_created",
                      json_pack("{ss ss ss ss si s[iii]}", "volume_id", v.id, "source",
                                "dicom", "calling_aet", p->aet, "modality",
                                info.series.modality, "slices", info.series.nslices,
                                "dims", v.dims[0], v.dims[1], v.dims[2]));
        if (ae->has_job)
            queue_job(r, ae, vol, &v);
    }
    vt_dicom_info_cleanup(&info);
    vt_volume_destroy(vol);
}

/* Takes one quiet series (all when force) off the list into out. */
static bool take_quiet(struct srv_dicom_recv *r, bool force, struct pending *out)
{
    bool found = false;
    int64_t now = srv_now_ms(), idle = (int64_t)r->d.cfg->dicom_idle_s * 1000;
    pthread_mutex_lock(&r->m);
    for (int i = 0; i < r->npend && !found; i++) {
        struct pending *p = &r->pend[i];
        if (p->inflight == 0 && (force || now - p->last_ms >= idle)) {
            *out = *p;
            r->pend[i] = r->pend[--r->npend];
            found = true;
        }
    }
    pthread_mutex_unlock(&r->m);
    return found;
}

static void *assembler_main(void *arg)
{
    struct srv_dicom_recv *r = arg;
    struct pending p;
    while (!atomic_load(&r->stop)) {
        while (!atomic_load(&r->stop) && take_quiet(r, false, &p))
            assemble(r, &p);
        struct timespec ts = {0, 200 * 1000 * 1000};
        nanosleep(&ts, NULL);
    }
    return NULL;
}

/* -------------------------------------------------------------- lifecycle */

static enum srv_status parse_hostport(const char *s, char *host, size_t cap, int *port,
                                      struct srv_error *err)
{
    const char *colon = strrchr(s, ':');
    char *end;
    long pn = colon ? strtol(colon + 1, &end, 10) : -1;
    if (!colon || colon == s || (size_t)(colon - s) >= cap || *end || end == colon + 1 ||
        pn < 0 || pn > 65535)
        return srv_error_set(err, SRV_EUSAGE,
                             "--dicom-listen: expected HOST:PORT (got "
                             "'%s')",
                             s);
    memcpy(host, s, (size_t)(colon - s));
    host[colon - s] = '\0';
    *port = (int)pn;
    return SRV_OK;
}

enum srv_status srv_dicom_recv_start(struct srv_dicom_recv **out,
                                     const struct srv_dicom_recv_deps *d,
                                     struct srv_error *err)
{
    struct srv_dicom_recv *r = calloc(1, sizeof *r);
    if (!r)
        return srv_error_set(err, SRV_ENOMEM, "out of memory");
    r->d = *d;
    pthread_mutex_init(&r->m, NULL);
    atomic_init(&r->stop, false);
    char host[64];
    int port = 0;
    enum srv_status st =
        parse_hostport(d->cfg->dicom_listen, host, sizeof host, &port, err);
    if (st == SRV_OK)
        st = load_config(r, err);
    if (st != SRV_OK)
        goto fail;
    if (pthread_create(&r->assembler, NULL, assembler_main, r) != 0) {
        st = srv_error_set(err, SRV_ENOMEM, "cannot start the DICOM assembler thread");
        goto fail;
    }
    r->assembler_started = true;
    struct srv_dicom_scp_opts so = {.host = host,
                                    .port = port,
                                    .aet = d->cfg->dicom_aet,
                                    .max_assoc = d->cfg->dicom_max_assoc,
                                    .timeout_s = d->cfg->dicom_assoc_s};
    struct srv_dicom_scp_hooks h = {.ctx = r,
                                    .ae_allowed = hook_ae_allowed,
                                    .image_path = hook_image_path,
                                    .image_done = hook_image_done,
                                    .log = hook_log};
    if ((st = srv_dicom_scp_start(&r->scp, &so, &h, err)) != SRV_OK)
        goto fail;
    srv_log_event(d->log, SRV_LOG_INFO, NULL, "dicom_listening",
                  json_pack("{ss si ss si si}", "host", host, "port",
                            srv_dicom_scp_port(r->scp), "aet", d->cfg->dicom_aet,
                            "calling_aes", r->naes, "idle_s", d->cfg->dicom_idle_s));
    *out = r;
    return SRV_OK;
fail:
    srv_dicom_recv_stop(r);
    return st;
}

void srv_dicom_recv_stop(struct srv_dicom_recv *r)
{
    if (!r)
        return;
    srv_dicom_scp_stop(r->scp);
    atomic_store(&r->stop, true);
    if (r->assembler_started)
        pthread_join(r->assembler, NULL);
    struct pending p;
    while (take_quiet(r, true, &p))
        assemble(r, &p);
    for (int i = 0; i < r->naes; i++)
        free(r->aes[i].outputs);
    pthread_mutex_destroy(&r->m);
    free(r);
}
