/* /v1/jobs: create, inspect, list, follow, cancel and delete meshing jobs.
 *
 * Creation validates everything a client can get wrong before anything is
 * stored: the JSON shape (unknown keys refused, every field's type), each
 * parameter through the core's descriptor table and vt_params_validate(),
 * the outputs, the volume's ownership, and the size: vt_estimate_job() on
 * the volume's cached Hessian spectrum (spectra.h; the voxels are not
 * read, so creation costs milliseconds) must fit --max-job-memory-mb and
 * --max-voxels,
 * otherwise 422 with the estimate and the limit, so that a job that could
 * not finish is never started.  The parameters are stored as applied:
 * defaults and the automatic sizes (vt_params_resolve) filled in.
 *
 * A dry run (?dry_run=true) goes through the same steps, refusals and
 * estimate, then answers 200 with the parameters as they would be applied,
 * the estimate (with the relative error the core states for its tet
 * count, VT_ESTIMATE_REL_ERROR) and a predicted run time instead of
 * storing anything.  The
 * time is the median of seconds per tetrahedron (the final statistics'
 * elapsed_s over tets) of the token's last succeeded jobs on this server,
 * times the predicted tets; null, with the reason, before there is one.
 *
 * The caller's external_id and labels, and a job's own retain_days, are
 * validated by api/meta.c; the list filters on them (external_id,
 * volume_id, repeatable label, with status and the paging).  A job deleted
 * by the retention period answers 410 with the date (api_meta_missing).
 *
 * Idempotency-Key: the key and a SHA-256 of the request as parsed and
 * applied (volume, every parameter's value, outputs, and external_id,
 * labels and retention when given; sorted keys, compact)
 * are stored with the job, inside the same transaction as
 * the insert; a replay gets the same job (200), a different body 422.
 *
 * "priority" ("low", "normal" by default, "high") orders a job among its
 * own token's queued jobs; between tokens the claim is fair
 * (server/jobstore.h).  A token at its queued-jobs quota gets 429 with
 * Retry-After, at its stored-bytes quota 422 (api/quota.c).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "adapt.h"
#include "http.h"
#include "manifest.h"
#include "meta.h"
#include "paramjson.h"
#include "spectra.h"
#include "version.h"
#include "volume.h"

static const char *const output_formats[] = {"vtu", "msh", "mesh"};

static json_t *output_links(const struct srv_job_rec *j)
{
    json_t *links = json_object();
    if (!links || j->state != SRV_JOB_SUCCEEDED)
        return links;
    json_t *outs = json_loads(j->outputs, 0, NULL);
    char url[128];
    size_t i;
    json_t *v;
    json_array_foreach(outs, i, v)
    {
        const char *f = json_string_value(v);
        if (!f)
            continue;
        char name[16];
        snprintf(name, sizeof name, "mesh.%s", f);
        snprintf(url, sizeof url, "/v1/jobs/%s/outputs/%s", j->id, name);
        json_object_set_new(links, name, json_string(url));
        if (strcmp(f, "mesh") == 0) {
            snprintf(url, sizeof url, "/v1/jobs/%s/outputs/mesh.sol", j->id);
            json_object_set_new(links, "mesh.sol", json_string(url));
        }
    }
    json_decref(outs);
    snprintf(url, sizeof url, "/v1/jobs/%s/outputs/stats.json", j->id);
    json_object_set_new(links, "stats.json", json_string(url));
    return links;
}

json_t *api_job_output_links(const struct srv_job_rec *j)
{
    return output_links(j);
}

/* Each output file with its size and SHA-256, from the job's manifest
 * (server/manifest.h); NULL when it has none. */
static json_t *output_files(const struct srv_job_rec *j, json_t *manifest)
{
    if (!manifest || j->state != SRV_JOB_SUCCEEDED)
        return NULL;
    json_t *files = json_array();
    size_t i;
    json_t *v;
    json_array_foreach(json_object_get(manifest, "files"), i, v)
    {
        const char *name = json_string_value(json_object_get(v, "name"));
        char url[128];
        snprintf(url, sizeof url, "/v1/jobs/%s/outputs/%s", j->id, name ? name : "");
        json_array_append_new(files,
                              json_pack("{ss ss sO sO}", "name", name ? name : "", "href",
                                        url, "bytes", json_object_get(v, "bytes"),
                                        "sha256", json_object_get(v, "sha256")));
    }
    return files;
}

/* Which build answers, and for a succeeded job which build, attempt and
 * volume (its SHA-256) made the outputs. */
static json_t *provenance(json_t *manifest)
{
    json_t *p = json_pack("{s{ss ss}}", "served_by", "version", srv_version(), "build",
                          srv_build());
    json_t *by = json_object_get(manifest, "voxtetd");
    if (p && json_is_object(by))
        json_object_set(p, "outputs_by", by);
    json_t *vs = json_object_get(manifest, "volume_sha256");
    if (p && json_is_string(vs))
        json_object_set(p, "volume_sha256", vs);
    return p;
}

