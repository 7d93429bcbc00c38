/* Phantoms: the sphere of the paper's evaluation and an MR-like trunk.
 *
 * The geometry is documented in phantom.h.  The trunk generator is built
 * for the paper's grid size (352 x 352 x 70 = 8.7 million voxels): each
 * voxel evaluates the few level-set functions once at its centre, and only
 * when one of them is within the voxel's half diagonal of a level (times
 * the Lipschitz bound of the function) does it pay for supersample^3 label
 * evaluations.  Since every function is Lipschitz with a known constant,
 * the test is conservative: a voxel declared pure really contains a single
 * tissue, so the result equals supersampling every voxel, bit for bit.
 * Noise is drawn afterwards in voxel order from a splitmix64 stream (state
 * on the stack, no globals), Box-Muller for the Gaussian.
 */
#include "phantom.h"

#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#define MAX_DIM 4096

/* ---------------------------------------------------------------- sphere */

void vt_phantom_sphere_defaults(struct vt_phantom_sphere_params *p)
{
    p->n = 100;
    p->edge_mm = 3.0;
    p->radius_mm = 1.0;
}

bool vt_phantom_sphere_inside(const struct vt_phantom_sphere_params *p, const double x[3])
{
    double c = 0.5 * p->edge_mm, d2 = 0;
    for (int d = 0; d < 3; d++)
        d2 += (x[d] - c) * (x[d] - c);
    return d2 <= p->radius_mm * p->radius_mm;
}

enum vt_status vt_phantom_sphere(struct vt_volume **out,
                                 const struct vt_phantom_sphere_params *p,
                                 struct vt_error *err)
{
    if (!out || !p)
        return vt_error_set(err, VT_EINVAL, "vt_phantom_sphere: NULL argument");
    if (p->n < 2 || p->n > MAX_DIM)
        return vt_error_set(err, VT_EPARAM, "n = %d: must be in 2..%d", p->n, MAX_DIM);
    if (!(isfinite(p->edge_mm) && p->edge_mm > 0))
        return vt_error_set(err, VT_EPARAM, "edge = %g: must be positive and finite",
                            p->edge_mm);
    if (!(isfinite(p->radius_mm) && p->radius_mm > 0))
        return vt_error_set(err, VT_EPARAM, "radius = %g: must be positive and finite",
                            p->radius_mm);
    int n = p->n;
    double h = p->edge_mm / (n - 1);
    const double sp[3] = {h, h, h};
    struct vt_volume *vol = NULL;
    enum vt_status st = vt_volume_create(&vol, n, n, n, sp);
    if (st != VT_OK)
        return vt_error_set(err, st, "sphere phantom of %d^3 voxels: %s", n,
                            vt_status_message(st));
    /* Index space: (i - c)^2 is exact for half-integers, so only the radius
     * in voxels carries rounding (none for the defaults: 33). */
    double c = 0.5 * (n - 1), rv = p->radius_mm * (n - 1) / p->edge_mm, rr = rv * rv;
    for (int k = 0; k < n; k++)
        for (int j = 0; j < n; j++)
            for (int i = 0; i < n; i++) {
                double s = (i - c) * (i - c) + (j - c) * (j - c) + (k - c) * (k - c);
                vol->data[(size_t)i + (size_t)n * ((size_t)j + (size_t)n * k)] =
                    s <= rr ? 1.0f : 0.0f;
            }
    vt_volume_update_range(vol);
    *out = vol;
    return VT_OK;
}

/* ----------------------------------------------------------------- trunk */

