/* The size of a job before it runs (ADAPTATION-NOTES.md, "The target: a
 * unit mesh"): the tet count of a unit mesh of each stage's metric and the
 * peak memory of the run, so a server can refuse a job that will not fit.
 * adapt.h includes this header.
 */
#ifndef VT_ESTIMATE_H
#define VT_ESTIMATE_H

#include "params.h"
#include "status.h"
#include "volume.h"

/* Up-front estimate of a job's size. */
struct vt_estimate {
    double expected_tets; /* metric volume / volume of the unit regular tet */
    double expected_nv;
    double peak_bytes; /* volume + metric field + the largest mesh, with margin */
};

/* Estimates a job without running it: computes the metric field of every
 * stage (the cost of a job's metric step, about a second for 9 million
 * voxels) and integrates sqrt(det M) over the volume: the tet count of a
 * unit mesh, times the measured overshoot of adapted meshes (2), and the
 * peak memory of the largest mesh of the run. */
enum vt_status vt_adapt_estimate(const struct vt_volume *vol, const struct vt_params *p,
                                 struct vt_estimate *out, struct vt_error *err);

#endif
