/* Tests of Hessian recovery by quadratic fitting (core/hessian.h).
 *
 * The defining property is exactness on quadratic fields: for
 * q = c0 + c1 x + ... + c9 z^2 the Hessian is the constant
 * [2c4, c5, c6, 2c7, c8, 2c9].  Grid fixtures use small integer coefficients
 * and dyadic spacings, so every sample is exactly representable in float
 * (the fixture checks this) and the only error left is the fit's own
 * rounding: it must stay below 1e-9 relative at every voxel, interior and
 * border, for 1 and 2 rings, with anisotropic spacing.  The unstructured
 * fit is checked the same way on randomly perturbed lattices.
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "hessian.h"

static double rnd(uint64_t *s)
{
    *s = *s * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*s >> 11) * (1.0 / 9007199254740992.0);
}

static int rnd_int(uint64_t *s, int lo, int hi)
{
    return lo + (int)(rnd(s) * (hi - lo + 1));
}

static double quad(const double c[10], double x, double y, double z)
{
    return c[0] + c[1] * x + c[2] * y + c[3] * z + c[4] * x * x + c[5] * x * y +
           c[6] * x * z + c[7] * y * y + c[8] * y * z + c[9] * z * z;
}

static void quad_hessian(const double c[10], double h[6])
{
    h[0] = 2 * c[4], h[1] = c[5], h[2] = c[6];
    h[3] = 2 * c[7], h[4] = c[8], h[5] = 2 * c[9];
}

/* A hand-built volume holding q exactly; caller frees vol->data. */
static void fill_quadratic(struct vt_volume *vol, int nx, int ny, int nz,
                           const double sp[3], const double c[10])
{
    memset(vol, 0, sizeof *vol);
    vol->nx = nx, vol->ny = ny, vol->nz = nz;
    memcpy(vol->spacing_mm, sp, sizeof vol->spacing_mm);
    vol->data = malloc((size_t)nx * ny * nz * sizeof(float));
    assert_non_null(vol->data);
    vol->vmin = INFINITY, vol->vmax = -INFINITY;
    for (int k = 0; k < nz; k++)
        for (int j = 0; j < ny; j++)
            for (int i = 0; i < nx; i++) {
                double v = quad(c, i * sp[0], j * sp[1], k * sp[2]);
                float f = (float)v;
                assert_true((double)f == v); /* the fixture is exact */
                vol->data[i + nx * (j + ny * k)] = f;
                vol->vmin = fminf(vol->vmin, f);
                vol->vmax = fmaxf(vol->vmax, f);
            }
}

static double rel_err6(const double h[6], const double e[6])
{
    double d = 0, n = 0;
    for (int c = 0; c < 6; c++) {
        d = fmax(d, fabs(h[c] - e[c]));
        n = fmax(n, fabs(e[c]));
    }
    return n > 0 ? d / n : d;
}

/* Whole-volume check of exactness; also cross-checks the direct per-voxel
 * sum.  Returns the worst relative error. */
static double check_quadratic(int nx, int ny, int nz, const double sp[3], int rings,
                              const double c[10])
{
    struct vt_volume vol;
    fill_quadratic(&vol, nx, ny, nz, sp, c);
    double range = (double)vol.vmax - (double)vol.vmin, e[6];
    assert_true(range > 0);
    quad_hessian(c, e);
    for (int a = 0; a < 6; a++)
        e[a] /= range;
    /* Components the grid cannot determine are defined to be 0. */
    static const int diag[3] = {0, 3, 5};
    static const int mixed[3][2] = {{1, 2}, {1, 4}, {2, 4}}; /* per axis */
    for (int d = 0; d < 3; d++) {
        int n = d == 0 ? nx : d == 1 ? ny : nz;
        if (n < 3)
            e[diag[d]] = 0;
        if (n < 2)
            e[mixed[d][0]] = e[mixed[d][1]] = 0;
    }
    size_t nv = (size_t)nx * ny * nz;
    double *h = malloc(nv * 6 * sizeof(double));
    assert_non_null(h);
    assert_int_equal(vt_hessian_volume(&vol, rings, h), VT_OK);
    struct vt_hessian_plan *p = NULL;
    assert_int_equal(vt_hessian_plan_create(&p, nx, ny, nz, sp, rings), VT_OK);
    double worst = 0;
    for (int k = 0; k < nz; k++)
        for (int j = 0; j < ny; j++)
            for (int i = 0; i < nx; i++) {
                size_t v = (size_t)i + (size_t)nx * (j + (size_t)ny * k);
                worst = fmax(worst, rel_err6(h + 6 * v, e));
                double hv[6];
                vt_hessian_grid_voxel(p, vol.data, vol.vmin, 1.0 / range, i, j, k, hv);
                worst = fmax(worst, rel_err6(hv, e));
            }
    vt_hessian_plan_destroy(p);
    free(h);
    free(vol.data);
    return worst;
}

