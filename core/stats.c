/* Mesh statistics against the background metric (DESIGN.md section 6).
 *
 * Edge lengths are integrated along each edge against the background
 * field, the same length the split and collapse decisions use, so the
 * share "in band" is honest (endpoint metrics overstate conformity on a
 * thin boundary band).  Per-item work runs in fixed chunks on several
 * threads; sums are reduced in chunk order, so the numbers are bitwise the
 * same for any thread count.
 */
#include "stats.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "parallel.h"
#include "remesh.h"

#define CHUNK 4096
#define LEN_CHUNK 65536
#define LEN_HIST_MAX 3.0

const char *vt_phase_name(enum vt_phase ph)
{
    static const char *const names[] = {"init", "smooth", "refine", "coarsen", "done"};
    return (unsigned)ph <= VT_PHASE_DONE ? names[ph] : "unknown";
}

struct len_ctx {
    const struct vt_mesh *m;
    const struct vt_length_accel *acc;
    const vt_idx *pairs;
    const uint32_t *order; /* edges in the order they are integrated, or NULL */
    double *len;
};

static void len_chunk(void *vctx, int64_t c, int64_t b, int64_t e)
{
    struct len_ctx *x = vctx;
    (void)c;
    for (int64_t k = b; k < e; k++) {
        int64_t i = x->order ? x->order[k] : k;
        x->len[i] = vt_length_accel_length(x->acc, &x->m->xyz[3 * x->pairs[2 * i]],
                                           &x->m->xyz[3 * x->pairs[2 * i + 1]], NULL);
    }
}

/* Below this many edges the field's working set stays in the caches. */
#define LEN_SORT_MIN 8192

/* Bits 0, 3, 6, ... of the result are those of v (its low 10 bits). */
static uint32_t spread3(uint32_t v)
{
    v &= 0x3ff;
    v = (v | (v << 16)) & 0x030000ff;
    v = (v | (v << 8)) & 0x0300f00f;
    v = (v | (v << 4)) & 0x030c30c3;
    v = (v | (v << 2)) & 0x09249249;
    return v;
}

struct key_ctx {
    const struct vt_mesh *m;
    const struct vt_length_accel *acc;
    const vt_idx *pairs;
    const int *shift;
    uint32_t *key, *ord;
};

/* The Morton codes of edges [b, e), and the identity order. */
static void key_chunk(void *vctx, int64_t c, int64_t b, int64_t e)
{
    const struct key_ctx *x = vctx;
    (void)c;
    for (int64_t i = b; i < e; i++) {
        const double *p = &x->m->xyz[3 * x->pairs[2 * i]],
                     *q = &x->m->xyz[3 * x->pairs[2 * i + 1]];
        uint32_t code = 0;
        for (int d = 0; d < 3; d++) {
            double u = 0.5 * (p[d] + q[d]) / x->acc->h[d];
            int ci = u > 0 ? (int)fmin(u, x->acc->c[d] - 1) : 0;
            code |= spread3((uint32_t)(ci >> x->shift[d])) << d;
        }
        x->key[i] = code;
        x->ord[i] = (uint32_t)i;
    }
}

/* The edges of pairs by the Morton code of the field cell of their
 * midpoints (ties in edge order): integrated in that order, nearby edges
 * read nearby grid nodes, which the caches then hold.  The field of a
 * 128^3 grid is 50 MB, and in edge order nearly every sample missed them.
 * Only the order changes, not any length.  The codes are computed on
 * nthreads threads.  NULL when out of memory. */
