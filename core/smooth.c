/* Optimisation-based vertex smoothing: raise the worst metric quality of a
 * vertex's ball (Freitag and Ollivier-Gooch, 1997).
 *
 * The ball's quality is the minimum over its tets, a non-smooth function
 * of the vertex position x.  With the metrics held at their current values
 * each tet's quality q = 12 (3 V sqrt(det M))^(2/3) / S (V the volume, S
 * the sum of squared metric edge lengths, M the tets' mean metric) has the
 * gradient
 *
 *     dq/dx = q ((2/3) dV/dx / V - dS/dx / S),
 *     dV/dx = (1/6) n (n the outward-oriented area vector of the opposite
 *     face, so that V grows along it),  dS/dx = 2 M sum_j (x - x_j)
 *
 * over the three edges x x_j of the tet.  The ascent direction is the
 * shortest vector in the convex hull of the gradients of the active tets
 * (those within VT_SMOOTH_ACTIVE of the minimum): the direction that
 * raises all of them at once when one exists.  The step is cut to a
 * fraction of the vertex's own target size and halved until the true
 * quality (metric and intensity resampled from the background at the trial
 * point, every tet valid) beats the current minimum.  Face vertices move
 * in their face, box-edge vertices along their edge, corners stay.
 */
#include "optimise.h"

#include <math.h>
#include <string.h>

/* Tets whose quality is within this of the ball's minimum are active. */
#define VT_SMOOTH_ACTIVE 1e-3
/* Ascent steps per call, and halvings of a step. */
#define VT_SMOOTH_STEPS 6
#define VT_SMOOTH_HALVINGS 8
/* Largest trial step, in target sizes of the vertex's own metric. */
#define VT_SMOOTH_REACH 0.25
/* Smallest improvement of the minimum that counts. */
#define VT_SMOOTH_GAIN 1e-6

/* The gradient of the quality of tet t (with v at local index iv) with
 * respect to v's position, metrics held fixed; returns the quality. */
static double quality_gradient(const struct vt_mesh *m, vt_idx t, vt_idx v, double g[3])
{
    const vt_idx *tv = &m->tv[4 * t];
    int iv = 0;
    while (tv[iv] != v)
        iv++;
    double mm[6];
    vt_metric_mean4(&m->met[6 * tv[0]], &m->met[6 * tv[1]], &m->met[6 * tv[2]],
                    &m->met[6 * tv[3]], mm);
    const double *p[4] = {&m->xyz[3 * tv[0]], &m->xyz[3 * tv[1]], &m->xyz[3 * tv[2]],
                          &m->xyz[3 * tv[3]]};
    double q = vt_metric_tet_quality_pts(p[0], p[1], p[2], p[3], mm);
    /* dV/dx of vertex iv: (1/6) of the cross product of the opposite face
     * taken in the order that makes (x, face) positive */
    const double *a = p[VT_FACE[iv][0]], *b = p[VT_FACE[iv][1]], *c = p[VT_FACE[iv][2]];
    double u[3], w[3], n[3];
    for (int d = 0; d < 3; d++)
        u[d] = b[d] - a[d], w[d] = c[d] - a[d];
    n[0] = u[1] * w[2] - u[2] * w[1];
    n[1] = u[2] * w[0] - u[0] * w[2];
    n[2] = u[0] * w[1] - u[1] * w[0];
    const double *x = p[iv];
    double vol6 = 0;
    for (int d = 0; d < 3; d++)
        vol6 += n[d] * (x[d] - a[d]);
    /* vol6 = 6 V up to the sign of the face order; the sign of vol6 fixes
     * it, since the tet is positive */
    double s = 0, sum[3] = {0, 0, 0};
    for (int k = 0; k < 4; k++) {
        if (k == iv)
            continue;
        double e[3];
        for (int d = 0; d < 3; d++)
            e[d] = x[d] - p[k][d], sum[d] += e[d];
    }
    for (int i = 0; i < 4; i++)
        for (int j = i + 1; j < 4; j++) {
            double e[3];
            for (int d = 0; d < 3; d++)
                e[d] = p[j][d] - p[i][d];
            s += vt_metric_dot(mm, e);
        }
    double ms[3] = {mm[0] * sum[0] + mm[1] * sum[1] + mm[2] * sum[2],
                    mm[1] * sum[0] + mm[3] * sum[1] + mm[4] * sum[2],
                    mm[2] * sum[0] + mm[4] * sum[1] + mm[5] * sum[2]};
    for (int d = 0; d < 3; d++)
        g[d] = q * ((2.0 / 3.0) * n[d] / vol6 - 2.0 * ms[d] / s);
    return q;
}

