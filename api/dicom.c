/* POST /v1/volumes with a DICOM series: application/zip or application/x-tar.
 *
 * The archive is streamed to DIR/tmp like any upload (api/volumes.c: size
 * limit, disk full), then unpacked into a private directory under DIR/tmp
 * (members numbered, their names never used; at most 8 times the upload
 * limit unpacked), read by vt_dicom_read, and the directory and the archive
 * are removed at once, whatever the outcome.  The series is stored as a
 * NIfTI volume (server/dicomstore.h) and answered like a NIfTI upload plus
 * source "dicom", modality and slices.  Several series: ?series=UID picks
 * one, else 422 "several-series" lists them (uid, modality, slices, dims,
 * and the description when --dicom-descriptions is on).
 *
 * Privacy: no header value reaches a log line; the reader reads only the
 * geometry and intensity attributes (core/dicom.h); member names are never
 * read into anything.
 */
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "dicom.h"
#include "dicomstore.h"
#include "http.h"
#include "meta.h"

int api_dicom_archive_kind(const char *ct)
{
    static const struct {
        const char *type;
        int kind;
    } kinds[] = {{"application/zip", API_ARCHIVE_ZIP},
                 {"application/x-tar", API_ARCHIVE_TAR}};
    if (!ct)
        return 0;
    for (size_t i = 0; i < sizeof kinds / sizeof kinds[0]; i++) {
        size_t n = strlen(kinds[i].type);
        if (strncmp(ct, kinds[i].type, n) == 0 && (ct[n] == '\0' || ct[n] == ';'))
            return kinds[i].kind;
    }
    return 0;
}

/* Replaces every occurrence of needle in s (cap bytes) by rep. */
static void redact(char *s, size_t cap, const char *needle, const char *rep)
{
    size_t nl = strlen(needle), rl = strlen(rep);
    char *p;
    if (!nl)
        return;
    while ((p = strstr(s, needle)) != NULL) {
        size_t tail = strlen(p + nl);
        if ((size_t)(p - s) + rl + tail + 1 > cap)
            break;
        memmove(p + rl, p + nl, tail + 1);
        memcpy(p, rep, rl);
    }
}

static json_t *series_list(const struct vt_dicom_info *info, bool descriptions)
{
    json_t *a = json_array();
    for (int i = 0; a && i < info->nlist; i++) {
        const struct vt_dicom_series *s = &info->list[i];
        json_t *o =
            json_pack("{ss ss si s[iii]}", "uid", s->uid, "modality", s->modality,
                      "slices", s->nslices, "dims", s->dims[0], s->dims[1], s->dims[2]);
        if (o && descriptions)
            json_object_set_new(o, "description", json_string(s->description));
        json_array_append_new(a, o);
    }
    return a;
}

static enum MHD_Result reject_read(struct api_req *r, enum vt_status st,
                                   struct vt_error *ve, const struct vt_dicom_info *info,
                                   const char *dir)
{
    char msg[sizeof ve->msg];
    snprintf(msg, sizeof msg, "%s", ve->msg[0] ? ve->msg : vt_status_message(st));
    redact(msg, sizeof msg, dir, "the archive");
    redact(msg, sizeof msg, r->deps->cfg->data_dir, "");
    bool desc = r->deps->cfg->dicom_descriptions;
    switch (st) {
    case VT_EAMBIGUOUS:
        return api_problem_typed(
            r, 422, "several-series",
            json_pack("{so}", "series", series_list(info, desc)),
            "the archive holds %d series; choose one with ?series=UID (listed in "
            "'series')",
            info->nlist);
    case VT_EPARAM:
        return api_problem_typed(r, 422, "several-series",
                                 json_pack("{so}", "series", series_list(info, desc)),
                                 "%s; the series found are listed in 'series'", msg);
    case VT_ETOOLARGE:
        return api_problem_typed(r, 422, "volume-too-large", NULL, "%s", msg);
    case VT_ENOMEM:
        return api_problem(r, 503, NULL, "not enough memory to read the series now");
    default:
        return api_problem_typed(r, 422, "invalid-dicom-series", NULL,
                                 "not a usable DICOM series: %s", msg);
    }
}

