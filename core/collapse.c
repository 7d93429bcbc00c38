/* Edge collapse (paper Fig. 3d): the coarsening operator.
 *
 * Merging a into b is allowed only when a's box planes are a subset of b's
 * (an interior vertex goes anywhere, a face vertex stays on its face, a
 * box-edge vertex on its edge, corners never move), so the boundary stays
 * the box.  The tets holding both die; the rest of a's ball gets b instead
 * of a and must be valid, keep quality at least min(VT_COLLAPSE_QFLOOR,
 * the worst replaced), and create no edge longer than the split length
 * (vt_params_split_len: else the next refinement would split it again and
 * the loop would oscillate; an edge under it is never split, so with
 * split_guard an edge of 1.3 to 1.4 may be created).
 * a onto b is tried first, then b onto a.
 */
#include "optimise.h"
#include "remesh.h"

/* How far, in target sizes of its own metric, a vertex may be merged. */
#define VT_COLLAPSE_REACH 3.0
/* How much a collapse for shape must raise the worst quality it replaces. */
#define VT_COLLAPSE_GAIN 1e-6

#include <math.h>
#include <string.h>

/* What a collapse must keep of the quality: when its worst new tet is
 * under keep, that tet must not be worse than the worst it replaces (with
 * strict, it must beat it by VT_COLLAPSE_GAIN). */
struct rule {
    double keep;
    bool strict;
};

/* The coarsening's rule: the floor VT_COLLAPSE_QFLOOR. */
static const struct rule FLOOR = {VT_COLLAPSE_QFLOOR, false};

static bool has_vertex(const vt_idx *tv, vt_idx v)
{
    return tv[0] == v || tv[1] == v || tv[2] == v || tv[3] == v;
}

/* The walk of a's ball while planning a into b: each tet goes to the old
 * ones; one holding b dies, any other becomes a new tet with b for a,
 * which must be valid.  Stops at the first invalid one or an overfull
 * cavity. */
struct gather {
    const struct vt_mesh *m;
    struct vt_cavity_plan *pl;
    vt_idx a, b;
    int nshared;
};

static bool gather_tet(void *ctx, vt_idx t)
{
    struct gather *g = ctx;
    const struct vt_mesh *m = g->m;
    struct vt_cavity_plan *pl = g->pl;
    if (pl->nold == VT_CAVITY_MAX)
        return false;
    pl->old[pl->nold++] = t;
    if (has_vertex(&m->tv[4 * t], g->b)) {
        g->nshared++;
        return true;
    }
    vt_idx *q = &pl->newtv[4 * pl->nnew++];
    for (int k = 0; k < 4; k++)
        q[k] = m->tv[4 * t + k] == g->a ? g->b : m->tv[4 * t + k];
    return vt_mesh_tet_valid_pts(&m->xyz[3 * q[0]], &m->xyz[3 * q[1]], &m->xyz[3 * q[2]],
                                 &m->xyz[3 * q[3]]);
}

