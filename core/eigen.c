/* Symmetric 3x3 eigen-decomposition; see eigen.h for the contract.
 *
 * Both solvers first multiply the matrix by a power of two that brings its
 * largest entry into [0.5, 1): the scaling is exact, keeps squares away from
 * underflow and overflow, and is undone exactly on the eigenvalues.
 *
 * Jacobi: classic cyclic sweeps over (0,1), (0,2), (1,2) with the rotation of
 * Numerical Recipes (tau form, which accumulates little rounding), zeroing an
 * off-diagonal entry outright once it no longer changes either diagonal entry
 * it couples; for 3x3 this converges quadratically in 4 to 6 sweeps.
 *
 * Closed form: A = q I + B with q = tr A / 3; with p = ||B||_F / sqrt 6 the
 * matrix C = B / p is traceless with ||C||_F^2 = 6, so its eigenvalues are
 * the roots 2 cos(phi + 2 pi k / 3) of mu^3 - 3 mu - 2 r, r = det C / 2,
 * phi = acos(r) / 3.  For r >= 0 the largest root is the isolated one, for
 * r < 0 the smallest: either way it is at least sqrt 3 away from the others,
 * and mu = +-2 cos(acos(|r|) / 3) is a smooth function of r on [0, 1] (the
 * Chebyshev relation 4c^3 - 3c = r has a simple root there), unlike the
 * other two roots, which have a square-root sensitivity at r = +-1.  The
 * eigenvector of that root is the longest cross product of two rows of
 * C - mu I (a rank-2 matrix whose non-zero singular values are >= sqrt 3),
 * and the other two eigenpairs come from one exact Jacobi rotation of the
 * 2x2 restriction to the orthogonal plane, which is stable for any gap.
 */
#include "eigen.h"

#include <math.h>
#include <stdbool.h>

/* Power of two that brings max |a_i| into [0.5, 1), or 1 when max |a_i| is
 * within 2^+-250, where squares and cubes are safe without scaling. */
static double pow2_scale(const double *a, int n)
{
    double m = 0;
    for (int i = 0; i < n; i++) {
        double t = fabs(a[i]);
        m = t > m ? t : m;
    }
    if (m == 0 || !isfinite(m) || (m > 0x1p-250 && m < 0x1p250))
        return 1.0;
    int e;
    frexp(m, &e);
    return ldexp(1.0, -e);
}

/* Ascending order of (w, column of r), then a right-handed frame. */
static void sort_and_orient(double w[3], double r[9])
{
    for (int i = 0; i < 2; i++) {
        int k = i;
        for (int j = i + 1; j < 3; j++)
            if (w[j] < w[k])
                k = j;
        if (k != i) {
            double t = w[i];
            w[i] = w[k];
            w[k] = t;
            for (int c = 0; c < 3; c++) {
                t = r[3 * c + i];
                r[3 * c + i] = r[3 * c + k];
                r[3 * c + k] = t;
            }
        }
    }
    double det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6]) +
                 r[2] * (r[3] * r[7] - r[4] * r[6]);
    if (det < 0)
        for (int c = 0; c < 3; c++)
            r[3 * c + 2] = -r[3 * c + 2];
}

static void set_identity(double r[9])
{
    for (int i = 0; i < 9; i++)
        r[i] = (i % 4 == 0) ? 1.0 : 0.0;
}

/* One Jacobi rotation zeroing a[p][q]; v accumulates the eigenvectors. */
static void jacobi_rotate(double a[3][3], double v[3][3], int p, int q)
{
    double apq = a[p][q];
    double g = 100.0 * fabs(apq);
    double h = a[q][q] - a[p][p];
    double t;
    if (fabs(h) + g == fabs(h)) {
        t = apq / h;
    } else {
        double theta = 0.5 * h / apq;
        t = 1.0 / (fabs(theta) + sqrt(1.0 + theta * theta));
        if (theta < 0)
            t = -t;
    }
    double c = 1.0 / sqrt(1.0 + t * t), s = t * c, tau = s / (1.0 + c);
    a[p][p] -= t * apq;
    a[q][q] += t * apq;
    a[p][q] = a[q][p] = 0;
    int r = 3 - p - q;
    double arp = a[r][p], arq = a[r][q];
    a[r][p] = a[p][r] = arp - s * (arq + arp * tau);
    a[r][q] = a[q][r] = arq + s * (arp - arq * tau);
    for (int k = 0; k < 3; k++) {
        double vp = v[k][p], vq = v[k][q];
        v[k][p] = vp - s * (vq + vp * tau);
        v[k][q] = vq + s * (vp - vq * tau);
    }
}

