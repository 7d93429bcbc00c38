/* Tests of the phantoms.
 *
 * Sphere: the voxel count inside is checked against an integer count done
 * here in odd-integer coordinates (u = 2i - (n-1)), which involves no
 * floating point at all.  Trunk: the labels are checked against a second,
 * independent implementation of the geometry documented in phantom.h; the
 * boundary pruning of the generator is checked bit for bit against brute
 * force supersampling of every voxel; partial volume, value range and the
 * noise stream are checked with stated tolerances. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
/* cmocka needs the four headers above first. */
#include <cmocka.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "phantom.h"

/* ---------------------------------------------------------------- sphere */

/* Voxels with u^2 + v^2 + w^2 <= limit4, u, v, w odd (n even) or even (n
 * odd) in [-(n-1), n-1]: 4x the squared distance in voxel units. */
static long count_lattice(int n, long limit4)
{
    long count = 0;
    for (int u = -(n - 1); u <= n - 1; u += 2)
        for (int v = -(n - 1); v <= n - 1; v += 2)
            for (int w = -(n - 1); w <= n - 1; w += 2)
                if ((long)u * u + (long)v * v + (long)w * w <= limit4)
                    count++;
    return count;
}

static long count_value(const struct vt_volume *v, float value)
{
    long c = 0;
    size_t n = (size_t)v->nx * v->ny * v->nz;
    for (size_t i = 0; i < n; i++)
        c += v->data[i] == value;
    return c;
}

static void test_sphere_default(void **state)
{
    (void)state;
    struct vt_phantom_sphere_params p;
    vt_phantom_sphere_defaults(&p);
    assert_int_equal(p.n, 100);
    struct vt_volume *v = NULL;
    struct vt_error err = {0};
    assert_int_equal(vt_phantom_sphere(&v, &p, &err), VT_OK);
    assert_int_equal(v->nx, 100);
    assert_int_equal(v->ny, 100);
    assert_int_equal(v->nz, 100);
    for (int d = 0; d < 3; d++)
        assert_true(v->spacing_mm[d] == 3.0 / 99.0);
    double hi[3];
    vt_volume_box(v, hi);
    for (int d = 0; d < 3; d++)
        assert_true(fabs(hi[d] - 3.0) < 1e-12);
    /* radius in voxels = 33, so 4 r^2 = 4356 in odd coordinates. */
    long expect = count_lattice(100, 4356);
    long inside = count_value(v, 1.0f);
    assert_int_equal(inside, expect);
    assert_int_equal(inside + count_value(v, 0.0f), 1000000);
    assert_true(v->vmin == 0.0f && v->vmax == 1.0f);
    /* The voxel count approximates the ball's volume 4.18879 mm^3 within
     * 0.5% (about one voxel layer's worth of error at 33 voxels radius). */
    double h = 3.0 / 99.0, vol = inside * h * h * h;
    assert_true(fabs(vol - 4.0 * M_PI / 3.0) < 0.005 * 4.0 * M_PI / 3.0);
    /* Analytic membership agrees at voxel centres. */
    for (int k = 0; k < 100; k += 7)
        for (int j = 0; j < 100; j += 3)
            for (int i = 0; i < 100; i++) {
                double x[3] = {i * h, j * h, k * h};
                assert_int_equal(vt_phantom_sphere_inside(&p, x),
                                 v->data[i + 100 * (j + 100 * k)] == 1.0f);
            }
    vt_volume_destroy(v);
}

