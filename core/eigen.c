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
#include <stddef.h>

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

/* Like pow2_scale, also returning the exact inverse. */
static double pow2_scale_inv(const double *a, int n, double *inv)
{
    double sc = pow2_scale(a, n);
    *inv = sc == 1.0 ? 1.0 : 1.0 / sc; /* exact: a power of two */
    return sc;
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
            if (fabs(a[p][p]) + g == fabs(a[p][p]) &&
                fabs(a[q][q]) + g == fabs(a[q][q])) {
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
    double m00 = c[0][0] - mu, m01 = c[0][1], m02 = c[0][2];
    double m11 = c[1][1] - mu, m12 = c[1][2], m22 = c[2][2] - mu;
    /* Rows r0 = (m00 m01 m02), r1 = (m01 m11 m12), r2 = (m02 m12 m22). */
    double x0[3] = {m01 * m12 - m02 * m11, m02 * m01 - m00 * m12, m00 * m11 - m01 * m01};
    double x1[3] = {m01 * m22 - m02 * m12, m02 * m02 - m00 * m22, m00 * m12 - m01 * m02};
    double x2[3] = {m11 * m22 - m12 * m12, m12 * m02 - m01 * m22, m01 * m12 - m11 * m02};
    double n0 = dot3(x0, x0), n1 = dot3(x1, x1), n2 = dot3(x2, x2);
    const double *x = x0;
    double nb = n0;
    if (n1 > nb)
        x = x1, nb = n1;
    if (n2 > nb)
        x = x2, nb = n2;
    double inv = 1.0 / sqrt(nb);
    v[0] = x[0] * inv, v[1] = x[1] * inv, v[2] = x[2] * inv;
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
 * [0, 1], without the cost of acos and cos: a quartic fit (error < 2e-5),
 * then Newton steps with the derivative frozen at the start, each of which
 * multiplies the error by |1 - f'(mu)/f'(mu0)| < 3e-5; three reach full
 * precision with a single division. */
static double isolated_root(double r)
{
    double mu = 1.732068862 +
                r * (0.3327526048 +
                     r * (-0.09171438665 + r * (0.03500866709 - r * 0.008129348738)));
    double inv_fp = 1.0 / (3.0 * (mu * mu - 1.0));
    for (int it = 0; it < 3; it++)
        mu -= (mu * (mu * mu - 3.0) - 2.0 * r) * inv_fp;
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
    double isc, isb;
    double sc = pow2_scale_inv(a6, 6, &isc);
    double q = (a6[0] + a6[3] + a6[5]) * sc / 3.0;
    double b6[6] = {a6[0] * sc - q, a6[1] * sc, a6[2] * sc,
                    a6[3] * sc - q, a6[4] * sc, a6[5] * sc - q};
    if (b6[0] == 0 && b6[1] == 0 && b6[2] == 0 && b6[3] == 0 && b6[4] == 0 &&
        b6[5] == 0) {
        w[0] = w[1] = w[2] = q * isc;
        set_identity(r);
        return;
    }
    double sb = pow2_scale_inv(b6, 6, &isb);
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
        tt = fabs(theta) > 1e150
                 ? 0.5 / theta
                 : (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(1.0 + theta * theta));
        cs = 1.0 / sqrt(1.0 + tt * tt);
        sn = tt * cs;
    }
    double l1 = al - tt * be, l2 = ga + tt * be;
    w[0] = (lv * isb + q) * isc;
    w[1] = (l1 * isb + q) * isc;
    w[2] = (l2 * isb + q) * isc;
    for (int i = 0; i < 3; i++) {
        r[3 * i + 0] = v[i];
        r[3 * i + 1] = cs * u[i] - sn * t[i];
        r[3 * i + 2] = sn * u[i] + cs * t[i];
    }
    sort_and_orient(w, r);
}

/* State of one matrix between the stages of vt_sym3_spectrum_n. */
struct spec_state {
    double c[3][3];     /* deviator, scaled */
    double q, isb, isc; /* A = (c / sb + q I) / sc, isb = 1/sb, isc = 1/sc */
    double p, rr, sgn;  /* |C| / sqrt 6 in c units, |det C| / 2, sign of det */
    double mu;          /* isolated eigenvalue of c */
    bool done;          /* answered by a special case in stage 1 */
};

/* Stage 1: special cases (diagonal, multiple of I) answered exactly, else
 * the scaled deviator and the cubic's invariants. */
static void spec_stage1(const double a6[6], struct spec_state *t,
                        struct vt_sym3_spectrum *s)
{
    t->done = true;
    if (a6[1] == 0 && a6[2] == 0 && a6[4] == 0) {
        double hi = a6[3] > a6[5] ? a6[3] : a6[5], lo = a6[3] > a6[5] ? a6[5] : a6[3];
        double sg = a6[3] > a6[5] ? 1.0 : (a6[3] < a6[5] ? -1.0 : 0.0);
        *s = (struct vt_sym3_spectrum){{a6[0], hi, lo}, {1, 0, 0}, {0, 0, 0, sg, 0, -sg}};
        return;
    }
    double isc, isb;
    double sc = pow2_scale_inv(a6, 6, &isc);
    double q = (a6[0] + a6[3] + a6[5]) * sc * (1.0 / 3.0);
    double b6[6] = {a6[0] * sc - q, a6[1] * sc, a6[2] * sc,
                    a6[3] * sc - q, a6[4] * sc, a6[5] * sc - q};
    if (b6[0] == 0 && b6[1] == 0 && b6[2] == 0 && b6[3] == 0 && b6[4] == 0 &&
        b6[5] == 0) {
        double w = q * isc;
        *s = (struct vt_sym3_spectrum){{w, w, w}, {1, 0, 0}, {0, 0, 0, 0, 0, 0}};
        return;
    }
    double sb = pow2_scale_inv(b6, 6, &isb);
    double(*c)[3] = t->c;
    c[0][0] = b6[0] * sb, c[0][1] = c[1][0] = b6[1] * sb, c[0][2] = c[2][0] = b6[2] * sb;
    c[1][1] = b6[3] * sb, c[1][2] = c[2][1] = b6[4] * sb, c[2][2] = b6[5] * sb;
    /* Constant reciprocals: a division is as slow as a square root. */
    double p2 = (c[0][0] * c[0][0] + c[1][1] * c[1][1] + c[2][2] * c[2][2] +
                 2.0 * (c[0][1] * c[0][1] + c[0][2] * c[0][2] + c[1][2] * c[1][2])) *
                (1.0 / 6.0);
    double p = sqrt(p2);
    double det = c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[1][2]) -
                 c[0][1] * (c[0][1] * c[2][2] - c[1][2] * c[0][2]) +
                 c[0][2] * (c[0][1] * c[1][2] - c[1][1] * c[0][2]);
    double rr = fabs(det / (2.0 * p2 * p));
    t->q = q, t->isb = isb, t->isc = isc;
    t->p = p, t->rr = rr > 1.0 ? 1.0 : rr, t->sgn = det >= 0 ? 1.0 : -1.0;
    t->done = false;
}

