/* Phantoms: synthetic volumes with a known answer.
 *
 * Sphere (the paper's section 3.2 case).  n^3 voxels, spacing edge/(n-1),
 * so voxel centres span [0, edge]^3; intensity 1 where the voxel centre is
 * at distance <= radius from the cube centre (edge/2, edge/2, edge/2), 0
 * elsewhere.  Defaults n = 100, edge = 3 mm, radius = 1 mm.  The test is
 * done in index space, sum((i - (n-1)/2)^2) <= (radius (n-1)/edge)^2, whose
 * left side is exact in double, so centres lying exactly on the sphere are
 * inside whenever radius (n-1)/edge is exactly representable (it is 33 for
 * the defaults).
 *
 * Trunk (an MR-like stand-in for the paper's section 3.3 data).  Image
 * frame, mm, x = i dx, y = j dy, z = k dz; with the diagonal affine +x is the
 * patient's right, +y anterior, +z superior (RAS).  Let W, H, L be the box
 * extents (n - 1) * spacing.  Every structure is the level set of a function
 * that is 1-Lipschitz in each slice (a true 2D distance or a scaled
 * ellipsoid function), which makes the labels exact by definition and lets
 * the generator find boundary voxels cheaply:
 *
 *           anterior (+y)
 *          .-"""-.  .-"""-.          breasts: ellipsoids (5 left, 6 right)
 *         /  5    \/   6   \         centred on the front of the trunk
 *     .--'  skin 1  fat 2   '--.
 *    /   .------------------.   \    trunk: 2D capsule around the segment
 *   |   |   muscle 3         |   |   (cx -/+ w, cy), radius R(z): signed
 *   |   |     ( organ 4 )    |   |   distance dt = dist((x,y), seg) - R(z)
 *    \   '------------------'   /    R(z) = R0 (1 - taper ((z-zc)/(L/2))^2)
 *     '-------------------------'
 *           posterior (-y)
 *
 *   f = min(dt, gL, gR), with gX = min(axes) (|A (p - cX)| - 1) for breast X
 *   label  0 background   f > 0
 *          1 skin         -skin < f <= 0
 *          3 muscle       dt <= -(skin + fat), outside the organ
 *          4 organ        dt <= -(skin + fat), inside the organ ellipsoid
 *          5 left breast  otherwise inside breast ellipsoid L (x < cx)
 *          6 right breast otherwise inside breast ellipsoid R (x > cx)
 *          2 fat          otherwise (the subcutaneous layer)
 *
 * Defaults (vt_phantom_trunk_defaults) scale with the box: cx = W/2,
 * cy = 0.42 H, zc = L/2, R0 = 0.25 H, w = 0.17 W, taper 0.08, skin = 2 voxel
 * widths (2 mm at 1 mm voxels), fat = 0.16 R0; breasts of semi-axes
 * (0.16 m, 0.16 m, min(0.16 m, 0.4 L)), m = min(W, H), centred at
 * (cx -/+ 0.22 W, cy + 0.85 R0, zc); organ ellipsoid centred at
 * (cx, cy - 0.1 R0, zc) with semi-axes (0.5 (w + R0), 0.45 R0, 0.4 L).
 * For the paper's 352 x 352 x 70 at 1 x 1 x 3 mm: trunk 295 x 176 mm,
 * skin 2 mm, fat 14 mm, breasts of radius 56 mm protruding 45 mm.
 * Intensities (arbitrary MR-like units): background 0, skin 950, fat 800,
 * muscle 350, organ 150, breasts 550.
 *
 * Partial volume: a voxel whose centre is farther than half its diagonal
 * (times the Lipschitz bound of the z taper) from every level set is pure;
 * the others average the tissue values of supersample^3 sub-sample points
 * of the voxel.  The label volume holds the label at each voxel centre.
 * Optional additive Gaussian noise (sigma in intensity units) comes from a
 * splitmix64 stream seeded by `seed`, drawn in voxel order: the same
 * parameters always give the same bits.
 */