static json_t *job_doc(const struct srv_job_rec *j, const struct srv_files *files)
{
    char self[64];
    snprintf(self, sizeof self, "/v1/jobs/%s", j->id);
    json_t *params = json_loads(j->params, 0, NULL);
    json_t *requested = json_loads(j->outputs, 0, NULL);
    json_t *stats = j->stats ? json_loads(j->stats, 0, NULL) : NULL;
    json_t *manifest =
        j->state == SRV_JOB_SUCCEEDED ? srv_manifest_read(files, j->id) : NULL;
    json_t *doc = json_pack(
        "{ss ss ss ss sf si si si ss? so? so so so? so so so si sb ss? s{sf} so* so ss}",
        "id", j->id, "status", srv_job_state_name(j->state), "priority",
        srv_priority_name(j->priority), "volume_id", j->volume_id, "progress",
        j->progress, "stage", j->stage, "nstages", j->nstages, "iteration", j->iteration,
        "phase", j->phase[0] ? j->phase : NULL, "stats", stats, "params",
        params ? params : json_object(), "outputs", output_links(j), "requested_outputs",
        requested, "created", api_time(j->created_ms), "started", api_time(j->started_ms),
        "finished", api_time(j->finished_ms), "attempts", j->attempts, "cancel_requested",
        j->cancel_requested, "error", j->error, "estimate", "peak_bytes",
        j->estimate_bytes, "output_files", output_files(j, manifest), "provenance",
        provenance(manifest), "self", self);
    json_decref(manifest);
    /* The caller's own id and labels, and when retention deletes the job
     * (null while it runs or is kept; retain_days says how long after
     * finishing). */
    if (doc) {
        json_object_set_new(doc, "external_id",
                            j->external_id ? json_string(j->external_id) : json_null());
        json_object_set_new(doc, "labels", api_meta_labels_doc(j->labels));
        json_object_set_new(doc, "retain_days",
                            j->retain_ms > 0 ? json_real(j->retain_ms / 86400000.0)
                                             : json_null());
        json_object_set_new(doc, "expires", api_time(j->expires_ms));
    }
    return doc;
}

/* Replies with the job document and its ETag (304 when it matches). */
static enum MHD_Result reply_job(struct api_req *r, int status,
                                 const struct srv_job_rec *j, const char *location)
{
    json_t *doc = job_doc(j, r->deps->files);
    /* The job's webhook, in the answers about one job, which are read by
     * srv_jobstore_job_get or _create (a list leaves it to
     * GET /v1/jobs/{id}/deliveries: one more lookup per item). */
    if (doc && j->notify_url)
        json_object_set_new(doc, "notify",
                            api_notify_doc(j->notify_url, j->notify_events));
    return api_reply_json_tagged(r, status, doc, location);
}

/* ---- creation ---- */

struct job_request {
    const char *volume_id; /* points to volume_id_buf */
    char volume_id_buf[37];
    struct vt_params params;
    json_t *outputs;        /* borrowed from the body */
    int priority;           /* SRV_PRIORITY_* */
    const char *notify_url; /* borrowed from the body; NULL: no webhook */
    int notify_events;
    char external_id[SRV_EXTERNAL_ID_MAX + 1]; /* "": none */
    char labels[SRV_LABELS_TEXT_MAX];          /* "": none */
    int64_t retain_ms;                         /* 0: the server's */
};

static bool parse_outputs(struct api_req *r, json_t *o, enum MHD_Result *rc)
{
    if (!json_is_array(o) || json_array_size(o) == 0) {
        *rc =
            api_problem_typed(r, 400, "invalid-parameter", NULL,
                              "outputs: expected a non-empty array of \"vtu\", \"msh\", "
                              "\"mesh\"");
        return false;
    }
    size_t i;
    json_t *v;
    unsigned seen = 0;
    json_array_foreach(o, i, v)
    {
        int k = -1;
        for (int f = 0; f < 3; f++)
            if (json_is_string(v) && strcmp(json_string_value(v), output_formats[f]) == 0)
                k = f;
        if (k < 0) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "outputs[%zu]: must be \"vtu\", \"msh\" or \"mesh\"",
                                    i);
            return false;
        }
        if (seen & (1u << k)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "outputs[%zu]: \"%s\" is listed twice", i,
                                    output_formats[k]);
            return false;
        }
        seen |= 1u << k;
    }
    return true;
}

/* external_id, labels and retain_days of the body (api/meta.h); null is
 * the same as leaving one out. */
