/* The four adaptation operators and what they share (paper section 2.2,
 * DESIGN.md section 5, ADAPTATION-NOTES.md).
 *
 * Every operator has the same shape: gather a cavity (the ball of a vertex
 * or the shell of an edge), build the candidate replacement tets, check
 * each is valid (positive volume above VT_VOLUME_RTOL) and good enough in
 * the metric, then hand old and new tets to vt_cavity_apply(), which
 * rewires the adjacency locally.  The background metric field is the only
 * source of metric and intensity for new or moved vertices.
 *
 * A remesh context holds the mesh, the background, the parameters and the
 * scratch buffers, so operators allocate nothing in steady state.  It is
 * used by one thread at a time.
 */
#ifndef VT_REMESH_H
#define VT_REMESH_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "cavity.h"
#include "edgelength.h"
#include "mesh.h"
#include "metric.h"
#include "params.h"
#include "volume.h"

/* The collapse acceptance floor: a collapse may not leave a tet of quality
 * below min(VT_COLLAPSE_QFLOOR, worst quality it replaces). */
#define VT_COLLAPSE_QFLOOR 0.05

/* A remembered integrated length: edge (a < b), and the move counts of its
 * ends when it was measured. */
struct vt_len_slot {
    vt_idx a, b;
    uint32_t va, vb;
    double len;
};

/* Slots of the length cache: about twice the edges of the mesh, between
 * these powers of two.  The cap keeps the table (3 MiB) near the caches: on
 * a dual-grid start most lookups miss, and a table as large as that mesh
 * made each of them a trip to memory. */
#define VT_LSLOTS_MIN_LOG2 12
#define VT_LSLOTS_MAX_LOG2 17

/* What a remesh context remembers between operations, each entry exactly
 * what a fresh evaluation would give (see each field). */
struct vt_remesh_caches {
    uint32_t *vstamp;  /* per vertex: pass in which it was last touched */
    uint8_t *vmoved;   /* per vertex: moved since vt_remesh_clear_moved() */
    uint32_t *vver;    /* per vertex: accepted moves since the last compaction */
    vt_idx vstamp_cap; /* entries of vstamp, vmoved and vver */

    /* Integrated lengths already computed, direct-mapped by edge; a slot
     * holds while the move counts of both ends are those it recorded (the
     * field is fixed for the remesher's life and a length depends on the
     * two positions only, so a hit is exactly a fresh evaluation). */
    struct vt_len_slot *lslot;
    size_t lslot_mask;

    /* What vt_op_swap_tet() knows to fail (with the context's clock, which
     * counts the changes: every vt_cavity_apply and accepted move).
     * vchange (per vertex, like vstamp) holds the last change that
     * rewrote a tet holding the vertex or moved the vertex or a
     * neighbour; tswapfail (per tet slot, like tq) one past the clock at
     * which every swap of the tet was tried and failed, 0 if none.  A
     * swap's outcome depends only on tets holding an edge or a face of the
     * tet and on their vertices, and any change to those stamps a vertex
     * of the tet, so while no vertex of the tet has changed since, trying
     * again fails again. */
    uint32_t *vchange;
    uint32_t *tswapfail;

    /* per tet slot: its metric quality (vt_remesh_tet_quality) while the
     * cache is on (tq != NULL, after vt_remesh_refresh_qualities): every
     * tet vt_cavity_apply writes and the ball of every accepted move are
     * measured again, so it always equals a fresh evaluation */
    double *tq;
    /* per tet slot, beside tq: its non-conformity once a report measured
     * it, -1 while not (every write of tq resets it), so a report only
     * measures the tets changed since the last one */
    double *tnc;
    vt_idx tq_cap;
};

/* Switches and counters for tests only; production runs leave them off. */
struct vt_remesh_testing {
    /* swap_memo_check tries the swaps the memo knows to fail anyway and
     * counts in swap_memo_wrong the ones that succeed (of swap_memo_known
     * known failures) */
    bool swap_memo_check;
    int64_t swap_memo_known, swap_memo_wrong;
    /* collapses through the general vt_cavity_apply, to compare
     * vt_cavity_apply_collapse against it */
    bool collapse_general;
    /* when nonzero (an even number up to VT_SLABS), the slab count of every
     * slab phase instead of the one the mesh's size gives (slabs.h) */
    int slabs;
};