/* Plans a into b under rule ru. */
static bool plan(struct vt_remesh *r, vt_idx a, vt_idx b, struct rule ru,
                 struct vt_cavity_plan *pl)
{
    struct vt_mesh *m = r->m;
    if (m->vbnd[a] & ~m->vbnd[b])
        return false;
    /* Measured in a's own metric, b must be within VT_COLLAPSE_REACH target
     * sizes: a vertex holding a thin feature (a boundary band that b, just
     * outside it, does not see) is not merged into a vertex that far from
     * it, or the coarse start could never keep what its splits found. */
    double e[3];
    for (int d = 0; d < 3; d++)
        e[d] = m->xyz[3 * b + d] - m->xyz[3 * a + d];
    if (vt_metric_dot(&m->met[6 * a], e) > VT_COLLAPSE_REACH * VT_COLLAPSE_REACH)
        return false;
    /* every new tet valid first (the usual refusal), checked as the walk
     * finds it: most refusals show within the first few tets */
    struct gather g = {m, pl, a, b, 0};
    pl->nold = pl->nnew = 0;
    int n = vt_remesh_ball_visit(r, a, gather_tet, &g);
    if (n <= 0)
        return false;
    if (g.nshared == 0)
        return false;
    /* Edges b-c created by the collapse: c a neighbour of a but not of b.
     * The neighbours of b are marked first (edges b-c to them exist
     * already), then each c is taken once.  They are checked before the
     * qualities, which is the same verdict for less work: most refusals
     * after the walk are for a long edge, found at its first integration
     * when the longest edge in b's metric goes first. */
    double split_len = vt_params_split_len(r->p);
    int nb = vt_remesh_ball(r, b);
    if (nb <= 0 || vt_remesh_vmark_begin(r) != VT_OK)
        return false;
    for (int i = 0; i < nb; i++)
        for (int k = 0; k < 4; k++)
            vt_remesh_vmark(r, m->tv[4 * r->scratch.ball[i] + k]);
    vt_idx cs[4 * VT_CAVITY_MAX];
    double est[4 * VT_CAVITY_MAX];
    int nc = 0;
    for (int i = 0; i < pl->nnew; i++)
        for (int k = 0; k < 4; k++) {
            vt_idx c = pl->newtv[4 * i + k];
            if (vt_remesh_vmark(r, c))
                continue;
            double d[3];
            for (int q = 0; q < 3; q++)
                d[q] = m->xyz[3 * c + q] - m->xyz[3 * b + q];
            /* insertion by decreasing estimate (a few dozen at most) */
            double x = vt_metric_dot(&m->met[6 * b], d);
            int j = nc++;
            for (; j > 0 && est[j - 1] < x; j--) {
                est[j] = est[j - 1];
                cs[j] = cs[j - 1];
            }
            est[j] = x;
            cs[j] = c;
        }
    for (int i = 0; i < nc; i++)
        if (vt_remesh_length(r, b, cs[i]) > split_len)
            return false;
    double qnew = INFINITY;
    for (int i = 0; i < pl->nnew; i++) {
        const vt_idx *q = &pl->newtv[4 * i];
        pl->q[i] = vt_remesh_quality(m, q[0], q[1], q[2], q[3]);
        qnew = fmin(qnew, pl->q[i]);
    }
    /* The floor: only when the new worst is below it does the old worst
     * matter (a collapse may not make a bad region worse). */
    if (qnew < ru.keep) {
        double qold = INFINITY;
        for (int i = 0; i < n; i++)
            qold = fmin(qold, vt_remesh_tet_q(r, pl->old[i]));
        if (ru.strict ? !(qnew > qold + VT_COLLAPSE_GAIN) : qnew < qold)
            return false;
    }
    pl->qmin = qnew;
    return true;
}

/* The collapse of ab; with a box, -1 when the planned rewrite would write
 * outside it (nothing done). */
static int collapse(struct vt_remesh *r, vt_idx a, vt_idx b, struct rule ru,
                    const double *lo, const double *hi)
{
    /* a onto b first, else b onto a: the first valid direction wins, which
     * halves the work of the cascades that coarsen a dual-grid start. */
    vt_idx gone = a, kept = b;
    struct vt_cavity_plan *pl = &r->scratch.plan[0];
    if (!plan(r, a, b, ru, pl)) {
        gone = b, kept = a;
        if (!plan(r, b, a, ru, pl))
            return 0;
    }
    if (lo && !vt_cavity_within(r->m, pl->old, pl->nold, lo, hi))
        return -1;
    if ((r->test.collapse_general
             ? vt_cavity_apply(r, pl->old, pl->nold, pl->newtv, pl->nnew, pl->q)
             : vt_cavity_apply_collapse(r, pl, gone, kept)) != VT_OK)
        return 0;
    r->m->vflag[gone] |= VT_VDEAD;
    r->m->v2t[gone] = VT_NONE;
    r->n_collapse++;
    return 1;
}

bool vt_op_collapse(struct vt_remesh *r, vt_idx a, vt_idx b)
{
    return collapse(r, a, b, FLOOR, NULL, NULL) == 1;
}

bool vt_op_collapse_improve(struct vt_remesh *r, vt_idx a, vt_idx b)
{
    const struct rule improve = {INFINITY, true};
    return collapse(r, a, b, improve, NULL, NULL) == 1;
}

bool vt_op_collapse_keep(struct vt_remesh *r, vt_idx a, vt_idx b, double keep)
{
    const struct rule ru = {keep, false};
    return collapse(r, a, b, ru, NULL, NULL) == 1;
}

int vt_op_collapse_in(struct vt_remesh *r, vt_idx a, vt_idx b, const double lo[3],
                      const double hi[3])
{
    return collapse(r, a, b, FLOOR, lo, hi);
}
