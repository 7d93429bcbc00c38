/* Edge split (paper Fig. 3c): the refinement operator.
 *
 * The new vertex goes where the integrated metric length of the edge is
 * halved (not the Euclidean midpoint: across a thin boundary band the two
 * differ a lot), kept away from the ends by VT_SPLIT_TMIN so that no sliver
 * is born.  It lies on the box planes common to both ends, so the box
 * boundary is preserved exactly.  Each tet of the shell becomes two, both
 * with the orientation of their parent.
 *
 * With split_fan, a new vertex that would lie within coarsen_len of a
 * vertex c of the shell is not made: the next coarsening would merge it
 * into c (its nearest neighbour: the halves of ab are longer than
 * coarsen_len under split_guard), and the split followed by that collapse
 * is the fan of c over the ring of ab, an edge removal.  So the shell
 * becomes c's fan at once, under the collapse's rules: valid tets, the
 * quality floor VT_COLLAPSE_QFLOOR, no new edge longer than the split
 * length.  In the second pass of the UGAWG polar-2 loop, 78% of the
 * vertices its second refinement made were merged away by the coarsening
 * that followed.
 */
#include "remesh.h"

#include <math.h>
#include <string.h>

#define VT_SPLIT_TMIN 0.1

/* The vertex of the shell of ab (n tets in r->scratch.shell) nearest to p
 * in metric length, and that length. */
static vt_idx nearest_ring_vertex(struct vt_remesh *r, vt_idx a, vt_idx b, int n,
                                  const double p[3], double *len)
{
    const struct vt_mesh *m = r->m;
    vt_idx best = VT_NONE;
    *len = INFINITY;
    for (int i = 0; i < n; i++) {
        const vt_idx *tv = &m->tv[4 * r->scratch.shell[i]];
        for (int k = 0; k < 4; k++) {
            if (tv[k] == a || tv[k] == b || tv[k] == best)
                continue;
            double l = vt_length_accel_length(&r->acc, p, &m->xyz[3 * tv[k]], NULL);
            if (l < *len) {
                *len = l;
                best = tv[k];
            }
        }
    }
    return best;
}

/* The two halves of each tet of the shell of ab (n tets in
 * r->scratch.shell) that does not hold x: x for a, then x for b, into
 * newtv in shell order.  Returns their count, or -1 when one is not
 * valid. */
static int halves(const struct vt_remesh *r, vt_idx a, vt_idx b, vt_idx x, int n,
                  vt_idx *newtv)
{
    const struct vt_mesh *m = r->m;
    int nnew = 0;
    for (int i = 0; i < n; i++) {
        const vt_idx *tv = &m->tv[4 * r->scratch.shell[i]];
        if (tv[0] == x || tv[1] == x || tv[2] == x || tv[3] == x)
            continue;
        for (int h = 0; h < 2; h++) {
            vt_idx *q = &newtv[4 * nnew++];
            for (int k = 0; k < 4; k++)
                q[k] = tv[k] == (h ? b : a) ? x : tv[k];
            if (!vt_mesh_tet_valid_pts(&m->xyz[3 * q[0]], &m->xyz[3 * q[1]],
                                       &m->xyz[3 * q[2]], &m->xyz[3 * q[3]]))
                return -1;
        }
    }
    return nnew;
}

/* The shell of ab (n tets) re-made as the fan of its vertex c: a tet
 * holding c dies, any other becomes its two halves with c. */
static bool fan(struct vt_remesh *r, vt_idx a, vt_idx b, vt_idx c, int n)
{
    struct vt_mesh *m = r->m;
    if (m->vbnd[a] & m->vbnd[b] & ~m->vbnd[c])
        return false; /* the merged vertex would leave its box planes */
    struct vt_cavity_plan *pl = &r->scratch.plan[0];
    pl->nold = n;
    memcpy(pl->old, r->scratch.shell, (size_t)n * sizeof *pl->old);
    if ((pl->nnew = halves(r, a, b, c, n, pl->newtv)) <= 0)
        return false;
    double qold = INFINITY, qnew = INFINITY;
    for (int i = 0; i < n; i++)
        qold = fmin(qold, vt_remesh_tet_q(r, pl->old[i]));
    for (int i = 0; i < pl->nnew; i++) {
        const vt_idx *q = &pl->newtv[4 * i];
        pl->q[i] = vt_remesh_quality(m, q[0], q[1], q[2], q[3]);
        qnew = fmin(qnew, pl->q[i]);
    }
    if (qnew < VT_COLLAPSE_QFLOOR && qnew < qold)
        return false;
    /* the edges from c to the ring (those that exist already are cached) */
    double split_len = vt_params_split_len(r->p);
    for (int i = 0; i < 4 * pl->nnew; i++) {
        vt_idx x = pl->newtv[i];
        if (x != a && x != b && x != c && vt_remesh_length(r, c, x) > split_len)
            return false;
    }
    if (vt_cavity_apply(r, pl->old, pl->nold, pl->newtv, pl->nnew, pl->q) != VT_OK)
        return false;
    r->n_swap++;
    return true;
}

bool vt_op_split(struct vt_remesh *r, vt_idx a, vt_idx b)
{
    struct vt_mesh *m = r->m;
    bool open;
    int n = vt_mesh_shell(m, a, b, &r->scratch.shell, &r->scratch.shell_cap, &open);
    if (n <= 0 || n > VT_CAVITY_MAX / 2)
        return false;
    double t = 0.5;
    vt_length_accel_length(&r->acc, &m->xyz[3 * a], &m->xyz[3 * b], &t);
    t = fmin(fmax(t, VT_SPLIT_TMIN), 1.0 - VT_SPLIT_TMIN);
    double p[3];
    uint8_t common = m->vbnd[a] & m->vbnd[b];
    for (int d = 0; d < 3; d++)
        p[d] = m->xyz[3 * a + d] + t * (m->xyz[3 * b + d] - m->xyz[3 * a + d]);
    if (r->p->split_fan) {
        double len;
        vt_idx c = nearest_ring_vertex(r, a, b, n, p, &len);
        if (c != VT_NONE && len < r->p->coarsen_len && fan(r, a, b, c, n))
            return true;
    }
    vt_idx w;
    if (vt_mesh_add_vertex(m, p, NULL, 0.0f, &w) != VT_OK)
        return false;
    if (m->vbnd[w] != common || vt_remesh_sync(r) != VT_OK) {
        /* The point fell within rounding of a plane its edge is not on. */
        m->vflag[w] |= VT_VDEAD;
        return false;
    }
    vt_remesh_sample_vertex(r, w);
    vt_idx newtv[4 * VT_CAVITY_MAX];
    if (halves(r, a, b, w, n, newtv) != 2 * n) {
        m->vflag[w] |= VT_VDEAD;
        return false;
    }
    vt_idx old[VT_CAVITY_MAX];
    memcpy(old, r->scratch.shell, (size_t)n * sizeof *old);
    if (vt_cavity_apply(r, old, n, newtv, 2 * n, NULL) != VT_OK) {
        m->vflag[w] |= VT_VDEAD;
        return false;
    }
    r->n_split++;
    return true;
}
