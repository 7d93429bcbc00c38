/* Tests of the image metric (core/metric.h).
 *
 * Hand-computed answers throughout: metric tensors from diagonal Hessians
 * with each clamp active, the regular tetrahedron's quality and
 * non-conformity under scaling, stretching and metric transforms, the
 * closed-form length against numerical quadrature, and integrated lengths
 * on hand-built fields whose sub-segment sums can be written down exactly.
 * Field construction is checked on quadratic volumes (uniform Hessian, so a
 * uniform known metric) and for bitwise independence of the thread count.
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "eigen.h"
#include "hessian.h"
#include "metric.h"

/* The tet functions take const double[4][3]; C11 needs the cast. */
#define CP(x) ((const double(*)[3])(x))

static double rnd(uint64_t *s)
{
    *s = *s * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*s >> 11) * (1.0 / 9007199254740992.0);
}

static void random_rotation(uint64_t *s, double q[9])
{
    double a = 2 * rnd(s) - 1, b = 2 * rnd(s) - 1, c = 2 * rnd(s) - 1, d = 2 * rnd(s) - 1;
    double n = sqrt(a * a + b * b + c * c + d * d);
    a /= n, b /= n, c /= n, d /= n;
    double m[9] = {a * a + b * b - c * c - d * d, 2 * (b * c - a * d),
                   2 * (b * d + a * c),           2 * (b * c + a * d),
                   a * a - b * b + c * c - d * d, 2 * (c * d - a * b),
                   2 * (b * d - a * c),           2 * (c * d + a * b),
                   a * a - b * b - c * c + d * d};
    memcpy(q, m, sizeof m);
}

static void compose(const double q[9], const double d[3], double a[6])
{
    static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    for (int k = 0; k < 6; k++) {
        a[k] = 0;
        for (int l = 0; l < 3; l++)
            a[k] += q[3 * idx[k][0] + l] * d[l] * q[3 * idx[k][1] + l];
    }
}

static double maxdiff6(const double a[6], const double b[6])
{
    double d = 0;
    for (int q = 0; q < 6; q++)
        d = fmax(d, fabs(a[q] - b[q]));
    return d;
}

/* ---- metric from Hessian ---------------------------------------------- */

/* telm 5 makes s / telm^2 = 1; bounds lo = 0.01 (hmax 10), hi = 4 (hmin 0.5). */
static const struct vt_metric_params P1 = {5.0, 0.5, 10.0, 1000.0};

static void test_from_hessian_clamps(void **state)
{
    (void)state;
    double m[6];
    double zero[6] = {0};
    vt_metric_from_hessian(zero, &P1, m);
    double e0[6] = {0.01, 0, 0, 0.01, 0, 0.01};
    assert_memory_equal(m, e0, sizeof m);
    /* |-2| passes, 100 hits 1/hmin^2 = 4, 0.001 hits 1/hmax^2 = 0.01. */
    double h1[6] = {-2, 0, 0, 100, 0, 0.001}, e1[6] = {2, 0, 0, 4, 0, 0.01};
    vt_metric_from_hessian(h1, &P1, m);
    assert_true(maxdiff6(m, e1) < 1e-15);
    /* Stretch 4: eigenvalues below lmax / 16 = 3/16 are raised to it. */
    struct vt_metric_params p = P1;
    p.stretch = 4;
    double h2[6] = {3, 0, 0, 0.02, 0, -1}, e2[6] = {3, 0, 0, 0.1875, 0, 1};
    vt_metric_from_hessian(h2, &p, m);
    assert_true(maxdiff6(m, e2) < 1e-15);
    /* telm 10: s / telm^2 = 0.25. */
    p = P1;
    p.telm = 10;
    double h3[6] = {8, 0, 0, -1, 0, 0.2}, e3[6] = {2, 0, 0, 0.25, 0, 0.05};
    vt_metric_from_hessian(h3, &p, m);
    assert_true(maxdiff6(m, e3) < 1e-15);
    /* Isotropic mode (stretch 1): lmax everywhere. */
    p = P1;
    p.stretch = 1;
    double e4[6] = {4, 0, 0, 4, 0, 4};
    vt_metric_from_hessian(h1, &p, m);
    assert_memory_equal(m, e4, sizeof m);
}