static void test_sphere_small_and_ties(void **state)
{
    (void)state;
    struct vt_phantom_sphere_params p = {.n = 20, .edge_mm = 3, .radius_mm = 1};
    struct vt_volume *v = NULL;
    assert_int_equal(vt_phantom_sphere(&v, &p, NULL), VT_OK);
    /* 4 (r (n-1)/edge)^2 = 4 * 361/9 = 160.4: integer sums <= 160. */
    assert_int_equal(count_value(v, 1.0f), count_lattice(20, 160));
    vt_volume_destroy(v);
    /* n 3, edge 2, radius 1: the six face neighbours lie exactly on the
     * sphere and count as inside; edges (sqrt 2) and corners do not. */
    struct vt_phantom_sphere_params t = {.n = 3, .edge_mm = 2, .radius_mm = 1};
    assert_int_equal(vt_phantom_sphere(&v, &t, NULL), VT_OK);
    assert_int_equal(count_value(v, 1.0f), 7);
    assert_true(v->data[1 + 3 * (1 + 3 * 0)] == 1.0f);
    assert_true(v->data[0 + 3 * (1 + 3 * 0)] == 0.0f);
    vt_volume_destroy(v);
    const double on[3] = {1, 1, 2}, off[3] = {1, 1, 2.001};
    assert_true(vt_phantom_sphere_inside(&t, on));
    assert_false(vt_phantom_sphere_inside(&t, off));
}

static void test_sphere_errors(void **state)
{
    (void)state;
    struct vt_volume *v = NULL;
    struct vt_error err = {0};
    struct vt_phantom_sphere_params p = {.n = 1, .edge_mm = 3, .radius_mm = 1};
    assert_int_equal(vt_phantom_sphere(&v, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "n = 1"));
    p.n = 10;
    p.edge_mm = -1;
    assert_int_equal(vt_phantom_sphere(&v, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "edge"));
    p.edge_mm = 3;
    p.radius_mm = NAN;
    assert_int_equal(vt_phantom_sphere(&v, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "radius"));
    assert_null(v);
}

/* ----------------------------------------------------------------- trunk */

/* The geometry of phantom.h written again, independently: returns the label
 * and the smallest |level-set function - level| over all levels. */
static int ref_label(const struct vt_phantom_trunk_params *p, const double x[3],
                     double *margin)
{
    double u = p->taper_half_mm > 0 ? (x[2] - p->centre_mm[2]) / p->taper_half_mm : 0;
    double r = p->radius_mm * (1 - p->taper * u * u);
    double ax = fabs(x[0] - p->centre_mm[0]);
    double dx = ax > p->half_length_mm ? ax - p->half_length_mm : 0;
    double dy = x[1] - p->centre_mm[1];
    double dt = hypot(dx, dy) - r;
    double g[3];
    const double *cs[3] = {p->breast_centre_mm[0], p->breast_centre_mm[1],
                           p->organ_centre_mm};
    const double *as[3] = {p->breast_axes_mm, p->breast_axes_mm, p->organ_axes_mm};
    for (int e = 0; e < 3; e++) {
        double q = 0, m = INFINITY;
        for (int d = 0; d < 3; d++) {
            q += pow((x[d] - cs[e][d]) / as[e][d], 2);
            m = fmin(m, as[e][d]);
        }
        g[e] = m * (sqrt(q) - 1);
    }
    double ts = p->skin_mm, tf = p->fat_mm;
    *margin = fmin(fmin(fabs(dt), fabs(dt + ts)), fabs(dt + ts + tf));
    for (int e = 0; e < 2; e++)
        *margin = fmin(*margin, fmin(fabs(g[e]), fabs(g[e] + ts)));
    *margin = fmin(*margin, fabs(g[2]));
    double f = fmin(dt, fmin(g[0], g[1]));
    if (f > 0)
        return 0;
    if (f > -ts)
        return 1;
    if (dt <= -(ts + tf))
        return g[2] <= 0 ? 4 : 3;
    if (g[0] <= 0)
        return 5;
    if (g[1] <= 0)
        return 6;
    return 2;
}

static void make_trunk(const struct vt_phantom_trunk_params *p, struct vt_volume **img,
                       struct vt_volume **lab)
{
    struct vt_error err = {0};
    enum vt_status st = vt_phantom_trunk(img, lab, p, &err);
    if (st != VT_OK)
        print_error("trunk: %s\n", err.msg);
    assert_int_equal(st, VT_OK);
}

