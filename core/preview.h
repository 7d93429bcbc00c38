/* Previews: the paper's Figure 10, a cut of the mesh drawn over the image
 * slice, as PNG (cairo). */
#ifndef VT_PREVIEW_H
#define VT_PREVIEW_H

#include "mesh.h"
#include "status.h"
#include "volume.h"

enum vt_preview_colour { VT_PREVIEW_PLAIN = 0, VT_PREVIEW_QUALITY, VT_PREVIEW_NONCONF };

struct vt_preview_opts {
    int axis;                  /* 0 = x (sagittal), 1 = y (coronal), 2 = z (axial) */
    double at;                 /* plane position as a fraction of the box along axis */
    int width_px;              /* image width; height follows the aspect (0: 1024) */
    int colour;                /* enum vt_preview_colour: fill the cut polygons */
    const double *cell_values; /* per tet, for colour != PLAIN (NULL: computed) */
};

/* Draws the volume slice through the plane (grey, bilinear) with the
 * polygons where the plane cuts each tet outlined over it, and writes the
 * PNG to path (atomically).  Mesh and volume share the image frame. */
enum vt_status vt_preview_write(const char *path, const struct vt_mesh *m,
                                const struct vt_volume *vol,
                                const struct vt_preview_opts *opts, struct vt_error *err);

#endif
