/* Integrated metric edge lengths against the background field, fast.
 *
 * Integrating an edge against the field (paper Eq. 8) samples it about
 * once per voxel, so a long edge in the far field, where the metric is the
 * same everywhere (1/hmax^2 I in an image's flat regions), costs dozens of
 * trilinear lookups for a constant.  The accelerator marks every grid cell
 * whose 8 corner metrics are bitwise equal ("constant") and stores, per
 * cell, its chessboard distance in cells to the nearest non-constant cell
 * (capped at 255).  A walk along the edge then crosses a constant region in
 * one step (the metric there is exactly the corner value, so the length of
 * that stretch is exact), and samples once per voxel only where the metric
 * varies.  Constant stretches are exact; elsewhere the samples sit one step
 * apart from where the stretch ended, so the result agrees with the
 * per-voxel integration (vt_metric_length_field) to its discretisation
 * error, not to rounding.
 *
 * A field that allows it (walk_cells > 1: a metric resampled from a mesh's
 * vertices, smooth at the scale of the grid) is sampled up to walk_cells
 * cells apart: a stride is kept when the point lengths at its two ends
 * differ by at most VT_WALK_TOL, where the geometric mean that measures a
 * piece is accurate; otherwise the piece is measured one cell long.
 *
 * Build once per field (O(cells), two raster passes); queries are
 * read-only and may run on several threads.
 */
#ifndef VT_EDGELENGTH_H
#define VT_EDGELENGTH_H

#include <stdint.h>

#include "metric.h"
#include "status.h"

struct vt_length_accel {
    const struct vt_metric_field *f;
    int c[3];      /* cells per axis: n - 1 (at least 1) */
    double h[3];   /* spacing */
    double step;   /* sampling step where the metric varies: min spacing */
    int stride;    /* steps of a stride where the metric is smooth (>= 1) */
    uint8_t *dist; /* per cell: distance to the nearest non-constant cell */
};

enum vt_status vt_length_accel_init(struct vt_length_accel *a,
                                    const struct vt_metric_field *f);
void vt_length_accel_cleanup(struct vt_length_accel *a);

/* Metric length of segment pq integrated against the field; t_half (if
 * not NULL) receives the parameter in [0,1] at which half of it is reached.
 * The walk starts from the lexicographically smaller end, so qp gives the
 * same length (and 1 - t_half). */
double vt_length_accel_length(const struct vt_length_accel *a, const double p[3],
                              const double q[3], double *t_half);

#endif
