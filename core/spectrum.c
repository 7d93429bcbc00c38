/* The Hessian spectrum histogram of a volume (see spectrum.h).
 *
 * Threads take contiguous z-slab ranges, as the metric field does, each
 * filling its own open-addressing table of cells; the tables are merged
 * and the cells sorted by key.  A cell sums its magnitudes in fixed point,
 * in units of 2^-40 of the lower edge of each magnitude's bin (a rounding
 * of 2^-41 of the value at most), on 128 bits: integer sums do not depend
 * on their order, so the histogram is the same, bit for bit, for any
 * thread count (a double sum was not, and a target_tets run solved its
 * TELM from it: 1e-15 in the complexity moved the TELM by an ulp, which is
 * another mesh).
 */
#include "spectrum.h"

#include <math.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "eigen.h"
#include "hessian.h"
#include "parallel.h"

#define BINS_PER_OCTAVE 4
#define MAX_BIN 255
#define FLOOR_REL 1e-3
#define MAX_THREADS 256
#define BATCH 64

static const char MAGIC[8] = {'V', 'T', 'S', 'P', 'E', 'C', '0', '3'};
/* Fixed-point units per bin edge, and the largest quotient kept. */
#define FIX_BITS 40
#define FIX_MAX 0x1p62

/* A cell while it is filled: the sums of the sorted magnitudes in units of
 * unit_of(bin) as 128-bit integers (hi 2^64 + lo). */
struct acc_cell {
    uint32_t key;
    uint64_t count;
    uint64_t lo[3], hi[3];
};

/* Open-addressing table of cells keyed by key + 1 (0 = empty). */
struct table {
    struct acc_cell *c;
    uint32_t *tag; /* key + 1, 0 when the slot is free */
    size_t cap, n;
};

