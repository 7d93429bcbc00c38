/* Candidate lists of the adaptation passes (ADAPTATION-NOTES.md,
 * "Data that makes the operators cheap"): a pass gathers its edges with
 * their integrated lengths, or its tets with their qualities, into one
 * array, sorts it into its processing order, and works through it.  The
 * orders are total on distinct items, so every pass is deterministic and
 * the sorted array is the same whatever the sort or the thread count.
 */
#ifndef VT_CANDIDATES_H
#define VT_CANDIDATES_H

#include <stdbool.h>
#include <stdint.h>

#include "mesh.h"
#include "status.h"

/* An edge ab with its integrated metric length. */
struct vt_edge_item {
    double len;
    vt_idx a, b;
};

/* A tet with its metric quality. */
struct vt_tet_item {
    double q;
    vt_idx t;
};

/* Sorts c[0..n) in processing order on up to nthreads threads: longer
 * first (refinement, longer), shorter first (coarsening); equal lengths
 * by a, then b, ascending when longer and descending when shorter (the
 * one order reversed).  Split around pivots into up to 8 parts, each
 * merge-sorted on its own; the result is the one sorted order, whatever
 * the split.  VT_ENOMEM when the buffer cannot be had (c is then
 * unsorted). */
enum vt_status vt_edge_items_sort(struct vt_edge_item *c, int64_t n, bool longer,
                                  int nthreads);

/* Sorts c[0..n) worst first: by quality, then by tet id. */
void vt_tet_items_sort(struct vt_tet_item *c, int64_t n);

#endif