static uint32_t *spatial_order(const struct vt_mesh *m, const struct vt_length_accel *acc,
                               const vt_idx *pairs, int64_t ne, int nthreads)
{
    int shift[3];
    for (int d = 0; d < 3; d++) {
        shift[d] = 0;
        while ((acc->c[d] >> shift[d]) > 1024)
            shift[d]++;
    }
    uint32_t *key = vt_big_malloc(2 * (size_t)ne * sizeof *key),
             *ord = vt_big_malloc(2 * (size_t)ne * sizeof *ord);
    if (!key || !ord) {
        free(key);
        free(ord);
        return NULL;
    }
    struct key_ctx x = {m, acc, pairs, shift, key, ord};
    vt_parallel_for(nthreads, ne, LEN_CHUNK, key_chunk, &x);
    /* LSD radix sort, three digits of 10 bits (stable) */
    uint32_t *k0 = key, *o0 = ord, *k1 = key + ne, *o1 = ord + ne;
    for (int pass = 0; pass < 3; pass++) {
        int64_t count[1025] = {0};
        int sh = 10 * pass;
        for (int64_t i = 0; i < ne; i++)
            count[((k0[i] >> sh) & 0x3ff) + 1]++;
        for (int q = 0; q < 1024; q++)
            count[q + 1] += count[q];
        for (int64_t i = 0; i < ne; i++) {
            int64_t at = count[(k0[i] >> sh) & 0x3ff]++;
            k1[at] = k0[i];
            o1[at] = o0[i];
        }
        uint32_t *t = k0;
        k0 = k1, k1 = t;
        t = o0, o0 = o1, o1 = t;
    }
    /* after three passes the sorted order is in the upper halves */
    memmove(ord, o0, (size_t)ne * sizeof *ord);
    free(key);
    return ord;
}

enum vt_status vt_edge_lengths(const struct vt_mesh *m, const struct vt_length_accel *acc,
                               const vt_idx *pairs, int64_t ne, int nthreads, double *len)
{
    uint32_t *order = ne >= LEN_SORT_MIN && ne <= UINT32_MAX
                          ? spatial_order(m, acc, pairs, ne, nthreads)
                          : NULL;
    struct len_ctx x = {m, acc, pairs, order, len};
    enum vt_status rc = vt_parallel_for(nthreads, ne, CHUNK, len_chunk, &x);
    free(order);
    return rc;
}

/* The sums of one chunk of tets or of edges, reduced in chunk order: s,
 * min and n of the quality or length; s2 of the squared length; nc_s,
 * max and nfin of the finite non-conformities. */
struct part {
    double s, s2, nc_s, min, max;
    int64_t n, nfin, inband;
    int64_t hist[VT_HIST_BINS];
};

struct tet_ctx {
    const struct vt_mesh *m;
    const double *tq; /* known qualities, or NULL */
    double *tnc;      /* known non-conformities (negative: not yet), or NULL */
    double *q, *nc;
    struct part *part; /* per chunk, or NULL */
    double *fin;       /* the finite nc, gathered at off[chunk] */
    const int64_t *off;
};

static int bin(double x, double hi);
static void tet_sums(struct tet_ctx *x, int64_t c, int64_t b, int64_t e);

static void tet_chunk(void *vctx, int64_t c, int64_t b, int64_t e)
{
    struct tet_ctx *x = vctx;
    const struct vt_mesh *m = x->m;
    (void)c;
    for (int64_t t = b; t < e; t++) {
        if (!vt_mesh_tet_live(m, (vt_idx)t)) {
            if (x->q)
                x->q[t] = NAN;
            if (x->nc)
                x->nc[t] = NAN;
            continue;
        }
        bool need_q = x->q && !x->tq, known_nc = x->tnc && x->tnc[t] >= 0;
        if (x->q && x->tq)
            x->q[t] = x->tq[t];
        if (x->nc && known_nc)
            x->nc[t] = x->tnc[t];
        if (!need_q && (!x->nc || known_nc))
            continue;
        const vt_idx *v = &m->tv[4 * t];
        double p[4][3], mm[6];
        for (int k = 0; k < 4; k++)
            memcpy(p[k], &m->xyz[3 * v[k]], sizeof p[k]);
        vt_metric_mean4(&m->met[6 * v[0]], &m->met[6 * v[1]], &m->met[6 * v[2]],
                        &m->met[6 * v[3]], mm);
        if (need_q)
            x->q[t] = vt_metric_tet_quality((const double(*)[3])p, mm);
        if (x->nc && !known_nc) {
            x->nc[t] = vt_metric_nonconformity((const double(*)[3])p, mm);
            if (x->tnc)
                x->tnc[t] = x->nc[t];
        }
    }
    if (x->part)
        tet_sums(x, c, b, e);
}