/* Stage 3: eigenvector of the isolated root, then the pair through its
 * deviator in the orthogonal plane.  The pair lives in the plane
 * Q = I - v v^T: Cp = c - lv v v^T has eigenvalues l1, l2, 0, so
 * l1 + l2 = tr Cp, and D = Cp - m Q (m the pair's mean) has eigenvalues +-h
 * with ||D||_F^2 = 2 h^2.  D's entries carry absolute errors of a few ulps
 * of p, so h does too: no square root of a cancelling discriminant. */
static void spec_stage3(struct spec_state *t, struct vt_sym3_spectrum *s)
{
    double v[3], cv[3];
    null_vector(t->c, t->mu, v);
    matvec(t->c, v, cv);
    double lv = dot3(v, cv);
    double(*c)[3] = t->c;
    double vxx = v[0] * v[0], vxy = v[0] * v[1], vxz = v[0] * v[2];
    double vyy = v[1] * v[1], vyz = v[1] * v[2], vzz = v[2] * v[2];
    double cp0 = c[0][0] - lv * vxx, cp1 = c[0][1] - lv * vxy, cp2 = c[0][2] - lv * vxz;
    double cp3 = c[1][1] - lv * vyy, cp4 = c[1][2] - lv * vyz, cp5 = c[2][2] - lv * vzz;
    double m = 0.5 * (cp0 + cp3 + cp5);
    double d0 = cp0 - m * (1.0 - vxx), d1 = cp1 + m * vxy, d2 = cp2 + m * vxz;
    double d3 = cp3 - m * (1.0 - vyy), d4 = cp4 + m * vyz, d5 = cp5 - m * (1.0 - vzz);
    double h =
        sqrt(0.5 * (d0 * d0 + d3 * d3 + d5 * d5 + 2.0 * (d1 * d1 + d2 * d2 + d4 * d4)));
    double ih = h > 0 ? 1.0 / h : 0.0;
    s->w[0] = (lv * t->isb + t->q) * t->isc;
    s->w[1] = ((m + h) * t->isb + t->q) * t->isc;
    s->w[2] = ((m - h) * t->isb + t->q) * t->isc;
    s->v[0] = v[0], s->v[1] = v[1], s->v[2] = v[2];
    s->dp[0] = d0 * ih, s->dp[1] = d1 * ih, s->dp[2] = d2 * ih;
    s->dp[3] = d3 * ih, s->dp[4] = d4 * ih, s->dp[5] = d5 * ih;
}

enum { SPEC_BATCH = 32 };

/* The work is split into stages, each a loop over a batch of matrices:
 * one matrix is a long chain of dependent divisions and square roots, and
 * short independent loop bodies let the processor overlap several of them.
 * Every matrix goes through the same operations as alone, so the result
 * does not depend on n or on a matrix's neighbours. */
void vt_sym3_spectrum_n(int n, const double *a, struct vt_sym3_spectrum *s)
{
    struct spec_state t[SPEC_BATCH];
    for (int b0 = 0; b0 < n; b0 += SPEC_BATCH) {
        int nb = n - b0 < SPEC_BATCH ? n - b0 : SPEC_BATCH;
        for (int i = 0; i < nb; i++)
            spec_stage1(a + 6 * (size_t)(b0 + i), &t[i], &s[b0 + i]);
        for (int i = 0; i < nb; i++)
            if (!t[i].done)
                t[i].mu = isolated_root(t[i].rr) * t[i].sgn * t[i].p;
        for (int i = 0; i < nb; i++)
            if (!t[i].done)
                spec_stage3(&t[i], &s[b0 + i]);
    }
}

void vt_sym3_spectrum(const double a6[6], struct vt_sym3_spectrum *s)
{
    vt_sym3_spectrum_n(1, a6, s);
}

void vt_sym3_spectrum_apply(const struct vt_sym3_spectrum *s, const double g[3],
                            double out[6])
{
    static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    double mean = 0.5 * (g[1] + g[2]), half = 0.5 * (g[1] - g[2]), gv = g[0] - mean;
    for (int k = 0; k < 6; k++) {
        int i = idx[k][0], j = idx[k][1];
        out[k] = gv * s->v[i] * s->v[j] + half * s->dp[k] + (i == j ? mean : 0.0);
    }
}