static void test_from_hessian_rotated(void **state)
{
    (void)state;
    uint64_t s = 17;
    struct vt_metric_params p = P1;
    p.stretch = 4;
    for (int it = 0; it < 500; it++) {
        double q[9], h[6], e[6], m[6];
        random_rotation(&s, q);
        double d[3] = {-2, 0.02, 100}, dm[3] = {2, 0.25, 4}; /* 4/16 raises 0.02 */
        compose(q, d, h);
        compose(q, dm, e);
        vt_metric_from_hessian(h, &p, m);
        assert_true(maxdiff6(m, e) < 1e-13);
    }
    /* Eigenvalues all under the lower clamp but ||H||_F above the skip
     * threshold: the full path must give exactly 1/hmax^2 I as well. */
    for (int it = 0; it < 100; it++) {
        double q[9], h[6], m[6];
        random_rotation(&s, q);
        double d[3] = {0.0099, -0.0098, 0.0097};
        compose(q, d, h);
        vt_metric_from_hessian(h, &P1, m);
        double e0[6] = {0.01, 0, 0, 0.01, 0, 0.01};
        assert_memory_equal(m, e0, sizeof m);
    }
}

/* Random Hessians: SPD, within the bounds, anisotropy bounded, and equal to
 * a reference built on the Jacobi solver. */
static void test_from_hessian_random_spd(void **state)
{
    (void)state;
    uint64_t s = 99;
    struct vt_metric_params p = {3.0, 0.2, 40.0, 20.0};
    double k = VT_METRIC_SCALE / 9.0, lo = 1 / 1600.0, hi = 25.0;
    for (int it = 0; it < 20000; it++) {
        double h[6], m[6], w[3], r[9];
        double mag = pow(10.0, 8 * rnd(&s) - 5);
        for (int q = 0; q < 6; q++)
            h[q] = (2 * rnd(&s) - 1) * mag;
        vt_metric_from_hessian(h, &p, m);
        vt_sym3_eigen(m, w, r);
        assert_true(w[0] > 0);
        assert_true(w[0] >= lo * (1 - 1e-12) && w[2] <= hi * (1 + 1e-12));
        assert_true(w[2] / w[0] <= 400.0 * (1 + 1e-9));
        double hw[3], hr[9], lp[3];
        vt_sym3_eigen(h, hw, hr);
        double lmax = 0;
        for (int i = 0; i < 3; i++) {
            lp[i] = fmin(hi, fmax(lo, fabs(hw[i]) * k));
            lmax = fmax(lmax, lp[i]);
        }
        for (int i = 0; i < 3; i++)
            lp[i] = fmax(lp[i], lmax / 400.0);
        double e[6];
        compose(hr, lp, e);
        assert_true(maxdiff6(m, e) <= 1e-12 * lmax);
    }
    /* Extreme but finite Hessians: bounds hold, SPD. */
    static const double mags[] = {1e-300, 1e-150, 1e150, 1e300, 1.7e308};
    for (int im = 0; im < 5; im++)
        for (int it = 0; it < 200; it++) {
            double h[6], m[6], w[3], r[9];
            for (int q = 0; q < 6; q++)
                h[q] = (2 * rnd(&s) - 1) * mags[im];
            vt_metric_from_hessian(h, &p, m);
            vt_sym3_eigen(m, w, r);
            assert_true(w[0] >= lo * (1 - 1e-12) && w[2] <= hi * (1 + 1e-12));
            if (im >= 2) /* every eigenvalue hits 1/hmin^2 */
                assert_true(fabs(w[0] - hi) < 1e-12 * hi && fabs(w[2] - hi) < 1e-12 * hi);
            else
                assert_true(m[0] == lo && m[3] == lo && m[5] == lo && m[1] == 0);
        }
}

/* ---- field ------------------------------------------------------------ */

struct fixture_vol {
    struct vt_volume vol;
    float data[12 * 10 * 8];
};

/* q = 2x^2 - xy + 3yz + 0.5z^2 on a 12x10x8 grid of spacing 0.5, 1, 2.
 * All samples are exact in float. */