/* The sums of chunk c, tets [b, e), once its q and nc are in: quality
 * over the live tets (nc's sum, max and count over the finite ones). */
static void tet_sums(struct tet_ctx *x, int64_t c, int64_t b, int64_t e)
{
    struct part *pt = &x->part[c];
    *pt = (struct part){.min = INFINITY};
    for (int64_t t = b; t < e; t++) {
        double q = x->q[t], nc = x->nc[t];
        if (isnan(q)) {
            x->nc[t] = NAN; /* not counted: tet_gather skips it too */
            continue;
        }
        pt->s += q;
        pt->min = fmin(pt->min, q);
        pt->hist[bin(q, 1.0)]++;
        pt->n++;
        if (!isfinite(nc))
            continue;
        pt->nc_s += nc;
        pt->max = fmax(pt->max, nc);
        pt->nfin++;
    }
}

/* Chunk c's finite nc, in order, to fin[off[c]...] (tet_sums left NaN at
 * the tets it does not count). */
static void tet_gather(void *vctx, int64_t c, int64_t b, int64_t e)
{
    struct tet_ctx *x = vctx;
    int64_t k = x->off[c];
    for (int64_t t = b; t < e; t++)
        if (isfinite(x->nc[t]))
            x->fin[k++] = x->nc[t];
}

struct len_sum_ctx {
    const double *len;
    struct part *part;
};

static void len_sums(void *vctx, int64_t c, int64_t b, int64_t e)
{
    struct len_sum_ctx *x = vctx;
    struct part *pt = &x->part[c];
    *pt = (struct part){.min = INFINITY};
    for (int64_t i = b; i < e; i++) {
        double l = x->len[i];
        pt->s += l;
        pt->s2 += l * l;
        pt->min = fmin(pt->min, l);
        pt->max = fmax(pt->max, l);
        pt->inband += vt_metric_in_band(l);
        pt->hist[bin(l, LEN_HIST_MAX)]++;
    }
}

void vt_mesh_cell_measures(const struct vt_mesh *m, double *quality, double *nonconf)
{
    struct tet_ctx x = {m, NULL, NULL, quality, nonconf, NULL, NULL, NULL};
    tet_chunk(&x, 0, 0, m->nt);
}

/* k-th smallest of a[0..n) (a is reordered). */
static double select_kth(double *a, int64_t n, int64_t k)
{
    int64_t lo = 0, hi = n - 1;
    while (lo < hi) {
        double pivot = a[lo + (hi - lo) / 2];
        int64_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot)
                i++;
            while (a[j] > pivot)
                j--;
            if (i <= j) {
                double t = a[i];
                a[i] = a[j];
                a[j] = t;
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return a[k];
    }
    return a[k];
}

static int bin(double x, double hi)
{
    int b = (int)(x / hi * VT_HIST_BINS);
    return b < 0 ? 0 : b >= VT_HIST_BINS ? VT_HIST_BINS - 1 : b;
}

enum vt_status vt_stats_compute(const struct vt_mesh *m, const struct vt_metric_field *f,
                                int nthreads, struct vt_stats *st)
{
    struct vt_length_accel acc;
    vt_idx *pairs = NULL;
    double *len = NULL;
    int64_t ne = 0;
    enum vt_status rc = vt_length_accel_init(&acc, f);
    if (rc == VT_OK)
        rc = vt_mesh_edges(m, &pairs, &ne);
    if (rc == VT_OK && !(len = malloc(((size_t)ne + 1) * sizeof *len)))
        rc = VT_ENOMEM;
    if (rc == VT_OK) {
        vt_edge_lengths(m, &acc, pairs, ne, nthreads, len);
        rc = vt_stats_from_lengths(m, len, ne, NULL, NULL, nthreads, st);
    }
    free(pairs);
    free(len);
    vt_length_accel_cleanup(&acc);
    return rc;
}

