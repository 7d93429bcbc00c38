/* /v1/volumes: upload, inspect, list and delete NIfTI volumes.
 *
 * An upload is streamed to DIR/tmp as it arrives (never held in memory),
 * hashed on the way (SHA-256), and cut short at --max-upload-mb: the rest
 * of the body is read and dropped, so the client still gets a clean 413.
 * The first four bytes are checked as soon as they arrive (gzip magic, or
 * sizeof_hdr 348 / 540 in either byte order), and a plain header's
 * dimensions as soon as it is complete (more than --max-voxels: 422 before
 * the body is stored; everything else is the reader's call).  Then the
 * core reader validates the whole file and its message becomes the 422
 * detail.  Only
 * a valid volume is renamed into DIR/volumes and recorded.
 *
 * An upload takes the caller's ?external_id= and ?label=KEY:VALUE
 * (repeatable) as query parameters, since its body is the file; they are
 * checked on the request head, before any byte of the body is stored.  The
 * list filters on the same two.  A volume deleted by the retention period
 * answers 410 with the date.
 *
 * Privacy: the NIfTI text fields (descrip, aux_file, intent_name) are never
 * read into a reply or a log line; the reader's messages name header
 * fields and numbers only, and any path in them is replaced before they
 * reach the client.
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "http.h"
#include "meta.h"
#include "spectra.h"
#include "volume.h"

/* ?external_id= and the label=KEY:VALUE of an upload into v; false after
 * a 400.  Checked on the request head already, so a bad one never makes
 * the client send the body in vain, and again for the record. */
static bool upload_meta(struct api_req *r, struct srv_volume_rec *v, enum MHD_Result *rc)
{
    const char *x = api_query(r, "external_id");
    if (x && !api_meta_external_id(r, "external_id", x, v->external_id, rc))
        return false;
    return api_meta_labels_query(r, v->labels, rc);
}

bool api_volumes_upload_begin(struct api_req *r, enum MHD_Result *rc)
{
    const struct srv_config *c = r->deps->cfg;
    struct srv_volume_rec meta;
    memset(&meta, 0, sizeof meta);
    if (!upload_meta(r, &meta, rc))
        return false;
    const char *ct = api_header(r, "Content-Type");
    r->up_archive = api_dicom_archive_kind(ct);
    if (!r->up_archive && (!ct || strncmp(ct, "application/octet-stream", 24) != 0 ||
                           (ct[24] != '\0' && ct[24] != ';'))) {
        *rc = api_problem(r, 415, NULL,
                          "upload the NIfTI file (.nii or .nii.gz) as the raw body with "
                          "Content-Type: application/octet-stream, or a DICOM series "
                          "as application/zip or application/x-tar");
        return false;
    }
    r->up_limit = c->max_upload_mb * 1024 * 1024;
    const char *cl = api_header(r, "Content-Length");
    if (cl && strtoll(cl, NULL, 10) > r->up_limit) {
        *rc = api_problem(r, 413, NULL,
                          "the upload is larger than this server's limit of "
                          "%lld MiB",
                          (long long)c->max_upload_mb);
        return false;
    }
    /* A NIfTI upload is stored as sent: one that cannot fit the token's
     * stored-bytes quota is refused before its body is read (the insert
     * checks again, in its transaction, whatever the length said). */
    if (cl && !r->up_archive && api_quota_upload_refused(r, strtoll(cl, NULL, 10), rc))
        return false;
    struct srv_error err;
    if (srv_files_temp(r->deps->files, ".nii", r->up_path, sizeof r->up_path, &r->up_fd,
                       &err) != SRV_OK) {
        r->up_path[0] = '\0';
        *rc = api_problem_srv(r, SRV_EIO, &err, "storing the upload");
        return false;
    }
    srv_sha256_init(&r->up_sha);
    return true;
}

static bool head_ok(const unsigned char h[4])
{
    if (h[0] == 0x1f && h[1] == 0x8b)
        return true;
    uint32_t le = (uint32_t)h[0] | (uint32_t)h[1] << 8 | (uint32_t)h[2] << 16 |
                  (uint32_t)h[3] << 24;
    uint32_t be = (uint32_t)h[3] | (uint32_t)h[2] << 8 | (uint32_t)h[1] << 16 |
                  (uint32_t)h[0] << 24;
    return le == 348 || le == 540 || be == 348 || be == 540;
}

