/* GET /v1/jobs/{id}/preview.png and GET /v1/jobs/{id}/surface.bin: what the
 * dashboard draws of a succeeded job's mesh (layout of surface.bin in
 * api/ui.h).
 *
 * Both read the job's output mesh back from its directory (mesh.vtu, else
 * mesh.msh, else mesh.mesh + mesh.sol: the first the job asked for) with
 * the core's readers, so they show exactly what a client downloads.  The
 * preview is the core's vt_preview_write() (the paper's Figure 10: the cut
 * of the mesh over the volume's slice), so it also needs the job's volume:
 * once that is deleted, previews answer 409.  The surface needs only the
 * mesh: quality and non-conformity are computed from the mesh's own metric,
 * which the readers bring back in the file's frame (lengths, hence both
 * measures, are the same as in the image frame).
 *
 * Each result is computed once and cached in the job's directory under a
 * name built from the validated query only (preview-z-0500-plain.png,
 * surface-z-0500.bin): `at` is rounded to thousandths, so a job has at most
 * 3 x 1001 x 3 previews and 3 x 1001 + 1 surfaces.  Results are written
 * under a temporary name and renamed, so concurrent requests and a crash
 * leave only whole files; they go away with the job.  Cached files are
 * served from their descriptor with a strong ETag (304 on If-None-Match).
 */
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "adapt.h"
#include "meshio.h"
#include "meta.h"
#include "output.h"
#include "preview.h"
#include "ui.h"
#include "volume.h"

/* The validated query of either route. */
struct view_query {
    int axis;     /* 0..2, or -1 for "none" (surface only) */
    int at_milli; /* 0..1000 */
    int colour;   /* enum vt_preview_colour */
};

static const char axis_names[3] = {'x', 'y', 'z'};
static const char *const colour_names[] = {"plain", "quality", "nonconformity"};

static bool parse_query(struct api_req *r, const char *axis_key, bool allow_none,
                        struct view_query *q, enum MHD_Result *rc)
{
    const char *a = api_query(r, axis_key);
    const char *at = api_query(r, "at");
    const char *c = api_query(r, "colour");
    q->axis = allow_none ? -1 : 2;
    q->at_milli = 500;
    q->colour = VT_PREVIEW_PLAIN;
    if (a) {
        q->axis = !strcmp(a, "x") ? 0 : !strcmp(a, "y") ? 1 : !strcmp(a, "z") ? 2 : -3;
        if (allow_none && !strcmp(a, "none"))
            q->axis = -1;
        if (q->axis == -3) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "%s: must be x, y or z%s", axis_key,
                                    allow_none ? " (or none)" : "");
            return false;
        }
    }
    if (at) {
        char *end;
        double v = strtod(at, &end);
        if (end == at || *end || !(v >= 0 && v <= 1)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "at: must be a number from 0 to 1 (a fraction of the "
                                    "box along the axis)");
            return false;
        }
        q->at_milli = (int)lround(v * 1000);
    }
    if (c && !allow_none) {
        q->colour = -1;
        for (int i = 0; i < 3; i++)
            if (!strcmp(c, colour_names[i]))
                q->colour = i;
        if (q->colour < 0) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "colour: must be plain, quality or nonconformity");
            return false;
        }
    }
    return true;
}

/* The tenant's job, succeeded, and the path of its mesh output. */
static bool job_mesh(struct api_req *r, struct srv_job_rec *j, char *path, size_t cap,
                     enum MHD_Result *rc)
{
    static const char *const formats[] = {"vtu", "msh", "mesh"};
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
    if (j->state != SRV_JOB_SUCCEEDED) {
        *rc = api_problem(r, 409, NULL,
                          "the job is %s; its mesh can be viewed once it has succeeded",
                          srv_job_state_name(j->state));
        srv_job_rec_cleanup(j);
        return false;
    }
    for (size_t i = 0; i < sizeof formats / sizeof formats[0]; i++) {
        char quoted[16];
        snprintf(quoted, sizeof quoted, "\"%s\"", formats[i]);
        if (j->outputs && strstr(j->outputs, quoted)) {
            char name[16];
            snprintf(name, sizeof name, "mesh.%s", formats[i]);
            srv_files_job_output(r->deps->files, j->id, name, path, cap);
            return true;
        }
    }
    srv_job_rec_cleanup(j);
    *rc = api_problem(r, 500, NULL, "the job lists no mesh output; request id %s", r->id);
    return false;
}