/* Unpacks the upload into dir; replies and returns false on failure. */
static bool unpack(struct api_req *r, const char *dir, enum MHD_Result *rc)
{
    struct srv_error err;
    struct srv_dicom_limits lim = {.max_bytes = 8 * r->up_limit, .max_entries = 100000};
    bool no_space = false;
    enum srv_status st = srv_dicom_extract(r->up_path, r->up_archive == API_ARCHIVE_ZIP,
                                           dir, &lim, &no_space, &err);
    if (st == SRV_OK)
        return true;
    if (no_space)
        *rc = api_problem(r, 507, NULL,
                          "the server's data disk is full; the upload was not stored "
                          "(request id %s)",
                          r->id);
    else if (st == SRV_EINVAL)
        *rc = api_problem_typed(r, 422, "invalid-archive", NULL, "%s", err.msg);
    else
        *rc = api_problem_srv(r, st, &err, "unpacking the archive");
    return false;
}

enum MHD_Result api_dicom_create(struct api_req *r)
{
    struct srv_error err;
    enum MHD_Result rc;
    close(r->up_fd);
    r->up_fd = -1;
    if (r->up_bytes == 0)
        return api_problem_typed(r, 422, "invalid-archive", NULL,
                                 "the body is empty; send the zip or tar archive");
    char dir[1200];
    enum srv_status sst =
        srv_dicom_tempdir(r->deps->cfg->data_dir, dir, sizeof dir, &err);
    if (sst != SRV_OK)
        return api_problem_srv(r, sst, &err, "unpacking the archive");
    bool ok = unpack(r, dir, &rc);
    unlink(r->up_path);
    r->up_path[0] = '\0';
    if (!ok) {
        srv_dicom_rmdir(dir);
        return rc;
    }
    struct vt_dicom_opts o = {.series_uid = api_query(r, "series"),
                              .max_voxels = r->deps->cfg->max_voxels};
    struct vt_dicom_info info;
    struct vt_error ve;
    struct vt_volume *vol = NULL;
    vt_error_clear(&ve);
    enum vt_status vst = vt_dicom_read(&vol, dir, &o, &info, &ve);
    srv_dicom_rmdir(dir);
    if (vst != VT_OK) {
        rc = reject_read(r, vst, &ve, &info, dir);
        vt_dicom_info_cleanup(&info);
        return rc;
    }
    struct srv_volume_rec v;
    memset(&v, 0, sizeof v);
    const char *x = api_query(r, "external_id");
    if ((x && !api_meta_external_id(r, "external_id", x, v.external_id, &rc)) ||
        !api_meta_labels_query(r, v.labels, &rc)) {
        vt_volume_destroy(vol);
        vt_dicom_info_cleanup(&info);
        return rc;
    }
    bool no_space = false;
    sst = srv_dicom_store(r->deps->files, r->deps->store, vol, r->tenant, &v, &no_space,
                          &err);
    vt_volume_destroy(vol);
    if (sst == SRV_OK)
        api_volume_reread(r, &v);
    if (sst != SRV_OK) {
        vt_dicom_info_cleanup(&info);
        if (sst == SRV_ECONFLICT)
            return api_meta_taken(r, true, v.external_id);
        if (no_space)
            return api_problem(r, 507, NULL,
                               "the server's data disk is full; the upload was not "
                               "stored (request id %s)",
                               r->id);
        if (sst == SRV_EQUOTA_BYTES)
            return api_quota_refuse(r, sst, v.bytes);
        return api_problem_srv(r, sst, &err, "storing the volume");
    }
    srv_log_event(r->deps->log, SRV_LOG_INFO, r->id, "volume_created",
                  json_pack("{ss sI s[iii] ss si}", "volume_id", v.id, "bytes",
                            (json_int_t)v.bytes, "dims", v.dims[0], v.dims[1], v.dims[2],
                            "source", "dicom", "slices", info.series.nslices));
    json_t *doc = api_volume_doc(&v);
    json_object_set_new(doc, "source", json_string("dicom"));
    json_object_set_new(doc, "modality", json_string(info.series.modality));
    json_object_set_new(doc, "slices", json_integer(info.series.nslices));
    if (r->deps->cfg->dicom_descriptions)
        json_object_set_new(doc, "series_description",
                            json_string(info.series.description));
    vt_dicom_info_cleanup(&info);
    char loc[64];
    snprintf(loc, sizeof loc, "/v1/volumes/%s", v.id);
    return api_reply_json(r, 201, doc, NULL, loc);
}