static void test_trunk_labels(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    vt_phantom_trunk_defaults(&p, 96, 96, 12, NULL);
    struct vt_volume *img = NULL, *lab = NULL;
    make_trunk(&p, &img, &lab);
    assert_true(img->spacing_mm[0] == 1 && img->spacing_mm[1] == 1 &&
                img->spacing_mm[2] == 3);
    double hi[3];
    vt_volume_box(img, hi);
    assert_true(hi[0] == 95 && hi[1] == 95 && hi[2] == 33);
    assert_true(lab->nx == 96 && lab->ny == 96 && lab->nz == 12);
    long count[VT_TISSUE_COUNT] = {0}, far = 0;
    double h = 0.5 * sqrt(11.0);
    size_t idx = 0;
    for (int k = 0; k < 12; k++)
        for (int j = 0; j < 96; j++)
            for (int i = 0; i < 96; i++, idx++) {
                double x[3] = {i * 1.0, j * 1.0, k * 3.0}, margin;
                int ref = ref_label(&p, x, &margin);
                int got = (int)lab->data[idx];
                assert_true(lab->data[idx] == (float)got);
                assert_int_equal(got, vt_phantom_trunk_label(&p, x));
                if (margin > 1e-9)
                    assert_int_equal(got, ref);
                count[got]++;
                /* Far from every level (1.1 h covers the z taper's slope):
                 * a pure voxel holds its tissue's value exactly. */
                if (margin > 1.1 * h) {
                    far++;
                    assert_true(img->data[idx] == p.value[ref]);
                }
                assert_true(img->data[idx] >= 0.0f && img->data[idx] <= 950.0f);
            }
    for (int t = 0; t < VT_TISSUE_COUNT; t++) {
        if (count[t] == 0)
            print_error("no voxel of %s\n", vt_phantom_tissue_name(t));
        assert_true(count[t] > 0);
    }
    assert_true(far > 96 * 96 * 12 / 2);
    assert_true(img->vmin == 0.0f && img->vmax <= 950.0f && img->vmax > 800.0f);
    assert_true(lab->vmin == 0.0f && lab->vmax == 6.0f);
    vt_volume_destroy(img);
    vt_volume_destroy(lab);
}

static void test_trunk_known_points(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    vt_phantom_trunk_defaults(&p, 352, 352, 70, NULL);
    /* The paper's grid: W = H = 351, L = 207 mm. */
    double cx = 175.5, cy = 0.42 * 351, zc = 103.5, r = 0.25 * 351;
    assert_true(fabs(p.centre_mm[0] - cx) < 1e-12 && fabs(p.centre_mm[1] - cy) < 1e-12);
    assert_true(p.skin_mm == 2.0);
    const struct {
        double x[3];
        int label;
    } pts[] = {
        {{0, 0, 0}, VT_TISSUE_BACKGROUND},
        {{cx, cy - r + 1.0, zc}, VT_TISSUE_SKIN}, /* 1 mm under the back */
        {{cx, cy - r + 2.5, zc}, VT_TISSUE_FAT},  /* skin 2, fat 14.04 */
        {{cx, cy - r + 17.0, zc}, VT_TISSUE_MUSCLE},
        {{cx, cy - 0.1 * r, zc}, VT_TISSUE_ORGAN}, /* organ centre */
        {{cx - 0.22 * 351, cy + r + 20, zc}, VT_TISSUE_BREAST_LEFT},
        {{cx + 0.22 * 351, cy + r + 20, zc}, VT_TISSUE_BREAST_RIGHT},
        {{cx, cy + r + 20, zc}, VT_TISSUE_BACKGROUND},   /* between the breasts */
        {{cx, cy - r + 1.0, 0.0}, VT_TISSUE_BACKGROUND}, /* tapered at the ends */
    };
    for (size_t i = 0; i < sizeof pts / sizeof pts[0]; i++) {
        int got = vt_phantom_trunk_label(&p, pts[i].x);
        if (got != pts[i].label)
            print_error("point %zu: %s, expected %s\n", i, vt_phantom_tissue_name(got),
                        vt_phantom_tissue_name(pts[i].label));
        assert_int_equal(got, pts[i].label);
    }
    assert_string_equal(vt_phantom_tissue_name(5), "left breast");
    assert_string_equal(vt_phantom_tissue_name(7), "unknown");
}