void vt_phantom_trunk_defaults(struct vt_phantom_trunk_params *p, int nx, int ny, int nz,
                               const double spacing_mm[3])
{
    static const double def_sp[3] = {1.0, 1.0, 3.0};
    const double *sp = spacing_mm ? spacing_mm : def_sp;
    memset(p, 0, sizeof *p);
    p->nx = nx;
    p->ny = ny;
    p->nz = nz;
    for (int d = 0; d < 3; d++)
        p->spacing_mm[d] = sp[d];
    p->seed = 1;
    p->supersample = 4;
    double W = (nx - 1) * sp[0], H = (ny - 1) * sp[1], L = (nz - 1) * sp[2];
    double m = W < H ? W : H;
    double cx = 0.5 * W, cy = 0.42 * H, zc = 0.5 * L;
    p->centre_mm[0] = cx;
    p->centre_mm[1] = cy;
    p->centre_mm[2] = zc;
    p->radius_mm = 0.25 * H;
    p->half_length_mm = 0.17 * W;
    p->taper = 0.08;
    p->taper_half_mm = 0.5 * L;
    p->skin_mm = 2.0 * (sp[0] > sp[1] ? sp[0] : sp[1]);
    p->fat_mm = 0.16 * p->radius_mm;
    double rb = 0.16 * m, rbz = 0.4 * L < rb ? 0.4 * L : rb;
    for (int s = 0; s < 2; s++) {
        p->breast_centre_mm[s][0] = cx + (s == 0 ? -0.22 : 0.22) * W;
        p->breast_centre_mm[s][1] = cy + 0.85 * p->radius_mm;
        p->breast_centre_mm[s][2] = zc;
    }
    p->breast_axes_mm[0] = rb;
    p->breast_axes_mm[1] = rb;
    p->breast_axes_mm[2] = rbz > 0 ? rbz : rb;
    p->organ_centre_mm[0] = cx;
    p->organ_centre_mm[1] = cy - 0.1 * p->radius_mm;
    p->organ_centre_mm[2] = zc;
    p->organ_axes_mm[0] = 0.5 * (p->half_length_mm + p->radius_mm);
    p->organ_axes_mm[1] = 0.45 * p->radius_mm;
    p->organ_axes_mm[2] = L > 0 ? 0.4 * L : p->organ_axes_mm[1];
    static const float values[VT_TISSUE_COUNT] = {0, 950, 800, 350, 150, 550, 550};
    memcpy(p->value, values, sizeof values);
}

static bool positive(double v)
{
    return isfinite(v) && v > 0;
}

static enum vt_status check_vec(const double *v, int n, bool need_positive,
                                const char *name, struct vt_error *err)
{
    for (int i = 0; i < n; i++)
        if (need_positive ? !positive(v[i]) : !isfinite(v[i]))
            return vt_error_set(err, VT_EPARAM, "%s[%d] = %g: must be %s", name, i, v[i],
                                need_positive ? "positive and finite" : "finite");
    return VT_OK;
}

enum vt_status vt_phantom_trunk_validate(const struct vt_phantom_trunk_params *p,
                                         struct vt_error *err)
{
    if (!p)
        return vt_error_set(err, VT_EINVAL, "vt_phantom_trunk: NULL parameters");
    const int n[3] = {p->nx, p->ny, p->nz};
    for (int d = 0; d < 3; d++)
        if (n[d] < 1 || n[d] > MAX_DIM)
            return vt_error_set(err, VT_EPARAM, "dims[%d] = %d: must be in 1..%d", d,
                                n[d], MAX_DIM);
    enum vt_status st;
    if ((st = check_vec(p->spacing_mm, 3, true, "spacing", err)) != VT_OK ||
        (st = check_vec(p->centre_mm, 3, false, "centre", err)) != VT_OK ||
        (st = check_vec(p->breast_centre_mm[0], 3, false, "breast_left", err)) != VT_OK ||
        (st = check_vec(p->breast_centre_mm[1], 3, false, "breast_right", err)) !=
            VT_OK ||
        (st = check_vec(p->breast_axes_mm, 3, true, "breast_axes", err)) != VT_OK ||
        (st = check_vec(p->organ_centre_mm, 3, false, "organ_centre", err)) != VT_OK ||
        (st = check_vec(p->organ_axes_mm, 3, true, "organ_axes", err)) != VT_OK)
        return st;
    if (!(isfinite(p->half_length_mm) && p->half_length_mm >= 0))
        return vt_error_set(err, VT_EPARAM, "half_length = %g: must be >= 0 and finite",
                            p->half_length_mm);
    if (!positive(p->radius_mm) || !positive(p->skin_mm) || !positive(p->fat_mm))
        return vt_error_set(err, VT_EPARAM,
                            "radius = %g, skin = %g, fat = %g: must be positive and "
                            "finite",
                            p->radius_mm, p->skin_mm, p->fat_mm);
    if (!(isfinite(p->taper) && p->taper >= 0 && p->taper < 0.5))
        return vt_error_set(err, VT_EPARAM, "taper = %g: must be in [0, 0.5)", p->taper);
    if (!(isfinite(p->taper_half_mm) && p->taper_half_mm >= 0))
        return vt_error_set(err, VT_EPARAM, "taper_half = %g: must be >= 0 and finite",
                            p->taper_half_mm);
    if (!(isfinite(p->noise_sigma) && p->noise_sigma >= 0))
        return vt_error_set(err, VT_EPARAM, "noise = %g: must be >= 0 and finite",
                            p->noise_sigma);
    if (p->supersample < 1 || p->supersample > 8)
        return vt_error_set(err, VT_EPARAM, "supersample = %d: must be in 1..8",
                            p->supersample);
    for (int t = 0; t < VT_TISSUE_COUNT; t++)
        if (!isfinite(p->value[t]))
            return vt_error_set(err, VT_EPARAM, "value[%d] (%s) is not finite", t,
                                vt_phantom_tissue_name(t));
    return VT_OK;
}

