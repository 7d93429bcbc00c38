/* The slab phases of the bulk passes of the adaptation loop (on a mesh or
 * a candidate list of at least p->bulk_min items): the part of a
 * coarsening pass, a move sweep or a swap sweep that runs on the threads,
 * in z-slabs of the box whose workers never meet (see slabs.c).  Each
 * takes the remesh context of the run, its cancel flag (may be NULL) and
 * the pass's candidates, does what it can inside the slabs, and marks the
 * rest for the caller's sequential pass, which then goes through the
 * candidates in its own order.  The mesh afterwards, the order of its
 * free slots, the counters and the swap clock are the same for any
 * thread count.
 */
#ifndef VT_SLABS_H
#define VT_SLABS_H

#include <stdatomic.h>
#include <stdint.h>

#include "candidates.h"
#include "remesh.h"
#include "status.h"

/* Slabs of the box across z: VT_SLABS on a mesh of at least
 * VT_SLABS_FINE_NV vertex slots, half as many on a smaller one (a vertex
 * moves in a slab only when its ball fits in the slab's box: in the second
 * pass of the UGAWG polar-2 loop, 10,000 to 33,000 vertices, 58% of the
 * moves did at 8 slabs, 99% at 4); at most half of them run at once. */
#define VT_SLABS 8
#define VT_SLABS_FINE_NV 262144

/* Items between two reads of the cancel flag, in the slabs and in the
 * sequential passes around them. */
#define VT_CANCEL_EVERY 512

/* The slab part of a bulk coarsening pass over the edges c[0..n) (sorted
 * for processing): a candidate belongs to the slab of its first end when
 * its other end lies in that slab's box; the slabs collapse their
 * candidates in order (vt_op_collapse_in), and a candidate of no slab, or
 * whose rewrite would write beyond the box, gets later[i] = 1 (later
 * zeroed by the caller).  *done and r's collapse counter grow by the
 * collapses done.  VT_ECANCELLED when the flag was seen. */
enum vt_status vt_slabs_coarsen(struct vt_remesh *r, const atomic_int *cancel,
                                const struct vt_edge_item *c, int64_t n, uint8_t *later,
                                int64_t *done);

/* The slab part of a bulk move sweep.  On entry inslab[v] (nv entries) is
 * nonzero for the vertices the sweep moves; a vertex of slab s moves in
 * the slab when every tet of its ball lies in the slab's box at the start
 * of the sweep, and on return inslab[v] is 1 for exactly those (the
 * sequential rest skips them), 0 otherwise.  The metric displacements of
 * the slab moves are added to *sum in slab order, their count to *n. */
enum vt_status vt_slabs_move(struct vt_remesh *r, const atomic_int *cancel,
                             uint8_t *inslab, double *sum, int64_t *n);

/* The slab part of a bulk swap sweep over the tets c[0..nc) (below thr,
 * sorted worst first; vt_op_swap_tet_in).  A candidate tet belongs to the
 * slab of its first vertex when it lies in that slab's box; one that has
 * left the box by its turn, or whose swap would write beyond it or need
 * more slots than the slab was given, gets later[i] = 1 (later zeroed by
 * the caller).  With r->record_created, the tets the slabs created are
 * appended to r->created, slab by slab. */
enum vt_status vt_slabs_swap(struct vt_remesh *r, const atomic_int *cancel,
                             const struct vt_tet_item *c, int64_t nc, double thr,
                             uint8_t *later, int64_t *done);

#endif
