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

static const char MAGIC[8] = {'V', 'T', 'S', 'P', 'E', 'C', '0', '2'};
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
    double offset, scale, floor, floor2;
    const double *per_unit; /* 1 / unit_of each bin */
    int k0, k1;
    struct table t;
    bool oom;
    enum vt_status st;
    int nb;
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
    }
    job->nb = 0;
}

static void row(void *ctx, int j, int k, const double *const h[6])
{
    struct job *job = ctx;
    (void)j, (void)k;
    static const double zero[3] = {0, 0, 0};
    for (int i = 0; i < job->vol->nx; i++) {
        double hv[6] = {h[0][i], h[1][i], h[2][i], h[3][i], h[4][i], h[5][i]};
        /* every |lambda| <= ||H||_F: under the floor, no decomposition */
        double f2 = hv[0] * hv[0] + hv[3] * hv[3] + hv[5] * hv[5] +
                    2.0 * (hv[1] * hv[1] + hv[2] * hv[2] + hv[4] * hv[4]);
        if (!(f2 > job->floor2)) {
            add(job, zero);
            continue;
        }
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

enum vt_status vt_spectrum_create(struct vt_spectrum **out, const struct vt_volume *vol,
                                  int rings, int nthreads)
{
    if (!out || !vol || !vol->data || vol->nx < 1 || vol->ny < 1 || vol->nz < 1 ||
        (rings != 1 && rings != 2) || nthreads < 1)
        return VT_EINVAL;
    enum vt_status st = VT_ENOMEM;
    struct vt_hessian_plan *plan = NULL;
    struct job *jobs = NULL;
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
    if (!(jobs = calloc((size_t)nt, sizeof *jobs)))
        goto fail;
    double range = (double)vol->vmax - (double)vol->vmin;
    double per_unit[MAX_BIN + 1];
    for (int b = 0; b <= MAX_BIN; b++)
        per_unit[b] = 1.0 / unit_of(b, s->floor);
    for (int t = 0; t < nt; t++) {
        struct job *j = &jobs[t];
        j->plan = plan, j->vol = vol, j->per_unit = per_unit;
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
    if ((st = merge(s, jobs, nt)) != VT_OK)
        goto fail;
    for (int t = 0; t < nt; t++)
        table_free(&jobs[t].t);
    free(jobs);
    vt_hessian_plan_destroy(plan);
    *out = s;
    return VT_OK;
fail:
    if (jobs)
        for (int t = 0; t < nt; t++)
            table_free(&jobs[t].t);
    free(jobs);
    vt_hessian_plan_destroy(plan);
    vt_spectrum_destroy(s);
    return st;
}

void vt_spectrum_destroy(struct vt_spectrum *s)
{
    if (!s)
        return;
    free(s->cells);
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
                          .ncells = s->ncells};
    memcpy(h.magic, MAGIC, sizeof MAGIC);
    memcpy(h.spacing_mm, s->spacing_mm, sizeof h.spacing_mm);
    bool ok = fwrite(&h, sizeof h, 1, f) == 1 &&
              (s->ncells == 0 || fwrite(s->cells, sizeof *s->cells, (size_t)s->ncells,
                                        f) == (size_t)s->ncells);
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
        (uint64_t)h.ncells > (uint64_t)(MAX_BIN + 1) * (MAX_BIN + 1) * (MAX_BIN + 1)) {
        vt_error_set(err, st, "%s: header out of range", path);
        goto fail;
    }
    st = VT_ENOMEM;
    if (!(s = calloc(1, sizeof *s)) ||
        !(s->cells = malloc((h.ncells ? (size_t)h.ncells : 1) * sizeof *s->cells)))
        goto fail;
    s->rings = h.rings, s->nx = h.nx, s->ny = h.ny, s->nz = h.nz;
    memcpy(s->spacing_mm, h.spacing_mm, sizeof s->spacing_mm);
    s->floor = h.floor;
    s->ncells = h.ncells;
    if (h.ncells > 0 &&
        fread(s->cells, sizeof *s->cells, (size_t)h.ncells, f) != (size_t)h.ncells) {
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
    fclose(f);
    *out = s;
    return VT_OK;
fail:
    fclose(f);
    vt_spectrum_destroy(s);
    return st;
}