/* Serves a cached file from its descriptor, or 304. */
static enum MHD_Result serve_cached(struct api_req *r, const char *path,
                                    const char *content_type)
{
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    struct stat sb;
    if (fd < 0 || fstat(fd, &sb) != 0) {
        if (fd >= 0)
            close(fd);
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "view_missing", "%s", path);
        return api_problem(r, 500, NULL, "the rendered file is missing; request id %s",
                           r->id);
    }
    char etag[64];
    snprintf(etag, sizeof etag, "\"%llx-%llx\"", (unsigned long long)sb.st_size,
             (unsigned long long)sb.st_mtim.tv_sec * 1000000000ull +
                 (unsigned long long)sb.st_mtim.tv_nsec);
    struct MHD_Response *resp;
    int status = 200;
    if (api_etag_match(api_header(r, "If-None-Match"), etag)) {
        close(fd);
        resp = MHD_create_response_from_buffer(0, NULL, MHD_RESPMEM_PERSISTENT);
        status = 304;
    } else {
        resp = MHD_create_response_from_fd64((uint64_t)sb.st_size, fd);
        if (!resp)
            close(fd);
    }
    if (!resp)
        return MHD_NO;
    if (status == 200)
        MHD_add_response_header(resp, "Content-Type", content_type);
    MHD_add_response_header(resp, "ETag", etag);
    MHD_add_response_header(resp, "Cache-Control", "private, no-cache");
    return api_reply(r, status, resp);
}

static bool exists(const char *path)
{
    struct stat sb;
    return stat(path, &sb) == 0 && S_ISREG(sb.st_mode);
}

/* ---- preview.png ---- */

static enum MHD_Result render_preview(struct api_req *r, const struct srv_job_rec *j,
                                      const char *mesh_path, const struct view_query *q,
                                      const char *out)
{
    struct srv_volume_rec vr;
    struct srv_error err;
    enum srv_status st =
        srv_jobstore_volume_get(r->deps->store, r->tenant, j->volume_id, &vr, &err);
    if (st == SRV_ENOTFOUND)
        return api_problem(
            r, 409, NULL,
            "the job's volume has been deleted; a preview is drawn over it");
    if (st != SRV_OK)
        return api_problem_srv(r, st, &err, "volume");
    char vpath[1200];
    srv_files_volume_path(r->deps->files, vr.id, vr.gz, vpath, sizeof vpath);
    struct vt_volume_read_opts ro = {.t_index = 0,
                                     .max_voxels = r->deps->cfg->max_voxels};
    struct vt_volume *vol = NULL;
    struct vt_mesh *m = NULL;
    struct vt_error ve;
    double shift[3];
    enum MHD_Result rc;
    vt_error_clear(&ve);
    if (vt_volume_read(&vol, vpath, &ro, &ve) != VT_OK ||
        vt_meshio_read(mesh_path, &m, shift, &ve) != VT_OK ||
        vt_mesh_to_image_frame(m, vol, shift) != VT_OK) {
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "preview", "%s", ve.msg);
        rc = api_problem(r, 500, NULL,
                         "the job's mesh or volume could not be read back; request id %s",
                         r->id);
        goto done;
    }
    struct vt_preview_opts o = {.axis = q->axis,
                                .at = q->at_milli / 1000.0,
                                .width_px = 768,
                                .colour = q->colour,
                                .cell_values = NULL};
    if (vt_preview_write(out, m, vol, &o, &ve) != VT_OK) {
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "preview", "%s", ve.msg);
        rc = api_problem(r, 500, NULL, "the preview could not be drawn; request id %s",
                         r->id);
        goto done;
    }
    rc = MHD_YES;
done:
    vt_mesh_destroy(m);
    vt_volume_destroy(vol);
    return rc;
}

enum MHD_Result api_preview_png(struct api_req *r)
{
    struct view_query q;
    struct srv_job_rec j;
    enum MHD_Result rc;
    char mesh_path[1200], name[64], out[1200];
    if (!parse_query(r, "axis", false, &q, &rc) ||
        !job_mesh(r, &j, mesh_path, sizeof mesh_path, &rc))
        return rc;
    snprintf(name, sizeof name, "preview-%c-%04d-%s.png", axis_names[q.axis], q.at_milli,
             colour_names[q.colour]);
    srv_files_job_output(r->deps->files, j.id, name, out, sizeof out);
    if (!exists(out)) {
        rc = render_preview(r, &j, mesh_path, &q, out);
        if (r->replied) {
            srv_job_rec_cleanup(&j);
            return rc;
        }
    }
    srv_job_rec_cleanup(&j);
    return serve_cached(r, out, "image/png");
}