static void test_quadratic_exact(void **state)
{
    (void)state;
    static const double sp[3] = {0.75, 1.25, 0.5};
    uint64_t s = 2024;
    for (int rings = 1; rings <= 2; rings++)
        for (int it = 0; it < 6; it++) {
            double c[10];
            for (int l = 0; l < 10; l++)
                c[l] = rnd_int(&s, -3, 3);
            c[5] = it + 1; /* never the zero field */
            double w = check_quadratic(9, 8, 7, sp, rings, c);
            assert_true(w < 1e-9);
        }
    /* Grids just big enough for the windows: every voxel is a border voxel. */
    for (int rings = 1; rings <= 2; rings++) {
        double c[10] = {1, -2, 3, 1, 2, -1, 3, -3, 2, 1};
        assert_true(check_quadratic(3, 3, 3, sp, rings, c) < 1e-9);
        assert_true(check_quadratic(4, 5, 3, sp, rings, c) < 1e-9);
    }
}

static void test_thin_axes(void **state)
{
    (void)state;
    static const double sp[3] = {0.5, 0.75, 1.25};
    double c[10] = {2, 1, -1, 3, 1, -2, 3, 2, -1, 2};
    /* Two slabs: z^2 is undetermined (H_zz = 0) but xz, yz are exact. */
    for (int rings = 1; rings <= 2; rings++)
        assert_true(check_quadratic(6, 5, 2, sp, rings, c) < 1e-9);
    /* One slab: a 2D image, only the in-plane Hessian. */
    for (int rings = 1; rings <= 2; rings++)
        assert_true(check_quadratic(6, 5, 1, sp, rings, c) < 1e-9);
    /* A single row. */
    assert_true(check_quadratic(7, 1, 1, sp, 1, c) < 1e-9);
}

/* Interior weights of 1 ring, by hand: H_xx = [1,-2,1]/dx^2 averaged over
 * the 3x3 block in y, z; a unit impulse at the centre gives -2/(9 dx^2).  At
 * the first voxel of an axis the window is shifted to {0, 1, 2}, whose
 * x^2 weights are the one-sided second difference [1,-2,1]/dx^2 again. */