/* Buffers of one operation at a time, per context (a worker has its own). */
struct vt_remesh_scratch {
    /* visit marks for ball walks and neighbour sets (generation counters) */
    uint32_t *tmark, *vmark;
    vt_idx tmark_cap, vmark_cap;
    uint32_t tgen, vgen;

    vt_idx *ball, *ball2, *shell;
    int ball_cap, ball2_cap, shell_cap;
    struct vt_face_slot *fslot; /* VT_FSLOTS entries */
    /* The fixed arrays come last: they need no clearing (see
     * VT_REMESH_CLEARED). */
    struct vt_cavity_plan plan[2];
    struct vt_cavity_face faces[4 * VT_CAVITY_MAX];
    vt_idx newkeys[3 * 4 * VT_CAVITY_MAX]; /* face keys of the new tets, 3 per face */
    vt_idx newadj[4 * VT_CAVITY_MAX];
};

/* A remesh context: the mesh, its background and parameters, the state of
 * the run (pass, clock, counters, worker limits), and its caches,
 * test switches and scratch. */
struct vt_remesh {
    struct vt_mesh *m;
    const struct vt_metric_field *field;
    const struct vt_volume *vol; /* intensity background; may be NULL */
    const struct vt_params *p;
    struct vt_length_accel acc; /* integrated lengths against field */

    uint32_t pass;  /* current pass id for stamps */
    uint32_t clock; /* changes so far (swap memo, see caches) */

    /* when record_created is set, vt_cavity_apply appends the new tets */
    bool record_created;
    vt_idx *created;
    int64_t ncreated, created_cap;

    /* Set by the shape phase (vt_optimise_run): its swaps and smoothing
     * moves keep the fit of the lengths (see optimise.h). */
    bool shape_band;

    /* counters over the whole run */
    int64_t n_split, n_collapse, n_swap, n_move;

    /* A worker (vt_remesh_worker_init) never grows the mesh: a rewrite
     * that needs more slots than its free list holds is not done.  Nor is
     * one that would write a tet with a vertex outside [box_lo, box_hi]
     * when the box is set (vt_op_swap_tet_in).  Either sets deferred. */
    bool worker, deferred;
    const double *box_lo, *box_hi;

    struct vt_remesh_caches cache;
    struct vt_remesh_testing test;
    struct vt_remesh_scratch scratch;
};

/* The leading part of struct vt_remesh that a new context clears (the
 * scratch's fixed arrays are not). */
#define VT_REMESH_CLEARED offsetof(struct vt_remesh, scratch.plan)

enum vt_status vt_remesh_init(struct vt_remesh *r, struct vt_mesh *m,
                              const struct vt_metric_field *field,
                              const struct vt_volume *vol, const struct vt_params *p);
void vt_remesh_cleanup(struct vt_remesh *r);

/* Makes sure vstamp and vmoved cover every vertex (after vertices were
 * added). */
enum vt_status vt_remesh_sync(struct vt_remesh *r);

/* Whether v moved since the last vt_remesh_clear_moved() (vertices are
 * renumbered only by vt_remesh_compact(), which keeps the flags, and an
 * accepted move is the only change of a position, so an edge whose ends
 * did not move keeps its length). */
static inline bool vt_remesh_moved(const struct vt_remesh *r, vt_idx v)
{
    return v >= r->cache.vstamp_cap || r->cache.vmoved[v];
}
void vt_remesh_clear_moved(struct vt_remesh *r);

/* Removes the dead vertices and tets (vt_mesh_compact()), keeping each
 * live vertex's touched and moved flags and each live tet's cached
 * quality; *vmap (may be NULL) receives the old-to-new vertex map,
 * increasing on the live vertices, to free. */
enum vt_status vt_remesh_compact(struct vt_remesh *r, vt_idx **vmap);

/* Stamps v with the current clock (swap memo). */
static inline void vt_remesh_changed(struct vt_remesh *r, vt_idx v)
{
    if (v < r->cache.vstamp_cap)
        r->cache.vchange[v] = r->clock;
}

/* Marks v touched in the current pass. */
static inline void vt_remesh_touch(struct vt_remesh *r, vt_idx v)
{
    if (v < r->cache.vstamp_cap)
        r->cache.vstamp[v] = r->pass;
}