/* The shortest vector of the convex hull of the k vectors gs (Gilbert's
 * iteration: a few dozen steps are plenty for the handful of active tets). */
static void min_norm_hull(const double (*gs)[3], int k, double out[3])
{
    memcpy(out, gs[0], sizeof(double[3]));
    for (int it = 0; it < 32 && k > 1; it++) {
        int best = 0;
        double bd = INFINITY;
        for (int i = 0; i < k; i++) {
            double d = out[0] * gs[i][0] + out[1] * gs[i][1] + out[2] * gs[i][2];
            if (d < bd)
                bd = d, best = i;
        }
        double diff[3], dd = 0, od = 0;
        for (int d = 0; d < 3; d++) {
            diff[d] = gs[best][d] - out[d];
            dd += diff[d] * diff[d];
            od += out[d] * diff[d];
        }
        if (!(dd > 0) || od >= -1e-15 * dd)
            break;
        double t = fmin(1.0, -od / dd);
        for (int d = 0; d < 3; d++)
            out[d] += t * diff[d];
    }
}

/* The worst quality of the ball with v where it is, every tet valid, or
 * -1; qs (n entries) receives each tet's quality when not NULL. */
static double ball_min(const struct vt_mesh *m, const vt_idx *ball, int n, double floor,
                       double *qs)
{
    double qmin = INFINITY;
    for (int i = 0; i < n; i++) {
        const vt_idx *tv = &m->tv[4 * ball[i]];
        if (!vt_mesh_tet_valid_pts(&m->xyz[3 * tv[0]], &m->xyz[3 * tv[1]],
                                   &m->xyz[3 * tv[2]], &m->xyz[3 * tv[3]]))
            return -1;
        double q = vt_remesh_tet_quality(m, ball[i]);
        if (q <= floor)
            return q;
        qs[i] = q;
        qmin = fmin(qmin, q);
    }
    return qmin;
}

/* How many edges from v to the other vertices of its ball are in the band
 * [1/sqrt2, sqrt2] of the statistics (each edge counted once): from the
 * length cache when v is where the cache measured it (cached), else
 * integrated afresh. */
static int ball_in_band(struct vt_remesh *r, vt_idx v, int n, bool cached)
{
    const struct vt_mesh *m = r->m;
    vt_idx seen[3 * VT_CAVITY_MAX];
    int ns = 0, in = 0;
    for (int i = 0; i < n; i++) {
        const vt_idx *tv = &m->tv[4 * r->scratch.ball[i]];
        for (int k = 0; k < 4; k++) {
            vt_idx w = tv[k];
            bool dup = w == v;
            for (int j = 0; j < ns && !dup; j++)
                dup = seen[j] == w;
            if (dup || ns == 3 * VT_CAVITY_MAX)
                continue;
            seen[ns++] = w;
            double len = cached ? vt_remesh_length(r, v, w)
                                : vt_length_accel_length(&r->acc, &m->xyz[3 * v],
                                                         &m->xyz[3 * w], NULL);
            in += vt_metric_in_band(len);
        }
    }
    return in;
}

/* Whether v, moved from x0 to where it is, has fewer edges in the band
 * than it had (only asked of a move the quality accepts). */
