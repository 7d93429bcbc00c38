/* Shape optimisation: the last phase of an adaptation stage, on the worst
 * tets by their quality in the metric (ADAPTATION-NOTES.md, "Shape, once
 * the lengths are right"; Klingner and Shewchuk 2007 for the schedule,
 * Freitag and Ollivier-Gooch 1997 for the smoothing).
 *
 * Once the lengths are in band, the tets that spoil a finite-element solve
 * and the paper's non-conformity (Eq. 9) are the few worst ones.  The
 * phase works on them until no operator helps:
 *   - edge removal over the shell of each of their edges (n -> 2n-4, the
 *     best triangulation of the ring) and 2-3 face swaps (vt_op_swap_tet);
 *   - smoothing of their vertices that raises the ball's worst quality
 *     (vt_op_smooth), not only the move toward the metric centroid;
 *   - collapses of their edges accepted only when the tets left beat the
 *     worst they replace (vt_op_collapse_improve): slivers whose swaps
 *     and moves all fail disappear this way.
 * Every operator only ever raises the worst quality of what it rewrites,
 * keeps every tet valid and every vertex on its box planes, and runs in
 * one fixed order: the result is the same for any thread count.
 *
 * The worst tet is not bought with the fit of the lengths: while the phase
 * runs (r->shape_band), a swap may leave neither fewer edges in the band
 * [1/sqrt2, sqrt2] nor more outside it (edge removal: ab against the
 * ring's new diagonals; 2-3: the new edge in band), and a smoothing move
 * may not lower the count of v's edges in the band.  Without it, on the
 * 100^3 sphere from the dual grid (TELM 5), the phase took the share in
 * band from 79.1% to 75.9%; with it, to 82.9% (worst quality 0.224 ->
 * 0.238 instead of 0.400).
 */
#ifndef VT_OPTIMISE_H
#define VT_OPTIMISE_H

#include <stdatomic.h>
#include <stdbool.h>

#include "remesh.h"

/* What the phase does. */
struct vt_optimise_opts {
    double q_bad;       /* tets under this metric quality are worked on */
    int rounds;         /* most rounds of swaps, smoothing and collapses */
    atomic_int *cancel; /* when non-NULL and set, stop with VT_ECANCELLED */
};

/* The options of job parameters p (shape_quality, shape_rounds; see
 * params.h for the defaults and the measurements behind them). */
void vt_optimise_opts_from(struct vt_optimise_opts *o, const struct vt_params *p,
                           atomic_int *cancel);

/* Runs the phase on r's mesh (the quality cache must be on).  Returns
 * VT_OK, VT_ENOMEM or VT_ECANCELLED; the mesh is valid in every case. */
enum vt_status vt_optimise_run(struct vt_remesh *r, const struct vt_optimise_opts *o);

/* Moves v to raise the worst metric quality of its ball (see smooth.c);
 * true when it moved.  Needs the quality cache. */
bool vt_op_smooth(struct vt_remesh *r, vt_idx v);

/* Collapses edge ab (a into b, else b into a) when the classes allow it,
 * every new tet is valid, no new edge is longer than the split length, and the
 * worst new tet beats the worst of the ball it replaces. */
bool vt_op_collapse_improve(struct vt_remesh *r, vt_idx a, vt_idx b);

/* vt_op_collapse with the floor keep instead of VT_COLLAPSE_QFLOOR: a new
 * tet under keep may not be worse than the worst tet replaced. */
bool vt_op_collapse_keep(struct vt_remesh *r, vt_idx a, vt_idx b, double keep);

#endif
