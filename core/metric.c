/* The image metric: from Hessian to metric tensor, the background field on
 * the voxel grid, metric lengths, quality and non-conformity (DESIGN.md
 * section 3; paper Eqs. 6-9).  See metric.h for the contract.
 *
 * Field construction is the hot loop of a job (8.7 million voxels for the
 * paper's trunk).  The Hessian (hessian.c) is produced row by row and turned
 * into the metric at once, so no Hessian volume is ever stored: the field is
 * its 24 bytes per voxel plus per-thread scratch of 48 (2r+1) nx ny bytes,
 * and the thread count is lowered if needed so that the scratch stays
 * within 8 bytes per voxel (always possible with one thread once
 * nz >= 6 (2r+1)).  Threads take contiguous z-slab ranges; every voxel's
 * arithmetic is the same whatever the split, so the field is bitwise
 * independent of nthreads, and equal to vt_metric_from_hessian of the grid
 * Hessian voxel by voxel.  Within a row, the voxels that need a
 * decomposition are batched through vt_sym3_spectrum_n, and the metric is
 * recomposed from the spectral projectors (eigen.h) rather than from three
 * eigenvectors.
 *
 * Per voxel, the eigen-decomposition is skipped when the spectral radius,
 * bounded by ||H||_F, is at most half of what the lower clamp needs: all
 * three eigenvalues are then clamped to 1/hmax^2 whatever the solver's
 * rounding, and the result 1/hmax^2 I is what the full path returns too,
 * because three equal processed eigenvalues are always recomposed exactly as
 * a multiple of I (R c I R^T = c I).  In piecewise-constant images that is
 * most voxels.
 *
 * Lengths use the closed form for a geometric variation of the length scale
 * between two points, l = (la - lb) / ln(la / lb), evaluated as
 * la x / log1p(x), x = (lb - la) / la, which is exact to rounding for
 * la ~ lb, where the quotient form cancels.
 */
#include "metric.h"

#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>

#include "bigmem.h"
#include "eigen.h"
#include "hessian.h"

/* Constants of vt_metric_from_hessian for one parameter set. */
struct metric_consts {
    double k;      /* VT_METRIC_SCALE / telm^2 */
    double lo, hi; /* 1/hmax^2, 1/hmin^2 */
    double inv_s2; /* 1/stretch^2 */
    double skip2;  /* ||H||_F^2 below which every eigenvalue clamps to lo */
};

static void metric_consts_init(struct metric_consts *c, const struct vt_metric_params *mp)
{
    c->k = VT_METRIC_SCALE / (mp->telm * mp->telm);
    c->lo = 1.0 / (mp->hmax_mm * mp->hmax_mm);
    c->hi = 1.0 / (mp->hmin_mm * mp->hmin_mm);
    c->inv_s2 = 1.0 / (mp->stretch * mp->stretch);
    double t = 0.5 * c->lo / c->k;
    c->skip2 = t * t;
}

static bool below_floor(const double h[6], const struct metric_consts *c)
{
    double f2 = h[0] * h[0] + h[3] * h[3] + h[5] * h[5] +
                2.0 * (h[1] * h[1] + h[2] * h[2] + h[4] * h[4]);
    return f2 <= c->skip2;
}

static void floor_metric(const struct metric_consts *c, double m[6])
{
    m[0] = m[3] = m[5] = c->lo;
    m[1] = m[2] = m[4] = 0;
}

static void metric_from_spectrum(const struct vt_sym3_spectrum *sp,
                                 const struct metric_consts *c, double m[6])
{
    double lp[3], lmax = 0;
    for (int i = 0; i < 3; i++) {
        double v = fabs(sp->w[i]) * c->k;
        /* Written so that a NaN or infinite product lands on a bound. */
        v = v < c->hi ? v : c->hi;
        v = v > c->lo ? v : c->lo;
        lp[i] = v;
        lmax = v > lmax ? v : lmax;
    }
    double floor = lmax * c->inv_s2;
    for (int i = 0; i < 3; i++)
        lp[i] = lp[i] > floor ? lp[i] : floor;
    if (lp[0] == lp[1] && lp[1] == lp[2]) {
        m[0] = m[3] = m[5] = lp[0];
        m[1] = m[2] = m[4] = 0;
        return;
    }
    vt_sym3_spectrum_apply(sp, lp, m);
}

