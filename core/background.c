/* A background metric field from a mesh carrying a metric at its vertices
 * (a Medit .mesh + .sol, as mmg3d takes), so that `voxtet adapt` runs the
 * same machinery as image meshing: the metric is resampled once onto a
 * regular grid covering the box, by linear interpolation inside the tet
 * that contains each grid point (component-wise with barycentric weights,
 * which keeps it SPD), and sampled trilinearly from then on.
 *
 * Point location buckets the tets by the grid points their bounding boxes
 * cover, so the cost is linear in the number of grid points and tets.
 */
#include "background.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Barycentric coordinates of x in tet (p0..p3); false when degenerate. */
static bool barycentric(const double *p0, const double *p1, const double *p2,
                        const double *p3, const double *x, double w[4])
{
    double v = vt_tet_volume_pts(p0, p1, p2, p3);
    if (!(fabs(v) > 0))
        return false;
    w[0] = vt_tet_volume_pts(x, p1, p2, p3) / v;
    w[1] = vt_tet_volume_pts(p0, x, p2, p3) / v;
    w[2] = vt_tet_volume_pts(p0, p1, x, p3) / v;
    w[3] = 1.0 - w[0] - w[1] - w[2];
    return true;
}

enum vt_status vt_background_from_mesh(const struct vt_mesh *m, int n_max,
                                       struct vt_background *out, struct vt_error *err)
{
    memset(out, 0, sizeof *out);
    double ext = fmax(m->box_hi[0], fmax(m->box_hi[1], m->box_hi[2]));
    if (!(ext > 0) || n_max < 2)
        return vt_error_set(err, VT_EINVAL, "background: empty box or grid size < 2");
    double h = ext / (n_max - 1);
    int n[3];
    double sp[3];
    for (int d = 0; d < 3; d++) {
        n[d] = (int)fmax(2.0, ceil(m->box_hi[d] / h - 1e-9) + 1.0);
        sp[d] = m->box_hi[d] / (n[d] - 1);
    }
    enum vt_status st = vt_volume_create(&out->vol, n[0], n[1], n[2], sp);
    if (st != VT_OK)
        return vt_error_set(err, st, "background: cannot allocate a %dx%dx%d grid", n[0],
                            n[1], n[2]);
    size_t np = (size_t)n[0] * n[1] * n[2];
    out->field = calloc(1, sizeof *out->field);
    float *met = out->field ? malloc(6 * np * sizeof *met) : NULL;
    uint8_t *hit = calloc(np, 1);
    if (!out->field || !met || !hit) {
        free(met);
        free(hit);
        vt_background_cleanup(out);
        return vt_error_set(err, VT_ENOMEM, "background: out of memory");
    }
    out->field->vol = out->vol;
    out->field->m = met;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        const vt_idx *tv = &m->tv[4 * t];
        const double *p[4];
        int lo[3], hi[3];
        for (int k = 0; k < 4; k++)
            p[k] = &m->xyz[3 * tv[k]];
        for (int d = 0; d < 3; d++) {
            double a = fmin(fmin(p[0][d], p[1][d]), fmin(p[2][d], p[3][d]));
            double b = fmax(fmax(p[0][d], p[1][d]), fmax(p[2][d], p[3][d]));
            lo[d] = (int)fmax(0, floor(a / sp[d] - 1e-9));
            hi[d] = (int)fmin(n[d] - 1, ceil(b / sp[d] + 1e-9));
        }
        for (int k = lo[2]; k <= hi[2]; k++)
            for (int j = lo[1]; j <= hi[1]; j++)
                for (int i = lo[0]; i <= hi[0]; i++) {
                    size_t g = (size_t)i + (size_t)n[0] * ((size_t)j + (size_t)n[1] * k);
                    if (hit[g])
                        continue;
                    double x[3] = {i * sp[0], j * sp[1], k * sp[2]}, w[4];
                    if (!barycentric(p[0], p[1], p[2], p[3], x, w))
                        continue;
                    if (w[0] < -1e-9 || w[1] < -1e-9 || w[2] < -1e-9 || w[3] < -1e-9)
                        continue;
                    for (int c = 0; c < 6; c++) {
                        double s = 0;
                        for (int q = 0; q < 4; q++)
                            s += fmax(w[q], 0.0) * m->met[6 * tv[q] + c];
                        met[6 * g + c] = (float)s;
                    }
                    double vs = 0;
                    for (int q = 0; q < 4; q++)
                        vs += fmax(w[q], 0.0) * m->val[tv[q]];
                    out->vol->data[g] = (float)vs;
                    hit[g] = 1;
                }
    }
    size_t missing = 0;
    for (size_t g = 0; g < np; g++)
        missing += !hit[g];
    free(hit);
    if (missing) {
        vt_background_cleanup(out);
        return vt_error_set(
            err, VT_EINVALIDMESH,
            "background: %zu grid points of the box are in no tet (the mesh "
            "does not fill its bounding box)",
            missing);
    }
    vt_volume_update_range(out->vol);
    return VT_OK;
}

void vt_background_cleanup(struct vt_background *bg)
{
    if (!bg)
        return;
    vt_metric_field_destroy(bg->field);
    vt_volume_destroy(bg->vol);
    bg->field = NULL;
    bg->vol = NULL;
}