static void test_impulse_weights(void **state)
{
    (void)state;
    static const double sp[3] = {0.5, 1.0, 2.0};
    struct vt_hessian_plan *p = NULL;
    assert_int_equal(vt_hessian_plan_create(&p, 7, 7, 7, sp, 1), VT_OK);
    float data[343] = {0};
    data[3 + 7 * (3 + 7 * 3)] = 1.0f;
    double h[6];
    vt_hessian_grid_voxel(p, data, 0.0, 1.0, 3, 3, 3, h);
    assert_true(fabs(h[0] - (-2.0 / (9 * 0.25))) < 1e-14);
    assert_true(fabs(h[3] - (-2.0 / 9)) < 1e-14);
    assert_true(fabs(h[5] - (-2.0 / (9 * 4))) < 1e-14);
    assert_true(fabs(h[1]) < 1e-15 && fabs(h[2]) < 1e-15 && fabs(h[4]) < 1e-15);
    /* Neighbour at offset (+1,+1,0): H_xy weight = (1*1)/(12 dx dy). */
    vt_hessian_grid_voxel(p, data, 0.0, 1.0, 2, 2, 3, h);
    assert_true(fabs(h[1] - 1.0 / (12 * 0.5 * 1.0)) < 1e-14);
    /* Outside the block (windows [0,2] and [4,6] on x): no influence. */
    vt_hessian_grid_voxel(p, data, 0.0, 1.0, 0, 3, 3, h);
    for (int c = 0; c < 6; c++)
        assert_true(h[c] == 0);
    vt_hessian_grid_voxel(p, data, 0.0, 1.0, 6, 3, 3, h);
    for (int c = 0; c < 6; c++)
        assert_true(h[c] == 0);
    /* Border shift: impulse at x = 2 seen from x = 0. */
    memset(data, 0, sizeof data);
    data[2 + 7 * (3 + 7 * 3)] = 1.0f;
    vt_hessian_grid_voxel(p, data, 0.0, 1.0, 0, 3, 3, h);
    assert_true(fabs(h[0] - 1.0 / (9 * 0.25)) < 1e-14);
    vt_hessian_plan_destroy(p);
}

struct collect {
    double *h;
    int nx, ny;
};

static void collect_rows(void *ctx, int j, int k, const double *const h[6])
{
    struct collect *cl = ctx;
    for (int i = 0; i < cl->nx; i++)
        for (int c = 0; c < 6; c++)
            cl->h[6 * ((size_t)i + cl->nx * ((size_t)j + (size_t)cl->ny * k)) + c] =
                h[c][i];
}

/* Splitting the slabs between calls (threads) must not change a bit. */
static void test_slab_split_identical(void **state)
{
    (void)state;
    int nx = 11, ny = 7, nz = 9;
    static const double sp[3] = {1.0, 0.8, 2.2};
    size_t nv = (size_t)nx * ny * nz;
    float *data = malloc(nv * sizeof(float));
    double *a = malloc(nv * 6 * sizeof(double)), *b = malloc(nv * 6 * sizeof(double));
    assert_true(data && a && b);
    uint64_t s = 7;
    for (size_t v = 0; v < nv; v++)
        data[v] = (float)rnd(&s);
    for (int rings = 1; rings <= 2; rings++) {
        struct vt_hessian_plan *p = NULL;
        assert_int_equal(vt_hessian_plan_create(&p, nx, ny, nz, sp, rings), VT_OK);
        struct collect ca = {a, nx, ny}, cb = {b, nx, ny};
        assert_int_equal(
            vt_hessian_grid_rows(p, data, 0.25, 2.0, 0, nz, collect_rows, &ca), VT_OK);
        static const int cuts[] = {0, 1, 4, 5, 9};
        for (int q = 0; q < 4; q++)
            assert_int_equal(vt_hessian_grid_rows(p, data, 0.25, 2.0, cuts[q],
                                                  cuts[q + 1], collect_rows, &cb),
                             VT_OK);
        assert_memory_equal(a, b, nv * 6 * sizeof(double));
        /* And the direct sum agrees up to rounding on random data. */
        double hv[6];
        vt_hessian_grid_voxel(p, data, 0.25, 2.0, 5, 3, 4, hv);
        for (int c = 0; c < 6; c++)
            assert_true(fabs(hv[c] - a[6 * (5 + nx * (3 + (size_t)ny * 4)) + c]) < 1e-12);
        vt_hessian_plan_destroy(p);
    }
    free(data);
    free(a);
    free(b);
}

