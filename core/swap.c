/* Swaps (paper Fig. 3b): topological smoothing in the metric.
 *
 * Edge removal: the shell of edge ab is n tets around a ring r0..r(k-1).
 * Any triangulation of the ring polygon, each triangle joined to a and to
 * b, fills the same region without ab: 3->2, 4->4, 5->6, 6->8, 7->10.  A
 * small dynamic programme over the polygon's diagonals picks the
 * triangulation whose worst tet is best (1, 2, 5, 14, 42 candidates for
 * k = 3..7, searched in O(k^3)).  On a box face the shell is a fan: its
 * ring is open, the closing side r(k-1) r0 lies in the face, and the same
 * programme gives the 2-2 (and 3-4, ...) boundary flips.
 *
 * Face swap 2-3: two tets sharing face xyz become three around the edge
 * joining their apexes, when that edge pierces the face.
 *
 * Both are applied only when the worst quality strictly improves, and in
 * the shape phase only when they keep the fit of the lengths (optimise.h).
 */
#include "remesh.h"

#include <math.h>
#include <string.h>

#define VT_SWAP_MAX_RING 8
#define VT_SWAP_GAIN 1e-6

static double quality_or_invalid(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx c,
                                 vt_idx d)
{
    if (!vt_mesh_tet_valid_pts(&m->xyz[3 * a], &m->xyz[3 * b], &m->xyz[3 * c],
                               &m->xyz[3 * d]))
        return -1.0;
    return vt_remesh_quality(m, a, b, c, d);
}

/* The vertex of tet t that is none of a, b, x, y (x, y may be VT_NONE). */
static vt_idx other_vertex(const struct vt_mesh *m, vt_idx t, vt_idx a, vt_idx b,
                           vt_idx x, vt_idx y)
{
    for (int i = 0; i < 4; i++) {
        vt_idx v = m->tv[4 * t + i];
        if (v != a && v != b && v != x && v != y)
            return v;
    }
    return VT_NONE;
}

/* The vertex shared by tets s and t besides a and b. */
static vt_idx common_vertex(const struct vt_mesh *m, vt_idx s, vt_idx t, vt_idx a,
                            vt_idx b)
{
    for (int i = 0; i < 4; i++) {
        vt_idx v = m->tv[4 * s + i];
        if (v == a || v == b)
            continue;
        for (int j = 0; j < 4; j++)
            if (m->tv[4 * t + j] == v)
                return v;
    }
    return VT_NONE;
}

struct ring_dp {
    int k;
    double best[VT_SWAP_MAX_RING][VT_SWAP_MAX_RING];
    int pick[VT_SWAP_MAX_RING][VT_SWAP_MAX_RING];
};

/* Worst quality of the two tets a triangle (i j l) of the ring makes, or
 * any value <= floor when it is not above floor. */
static double tri_score(const struct vt_mesh *m, const vt_idx *ring, vt_idx a, vt_idx b,
                        int i, int j, int l, double floor)
{
    double q1 = quality_or_invalid(m, ring[i], ring[j], ring[l], b);
    if (q1 <= 0)
        return -1.0;
    if (q1 <= floor)
        return q1;
    double q2 = quality_or_invalid(m, ring[i], ring[l], ring[j], a);
    return fmin(q1, q2);
}

/* The best worst-quality triangulation of every sub-polygon i..j.  Only
 * triangulations above thr matter (the swap needs to beat it): a value at
 * or below thr may stand for any other such value, and a split point that
 * cannot beat the best so far or thr is not scored, which leaves the pick
 * of every cell above thr exactly as a full search makes it. */
static void solve_ring(const struct vt_mesh *m, const vt_idx *ring, vt_idx a, vt_idx b,
                       double thr, struct ring_dp *dp)
{
    int k = dp->k;
    for (int i = 0; i + 1 < k; i++)
        dp->best[i][i + 1] = INFINITY;
    for (int len = 2; len < k; len++)
        for (int i = 0; i + len < k; i++) {
            int j = i + len;
            dp->best[i][j] = -1.0;
            dp->pick[i][j] = -1;
            for (int l = i + 1; l < j; l++) {
                double sub = fmin(dp->best[i][l], dp->best[l][j]);
                double floor = fmax(dp->best[i][j], thr);
                if (sub <= floor)
                    continue;
                double s = fmin(sub, tri_score(m, ring, a, b, i, l, j, floor));
                if (s > dp->best[i][j]) {
                    dp->best[i][j] = s;
                    dp->pick[i][j] = l;
                }
            }
        }
}