static void metric_from_hessian(const double h[6], const struct metric_consts *c,
                                double m[6])
{
    if (below_floor(h, c)) {
        floor_metric(c, m);
        return;
    }
    struct vt_sym3_spectrum sp;
    vt_sym3_spectrum(h, &sp);
    metric_from_spectrum(&sp, c, m);
}

void vt_metric_from_hessian(const double h[6], const struct vt_metric_params *mp,
                            double m[6])
{
    struct metric_consts c;
    metric_consts_init(&c, mp);
    metric_from_hessian(h, &c, m);
}

static bool params_valid(const struct vt_metric_params *mp)
{
    return mp && mp->telm > 0 && isfinite(mp->telm) && mp->hmin_mm > 0 &&
           isfinite(mp->hmax_mm) && mp->hmax_mm >= mp->hmin_mm && mp->stretch >= 1 &&
           isfinite(mp->stretch);
}

enum { ROW_BATCH = 64 };

struct field_job {
    const struct vt_hessian_plan *plan;
    const struct vt_volume *vol;
    const struct metric_consts *c;
    float *m;
    double offset, scale;
    int k0, k1;
    enum vt_status st;
    /* Voxels of the current row that need a decomposition, batched so that
     * vt_sym3_spectrum_n can interleave them. */
    int nb, bi[ROW_BATCH];
    double bh[6 * ROW_BATCH];
    struct vt_sym3_spectrum bs[ROW_BATCH];
};

static void store_metric(float *o, const double mv[6])
{
    for (int q = 0; q < 6; q++)
        o[q] = (float)mv[q];
}

static void flush_batch(struct field_job *job, float *o)
{
    vt_sym3_spectrum_n(job->nb, job->bh, job->bs);
    for (int b = 0; b < job->nb; b++) {
        double mv[6];
        metric_from_spectrum(&job->bs[b], job->c, mv);
        store_metric(o + 6 * job->bi[b], mv);
    }
    job->nb = 0;
}

/* Same arithmetic per voxel as vt_metric_from_hessian, so the field and the
 * public function agree bit for bit. */
static void metric_row(void *ctx, int j, int k, const double *const h[6])
{
    struct field_job *job = ctx;
    int nx = job->vol->nx;
    float *o = job->m + 6 * (size_t)nx * ((size_t)j + (size_t)job->vol->ny * (size_t)k);
    double fl[6];
    floor_metric(job->c, fl);
    job->nb = 0;
    for (int i = 0; i < nx; i++) {
        double hv[6] = {h[0][i], h[1][i], h[2][i], h[3][i], h[4][i], h[5][i]};
        if (below_floor(hv, job->c)) {
            store_metric(o + 6 * i, fl);
            continue;
        }
        for (int q = 0; q < 6; q++)
            job->bh[6 * job->nb + q] = hv[q];
        job->bi[job->nb++] = i;
        if (job->nb == ROW_BATCH)
            flush_batch(job, o);
    }
    if (job->nb > 0)
        flush_batch(job, o);
}

static void *field_worker(void *arg)
{
    struct field_job *job = arg;
    job->st = vt_hessian_grid_rows(job->plan, job->vol->data, job->offset, job->scale,
                                   job->k0, job->k1, metric_row, job);
    return NULL;
}

enum { MAX_THREADS = 256 };

static enum vt_status run_jobs(struct field_job *jobs, int nt)
{
    pthread_t tid[MAX_THREADS];
    bool started[MAX_THREADS] = {false};
    for (int t = 1; t < nt; t++)
        started[t] = pthread_create(&tid[t], NULL, field_worker, &jobs[t]) == 0;
    field_worker(&jobs[0]);
    /* A thread that could not start is run here: same slabs, same bits. */
    for (int t = 1; t < nt; t++) {
        if (started[t])
            pthread_join(tid[t], NULL);
        else
            field_worker(&jobs[t]);
    }
    for (int t = 0; t < nt; t++)
        if (jobs[t].st != VT_OK)
            return jobs[t].st;
    return VT_OK;
}