static void quadratic_volume(struct fixture_vol *fx)
{
    memset(fx, 0, sizeof *fx);
    struct vt_volume *v = &fx->vol;
    v->nx = 12, v->ny = 10, v->nz = 8;
    v->spacing_mm[0] = 0.5, v->spacing_mm[1] = 1, v->spacing_mm[2] = 2;
    v->data = fx->data;
    v->vmin = INFINITY, v->vmax = -INFINITY;
    for (int kk = 0; kk < 8; kk++)
        for (int j = 0; j < 10; j++)
            for (int i = 0; i < 12; i++) {
                double x = 0.5 * i, y = j, z = 2.0 * kk;
                float f = (float)(2 * x * x - x * y + 3 * y * z + 0.5 * z * z);
                fx->data[i + 12 * (j + 10 * kk)] = f;
                v->vmin = fminf(v->vmin, f);
                v->vmax = fmaxf(v->vmax, f);
            }
}

static void test_field_quadratic(void **state)
{
    (void)state;
    static struct fixture_vol fx;
    quadratic_volume(&fx);
    double range = (double)fx.vol.vmax - fx.vol.vmin;
    double h[6] = {4 / range, -1 / range, 0, 0, 3 / range, 1 / range}, e[6];
    struct vt_metric_params p = {0.05, 0.01, 100.0, 50.0};
    vt_metric_from_hessian(h, &p, e);
    for (int rings = 1; rings <= 2; rings++) {
        struct vt_metric_field *f = NULL;
        assert_int_equal(vt_metric_field_create(&f, &fx.vol, rings, &p, 1), VT_OK);
        assert_ptr_equal(f->vol, &fx.vol);
        double emax = fmax(fabs(e[0]), fmax(fabs(e[3]), fabs(e[5])));
        for (int v = 0; v < 12 * 10 * 8; v++)
            for (int q = 0; q < 6; q++)
                assert_true(fabs(f->m[6 * v + q] - e[q]) <= 1e-6 * emax);
        /* A uniform field samples to itself anywhere, inside or out. */
        double pts[3][3] = {{1.3, 4.2, 7.7}, {-5, 100, 3}, {5.5, 9, 14}}, m[6];
        for (int t = 0; t < 3; t++) {
            vt_metric_field_sample(f, pts[t], m);
            assert_true(maxdiff6(m, e) <= 1e-6 * emax);
        }
        vt_metric_field_destroy(f);
    }
}

/* Deep enough (80 slabs) that the scratch cap of 8 bytes/voxel still
 * allows 4 threads for 1 ring and 2 for 2 rings. */
static void test_field_threads_identical(void **state)
{
    (void)state;
    enum { NX = 12, NY = 10, NZ = 80, NV = NX * NY * NZ };
    static float data[NV];
    struct vt_volume vol = {.nx = NX, .ny = NY, .nz = NZ, .spacing_mm = {0.5, 1, 2}};
    vol.data = data;
    uint64_t s = 5;
    for (int v = 0; v < NV; v++)
        data[v] = (float)rnd(&s);
    vol.vmin = 0, vol.vmax = 1;
    struct vt_metric_params p = {2.0, 0.1, 10.0, 20.0};
    for (int rings = 1; rings <= 2; rings++) {
        struct vt_metric_field *f1 = NULL, *f;
        assert_int_equal(vt_metric_field_create(&f1, &vol, rings, &p, 1), VT_OK);
        static const int nts[] = {2, 3, 8, 100};
        for (int t = 0; t < 4; t++) {
            f = NULL;
            assert_int_equal(vt_metric_field_create(&f, &vol, rings, &p, nts[t]), VT_OK);
            assert_memory_equal(f->m, f1->m, NV * 6 * sizeof(float));
            vt_metric_field_destroy(f);
        }
        /* Random data: genuinely anisotropic metrics, all SPD, and each
         * voxel exactly what vt_metric_from_hessian gives for the Hessian
         * the grid fit finds there (same arithmetic, same bits). */
        static double h[6 * NV];
        assert_int_equal(vt_hessian_volume(&vol, rings, h), VT_OK);
        int aniso = 0;
        for (int v = 0; v < NV; v++) {
            double m[6], w[3], r[9], mh[6];
            vt_metric_from_hessian(h + 6 * v, &p, mh);
            for (int q = 0; q < 6; q++) {
                m[q] = f1->m[6 * v + q];
                assert_true(f1->m[6 * v + q] == (float)mh[q]);
            }
            vt_sym3_eigen(m, w, r);
            assert_true(w[0] > 0);
            aniso += w[2] > 1.5 * w[0];
        }
        assert_true(aniso > NV / 2);
        vt_metric_field_destroy(f1);
    }
}