/* ---- surface.bin ---- */

static void put_u32(unsigned char *p, uint32_t v)
{
    p[0] = (unsigned char)v;
    p[1] = (unsigned char)(v >> 8);
    p[2] = (unsigned char)(v >> 16);
    p[3] = (unsigned char)(v >> 24);
}

static void put_f32(unsigned char *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, sizeof v);
    put_u32(p, v);
}

/* Marks the tets kept by the clip (their centroid at or below the plane;
 * all live tets without one); returns how many. */
static size_t keep_tets(const struct vt_mesh *m, const struct view_query *q,
                        unsigned char *keep)
{
    double plane = q->axis >= 0 ? q->at_milli / 1000.0 * m->box_hi[q->axis] : 0;
    size_t nkept = 0;
    for (size_t t = 0; t < (size_t)m->nt; t++) {
        const vt_idx *tv = &m->tv[4 * t];
        keep[t] = tv[0] != VT_NONE;
        if (keep[t] && q->axis >= 0) {
            double c = 0;
            for (int k = 0; k < 4; k++)
                c += m->xyz[3 * tv[k] + q->axis] / 4;
            keep[t] = c <= plane;
        }
        nkept += keep[t];
    }
    return nkept;
}

/* Face f of kept tet t is on the surface: on the box, or against a tet
 * that is not kept. */
static bool on_surface(const struct vt_mesh *m, const unsigned char *keep, size_t t,
                       int f)
{
    vt_idx n = m->tadj[4 * t + f];
    return n == VT_NONE || !keep[n / 4];
}

/* The vertices of face f of t, ordered counter-clockwise seen from outside:
 * the opposite vertex lies behind the face's normal. */
static void outward_face(const struct vt_mesh *m, size_t t, int f, vt_idx out[3])
{
    vt_idx a = m->tv[4 * t + VT_FACE[f][0]], b = m->tv[4 * t + VT_FACE[f][1]],
           c = m->tv[4 * t + VT_FACE[f][2]], o = m->tv[4 * t + f];
    double e1[3], e2[3], eo[3];
    for (int d = 0; d < 3; d++) {
        e1[d] = m->xyz[3 * b + d] - m->xyz[3 * a + d];
        e2[d] = m->xyz[3 * c + d] - m->xyz[3 * a + d];
        eo[d] = m->xyz[3 * o + d] - m->xyz[3 * a + d];
    }
    double det = eo[0] * (e1[1] * e2[2] - e1[2] * e2[1]) -
                 eo[1] * (e1[0] * e2[2] - e1[2] * e2[0]) +
                 eo[2] * (e1[0] * e2[1] - e1[1] * e2[0]);
    out[0] = a;
    out[1] = det > 0 ? c : b;
    out[2] = det > 0 ? b : c;
}

/* The surface of the kept tets as the file image of ui.h (malloc'ed, *len
 * bytes), or NULL when out of memory.  Vertices are numbered in the order
 * the faces first use them. */