enum vt_status vt_metric_field_create(struct vt_metric_field **out,
                                      const struct vt_volume *vol, int rings,
                                      const struct vt_metric_params *mp, int nthreads)
{
    if (!out || !vol || !vol->data || vol->nx < 1 || vol->ny < 1 || vol->nz < 1 ||
        (rings != 1 && rings != 2) || !params_valid(mp) || nthreads < 1)
        return VT_EINVAL;
    size_t nv = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    if (nv > SIZE_MAX / (6 * sizeof(float)))
        return VT_ENOMEM;
    enum vt_status st = VT_ENOMEM;
    struct vt_hessian_plan *plan = NULL;
    struct field_job *jobs = NULL;
    struct vt_metric_field *f = calloc(1, sizeof *f);
    if (!f)
        goto fail;
    f->vol = vol;
    f->m = vt_big_alloc(nv * 6 * sizeof(float));
    if (!f->m)
        goto fail;
    st = vt_hessian_plan_create(&plan, vol->nx, vol->ny, vol->nz, vol->spacing_mm, rings);
    if (st != VT_OK)
        goto fail;
    struct metric_consts c;
    metric_consts_init(&c, mp);
    int nt = nthreads < vol->nz ? nthreads : vol->nz;
    nt = nt < MAX_THREADS ? nt : MAX_THREADS;
    /* Each thread holds a ring of slabs; keep field + scratch within 32
     * bytes per voxel when the volume is deep enough for that at all. */
    size_t per = vt_hessian_scratch_bytes(plan);
    size_t cap = per > 0 ? (8 * nv) / per : (size_t)nt;
    if ((size_t)nt > cap)
        nt = cap > 1 ? (int)cap : 1;
    st = VT_ENOMEM;
    jobs = calloc((size_t)nt, sizeof *jobs);
    if (!jobs)
        goto fail;
    /* Same normalisation as vt_volume_norm, in double. */
    double range = (double)vol->vmax - (double)vol->vmin;
    for (int t = 0; t < nt; t++) {
        jobs[t].plan = plan, jobs[t].vol = vol, jobs[t].c = &c, jobs[t].m = f->m;
        jobs[t].offset = vol->vmin, jobs[t].scale = range > 0 ? 1.0 / range : 0;
        jobs[t].k0 = (int)((int64_t)vol->nz * t / nt);
        jobs[t].k1 = (int)((int64_t)vol->nz * (t + 1) / nt);
        jobs[t].st = VT_OK;
    }
    st = run_jobs(jobs, nt);
    if (st != VT_OK)
        goto fail;
    free(jobs);
    vt_hessian_plan_destroy(plan);
    *out = f;
    return VT_OK;
fail:
    free(jobs);
    vt_hessian_plan_destroy(plan);
    vt_metric_field_destroy(f);
    return st;
}

double vt_metric_field_complexity(const struct vt_metric_field *f)
{
    const struct vt_volume *vol = f->vol;
    size_t nv = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    double sum = 0;
    for (size_t i = 0; i < nv; i++) {
        const float *m = &f->m[6 * i];
        double mm[6] = {m[0], m[1], m[2], m[3], m[4], m[5]};
        sum += sqrt(fmax(vt_sym3_det(mm), 0.0));
    }
    return sum * vol->spacing_mm[0] * vol->spacing_mm[1] * vol->spacing_mm[2];
}

void vt_metric_field_destroy(struct vt_metric_field *f)
{
    if (!f)
        return;
    free(f->m);
    free(f);
}

/* Cell index and fraction of coordinate x on an axis of n samples. */
static void cell(double x, double h, int n, int *i0, double *t)
{
    double u = x / h;
    double top = (double)(n - 1);
    u = u > 0 ? u : 0; /* NaN ends at 0 */
    u = u < top ? u : top;
    if (n < 2) {
        *i0 = 0, *t = 0;
        return;
    }
    int i = (int)u;
    if (i > n - 2)
        i = n - 2;
    *i0 = i;
    *t = u - i;
}

/* Two stored floats as two doubles (exact). */
static inline vt_v2d pair(const float *x)
{
    return (vt_v2d){x[0], x[1]};
}