static int emit(const struct ring_dp *dp, const vt_idx *ring, vt_idx a, vt_idx b, int i,
                int j, vt_idx *out, int n)
{
    if (j - i < 2)
        return n;
    int l = dp->pick[i][j];
    vt_idx *q = &out[4 * n];
    q[0] = ring[i], q[1] = ring[l], q[2] = ring[j], q[3] = b;
    q[4] = ring[i], q[5] = ring[j], q[6] = ring[l], q[7] = a;
    n += 2;
    n = emit(dp, ring, a, b, i, l, out, n);
    return emit(dp, ring, a, b, l, j, out, n);
}

/* The in-band and out-of-band counts of the ring diagonals the
 * triangulation i..j creates (the root side too when open: the closing
 * side in the box face is new). */
static void diagonal_band(struct vt_remesh *r, const struct ring_dp *dp,
                          const vt_idx *ring, int i, int j, bool root_new, int *in,
                          int *out)
{
    if (j - i < 2)
        return;
    if (root_new) {
        double len = vt_remesh_length(r, ring[i], ring[j]);
        *in += vt_metric_in_band(len);
        *out += !vt_metric_in_band(len);
    }
    int l = dp->pick[i][j];
    diagonal_band(r, dp, ring, i, l, true, in, out);
    diagonal_band(r, dp, ring, l, j, true, in, out);
}

bool vt_op_edge_swap(struct vt_remesh *r, vt_idx t0, vt_idx a, vt_idx b)
{
    struct vt_mesh *m = r->m;
    uint8_t common = m->vbnd[a] & m->vbnd[b];
    if (__builtin_popcount(common) >= 2)
        return false; /* an edge of the box itself */
    bool open;
    int n = t0 != VT_NONE
                ? vt_mesh_shell_at(m, t0, a, b, &r->scratch.shell, &r->scratch.shell_cap,
                                   &open)
                : vt_mesh_shell(m, a, b, &r->scratch.shell, &r->scratch.shell_cap, &open);
    if (n <= 0)
        return false;
    if (open ? (!common || n < 2 || n > 6) : (n < 3 || n > 7))
        return false;
    vt_idx ring[VT_SWAP_MAX_RING];
    int k = 0;
    const vt_idx *s = r->scratch.shell;
    if (open) {
        vt_idx c01 = common_vertex(m, s[0], s[1], a, b);
        ring[k++] = other_vertex(m, s[0], a, b, c01, VT_NONE);
        for (int i = 0; i + 1 < n; i++)
            ring[k++] = common_vertex(m, s[i], s[i + 1], a, b);
        vt_idx cl = common_vertex(m, s[n - 2], s[n - 1], a, b);
        ring[k++] = other_vertex(m, s[n - 1], a, b, cl, VT_NONE);
        /* the closing side must lie in the box face of ab */
        if (!(common & m->vbnd[ring[0]] & m->vbnd[ring[k - 1]]))
            return false;
    } else {
        for (int i = 0; i < n; i++)
            ring[k++] = common_vertex(m, s[i], s[(i + 1) % n], a, b);
    }
    for (int i = 0; i < k; i++)
        if (ring[i] == VT_NONE)
            return false;
    /* Orient the ring so that (a, b, r_i, r_i+1) is positive. */
    if (vt_tet_volume_pts(&m->xyz[3 * a], &m->xyz[3 * b], &m->xyz[3 * ring[0]],
                          &m->xyz[3 * ring[1]]) < 0) {
        vt_idx x = a;
        a = b;
        b = x;
    }
    double qold = INFINITY;
    for (int i = 0; i < n; i++)
        qold = fmin(qold, vt_remesh_tet_q(r, s[i]));
    struct ring_dp dp;
    dp.k = k;
    solve_ring(m, ring, a, b, qold + VT_SWAP_GAIN, &dp);
    if (!(dp.best[0][k - 1] > qold + VT_SWAP_GAIN))
        return false;
    if (r->shape_band) {
        /* ab goes, the diagonals come: neither fewer edges in the band nor
         * more outside it */
        bool ab_in = vt_metric_in_band(vt_remesh_length(r, a, b));
        int in = 0, out = 0;
        diagonal_band(r, &dp, ring, 0, k - 1, open, &in, &out);
        if (in < (int)ab_in || out > (int)!ab_in)
            return false;
    }
    struct vt_cavity_plan *pl = &r->scratch.plan[0];
    pl->nold = n;
    memcpy(pl->old, s, (size_t)n * sizeof *s);
    pl->nnew = emit(&dp, ring, a, b, 0, k - 1, pl->newtv, 0);
    if (vt_cavity_apply(r, pl->old, pl->nold, pl->newtv, pl->nnew, NULL) != VT_OK)
        return false;
    r->n_swap++;
    return true;
}