/* Pruning is conservative: equal, bit for bit, to supersampling all. */
static void test_trunk_matches_brute_force(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    const double sp[3] = {1.5, 1.25, 2.5};
    vt_phantom_trunk_defaults(&p, 48, 40, 8, sp);
    p.taper = 0.3; /* a steep taper exercises the Lipschitz bound */
    struct vt_volume *img = NULL;
    make_trunk(&p, &img, NULL);
    int s = p.supersample;
    long mixed = 0;
    size_t idx = 0;
    for (int k = 0; k < p.nz; k++)
        for (int j = 0; j < p.ny; j++)
            for (int i = 0; i < p.nx; i++, idx++) {
                double sum = 0, x[3];
                for (int c = 0; c < s; c++) {
                    x[2] = k * sp[2] + ((c + 0.5) / s - 0.5) * sp[2];
                    for (int b = 0; b < s; b++) {
                        x[1] = j * sp[1] + ((b + 0.5) / s - 0.5) * sp[1];
                        for (int a = 0; a < s; a++) {
                            x[0] = i * sp[0] + ((a + 0.5) / s - 0.5) * sp[0];
                            sum += p.value[vt_phantom_trunk_label(&p, x)];
                        }
                    }
                }
                float expect = (float)(sum / (s * s * s));
                if (img->data[idx] != expect)
                    print_error("voxel (%d,%d,%d): %.9g, brute force %.9g\n", i, j, k,
                                img->data[idx], expect);
                assert_true(img->data[idx] == expect);
                int pure = 0;
                for (int t = 0; t < VT_TISSUE_COUNT; t++)
                    pure |= expect == p.value[t];
                mixed += !pure;
            }
    assert_true(mixed > 100); /* the comparison covered real boundary voxels */
    vt_volume_destroy(img);
}

static double boundary_x_at(const struct vt_phantom_trunk_params *p, double y, double z)
{
    double u = (z - p->centre_mm[2]) / p->taper_half_mm;
    double r = p->radius_mm * (1 - p->taper * u * u) - p->skin_mm - p->fat_mm;
    double dy = y - p->centre_mm[1];
    return p->centre_mm[0] + p->half_length_mm + sqrt(r * r - dy * dy);
}

static double boundary_x(const struct vt_phantom_trunk_params *p, int j, double z)
{
    return boundary_x_at(p, (double)j, z);
}

static void test_trunk_partial_volume(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    vt_phantom_trunk_defaults(&p, 96, 96, 12, NULL);
    struct vt_volume *img = NULL;
    make_trunk(&p, &img, NULL);
    /* The fat/muscle boundary at row (j, k) crosses x at
     * xb(y, z) = cx + w + sqrt(r(z)^2 - (y - cy)^2), r(z) = R(z) - skin - fat
     * (muscle for x < xb).  Take a row where xb is within 0.25 voxel of a
     * centre, so the voxel holds both tissues. */
    int s = p.supersample;
    double sp[3] = {1, 1, 3};
    int i = -1, j = 0, k = 6;
    double delta = 1;
    for (j = 35; j <= 45 && i < 0; j++) {
        double xb = boundary_x(&p, j, k * 3.0);
        if (fabs(xb - lround(xb)) < 0.25) {
            i = (int)lround(xb);
            delta = xb - i;
            break;
        }
    }
    assert_true(i > 0 && fabs(delta) < 0.25);
    float v = img->data[i + 96 * (j + 96 * k)];
    float fat = p.value[VT_TISSUE_FAT], muscle = p.value[VT_TISSUE_MUSCLE];
    if (!(v > muscle && v < fat))
        print_error("voxel %d: %g not strictly between %g and %g (delta %g)\n", i, v,
                    muscle, fat, delta);
    assert_true(v > muscle && v < fat);
    /* Its value is the fat fraction of the s^3 sub-samples, counted here
     * from the closed-form boundary (float rounding only: 1e-3). */
    int nfat = 0;
    for (int c = 0; c < s; c++)
        for (int b = 0; b < s; b++)
            for (int a = 0; a < s; a++) {
                double x = i + ((a + 0.5) / s - 0.5) * sp[0];
                double y = j + ((b + 0.5) / s - 0.5) * sp[1];
                double z = k * 3.0 + ((c + 0.5) / s - 0.5) * sp[2];
                nfat += x > boundary_x_at(&p, y, z);
            }
    double expect = muscle + (fat - muscle) * (double)nfat / (s * s * s);
    assert_true(nfat > 0 && nfat < s * s * s);
    assert_true(fabs(v - expect) < 1e-3);
    /* The neighbours are pure tissues. */
    assert_true(img->data[(i - 2) + 96 * (j + 96 * k)] == muscle);
    assert_true(img->data[(i + 2) + 96 * (j + 96 * k)] == fat);
    vt_volume_destroy(img);
}

