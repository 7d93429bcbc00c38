/* Tests of the symmetric 3x3 eigen-solvers (core/eigen.h).
 *
 * Every decomposition is checked for the contract: ascending eigenvalues,
 * orthonormal right-handed eigenvectors, and reconstruction R D R^T = A to
 * 1e-12 relative to max |a_ij|.  Known spectra come from A = Q diag(d) Q^T
 * with a pseudo-random rotation Q, so eigenvalues and (simple) eigenvectors
 * are compared against their exact values too.  Both solvers run on every
 * fixture, and vt_sym3_spectrum is checked through the functions it
 * exists for: f(A) for f(x) = x, 1, x^2 must give A, I, A^2.
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include "eigen.h"

typedef void (*solver)(const double a[6], double w[3], double r[9]);
static const solver solvers[2] = {vt_sym3_eigen, vt_sym3_eigen_fast};

static double rnd(uint64_t *s)
{
    *s = *s * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*s >> 11) * (1.0 / 9007199254740992.0) * 2.0 - 1.0;
}

/* Rotation from a unit quaternion. */
static void random_rotation(uint64_t *s, double q[9])
{
    double a = rnd(s), b = rnd(s), c = rnd(s), d = rnd(s);
    double n = sqrt(a * a + b * b + c * c + d * d);
    a /= n, b /= n, c /= n, d /= n;
    double m[9] = {a * a + b * b - c * c - d * d, 2 * (b * c - a * d),
                   2 * (b * d + a * c),           2 * (b * c + a * d),
                   a * a - b * b + c * c - d * d, 2 * (c * d - a * b),
                   2 * (b * d - a * c),           2 * (c * d + a * b),
                   a * a - b * b - c * c + d * d};
    for (int i = 0; i < 9; i++)
        q[i] = m[i];
}

static void compose(const double q[9], const double d[3], double a[6])
{
    static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    for (int k = 0; k < 6; k++) {
        int i = idx[k][0], j = idx[k][1];
        a[k] = 0;
        for (int l = 0; l < 3; l++)
            a[k] += q[3 * i + l] * d[l] * q[3 * j + l];
    }
}

static double maxabs6(const double a[6])
{
    double m = 0;
    for (int i = 0; i < 6; i++)
        m = fmax(m, fabs(a[i]));
    return m;
}

/* Checks the contract; returns the relative reconstruction error. */
static double check_decomp(const double a[6], const double w[3], const double r[9])
{
    assert_true(w[0] <= w[1] && w[1] <= w[2]);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double d = 0;
            for (int k = 0; k < 3; k++)
                d += r[3 * k + i] * r[3 * k + j];
            assert_true(fabs(d - (i == j ? 1.0 : 0.0)) < 1e-13);
        }
    double det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6]) +
                 r[2] * (r[3] * r[7] - r[4] * r[6]);
    assert_true(fabs(det - 1.0) < 1e-13);
    double s = maxabs6(a);
    if (s == 0) {
        for (int i = 0; i < 3; i++)
            assert_true(w[i] == 0);
        return 0;
    }
    /* Divide by s before multiplying so that 1e300 inputs cannot overflow. */
    double ws[3] = {w[0] / s, w[1] / s, w[2] / s}, rec[6];
    compose(r, ws, rec);
    double err = 0;
    for (int k = 0; k < 6; k++)
        err = fmax(err, fabs(rec[k] - a[k] / s));
    assert_true(err < 1e-12);
    return err;
}

/* Checks vt_sym3_spectrum on a: f(A) for f = identity, 1 and square
 * against A, I and A^2; v an eigenvector; returns the eigenvalues sorted. */
