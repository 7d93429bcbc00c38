/* Metric-based adaptation: the paper's Algorithm 1 in 3D (DESIGN.md
 * section 5).  The statistics clients poll (section 6) are in stats.h,
 * which this header includes.
 *
 * vt_adapt_run() takes a volume and parameters and returns the adapted
 * mesh, calling a progress hook after every phase and honouring a cancel
 * flag between batches of operations.
 */
#ifndef VT_ADAPT_H
#define VT_ADAPT_H

#include <stdatomic.h>
#include <stdint.h>

#include "estimate.h"
#include "mesh.h"
#include "metric.h"
#include "params.h"
#include "stats.h"
#include "status.h"
#include "volume.h"

/* Called after each phase; may be NULL.  The stats are only valid during
 * the call. */
typedef void (*vt_progress_fn)(const struct vt_stats *st, void *user);

struct vt_adapt_hooks {
    vt_progress_fn progress;
    void *user;
    atomic_int *cancel; /* when non-NULL and set, the run stops with VT_ECANCELLED */
    /* when non-NULL, the volume's Hessian spectrum (used for target_tets
     * when its rings match the job's; computed otherwise) */
    const struct vt_spectrum *spectrum;
};

/* Runs the whole job: metric field, initial mesh, every stage; for a job
 * naming target_tets, the TELM solved on the volume's spectrum first
 * (vt_estimate_solve) and, when the count misses the target by more than
 * 5%, the last stage again, from the mesh it started from, at the TELM
 * corrected by the measured ratio (and up to twice more, from the last two
 * counts measured, if that one misses too).  An anisotropic attempt that
 * a correction can follow stops as soon as its count is steady and a
 * certain miss, before its shape phase.  On success
 * *out receives a compacted mesh whose vertices carry intensity and metric
 * sampled from the background, and *final (if not NULL) the last stats.
 * p is validated and resolved first (VT_EPARAM on a bad value). */
enum vt_status vt_adapt_run(const struct vt_volume *vol, const struct vt_params *p,
                            const struct vt_adapt_hooks *hooks, struct vt_mesh **out,
                            struct vt_stats *final, struct vt_error *err);

/* Adapts mesh m in place to a given background (metric field, and vol for
 * intensities, which may be NULL): one stage of Algorithm 1 with the loop
 * parameters of p (its metric parameters are not used: the metric is
 * given).  On success m is compacted and checked. */
enum vt_status vt_adapt_mesh(struct vt_mesh *m, const struct vt_metric_field *field,
                             const struct vt_volume *vol, const struct vt_params *p,
                             const struct vt_adapt_hooks *hooks, struct vt_stats *final,
                             struct vt_error *err);

#endif