static void test_field_constant_and_invalid(void **state)
{
    (void)state;
    static struct fixture_vol fx;
    quadratic_volume(&fx);
    for (int v = 0; v < 12 * 10 * 8; v++)
        fx.data[v] = 7.0f;
    fx.vol.vmin = fx.vol.vmax = 7.0f;
    struct vt_metric_params p = {2.0, 0.1, 10.0, 20.0};
    struct vt_metric_field *f = NULL;
    assert_int_equal(vt_metric_field_create(&f, &fx.vol, 1, &p, 2), VT_OK);
    for (int v = 0; v < 12 * 10 * 8; v++) {
        float e[6] = {0.01f, 0, 0, 0.01f, 0, 0.01f};
        assert_memory_equal(&f->m[6 * v], e, sizeof e);
    }
    vt_metric_field_destroy(f);
    vt_metric_field_destroy(NULL);
    f = NULL;
    assert_int_equal(vt_metric_field_create(&f, &fx.vol, 3, &p, 1), VT_EINVAL);
    assert_int_equal(vt_metric_field_create(&f, &fx.vol, 1, &p, 0), VT_EINVAL);
    assert_int_equal(vt_metric_field_create(&f, &fx.vol, 1, NULL, 1), VT_EINVAL);
    struct vt_metric_params bad[4] = {
        {0, 0.1, 10, 20}, {2, 0, 10, 20}, {2, 1, 0.5, 20}, {2, 0.1, 10, 0.5}};
    for (int b = 0; b < 4; b++)
        assert_int_equal(vt_metric_field_create(&f, &fx.vol, 1, &bad[b], 1), VT_EINVAL);
    struct vt_volume nodata = fx.vol;
    nodata.data = NULL;
    assert_int_equal(vt_metric_field_create(&f, &nodata, 1, &p, 1), VT_EINVAL);
    assert_null(f);
}

/* A hand-built field (the struct is plain): metric components linear in
 * position are reproduced exactly by trilinear sampling. */
static void test_field_sample(void **state)
{
    (void)state;
    struct vt_volume vol = {.nx = 4, .ny = 3, .nz = 2, .spacing_mm = {1.0, 2.0, 0.5}};
    float m[4 * 3 * 2 * 6];
    for (int k = 0; k < 2; k++)
        for (int j = 0; j < 3; j++)
            for (int i = 0; i < 4; i++)
                for (int q = 0; q < 6; q++)
                    m[6 * (i + 4 * (j + 3 * k)) + q] = (float)(1 + q + i + 2 * j + 4 * k);
    struct vt_metric_field f = {.vol = &vol, .m = m};
    /* At p: i = x, j = y/2, k = 2z. */
    double p[3] = {1.25, 3.0, 0.2}, out[6];
    vt_metric_field_sample(&f, p, out);
    for (int q = 0; q < 6; q++)
        assert_true(fabs(out[q] - (1 + q + 1.25 + 2 * 1.5 + 4 * 0.4)) < 1e-12);
    /* Clamped to the box [0,3] x [0,4] x [0,0.5]. */
    double far[3] = {-2, 9, 0.7};
    vt_metric_field_sample(&f, far, out);
    for (int q = 0; q < 6; q++)
        assert_true(fabs(out[q] - (1 + q + 0 + 2 * 2 + 4 * 1)) < 1e-12);
    /* Exactly on the last voxel. */
    double last[3] = {3, 4, 0.5};
    vt_metric_field_sample(&f, last, out);
    for (int q = 0; q < 6; q++)
        assert_true(out[q] == m[6 * 23 + q]);
    /* A single-slab grid (nz = 1) samples in-plane. */
    vol.nz = 1;
    double pl[3] = {2.5, 1.0, 3.0};
    vt_metric_field_sample(&f, pl, out);
    for (int q = 0; q < 6; q++)
        assert_true(fabs(out[q] - (1 + q + 2.5 + 2 * 0.5)) < 1e-12);
}