static void test_constant_field(void **state)
{
    (void)state;
    static const double sp[3] = {0.9, 1.1, 3.0};
    struct vt_volume vol = {.nx = 6, .ny = 6, .nz = 6, .spacing_mm = {0.9, 1.1, 3.0}};
    float data[216];
    for (int v = 0; v < 216; v++)
        data[v] = 3.0f;
    vol.data = data;
    vol.vmin = vol.vmax = 3.0f;
    double h[216 * 6];
    /* A constant volume normalises to 0 everywhere (vt_volume_norm). */
    assert_int_equal(vt_hessian_volume(&vol, 1, h), VT_OK);
    for (int v = 0; v < 216 * 6; v++)
        assert_true(h[v] == 0);
    /* Un-normalised constant: zero up to rounding of the weights. */
    struct vt_hessian_plan *p = NULL;
    assert_int_equal(vt_hessian_plan_create(&p, 6, 6, 6, sp, 2), VT_OK);
    for (int k = 0; k < 6; k++) {
        double hv[6];
        vt_hessian_grid_voxel(p, data, 0.0, 1.0, k, 5 - k, k / 2, hv);
        for (int c = 0; c < 6; c++)
            assert_true(fabs(hv[c]) < 1e-13);
    }
    vt_hessian_plan_destroy(p);
}

static void test_invalid(void **state)
{
    (void)state;
    struct vt_hessian_plan *p = NULL;
    const double sp[3] = {1, 1, 1}, bad[3] = {1, 0, 1};
    assert_int_equal(vt_hessian_plan_create(&p, 0, 4, 4, sp, 1), VT_EINVAL);
    assert_int_equal(vt_hessian_plan_create(&p, 4, 4, 4, bad, 1), VT_EINVAL);
    assert_int_equal(vt_hessian_plan_create(&p, 4, 4, 4, sp, 3), VT_EINVAL);
    assert_int_equal(vt_hessian_plan_create(&p, 4, 4, 4, sp, 0), VT_EINVAL);
    assert_null(p);
    assert_int_equal(vt_hessian_plan_create(&p, 4, 4, 4, sp, 2), VT_OK);
    float data[64] = {0};
    struct collect cl = {NULL, 4, 4};
    assert_int_equal(vt_hessian_grid_rows(p, data, 0, 1, 2, 5, collect_rows, &cl),
                     VT_EINVAL);
    assert_int_equal(vt_hessian_grid_rows(p, data, 0, 1, 3, 2, collect_rows, &cl),
                     VT_EINVAL);
    assert_int_equal(vt_hessian_grid_rows(p, data, 0, 1, 2, 2, collect_rows, &cl), VT_OK);
    /* Scratch: ring of 5 slabs x 6 products plus rows. */
    assert_true(vt_hessian_scratch_bytes(p) >= 5 * 6 * 16 * sizeof(double));
    vt_hessian_plan_destroy(p);
    vt_hessian_plan_destroy(NULL);
    struct vt_volume vol = {.nx = 4, .ny = 4, .nz = 4, .spacing_mm = {1, 1, 1}};
    double h[6];
    assert_int_equal(vt_hessian_volume(&vol, 1, h), VT_EINVAL); /* no data */
}

/* Perturbed lattice of (2m+1)^3 points around c, spacing sp, offsets up to
 * frac of a spacing; c itself included or not. */
static int perturbed_lattice(uint64_t *s, const double c[3], const double sp[3], int m,
                             double frac, bool with_c, double *pts)
{
    int n = 0;
    for (int k = -m; k <= m; k++)
        for (int j = -m; j <= m; j++)
            for (int i = -m; i <= m; i++) {
                if (!i && !j && !k && !with_c)
                    continue;
                int o[3] = {i, j, k};
                for (int d = 0; d < 3; d++)
                    pts[3 * n + d] = c[d] + (o[d] + frac * (2 * rnd(s) - 1)) * sp[d];
                n++;
            }
    return n;
}