static bool parse_meta(struct api_req *r, json_t *body, struct job_request *q,
                       enum MHD_Result *rc)
{
    json_t *x = json_object_get(body, "external_id");
    if (x && !json_is_null(x)) {
        if (!json_is_string(x)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "external_id: expected a string");
            return false;
        }
        if (!api_meta_external_id(r, "external_id", json_string_value(x), q->external_id,
                                  rc))
            return false;
    }
    if (!api_meta_labels_json(r, json_object_get(body, "labels"), q->labels, rc))
        return false;
    x = json_object_get(body, "retain_days");
    return !x || json_is_null(x) || api_meta_retain_days(r, x, &q->retain_ms, rc);
}

static bool parse_request(struct api_req *r, json_t *body, struct job_request *q,
                          enum MHD_Result *rc)
{
    if (!json_is_object(body)) {
        *rc =
            api_problem_typed(r, 400, "malformed-json", NULL,
                              "the body must be a JSON object with volume_id, params and "
                              "outputs");
        return false;
    }
    const char *key;
    json_t *v;
    json_object_foreach(body, key, v)
    {
        if (strcmp(key, "volume_id") != 0 && strcmp(key, "params") != 0 &&
            strcmp(key, "outputs") != 0 && strcmp(key, "priority") != 0 &&
            strcmp(key, "notify") != 0 && strcmp(key, "external_id") != 0 &&
            strcmp(key, "labels") != 0 && strcmp(key, "retain_days") != 0) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "%.100s: unknown field (expected volume_id, params, "
                                    "outputs, priority, notify, external_id, labels, "
                                    "retain_days)",
                                    key);
            return false;
        }
    }
    json_t *pr = json_object_get(body, "priority");
    q->priority = SRV_PRIORITY_NORMAL;
    if (pr && (!json_is_string(pr) ||
               (q->priority = srv_priority_parse(json_string_value(pr))) < -1)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "priority: must be \"low\", \"normal\" (the default) or "
                                "\"high\"");
        return false;
    }
    json_t *vid = json_object_get(body, "volume_id");
    if (json_is_string(vid))
        snprintf(q->volume_id_buf, sizeof q->volume_id_buf, "%s", json_string_value(vid));
    if (!json_is_string(vid) || strlen(json_string_value(vid)) != 36 ||
        !api_uuid_normalize(q->volume_id_buf)) {
        *rc =
            api_problem_typed(r, 400, "invalid-parameter", NULL,
                              "volume_id: required, the id returned by POST /v1/volumes");
        return false;
    }
    q->volume_id = q->volume_id_buf;
    vt_params_default(&q->params);
    char msg[400];
    if (srv_params_from_json(json_object_get(body, "params"), &q->params, msg,
                             sizeof msg)) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL, "%s", msg);
        return false;
    }
    struct vt_error ve;
    vt_error_clear(&ve);
    if (vt_params_validate(&q->params, &ve) != VT_OK) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL, "params.%s", ve.msg);
        return false;
    }
    if (q->params.target_tets > 0 &&
        json_object_get(json_object_get(body, "params"), "telm")) {
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "params.telm, params.target_tets: name one of them: "
                                "target_tets sets the TELM (every stage's) itself");
        return false;
    }
    q->outputs = json_object_get(body, "outputs");
    if (q->outputs && !parse_outputs(r, q->outputs, rc))
        return false;
    json_t *notify = json_object_get(body, "notify");
    if (notify && !api_notify_parse(r, notify, &q->notify_url, &q->notify_events, rc))
        return false;
    return parse_meta(r, body, q, rc);
}

struct size_check {
    struct vt_estimate est;
    double initial_tets; /* the initial mesh, as the estimate counts it */
};

/* Fills the automatic sizes (and the TELM of a target_tets job) and
 * checks the limits, from the volume's cached Hessian spectrum: the voxels
 * are not read. */
