/* Hessian recovery by quadratic fitting; see hessian.h for the maths.
 *
 * Grid passes.  For output slab k the z filter needs the y-filtered slabs of
 * its z window; those live in a ring of W = 2r+1 slots indexed by slab mod W
 * and tagged with the slab they hold.  Windows are contiguous ranges of at
 * most W indices that only move forward with k, so each slab is y-filtered
 * once per call and the slots of one window never collide.  The y filter
 * reads x-filtered rows from a ring of W rows built the same way.  A call
 * for slabs [k0, k1) recomputes the W-1 slabs it shares with its
 * neighbours' ranges, which is what makes the results independent of how
 * the slabs are split between threads.
 *
 * Pass outputs (x pass: S, D, L of each row; y pass: the six products the z
 * pass needs) are named by the kernel per axis, e.g. LS = L_x S_y.
 */
#include "hessian.h"

#include <math.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"

enum { KS = 0, KD = 1, KL = 2 };

struct axis {
    int n, w;  /* grid size, kernel stride (2r+1) */
    int *lo;   /* first index of the window of index i */
    int *len;  /* window length */
    double *k; /* n * 3 * w: S, D, L weights of index i */
};

struct vt_hessian_plan {
    int rings, w;
    struct axis ax[3];
};

/* Discrete orthogonal polynomials on the window points x_t = (lo + t - i) h:
 * S = 1/m, D = p1/|p1|^2, L = 2 p2/|p2|^2 (the factor 2 of H_aa = 2 a_aa
 * folded in); D and L are zero when the window cannot determine them. */
static void axis_kernels(int i, int lo, int m, double h, double *ks, double *kd,
                         double *kl)
{
    double x[5], p1[5], p2[5];
    double sx = 0, sx2 = 0;
    for (int t = 0; t < m; t++) {
        x[t] = (double)(lo + t - i) * h;
        sx += x[t];
        sx2 += x[t] * x[t];
        ks[t] = 1.0 / m;
        kd[t] = kl[t] = 0;
    }
    if (m < 2)
        return;
    double mean = sx / m, n1 = 0;
    for (int t = 0; t < m; t++) {
        p1[t] = x[t] - mean;
        n1 += p1[t] * p1[t];
    }
    for (int t = 0; t < m; t++)
        kd[t] = p1[t] / n1;
    if (m < 3)
        return;
    double c0 = sx2 / m, c1 = 0, n2 = 0;
    for (int t = 0; t < m; t++)
        c1 += x[t] * x[t] * p1[t];
    c1 /= n1;
    for (int t = 0; t < m; t++) {
        p2[t] = x[t] * x[t] - c0 - c1 * p1[t];
        n2 += p2[t] * p2[t];
    }
    for (int t = 0; t < m; t++)
        kl[t] = 2.0 * p2[t] / n2;
}

static enum vt_status axis_init(struct axis *a, int n, double h, int r)
{
    a->n = n;
    a->w = 2 * r + 1;
    a->lo = malloc((size_t)n * sizeof *a->lo);
    a->len = malloc((size_t)n * sizeof *a->len);
    a->k = calloc((size_t)n * 3 * (size_t)a->w, sizeof *a->k);
    if (!a->lo || !a->len || !a->k)
        return VT_ENOMEM;
    for (int i = 0; i < n; i++) {
        int lo = i - r < 0 ? 0 : i - r;
        int hi = i + r > n - 1 ? n - 1 : i + r;
        /* Two samples cannot carry x^2: shift to three one-sided ones. */
        if (hi - lo + 1 < 3 && n >= 3) {
            if (lo == 0)
                hi = 2;
            else
                lo = n - 3;
        }
        a->lo[i] = lo;
        a->len[i] = hi - lo + 1;
        double *k = a->k + (size_t)i * 3 * a->w;
        axis_kernels(i, lo, hi - lo + 1, h, k, k + a->w, k + 2 * a->w);
    }
    return VT_OK;
}

static void axis_free(struct axis *a)
{
    free(a->lo);
    free(a->len);
    free(a->k);
}

