/* Tetrahedral mesh of a box, with adjacency (STYLE.md section 6).
 *
 * Struct of arrays.  Tets are 4 vertex ids in positive orientation and 4
 * neighbour slots; vertices carry position, metric, intensity and the set of
 * box planes they lie on.  Every adaptation operator is local: it reads a
 * ball or a shell through the adjacency and rewrites it.
 *
 * Local numbering of a tet (v0 v1 v2 v3), positively oriented:
 *
 *            v3
 *           /|\          orientation: det[v1-v0, v2-v0, v3-v0] > 0
 *          / | \         face i is the face opposite vertex i:
 *         /  |  \          face 0 = (v1 v2 v3)   face 1 = (v0 v2 v3)
 *       v0---|---v2        face 2 = (v0 v1 v3)   face 3 = (v0 v1 v2)
 *         \  |  /        tadj[4t+i] = 4*n + j when face i of t is face j of
 *          \ | /         tet n, VT_NONE on the box boundary.
 *           \|/
 *            v1
 *
 * Box planes: bit 2d is the plane x_d = 0, bit 2d+1 the plane x_d = hi[d].
 * A vertex's class is the number of bits it has: 0 interior, 1 box face,
 * 2 box edge, 3 corner.  Operators keep every vertex on all of its planes,
 * and a vertex may be merged into another only when its planes are a subset
 * of the other's: so the boundary stays exactly the box.
 *
 * Metric components: xx xy xz yy yz zz (6 doubles per vertex).
 *
 * Deleted tets have tv[4t] == VT_NONE and sit on a free list threaded
 * through tadj[4t]; deleted vertices have VT_VDEAD in vflag.
 * vt_mesh_compact() removes both.
 */
#ifndef VT_MESH_H
#define VT_MESH_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "status.h"

typedef int32_t vt_idx;
#define VT_NONE ((vt_idx)-1)

enum { VT_VDEAD = 1u << 0 };

enum vt_vclass { VT_INTERIOR = 0, VT_BOXFACE = 1, VT_BOXEDGE = 2, VT_CORNER = 3 };

struct vt_mesh {
    vt_idx nv, nv_cap; /* vertex slots in use (including dead ones) */
    vt_idx nt, nt_cap; /* tet slots in use (including free ones) */
    vt_idx nt_free;    /* number of tets on the free list */
    vt_idx free_head;  /* first free tet slot or VT_NONE */
    vt_idx free_tail;  /* last free tet slot, VT_NONE when there is none */
    double box_hi[3];  /* the box is [0, box_hi[d]] on each axis, mm */

    double *xyz;    /* 3 per vertex, mm, image frame */
    double *met;    /* 6 per vertex: xx xy xz yy yz zz */
    float *val;     /* intensity per vertex, original units */
    uint8_t *vbnd;  /* box planes of each vertex (bit mask, see above) */
    uint8_t *vflag; /* VT_VDEAD, ... */
    vt_idx *v2t;    /* one incident tet per vertex, VT_NONE when none known */

    vt_idx *tv;   /* 4 per tet, positively oriented */
    vt_idx *tadj; /* 4 per tet: 4*neighbour + face, or VT_NONE */
};

/* Face vertex triples: VT_FACE[i] are the local vertices of face i. */
extern const int VT_FACE[4][3];

/* Empty mesh of box [0,hi]; capacities are hints (0 allowed). */
enum vt_status vt_mesh_create(struct vt_mesh **out, const double box_hi[3], vt_idx nv_cap,
                              vt_idx nt_cap);
void vt_mesh_destroy(struct vt_mesh *m);
/* A copy of m (free slots and dead vertices included), sized to its use. */
enum vt_status vt_mesh_clone(const struct vt_mesh *m, struct vt_mesh **out);

/* Number of live vertices / tets. */
vt_idx vt_mesh_nv_live(const struct vt_mesh *m);
static inline vt_idx vt_mesh_nt_live(const struct vt_mesh *m)
{
    return m->nt - m->nt_free;
}

static inline bool vt_mesh_tet_live(const struct vt_mesh *m, vt_idx t)
{
    return m->tv[4 * t] != VT_NONE;
}

static inline int vt_mesh_vclass(const struct vt_mesh *m, vt_idx v)
{
    return __builtin_popcount(m->vbnd[v]);
}

/* Tolerance (mm) under which a point counts as lying on a box plane. */
double vt_mesh_plane_tol(const struct vt_mesh *m);

/* Box planes that point p lies on, with tolerance tol (mm). */
uint8_t vt_mesh_box_planes(const struct vt_mesh *m, const double p[3], double tol);

/* Appends a vertex (metric may be NULL: identity; planes computed from p).
 * Writes its id to *out. */
enum vt_status vt_mesh_add_vertex(struct vt_mesh *m, const double p[3],
                                  const double met[6], float val, vt_idx *out);

