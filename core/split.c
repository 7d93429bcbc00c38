/* Edge split (paper Fig. 3c): the refinement operator.
 *
 * The new vertex goes where the integrated metric length of the edge is
 * halved (not the Euclidean midpoint: across a thin boundary band the two
 * differ a lot), kept away from the ends by VT_SPLIT_TMIN so that no sliver
 * is born.  It lies on the box planes common to both ends, so the box
 * boundary is preserved exactly.  Each tet of the shell becomes two, both
 * with the orientation of their parent.
 */
#include "remesh.h"

#include <math.h>
#include <string.h>

#define VT_SPLIT_TMIN 0.1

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
    for (int i = 0; i < n; i++) {
        const vt_idx *tv = &m->tv[4 * r->scratch.shell[i]];
        for (int h = 0; h < 2; h++) {
            vt_idx *q = &newtv[4 * (2 * i + h)];
            for (int k = 0; k < 4; k++)
                q[k] = tv[k] == (h ? b : a) ? w : tv[k];
            if (!vt_mesh_tet_valid_pts(&m->xyz[3 * q[0]], &m->xyz[3 * q[1]],
                                       &m->xyz[3 * q[2]], &m->xyz[3 * q[3]])) {
                m->vflag[w] |= VT_VDEAD;
                return false;
            }
        }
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
