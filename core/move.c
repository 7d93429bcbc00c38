/* Vertex move (paper Fig. 3a): geometric smoothing in the metric.
 *
 * The target of v is the average, over its neighbours j, of the point on
 * the ray from x_j through x_v at unit metric distance from x_j:
 * x_j + (x_v - x_j) / l_j.  When every edge has metric length 1 the vertex
 * stays put; a long edge pulls v toward j and a short one pushes it away,
 * which is the metric centroid of the paper.  The step is scaled by the
 * relaxation factor, projected onto the vertex's box planes (face vertices
 * slide in their face, box-edge vertices along their edge, corners stay),
 * then halved until the ball is valid and its worst quality has not
 * dropped.  The metric and intensity of v are resampled from the
 * background at every trial position.
 */
#include "remesh.h"

#include <math.h>
#include <string.h>

#define VT_MOVE_TRIES 3
#define VT_MOVE_MAX 0.5

/* Whether the ball, with v at its trial position, is valid with worst
 * quality at least qold; each tet's quality goes to qs[i] when qs is not
 * NULL.  Tet `first` (the worst before, the likeliest to fail) is checked
 * first, and the check stops at the first tet that fails, so qs is
 * complete only when the answer is yes. */
static bool ball_holds(const struct vt_mesh *m, const vt_idx *ball, int n, int first,
                       double qold, double *qs)
{
    for (int j = 0; j < n; j++) {
        int i = j == 0 ? first : j == first ? 0 : j;
        const vt_idx *tv = &m->tv[4 * ball[i]];
        if (!vt_mesh_tet_valid_pts(&m->xyz[3 * tv[0]], &m->xyz[3 * tv[1]],
                                   &m->xyz[3 * tv[2]], &m->xyz[3 * tv[3]]))
            return false;
        double qi = vt_remesh_tet_quality(m, ball[i]);
        if (qi < qold)
            return false;
        if (qs)
            qs[i] = qi;
    }
    return true;
}

void vt_remesh_moved_vertex(struct vt_remesh *r, vt_idx v, int n, const double *qs)
{
    struct vt_mesh *m = r->m;
    r->n_move++;
    r->clock++;
    for (int i = 0; i < n; i++) {
        r->cache.tq[r->scratch.ball[i]] =
            qs ? qs[i] : vt_remesh_tet_quality(m, r->scratch.ball[i]);
        r->cache.tnc[r->scratch.ball[i]] = -1;
        for (int k = 0; k < 4; k++)
            vt_remesh_changed(r, m->tv[4 * r->scratch.ball[i] + k]);
    }
    if (v < r->cache.vstamp_cap) {
        r->cache.vmoved[v] = 1;
        r->cache.vver[v]++; /* its cached lengths no longer hold */
    }
}

bool vt_op_move(struct vt_remesh *r, vt_idx v, double *disp)
{
    struct vt_mesh *m = r->m;
    *disp = 0;
    if (vt_mesh_vclass(m, v) == VT_CORNER)
        return false;
    int n = vt_remesh_ball(r, v);
    if (n <= 0 || vt_remesh_vmark_begin(r) != VT_OK)
        return false;
    double *xv = &m->xyz[3 * v], *mv = &m->met[6 * v];
    double target[3] = {0, 0, 0};
    int count = 0;
    vt_remesh_vmark(r, v);
    for (int i = 0; i < n; i++)
        for (int k = 0; k < 4; k++) {
            vt_idx j = m->tv[4 * r->scratch.ball[i] + k];
            if (vt_remesh_vmark(r, j))
                continue; /* v itself, or a neighbour already counted */
            const double *xj = &m->xyz[3 * j];
            double l = vt_metric_length_endpoints(mv, &m->met[6 * j], xv, xj);
            if (!(l > 0))
                return false;
            for (int d = 0; d < 3; d++)
                target[d] += xj[d] + (xv[d] - xj[d]) / l;
            count++;
        }
    double step[3], x0[3], m0[6];
    float val0 = m->val[v];
    for (int d = 0; d < 3; d++) {
        bool fixed = (m->vbnd[v] >> (2 * d)) & 3u;
        step[d] = fixed ? 0.0 : r->p->relaxation * (target[d] / count - xv[d]);
    }
    memcpy(x0, xv, sizeof x0);
    memcpy(m0, mv, sizeof m0);
    double full = sqrt(vt_metric_dot(m0, step));
    if (!(full > 1e-6))
        return false;
    double qold = INFINITY;
    int worst = 0;
    for (int i = 0; i < n; i++) {
        double q = vt_remesh_tet_q(r, r->scratch.ball[i]);
        if (q < qold)
            qold = q, worst = i;
    }
    /* At most VT_MOVE_MAX target sizes of v's own metric per move: a vertex
     * in a thin boundary band, whose metric is large, may slide along the
     * band but is not thrown out of it in one step. */
    double s = full > VT_MOVE_MAX ? VT_MOVE_MAX / full : 1.0;
    double *qs = n <= VT_CAVITY_MAX ? r->scratch.plan[1].q : NULL; /* scratch */
    for (int tr = 0; tr < VT_MOVE_TRIES; tr++, s *= 0.5) {
        for (int d = 0; d < 3; d++)
            xv[d] = x0[d] + s * step[d];
        if (vt_mesh_box_planes(m, xv, vt_mesh_plane_tol(m)) != m->vbnd[v])
            continue; /* would touch a plane it is not on */
        vt_remesh_sample_vertex(r, v);
        if (ball_holds(m, r->scratch.ball, n, worst, qold, qs)) {
            *disp = s * full;
            vt_remesh_moved_vertex(r, v, n, qs);
            return true;
        }
    }
    memcpy(xv, x0, sizeof x0);
    memcpy(mv, m0, sizeof m0);
    m->val[v] = val0;
    return false;
}
