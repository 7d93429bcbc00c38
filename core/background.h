/* Background fields that do not come from an image: a metric carried by
 * the vertices of a mesh, resampled onto a regular grid (see background.c). */
#ifndef VT_BACKGROUND_H
#define VT_BACKGROUND_H

#include "mesh.h"
#include "metric.h"
#include "status.h"
#include "volume.h"

struct vt_background {
    struct vt_volume *vol;         /* the grid (intensities interpolated too) */
    struct vt_metric_field *field; /* metric on that grid */
};

/* Resamples the vertex metrics (and intensities) of m onto a grid of at
 * most n_max points along the longest box side, covering m's box.  Fails
 * with VT_EINVALIDMESH when the tets do not cover the box. */
enum vt_status vt_background_from_mesh(const struct vt_mesh *m, int n_max,
                                       struct vt_background *out, struct vt_error *err);

/* Frees what vt_background_from_mesh made; NULL and zeroed structs accepted. */
void vt_background_cleanup(struct vt_background *bg);

#endif