static bool band_lost(struct vt_remesh *r, vt_idx v, int n, const double x0[3])
{
    double *xv = &r->m->xyz[3 * v], xn[3];
    memcpy(xn, xv, sizeof xn);
    memcpy(xv, x0, sizeof xn); /* where the cache measured v's edges */
    int before = ball_in_band(r, v, n, true);
    memcpy(xv, xn, sizeof xn);
    return ball_in_band(r, v, n, false) < before;
}

bool vt_op_smooth(struct vt_remesh *r, vt_idx v)
{
    struct vt_mesh *m = r->m;
    if (vt_mesh_vclass(m, v) == VT_CORNER)
        return false;
    int n = vt_remesh_ball(r, v);
    if (n <= 0 || n > VT_CAVITY_MAX)
        return false;
    double *xv = &m->xyz[3 * v], *mv = &m->met[6 * v];
    double x0[3], m0[6];
    float val0 = m->val[v];
    memcpy(x0, xv, sizeof x0);
    memcpy(m0, mv, sizeof m0);
    double *qs = r->scratch.plan[1].q, *qt = r->scratch.plan[0].q; /* scratch */
    double qstart = INFINITY;
    for (int i = 0; i < n; i++)
        qstart = fmin(qstart, qs[i] = vt_remesh_tet_q(r, r->scratch.ball[i]));
    double qcur = qstart;
    uint8_t fixed = m->vbnd[v];
    double tol = vt_mesh_plane_tol(m);
    for (int step = 0; step < VT_SMOOTH_STEPS; step++) {
        double gs[VT_CAVITY_MAX][3];
        int k = 0;
        for (int i = 0; i < n; i++) {
            if (qs[i] > qcur + VT_SMOOTH_ACTIVE)
                continue;
            quality_gradient(m, r->scratch.ball[i], v, gs[k]);
            for (int d = 0; d < 3; d++)
                if ((fixed >> (2 * d)) & 3u)
                    gs[k][d] = 0;
            k++;
        }
        double g[3];
        min_norm_hull((const double(*)[3])gs, k, g);
        double gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
        double gm = sqrt(vt_metric_dot(mv, g));
        if (!(gg > 0) || !(gm > 0))
            break;
        /* first-order: a step alpha g raises the active qualities by about
         * alpha |g|^2; aim at half the room to a regular tet, capped
         * in metric distance */
        double alpha = fmin(0.5 * (1.0 - qcur) / gg, VT_SMOOTH_REACH / gm);
        double xs[3];
        memcpy(xs, xv, sizeof xs);
        double ms[6];
        memcpy(ms, mv, sizeof ms);
        float vs = m->val[v];
        bool moved = false;
        for (int h = 0; h < VT_SMOOTH_HALVINGS; h++, alpha *= 0.5) {
            for (int d = 0; d < 3; d++)
                xv[d] = xs[d] + alpha * g[d];
            if (vt_mesh_box_planes(m, xv, tol) != m->vbnd[v])
                continue;
            vt_remesh_sample_vertex(r, v);
            double q = ball_min(m, r->scratch.ball, n, qcur + VT_SMOOTH_GAIN, qt);
            if (q > qcur + VT_SMOOTH_GAIN) {
                qcur = q;
                memcpy(qs, qt, (size_t)n * sizeof *qs);
                moved = true;
                break;
            }
        }
        if (!moved) {
            memcpy(xv, xs, sizeof xs);
            memcpy(mv, ms, sizeof ms);
            m->val[v] = vs;
            break;
        }
    }
    if (!(qcur > qstart + VT_SMOOTH_GAIN) || (r->shape_band && band_lost(r, v, n, x0))) {
        memcpy(xv, x0, sizeof x0);
        memcpy(mv, m0, sizeof m0);
        m->val[v] = val0;
        return false;
    }
    vt_remesh_moved_vertex(r, v, n, qs);
    return true;
}