bool vt_op_face_swap(struct vt_remesh *r, vt_idx t, int f)
{
    struct vt_mesh *m = r->m;
    vt_idx adj = m->tadj[4 * t + f];
    if (adj == VT_NONE)
        return false;
    vt_idx u = adj / 4;
    vt_idx d = m->tv[4 * t + f], e = m->tv[adj];
    vt_idx x = m->tv[4 * t + VT_FACE[f][0]], y = m->tv[4 * t + VT_FACE[f][1]],
           z = m->tv[4 * t + VT_FACE[f][2]];
    double qold = fmin(vt_remesh_tet_q(r, t), vt_remesh_tet_q(r, u));
    vt_idx tri[3][2] = {{x, y}, {y, z}, {z, x}};
    /* (p, q, d, e) has the same sign for the three sides exactly when de
     * pierces the face; take the orientation that makes it positive. */
    double s0 =
        vt_tet_volume_pts(&m->xyz[3 * x], &m->xyz[3 * y], &m->xyz[3 * d], &m->xyz[3 * e]);
    bool flip = s0 < 0;
    struct vt_cavity_plan *pl = &r->scratch.plan[0];
    /* each new tet must beat the old worst: the first that does not ends it */
    for (int i = 0; i < 3; i++) {
        vt_idx *q = &pl->newtv[4 * i];
        q[0] = tri[i][flip], q[1] = tri[i][!flip], q[2] = d, q[3] = e;
        double qi = quality_or_invalid(m, q[0], q[1], q[2], q[3]);
        if (!(qi > 0 && qi > qold + VT_SWAP_GAIN))
            return false;
        pl->q[i] = qi;
    }
    /* the new edge de must be in the band in the shape phase */
    if (r->shape_band && !vt_metric_in_band(vt_remesh_length(r, d, e)))
        return false;
    pl->nold = 2;
    pl->old[0] = t;
    pl->old[1] = u;
    pl->nnew = 3;
    if (vt_cavity_apply(r, pl->old, 2, pl->newtv, 3, pl->q) != VT_OK)
        return false;
    r->n_swap++;
    return true;
}

/* Whether every swap of t was tried and failed with the tets around it as
 * they are (see struct vt_remesh). */
static bool known_to_fail(const struct vt_remesh *r, vt_idx t)
{
    uint32_t when = r->cache.tswapfail[t];
    if (when == 0)
        return false;
    for (int k = 0; k < 4; k++) {
        vt_idx v = r->m->tv[4 * t + k];
        if (v >= r->cache.vstamp_cap || r->cache.vchange[v] >= when)
            return false;
    }
    return true;
}

bool vt_op_swap_tet(struct vt_remesh *r, vt_idx t)
{
    static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    struct vt_mesh *m = r->m;
    bool known = known_to_fail(r, t);
    r->test.swap_memo_known += known;
    if (known && !r->test.swap_memo_check)
        return false;
    bool ok = false;
    for (int e = 0; e < 6 && !ok && !r->deferred; e++)
        ok = vt_op_edge_swap(r, t, m->tv[4 * t + E[e][0]], m->tv[4 * t + E[e][1]]);
    for (int f = 0; f < 4 && !ok && !r->deferred; f++)
        ok = vt_op_face_swap(r, t, f);
    if (ok)
        r->test.swap_memo_wrong += known;
    else if (!r->deferred)
        r->cache.tswapfail[t] = r->clock + 1;
    return ok;
}

int vt_op_swap_tet_in(struct vt_remesh *r, vt_idx t, const double lo[3],
                      const double hi[3])
{
    r->box_lo = lo;
    r->box_hi = hi;
    r->deferred = false;
    bool ok = vt_op_swap_tet(r, t);
    r->box_lo = r->box_hi = NULL;
    return r->deferred ? -1 : ok;
}
