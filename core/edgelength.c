/* Integrated metric lengths that skip constant regions; see edgelength.h. */
#include "edgelength.h"

#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

/* Most relative difference of the point lengths at the two ends of a
 * stride that is measured as one piece: for a length varying linearly by
 * 25% along it, the geometric mean is 0.4% short of the exact integral. */
#define VT_WALK_TOL 0.25

static size_t cell_index(const struct vt_length_accel *a, int i, int j, int k)
{
    return (size_t)i + (size_t)a->c[0] * ((size_t)j + (size_t)a->c[1] * (size_t)k);
}

/* Grid node of the field clamped to the grid. */
static const float *node(const struct vt_metric_field *f, int i, int j, int k)
{
    const struct vt_volume *v = f->vol;
    i = i < v->nx ? i : v->nx - 1;
    j = j < v->ny ? j : v->ny - 1;
    k = k < v->nz ? k : v->nz - 1;
    return f->m +
           6 * ((size_t)i + (size_t)v->nx * ((size_t)j + (size_t)v->ny * (size_t)k));
}

static bool cell_constant(const struct vt_metric_field *f, int i, int j, int k)
{
    const float *m0 = node(f, i, j, k);
    for (int c = 1; c < 8; c++)
        if (memcmp(m0, node(f, i + (c & 1), j + ((c >> 1) & 1), k + (c >> 2)),
                   6 * sizeof(float)) != 0)
            return false;
    return true;
}

/* One chamfer pass with unit weights: forward in raster order (dir = 1)
 * each cell takes the neighbours of the 26-neighbourhood already visited,
 * the half that precedes it; backward (dir = -1) the half that follows.
 * The two passes give the exact chessboard distance.  Cells off the grid's
 * border read their 13 neighbours through fixed offsets; border cells
 * check each neighbour against the grid. */
static void chamfer(struct vt_length_accel *a, int dir)
{
    const int *c = a->c;
    const ptrdiff_t sy = c[0], sz = (ptrdiff_t)c[0] * c[1];
    int nb[13][3], n = 0;
    ptrdiff_t off[13];
    for (int dk = -1; dk <= 0; dk++)
        for (int dj = -1; dj <= 1; dj++)
            for (int di = -1; di <= 1; di++) {
                if (dk == 0 && (dj > 0 || (dj == 0 && di >= 0)))
                    continue;
                nb[n][0] = dir * di, nb[n][1] = dir * dj, nb[n][2] = dir * dk;
                off[n] = nb[n][0] + nb[n][1] * sy + nb[n][2] * sz;
                n++;
            }
    for (int kk = 0; kk < c[2]; kk++)
        for (int jj = 0; jj < c[1]; jj++) {
            int k = dir > 0 ? kk : c[2] - 1 - kk, j = dir > 0 ? jj : c[1] - 1 - jj;
            /* the previous slice exists, and both neighbouring rows */
            bool rows_in = (dir > 0 ? k > 0 : k < c[2] - 1) && j > 0 && j < c[1] - 1;
            for (int ii = 0; ii < c[0]; ii++) {
                int i = dir > 0 ? ii : c[0] - 1 - ii;
                uint8_t *d = &a->dist[cell_index(a, i, j, k)];
                if (*d <= 1)
                    continue; /* 0, or next to a varying cell already */
                int best = *d;
                if (rows_in && i > 0 && i < c[0] - 1) {
                    for (int q = 0; q < 13; q++) {
                        int v = d[off[q]] + 1;
                        best = v < best ? v : best;
                    }
                } else {
                    for (int q = 0; q < 13; q++) {
                        int x = i + nb[q][0], y = j + nb[q][1], z = k + nb[q][2];
                        if (x < 0 || y < 0 || z < 0 || x >= c[0] || y >= c[1] ||
                            z >= c[2])
                            continue;
                        int v = a->dist[cell_index(a, x, y, z)] + 1;
                        best = v < best ? v : best;
                    }
                }
                *d = (uint8_t)best;
            }
        }
}

enum vt_status vt_length_accel_init(struct vt_length_accel *a,
                                    const struct vt_metric_field *f)
{
    const struct vt_volume *v = f->vol;
    memset(a, 0, sizeof *a);
    a->f = f;
    int n[3] = {v->nx, v->ny, v->nz};
    for (int d = 0; d < 3; d++) {
        a->c[d] = n[d] > 1 ? n[d] - 1 : 1;
        a->h[d] = v->spacing_mm[d];
    }
    a->step = fmin(a->h[0], fmin(a->h[1], a->h[2]));
    a->stride = f->walk_cells > 1 ? f->walk_cells : 1;
    size_t nc = (size_t)a->c[0] * a->c[1] * a->c[2];
    a->dist = malloc(nc);
    if (!a->dist)
        return VT_ENOMEM;
    for (int k = 0; k < a->c[2]; k++)
        for (int j = 0; j < a->c[1]; j++)
            for (int i = 0; i < a->c[0]; i++)
                a->dist[cell_index(a, i, j, k)] = cell_constant(f, i, j, k) ? 255 : 0;
    chamfer(a, 1);
    chamfer(a, -1);
    return VT_OK;
}

void vt_length_accel_cleanup(struct vt_length_accel *a)
{
    if (a) {
        free(a->dist);
        a->dist = NULL;
    }
}