static void drop_file(struct api_req *r)
{
    if (r->up_fd >= 0)
        close(r->up_fd);
    r->up_fd = -1;
    if (r->up_path[0])
        unlink(r->up_path);
    r->up_path[0] = '\0';
}

static int64_t rd_int(const unsigned char *p, int size, bool swap)
{
    uint64_t v = 0;
    for (int i = 0; i < size; i++)
        v |= (uint64_t)p[swap ? size - 1 - i : i] << (8 * i);
    if (size == 2)
        return (int16_t)v;
    if (size == 4)
        return (int32_t)v;
    return (int64_t)v;
}

/* Voxel count of a plain (not gzipped) NIfTI-1/2 header once enough of it
 * has arrived, so that an oversized volume is refused before its body is
 * written; -1 while unknown or when the header is for the reader to judge. */
static int64_t plain_voxels(const unsigned char *h, int64_t have)
{
    if (h[0] == 0x1f && h[1] == 0x8b)
        return -1;
    bool swap = false;
    int64_t sz = rd_int(h, 4, false);
    if (sz != 348 && sz != 540) {
        swap = true;
        sz = rd_int(h, 4, true);
    }
    if (have < sz)
        return -1;
    int w = sz == 348 ? 2 : 8;
    const unsigned char *dim = h + (sz == 348 ? 40 : 16);
    int64_t d0 = rd_int(dim, w, swap), n = 1;
    if (d0 < 3 || d0 > 7)
        return -1;
    for (int d = 1; d <= 3; d++) {
        int64_t v = rd_int(dim + d * w, w, swap);
        if (v < 1 || v > (INT64_C(1) << 20))
            return -1;
        n *= v;
    }
    return n;
}

void api_volumes_upload_data(struct api_req *r, const char *data, size_t n)
{
    if (r->up_failed || r->up_too_large || r->up_bad_magic || r->up_too_many_voxels)
        return;
    if (r->up_bytes + (int64_t)n > r->up_limit) {
        r->up_too_large = true;
        drop_file(r);
        return;
    }
    int64_t cap = r->up_archive ? 0 : (int64_t)sizeof r->up_head;
    for (size_t i = 0; i < n && r->up_bytes + (int64_t)i < cap; i++)
        r->up_head[r->up_bytes + (int64_t)i] = (unsigned char)data[i];
    int64_t have = r->up_bytes + (int64_t)n;
    if (!r->up_archive && r->up_bytes < 4 && have >= 4 && !head_ok(r->up_head)) {
        r->up_bad_magic = true;
        drop_file(r);
        return;
    }
    if (r->up_bytes < cap && have >= 348) {
        int64_t nv = plain_voxels(r->up_head, have < cap ? have : cap);
        if (nv > r->deps->cfg->max_voxels) {
            r->up_voxels = nv;
            r->up_too_many_voxels = true;
            drop_file(r);
            return;
        }
    }
    srv_sha256_update(&r->up_sha, data, n);
    size_t off = 0;
    while (off < n) {
        ssize_t k = write(r->up_fd, data + off, n - off);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0) {
            int e = k < 0 ? errno : ENOSPC;
            srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "upload_write_failed", "%s",
                     strerror(e));
            r->up_no_space = e == ENOSPC || e == EDQUOT || e == EFBIG;
            r->up_failed = true;
            drop_file(r);
            return;
        }
        off += (size_t)k;
    }
    r->up_bytes += (int64_t)n;
}

void api_volumes_upload_cleanup(struct api_req *r)
{
    drop_file(r);
}

/* Replaces every occurrence of needle in s (cap bytes) by rep. */
static void redact(char *s, size_t cap, const char *needle, const char *rep)
{
    size_t nl = strlen(needle), rl = strlen(rep);
    if (!nl)
        return;
    char *p;
    while ((p = strstr(s, needle)) != NULL) {
        size_t tail = strlen(p + nl);
        if ((size_t)(p - s) + rl + tail + 1 > cap)
            break;
        memmove(p + rl, p + nl, tail + 1);
        memcpy(p, rep, rl);
    }
}