static unsigned char *surface_image(const struct vt_mesh *m, const struct view_query *q,
                                    size_t *len)
{
    size_t nt = (size_t)m->nt, nvm = (size_t)m->nv, ntri = 0, nv = 0;
    unsigned char *keep = malloc(nt ? nt : 1), *img = NULL;
    double *qual = malloc((nt ? nt : 1) * sizeof *qual);
    double *nonc = malloc((nt ? nt : 1) * sizeof *nonc);
    vt_idx *vmap = malloc((nvm ? nvm : 1) * sizeof *vmap);
    if (!keep || !qual || !nonc || !vmap)
        goto fail;
    vt_mesh_cell_measures(m, qual, nonc);
    size_t nkept = keep_tets(m, q, keep);
    for (size_t v = 0; v < nvm; v++)
        vmap[v] = VT_NONE;
    for (size_t t = 0; t < nt; t++)
        for (int f = 0; keep[t] && f < 4; f++)
            if (on_surface(m, keep, t, f)) {
                ntri++;
                for (int k = 0; k < 3; k++) {
                    vt_idx v = m->tv[4 * t + VT_FACE[f][k]];
                    if (vmap[v] == VT_NONE)
                        vmap[v] = (vt_idx)nv++;
                }
            }
    *len = 32 + 12 * nv + 20 * ntri;
    if (!(img = calloc(1, *len)))
        goto fail;
    memcpy(img, "VTS1", 4);
    put_u32(img + 4, (uint32_t)nv);
    put_u32(img + 8, (uint32_t)ntri);
    put_u32(img + 12, (uint32_t)vt_mesh_nt_live(m));
    put_u32(img + 16, (uint32_t)nkept);
    for (int d = 0; d < 3; d++)
        put_f32(img + 20 + 4 * d, (float)m->box_hi[d]);
    unsigned char *px = img + 32, *pt = px + 12 * nv, *pq = pt + 12 * ntri,
                  *pn = pq + 4 * ntri;
    for (size_t v = 0; v < nvm; v++)
        for (int d = 0; vmap[v] != VT_NONE && d < 3; d++)
            put_f32(px + 12 * (size_t)vmap[v] + 4 * d, (float)m->xyz[3 * v + d]);
    for (size_t t = 0, i = 0; t < nt; t++)
        for (int f = 0; keep[t] && f < 4; f++)
            if (on_surface(m, keep, t, f)) {
                vt_idx tri[3];
                outward_face(m, t, f, tri);
                for (int k = 0; k < 3; k++)
                    put_u32(pt + 12 * i + 4 * (size_t)k, (uint32_t)vmap[tri[k]]);
                put_f32(pq + 4 * i, (float)qual[t]);
                put_f32(pn + 4 * i, (float)nonc[t]);
                i++;
            }
fail:
    free(vmap);
    free(nonc);
    free(qual);
    free(keep);
    return img;
}

static enum MHD_Result render_surface(struct api_req *r, const char *mesh_path,
                                      const struct view_query *q, const char *out)
{
    struct vt_mesh *m = NULL;
    struct vt_error ve;
    struct srv_error err;
    unsigned char *img = NULL;
    size_t len = 0;
    int fd = -1;
    char tmp[1200];
    enum MHD_Result rc;
    vt_error_clear(&ve);
    if (vt_meshio_read(mesh_path, &m, NULL, &ve) != VT_OK) {
        srv_logf(r->deps->log, SRV_LOG_ERROR, r->id, "surface", "%s", ve.msg);
        rc = api_problem(r, 500, NULL,
                         "the job's mesh could not be read back; request id %s", r->id);
        goto done;
    }
    if (!(img = surface_image(m, q, &len))) {
        rc = api_problem(r, 500, NULL, "out of memory building the surface");
        goto done;
    }
    enum srv_status st =
        srv_files_temp(r->deps->files, ".bin", tmp, sizeof tmp, &fd, &err);
    if (st == SRV_OK) {
        size_t off = 0;
        while (off < len) {
            ssize_t w = write(fd, img + off, len - off);
            if (w <= 0)
                break;
            off += (size_t)w;
        }
        close(fd);
        st = off == len ? srv_files_commit(tmp, out, &err)
                        : srv_error_set(&err, SRV_EIO, "writing %s failed", tmp);
        if (st != SRV_OK)
            unlink(tmp);
    }
    rc = st == SRV_OK ? MHD_YES : api_problem_srv(r, st, &err, "writing the surface");
done:
    free(img);
    vt_mesh_destroy(m);
    return rc;
}

enum MHD_Result api_surface_bin(struct api_req *r)
{
    struct view_query q;
    struct srv_job_rec j;
    enum MHD_Result rc;
    char mesh_path[1200], name[64], out[1200];
    if (!parse_query(r, "clip", true, &q, &rc) ||
        !job_mesh(r, &j, mesh_path, sizeof mesh_path, &rc))
        return rc;
    if (q.axis < 0)
        snprintf(name, sizeof name, "surface-all.bin");
    else
        snprintf(name, sizeof name, "surface-%c-%04d.bin", axis_names[q.axis],
                 q.at_milli);
    srv_files_job_output(r->deps->files, j.id, name, out, sizeof out);
    srv_job_rec_cleanup(&j);
    if (!exists(out)) {
        rc = render_surface(r, mesh_path, &q, out);
        if (r->replied)
            return rc;
    }
    return serve_cached(r, out, "application/octet-stream");
}