static uint32_t hash32(uint32_t x)
{
    x ^= x >> 16;
    x *= 0x7feb352dU;
    x ^= x >> 15;
    x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

static bool table_init(struct table *t, size_t cap)
{
    t->cap = cap, t->n = 0;
    t->c = malloc(cap * sizeof *t->c);
    t->tag = calloc(cap, sizeof *t->tag);
    return t->c && t->tag;
}

static void table_free(struct table *t)
{
    free(t->c);
    free(t->tag);
    t->c = NULL, t->tag = NULL;
}

static struct acc_cell *table_slot(struct table *t, uint32_t key);

static bool table_grow(struct table *t)
{
    struct table g;
    if (!table_init(&g, 2 * t->cap)) {
        table_free(&g);
        return false;
    }
    for (size_t i = 0; i < t->cap; i++)
        if (t->tag[i])
            *table_slot(&g, t->c[i].key) = t->c[i];
    table_free(t);
    *t = g;
    return true;
}

/* The cell of key, a zeroed new one when absent; the table is never more
 * than half full, so a free slot always ends the probe. */
static struct acc_cell *table_slot(struct table *t, uint32_t key)
{
    size_t mask = t->cap - 1, i = hash32(key) & mask;
    while (t->tag[i] && t->tag[i] != key + 1)
        i = (i + 1) & mask;
    if (!t->tag[i]) {
        t->tag[i] = key + 1;
        t->c[i] = (struct acc_cell){.key = key};
        t->n++;
    }
    return &t->c[i];
}

/* Bin of magnitude a: 0 at or under the floor, then BINS_PER_OCTAVE per
 * octave above it (frexp and three comparisons, no logarithm). */
static int bin_of(double a, double floor)
{
    if (!(a > floor))
        return 0;
    int e;
    double m = frexp(a / floor, &e); /* a / floor = m 2^e, m in [0.5, 1) */
    static const double q[3] = {0.59460355750136054, 0.70710678118654752,
                                0.84089641525371454}; /* 2^(-3/4), 2^(-1/2), 2^(-1/4) */
    int sub = (m >= q[0]) + (m >= q[1]) + (m >= q[2]);
    int b = 1 + BINS_PER_OCTAVE * (e - 1) + sub;
    return b < 1 ? 1 : b > MAX_BIN ? MAX_BIN : b;
}

/* The fixed-point unit of bin b's sums: 2^-FIX_BITS of its lower edge
 * (of the floor for bin 0, which holds [0, floor]). */
static double unit_of(int b, double floor)
{
    static const double q[BINS_PER_OCTAVE] = {1.0, 1.18920711500272106,
                                              1.41421356237309505, 1.68179283050742909};
    if (b == 0)
        return ldexp(floor, -FIX_BITS);
    return ldexp(floor * q[(b - 1) % BINS_PER_OCTAVE],
                 (b - 1) / BINS_PER_OCTAVE - FIX_BITS);
}

static void acc_add(uint64_t *lo, uint64_t *hi, uint64_t x)
{
    *lo += x;
    *hi += *lo < x;
}

struct job {
    const struct vt_hessian_plan *plan;
    const struct vt_volume *vol;
    float *g; /* sqrt(largest magnitude) of every voxel, for the sizes (or NULL) */
    double offset, scale, floor, floor2;
    const double *per_unit; /* 1 / unit_of each bin */
    int k0, k1;
    struct table t;
    bool oom;
    enum vt_status st;
    int nb;
    int64_t bidx[BATCH];
    double bh[6 * BATCH];
    struct vt_sym3_spectrum bs[BATCH];
};

static void add(struct job *job, const double a[3])
{
    double s[3] = {a[0], a[1], a[2]};
    /* sort descending: three compare-swaps */
    double x;
    if (s[0] < s[1])
        x = s[0], s[0] = s[1], s[1] = x;
    if (s[1] < s[2])
        x = s[1], s[1] = s[2], s[2] = x;
    if (s[0] < s[1])
        x = s[0], s[0] = s[1], s[1] = x;
    int b[3];
    for (int i = 0; i < 3; i++)
        b[i] = bin_of(s[i], job->floor);
    uint32_t key = (uint32_t)b[0] << 16 | (uint32_t)b[1] << 8 | (uint32_t)b[2];
    if (2 * (job->t.n + 1) > job->t.cap && !table_grow(&job->t)) {
        job->oom = true;
        return;
    }
    struct acc_cell *c = table_slot(&job->t, key);
    c->count++;
    for (int i = 0; i < 3; i++) {
        double units = fmin(s[i] * job->per_unit[b[i]], FIX_MAX);
        acc_add(&c->lo[i], &c->hi[i], (uint64_t)(units + 0.5));
    }
}

static void flush(struct job *job)
{
    vt_sym3_spectrum_n(job->nb, job->bh, job->bs);
    for (int b = 0; b < job->nb; b++) {
        const double *w = job->bs[b].w;
        double a[3] = {fabs(w[0]), fabs(w[1]), fabs(w[2])};
        add(job, a);
        double m = fmax(a[0], fmax(a[1], a[2]));
        if (job->g)
            job->g[job->bidx[b]] = m > job->floor ? (float)sqrt(m) : 0.0f;
    }
    job->nb = 0;
}

static void row(void *ctx, int j, int k, const double *const h[6])
{
    struct job *job = ctx;
    static const double zero[3] = {0, 0, 0};
    int64_t base = ((int64_t)k * job->vol->ny + j) * job->vol->nx;
    for (int i = 0; i < job->vol->nx; i++) {
        double hv[6] = {h[0][i], h[1][i], h[2][i], h[3][i], h[4][i], h[5][i]};
        /* every |lambda| <= ||H||_F: under the floor, no decomposition */
        double f2 = hv[0] * hv[0] + hv[3] * hv[3] + hv[5] * hv[5] +
                    2.0 * (hv[1] * hv[1] + hv[2] * hv[2] + hv[4] * hv[4]);
        if (!(f2 > job->floor2)) {
            add(job, zero);
            if (job->g)
                job->g[base + i] = 0.0f;
            continue;
        }
        job->bidx[job->nb] = base + i;
        memcpy(&job->bh[6 * job->nb], hv, sizeof hv);
        if (++job->nb == BATCH)
            flush(job);
    }
    if (job->nb > 0)
        flush(job);
}

/* Slab range c of the jobs (vt_parallel_for, one chunk a job). */
static void worker(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    (void)begin, (void)end;
    struct job *job = (struct job *)ctx + c;
    job->st = vt_hessian_grid_rows(job->plan, job->vol->data, job->offset, job->scale,
                                   job->k0, job->k1, row, job);
}

static int cell_cmp(const void *a, const void *b)
{
    uint32_t x = ((const struct vt_spectrum_cell *)a)->key,
             y = ((const struct vt_spectrum_cell *)b)->key;
    return (x > y) - (x < y);
}

/* Merges the threads' tables into s->cells, sorted by key. */
static enum vt_status merge(struct vt_spectrum *s, struct job *jobs, int nt)
{
    struct table all;
    if (!table_init(&all, 1024)) {
        table_free(&all);
        return VT_ENOMEM;
    }
    for (int t = 0; t < nt; t++)
        for (size_t i = 0; i < jobs[t].t.cap; i++) {
            if (!jobs[t].t.tag[i])
                continue;
            const struct acc_cell *src = &jobs[t].t.c[i];
            if (2 * (all.n + 1) > all.cap && !table_grow(&all)) {
                table_free(&all);
                return VT_ENOMEM;
            }
            struct acc_cell *c = table_slot(&all, src->key);
            c->count += src->count;
            for (int q = 0; q < 3; q++) {
                acc_add(&c->lo[q], &c->hi[q], src->lo[q]);
                c->hi[q] += src->hi[q];
            }
        }
    s->cells = malloc((all.n ? all.n : 1) * sizeof *s->cells);
    if (!s->cells) {
        table_free(&all);
        return VT_ENOMEM;
    }
    for (size_t i = 0; i < all.cap; i++) {
        if (!all.tag[i])
            continue;
        const struct acc_cell *a = &all.c[i];
        struct vt_spectrum_cell *c = &s->cells[s->ncells++];
        *c = (struct vt_spectrum_cell){.key = a->key, .count = a->count};
        for (int q = 0; q < 3; q++) {
            int b = (int)(a->key >> (16 - 8 * q) & 0xff);
            c->sum[q] =
                (ldexp((double)a->hi[q], 64) + (double)a->lo[q]) * unit_of(b, s->floor);
        }
    }
    table_free(&all);
    qsort(s->cells, (size_t)s->ncells, sizeof *s->cells, cell_cmp);
    return VT_OK;
}

static void set_grid(struct vt_spectrum *s, const struct vt_volume *vol, int rings)
{
    s->rings = rings;
    s->nx = vol->nx, s->ny = vol->ny, s->nz = vol->nz;
    memcpy(s->spacing_mm, vol->spacing_mm, sizeof s->spacing_mm);
    double hi[3];
    vt_volume_box(vol, hi);
    double ext = fmax(hi[0], fmax(hi[1], hi[2]));
    if (!(ext > 0))
        ext = fmax(vol->spacing_mm[0], fmax(vol->spacing_mm[1], vol->spacing_mm[2]));
    s->floor = FLOOR_REL / (ext * ext);
}

/* ---- the sizes an isotropic mesh resolves (spectrum.h) ---- */

#define SCALES_PER_OCTAVE 4
#define TAU_PER_OCTAVE 2
#define RES_BITS 6
#define RES_PER_OCTAVE (1 << RES_BITS)
/* Size bins from this many octaves under the smallest spacing to this many
 * over the largest extent (sizes beyond are taken as resolving none). */
#define RES_BELOW 6
#define RES_ABOVE 4
/* The voxel counts are kept in at most this many partial tables, one per
 * group of rows (integer sums: the same for any thread count). */
#define RES_GROUPS 16

static double tau_of(int j)
{
    return VT_SPECTRUM_TAU0 * exp2((double)j / TAU_PER_OCTAVE);
}

struct sizes {
    int n[3];
    const float *g;
    float *mean;   /* the box means of g at the scale being taken */
    float *phi;    /* phi at the previous scale */
    uint8_t *next; /* the first tau not reached yet */
    double tau[VT_SPECTRUM_NTAU];
    int64_t res_base;     /* the float bits of res0, shifted as a bin's */
    float res_top;        /* sizes at least this resolve none */
    int r[3];             /* half-widths of the box, voxels */
    double len, prev_len; /* side of the box and of the previous one, mm */
    bool last;            /* the box covers the volume: the last scale */
    int nres;
    double res0;
    int64_t rows_per_group;
    uint64_t *counts; /* RES_GROUPS tables of NTAU * nres */
    atomic_int oom;   /* a pass could not allocate its scratch */
};

/* The window [i - r, i + r] of index i clipped to [0, n): lo, hi + 1. */
static void window(int i, int r, int n, int *lo, int *hi)
{
    *lo = i - r < 0 ? 0 : i - r;
    *hi = i + r + 1 > n ? n : i + r + 1;
}

/* Rows (j, k) begin..end: the means along x, g into mean. */
static void pass_x(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    (void)c;
    struct sizes *z = ctx;
    int n = z->n[0];
    double *pre = malloc(((size_t)n + 1) * sizeof *pre);
    if (!pre) {
        atomic_store(&z->oom, 1);
        return;
    }
    for (int64_t row = begin; row < end; row++) {
        const float *src = z->g + row * n;
        float *dst = z->mean + row * n;
        pre[0] = 0;
        for (int i = 0; i < n; i++)
            pre[i + 1] = pre[i] + (double)src[i];
        for (int i = 0; i < n; i++) {
            int lo, hi;
            window(i, z->r[0], n, &lo, &hi);
            dst[i] = (float)((pre[hi] - pre[lo]) / (double)(hi - lo));
        }
    }
    free(pre);
}

/* Prefix sums over m rows of nx values, row t at src + t * stride, into
 * pre ((m + 1) * nx). */
static void prefix_rows(const float *src, int64_t stride, int m, int nx, double *pre)
{
    for (int i = 0; i < nx; i++)
        pre[i] = 0;
    for (int t = 0; t < m; t++) {
        const double *a = pre + (size_t)t * nx;
        double *b = pre + (size_t)(t + 1) * nx;
        const float *row = src + t * stride;
        for (int i = 0; i < nx; i++)
            b[i] = a[i] + (double)row[i];
    }
}

/* Slices k begin..end: the means along y, in place. */
static void pass_y(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    (void)c;
    struct sizes *z = ctx;
    int nx = z->n[0], ny = z->n[1];
    double *pre = malloc(((size_t)ny + 1) * (size_t)nx * sizeof *pre);
    if (!pre) {
        atomic_store(&z->oom, 1);
        return;
    }
    for (int64_t k = begin; k < end; k++) {
        float *slice = z->mean + k * nx * ny;
        prefix_rows(slice, nx, ny, nx, pre);
        for (int j = 0; j < ny; j++) {
            int lo, hi;
            window(j, z->r[1], ny, &lo, &hi);
            const double *a = pre + (size_t)lo * nx, *b = pre + (size_t)hi * nx;
            double w = 1.0 / (double)(hi - lo);
            float *row = slice + (int64_t)j * nx;
            for (int i = 0; i < nx; i++)
                row[i] = (float)((b[i] - a[i]) * w);
        }
    }
    free(pre);
}

/* The bin of size len: the octave over res0 (a power of two) and the top
 * RES_BITS bits of the mantissa, read off the float's bits (no logarithm:
 * VT_SPECTRUM_NTAU of these for every voxel). */
static int res_bin(const struct sizes *z, double len)
{
    float f = (float)len;
    if (!(f < z->res_top))
        return z->nres - 1;
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    int64_t b = (int64_t)(u >> (23 - RES_BITS)) - z->res_base;
    return b < 0 ? 0 : (int)b;
}

/* Counts the taus voxel x's phi reaches first at this scale: each at the
 * size interpolated between the previous scale and this one (from 0 at
 * the first: phi proportional to the side, as where g is constant); at
 * the last scale, the taus above at the size extrapolated the same way. */
static void cross(struct sizes *z, uint64_t *counts, int64_t x, double phi)
{
    int j = z->next[x];
    size_t nres = (size_t)z->nres;
    double prev = z->phi[x];
    for (; j < VT_SPECTRUM_NTAU && z->tau[j] <= phi; j++) {
        double f = (z->tau[j] - prev) / (phi - prev);
        double len = z->prev_len + f * (z->len - z->prev_len);
        counts[(size_t)j * nres + (size_t)res_bin(z, len)]++;
    }
    if (z->last)
        for (; j < VT_SPECTRUM_NTAU; j++) {
            double len = phi > 0 ? z->len * z->tau[j] / phi : INFINITY;
            counts[(size_t)j * nres + (size_t)res_bin(z, len)]++;
        }
    z->next[x] = (uint8_t)j;
    z->phi[x] = (float)phi;
}

/* Rows j of group c: the means along z, then the crossings of each voxel. */
static void pass_z(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct sizes *z = ctx;
    int nx = z->n[0], ny = z->n[1], nz = z->n[2];
    int64_t plane = (int64_t)nx * ny;
    uint64_t *counts = z->counts + (size_t)c * VT_SPECTRUM_NTAU * (size_t)z->nres;
    double *pre = malloc(((size_t)nz + 1) * (size_t)nx * sizeof *pre);
    if (!pre) {
        atomic_store(&z->oom, 1);
        return;
    }
    for (int64_t j = begin; j < end; j++) {
        prefix_rows(z->mean + j * nx, plane, nz, nx, pre);
        for (int k = 0; k < nz; k++) {
            int lo, hi;
            window(k, z->r[2], nz, &lo, &hi);
            const double *a = pre + (size_t)lo * nx, *b = pre + (size_t)hi * nx;
            double w = z->len / (double)(hi - lo);
            int64_t x0 = k * plane + j * nx;
            for (int i = 0; i < nx; i++)
                cross(z, counts, x0 + i, (b[i] - a[i]) * w);
        }
    }
    free(pre);
}

/* The half-widths of the box of side len (mm); whether it covers the grid. */
static bool box_of(const struct vt_spectrum *s, double len, int r[3], double *side)
{
    const int n[3] = {s->nx, s->ny, s->nz};
    double vol = 1;
    bool all = true;
    for (int d = 0; d < 3; d++) {
        double h = floor(len / (2 * s->spacing_mm[d]));
        r[d] = h < n[d] - 1 ? (int)h : n[d] - 1;
        all = all && r[d] >= n[d] - 1;
        vol *= (2 * r[d] + 1) * s->spacing_mm[d];
    }
    *side = cbrt(vol);
    return all;
}

static enum vt_status resolve_sizes(struct vt_spectrum *s, const float *g, int nthreads)
{
    int64_t nvox = (int64_t)s->nx * s->ny * s->nz;
    double smin = fmin(s->spacing_mm[0], fmin(s->spacing_mm[1], s->spacing_mm[2]));
    double hi =
        fmax((s->nx - 1) * s->spacing_mm[0],
             fmax((s->ny - 1) * s->spacing_mm[1], (s->nz - 1) * s->spacing_mm[2]));
    hi = fmax(hi, smin);
    struct sizes z = {.n = {s->nx, s->ny, s->nz}, .g = g};
    z.res0 = exp2(floor(log2(smin)) - RES_BELOW);
    z.nres = RES_PER_OCTAVE * (int)ceil(log2(hi * exp2(RES_ABOVE) / z.res0)) + 1;
    z.rows_per_group = (s->ny + RES_GROUPS - 1) / RES_GROUPS;
    size_t table = (size_t)VT_SPECTRUM_NTAU * (size_t)z.nres;
    enum vt_status st = VT_ENOMEM;
    z.mean = malloc((size_t)nvox * sizeof *z.mean);
    z.phi = calloc((size_t)nvox, sizeof *z.phi);
    z.next = calloc((size_t)nvox, sizeof *z.next);
    z.counts = calloc(RES_GROUPS * table, sizeof *z.counts);
    s->res = calloc(table, sizeof *s->res);
    if (!z.mean || !z.phi || !z.next || !z.counts || !s->res)
        goto done;
    for (int j = 0; j < VT_SPECTRUM_NTAU; j++)
        z.tau[j] = tau_of(j);
    float r0 = (float)z.res0;
    uint32_t u;
    memcpy(&u, &r0, sizeof u);
    z.res_base = (int64_t)(u >> (23 - RES_BITS));
    z.res_top = (float)ldexp(z.res0, (z.nres - 1) / RES_PER_OCTAVE);
    int prev_r[3] = {-1, -1, -1};
    for (int k = 0; !z.last; k++) {
        double side;
        int r[3];
        z.last = box_of(s, smin * exp2((double)k / SCALES_PER_OCTAVE), r, &side);
        if (r[0] == prev_r[0] && r[1] == prev_r[1] && r[2] == prev_r[2] && !z.last)
            continue;
        memcpy(z.r, r, sizeof r);
        memcpy(prev_r, r, sizeof r);
        z.prev_len = z.len, z.len = side;
        vt_parallel_for(nthreads, (int64_t)s->ny * s->nz, 64, pass_x, &z);
        vt_parallel_for(nthreads, s->nz, 1, pass_y, &z);
        vt_parallel_for(nthreads, s->ny, z.rows_per_group, pass_z, &z);
        if (atomic_load(&z.oom))
            goto done;
    }
    for (int c = 0; c < RES_GROUPS; c++)
        for (size_t q = 0; q < table; q++)
            s->res[q] += z.counts[(size_t)c * table + q];
    st = VT_OK;
    s->nres = z.nres;
    s->res0 = z.res0;
done:
    free(z.mean);
    free(z.phi);
    free(z.next);
    free(z.counts);
    return st;
}

double vt_spectrum_resolved(const struct vt_spectrum *s,
                            const struct vt_metric_params *mp)
{
    if (!s->res)
        return 0;
    double tau = mp->telm / sqrt(VT_METRIC_SCALE);
    double x = TAU_PER_OCTAVE * log2(tau / VT_SPECTRUM_TAU0);
    int j = x < 0 ? 0 : x > VT_SPECTRUM_NTAU - 2 ? VT_SPECTRUM_NTAU - 2 : (int)floor(x);
    double w = fmin(fmax(x - j, 0.0), 1.0);
    double lo = 1.0 / (mp->hmax_mm * mp->hmax_mm * mp->hmax_mm),
           hi = 1.0 / (mp->hmin_mm * mp->hmin_mm * mp->hmin_mm);
    double sum[2] = {0, 0};
    for (int q = 0; q < 2; q++) {
        const uint64_t *row = s->res + (size_t)(j + q) * (size_t)s->nres;
        for (int b = 0; b < s->nres; b++) {
            if (!row[b])
                continue;
            double d = lo;
            if (b < s->nres - 1) {
                double len =
                    ldexp(s->res0 * (1 + (b % RES_PER_OCTAVE + 0.5) / RES_PER_OCTAVE),
                          b / RES_PER_OCTAVE);
                d = fmin(fmax(1.0 / (len * len * len), lo), hi);
            }
            sum[q] += (double)row[b] * d;
        }
    }
    double v = sum[0] > 0 && sum[1] > 0 ? exp((1 - w) * log(sum[0]) + w * log(sum[1]))
                                        : (1 - w) * sum[0] + w * sum[1];
    return v * s->spacing_mm[0] * s->spacing_mm[1] * s->spacing_mm[2];
}

enum vt_status vt_spectrum_create(struct vt_spectrum **out, const struct vt_volume *vol,
                                  int rings, int nthreads, bool sizes)
{
    if (!out || !vol || !vol->data || vol->nx < 1 || vol->ny < 1 || vol->nz < 1 ||
        (rings != 1 && rings != 2) || nthreads < 1)
        return VT_EINVAL;
    enum vt_status st = VT_ENOMEM;
    struct vt_hessian_plan *plan = NULL;
    struct job *jobs = NULL;
    float *g = NULL;
    int nt = nthreads < vol->nz ? nthreads : vol->nz;
    nt = nt < MAX_THREADS ? nt : MAX_THREADS;
    struct vt_spectrum *s = calloc(1, sizeof *s);
    if (!s)
        goto fail;
    set_grid(s, vol, rings);
    if ((st = vt_hessian_plan_create(&plan, vol->nx, vol->ny, vol->nz, vol->spacing_mm,
                                     rings)) != VT_OK)
        goto fail;
    st = VT_ENOMEM;
    size_t nvox = (size_t)vol->nx * (size_t)vol->ny * (size_t)vol->nz;
    if (!(jobs = calloc((size_t)nt, sizeof *jobs)) ||
        (sizes && !(g = malloc(nvox * sizeof *g))))
        goto fail;
    double range = (double)vol->vmax - (double)vol->vmin;
    double per_unit[MAX_BIN + 1];
    for (int b = 0; b <= MAX_BIN; b++)
        per_unit[b] = 1.0 / unit_of(b, s->floor);
    for (int t = 0; t < nt; t++) {
        struct job *j = &jobs[t];
        j->plan = plan, j->vol = vol, j->per_unit = per_unit, j->g = g;
        j->offset = vol->vmin, j->scale = range > 0 ? 1.0 / range : 0;
        j->floor = s->floor, j->floor2 = s->floor * s->floor;
        j->k0 = (int)((int64_t)vol->nz * t / nt);
        j->k1 = (int)((int64_t)vol->nz * (t + 1) / nt);
        if (!table_init(&j->t, 1024))
            goto fail;
    }
    vt_parallel_for(nt, nt, 1, worker, jobs);
    for (int t = 0; t < nt; t++) {
        if (jobs[t].st != VT_OK) {
            st = jobs[t].st;
            goto fail;
        }
        if (jobs[t].oom)
            goto fail;
    }
    if ((st = merge(s, jobs, nt)) != VT_OK ||
        (sizes && (st = resolve_sizes(s, g, nthreads)) != VT_OK))
        goto fail;
    for (int t = 0; t < nt; t++)
        table_free(&jobs[t].t);
    free(jobs);
    free(g);
    vt_hessian_plan_destroy(plan);
    *out = s;
    return VT_OK;
fail:
    if (jobs)
        for (int t = 0; t < nt; t++)
            table_free(&jobs[t].t);
    free(jobs);
    free(g);
    vt_hessian_plan_destroy(plan);
    vt_spectrum_destroy(s);
    return st;
}

void vt_spectrum_destroy(struct vt_spectrum *s)
{
    if (!s)
        return;
    free(s->cells);
    free(s->res);
    free(s);
}

double vt_spectrum_complexity(const struct vt_spectrum *s,
                              const struct vt_metric_params *mp)
{
    /* the arithmetic of metric.c's metric_from_spectrum on the cell means */
    double k = VT_METRIC_SCALE / (mp->telm * mp->telm);
    double lo = 1.0 / (mp->hmax_mm * mp->hmax_mm), hi = 1.0 / (mp->hmin_mm * mp->hmin_mm);
    double inv_s2 = 1.0 / (mp->stretch * mp->stretch);
    double total = 0;
    for (int64_t c = 0; c < s->ncells; c++) {
        const struct vt_spectrum_cell *cell = &s->cells[c];
        double lp[3], lmax = 0;
        for (int i = 0; i < 3; i++) {
            double v = k * cell->sum[i] / (double)cell->count;
            v = v < hi ? v : hi;
            v = v > lo ? v : lo;
            lp[i] = v;
            lmax = v > lmax ? v : lmax;
        }
        double fl = lmax * inv_s2, det = 1;
        for (int i = 0; i < 3; i++)
            det *= lp[i] > fl ? lp[i] : fl;
        total += (double)cell->count * sqrt(det);
    }
    return total * s->spacing_mm[0] * s->spacing_mm[1] * s->spacing_mm[2];
}

void vt_spectrum_grid(const struct vt_spectrum *s, struct vt_volume *hdr)
{
    memset(hdr, 0, sizeof *hdr);
    hdr->nx = s->nx, hdr->ny = s->ny, hdr->nz = s->nz;
    memcpy(hdr->spacing_mm, s->spacing_mm, sizeof hdr->spacing_mm);
    for (int d = 0; d < 3; d++)
        hdr->affine[d][d] = s->spacing_mm[d];
}

/* The header of the file: everything but the cells. */
struct file_head {
    char magic[8];
    int32_t rings, nx, ny, nz;
    double spacing_mm[3], floor;
    int64_t ncells;
    int32_t nres, ntau;
    double res0;
};

enum vt_status vt_spectrum_write(const struct vt_spectrum *s, const char *path,
                                 struct vt_error *err)
{
    char tmp[4096];
    if (snprintf(tmp, sizeof tmp, "%s.XXXXXX", path) >= (int)sizeof tmp)
        return vt_error_set(err, VT_EINVAL, "%s: path too long", path);
    /* a name of its own: writers on a shared directory never interleave */
    int fd = mkstemp(tmp);
    FILE *f = fd >= 0 ? fdopen(fd, "wb") : NULL;
    if (!f) {
        if (fd >= 0) {
            close(fd);
            remove(tmp);
        }
        return vt_error_set(err, VT_EIO, "%s: cannot create", tmp);
    }
    struct file_head h = {.rings = s->rings,
                          .nx = s->nx,
                          .ny = s->ny,
                          .nz = s->nz,
                          .floor = s->floor,
                          .ncells = s->ncells,
                          .nres = s->res ? s->nres : 0,
                          .ntau = VT_SPECTRUM_NTAU,
                          .res0 = s->res0};
    memcpy(h.magic, MAGIC, sizeof MAGIC);
    memcpy(h.spacing_mm, s->spacing_mm, sizeof h.spacing_mm);
    size_t table = s->res ? (size_t)VT_SPECTRUM_NTAU * (size_t)s->nres : 0;
    bool ok = fwrite(&h, sizeof h, 1, f) == 1 &&
              (s->ncells == 0 || fwrite(s->cells, sizeof *s->cells, (size_t)s->ncells,
                                        f) == (size_t)s->ncells) &&
              (table == 0 || fwrite(s->res, sizeof *s->res, table, f) == table);
    ok = fclose(f) == 0 && ok;
    if (!ok || rename(tmp, path) != 0) {
        remove(tmp);
        return vt_error_set(err, VT_EIO, "%s: cannot write", path);
    }
    return VT_OK;
}

enum vt_status vt_spectrum_read(struct vt_spectrum **out, const char *path,
                                struct vt_error *err)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return vt_error_set(err, VT_EIO, "%s: cannot open", path);
    enum vt_status st = VT_EFORMAT;
    struct vt_spectrum *s = NULL;
    struct file_head h;
    if (fread(&h, sizeof h, 1, f) != 1 || memcmp(h.magic, MAGIC, sizeof MAGIC) != 0) {
        vt_error_set(err, st, "%s: not a spectrum file of this version", path);
        goto fail;
    }
    if ((h.rings != 1 && h.rings != 2) || h.nx < 1 || h.ny < 1 || h.nz < 1 ||
        !(h.floor > 0) || h.ncells < 0 ||
        (uint64_t)h.ncells > (uint64_t)(MAX_BIN + 1) * (MAX_BIN + 1) * (MAX_BIN + 1) ||
        h.ntau != VT_SPECTRUM_NTAU || h.nres < 0 || h.nres == 1 || h.nres > 4096 ||
        (h.nres > 0 && !(h.res0 > 0))) {
        vt_error_set(err, st, "%s: header out of range", path);
        goto fail;
    }
    st = VT_ENOMEM;
    size_t table = (size_t)VT_SPECTRUM_NTAU * (size_t)h.nres;
    if (!(s = calloc(1, sizeof *s)) ||
        !(s->cells = malloc((h.ncells ? (size_t)h.ncells : 1) * sizeof *s->cells)) ||
        (table > 0 && !(s->res = malloc(table * sizeof *s->res))))
        goto fail;
    s->nres = h.nres, s->res0 = h.res0;
    s->rings = h.rings, s->nx = h.nx, s->ny = h.ny, s->nz = h.nz;
    memcpy(s->spacing_mm, h.spacing_mm, sizeof s->spacing_mm);
    s->floor = h.floor;
    s->ncells = h.ncells;
    if ((h.ncells > 0 &&
         fread(s->cells, sizeof *s->cells, (size_t)h.ncells, f) != (size_t)h.ncells) ||
        (table > 0 && fread(s->res, sizeof *s->res, table, f) != table)) {
        st = vt_error_set(err, VT_EFORMAT, "%s: truncated", path);
        goto fail;
    }
    for (int d = 0; d < 3; d++)
        if (!(s->spacing_mm[d] > 0) || !isfinite(s->spacing_mm[d])) {
            st = vt_error_set(err, VT_EFORMAT, "%s: bad spacing", path);
            goto fail;
        }
    for (int64_t c = 0; c < s->ncells; c++)
        if (s->cells[c].count == 0) {
            st = vt_error_set(err, VT_EFORMAT, "%s: empty cell", path);
            goto fail;
        }
    /* every voxel resolves one size (or none) at every tau */
    uint64_t nvox = (uint64_t)h.nx * (uint64_t)h.ny * (uint64_t)h.nz;
    for (int j = 0; j < VT_SPECTRUM_NTAU && s->res; j++) {
        uint64_t sum = 0;
        for (int b = 0; b < s->nres; b++)
            sum += s->res[(size_t)j * (size_t)s->nres + (size_t)b];
        if (sum != nvox) {
            st = vt_error_set(err, VT_EFORMAT,
                              "%s: resolved sizes do not count the voxels", path);
            goto fail;
        }
    }
    fclose(f);
    *out = s;
    return VT_OK;
fail:
    fclose(f);
    vt_spectrum_destroy(s);
    return st;
}
