/* The background fields of the adaptation stages (see background.c): the
 * image metric field of a stage, a metric carried by the vertices of a
 * mesh resampled onto a regular grid, and the Hessian of the image fitted
 * on a mesh's vertices (metric_source "mesh"). */
#ifndef VT_BACKGROUND_H
#define VT_BACKGROUND_H

#include "mesh.h"
#include "metric.h"
#include "params.h"
#include "status.h"
#include "volume.h"

struct vt_background {
    struct vt_volume *vol;         /* the grid (intensities interpolated too) */
    struct vt_metric_field *field; /* metric on that grid */
};

/* The grid of at most n_max points along the longest side of a box of
 * sides hi (mm) that vt_background_from_mesh resamples onto: n points a
 * side, spacing sp, isotropic but for the rounding of each side.
 * VT_EINVAL for an empty box or n_max < 2. */
enum vt_status vt_background_grid(const double hi[3], int n_max, int n[3], double sp[3]);

/* The n_max of vt_background_fit_mesh on vol: its largest dimension. */
int vt_background_fit_n_max(const struct vt_volume *vol);

/* Resamples the vertex metrics (and intensities) of m onto a grid of at
 * most n_max points along the longest box side, covering m's box, on
 * `threads` threads (the grid does not depend on their number).  Fails
 * with VT_EINVALIDMESH when the tets do not cover the box. */
enum vt_status vt_background_from_mesh(const struct vt_mesh *m, int n_max, int threads,
                                       struct vt_background *out, struct vt_error *err);

/* Frees what vt_background_from_mesh made; NULL and zeroed structs accepted. */
void vt_background_cleanup(struct vt_background *bg);

/* The image metric field of stage s of the job p (vt_params_metric), on
 * p->threads threads. */
enum vt_status vt_background_stage_field(const struct vt_volume *vol,
                                         const struct vt_params *p, int s,
                                         struct vt_metric_field **field,
                                         struct vt_error *err);

/* The background of a later stage with metric_source "mesh" (the paper's
 * section 2.3): the Hessian fitted on the current mesh's vertices, the
 * stage's metric from it at every vertex, resampled on a grid as fine as
 * the volume's.  Vertices where no quadratic can be fitted get the
 * coarsest metric, 1/hmax^2 I. */
enum vt_status vt_background_fit_mesh(struct vt_mesh *m, const struct vt_volume *vol,
                                      const struct vt_metric_params *mp, int threads,
                                      struct vt_background *bg, struct vt_error *err);

#endif