#ifndef VT_PHANTOM_H
#define VT_PHANTOM_H

#include <stdbool.h>
#include <stdint.h>

#include "status.h"
#include "volume.h"

enum vt_tissue {
    VT_TISSUE_BACKGROUND = 0,
    VT_TISSUE_SKIN = 1,
    VT_TISSUE_FAT = 2,
    VT_TISSUE_MUSCLE = 3,
    VT_TISSUE_ORGAN = 4,
    VT_TISSUE_BREAST_LEFT = 5,
    VT_TISSUE_BREAST_RIGHT = 6,
    VT_TISSUE_COUNT = 7
};

struct vt_phantom_sphere_params {
    int n;            /* voxels per axis, >= 2 */
    double edge_mm;   /* cube edge: voxel centres span [0, edge] */
    double radius_mm; /* sphere radius, centred in the cube */
};

struct vt_phantom_trunk_params {
    int nx, ny, nz;
    double spacing_mm[3];
    double noise_sigma; /* std dev of additive Gaussian noise; 0: none */
    uint64_t seed;      /* noise stream */
    int supersample;    /* sub-samples per axis at boundary voxels, 1..8 */
    /* Geometry, image frame, mm (see the file comment). */
    double centre_mm[3];   /* cx, cy, zc */
    double half_length_mm; /* w: half the capsule segment, along x */
    double radius_mm;      /* R0 */
    double taper;          /* relative shrink of R at z = zc -/+ taper_half_mm */
    double taper_half_mm;  /* L/2 by default */
    double skin_mm, fat_mm;
    double breast_centre_mm[2][3]; /* [0] left (x < cx), [1] right */
    double breast_axes_mm[3];
    double organ_centre_mm[3];
    double organ_axes_mm[3];
    float value[VT_TISSUE_COUNT]; /* intensity of each tissue */
};

/* n 100, edge 3 mm, radius 1 mm. */
void vt_phantom_sphere_defaults(struct vt_phantom_sphere_params *p);

/* Whether image-frame point x (mm) is in the closed ball (distance <= r). */
bool vt_phantom_sphere_inside(const struct vt_phantom_sphere_params *p,
                              const double x[3]);

/* Makes the sphere volume (datatype 0, nifti_version 0).  VT_EPARAM with a
 * message naming the field for n < 2 or n > 4096, non-positive or
 * non-finite edge or radius; VT_ENOMEM. */
enum vt_status vt_phantom_sphere(struct vt_volume **out,
                                 const struct vt_phantom_sphere_params *p,
                                 struct vt_error *err);

/* Fills p with the defaults above for the given grid (nz may be 1), no
 * noise, seed 1, supersample 4.  spacing_mm NULL means 1 x 1 x 3 mm. */
void vt_phantom_trunk_defaults(struct vt_phantom_trunk_params *p, int nx, int ny, int nz,
                               const double spacing_mm[3]);

/* VT_EPARAM naming the first bad field (sizes >= 1, positive finite
 * spacing, radii, axes, thicknesses; taper in [0, 0.5); sigma >= 0;
 * supersample 1..8; finite values). */
enum vt_status vt_phantom_trunk_validate(const struct vt_phantom_trunk_params *p,
                                         struct vt_error *err);

/* Analytic tissue (enum vt_tissue) at image-frame point x (mm).  p must be
 * valid. */
int vt_phantom_trunk_label(const struct vt_phantom_trunk_params *p, const double x[3]);

/* Makes the trunk image and, when labels is not NULL, the label volume
 * (label values as floats, the label at each voxel centre).  Both share
 * the grid and diagonal affine.  On failure nothing is returned.
 * VT_EPARAM (see validate), VT_ENOMEM. */
enum vt_status vt_phantom_trunk(struct vt_volume **image, struct vt_volume **labels,
                                const struct vt_phantom_trunk_params *p,
                                struct vt_error *err);

/* "background", "skin", ... ; "unknown" outside the enum. */
const char *vt_phantom_tissue_name(int label);

#endif