static void check_spectrum(const double a[6], double ws[3])
{
    struct vt_sym3_spectrum sp;
    vt_sym3_spectrum(a, &sp);
    assert_true(sp.w[1] >= sp.w[2]);
    double s = maxabs6(a);
    if (s == 0) {
        for (int i = 0; i < 3; i++)
            assert_true(sp.w[i] == 0), ws[i] = 0;
        return;
    }
    double g[3] = {sp.w[0] / s, sp.w[1] / s, sp.w[2] / s}, out[6];
    vt_sym3_spectrum_apply(&sp, g, out);
    for (int k = 0; k < 6; k++)
        assert_true(fabs(out[k] - a[k] / s) < 1e-12);
    double one[3] = {1, 1, 1}, id[6] = {1, 0, 0, 1, 0, 1};
    vt_sym3_spectrum_apply(&sp, one, out);
    for (int k = 0; k < 6; k++)
        assert_true(fabs(out[k] - id[k]) < 1e-14);
    double sq[3] = {g[0] * g[0], g[1] * g[1], g[2] * g[2]}, a2[6];
    static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    double f[3][3] = {{a[0] / s, a[1] / s, a[2] / s},
                      {a[1] / s, a[3] / s, a[4] / s},
                      {a[2] / s, a[4] / s, a[5] / s}};
    for (int k = 0; k < 6; k++) {
        int i = idx[k][0], j = idx[k][1];
        a2[k] = f[i][0] * f[0][j] + f[i][1] * f[1][j] + f[i][2] * f[2][j];
    }
    vt_sym3_spectrum_apply(&sp, sq, out);
    for (int k = 0; k < 6; k++)
        assert_true(fabs(out[k] - a2[k]) < 1e-12);
    double nv = 0;
    for (int i = 0; i < 3; i++) {
        double av = f[i][0] * sp.v[0] + f[i][1] * sp.v[1] + f[i][2] * sp.v[2];
        assert_true(fabs(av - g[0] * sp.v[i]) < 1e-12);
        nv += sp.v[i] * sp.v[i];
    }
    assert_true(fabs(nv - 1) < 1e-14);
    ws[0] = sp.w[0], ws[1] = sp.w[1], ws[2] = sp.w[2];
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2 - i; j++)
            if (ws[j] > ws[j + 1]) {
                double t = ws[j];
                ws[j] = ws[j + 1];
                ws[j + 1] = t;
            }
}

/* Decomposes Q diag(d) Q^T with both solvers and checks eigenvalues to
 * tol_w * max|d| and, for simple eigenvalues, the eigenvector direction. */
static void check_known(const double q[9], const double d_sorted[3], double tol_w)
{
    double a[6];
    compose(q, d_sorted, a);
    double dm = fmax(fabs(d_sorted[0]), fmax(fabs(d_sorted[1]), fabs(d_sorted[2])));
    double ws[3];
    check_spectrum(a, ws);
    for (int i = 0; i < 3; i++)
        assert_true(fabs(ws[i] - d_sorted[i]) <= tol_w * dm);
    for (int sv = 0; sv < 2; sv++) {
        double w[3], r[9];
        solvers[sv](a, w, r);
        check_decomp(a, w, r);
        for (int i = 0; i < 3; i++)
            assert_true(fabs(w[i] - d_sorted[i]) <= tol_w * dm);
        for (int j = 0; j < 3; j++) {
            double gap = INFINITY;
            for (int k = 0; k < 3; k++)
                if (k != j)
                    gap = fmin(gap, fabs(d_sorted[k] - d_sorted[j]));
            if (gap < 1e-3 * dm)
                continue;
            double c = 0;
            for (int i = 0; i < 3; i++)
                c += r[3 * i + j] * q[3 * i + j];
            assert_true(fabs(fabs(c) - 1.0) < 1e-12);
        }
    }
}

static void test_diagonal(void **state)
{
    (void)state;
    double a[6] = {3, 0, 0, -1, 0, 2}, ws[3];
    check_spectrum(a, ws);
    assert_true(ws[0] == -1 && ws[1] == 2 && ws[2] == 3);
    for (int sv = 0; sv < 2; sv++) {
        double w[3], r[9];
        solvers[sv](a, w, r);
        check_decomp(a, w, r);
        assert_true(w[0] == -1 && w[1] == 2 && w[2] == 3);
        /* Eigenvectors are the axes y, z, x up to sign. */
        assert_true(fabs(fabs(r[3 * 1 + 0]) - 1) < 1e-15);
        assert_true(fabs(fabs(r[3 * 2 + 1]) - 1) < 1e-15);
        assert_true(fabs(fabs(r[3 * 0 + 2]) - 1) < 1e-15);
    }
}

static void test_repeated(void **state)
{
    (void)state;
    uint64_t s = 11;
    for (int it = 0; it < 200; it++) {
        double q[9];
        random_rotation(&s, q);
        double two_lo[3] = {2, 2, 5}, two_hi[3] = {-3, 4, 4}, neg[3] = {-7, -7, 1e-3};
        check_known(q, two_lo, 1e-14);
        check_known(q, two_hi, 1e-14);
        check_known(q, neg, 1e-14);
    }
    double a[6] = {4, 0, 0, 4, 0, 4};
    for (int sv = 0; sv < 2; sv++) {
        double w[3], r[9];
        solvers[sv](a, w, r);
        check_decomp(a, w, r);
        assert_true(w[0] == 4 && w[1] == 4 && w[2] == 4);
    }
    /* Three equal eigenvalues in a rotated frame carry rounding off the
     * diagonal: the solvers must still return 4, 4, 4. */
    double q[9], d[3] = {4, 4, 4};
    random_rotation(&s, q);
    check_known(q, d, 1e-14);
}