void vt_metric_field_sample(const struct vt_metric_field *f, const double p[3],
                            double m[6])
{
    const struct vt_volume *vol = f->vol;
    int i, j, k;
    double tx, ty, tz;
    cell(p[0], vol->spacing_mm[0], vol->nx, &i, &tx);
    cell(p[1], vol->spacing_mm[1], vol->ny, &j, &ty);
    cell(p[2], vol->spacing_mm[2], vol->nz, &k, &tz);
    size_t sx = vol->nx > 1 ? 6 : 0, sy = vol->ny > 1 ? 6 * (size_t)vol->nx : 0,
           sz = vol->nz > 1 ? 6 * (size_t)vol->nx * (size_t)vol->ny : 0;
    const float *b =
        f->m +
        6 * ((size_t)i + (size_t)vol->nx * ((size_t)j + (size_t)vol->ny * (size_t)k));
    /* x first along the four rows (each row's two nodes are adjacent in
     * memory), then the rows weighted in y and z. */
    const float *r00 = b, *r10 = b + sy, *r01 = b + sz, *r11 = b + sy + sz;
    double w00 = (1 - ty) * (1 - tz), w10 = ty * (1 - tz), w01 = (1 - ty) * tz,
           w11 = ty * tz, ux = 1 - tx;
    /* two components at a time, each lane the scalar expression
     * w00 * (ux * r00[q] + tx * r00[q + sx]) + ... on the exact doubles
     * of the stored floats */
    const vt_v2d W00 = {w00, w00}, W10 = {w10, w10}, W01 = {w01, w01}, W11 = {w11, w11},
                 UX = {ux, ux}, TX = {tx, tx};
    for (int q = 0; q < 6; q += 2) {
        vt_v2d r = W00 * (UX * pair(r00 + q) + TX * pair(r00 + q + sx)) +
                   W10 * (UX * pair(r10 + q) + TX * pair(r10 + q + sx)) +
                   W01 * (UX * pair(r01 + q) + TX * pair(r01 + q + sx)) +
                   W11 * (UX * pair(r11 + q) + TX * pair(r11 + q + sx));
        memcpy(m + q, &r, sizeof r);
    }
}

double vt_metric_length_geometric(double la, double lb)
{
    if (la == lb)
        return la;
    if (!(la > 0) || !(lb > 0))
        return 0;
    double x = (lb - la) / la;
    return la * x / log1p(x);
}

static double point_length(const double m[6], const double e[3])
{
    double d = vt_metric_dot(m, e);
    return d > 0 ? sqrt(d) : 0;
}