enum vt_status vt_hessian_plan_create(struct vt_hessian_plan **out, int nx, int ny,
                                      int nz, const double spacing_mm[3], int rings)
{
    if (!out || nx < 1 || ny < 1 || nz < 1 || !spacing_mm || (rings != 1 && rings != 2))
        return VT_EINVAL;
    for (int d = 0; d < 3; d++)
        if (!(spacing_mm[d] > 0) || !isfinite(spacing_mm[d]))
            return VT_EINVAL;
    struct vt_hessian_plan *p = calloc(1, sizeof *p);
    if (!p)
        return VT_ENOMEM;
    p->rings = rings;
    p->w = 2 * rings + 1;
    const int n[3] = {nx, ny, nz};
    for (int d = 0; d < 3; d++)
        if (axis_init(&p->ax[d], n[d], spacing_mm[d], rings) != VT_OK) {
            vt_hessian_plan_destroy(p);
            return VT_ENOMEM;
        }
    *out = p;
    return VT_OK;
}

void vt_hessian_plan_destroy(struct vt_hessian_plan *plan)
{
    if (!plan)
        return;
    for (int d = 0; d < 3; d++)
        axis_free(&plan->ax[d]);
    free(plan);
}

/* Scratch layout of one vt_hessian_grid_rows call, in doubles. */
struct scratch {
    double *f;  /* nx: one input row as F */
    double *xr; /* w rows * 3 kernels * nx */
    double *ys; /* w slabs * 6 products * nx*ny */
    double *hz; /* 6 * nx: output row */
    int *xtag;  /* w: row held by each x slot */
    int *ytag;  /* w: slab held by each y slot */
};

static size_t scratch_doubles(const struct vt_hessian_plan *p)
{
    size_t nx = (size_t)p->ax[0].n, ny = (size_t)p->ax[1].n, w = (size_t)p->w;
    return nx + w * 3 * nx + w * 6 * nx * ny + 6 * nx;
}

size_t vt_hessian_scratch_bytes(const struct vt_hessian_plan *plan)
{
    return scratch_doubles(plan) * sizeof(double) + 2 * (size_t)plan->w * sizeof(int);
}

/* x pass of row (j, k) into x slot `slot`: S, D, L of every voxel. */
static void x_pass(const struct vt_hessian_plan *p, const float *data, double offset,
                   double scale, int j, int k, struct scratch *s, int slot)
{
    const struct axis *a = &p->ax[0];
    int nx = a->n, w = p->w, r = p->rings;
    const float *row = data + (size_t)nx * ((size_t)j + (size_t)p->ax[1].n * (size_t)k);
    for (int i = 0; i < nx; i++)
        s->f[i] = ((double)row[i] - offset) * scale;
    double *xs = s->xr + (size_t)slot * 3 * nx, *xd = xs + nx, *xl = xd + nx;
    /* Interior voxels share one kernel: a tap-outer loop that vectorises. */
    int i0 = r < nx ? r : nx, i1 = nx - r > i0 ? nx - r : i0;
    if (i1 > i0) {
        const double *kw = a->k + (size_t)i0 * 3 * w;
        for (int i = i0; i < i1; i++)
            xs[i] = xd[i] = xl[i] = 0;
        for (int t = 0; t < w; t++) {
            double ws = kw[t], wd = kw[w + t], wl = kw[2 * w + t];
            const double *fi = s->f + t - r;
            for (int i = i0; i < i1; i++) {
                xs[i] += ws * fi[i];
                xd[i] += wd * fi[i];
                xl[i] += wl * fi[i];
            }
        }
    }
    for (int i = 0; i < nx; i++) {
        if (i == i0 && i1 > i0)
            i = i1;
        if (i >= nx)
            break;
        const double *kw = a->k + (size_t)i * 3 * w;
        const double *fi = s->f + a->lo[i];
        double vs = 0, vd = 0, vl = 0;
        for (int t = 0; t < a->len[i]; t++) {
            vs += kw[t] * fi[t];
            vd += kw[w + t] * fi[t];
            vl += kw[2 * w + t] * fi[t];
        }
        xs[i] = vs, xd[i] = vd, xl[i] = vl;
    }
}