static bool check_size(struct api_req *r, const struct srv_volume_rec *vr,
                       struct vt_params *p, struct size_check *out, enum MHD_Result *rc)
{
    const struct srv_config *c = r->deps->cfg;
    int64_t nvox = (int64_t)vr->dims[0] * vr->dims[1] * vr->dims[2];
    if (nvox > c->max_voxels) {
        *rc = api_problem_typed(
            r, 422, "job-too-large",
            json_pack("{s{sI} s{sI}}", "estimate", "voxels", (json_int_t)nvox, "limit",
                      "max_voxels", (json_int_t)c->max_voxels),
            "the volume has %lld voxels; this server takes at most %lld", (long long)nvox,
            (long long)c->max_voxels);
        return false;
    }
    struct vt_spectrum *sp = NULL;
    struct srv_error se;
    if (srv_spectra_load(r->deps->files, vr->id, vr->gz, p->hessian_rings, c->max_voxels,
                         &sp, &se) != SRV_OK) {
        /* swept by retention since it was looked up: 410, not a failure */
        if (api_meta_gone(r, true, vr->id, "volume_id", rc))
            return false;
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "spectrum_failed", "%s", se.msg);
        *rc = api_problem(r, 500, NULL,
                          "the stored volume could not be read; request id %s", r->id);
        return false;
    }
    struct vt_volume hdr;
    vt_spectrum_grid(sp, &hdr);
    const struct vt_volume *vol = &hdr;
    struct vt_error ve;
    vt_error_clear(&ve);
    const struct vt_params asked = *p; /* 0 sizes: automatic */
    vt_estimate_settle(sp, p);
    struct vt_estimate est;
    memset(&est, 0, sizeof est);
    struct vt_params solved = *p; /* the estimate of the solved job, not a second solve */
    solved.target_tets = 0;
    enum vt_status st = vt_estimate_job(sp, &solved, &est, &ve);
    /* For a job over the limit with a metric fitted on the mesh, the same
     * job on the image's metric alone, for the advice (one stage without
     * stages, else the later stages on the image). */
    double limit = (double)c->max_job_memory_mb * 1024.0 * 1024.0;
    struct vt_estimate est_image;
    memset(&est_image, 0, sizeof est_image);
    bool fits = st == VT_OK && !(est.peak_bytes <= limit) && vt_params_fits_mesh(&solved);
    if (fits) {
        struct vt_params q = solved;
        if (q.nstages > 0)
            q.metric_source = VT_METRIC_SOURCE_IMAGE;
        else
            q.first_stage = 0;
        fits = vt_estimate_job(sp, &q, &est_image, NULL) == VT_OK;
    }
    vt_spectrum_destroy(sp);
    /* The initial mesh, as the estimate counts it: when it is the largest
     * mesh of the run, it drives the memory, not telm. */
    double hi[3];
    vt_volume_box(vol, hi);
    double grid_tets = p->initial == VT_INITIAL_DUAL
                           ? 6.0 * (vol->nx - 1) * (vol->ny - 1) * (double)(vol->nz - 1)
                           : 6.0 * ceil(hi[0] / p->coarse_mm) *
                                 ceil(hi[1] / p->coarse_mm) * ceil(hi[2] / p->coarse_mm);
    if (st != VT_OK) {
        /* A size the client never set was derived from the volume: say so,
         * and what to change, instead of blaming a parameter. */
        const char *which = NULL;
        if (strncmp(ve.msg, "hmin", 4) == 0 && asked.hmin_mm <= 0)
            which = "hmin (one voxel)";
        else if (strncmp(ve.msg, "hmax", 4) == 0 && asked.hmax_mm <= 0)
            which = "hmax (from the box size)";
        else if (strncmp(ve.msg, "coarse_spacing", 14) == 0 && asked.coarse_mm <= 0)
            which = "coarse_spacing (hmax)";
        if (which) {
            *rc = api_problem_typed(
                r, 400, "invalid-parameter", NULL,
                "the automatic %s derived from this volume's voxel spacing (%g x %g x "
                "%g mm) is out of range: %s; check the header's spacing and units, or "
                "set hmin and hmax explicitly",
                which, vr->spacing_mm[0], vr->spacing_mm[1], vr->spacing_mm[2], ve.msg);
            return false;
        }
        *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                "the parameters cannot be applied to this volume: %s",
                                ve.msg[0] ? ve.msg : vt_status_message(st));
        return false;
    }
    if (p->target_tets > 0 && fabs(est.expected_tets / p->target_tets - 1) > 0.05) {
        /* TELM moves the count only between the hmin and hmax clamps */
        *rc = api_problem_typed(
            r, 422, "target-unreachable",
            json_pack("{s{sf sf}}", "estimate", "expected_tets", est.expected_tets,
                      "telm", est.telm),
            "target_tets %d is out of reach on this volume: the nearest count is about "
            "%.0f tetrahedra (TELM %.3g, hmin %g mm, hmax %g mm); change target_tets, "
            "or hmin (more tets) or hmax (fewer)",
            p->target_tets, est.expected_tets, est.telm, p->hmin_mm, p->hmax_mm);
        return false;
    }
    if (!(est.peak_bytes <= limit)) {
        bool initial = grid_tets >= est.largest_tets;
        char advice[200];
        if (fits && est_image.peak_bytes <= limit)
            snprintf(advice, sizeof advice, "%s runs in about %.0f MiB",
                     p->nstages > 0 ? "the grid of the metric fitted on the mesh drives "
                                      "it: \"metric_source\": \"image\""
                                    : "the first stage and the grid of the metric fitted "
                                      "on its mesh drive it: \"first_stage\": 0 (one "
                                      "stage)",
                     est_image.peak_bytes / 1048576.0);
        else if (initial && p->initial == VT_INITIAL_DUAL)
            snprintf(advice, sizeof advice,
                     "the initial dual grid drives it: use \"initial\": \"coarse\"");
        else if (initial)
            snprintf(advice, sizeof advice,
                     "the initial grid drives it: raise coarse_spacing (now %.3g mm)",
                     p->coarse_mm);
        else if (p->target_tets > 0)
            snprintf(advice, sizeof advice,
                     "the adapted mesh drives it: lower target_tets (now %d)",
                     p->target_tets);
        else
            snprintf(advice, sizeof advice,
                     "the adapted mesh drives it: raise telm or hmin, or lower stretch");
        *rc = api_problem_typed(
            r, 422, "job-too-large",
            json_pack("{s{sf sf sf sf sf} s{sI}}", "estimate", "peak_bytes",
                      est.peak_bytes, "peak_mb", est.peak_bytes / 1048576.0,
                      "expected_tets", est.expected_tets, "expected_vertices",
                      est.expected_nv, "initial_tets", grid_tets, "limit",
                      "max_job_memory_mb", (json_int_t)c->max_job_memory_mb),
            "the job would need about %.0f MiB (its largest mesh about %.3g "
            "tetrahedra); this server allows %lld MiB per job: %s",
            est.peak_bytes / 1048576.0, est.largest_tets, (long long)c->max_job_memory_mb,
            advice);
        return false;
    }
    out->est = est;
    out->initial_tets = grid_tets;
    return true;
}