/* Name of a NIfTI datatype code (the codes of nifti1.h). */
static const char *datatype_name(int code)
{
    static const struct {
        int code;
        const char *name;
    } names[] = {{2, "uint8"},    {4, "int16"},    {8, "int32"},    {16, "float32"},
                 {64, "float64"}, {256, "int8"},   {512, "uint16"}, {768, "uint32"},
                 {1024, "int64"}, {1280, "uint64"}};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if (names[i].code == code)
            return names[i].name;
    return "other";
}

static json_t *volume_doc(const struct srv_volume_rec *v)
{
    char self[64];
    snprintf(self, sizeof self, "/v1/volumes/%s", v->id);
    json_t *doc = json_pack(
        "{ss s[iii] s[fff] si ss si sI ss ss so ss}", "id", v->id, "dims", v->dims[0],
        v->dims[1], v->dims[2], "spacing_mm", v->spacing_mm[0], v->spacing_mm[1],
        v->spacing_mm[2], "datatype", v->datatype, "datatype_name",
        datatype_name(v->datatype), "nifti_version", v->nifti_version, "bytes",
        (json_int_t)v->bytes, "sha256", v->sha256, "encoding",
        v->gz ? "gzip" : "identity", "created", api_time(v->created_ms), "self", self);
    /* The caller's id and labels; expires: deleted once no queued or
     * running job uses it after then (null: kept). */
    if (doc) {
        json_object_set_new(doc, "external_id",
                            v->external_id[0] ? json_string(v->external_id)
                                              : json_null());
        json_object_set_new(doc, "labels", api_meta_labels_doc(v->labels));
        json_object_set_new(doc, "expires", api_time(v->expires_ms));
    }
    return doc;
}

json_t *api_volume_doc(const struct srv_volume_rec *v)
{
    return volume_doc(v);
}

void api_volume_reread(struct api_req *r, struct srv_volume_rec *v)
{
    struct srv_volume_rec back;
    if (srv_jobstore_volume_get(r->deps->store, r->tenant, v->id, &back, NULL) == SRV_OK)
        *v = back;
}

static enum MHD_Result reject_read(struct api_req *r, enum vt_status st,
                                   struct vt_error *ve)
{
    char msg[sizeof ve->msg];
    snprintf(msg, sizeof msg, "%s", ve->msg[0] ? ve->msg : vt_status_message(st));
    redact(msg, sizeof msg, r->up_path, "the upload");
    redact(msg, sizeof msg, r->deps->cfg->data_dir, "");
    /* The reader's advice names its own options; over HTTP one 3D volume
     * is uploaded (the offline tool takes --volume-index). */
    char *adv = strstr(msg, " (allow_4d with t_index selects one volume)");
    if (adv)
        snprintf(adv, sizeof msg - (size_t)(adv - msg),
                 "; upload one 3D volume (extract it first, e.g. 'fslroi IN OUT T 1'; "
                 "'voxtet mesh --volume-index T' meshes one offline)");
    if (st == VT_ETOOLARGE)
        return api_problem_typed(r, 422, "volume-too-large", NULL, "%s", msg);
    if (st == VT_ENOMEM)
        return api_problem(r, 503, NULL, "not enough memory to validate the volume now");
    return api_problem_typed(r, 422, "invalid-volume", NULL,
                             "not a valid NIfTI volume: %s", msg);
}

/* What a job would refuse later, refused at upload: a volume thinner than
 * 2 voxels in some direction, and a voxel-to-scanner transform that is
 * singular (the meshes are written in scanner coordinates).  false after
 * replying 422. */
static bool meshable(struct api_req *r, const struct vt_volume *v, enum MHD_Result *rc)
{
    const int n[3] = {v->nx, v->ny, v->nz};
    for (int d = 0; d < 3; d++)
        if (n[d] < 2) {
            *rc =
                api_problem_typed(r, 422, "invalid-volume", NULL,
                                  "not a meshable volume: dim[%d] = %d: a volume must be "
                                  "at least 2 voxels in every direction",
                                  d + 1, n[d]);
            return false;
        }
    const double(*a)[4] = v->affine;
    double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
                 a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                 a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    /* Relative to the voxel volume, so that micrometre voxels still pass. */
    double scale = v->spacing_mm[0] * v->spacing_mm[1] * v->spacing_mm[2];
    if (!isfinite(det) || !(fabs(det) > 1e-9 * scale)) {
        *rc = api_problem_typed(r, 422, "invalid-volume", NULL,
                                "not a meshable volume: the voxel-to-scanner transform "
                                "(sform, else qform) is singular (det %g); fix srow_x, "
                                "srow_y, srow_z or set sform_code 0",
                                det);
        return false;
    }
    return true;
}