/* Starts a new pass: every vertex becomes untouched. */
void vt_remesh_new_pass(struct vt_remesh *r);

static inline bool vt_remesh_touched(const struct vt_remesh *r, vt_idx v)
{
    return v < r->cache.vstamp_cap && r->cache.vstamp[v] == r->pass;
}

/* The ball of v (tets incident to v) into r->scratch.ball; returns the count or -1
 * on allocation failure.  O(ball) thanks to the tet marks. */
int vt_remesh_ball(struct vt_remesh *r, vt_idx v);

/* vt_remesh_ball, calling visit(ctx, t) on each tet as the walk finds it
 * (the order of r->scratch.ball); a false return stops the walk, and the count is
 * then -2. */
int vt_remesh_ball_visit(struct vt_remesh *r, vt_idx v, bool (*visit)(void *, vt_idx),
                         void *ctx);

/* Starts a new tet-mark generation covering every tet slot (r->scratch.tmark[t]
 * == r->scratch.tgen then marks t). */
enum vt_status vt_remesh_tmark_begin(struct vt_remesh *r);

/* Starts a new vertex-mark generation; vt_remesh_vmark() then returns
 * whether v was already marked in it, and marks it. */
enum vt_status vt_remesh_vmark_begin(struct vt_remesh *r);
static inline bool vt_remesh_vmark(struct vt_remesh *r, vt_idx v)
{
    if (r->scratch.vmark[v] == r->scratch.vgen)
        return true;
    r->scratch.vmark[v] = r->scratch.vgen;
    return false;
}

/* Samples metric and intensity of vertex v from the background. */
void vt_remesh_sample_vertex(struct vt_remesh *r, vt_idx v);

/* Metric quality of tet (a,b,c,d) with the mean of its vertex metrics. */
double vt_remesh_quality(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx c, vt_idx d);
static inline double vt_remesh_tet_quality(const struct vt_mesh *m, vt_idx t)
{
    const vt_idx *v = &m->tv[4 * t];
    return vt_remesh_quality(m, v[0], v[1], v[2], v[3]);
}

/* Makes the per-tet caches (quality, non-conformity, swap failures)
 * cover n tet slots. */
enum vt_status vt_remesh_cover_tets(struct vt_remesh *r, vt_idx n);

/* Measures every live tet into the quality cache and keeps it on; again
 * whenever the vertex metrics were resampled wholesale. */
enum vt_status vt_remesh_refresh_qualities(struct vt_remesh *r);

/* The cached quality of live tet t (the cache must be on). */
static inline double vt_remesh_tet_q(const struct vt_remesh *r, vt_idx t)
{
    return r->cache.tq[t];
}

/* Metric length of edge ab, integrated along the edge against the field
 * (the same for ba), from the length cache when it holds it.  A worker has
 * no cache: one would live for a single slab phase, in which an edge is
 * measured about once (on the dual grid 2 lookups in 10,000 hit). */
double vt_remesh_length(struct vt_remesh *r, vt_idx a, vt_idx b);

/* The cached length of edge ab, if the cache holds it. */
bool vt_remesh_length_cached(const struct vt_remesh *r, vt_idx a, vt_idx b, double *len);

/* Records the integrated length of edge ab (computed elsewhere). */
void vt_remesh_length_store(struct vt_remesh *r, vt_idx a, vt_idx b, double len);

/* Sizes the length cache for a mesh of ne edges (a larger cache starts
 * empty). */
enum vt_status vt_remesh_length_cache_fit(struct vt_remesh *r, int64_t ne);

/* --- operators; each returns true when it changed the mesh --- */

/* Splits edge ab at the point where its metric length is halved.  The new
 * vertex lies on the box planes common to a and b.  With split_fan, when
 * that point is within coarsen_len of a vertex c of the shell, the shell
 * becomes c's fan instead (an edge removal, counted as a swap), if its
 * tets are valid, keep the collapses' quality floor and create no edge
 * longer than the split length: what the split and the collapse of its
 * new vertex into c would leave, in one rewrite. */
bool vt_op_split(struct vt_remesh *r, vt_idx a, vt_idx b);

/* Collapses edge ab, merging a into b or b into a (the better valid one),
 * subject to the classes, validity, the quality floor and no created edge
 * longer than the split length (vt_params_split_len). */
bool vt_op_collapse(struct vt_remesh *r, vt_idx a, vt_idx b);

