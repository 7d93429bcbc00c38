/* Evaluation of a mesh the way the paper judges it (DESIGN.md section 8):
 * the volume of the tets inside a reference (analytic sphere or a label
 * mask), the volume kept by an intensity threshold, and the Hausdorff
 * distances between the kept region's boundary and the reference surface.
 *
 * Surfaces are triangle soups in mesh coordinates.  The kept region's
 * surface is every face between a kept and a non-kept tet plus every kept
 * face on the box boundary; the mask's surface is every voxel face between
 * a label and a non-label voxel (voxels are cells centred on the grid
 * points, so faces sit at half-voxel offsets), each quad split in two.
 *
 * Distances to a triangle surface are exact point-to-triangle distances
 * (closest point by Voronoi region of the triangle), found through a
 * uniform grid of buckets holding each triangle in every cell its bounding
 * box touches; a query visits shells of cells around the point's cell and
 * stops when no unvisited cell can be closer than the best triangle so far.
 * The distance to the analytic sphere is | |x - c| - r |, exact.
 *
 * Sampling (deterministic): the sphere is sampled by a Fibonacci lattice of
 * N points; a triangle surface by N area-weighted random points (a
 * splitmix64 stream from the seed), which give the means, plus the
 * vertices and centroid of every triangle, which only enter the maxima
 * (corners of a staircase or of a tet face are where the largest gaps sit);
 * a surface with more than N triangles contributes those of every k-th
 * triangle only, k = ceil(ntri / N), so that the cost stays about 5 N
 * queries per side.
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

/* Makes reg the mask region of label (< 0: any non-zero voxel) for a mesh
 * whose coordinates plus shift are scanner coordinates (what the mesh
 * readers report): to_mask = diag(spacing) A^-1 ([I | shift] - b), with
 * mask->affine = [A | b] mapping voxel indices to scanner mm.  mask is
 * borrowed.  VT_EINVAL for a singular affine. */
enum vt_status vt_region_set_mask(struct vt_region *reg, const struct vt_volume *mask,
                                  int label, const double shift[3], struct vt_error *err);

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

/* Like vt_eval_inside_volume, and marks the inside tets in keep (m->nt
 * entries, 1 inside, 0 otherwise) when keep is not NULL. */
double vt_eval_inside_mark(const struct vt_mesh *m, const struct vt_region *reg,
                           uint8_t *keep, int64_t *count);

/* A triangle soup: 9 doubles per triangle (a, b, c), and its bounding box. */
struct vt_surface {
    int64_t ntri, cap;
    double *tri;
    double lo[3], hi[3];
};

void vt_surface_destroy(struct vt_surface *s);

/* Total area of the triangles. */
double vt_surface_area(const struct vt_surface *s);

/* Boundary of the kept tets (keep[t] != 0 for live t): faces whose
 * neighbour is VT_NONE or not kept.  Needs the adjacency.  An empty keep
 * gives an empty surface.  VT_ENOMEM. */
enum vt_status vt_surface_from_tets(struct vt_surface **out, const struct vt_mesh *m,
                                    const uint8_t *keep, struct vt_error *err);

/* Boundary of the mask region reg (not a sphere), in mesh coordinates:
 * the voxel faces are built in the mask's image frame and mapped back by the
 * inverse of reg->to_mask.  VT_EINVAL for a sphere region or a singular
 * to_mask, VT_ENOMEM. */
enum vt_status vt_surface_from_mask(struct vt_surface **out, const struct vt_region *reg,
                                    struct vt_error *err);

/* Squared distance from p to triangle (a, b, c), exact up to rounding;
 * closest (optional) receives the closest point.  A degenerate triangle
 * (collinear or coincident vertices) is treated as its edges. */
double vt_point_triangle_dist2(const double p[3], const double a[3], const double b[3],
                               const double c[3], double closest[3]);

/* Spatial index over a surface's triangles (the surface is borrowed and
 * must outlive the index). */
struct vt_tri_index;

/* VT_EINVAL for an empty surface, VT_ENOMEM. */
enum vt_status vt_tri_index_create(struct vt_tri_index **out, const struct vt_surface *s,
                                   struct vt_error *err);
void vt_tri_index_destroy(struct vt_tri_index *ix);

/* Distance from p to the nearest triangle; *tri (optional) receives its
 * index.  Queries only read the index: concurrent queries are safe. */
double vt_tri_index_nearest(const struct vt_tri_index *ix, const double p[3],
                            int64_t *tri);

/* Hausdorff measures: one-sided means and maxima, and the symmetric ones
 * (max of the two maxima, mean over the samples of both sides). */
struct vt_hausdorff_side {
    double mean, max;
    int64_t samples; /* points that entered the mean */
};

struct vt_hausdorff {
    struct vt_hausdorff_side ref_to_mesh, mesh_to_ref, symmetric;
    double diagonal;                       /* of the reference's bounding box */
    int64_t mesh_triangles, ref_triangles; /* ref_triangles 0 for the sphere */
};

struct vt_hausdorff_opts {
    int samples;   /* N, >= 1 (the paper: 20,000) */
    uint64_t seed; /* random stream of the surface samples */
};

/* Hausdorff between surface s (mesh coordinates) and the reference
 * surface of reg.  VT_EINVAL for an empty surface or samples < 1 (or an
 * empty mask surface), VT_ENOMEM. */
enum vt_status vt_eval_hausdorff_surface(const struct vt_surface *s,
                                         const struct vt_region *reg,
                                         const struct vt_hausdorff_opts *opts,
                                         struct vt_hausdorff *out, struct vt_error *err);

/* vt_surface_from_tets(m, keep) followed by vt_eval_hausdorff_surface. */
enum vt_status vt_eval_hausdorff(const struct vt_mesh *m, const uint8_t *keep,
                                 const struct vt_region *reg,
                                 const struct vt_hausdorff_opts *opts,
                                 struct vt_hausdorff *out, struct vt_error *err);

#endif