enum MHD_Result api_volumes_create(struct api_req *r)
{
    struct srv_error err;
    enum srv_status st;
    if (r->up_too_large)
        return api_problem(r, 413, NULL,
                           "the upload is larger than this server's limit of %lld MiB",
                           (long long)r->deps->cfg->max_upload_mb);
    if (r->up_no_space)
        return api_problem(r, 507, NULL,
                           "the server's data disk is full; the upload was not stored "
                           "(request id %s)",
                           r->id);
    if (r->up_failed)
        return api_problem(r, 500, NULL, "the upload could not be stored; request id %s",
                           r->id);
    if (r->up_archive)
        return api_dicom_create(r);
    if (r->up_bad_magic)
        return api_problem_typed(
            r, 422, "invalid-volume", NULL,
            "not a NIfTI file: it starts neither with a gzip header nor "
            "with sizeof_hdr 348 (NIfTI-1) or 540 (NIfTI-2)");
    if (r->up_too_many_voxels)
        return api_problem_typed(
            r, 422, "volume-too-large", NULL,
            "the header announces %lld voxels; this server takes at most "
            "%lld",
            (long long)r->up_voxels, (long long)r->deps->cfg->max_voxels);
    if (r->up_bytes < 4)
        return api_problem_typed(
            r, 422, "invalid-volume", NULL,
            "the body is empty or too short to be a NIfTI file (%lld "
            "bytes)",
            (long long)r->up_bytes);
    close(r->up_fd);
    r->up_fd = -1;
    bool gz = r->up_head[0] == 0x1f && r->up_head[1] == 0x8b;
    if (gz) {
        char gzpath[sizeof r->up_path];
        snprintf(gzpath, sizeof gzpath, "%.1190s.gz", r->up_path);
        if (rename(r->up_path, gzpath) != 0)
            return api_problem_srv(r, SRV_EIO, NULL, "storing the upload");
        memcpy(r->up_path, gzpath, sizeof gzpath);
    }
    struct vt_volume *vol = NULL;
    struct vt_volume_read_opts ro = {.t_index = 0,
                                     .max_voxels = r->deps->cfg->max_voxels};
    struct vt_error ve;
    vt_error_clear(&ve);
    enum vt_status vst = vt_volume_read(&vol, r->up_path, &ro, &ve);
    if (vst != VT_OK)
        return reject_read(r, vst, &ve);
    enum MHD_Result rc;
    if (!meshable(r, vol, &rc)) {
        vt_volume_destroy(vol);
        return rc;
    }
    struct srv_volume_rec v;
    memset(&v, 0, sizeof v);
    if (!upload_meta(r, &v, &rc)) {
        vt_volume_destroy(vol);
        return rc;
    }
    api_new_uuid(v.id);
    /* the Hessian spectra, once: what every job's estimate follows from */
    if ((st = srv_spectra_store(r->deps->files, v.id, vol, &err)) != SRV_OK) {
        vt_volume_destroy(vol);
        srv_files_remove_volume(r->deps->files, v.id);
        return api_problem_srv(r, st, &err, "computing the volume's Hessian spectrum");
    }
    v.tenant = r->tenant;
    v.dims[0] = vol->nx;
    v.dims[1] = vol->ny;
    v.dims[2] = vol->nz;
    memcpy(v.spacing_mm, vol->spacing_mm, sizeof v.spacing_mm);
    v.datatype = vol->datatype;
    v.nifti_version = vol->nifti_version;
    v.bytes = r->up_bytes;
    v.gz = gz;
    v.created_ms = srv_now_ms();
    vt_volume_destroy(vol);
    uint8_t digest[32];
    srv_sha256_final(&r->up_sha, digest);
    srv_hex(digest, 32, v.sha256);
    char final[1200];
    srv_files_volume_path(r->deps->files, v.id, gz, final, sizeof final);
    st = srv_files_commit(r->up_path, final, &err);
    if (st != SRV_OK) {
        srv_files_remove_volume(r->deps->files, v.id);
        return api_problem_srv(r, st, &err, "storing the volume");
    }
    r->up_path[0] = '\0'; /* renamed: nothing left to clean up */
    if ((st = srv_jobstore_volume_insert(r->deps->store, &v, &err)) != SRV_OK) {
        srv_files_remove_volume(r->deps->files, v.id);
        if (st == SRV_EQUOTA_BYTES)
            return api_quota_refuse(r, st, v.bytes);
        if (st == SRV_ECONFLICT)
            return api_meta_taken(r, true, v.external_id);
        return api_problem_srv(r, st, &err, "recording the volume");
    }
    api_volume_reread(r, &v);
    srv_log_event(r->deps->log, SRV_LOG_INFO, r->id, "volume_created",
                  json_pack("{ss sI s[iii]}", "volume_id", v.id, "bytes",
                            (json_int_t)v.bytes, "dims", v.dims[0], v.dims[1],
                            v.dims[2]));
    char loc[64];
    snprintf(loc, sizeof loc, "/v1/volumes/%s", v.id);
    return api_reply_json(r, 201, volume_doc(&v), NULL, loc);
}