/* The walk state: parameter t along p + t e and the metric there. */
struct walk {
    const struct vt_length_accel *a;
    const double *p;
    double e[3], t, m[6], x[3];
};

static void at(struct walk *w, double t)
{
    w->t = t;
    for (int d = 0; d < 3; d++)
        w->x[d] = w->p[d] + t * w->e[d];
}

/* Advances the walk by one piece; returns its length and sets *t1. */
static double piece(struct walk *w, double dt_step, double *t0)
{
    const struct vt_length_accel *a = w->a;
    *t0 = w->t;
    /* The cell ahead: looked up a little past t, so a point on a cell face
     * belongs to the cell the walk enters. */
    double look = fmin(w->t + 1e-3 * dt_step, 1.0);
    int ci[3];
    for (int d = 0; d < 3; d++) {
        double x = w->p[d] + look * w->e[d];
        int i = (int)floor(x / a->h[d]);
        ci[d] = i < 0 ? 0 : i >= a->c[d] ? a->c[d] - 1 : i;
    }
    int dist = a->dist[cell_index(a, ci[0], ci[1], ci[2])];
    if (dist >= 1) {
        double t_exit = 1.0;
        for (int d = 0; d < 3; d++) {
            double lo = (ci[d] - (dist - 1)) * a->h[d], hi = (ci[d] + dist) * a->h[d];
            if (w->e[d] > 0)
                t_exit = fmin(t_exit, (hi - w->p[d]) / w->e[d]);
            else if (w->e[d] < 0)
                t_exit = fmin(t_exit, (lo - w->p[d]) / w->e[d]);
        }
        if (t_exit > w->t) {
            const float *mc = node(a->f, ci[0], ci[1], ci[2]);
            for (int q = 0; q < 6; q++)
                w->m[q] = mc[q];
            double len = sqrt(vt_metric_dot(w->m, w->e)) * (t_exit - w->t);
            at(w, t_exit);
            return len;
        }
    }
    double x0[3], m0[6];
    memcpy(x0, w->x, sizeof x0);
    memcpy(m0, w->m, sizeof m0);
    if (a->stride > 1 && w->t + dt_step < 1.0) {
        double t1 = fmin(w->t + a->stride * dt_step, 1.0), x1[3], m1[6], e1[3];
        for (int d = 0; d < 3; d++) {
            x1[d] = w->p[d] + t1 * w->e[d];
            e1[d] = x1[d] - x0[d];
        }
        vt_metric_field_sample(a->f, x1, m1);
        double la = vt_metric_dot(m0, e1), lb = vt_metric_dot(m1, e1),
               tol = (1 + VT_WALK_TOL) * (1 + VT_WALK_TOL);
        if (la > 0 && lb > 0 && fmax(la, lb) <= tol * fmin(la, lb)) {
            at(w, t1);
            memcpy(w->m, m1, sizeof m1);
            return vt_metric_length_geometric(sqrt(la), sqrt(lb));
        }
    }
    at(w, fmin(w->t + dt_step, 1.0));
    vt_metric_field_sample(a->f, w->x, w->m);
    return vt_metric_length_endpoints(m0, w->m, x0, w->x);
}

static void walk_start(struct walk *w, const struct vt_length_accel *a, const double p[3],
                       const double q[3])
{
    w->a = a;
    w->p = p;
    for (int d = 0; d < 3; d++)
        w->e[d] = q[d] - p[d];
    at(w, 0.0);
    vt_metric_field_sample(a->f, p, w->m);
}

static double walk_length(const struct vt_length_accel *a, const double p[3],
                          const double q[3], double *t_half)
{
    struct walk w;
    walk_start(&w, a, p, q);
    double el = sqrt(w.e[0] * w.e[0] + w.e[1] * w.e[1] + w.e[2] * w.e[2]);
    if (!(el > 0)) {
        if (t_half)
            *t_half = 0.5;
        return 0.0;
    }
    double dt = a->step / el, total = 0, t0;
    while (w.t < 1.0)
        total += piece(&w, dt, &t0);
    if (t_half) {
        /* Walk again to the piece holding the half, then interpolate in it
         * (linearly: exact in constant pieces, first order in one voxel). */
        double half = 0.5 * total, cum = 0;
        *t_half = 0.5;
        walk_start(&w, a, p, q);
        while (w.t < 1.0) {
            double l = piece(&w, dt, &t0);
            if (cum + l >= half && l > 0) {
                *t_half = t0 + (half - cum) / l * (w.t - t0);
                break;
            }
            cum += l;
        }
    }
    return total;
}

/* Whether p precedes q lexicographically. */
static bool before(const double p[3], const double q[3])
{
    for (int d = 0; d < 3; d++)
        if (p[d] != q[d])
            return p[d] < q[d];
    return false;
}

double vt_length_accel_length(const struct vt_length_accel *a, const double p_in[3],
                              const double q_in[3], double *t_half)
{
    /* Walked from the end that comes first, so that the length of an edge
     * does not depend on the order of its ends. */
    bool flip = before(q_in, p_in);
    const double *p = flip ? q_in : p_in, *q = flip ? p_in : q_in;
    double th;
    double len = walk_length(a, p, q, t_half ? &th : NULL);
    if (t_half)
        *t_half = flip ? 1.0 - th : th;
    return len;
}
