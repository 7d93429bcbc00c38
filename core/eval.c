/* Volume measures of the paper's evaluation; see eval.h. */
#include "eval.h"

#include <math.h>

bool vt_region_inside(const struct vt_region *reg, const double x[3])
{
    if (reg->is_sphere) {
        double d2 = 0;
        for (int k = 0; k < 3; k++)
            d2 += (x[k] - reg->c[k]) * (x[k] - reg->c[k]);
        return d2 <= reg->r * reg->r;
    }
    const struct vt_volume *v = reg->mask;
    double y[3];
    for (int r = 0; r < 3; r++)
        y[r] = reg->to_mask[r][0] * x[0] + reg->to_mask[r][1] * x[1] +
               reg->to_mask[r][2] * x[2] + reg->to_mask[r][3];
    int idx[3], n[3] = {v->nx, v->ny, v->nz};
    for (int d = 0; d < 3; d++) {
        double f = floor(y[d] / v->spacing_mm[d] + 0.5);
        if (f < 0 || f >= n[d])
            return false;
        idx[d] = (int)f;
    }
    float val = v->data[idx[0] + (size_t)v->nx * (idx[1] + (size_t)v->ny * idx[2])];
    return reg->label < 0 ? val != 0.0f : lrintf(val) == reg->label;
}

double vt_region_volume(const struct vt_region *reg)
{
    if (reg->is_sphere)
        return 4.0 / 3.0 * M_PI * reg->r * reg->r * reg->r;
    const struct vt_volume *v = reg->mask;
    size_t n = (size_t)v->nx * v->ny * v->nz, k = 0;
    for (size_t i = 0; i < n; i++)
        k += reg->label < 0 ? v->data[i] != 0.0f : lrintf(v->data[i]) == reg->label;
    return (double)k * v->spacing_mm[0] * v->spacing_mm[1] * v->spacing_mm[2];
}

double vt_eval_inside_volume(const struct vt_mesh *m, const struct vt_region *reg,
                             int64_t *count)
{
    double vol = 0;
    int64_t n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        bool in = true;
        for (int k = 0; k < 4 && in; k++)
            in = vt_region_inside(reg, &m->xyz[3 * m->tv[4 * t + k]]);
        if (in) {
            vol += vt_mesh_tet_volume(m, t);
            n++;
        }
    }
    if (count)
        *count = n;
    return vol;
}

double vt_eval_threshold(const struct vt_mesh *m, double frac, uint8_t *keep,
                         int64_t *count)
{
    float vmax = -INFINITY;
    for (vt_idx v = 0; v < m->nv; v++)
        if (!(m->vflag[v] & VT_VDEAD))
            vmax = fmaxf(vmax, m->val[v]);
    double thr = frac * vmax, vol = 0;
    int64_t n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        keep[t] = 0;
        if (!vt_mesh_tet_live(m, t))
            continue;
        bool in = true;
        for (int k = 0; k < 4 && in; k++)
            in = m->val[m->tv[4 * t + k]] >= thr;
        if (in) {
            keep[t] = 1;
            vol += vt_mesh_tet_volume(m, t);
            n++;
        }
    }
    if (count)
        *count = n;
    return vol;
}