static void test_near_repeated(void **state)
{
    (void)state;
    uint64_t s = 5;
    for (int it = 0; it < 200; it++) {
        double q[9];
        random_rotation(&s, q);
        double d1[3] = {1, 1 + 1e-9, 3}, d2[3] = {1, 1 + 1e-13, 1 + 2e-13},
               d3[3] = {-1, 1e-8, 2e-8}, d4[3] = {1, 1 + 1e-6, 1 + 3e-6};
        check_known(q, d1, 1e-14);
        check_known(q, d2, 1e-14);
        check_known(q, d3, 1e-14);
        check_known(q, d4, 1e-14);
    }
}

static void test_zero_eigenvalues(void **state)
{
    (void)state;
    double z[6] = {0, 0, 0, 0, 0, 0}, zs[3];
    check_spectrum(z, zs);
    for (int sv = 0; sv < 2; sv++) {
        double w[3], r[9];
        solvers[sv](z, w, r);
        check_decomp(z, w, r);
    }
    uint64_t s = 3;
    for (int it = 0; it < 100; it++) {
        double q[9];
        random_rotation(&s, q);
        double rank1[3] = {0, 0, 2.5}, rank2[3] = {-1, 0, 0}, mixed[3] = {-2, 0, 3};
        check_known(q, rank1, 1e-14);
        check_known(q, rank2, 1e-14);
        check_known(q, mixed, 1e-14);
    }
}

static void test_random(void **state)
{
    (void)state;
    uint64_t s = 12345;
    double worst[2] = {0, 0}, agree = 0;
    for (int it = 0; it < 20000; it++) {
        double a[6];
        for (int k = 0; k < 6; k++)
            a[k] = rnd(&s);
        double w[2][3], r[2][9];
        for (int sv = 0; sv < 2; sv++) {
            solvers[sv](a, w[sv], r[sv]);
            worst[sv] = fmax(worst[sv], check_decomp(a, w[sv], r[sv]));
        }
        double ws[3];
        check_spectrum(a, ws);
        for (int i = 0; i < 3; i++) {
            agree = fmax(agree, fabs(w[0][i] - w[1][i]) / maxabs6(a));
            agree = fmax(agree, fabs(w[0][i] - ws[i]) / maxabs6(a));
        }
    }
    assert_true(worst[0] < 1e-14 && worst[1] < 1e-14);
    assert_true(agree < 1e-14);
    /* Known spectra with random rotations and random eigenvalues. */
    for (int it = 0; it < 2000; it++) {
        double q[9], d[3] = {rnd(&s), rnd(&s), rnd(&s)};
        random_rotation(&s, q);
        for (int i = 0; i < 2; i++)
            for (int j = 0; j < 2 - i; j++)
                if (d[j] > d[j + 1]) {
                    double t = d[j];
                    d[j] = d[j + 1];
                    d[j + 1] = t;
                }
        check_known(q, d, 1e-14);
    }
}

static void test_scales(void **state)
{
    (void)state;
    static const double scales[] = {1e-300, 1e-160, 1e-20, 1e20, 1e160, 1e300};
    uint64_t s = 99;
    for (int is = 0; is < 6; is++)
        for (int it = 0; it < 500; it++) {
            double a[6], base[6], w[3], r[9], w1[3], r1[9];
            for (int k = 0; k < 6; k++) {
                base[k] = rnd(&s);
                a[k] = base[k] * scales[is];
            }
            double ws[3];
            check_spectrum(a, ws);
            for (int sv = 0; sv < 2; sv++) {
                solvers[sv](a, w, r);
                check_decomp(a, w, r);
                for (int i = 0; i < 3; i++)
                    assert_true(fabs(ws[i] - w[i]) < 1e-14 * maxabs6(a));
                /* Scaling is exact up to rounding of a = base * scale. */
                solvers[sv](base, w1, r1);
                for (int i = 0; i < 3; i++)
                    assert_true(fabs(w[i] / scales[is] - w1[i]) < 1e-14 * maxabs6(base));
            }
        }
    /* Mixed magnitudes: a huge eigenvalue next to tiny ones. */
    double q[9], d[3] = {1e-200, 1e-100, 1e100};
    random_rotation(&s, q);
    double a[6];
    compose(q, d, a);
    for (int sv = 0; sv < 2; sv++) {
        double w[3], r[9];
        solvers[sv](a, w, r);
        check_decomp(a, w, r);
        assert_true(fabs(w[2] - 1e100) < 1e-14 * 1e100);
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_diagonal),      cmocka_unit_test(test_repeated),
        cmocka_unit_test(test_near_repeated), cmocka_unit_test(test_zero_eigenvalues),
        cmocka_unit_test(test_random),        cmocka_unit_test(test_scales),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