static bool idem_key_ok(const char *k)
{
    size_t n = strlen(k);
    if (n == 0 || n > 200)
        return false;
    for (size_t i = 0; i < n; i++)
        if (k[i] < 0x21 || k[i] > 0x7e)
            return false;
    return true;
}

static enum MHD_Result create_stored(struct api_req *r, struct job_request *q,
                                     double peak)
{
    const char *key = api_header(r, "Idempotency-Key");
    json_t *pj = srv_params_to_json(&q->params);
    char *params = pj ? json_dumps(pj, JSON_COMPACT | JSON_PRESERVE_ORDER) : NULL;
    json_t *outs = q->outputs ? json_incref(q->outputs) : json_pack("[s]", "vtu");
    char *outputs = outs ? json_dumps(outs, JSON_COMPACT) : NULL;
    /* The request as parsed and applied, not its bytes: "telm": 5.0 and
     * "telm": 5, a default written out or left out, key order and spacing
     * all give the same hash. */
    json_t *cj = pj && outs ? json_pack("{ss sO sO}", "volume_id", q->volume_id, "params",
                                        pj, "outputs", outs)
                            : NULL;
    /* (a normal priority is left out: the hashes of requests made before
     * there were priorities stay the same) */
    if (cj && q->priority != SRV_PRIORITY_NORMAL)
        json_object_set_new(cj, "priority", json_string(srv_priority_name(q->priority)));
    if (cj && q->notify_url)
        json_object_set_new(cj, "notify",
                            api_notify_doc(q->notify_url, q->notify_events));
    /* ... and the caller's id, labels and retention, when given. */
    if (cj && q->external_id[0])
        json_object_set_new(cj, "external_id", json_string(q->external_id));
    if (cj && q->labels[0])
        json_object_set_new(cj, "labels", json_loads(q->labels, 0, NULL));
    if (cj && q->retain_ms)
        json_object_set_new(cj, "retain_ms", json_integer((json_int_t)q->retain_ms));
    char *canon = cj ? json_dumps(cj, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(cj);
    json_decref(pj);
    json_decref(outs);
    enum MHD_Result rc;
    if (!canon || !params || !outputs) {
        rc = api_problem(r, 500, NULL, "out of memory");
        goto done;
    }
    char hash[65], id[37];
    srv_sha256_hex(canon, strlen(canon), hash);
    api_new_uuid(id);
    struct srv_job_new n = {.id = id,
                            .tenant = r->tenant,
                            .volume_id = q->volume_id,
                            .params = params,
                            .outputs = outputs,
                            .idem_key = key,
                            .request_hash = hash,
                            .estimate_bytes = peak,
                            .now_ms = srv_now_ms(),
                            .priority = q->priority,
                            .notify_url = q->notify_url,
                            .notify_events = q->notify_events,
                            .external_id = q->external_id,
                            .labels = q->labels,
                            .retain_ms = q->retain_ms};
    struct srv_job_rec j;
    bool existed = false;
    struct srv_error err;
    enum srv_status st = srv_jobstore_job_create(r->deps->store, &n, &j, &existed, &err);
    if (st == SRV_ENOTFOUND) {
        if (!api_meta_gone(r, true, q->volume_id, "volume_id", &rc))
            rc = api_problem(r, 404, NULL, "volume_id: no volume %s", q->volume_id);
        goto done;
    }
    if (st == SRV_ECONFLICT) {
        rc = api_meta_taken(r, false, q->external_id);
        goto done;
    }
    if (st == SRV_EQUOTA_QUEUED || st == SRV_EQUOTA_BYTES) {
        rc = api_quota_refuse(r, st, 0);
        goto done;
    }
    if (st != SRV_OK) {
        rc = api_problem_srv(r, st, &err, "creating the job");
        goto done;
    }
    if (!existed) {
        /* Logged before a worker is woken, so job_created always comes
         * before that job's job_started. */
        json_t *f =
            json_pack("{ss ss sI sf}", "job", j.id, "volume_id", j.volume_id, "tenant",
                      (json_int_t)r->tenant, "estimate_mb", peak / 1048576.0);
        if (f && r->trace_id[0])
            json_object_set_new(f, "trace_id", json_string(r->trace_id));
        srv_log_event(r->deps->log, SRV_LOG_INFO, r->id, "job_created", f);
        srv_workers_notify(r->deps->workers);
    }
    char loc[64];
    snprintf(loc, sizeof loc, "/v1/jobs/%s", j.id);
    rc = reply_job(r, existed ? 200 : 201, &j, loc);
    srv_job_rec_cleanup(&j);
done:
    free(canon);
    free(params);
    free(outputs);
    return rc;
}

/* ?dry_run=true|false (1|0); false after a reply. */
static bool parse_dry_run(struct api_req *r, bool *dry, enum MHD_Result *rc)
{
    const char *v = api_query(r, "dry_run");
    if (!v)
        return true;
    if (strcmp(v, "true") == 0 || strcmp(v, "1") == 0) {
        *dry = true;
        return true;
    }
    if (strcmp(v, "false") == 0 || strcmp(v, "0") == 0)
        return true;
    *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                            "dry_run: must be true or false");
    return false;
}