void vt_sym3_eigen(const double a6[6], double w[3], double r[9])
{
    double sc = pow2_scale(a6, 6);
    double a[3][3] = {{a6[0] * sc, a6[1] * sc, a6[2] * sc},
                      {a6[1] * sc, a6[3] * sc, a6[4] * sc},
                      {a6[2] * sc, a6[4] * sc, a6[5] * sc}};
    double v[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    static const int pq[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    for (int sweep = 0; sweep < 60; sweep++) {
        if (a[0][1] == 0 && a[0][2] == 0 && a[1][2] == 0)
            break;
        for (int k = 0; k < 3; k++) {
            int p = pq[k][0], q = pq[k][1];
            double g = 100.0 * fabs(a[p][q]);
            if (g == 0)
                continue;
            /* Negligible against both diagonals: rotating would change
             * nothing representable, so drop it to end the sweeps. */
            if (fabs(a[p][p]) + g == fabs(a[p][p]) && fabs(a[q][q]) + g == fabs(a[q][q])) {
                a[p][q] = a[q][p] = 0;
                continue;
            }
            jacobi_rotate(a, v, p, q);
        }
    }
    for (int i = 0; i < 3; i++) {
        w[i] = a[i][i] / sc;
        for (int j = 0; j < 3; j++)
            r[3 * i + j] = v[i][j];
    }
    sort_and_orient(w, r);
}

static void cross(const double a[3], const double b[3], double c[3])
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static double dot3(const double a[3], const double b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* Unit eigenvector of the symmetric c (3x3 rows) for its simple eigenvalue
 * mu: the longest cross product of two rows of c - mu I. */
static void null_vector(double c[3][3], double mu, double v[3])
{
    double m[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            m[i][j] = c[i][j] - (i == j ? mu : 0.0);
    double x[3][3];
    cross(m[0], m[1], x[0]);
    cross(m[0], m[2], x[1]);
    cross(m[1], m[2], x[2]);
    int best = 0;
    double nb = dot3(x[0], x[0]);
    for (int k = 1; k < 3; k++) {
        double n = dot3(x[k], x[k]);
        if (n > nb) {
            nb = n;
            best = k;
        }
    }
    double inv = 1.0 / sqrt(nb);
    for (int i = 0; i < 3; i++)
        v[i] = x[best][i] * inv;
}

/* Unit u orthogonal to the unit v, from the axis least aligned with v. */
static void orthogonal_unit(const double v[3], double u[3])
{
    double ax = fabs(v[0]), ay = fabs(v[1]), az = fabs(v[2]);
    if (ax <= ay && ax <= az) {
        u[0] = 0, u[1] = -v[2], u[2] = v[1];
    } else if (ay <= az) {
        u[0] = v[2], u[1] = 0, u[2] = -v[0];
    } else {
        u[0] = -v[1], u[1] = v[0], u[2] = 0;
    }
    double inv = 1.0 / sqrt(dot3(u, u));
    for (int i = 0; i < 3; i++)
        u[i] *= inv;
}

/* The root 2 cos(acos(r) / 3) in [sqrt 3, 2] of mu^3 - 3 mu - 2 r, r in
 * [0, 1]: a quartic fit (error < 2e-5) and two Newton steps, which square
 * the error twice (f''/2f' < 0.7 there), to full precision without the cost
 * of acos and cos. */
static double isolated_root(double r)
{
    double mu = 1.732068862 +
                r * (0.3327526048 + r * (-0.09171438665 + r * (0.03500866709 -
                                                              r * 0.008129348738)));
    for (int it = 0; it < 2; it++)
        mu -= (mu * (mu * mu - 3.0) - 2.0 * r) / (3.0 * (mu * mu - 1.0));
    return mu;
}

static void matvec(double c[3][3], const double x[3], double y[3])
{
    for (int i = 0; i < 3; i++)
        y[i] = dot3(c[i], x);
}

void vt_sym3_eigen_fast(const double a6[6], double w[3], double r[9])
{
    /* Axis-aligned structures give diagonal Hessians: answer them exactly. */
    if (a6[1] == 0 && a6[2] == 0 && a6[4] == 0) {
        w[0] = a6[0], w[1] = a6[3], w[2] = a6[5];
        set_identity(r);
        sort_and_orient(w, r);
        return;
    }
    double sc = pow2_scale(a6, 6);
    double q = (a6[0] + a6[3] + a6[5]) * sc / 3.0;
    double b6[6] = {a6[0] * sc - q, a6[1] * sc, a6[2] * sc,
                    a6[3] * sc - q, a6[4] * sc, a6[5] * sc - q};
    if (b6[0] == 0 && b6[1] == 0 && b6[2] == 0 && b6[3] == 0 && b6[4] == 0 && b6[5] == 0) {
        w[0] = w[1] = w[2] = q / sc;
        set_identity(r);
        return;
    }
    double sb = pow2_scale(b6, 6);
    double c[3][3] = {{b6[0] * sb, b6[1] * sb, b6[2] * sb},
                      {b6[1] * sb, b6[3] * sb, b6[4] * sb},
                      {b6[2] * sb, b6[4] * sb, b6[5] * sb}};
    double p2 = (c[0][0] * c[0][0] + c[1][1] * c[1][1] + c[2][2] * c[2][2] +
                 2.0 * (c[0][1] * c[0][1] + c[0][2] * c[0][2] + c[1][2] * c[1][2])) /
                6.0;
    double p = sqrt(p2);
    double det = c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[1][2]) -
                 c[0][1] * (c[0][1] * c[2][2] - c[1][2] * c[0][2]) +
                 c[0][2] * (c[0][1] * c[1][2] - c[1][1] * c[0][2]);
    double rr = fabs(det / (2.0 * p2 * p));
    double mu = isolated_root(rr > 1.0 ? 1.0 : rr) * (det >= 0 ? p : -p);

    double v[3], u[3], t[3], cv[3];
    null_vector(c, mu, v);
    /* The Rayleigh quotient is accurate to second order in the error of v. */
    matvec(c, v, cv);
    double lv = dot3(v, cv);
    orthogonal_unit(v, u);
    cross(v, u, t);
    double cu[3], ct[3];
    matvec(c, u, cu);
    matvec(c, t, ct);
    double al = dot3(u, cu), be = dot3(u, ct), ga = dot3(t, ct);
    double cs = 1.0, sn = 0.0, tt = 0.0;
    if (be != 0) {
        double theta = 0.5 * (ga - al) / be;
        tt = fabs(theta) > 1e150 ? 0.5 / theta
                                 : (theta >= 0 ? 1.0 : -1.0) /
                                       (fabs(theta) + sqrt(1.0 + theta * theta));
        cs = 1.0 / sqrt(1.0 + tt * tt);
        sn = tt * cs;
    }
    double l1 = al - tt * be, l2 = ga + tt * be;
    double inv_sb = 1.0 / sb, inv_sc = 1.0 / sc;
    w[0] = (lv * inv_sb + q) * inv_sc;
    w[1] = (l1 * inv_sb + q) * inv_sc;
    w[2] = (l2 * inv_sb + q) * inv_sc;
    for (int i = 0; i < 3; i++) {
        r[3 * i + 0] = v[i];
        r[3 * i + 1] = cs * u[i] - sn * t[i];
        r[3 * i + 2] = sn * u[i] + cs * t[i];
    }
    sort_and_orient(w, r);
}