static void test_trunk_noise(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    vt_phantom_trunk_defaults(&p, 64, 64, 10, NULL);
    struct vt_volume *clean = NULL, *a = NULL, *b = NULL, *c = NULL;
    make_trunk(&p, &clean, NULL);
    p.noise_sigma = 10;
    p.seed = 42;
    make_trunk(&p, &a, NULL);
    make_trunk(&p, &b, NULL);
    p.seed = 43;
    make_trunk(&p, &c, NULL);
    size_t n = 64 * 64 * 10;
    assert_memory_equal(a->data, b->data, n * sizeof(float));
    assert_memory_not_equal(a->data, c->data, n * sizeof(float));
    double sum = 0, sum2 = 0;
    for (size_t i = 0; i < n; i++) {
        double d = (double)a->data[i] - clean->data[i];
        sum += d;
        sum2 += d * d;
    }
    double mean = sum / n, sd = sqrt(sum2 / n - mean * mean);
    /* N = 40960: standard errors 0.05 (mean) and 0.035 (sd). */
    assert_true(fabs(mean) < 0.25);
    assert_true(fabs(sd - 10) < 0.25);
    vt_volume_destroy(clean);
    vt_volume_destroy(a);
    vt_volume_destroy(b);
    vt_volume_destroy(c);
}

static void test_trunk_errors(void **state)
{
    (void)state;
    struct vt_phantom_trunk_params p;
    struct vt_volume *img = NULL;
    struct vt_error err = {0};
    vt_phantom_trunk_defaults(&p, 0, 10, 10, NULL);
    assert_int_equal(vt_phantom_trunk(&img, NULL, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "dims[0] = 0"));
    vt_phantom_trunk_defaults(&p, 10, 10, 10, NULL);
    p.spacing_mm[1] = 0;
    assert_int_equal(vt_phantom_trunk(&img, NULL, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "spacing[1]"));
    vt_phantom_trunk_defaults(&p, 10, 10, 10, NULL);
    p.supersample = 0;
    assert_int_equal(vt_phantom_trunk(&img, NULL, &p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "supersample"));
    vt_phantom_trunk_defaults(&p, 10, 10, 10, NULL);
    p.taper = 0.5;
    assert_int_equal(vt_phantom_trunk_validate(&p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "taper"));
    vt_phantom_trunk_defaults(&p, 10, 10, 10, NULL);
    p.noise_sigma = -1;
    assert_int_equal(vt_phantom_trunk_validate(&p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "noise"));
    vt_phantom_trunk_defaults(&p, 10, 10, 10, NULL);
    p.organ_axes_mm[2] = 0;
    assert_int_equal(vt_phantom_trunk_validate(&p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "organ_axes[2]"));
    assert_null(img);
    /* A single slice is a valid phantom. */
    vt_phantom_trunk_defaults(&p, 30, 30, 1, NULL);
    assert_int_equal(vt_phantom_trunk_validate(&p, &err), VT_OK);
    make_trunk(&p, &img, NULL);
    assert_int_equal(img->nz, 1);
    vt_volume_destroy(img);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_sphere_default),
        cmocka_unit_test(test_sphere_small_and_ties),
        cmocka_unit_test(test_sphere_errors),
        cmocka_unit_test(test_trunk_labels),
        cmocka_unit_test(test_trunk_known_points),
        cmocka_unit_test(test_trunk_matches_brute_force),
        cmocka_unit_test(test_trunk_partial_volume),
        cmocka_unit_test(test_trunk_noise),
        cmocka_unit_test(test_trunk_errors),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