/* vt_op_collapse for concurrent use on disjoint regions: the same
 * decision, but when the rewrite would write a tet with a vertex outside
 * the box [lo, hi] nothing is done and -1 is returned (else 1 done, 0
 * refused).  Several workers (vt_remesh_worker_init) may run it at once on
 * one mesh when each has its own box, the boxes are disjoint, and each
 * edge ab has both ends in its worker's core, a region whose distance to
 * every other worker's box is positive: a plan reads the balls of a and b
 * (tets holding a core vertex, which no other worker writes), positions
 * and the background (fixed while no vertex moves), and a rewrite writes
 * only tets whose vertices lie in the worker's box. */
int vt_op_collapse_in(struct vt_remesh *r, vt_idx a, vt_idx b, const double lo[3],
                      const double hi[3]);

/* A worker for vt_op_collapse_in and vt_op_swap_tet_in: it shares r's mesh
 * arrays and caches (but no length cache) and has its own scratch and marks, and a
 * free list of its own in *wm, a copy of r's mesh header whose list starts
 * empty.  A worker never grows the mesh: a collapse frees more tets than
 * it writes, and its new tets take the slots it just freed; a swap that
 * needs more slots than the list holds (the caller may fill it with
 * vt_remesh_take_slots) is deferred.  The caller hands the slots left on a
 * worker's list back to r's mesh (wm->free_head, free_tail, nt_free) and adds its
 * counters and clock. */
enum vt_status vt_remesh_worker_init(struct vt_remesh *w, struct vt_mesh *wm,
                                     const struct vt_remesh *r);
void vt_remesh_worker_cleanup(struct vt_remesh *w);

/* Takes the first n slots of r's free list (all of them when it holds
 * fewer) for a worker's own list: *head and *tail receive its ends (linked
 * through tadj, like the mesh's own); returns the number taken. */
vt_idx vt_remesh_take_slots(struct vt_remesh *r, vt_idx n, vt_idx *head, vt_idx *tail);

/* Edge removal: replaces the shell of ab (closed with 3..7 tets, or a fan
 * of 2..6 tets on a box face) by the best triangulation of its ring, if that
 * raises the worst quality.  t0 is a tet holding ab, or VT_NONE to find one. */
bool vt_op_edge_swap(struct vt_remesh *r, vt_idx t0, vt_idx a, vt_idx b);

/* 2-3 face swap of interior face f of tet t, if it raises the worst quality. */
bool vt_op_face_swap(struct vt_remesh *r, vt_idx t, int f);

/* The first swap of live tet t that pays: an edge removal of each of its
 * six edges, then a 2-3 swap of each face; false at once when the same
 * tries failed before and nothing around t has changed since (see clock).
 * Needs the quality cache. */
bool vt_op_swap_tet(struct vt_remesh *r, vt_idx t);

/* vt_op_swap_tet for concurrent use on disjoint regions, like
 * vt_op_collapse_in: when the first swap that pays would write a tet with
 * a vertex outside the box, or needs a slot the worker's free list lacks,
 * nothing is done, no failure is recorded and -1 is returned (else 1
 * done, 0 none pays).  Several workers may run it at once on one mesh
 * when the boxes are disjoint and each tet t has its four vertices in its
 * worker's core, a region whose distance to every other worker's box is
 * positive: the tries read t, the shells of its edges and its face
 * neighbours (all hold a core vertex, which no other worker writes) and
 * positions and the background (fixed while no vertex moves), and a
 * rewrite writes only tets whose vertices lie in the worker's box. */
int vt_op_swap_tet_in(struct vt_remesh *r, vt_idx t, const double lo[3],
                      const double hi[3]);

/* Moves v toward the metric centroid of its neighbours (relaxation p->
 * relaxation), keeping it on its planes; accepted when the ball stays
 * valid and its worst quality does not drop.  *disp receives the metric
 * displacement done (0 when refused). */
bool vt_op_move(struct vt_remesh *r, vt_idx v, double *disp);

/* Records an accepted move of v whose ball (n tets, in r->ball) now has
 * the qualities qs (NULL: measured here): the quality cache, the swap
 * memo's stamps, the move count and v's moved flag. */
void vt_remesh_moved_vertex(struct vt_remesh *r, vt_idx v, int n, const double *qs);

#endif
