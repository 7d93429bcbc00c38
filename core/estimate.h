/* The size of a job before it runs (ADAPTATION-NOTES.md, "The target: a
 * unit mesh"): the tet count of the final mesh, predicted from the metric
 * complexity of each stage, and the peak memory of the run, so that a
 * server can refuse a job that will not fit; and the TELM that gives a
 * wanted tet count (target_tets).  Everything follows from the volume's
 * Hessian spectrum (spectrum.h), not from the voxels: a few milliseconds
 * for any volume once the spectrum is known.  adapt.h includes this header.
 */
#ifndef VT_ESTIMATE_H
#define VT_ESTIMATE_H

#include "params.h"
#include "spectrum.h"
#include "status.h"
#include "volume.h"

/* Tets of an adapted mesh per tet of a unit mesh of its metric (the
 * complexity C / (sqrt(2) / 12); isotropic, the complexity at the sizes
 * the mesh resolves, vt_spectrum_resolved): adapted meshes hold more, as
 * their edges are shorter than 1 on average and the clamped far field is
 * meshed at the coarse start's spacing.  Measured over TELM on the
 * sphere and the trunk phantoms (tests/bench/budget.py); the stated error
 * of the prediction is VT_ESTIMATE_REL_ERROR.  Isotropic: the median of
 * 15 runs (sphere, trunk and noisy trunk from 5,000 to 200,000 tets),
 * which ranged from 0.91 to 1.32 of the prediction, where the complexity
 * alone (0.93 a unit tet) ranged from 0.25 to 1.31. */
#define VT_TETS_PER_UNIT_ANISO 1.6
#define VT_TETS_PER_UNIT_ISO 1.63
#define VT_ESTIMATE_REL_ERROR 0.2

/* Up-front estimate of a job's size. */
struct vt_estimate {
    double telm;          /* TELM of the last stage (solved for target_tets) */
    double complexity;    /* C of the last stage, integral of sqrt(det M) */
    double resolved;      /* isotropic: C at the sizes a mesh resolves (else 0) */
    double expected_tets; /* of the final mesh */
    double expected_nv;
    double largest_tets; /* the largest mesh of the run: the initial one, or an
                            adapted one (of any stage) with a phase's overshoot */
    double peak_bytes;   /* volume + metric field + the largest mesh, with margin */
};

/* The tet count the final mesh of p is predicted to have (from the last
 * stage's metric; p resolved). */
double vt_estimate_tets(const struct vt_spectrum *sp, const struct vt_params *p);

/* Estimates the job p (validated and resolved against the spectrum's
 * grid; target_tets solved first, see vt_estimate_solve) without running
 * it.  VT_EPARAM with a message for a bad parameter. */
enum vt_status vt_estimate_job(const struct vt_spectrum *sp, const struct vt_params *p,
                               struct vt_estimate *out, struct vt_error *err);

/* For p->target_tets > 0: scales the TELM of every stage (telm, or each of
 * stages, by one factor) so that the predicted final count is
 * target_tets, by regula falsi on log TELM over [0.2, 1000] (the count falls
 * with TELM; the clamps and the stretch limit make it flatten, so the
 * nearest reachable count is taken when the target is out of reach).  p
 * must be valid; its automatic sizes are resolved as the solved TELM
 * leaves them.  Does nothing when target_tets is 0. */
void vt_estimate_solve(const struct vt_spectrum *sp, struct vt_params *p);

/* The job p as the server stores it at creation: its TELM solved for
 * target_tets (vt_estimate_solve), then the automatic sizes resolved on the
 * spectrum's grid.  A run with a target solves again from what it is given
 * (for its corrections too), and the solve lands up to VT_SOLVE_TOL away
 * from another start, which is another mesh; so `voxtet mesh` settles its
 * parameters here as well before vt_adapt_run, and a target_tets run in the
 * CLI and the same job on the server mesh from the same parameters.  p must
 * be valid. */
void vt_estimate_settle(const struct vt_spectrum *sp, struct vt_params *p);

/* Estimates a job on vol by computing its Hessian spectrum first (the
 * cost of a job's metric step: about a second for 9 million voxels). */
enum vt_status vt_adapt_estimate(const struct vt_volume *vol, const struct vt_params *p,
                                 struct vt_estimate *out, struct vt_error *err);

#endif