/* How many of the token's last succeeded jobs the time prediction reads. */
#define HISTORY_JOBS 50

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The median seconds per tet of the token's recent succeeded jobs into
 * *spt, with the number of jobs it comes from (0: no history). */
static size_t seconds_per_tet(struct api_req *r, double *spt)
{
    struct srv_job_rec *a = NULL;
    size_t n = 0, k = 0;
    double v[HISTORY_JOBS];
    if (srv_jobstore_job_list(r->deps->store, r->tenant, SRV_JOB_SUCCEEDED, HISTORY_JOBS,
                              0, &a, &n, NULL) != SRV_OK)
        return 0;
    for (size_t i = 0; i < n && k < HISTORY_JOBS; i++) {
        json_t *st = a[i].stats ? json_loads(a[i].stats, 0, NULL) : NULL;
        double secs = json_number_value(json_object_get(st, "elapsed_s"));
        double tets = json_number_value(json_object_get(st, "tets"));
        if (tets > 0 && secs > 0)
            v[k++] = secs / tets;
        json_decref(st);
    }
    srv_job_rec_array_free(a, n);
    if (k == 0)
        return 0;
    qsort(v, k, sizeof v[0], cmp_double);
    *spt = k % 2 ? v[k / 2] : 0.5 * (v[k / 2 - 1] + v[k / 2]);
    return k;
}

static enum MHD_Result reply_dry_run(struct api_req *r, const struct job_request *q,
                                     const struct size_check *sc)
{
    double spt = 0;
    size_t nhist = seconds_per_tet(r, &spt);
    json_t *time =
        nhist ? json_pack("{sf sI sf ss}", "seconds", spt * sc->est.expected_tets,
                          "from_jobs", (json_int_t)nhist, "median_seconds_per_tet", spt,
                          "basis",
                          "median seconds per tetrahedron of this token's last "
                          "succeeded jobs, times expected_tets; the queue wait "
                          "is not included")
              : json_pack("{sn sI ss}", "seconds", "from_jobs", (json_int_t)0, "basis",
                          "unknown: this token has no succeeded job on this "
                          "server yet");
    json_t *outs = q->outputs ? json_incref(q->outputs) : json_pack("[s]", "vtu");
    double limit = (double)r->deps->cfg->max_job_memory_mb * 1048576.0;
    return api_reply_json(
        r, 200,
        json_pack("{sb ss so so s{sf sf sf sf sf sf sf sf so}}", "dry_run", 1,
                  "volume_id", q->volume_id, "params", srv_params_to_json(&q->params),
                  "outputs", outs, "estimate", "peak_bytes", sc->est.peak_bytes,
                  "peak_mb", sc->est.peak_bytes / 1048576.0, "limit_bytes", limit,
                  "expected_tets", sc->est.expected_tets, "expected_tets_rel_error",
                  VT_ESTIMATE_REL_ERROR, "expected_vertices", sc->est.expected_nv, "telm",
                  sc->est.telm, "initial_tets", sc->initial_tets, "time", time),
        NULL, NULL);
}