/* Adds a tet (a,b,c,d), which must be positively oriented; adjacency is not
 * touched (see vt_mesh_build_adjacency).  Reuses a free slot if any. */
enum vt_status vt_mesh_add_tet(struct vt_mesh *m, const vt_idx v[4], vt_idx *out);

/* Puts tet t on the free list (adjacency of neighbours not touched). */
void vt_mesh_free_tet(struct vt_mesh *m, vt_idx t);

/* Rebuilds tadj and v2t from tv for the whole mesh: O(nt log nt).  Fails
 * with VT_EINVALIDMESH when a face is shared by more than two tets. */
enum vt_status vt_mesh_build_adjacency(struct vt_mesh *m, struct vt_error *err);

/* Ensures capacity for nv vertices / nt tet slots. */
enum vt_status vt_mesh_reserve(struct vt_mesh *m, vt_idx nv, vt_idx nt);

/* Removes dead vertices and free tets, renumbering both.  If vmap / tmap
 * are not NULL they receive malloc'ed old-to-new maps (VT_NONE for removed
 * entries) that the caller frees. */
enum vt_status vt_mesh_compact(struct vt_mesh *m, vt_idx **vmap, vt_idx **tmap);

/* Signed volume of the tet with vertex ids v (mm^3), and of four points. */
double vt_tet_volume_pts(const double *a, const double *b, const double *c,
                         const double *d);
double vt_mesh_tet_volume(const struct vt_mesh *m, vt_idx t);

/* Validity of a tet: signed volume above VT_VOLUME_RTOL times the cube of
 * its longest edge, so that no operator ever creates an inverted or
 * degenerate tet. */
#define VT_VOLUME_RTOL 1e-12
bool vt_mesh_tet_valid_pts(const double *a, const double *b, const double *c,
                           const double *d);

/* Sum of the volumes of the live tets. */
double vt_mesh_volume(const struct vt_mesh *m);

/* The invariants: every live tet positively oriented above a relative
 * tolerance, adjacency symmetric and consistent with the shared face,
 * every face shared by at most two tets, boundary faces lying on one box
 * plane whose bit all three vertices carry, every vertex exactly on its
 * planes, total volume equal to the box volume (1e-9 relative), v2t valid.
 * Returns VT_OK or VT_EINVALIDMESH with the first violation in err. */
enum vt_status vt_mesh_check(const struct vt_mesh *m, struct vt_error *err);

/* Initial meshes (DESIGN.md section 4) of the box [0,hi] on a grid of
 * n[0] x n[1] x n[2] vertices (n[d] >= 2), each cell split into 6 Kuhn tets
 * (a conforming split: every cell uses the same main diagonal).  Metrics are
 * identity and intensities 0; the caller samples the background. */
enum vt_status vt_mesh_grid(struct vt_mesh **out, const double hi[3], const int n[3]);
/* The same grid written on up to nthreads threads. */
enum vt_status vt_mesh_grid_threads(struct vt_mesh **out, const double hi[3],
                                    const int n[3], int nthreads);

/* Ball of vertex v: the tets incident to v, found by walking the adjacency
 * from v2t[v].  *ball is a growable array (realloc'ed, *cap updated) that the
 * caller owns; returns the count or -1 on allocation failure. */
int vt_mesh_ball(const struct vt_mesh *m, vt_idx v, vt_idx **ball, int *cap);

/* Shell of edge (a,b): the tets containing both, in rotational order
 * (consecutive tets share a face containing ab).  *open is set when the
 * edge is on the boundary (the shell is a fan, first and last tet have a
 * boundary face containing ab).  Returns the count, 0 if ab is no edge, -1
 * on allocation failure. */
int vt_mesh_shell(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx **shell, int *cap,
                  bool *open);

/* vt_mesh_shell() starting from a tet t0 known to contain both a and b
 * (no ball search). */
int vt_mesh_shell_at(const struct vt_mesh *m, vt_idx t0, vt_idx a, vt_idx b,
                     vt_idx **shell, int *cap, bool *open);

/* Unique edges of the live tets as pairs (a < b), a malloc'ed array of
 * 2 * *ne ids. */
enum vt_status vt_mesh_edges(const struct vt_mesh *m, vt_idx **pairs, int64_t *ne);
/* The same, on up to nthreads threads (the same result for any count). */
enum vt_status vt_mesh_edges_threads(const struct vt_mesh *m, int nthreads,
                                     vt_idx **pairs, int64_t *ne);
/* The edges of the live tets with an end in verts[0..n) (distinct live
 * vertices), as vt_mesh_edges() orders them: its list filtered to those
 * edges, found from the balls of verts alone (on up to nthreads threads,
 * the same result for any count). */
enum vt_status vt_mesh_edges_around(const struct vt_mesh *m, const vt_idx *verts,
                                    int64_t n, int nthreads, vt_idx **pairs_out,
                                    int64_t *ne_out);

#endif