enum MHD_Result api_volumes_get(struct api_req *r)
{
    struct srv_volume_rec v;
    struct srv_error err;
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "volume: not found");
    enum srv_status st =
        srv_jobstore_volume_get(r->deps->store, r->tenant, r->arg[0], &v, &err);
    if (st != SRV_OK)
        return api_meta_missing(r, true, r->arg[0], st, &err, "volume");
    return api_reply_json(r, 200, volume_doc(&v), NULL, NULL);
}

enum MHD_Result api_volumes_list(struct api_req *r)
{
    int limit;
    int64_t cursor = 0;
    enum MHD_Result rc;
    struct srv_list_filter f = {.tenant = r->tenant, .state = -1};
    char ext[SRV_EXTERNAL_ID_MAX + 1], labels[SRV_LABELS_TEXT_MAX];
    const char *x = api_query(r, "external_id");
    if (x && !api_meta_external_id(r, "external_id", x, ext, &rc))
        return rc;
    f.external_id = x ? ext : NULL;
    if (!api_meta_labels_query(r, labels, &rc))
        return rc;
    f.labels = labels[0] ? labels : NULL;
    const char *after = NULL;
    if (!api_paging(r, 20, &limit, &after, &rc))
        return rc;
    struct srv_volume_rec *a = NULL;
    size_t n = 0;
    struct srv_error err;
    if (after) {
        struct srv_volume_rec cv;
        enum srv_status cst =
            srv_jobstore_volume_get(r->deps->store, r->tenant, after, &cv, &err);
        if (cst == SRV_ENOTFOUND)
            return api_problem_typed(r, 400, "invalid-parameter", NULL,
                                     "cursor: not a cursor returned by this list (or its "
                                     "volume was deleted since: start again without it)");
        if (cst != SRV_OK)
            return api_problem_srv(r, cst, &err, "listing volumes");
        cursor = cv.seq;
    }
    f.limit = limit;
    f.before = cursor;
    enum srv_status st = srv_jobstore_volume_find(r->deps->store, &f, &a, &n, &err);
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "listing volumes");
    json_t *items = json_array();
    for (size_t i = 0; items && i < n; i++)
        json_array_append_new(items, volume_doc(&a[i]));
    json_t *next = json_null();
    if (n == (size_t)limit) {
        json_decref(next);
        next = json_string(a[n - 1].id);
    }
    free(a);
    return api_reply_json(
        r, 200, json_pack("{so so}", "items", items, "next_cursor", next), NULL, NULL);
}

enum MHD_Result api_volumes_delete(struct api_req *r)
{
    struct srv_error err;
    if (!api_is_uuid(r->arg[0]))
        return api_problem(r, 404, NULL, "volume: not found");
    enum srv_status st =
        srv_jobstore_volume_delete(r->deps->store, r->tenant, r->arg[0], &err);
    if (st == SRV_ECONFLICT)
        return api_problem(
            r, 409, NULL,
            "the volume is used by a queued or running job; cancel or delete "
            "that job first");
    if (st != SRV_OK)
        return api_meta_missing(r, true, r->arg[0], st, &err, "volume");
    srv_files_remove_volume(r->deps->files, r->arg[0]);
    return api_reply_empty(r, 204);
}