enum MHD_Result api_jobs_create(struct api_req *r)
{
    enum MHD_Result rc;
    if (atomic_load(&r->deps->draining)) {
        /* No worker would start it before the restart: ask again then. */
        struct MHD_Response *resp = api_problem_build(
            r, 503, NULL, NULL,
            "the server is shutting down; send the job again after the restart");
        if (!resp)
            return MHD_NO;
        MHD_add_response_header(resp, "Retry-After", "30");
        return api_reply(r, 503, resp);
    }
    const char *key = api_header(r, "Idempotency-Key");
    if (key && !idem_key_ok(key))
        return api_problem_typed(r, 400, "invalid-parameter", NULL,
                                 "Idempotency-Key: 1 to 200 visible ASCII characters");
    if (!r->body || r->body_len == 0)
        return api_problem_typed(
            r, 400, "malformed-json", NULL,
            "the body must be a JSON object with volume_id, params and "
            "outputs");
    json_error_t je;
    json_t *body = json_loadb(r->body, r->body_len, JSON_REJECT_DUPLICATES, &je);
    if (!body)
        return api_problem_typed(r, 400, "malformed-json", NULL,
                                 "malformed JSON at line %d, column %d: %s", je.line,
                                 je.column, je.text);
    struct job_request q;
    memset(&q, 0, sizeof q);
    struct srv_volume_rec vr;
    struct srv_error err;
    struct size_check sc;
    memset(&sc, 0, sizeof sc);
    bool dry = false;
    if (!parse_dry_run(r, &dry, &rc) || !parse_request(r, body, &q, &rc))
        goto done;
    enum srv_status st =
        srv_jobstore_volume_get(r->deps->store, r->tenant, q.volume_id, &vr, &err);
    if (st == SRV_ENOTFOUND) {
        if (!api_meta_gone(r, true, q.volume_id, "volume_id", &rc))
            rc = api_problem(r, 404, NULL, "volume_id: no volume %s", q.volume_id);
        goto done;
    }
    if (st != SRV_OK) {
        rc = api_problem_srv(r, st, &err, "volume");
        goto done;
    }
    if (!check_size(r, &vr, &q.params, &sc, &rc))
        goto done;
    rc = dry ? reply_dry_run(r, &q, &sc) : create_stored(r, &q, sc.est.peak_bytes);
done:
    json_decref(body);
    return rc;
}

/* ---- reading ---- */

static bool load(struct api_req *r, struct srv_job_rec *j, enum MHD_Result *rc)
{
    struct srv_error err;
    if (!api_is_uuid(r->arg[0])) {
        *rc = api_problem(r, 404, NULL, "job: not found");
        return false;
    }
    enum srv_status st =
        srv_jobstore_job_get(r->deps->store, r->tenant, r->arg[0], j, &err);
    if (st != SRV_OK) {
        *rc = api_meta_missing(r, false, r->arg[0], st, &err, "job");
        return false;
    }
    return true;
}

enum MHD_Result api_jobs_get(struct api_req *r)
{
    struct srv_job_rec j;
    enum MHD_Result rc;
    if (r->job_read && r->job)
        return reply_job(r, 200, r->job, NULL); /* read with the token (router.c) */
    if (r->job_read) {
        struct srv_error err;
        srv_error_set(&err, r->job_st, "no job %s", r->arg[0]);
        return api_meta_missing(r, false, r->arg[0], r->job_st, &err, "job");
    }
    if (!load(r, &j, &rc))
        return rc;
    rc = reply_job(r, 200, &j, NULL);
    srv_job_rec_cleanup(&j);
    return rc;
}

/* The filters of GET /v1/jobs beyond status and paging; false after a
 * reply. */
static bool list_filters(struct api_req *r, struct srv_list_filter *f, char *ext,
                         char *vol, char *labels, enum MHD_Result *rc)
{
    const char *v = api_query(r, "external_id");
    if (v && !api_meta_external_id(r, "external_id", v, ext, rc))
        return false;
    f->external_id = v ? ext : NULL;
    if ((v = api_query(r, "volume_id")) != NULL) {
        snprintf(vol, 37, "%s", v);
        if (strlen(v) != 36 || !api_uuid_normalize(vol)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "volume_id: a volume's id (a UUID)");
            return false;
        }
        f->volume_id = vol;
    }
    if (!api_meta_labels_query(r, labels, rc))
        return false;
    f->labels = labels[0] ? labels : NULL;
    return true;
}