/* ---- lengths ---------------------------------------------------------- */

static void test_dot_and_endpoints(void **state)
{
    (void)state;
    double m[6] = {2, 0.5, -0.25, 3, 0.1, 1.5}, e[3] = {1, -2, 0.5};
    double expect = 2 * 1 + 3 * 4 + 1.5 * 0.25 + 2 * (0.5 * -2 + -0.25 * 0.5 + 0.1 * -1);
    assert_true(fabs(vt_metric_dot(m, e) - expect) < 1e-15);
    /* Constant metric: exactly sqrt(e^T M e). */
    double a[3] = {1, 2, 3}, b[3] = {2, 0, 3.5};
    assert_true(vt_metric_length_endpoints(m, m, a, b) == sqrt(expect));
    /* Geometric variation: M(t) = c^(2t) I gives sqrt(e^T M e) = |e| c^t, so
     * the closed form is exact; compare to composite Simpson. */
    double c = 7.0, mb[6] = {49, 0, 0, 49, 0, 49}, id[6] = {1, 0, 0, 1, 0, 1};
    double le = sqrt(1 + 4 + 0.25), simpson = 0;
    int n = 2000;
    for (int i = 0; i <= n; i++) {
        double t = (double)i / n, wgt = (i == 0 || i == n) ? 1 : (i % 2 ? 4 : 2);
        simpson += wgt * le * pow(c, t);
    }
    simpson /= 3.0 * n;
    double l = vt_metric_length_endpoints(id, mb, a, b);
    assert_true(fabs(l - le * (c - 1) / log(c)) < 1e-13);
    assert_true(fabs(l - simpson) < 1e-10);
    assert_true(fabs(vt_metric_length_endpoints(mb, id, a, b) - l) < 1e-13);
    /* la ~ lb: the quotient form would cancel; the series is
     * la (1 + x/2 - x^2/12) with x = lb/la - 1. */
    double ia[6] = {1, 0, 0, 1, 0, 1}, ib[6] = {1 + 2e-12, 0, 0, 1 + 2e-12, 0, 1 + 2e-12};
    double z[3] = {0, 0, 0}, ex[3] = {1, 0, 0};
    double lb = sqrt(1 + 2e-12), x = lb - 1;
    double near = vt_metric_length_endpoints(ia, ib, z, ex);
    assert_true(fabs(near - (1 + x / 2 - x * x / 12)) < 1e-15);
    assert_true(vt_metric_length_endpoints(ia, ib, z, z) == 0);
}

/* A 21 x 3 x 3 field, spacing 1: metric m_lo I left of x = 10 (exclusive)
 * or everywhere, with hand-chosen values per voxel column. */
struct band_field {
    struct vt_volume vol;
    float m[21 * 3 * 3 * 6];
    struct vt_metric_field f;
};

static void band_init(struct band_field *b, const double col[21])
{
    memset(b, 0, sizeof *b);
    b->vol.nx = 21, b->vol.ny = 3, b->vol.nz = 3;
    b->vol.spacing_mm[0] = b->vol.spacing_mm[1] = b->vol.spacing_mm[2] = 1;
    for (int v = 0; v < 21 * 9; v++) {
        float c = (float)col[v % 21];
        float mv[6] = {c, 0, 0, c, 0, c};
        memcpy(&b->m[6 * v], mv, sizeof mv);
    }
    b->f.vol = &b->vol;
    b->f.m = b->m;
}

static void test_length_field_band(void **state)
{
    (void)state;
    static struct band_field b;
    double col[21];
    for (int i = 0; i < 21; i++)
        col[i] = 1;
    col[10] = 100; /* one voxel wide band of length scale 1/10 */
    band_init(&b, col);
    double a[3] = {2, 1, 1}, e[3] = {18, 1, 1}, t = -1;
    /* 16 unit sub-segments on voxel centres: 14 of length 1 and the two
     * touching the band, (10 - 1) / ln 10 each. */
    double expect = 14 + 2 * 9 / log(10.0);
    double l = vt_metric_length_field(&b.f, a, e, &t);
    assert_true(fabs(l - expect) < 1e-12);
    assert_true(fabs(t - 0.5) < 1e-12);
    /* The endpoints see only the background. */
    double ma[6], mb[6];
    vt_metric_field_sample(&b.f, a, ma);
    vt_metric_field_sample(&b.f, e, mb);
    assert_true(fabs(vt_metric_length_endpoints(ma, mb, a, e) - 16) < 1e-12);
    assert_true(l > 1.3 * 16);
}