/* y pass of slab k into y slot `slot`. */
static void y_pass(const struct vt_hessian_plan *p, const float *data, double offset,
                   double scale, int k, struct scratch *s, int slot)
{
    int nx = p->ax[0].n, ny = p->ax[1].n, w = p->w;
    size_t nxy = (size_t)nx * (size_t)ny;
    const struct axis *a = &p->ax[1];
    for (int t = 0; t < w; t++)
        s->xtag[t] = -1;
    double *ys = s->ys + (size_t)slot * 6 * nxy;
    for (int j = 0; j < ny; j++) {
        double *o[6];
        for (int c = 0; c < 6; c++) {
            o[c] = ys + c * nxy + (size_t)j * nx;
            memset(o[c], 0, (size_t)nx * sizeof(double));
        }
        const double *kw = a->k + (size_t)j * 3 * w;
        for (int t = 0; t < a->len[j]; t++) {
            int jj = a->lo[j] + t, xslot = jj % w;
            if (s->xtag[xslot] != jj) {
                x_pass(p, data, offset, scale, jj, k, s, xslot);
                s->xtag[xslot] = jj;
            }
            const double *xs = s->xr + (size_t)xslot * 3 * nx, *xd = xs + nx,
                         *xl = xd + nx;
            double ws = kw[t], wd = kw[w + t], wl = kw[2 * w + t];
            /* o: LS, SL, SS, DD, DS, SD */
            for (int i = 0; i < nx; i++) {
                o[0][i] += ws * xl[i];
                o[1][i] += wl * xs[i];
                o[2][i] += ws * xs[i];
                o[3][i] += wd * xd[i];
                o[4][i] += ws * xd[i];
                o[5][i] += wd * xs[i];
            }
        }
    }
}

enum vt_status vt_hessian_grid_rows(const struct vt_hessian_plan *p, const float *data,
                                    double offset, double scale, int k0, int k1,
                                    vt_hessian_row_fn fn, void *ctx)
{
    if (!p || !data || !fn || k0 < 0 || k1 < k0 || k1 > p->ax[2].n)
        return VT_EINVAL;
    if (k0 == k1)
        return VT_OK;
    int nx = p->ax[0].n, ny = p->ax[1].n, w = p->w;
    size_t nxy = (size_t)nx * (size_t)ny;
    double *buf = vt_big_alloc(scratch_doubles(p) * sizeof(double));
    int *tags = malloc(2 * (size_t)w * sizeof(int));
    if (!buf || !tags) {
        free(buf);
        free(tags);
        return VT_ENOMEM;
    }
    struct scratch s = {.f = buf, .xtag = tags, .ytag = tags + w};
    s.xr = s.f + nx;
    s.ys = s.xr + (size_t)w * 3 * nx;
    s.hz = s.ys + (size_t)w * 6 * nxy;
    for (int t = 0; t < w; t++)
        s.ytag[t] = -1;
    const struct axis *az = &p->ax[2];
    /* Which y-pass product each component takes, and its z kernel. */
    static const int prod[6] = {0, 3, 4, 1, 5, 2};
    static const int zker[6] = {KS, KS, KD, KS, KD, KL};
    for (int k = k0; k < k1; k++) {
        int slots[5];
        for (int t = 0; t < az->len[k]; t++) {
            int kk = az->lo[k] + t;
            slots[t] = kk % w;
            if (s.ytag[slots[t]] != kk) {
                y_pass(p, data, offset, scale, kk, &s, slots[t]);
                s.ytag[slots[t]] = kk;
            }
        }
        const double *kw = az->k + (size_t)k * 3 * w;
        for (int j = 0; j < ny; j++) {
            double *h[6];
            for (int c = 0; c < 6; c++) {
                h[c] = s.hz + (size_t)c * nx;
                const double *wz = kw + zker[c] * w;
                for (int i = 0; i < nx; i++)
                    h[c][i] = 0;
                for (int t = 0; t < az->len[k]; t++) {
                    const double *y =
                        s.ys + ((size_t)slots[t] * 6 + prod[c]) * nxy + (size_t)j * nx;
                    double wt = wz[t];
                    for (int i = 0; i < nx; i++)
                        h[c][i] += wt * y[i];
                }
            }
            fn(ctx, j, k, (const double *const *)h);
        }
    }
    free(buf);
    free(tags);
    return VT_OK;
}

void vt_hessian_grid_voxel(const struct vt_hessian_plan *p, const float *data,
                           double offset, double scale, int i, int j, int k, double h[6])
{
    const struct axis *ax = &p->ax[0], *ay = &p->ax[1], *az = &p->ax[2];
    int w = p->w;
    const double *kx = ax->k + (size_t)i * 3 * w, *ky = ay->k + (size_t)j * 3 * w,
                 *kz = az->k + (size_t)k * 3 * w;
    /* Per component: kernel index on x, y, z. */
    static const int ker[6][3] = {{KL, KS, KS}, {KD, KD, KS}, {KD, KS, KD},
                                  {KS, KL, KS}, {KS, KD, KD}, {KS, KS, KL}};
    for (int c = 0; c < 6; c++)
        h[c] = 0;
    for (int tz = 0; tz < az->len[k]; tz++)
        for (int ty = 0; ty < ay->len[j]; ty++)
            for (int tx = 0; tx < ax->len[i]; tx++) {
                size_t idx = (size_t)(ax->lo[i] + tx) +
                             (size_t)ax->n * ((size_t)(ay->lo[j] + ty) +
                                              (size_t)ay->n * (size_t)(az->lo[k] + tz));
                double f = ((double)data[idx] - offset) * scale;
                for (int c = 0; c < 6; c++)
                    h[c] += kx[ker[c][0] * w + tx] * ky[ker[c][1] * w + ty] *
                            kz[ker[c][2] * w + tz] * f;
            }
}