enum MHD_Result api_jobs_list(struct api_req *r)
{
    int limit, state = -1;
    int64_t cursor;
    enum MHD_Result rc;
    const char *status = api_query(r, "status");
    if (status && (state = srv_job_state_parse(status)) < 0)
        return api_problem_typed(r, 400, "invalid-parameter", NULL,
                                 "status: must be queued, running, succeeded, failed or "
                                 "cancelled");
    struct srv_list_filter f = {.tenant = r->tenant, .state = state};
    char ext[SRV_EXTERNAL_ID_MAX + 1], vol[37], labels[SRV_LABELS_TEXT_MAX];
    if (!list_filters(r, &f, ext, vol, labels, &rc))
        return rc;
    const char *after = NULL;
    if (!api_paging(r, 20, &limit, &after, &rc))
        return rc;
    struct srv_job_rec *a = NULL;
    size_t n = 0;
    struct srv_error err;
    cursor = 0;
    if (after) {
        struct srv_job_rec cj;
        enum srv_status cst =
            srv_jobstore_job_get(r->deps->store, r->tenant, after, &cj, &err);
        if (cst == SRV_ENOTFOUND)
            return api_problem_typed(r, 400, "invalid-parameter", NULL,
                                     "cursor: not a cursor returned by this list (or its "
                                     "job was deleted since: start again without it)");
        if (cst != SRV_OK)
            return api_problem_srv(r, cst, &err, "listing jobs");
        cursor = cj.seq;
        srv_job_rec_cleanup(&cj);
    }
    f.limit = limit;
    f.before = cursor;
    enum srv_status st = srv_jobstore_job_find(r->deps->store, &f, &a, &n, &err);
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "listing jobs");
    json_t *items = json_array();
    for (size_t i = 0; items && i < n; i++)
        json_array_append_new(items, job_doc(&a[i], r->deps->files));
    json_t *next = NULL;
    if (n == (size_t)limit)
        next = json_string(a[n - 1].id);
    srv_job_rec_array_free(a, n);
    return api_reply_json_tagged(
        r, 200,
        json_pack("{so so}", "items", items, "next_cursor", next ? next : json_null()),
        NULL);
}

enum MHD_Result api_jobs_progress(struct api_req *r)
{
    char **rows = NULL;
    size_t n = 0;
    struct srv_error err;
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "job: not found");
    enum srv_status st =
        srv_jobstore_progress_list(r->deps->store, r->tenant, r->arg[0], &rows, &n, &err);
    if (st != SRV_OK)
        return api_meta_missing(r, false, r->arg[0], st, &err, "job");
    json_t *items = json_array();
    for (size_t i = 0; items && i < n; i++) {
        json_t *row = json_loads(rows[i], 0, NULL);
        json_array_append_new(items, row ? row : json_null());
    }
    srv_strings_free(rows, n);
    return api_reply_json(r, 200,
                          json_pack("{ss sI so}", "job_id", r->arg[0], "count",
                                    (json_int_t)n, "items", items),
                          NULL, NULL);
}

/* ---- cancel and delete ---- */

enum MHD_Result api_jobs_cancel(struct api_req *r)
{
    struct srv_error err;
    enum srv_job_state state;
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "job: not found");
    enum srv_status st = srv_jobstore_job_cancel(r->deps->store, r->tenant, r->arg[0],
                                                 srv_now_ms(), &state, &err);
    if (st != SRV_OK)
        return api_meta_missing(r, false, r->arg[0], st, &err, "job");
    if (state == SRV_JOB_SUCCEEDED || state == SRV_JOB_FAILED)
        return api_problem(r, 409, NULL, "the job has already %s; nothing to cancel",
                           state == SRV_JOB_SUCCEEDED ? "succeeded" : "failed");
    if (state == SRV_JOB_RUNNING)
        srv_workers_cancel(r->deps->workers, r->arg[0]);
    struct srv_job_rec j;
    enum MHD_Result rc;
    if (!load(r, &j, &rc))
        return rc;
    rc = reply_job(r, 202, &j, NULL);
    srv_job_rec_cleanup(&j);
    return rc;
}

enum MHD_Result api_jobs_delete(struct api_req *r)
{
    struct srv_error err;
    enum srv_job_state state;
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "job: not found");
    enum srv_status st = srv_jobstore_job_cancel(r->deps->store, r->tenant, r->arg[0],
                                                 srv_now_ms(), &state, &err);
    if (st != SRV_OK)
        return api_meta_missing(r, false, r->arg[0], st, &err, "job");
    if (state == SRV_JOB_RUNNING)
        srv_workers_cancel(r->deps->workers, r->arg[0]);
    if ((st = srv_jobstore_job_delete(r->deps->store, r->tenant, r->arg[0], &err)) !=
        SRV_OK)
        return api_problem_srv(r, st, &err, "job");
    srv_files_remove_job(r->deps->files, r->arg[0]);
    return api_reply_empty(r, 204);
}