static void test_length_field_half(void **state)
{
    (void)state;
    static struct band_field b;
    double col[21];
    for (int i = 0; i < 21; i++)
        col[i] = i < 10 ? 1 : 4;
    band_init(&b, col);
    double a[3] = {0, 1, 1}, e[3] = {20, 1, 1}, t = -1;
    /* 9 sub-segments of 1, one of 1/ln 2, 10 of 2. */
    double total = 9 + 1 / log(2.0) + 20;
    double l = vt_metric_length_field(&b.f, a, e, &t);
    assert_true(fabs(l - total) < 1e-12);
    double t_expect = (10 + (total / 2 - 9 - 1 / log(2.0)) / 2) / 20;
    assert_true(fabs(t - t_expect) < 1e-12);
    /* Reversed: the half point is mirrored. */
    double tr = -1;
    assert_true(fabs(vt_metric_length_field(&b.f, e, a, &tr) - total) < 1e-12);
    assert_true(fabs(tr - (1 - t_expect)) < 1e-12);
    /* Without t_half, the same length. */
    assert_true(vt_metric_length_field(&b.f, a, e, NULL) == l);
    /* Zero-length segment. */
    double tz = -1;
    assert_true(vt_metric_length_field(&b.f, a, a, &tz) == 0);
    assert_true(tz == 0.5);
}

/* Long edges (more sub-segments than the stack buffer) in a constant but
 * anisotropic field: the length is exactly sqrt(e^T M e) up to rounding. */
static void test_length_field_long(void **state)
{
    (void)state;
    static struct vt_volume vol = {
        .nx = 400, .ny = 2, .nz = 2, .spacing_mm = {0.5, 1, 1}};
    static float m[400 * 4 * 6];
    float mv[6] = {2, 0.5f, 0, 1, 0, 3};
    for (int v = 0; v < 400 * 4; v++)
        memcpy(&m[6 * v], mv, sizeof mv);
    struct vt_metric_field f = {.vol = &vol, .m = m};
    double md[6] = {2, 0.5, 0, 1, 0, 3};
    double a[3] = {1, 0.2, 0.9}, b[3] = {190, 0.7, 0.1}, e[3], t = -1;
    for (int d = 0; d < 3; d++)
        e[d] = b[d] - a[d];
    double l = vt_metric_length_field(&f, a, b, &t);
    assert_true(fabs(l - sqrt(vt_metric_dot(md, e))) < 1e-12 * l);
    assert_true(fabs(t - 0.5) < 1e-12);
}

/* ---- tetrahedra ------------------------------------------------------- */

static void regular_tet(double p[4][3], double scale)
{
    double r[4][3] = {{0, 0, 0},
                      {1, 0, 0},
                      {0.5, sqrt(3.0) / 2, 0},
                      {0.5, sqrt(3.0) / 6, sqrt(2.0 / 3.0)}};
    for (int v = 0; v < 4; v++)
        for (int d = 0; d < 3; d++)
            p[v][d] = scale * r[v][d];
}

static const double ID[6] = {1, 0, 0, 1, 0, 1};