static void test_fit_points(void **state)
{
    (void)state;
    uint64_t s = 31337;
    double pts[3 * 125], vals[125], worst = 0;
    for (int it = 0; it < 200; it++) {
        double c[3] = {10 * rnd(&s), -5 * rnd(&s), 100 + rnd(&s)};
        double sp[3] = {0.5 + rnd(&s), 0.5 + rnd(&s), 1 + 3 * rnd(&s)};
        double q[10], e[6], h[6];
        for (int l = 0; l < 10; l++)
            q[l] = 2 * rnd(&s) - 1;
        quad_hessian(q, e);
        int m = 1 + it % 2;
        int n = perturbed_lattice(&s, c, sp, m, 0.3, it % 3 != 0, pts);
        for (int v = 0; v < n; v++)
            vals[v] = quad(q, pts[3 * v], pts[3 * v + 1], pts[3 * v + 2]);
        assert_int_equal(vt_hessian_fit_points(c, pts, vals, n, h), VT_OK);
        worst = fmax(worst, rel_err6(h, e));
    }
    assert_true(worst < 1e-9);
    /* The minimum: 10 generic points determine the quadratic. */
    double c[3] = {0, 0, 0}, q[10] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10}, e[6], h[6];
    quad_hessian(q, e);
    for (int v = 0; v < 10; v++) {
        for (int d = 0; d < 3; d++)
            pts[3 * v + d] = 2 * rnd(&s) - 1;
        vals[v] = quad(q, pts[3 * v], pts[3 * v + 1], pts[3 * v + 2]);
    }
    assert_int_equal(vt_hessian_fit_points(c, pts, vals, 10, h), VT_OK);
    assert_true(rel_err6(h, e) < 1e-9);
    assert_int_equal(vt_hessian_fit_points(c, pts, vals, 9, h), VT_EINVAL);
}

static void test_fit_points_degenerate(void **state)
{
    (void)state;
    uint64_t s = 4;
    double pts[3 * 64], vals[64], h[6] = {0};
    const double c[3] = {0, 0, 0};
    /* Coplanar points: z, z^2, xz, yz undetermined. */
    for (int v = 0; v < 30; v++) {
        pts[3 * v] = 2 * rnd(&s) - 1, pts[3 * v + 1] = 2 * rnd(&s) - 1,
                pts[3 * v + 2] = 0;
        vals[v] = 1;
    }
    assert_int_equal(vt_hessian_fit_points(c, pts, vals, 30, h), VT_EINVAL);
    /* Points on a sphere around c: x^2 + y^2 + z^2 = 1 is a quadric through
     * all of them, so the fit is rank deficient. */
    for (int v = 0; v < 40; v++) {
        double x = 2 * rnd(&s) - 1, y = 2 * rnd(&s) - 1, z = 2 * rnd(&s) - 1;
        double r = sqrt(x * x + y * y + z * z);
        pts[3 * v] = x / r, pts[3 * v + 1] = y / r, pts[3 * v + 2] = z / r;
    }
    assert_int_equal(vt_hessian_fit_points(c, pts, vals, 40, h), VT_EINVAL);
    /* All points at c. */
    for (int v = 0; v < 12; v++)
        pts[3 * v] = pts[3 * v + 1] = pts[3 * v + 2] = 0;
    assert_int_equal(vt_hessian_fit_points(c, pts, vals, 12, h), VT_EINVAL);
    /* Non-finite input. */
    double lat[3 * 27], lv[27];
    const double sp[3] = {1, 1, 1};
    int n = perturbed_lattice(&s, c, sp, 1, 0.2, true, lat);
    for (int v = 0; v < n; v++)
        lv[v] = 0;
    lv[3] = NAN;
    assert_int_equal(vt_hessian_fit_points(c, lat, lv, n, h), VT_EINVAL);
    assert_true(h[0] == 0); /* outputs untouched on failure */
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_quadratic_exact),
        cmocka_unit_test(test_thin_axes),
        cmocka_unit_test(test_impulse_weights),
        cmocka_unit_test(test_slab_split_identical),
        cmocka_unit_test(test_constant_field),
        cmocka_unit_test(test_invalid),
        cmocka_unit_test(test_fit_points),
        cmocka_unit_test(test_fit_points_degenerate),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