enum vt_status vt_stats_lengths_only(const struct vt_mesh *m, const double *len,
                                     int64_t ne, int nthreads, struct vt_stats *st)
{
    int64_t nec = vt_parallel_nchunks(ne, LEN_CHUNK);
    struct part *ep = malloc(((size_t)nec + 1) * sizeof *ep);
    if (!ep)
        return VT_ENOMEM;
    struct len_sum_ctx lx = {len, ep};
    vt_parallel_for(nthreads, ne, LEN_CHUNK, len_sums, &lx);
    st->nv = vt_mesh_nv_live(m);
    st->nt = vt_mesh_nt_live(m);
    st->n_edges = ne;
    double s = 0, s2 = 0, lmin = INFINITY, lmax = 0;
    int64_t inband = 0;
    memset(st->len_hist, 0, sizeof st->len_hist);
    for (int64_t c = 0; c < nec; c++) {
        s += ep[c].s;
        s2 += ep[c].s2;
        lmin = fmin(lmin, ep[c].min);
        lmax = fmax(lmax, ep[c].max);
        inband += ep[c].inband;
        for (int k = 0; k < VT_HIST_BINS; k++)
            st->len_hist[k] += ep[c].hist[k];
    }
    st->len_mean = ne ? s / ne : 0;
    st->len_std = ne ? sqrt(fmax(0, s2 / ne - st->len_mean * st->len_mean)) : 0;
    st->len_min = ne ? lmin : 0;
    st->len_max = lmax;
    st->len_in_band = ne ? (double)inband / ne : 0;
    st->len_hist_max = LEN_HIST_MAX;
    free(ep);
    return VT_OK;
}

enum vt_status vt_stats_from_lengths(const struct vt_mesh *m, const double *len,
                                     int64_t ne, const double *tq, double *tnc,
                                     int nthreads, struct vt_stats *st)
{
    enum vt_status rc = vt_stats_lengths_only(m, len, ne, nthreads, st);
    if (rc != VT_OK)
        return rc;
    int64_t ntc = vt_parallel_nchunks(m->nt, CHUNK);
    double *q = vt_big_malloc(((size_t)m->nt + 1) * sizeof *q);
    double *nc = vt_big_malloc(((size_t)m->nt + 1) * sizeof *nc);
    struct part *tp = malloc(((size_t)ntc + 1) * sizeof *tp);
    int64_t *off = malloc(((size_t)ntc + 1) * sizeof *off);
    if (!q || !nc || !tp || !off) {
        rc = VT_ENOMEM;
        goto fail;
    }
    struct tet_ctx x = {m, tq, tnc, q, nc, tp, NULL, off};
    vt_parallel_for(nthreads, m->nt, CHUNK, tet_chunk, &x);
    double qs = 0, qmin = INFINITY, ncs = 0, ncmax = 0;
    int64_t nlive = 0, nfin = 0;
    memset(st->q_hist, 0, sizeof st->q_hist);
    for (int64_t c = 0; c < ntc; c++) {
        qs += tp[c].s;
        qmin = fmin(qmin, tp[c].min);
        ncs += tp[c].nc_s;
        ncmax = fmax(ncmax, tp[c].max);
        nlive += tp[c].n;
        off[c] = nfin;
        nfin += tp[c].nfin;
        for (int k = 0; k < VT_HIST_BINS; k++)
            st->q_hist[k] += tp[c].hist[k];
    }
    /* the finite nc, gathered in tet order for the median into q, which
     * the sums no longer need */
    x.fin = q;
    vt_parallel_for(nthreads, m->nt, CHUNK, tet_gather, &x);
    st->q_mean = nlive ? qs / nlive : 0;
    st->q_min = nlive ? qmin : 0;
    st->nc_mean = nfin ? ncs / nfin : 0;
    st->nc_max = ncmax;
    st->nc_median = nfin ? select_kth(q, nfin, nfin / 2) : 0;
    st->nc_infinite = nlive - nfin;
fail:
    free(q);
    free(nc);
    free(tp);
    free(off);
    return rc;
}