static void test_quality(void **state)
{
    (void)state;
    double p[4][3];
    regular_tet(p, 1);
    assert_true(fabs(vt_metric_tet_quality(CP(p), ID) - 1) < 1e-14);
    regular_tet(p, 2);
    assert_true(fabs(vt_metric_tet_quality(CP(p), ID) - 1) < 1e-14);
    /* Inverted: swap two vertices. */
    double inv[4][3];
    memcpy(inv, p, sizeof inv);
    memcpy(inv[0], p[1], sizeof inv[0]);
    memcpy(inv[1], p[0], sizeof inv[1]);
    assert_true(fabs(vt_metric_tet_quality(CP(inv), ID) + 1) < 1e-14);
    /* Stretched along x by s in the identity metric: V = s V_reg and the
     * squared edges sum to 2 s^2 + 4 (each axis carries 2 of the 6), so
     * q = 12 (s/(2 sqrt 2))^(2/3) / (2 s^2 + 4) = 3 s^(2/3) / (s^2 + 2). */
    static const double ss[] = {0.1, 0.5, 3, 10};
    for (int t = 0; t < 4; t++) {
        double s = ss[t];
        regular_tet(p, 1);
        for (int v = 0; v < 4; v++)
            p[v][0] *= s;
        assert_true(fabs(vt_metric_tet_quality(CP(p), ID) -
                         3 * cbrt(s * s) / (s * s + 2)) < 1e-14);
    }
    /* Regular in the metric diag(a, b, c) after the map diag(1/sqrt a, ...). */
    double md[6] = {4, 0, 0, 0.25, 0, 9};
    regular_tet(p, 1);
    for (int v = 0; v < 4; v++) {
        p[v][0] /= 2, p[v][1] /= 0.5, p[v][2] /= 3;
    }
    assert_true(fabs(vt_metric_tet_quality(CP(p), md) - 1) < 1e-14);
    /* Flat: all four points in z = 0. */
    double flat[4][3] = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0.3, 0.3, 0}};
    assert_true(vt_metric_tet_quality(CP(flat), ID) == 0);
}

static void test_nonconformity(void **state)
{
    (void)state;
    double p[4][3];
    regular_tet(p, 1);
    assert_true(vt_metric_nonconformity(CP(p), ID) < 1e-13);
    /* Edges 2: M_K = I/4, so ||4 I + I/4 - 2 I||_F = 2.25 sqrt 3. */
    regular_tet(p, 2);
    assert_true(fabs(vt_metric_nonconformity(CP(p), ID) - 2.25 * sqrt(3.0)) < 1e-13);
    /* Stretched by s along x: M_K = diag(1/s^2, 1, 1), so the only non-zero
     * entry is 1/s^2 + s^2 - 2 = (s - 1/s)^2. */
    static const double ss[] = {0.25, 2, 5};
    for (int t = 0; t < 3; t++) {
        double s = ss[t];
        regular_tet(p, 1);
        for (int v = 0; v < 4; v++)
            p[v][0] *= s;
        double ex = (s - 1 / s) * (s - 1 / s);
        assert_true(fabs(vt_metric_nonconformity(CP(p), ID) - ex) < 1e-12 * fmax(1, ex));
    }
    /* Regular tet mapped into the metric diag(a, b, c): conforming. */
    double md[6] = {4, 0, 0, 0.25, 0, 9};
    regular_tet(p, 1);
    for (int v = 0; v < 4; v++)
        p[v][0] /= 2, p[v][1] /= 0.5, p[v][2] /= 3;
    assert_true(vt_metric_nonconformity(CP(p), md) < 1e-12);
    /* A rotated, translated and inverted (mirrored) regular tet too. */
    uint64_t s = 8;
    double q[9], r[4][3];
    random_rotation(&s, q);
    regular_tet(p, 1);
    for (int v = 0; v < 4; v++)
        for (int i = 0; i < 3; i++)
            r[v][i] =
                10 + q[3 * i] * p[v][0] + q[3 * i + 1] * p[v][1] + q[3 * i + 2] * p[v][2];
    assert_true(vt_metric_nonconformity(CP(r), ID) < 1e-12);
    double tmp[3];
    memcpy(tmp, r[2], sizeof tmp);
    memcpy(r[2], r[3], sizeof tmp);
    memcpy(r[3], tmp, sizeof tmp);
    assert_true(vt_metric_nonconformity(CP(r), ID) < 1e-12);
    /* Degenerate tets and singular targets. */
    double flat[4][3] = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0.3, 0.3, 0}};
    assert_true(isinf(vt_metric_nonconformity(CP(flat), ID)));
    double same[4][3] = {{1, 1, 1}, {1, 1, 1}, {1, 1, 1}, {1, 1, 1}};
    assert_true(isinf(vt_metric_nonconformity(CP(same), ID)));
    double sing[6] = {1, 0, 0, 1, 0, 0};
    regular_tet(p, 1);
    assert_true(isinf(vt_metric_nonconformity(CP(p), sing)));
    /* Random affine images t = c + A p of the regular tet (inverted when
     * det A < 0): the tet is regular with unit edges in (A A^T)^-1, so with
     * that target eps = 0 and |q| = 1, with the sign of det A. */
    int ninv = 0;
    for (int it = 0; it < 500; it++) {
        double A[3][3], t[4][3];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                A[i][j] = 2 * rnd(&s) - 1 + (i == j ? (it % 2 ? 2.0 : -2.0) : 0.0);
        regular_tet(p, 1);
        for (int v = 0; v < 4; v++)
            for (int i = 0; i < 3; i++)
                t[v][i] = 5 + A[i][0] * p[v][0] + A[i][1] * p[v][1] + A[i][2] * p[v][2];
        static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
        double aat[6] = {0}, ms[6];
        for (int q6 = 0; q6 < 6; q6++)
            for (int l = 0; l < 3; l++)
                aat[q6] += A[idx[q6][0]][l] * A[idx[q6][1]][l];
        assert_true(vt_sym3_inverse(aat, ms));
        double detA = A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1]) -
                      A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0]) +
                      A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]);
        assert_true(vt_metric_nonconformity(CP(t), ms) < 1e-10);
        double qv = vt_metric_tet_quality(CP(t), ms);
        assert_true(fabs(fabs(qv) - 1) < 1e-12);
        assert_true((qv < 0) == (detA < 0));
        ninv += detA < 0;
    }
    assert_true(ninv > 100 && ninv < 400);
}