double vt_metric_length_endpoints(const double ma[6], const double mb[6],
                                  const double a[3], const double b[3])
{
    double e[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    return vt_metric_length_geometric(point_length(ma, e), point_length(mb, e));
}

enum { LEN_BUF = 256, MAX_SUBSEG = 1 << 22 };

/* Length of sub-segment point q of k along a + t e: sqrt(e^T M e) / k. */
static double sample_length(const struct vt_metric_field *f, const double a[3],
                            const double e[3], int q, int k)
{
    double t = (double)q / k, p[3] = {a[0] + t * e[0], a[1] + t * e[1], a[2] + t * e[2]},
           m[6];
    vt_metric_field_sample(f, p, m);
    return point_length(m, e) / k;
}

/* Sub-segment lengths of ab, q = 1..k, summed in order; when seg is not
 * NULL they are also stored there (k entries). */
static double sum_subsegments(const struct vt_metric_field *f, const double a[3],
                              const double e[3], int k, double *seg)
{
    double total = 0, prev = sample_length(f, a, e, 0, k);
    for (int q = 1; q <= k; q++) {
        double cur = sample_length(f, a, e, q, k);
        double l = vt_metric_length_geometric(prev, cur);
        if (seg)
            seg[q - 1] = l;
        total += l;
        prev = cur;
    }
    return total;
}

/* Parameter where the cumulative length reaches half of total: linear
 * within the sub-segment holding it.  Without stored lengths the points are
 * re-sampled, which gives the same values. */
static double half_parameter(const struct vt_metric_field *f, const double a[3],
                             const double e[3], int k, const double *seg, double total)
{
    double half = 0.5 * total, cum = 0, prev = seg ? 0 : sample_length(f, a, e, 0, k);
    for (int q = 1; q <= k; q++) {
        double l;
        if (seg) {
            l = seg[q - 1];
        } else {
            double cur = sample_length(f, a, e, q, k);
            l = vt_metric_length_geometric(prev, cur);
            prev = cur;
        }
        if (cum + l >= half || q == k) {
            double frac = l > 0 ? (half - cum) / l : 0.5;
            frac = frac < 0 ? 0 : (frac > 1 ? 1 : frac);
            return (q - 1 + frac) / k;
        }
        cum += l;
    }
    return 0.5;
}

double vt_metric_length_field(const struct vt_metric_field *f, const double a[3],
                              const double b[3], double *t_half)
{
    const double *sp = f->vol->spacing_mm;
    double e[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    double eu = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    double hmin = fmin(sp[0], fmin(sp[1], sp[2]));
    double kd = ceil(eu / hmin);
    int k = kd >= 1 ? (kd < MAX_SUBSEG ? (int)kd : MAX_SUBSEG) : 1; /* NaN -> 1 */
    double buf[LEN_BUF];
    double *seg = (t_half && k <= LEN_BUF) ? buf : NULL;
    double total = sum_subsegments(f, a, e, k, seg);
    if (t_half)
        *t_half = total > 0 ? half_parameter(f, a, e, k, seg, total) : 0.5;
    return total;
}

double vt_metric_tet_quality(const double p[4][3], const double m[6])
{
    return vt_metric_tet_quality_pts(p[0], p[1], p[2], p[3], m);
}

double vt_metric_tet_quality_pts(const double *p0, const double *p1, const double *p2,
                                 const double *p3, const double m[6])
{
    /* The six edges two at a time, by coordinate (p1-p0, p2-p0 | p3-p0,
     * p2-p1 | p3-p1, p3-p2), each lane doing vt_metric_dot's operations. */
    vt_v2d x[3], y[3], z[3];
    const double *hi[3][2] = {{p1, p2}, {p3, p2}, {p3, p3}},
                 *lo[3][2] = {{p0, p0}, {p0, p1}, {p1, p2}};
    for (int k = 0; k < 3; k++) {
        x[k] = (vt_v2d){hi[k][0][0], hi[k][1][0]} - (vt_v2d){lo[k][0][0], lo[k][1][0]};
        y[k] = (vt_v2d){hi[k][0][1], hi[k][1][1]} - (vt_v2d){lo[k][0][1], lo[k][1][1]};
        z[k] = (vt_v2d){hi[k][0][2], hi[k][1][2]} - (vt_v2d){lo[k][0][2], lo[k][1][2]};
    }
    const vt_v2d m0 = {m[0], m[0]}, m1 = {m[1], m[1]}, m2 = {m[2], m[2]},
                 m3 = {m[3], m[3]}, m4 = {m[4], m[4]}, m5 = {m[5], m[5]},
                 two = {2.0, 2.0};
    double sum = 0;
    for (int k = 0; k < 3; k++) {
        vt_v2d d = m0 * x[k] * x[k] + m3 * y[k] * y[k] + m5 * z[k] * z[k] +
                   two * (m1 * x[k] * y[k] + m2 * x[k] * z[k] + m4 * y[k] * z[k]);
        sum += d[0];
        sum += d[1];
    }
    const double e[3][3] = {{x[0][0], y[0][0], z[0][0]},
                            {x[0][1], y[0][1], z[0][1]},
                            {x[1][0], y[1][0], z[1][0]}};
    double v6 = e[0][0] * (e[1][1] * e[2][2] - e[1][2] * e[2][1]) -
                e[0][1] * (e[1][0] * e[2][2] - e[1][2] * e[2][0]) +
                e[0][2] * (e[1][0] * e[2][1] - e[1][1] * e[2][0]);
    double det = vt_sym3_det(m);
    if (!(sum > 0) || !(det > 0))
        return 0;
    double vm = fabs(v6) / 6.0 * sqrt(det);
    double c = cbrt(3.0 * vm);
    double q = 12.0 * c * c / sum;
    return v6 < 0 ? -q : q;
}

static void sym_to_full(const double s[6], double f[3][3])
{
    f[0][0] = s[0], f[0][1] = f[1][0] = s[1], f[0][2] = f[2][0] = s[2];
    f[1][1] = s[3], f[1][2] = f[2][1] = s[4], f[2][2] = s[5];
}

static void cross(const double u[3], const double v[3], double w[3])
{
    w[0] = u[1] * v[2] - u[2] * v[1];
    w[1] = u[2] * v[0] - u[0] * v[2];
    w[2] = u[0] * v[1] - u[1] * v[0];
}

/* The metric in which the tet is regular with unit edges: e^T M e = 1 on
 * its six edges.  With g_i the gradients of the barycentric coordinates,
 * M = 1/2 sum_i g_i g_i^T: for a unit regular tet the sum is 2 I (each
 * |g_i|^2 = 3/2, and the sum is isotropic by symmetry), and under an
 * affine map x -> A x both sides become A^-T (.) A^-1.  SPD for any
 * non-degenerate tet; a (nearly) flat one, volume below 1e-12 of the cube
 * of its longest edge, is reported as false. */
static bool unit_metric(const double p[4][3], double mk[6])
{
    static const int ev[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    double L2 = 0;
    for (int q = 0; q < 6; q++) {
        double s = 0;
        for (int d = 0; d < 3; d++) {
            double x = p[ev[q][1]][d] - p[ev[q][0]][d];
            s += x * x;
        }
        L2 = fmax(L2, s);
    }
    double e[3][3], g[4][3];
    for (int k = 0; k < 3; k++)
        for (int d = 0; d < 3; d++)
            e[k][d] = p[k + 1][d] - p[0][d];
    cross(e[1], e[2], g[1]);
    cross(e[2], e[0], g[2]);
    cross(e[0], e[1], g[3]);
    double det = e[0][0] * g[1][0] + e[0][1] * g[1][1] + e[0][2] * g[1][2];
    if (!(L2 > 0) || !isfinite(L2) || !(fabs(det) > 1e-12 * L2 * sqrt(L2)))
        return false;
    for (int k = 1; k < 4; k++)
        for (int d = 0; d < 3; d++)
            g[k][d] /= det;
    for (int d = 0; d < 3; d++)
        g[0][d] = -(g[1][d] + g[2][d] + g[3][d]);
    for (int q = 0; q < 6; q++)
        mk[q] = 0;
    for (int k = 0; k < 4; k++) {
        const double *v = g[k];
        mk[0] += v[0] * v[0], mk[1] += v[0] * v[1], mk[2] += v[0] * v[2];
        mk[3] += v[1] * v[1], mk[4] += v[1] * v[2], mk[5] += v[2] * v[2];
    }
    for (int q = 0; q < 6; q++)
        mk[q] *= 0.5;
    double m2 = mk[0] * mk[3] - mk[1] * mk[1];
    return mk[0] > 0 && m2 > 0 && vt_sym3_det(mk) > 0;
}

double vt_metric_nonconformity(const double p[4][3], const double ms[6])
{
    double mk[6], msi[6], mki[6];
    if (!unit_metric(p, mk) || !vt_sym3_inverse(ms, msi) || !vt_sym3_inverse(mk, mki))
        return INFINITY;
    double A[3][3], B[3][3], S[3][3], K[3][3], SI[3][3], KI[3][3];
    sym_to_full(ms, S);
    sym_to_full(mk, K);
    sym_to_full(msi, SI);
    sym_to_full(mki, KI);
    double fro = 0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            A[i][j] = SI[i][0] * K[0][j] + SI[i][1] * K[1][j] + SI[i][2] * K[2][j];
            B[i][j] = KI[i][0] * S[0][j] + KI[i][1] * S[1][j] + KI[i][2] * S[2][j];
            double d = A[i][j] + B[i][j] - (i == j ? 2.0 : 0.0);
            fro += d * d;
        }
    return sqrt(fro);
}

double vt_sym3_det(const double a[6])
{
    return a[0] * (a[3] * a[5] - a[4] * a[4]) - a[1] * (a[1] * a[5] - a[4] * a[2]) +
           a[2] * (a[1] * a[4] - a[3] * a[2]);
}

bool vt_sym3_inverse(const double a[6], double inv[6])
{
    double c0 = a[3] * a[5] - a[4] * a[4];
    double c1 = a[2] * a[4] - a[1] * a[5];
    double c2 = a[1] * a[4] - a[2] * a[3];
    double det = a[0] * c0 + a[1] * c1 + a[2] * c2;
    if (det == 0 || !isfinite(det))
        return false;
    double r = 1.0 / det;
    double out[6] = {c0 * r,
                     c1 * r,
                     c2 * r,
                     (a[0] * a[5] - a[2] * a[2]) * r,
                     (a[1] * a[2] - a[0] * a[4]) * r,
                     (a[0] * a[3] - a[1] * a[1]) * r};
    for (int q = 0; q < 6; q++) {
        if (!isfinite(out[q]))
            return false;
        inv[q] = out[q];
    }
    return true;
}