struct volume_ctx {
    double *h;
    int nx, ny;
};

static void store_rows(void *ctx, int j, int k, const double *const h[6])
{
    struct volume_ctx *v = ctx;
    double *o = v->h + 6 * (size_t)v->nx * ((size_t)j + (size_t)v->ny * (size_t)k);
    for (int i = 0; i < v->nx; i++)
        for (int c = 0; c < 6; c++)
            o[6 * i + c] = h[c][i];
}

enum vt_status vt_hessian_volume(const struct vt_volume *vol, int rings, double *h)
{
    if (!vol || !vol->data || !h)
        return VT_EINVAL;
    struct vt_hessian_plan *p = NULL;
    enum vt_status st =
        vt_hessian_plan_create(&p, vol->nx, vol->ny, vol->nz, vol->spacing_mm, rings);
    if (st != VT_OK)
        return st;
    double range = (double)vol->vmax - (double)vol->vmin;
    struct volume_ctx v = {h, vol->nx, vol->ny};
    st = vt_hessian_grid_rows(p, vol->data, vol->vmin, range > 0 ? 1.0 / range : 0.0, 0,
                              vol->nz, store_rows, &v);
    vt_hessian_plan_destroy(p);
    return st;
}

/* Rotates row (x[0..10], with x[10] the right-hand side) into the upper
 * triangular augmented R (10 x 11, row-major). */
static void givens_add(double R[10][11], double x[11])
{
    for (int c = 0; c < 10; c++) {
        if (x[c] == 0)
            continue;
        double a = R[c][c], b = x[c];
        double rr = hypot(a, b), cs = a / rr, sn = b / rr;
        R[c][c] = rr;
        x[c] = 0;
        for (int m = c + 1; m < 11; m++) {
            double u = R[c][m], v = x[m];
            R[c][m] = cs * u + sn * v;
            x[m] = cs * v - sn * u;
        }
    }
}

enum vt_status vt_hessian_fit_points(const double c[3], const double *pts,
                                     const double *vals, int n, double h[6])
{
    if (!c || !pts || !vals || !h || n < 10)
        return VT_EINVAL;
    double L = 0;
    for (int q = 0; q < n; q++)
        for (int d = 0; d < 3; d++) {
            double t = fabs(pts[3 * q + d] - c[d]);
            if (!isfinite(t) || !isfinite(vals[q]))
                return VT_EINVAL;
            L = t > L ? t : L;
        }
    if (!(L > 0))
        return VT_EINVAL;
    /* Scaled coordinates keep the monomial columns of comparable size, so
     * the rank test below is meaningful. */
    double R[10][11];
    memset(R, 0, sizeof R);
    for (int q = 0; q < n; q++) {
        double x = (pts[3 * q] - c[0]) / L, y = (pts[3 * q + 1] - c[1]) / L,
               z = (pts[3 * q + 2] - c[2]) / L;
        double row[11] = {1, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z, vals[q]};
        givens_add(R, row);
    }
    double dmax = 0;
    for (int d = 0; d < 10; d++)
        dmax = fabs(R[d][d]) > dmax ? fabs(R[d][d]) : dmax;
    for (int d = 0; d < 10; d++)
        if (!(fabs(R[d][d]) > 1e-10 * dmax))
            return VT_EINVAL;
    double a[10];
    for (int d = 9; d >= 0; d--) {
        double s = R[d][10];
        for (int m = d + 1; m < 10; m++)
            s -= R[d][m] * a[m];
        a[d] = s / R[d][d];
    }
    double s2 = 1.0 / (L * L);
    h[0] = 2.0 * a[4] * s2;
    h[1] = a[5] * s2;
    h[2] = a[6] * s2;
    h[3] = 2.0 * a[7] * s2;
    h[4] = a[8] * s2;
    h[5] = 2.0 * a[9] * s2;
    return VT_OK;
}