/* The level-set functions at one point. */
struct trunk_eval {
    double dt;    /* signed 2D distance to the trunk capsule */
    double gb[2]; /* breast ellipsoid functions */
    double go;    /* organ ellipsoid function */
};

static double radius_at(const struct vt_phantom_trunk_params *p, double z)
{
    if (p->taper_half_mm <= 0)
        return p->radius_mm;
    double u = (z - p->centre_mm[2]) / p->taper_half_mm;
    return p->radius_mm * (1.0 - p->taper * u * u);
}

/* min(axes) (|A q| - 1): 1-Lipschitz, zero on the ellipsoid. */
static double ellipsoid_fn(const double c[3], const double ax[3], const double x[3])
{
    double s = 0, m = ax[0];
    for (int d = 0; d < 3; d++) {
        double q = (x[d] - c[d]) / ax[d];
        s += q * q;
        m = ax[d] < m ? ax[d] : m;
    }
    return m * (sqrt(s) - 1.0);
}

static void trunk_eval_at(const struct vt_phantom_trunk_params *p, const double x[3],
                          double rz, struct trunk_eval *e)
{
    double qx = fabs(x[0] - p->centre_mm[0]) - p->half_length_mm;
    double qy = x[1] - p->centre_mm[1];
    qx = qx > 0 ? qx : 0;
    e->dt = sqrt(qx * qx + qy * qy) - rz;
    e->gb[0] = ellipsoid_fn(p->breast_centre_mm[0], p->breast_axes_mm, x);
    e->gb[1] = ellipsoid_fn(p->breast_centre_mm[1], p->breast_axes_mm, x);
    e->go = ellipsoid_fn(p->organ_centre_mm, p->organ_axes_mm, x);
}

static int label_of(const struct vt_phantom_trunk_params *p, const struct trunk_eval *e)
{
    double f = e->dt;
    f = e->gb[0] < f ? e->gb[0] : f;
    f = e->gb[1] < f ? e->gb[1] : f;
    if (f > 0)
        return VT_TISSUE_BACKGROUND;
    if (f > -p->skin_mm)
        return VT_TISSUE_SKIN;
    if (e->dt <= -(p->skin_mm + p->fat_mm))
        return e->go <= 0 ? VT_TISSUE_ORGAN : VT_TISSUE_MUSCLE;
    if (e->gb[0] <= 0)
        return VT_TISSUE_BREAST_LEFT;
    if (e->gb[1] <= 0)
        return VT_TISSUE_BREAST_RIGHT;
    return VT_TISSUE_FAT;
}

int vt_phantom_trunk_label(const struct vt_phantom_trunk_params *p, const double x[3])
{
    struct trunk_eval e;
    trunk_eval_at(p, x, radius_at(p, x[2]), &e);
    return label_of(p, &e);
}

/* Whether some level set that bounds a label passes within h of the point. */
static bool near_boundary(const struct vt_phantom_trunk_params *p,
                          const struct trunk_eval *e, double ht, double h)
{
    double ts = p->skin_mm, tf = p->fat_mm;
    if (fabs(e->dt) < ht || fabs(e->dt + ts) < ht || fabs(e->dt + ts + tf) < ht)
        return true;
    for (int s = 0; s < 2; s++)
        if (fabs(e->gb[s]) < h || fabs(e->gb[s] + ts) < h)
            return true;
    return fabs(e->go) < h;
}

/* Lipschitz constant of dt in 3D: the slope of R(z) over the box. */
static double taper_lipschitz(const struct vt_phantom_trunk_params *p)
{
    if (p->taper_half_mm <= 0 || p->taper == 0)
        return 1.0;
    double L = (p->nz - 1) * p->spacing_mm[2];
    double zc = p->centre_mm[2],
           reach = fabs(zc) > fabs(L - zc) ? fabs(zc) : fabs(L - zc);
    reach += p->spacing_mm[2]; /* sub-samples reach half a voxel past the box */
    double slope =
        2.0 * p->radius_mm * p->taper * reach / (p->taper_half_mm * p->taper_half_mm);
    return sqrt(1.0 + slope * slope);
}

