/* Evaluation of a mesh the way the paper judges it (DESIGN.md section 8):
 * the volume of the tets inside a reference (analytic sphere or a label
 * mask), the volume kept by an intensity threshold, and the Hausdorff
 * distances between the kept region's boundary and the reference surface.
 */
#ifndef VT_EVAL_H
#define VT_EVAL_H

#include <stdbool.h>
#include <stdint.h>

#include "mesh.h"
#include "status.h"
#include "volume.h"

/* A reference region: an analytic sphere, or the voxels of a mask volume
 * with a given label (label < 0: any non-zero voxel), with the transform
 * from mesh coordinates to the mask's image frame. */
struct vt_region {
    bool is_sphere;
    double c[3], r;               /* sphere, mesh coordinates */
    const struct vt_volume *mask; /* mask; voxel (i,j,k) centre at i*dx, ... */
    double to_mask[3][4];         /* mesh coordinates -> mask image frame */
    int label;
};

/* Whether point x (mesh coordinates) is inside the region: distance to the
 * centre <= r, or the nearest mask voxel carries the label. */
bool vt_region_inside(const struct vt_region *reg, const double x[3]);

/* Volume of the region: 4/3 pi r^3, or the voxel count times the voxel
 * volume. */
double vt_region_volume(const struct vt_region *reg);

/* Sum of the volumes of the live tets whose four vertices are inside; the
 * count of those tets goes to *count when not NULL. */
double vt_eval_inside_volume(const struct vt_mesh *m, const struct vt_region *reg,
                             int64_t *count);

/* Marks the tets kept by an intensity threshold: all four vertex
 * intensities >= frac * (the largest vertex intensity), as ParaView's
 * Threshold keeps a cell whose points all pass.  keep has m->nt entries;
 * returns the kept volume and the count in *count. */
double vt_eval_threshold(const struct vt_mesh *m, double frac, uint8_t *keep,
                         int64_t *count);

#endif