static void test_sym3_and_mean(void **state)
{
    (void)state;
    double a[6] = {4, 1, -2, 3, 0.5, 5}, inv[6];
    double det = 4 * (3 * 5 - 0.25) - 1 * (1 * 5 - 0.5 * -2) + -2 * (1 * 0.5 - 3 * -2);
    assert_true(fabs(vt_sym3_det(a) - det) < 1e-13);
    assert_true(vt_sym3_inverse(a, inv));
    /* a * inv = I */
    double A[3][3] = {{a[0], a[1], a[2]}, {a[1], a[3], a[4]}, {a[2], a[4], a[5]}};
    double I[3][3] = {
        {inv[0], inv[1], inv[2]}, {inv[1], inv[3], inv[4]}, {inv[2], inv[4], inv[5]}};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = A[i][0] * I[0][j] + A[i][1] * I[1][j] + A[i][2] * I[2][j];
            assert_true(fabs(s - (i == j)) < 1e-14);
        }
    double sing[6] = {1, 2, 3, 4, 6, 9}; /* rank 1: (1,2,3)(1,2,3)^T */
    double keep[6] = {7, 7, 7, 7, 7, 7};
    assert_true(vt_sym3_det(sing) == 0);
    assert_false(vt_sym3_inverse(sing, keep));
    assert_true(keep[0] == 7);
    double m0[6] = {1, 0, 0, 1, 0, 1}, m1[6] = {3, 1, 0, 3, 0, 3},
           m2[6] = {5, 0, 1, 5, 0, 5}, m3[6] = {7, -1, -1, 7, 4, 7}, out[6];
    vt_metric_mean4(m0, m1, m2, m3, out);
    double e[6] = {4, 0, 0, 4, 1, 4};
    assert_memory_equal(out, e, sizeof e);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_from_hessian_clamps),
        cmocka_unit_test(test_from_hessian_rotated),
        cmocka_unit_test(test_from_hessian_random_spd),
        cmocka_unit_test(test_field_quadratic),
        cmocka_unit_test(test_field_threads_identical),
        cmocka_unit_test(test_field_constant_and_invalid),
        cmocka_unit_test(test_field_sample),
        cmocka_unit_test(test_dot_and_endpoints),
        cmocka_unit_test(test_length_field_band),
        cmocka_unit_test(test_length_field_half),
        cmocka_unit_test(test_length_field_long),
        cmocka_unit_test(test_quality),
        cmocka_unit_test(test_nonconformity),
        cmocka_unit_test(test_sym3_and_mean),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