static float voxel_value(const struct vt_phantom_trunk_params *p, const double c[3],
                         double rz, const struct trunk_eval *e, double ht, double h,
                         int *label)
{
    *label = label_of(p, e);
    if (!near_boundary(p, e, ht, h))
        return p->value[*label];
    int s = p->supersample;
    double sum = 0, x[3];
    for (int c2 = 0; c2 < s; c2++) {
        x[2] = c[2] + ((c2 + 0.5) / s - 0.5) * p->spacing_mm[2];
        double r2 = rz;
        if (s > 1)
            r2 = radius_at(p, x[2]);
        for (int b = 0; b < s; b++) {
            x[1] = c[1] + ((b + 0.5) / s - 0.5) * p->spacing_mm[1];
            for (int a = 0; a < s; a++) {
                x[0] = c[0] + ((a + 0.5) / s - 0.5) * p->spacing_mm[0];
                struct trunk_eval es;
                trunk_eval_at(p, x, r2, &es);
                sum += p->value[label_of(p, &es)];
            }
        }
    }
    return (float)(sum / ((double)s * s * s));
}

static uint64_t splitmix64(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* Uniform in (0, 1): never 0, so log() below is finite. */
static double uniform_open(uint64_t *s)
{
    return ((double)(splitmix64(s) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

static void add_noise(struct vt_volume *vol, double sigma, uint64_t seed)
{
    size_t n = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    uint64_t s = seed;
    const double two_pi = 6.283185307179586476925;
    for (size_t i = 0; i < n; i += 2) {
        double r = sigma * sqrt(-2.0 * log(uniform_open(&s)));
        double t = two_pi * uniform_open(&s);
        vol->data[i] += (float)(r * cos(t));
        if (i + 1 < n)
            vol->data[i + 1] += (float)(r * sin(t));
    }
}

enum vt_status vt_phantom_trunk(struct vt_volume **image, struct vt_volume **labels,
                                const struct vt_phantom_trunk_params *p,
                                struct vt_error *err)
{
    if (!image)
        return vt_error_set(err, VT_EINVAL, "vt_phantom_trunk: NULL output");
    enum vt_status st = vt_phantom_trunk_validate(p, err);
    if (st != VT_OK)
        return st;
    struct vt_volume *img = NULL, *lab = NULL;
    if ((st = vt_volume_create(&img, p->nx, p->ny, p->nz, p->spacing_mm)) != VT_OK ||
        (labels &&
         (st = vt_volume_create(&lab, p->nx, p->ny, p->nz, p->spacing_mm)) != VT_OK)) {
        vt_error_set(err, st, "trunk phantom of %d x %d x %d voxels: %s", p->nx, p->ny,
                     p->nz, vt_status_message(st));
        goto fail;
    }
    const double *sp = p->spacing_mm;
    /* Half diagonal, padded by a relative 1e-9 against rounding in the
     * functions themselves. */
    double h = 0.5 * sqrt(sp[0] * sp[0] + sp[1] * sp[1] + sp[2] * sp[2]) * (1 + 1e-9);
    double ht = h * taper_lipschitz(p);
    size_t idx = 0;
    for (int k = 0; k < p->nz; k++) {
        double c[3];
        c[2] = k * sp[2];
        double rz = radius_at(p, c[2]);
        for (int j = 0; j < p->ny; j++) {
            c[1] = j * sp[1];
            for (int i = 0; i < p->nx; i++, idx++) {
                c[0] = i * sp[0];
                struct trunk_eval e;
                int label;
                trunk_eval_at(p, c, rz, &e);
                img->data[idx] = voxel_value(p, c, rz, &e, ht, h, &label);
                if (lab)
                    lab->data[idx] = (float)label;
            }
        }
    }
    if (p->noise_sigma > 0)
        add_noise(img, p->noise_sigma, p->seed);
    vt_volume_update_range(img);
    if (lab)
        vt_volume_update_range(lab);
    *image = img;
    if (labels)
        *labels = lab;
    return VT_OK;
fail:
    vt_volume_destroy(lab);
    vt_volume_destroy(img);
    return st;
}

const char *vt_phantom_tissue_name(int label)
{
    static const char *const names[VT_TISSUE_COUNT] = {
        "background", "skin", "fat", "muscle", "organ", "left breast", "right breast"};
    return label >= 0 && label < VT_TISSUE_COUNT ? names[label] : "unknown";
}
