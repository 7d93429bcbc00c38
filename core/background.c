/* The background fields of the stages.  The image field of a stage is
 * the metric of the volume's Hessian (metric.c).  The metric of a later
 * stage with metric_source "mesh" comes from a Hessian fitted by least
 * squares on the current mesh's vertices (the paper's section 2.3).
 *
 * A background metric field from a mesh carrying a metric at its vertices
 * (a Medit .mesh + .sol, as mmg3d takes), so that `voxtet adapt` runs the
 * same machinery as image meshing: the metric is resampled once onto a
 * regular grid covering the box, by linear interpolation inside the tet
 * that contains each grid point (component-wise with barycentric weights,
 * which keeps it SPD), and sampled trilinearly from then on.
 *
 * Point location walks, in each grid plane a tet crosses, the rows near its
 * cross-section, and of each row only the stretch where its barycentric
 * coordinates can all be non-negative, so a thin tet costs the points near
 * it and not those of its bounding box.  The planes of the grid are filled
 * in chunks on the threads; a point goes to the first tet that contains
 * it, so the grid is the same for any count.
 */
#include "background.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "hessian.h"
#include "parallel.h"

/* The map from a point to its barycentric coordinates in one tet:
 * w1..w3 = inv (x - p0) with inv the inverse of the matrix whose columns
 * are p1 - p0, p2 - p0, p3 - p0, and w0 = 1 - w1 - w2 - w3. */
struct bary {
    const double *p0;
    double inv[3][3];
};

/* False when the tet is degenerate. */
static bool bary_init(struct bary *b, const double *p[4])
{
    double e[3][3];
    for (int c = 0; c < 3; c++)
        for (int d = 0; d < 3; d++)
            e[d][c] = p[c + 1][d] - p[0][d];
    double c00 = e[1][1] * e[2][2] - e[1][2] * e[2][1],
           c01 = e[1][2] * e[2][0] - e[1][0] * e[2][2],
           c02 = e[1][0] * e[2][1] - e[1][1] * e[2][0];
    double det = e[0][0] * c00 + e[0][1] * c01 + e[0][2] * c02;
    if (!(fabs(det) > 0))
        return false;
    double r = 1.0 / det;
    b->p0 = p[0];
    b->inv[0][0] = c00 * r;
    b->inv[1][0] = c01 * r;
    b->inv[2][0] = c02 * r;
    b->inv[0][1] = (e[0][2] * e[2][1] - e[0][1] * e[2][2]) * r;
    b->inv[1][1] = (e[0][0] * e[2][2] - e[0][2] * e[2][0]) * r;
    b->inv[2][1] = (e[0][1] * e[2][0] - e[0][0] * e[2][1]) * r;
    b->inv[0][2] = (e[0][1] * e[1][2] - e[0][2] * e[1][1]) * r;
    b->inv[1][2] = (e[0][2] * e[1][0] - e[0][0] * e[1][2]) * r;
    b->inv[2][2] = (e[0][0] * e[1][1] - e[0][1] * e[1][0]) * r;
    return true;
}

static void bary_at(const struct bary *b, const double x[3], double w[4])
{
    double d[3] = {x[0] - b->p0[0], x[1] - b->p0[1], x[2] - b->p0[2]};
    for (int q = 0; q < 3; q++)
        w[q + 1] = b->inv[q][0] * d[0] + b->inv[q][1] * d[1] + b->inv[q][2] * d[2];
    w[0] = 1.0 - w[1] - w[2] - w[3];
}

/* A grid point belongs to the first tet (in index order) whose
 * barycentric coordinates of it are all at least -BARY_TOL. */
#define BARY_TOL 1e-9

/* ceil of x within [lo - 1, hi + 1] (floor x = -ceil -x): where x lies
 * beyond, the bound it gives leaves the range [lo, hi] as it is or empty
 * either way, so the clamp changes no range, and the clamped value
 * converts to an integer exactly (no library call on the path of every
 * row). */
static double ceil_in(double x, double lo, double hi)
{
    x = x < lo - 1 ? lo - 1 : x > hi + 1 ? hi + 1 : x;
    double t = (double)(long)x;
    return t < x ? t + 1 : t;
}

/* The i-range [*lo, *hi] of row (j, k) that can hold points of the tet
 * (empty when *lo > *hi): the coordinates are affine in i with slopes g
 * (rowslope()), so each bounds i on one side.  The bounds take -1e-6 for
 * -BARY_TOL, far more than the rounding of either computation, and every
 * point in the range is then tested exactly. */
static void row_range(const struct bary *b, const double g[4], double y, double z,
                      int *lo, int *hi)
{
    double x0[3] = {0, y, z}, w[4];
    bary_at(b, x0, w);
    double lo0 = *lo, hi0 = *hi, a = lo0, c = hi0;
    for (int q = 0; q < 4 && a <= c; q++) {
        /* w[q] + g[q] i >= -tol */
        double slack = -1e-6 - w[q];
        if (g[q] > 0) {
            double x = ceil_in(slack / g[q], lo0, hi0);
            a = x > a ? x : a;
        } else if (g[q] < 0) {
            double x = -ceil_in(-(slack / g[q]), -hi0, -lo0);
            c = x < c ? x : c;
        } else if (slack > 0) {
            c = a - 1;
        }
    }
    *lo = (int)a;
    *hi = a <= c ? (int)c : (int)a - 1;
}

/* The slopes in i of a tet's barycentric coordinates along a row. */
static void rowslope(const struct bary *b, double sx, double g[4])
{
    for (int q = 0; q < 3; q++)
        g[q + 1] = b->inv[q][0] * sx;
    g[0] = -(g[1] + g[2] + g[3]);
}

/* The grid points [lo, hi] per axis that tet t's bounding box covers. */
static void tet_box(const struct vt_mesh *m, vt_idx t, const int *n, const double *sp,
                    int lo[3], int hi[3])
{
    const vt_idx *tv = &m->tv[4 * t];
    for (int d = 0; d < 3; d++) {
        double a = m->xyz[3 * tv[0] + d], b = a;
        for (int k = 1; k < 4; k++) {
            double x = m->xyz[3 * tv[k] + d];
            a = x < a ? x : a;
            b = x > b ? x : b;
        }
        lo[d] = (int)fmax(0, floor(a / sp[d] - 1e-9));
        hi[d] = (int)fmin(n[d] - 1, ceil(b / sp[d] + 1e-9));
    }
}

/* Narrows the rows [*lo, *hi] of plane z to those that meet the tet's
 * cross section (the y range of where its edges meet the plane, widened by
 * ROW_SLACK of a row on either side: a point beyond is that far from the
 * tet, at least ROW_SLACK / (n - 1) of the box, which moves a barycentric
 * coordinate of any tet in the box by more than BARY_TOL).  A thin tet
 * across the grid's diagonal covers a box of hundreds of rows and meets a
 * few.  Left as it is when no edge meets the plane (one at the box's
 * tolerance only). */
#define ROW_SLACK 1e-3

static void plane_rows(const double *p[4], double z, double sy, int *lo, int *hi)
{
    static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    double y0 = INFINITY, y1 = -INFINITY;
    for (int k = 0; k < 4; k++)
        if (p[k][2] == z) {
            y0 = fmin(y0, p[k][1]);
            y1 = fmax(y1, p[k][1]);
        }
    for (int e = 0; e < 6; e++) {
        const double *a = p[E[e][0]], *b = p[E[e][1]];
        double za = a[2] - z, zb = b[2] - z;
        if ((za < 0 && zb > 0) || (za > 0 && zb < 0)) {
            double y = a[1] + za / (za - zb) * (b[1] - a[1]);
            y0 = fmin(y0, y);
            y1 = fmax(y1, y);
        }
    }
    if (!(y0 <= y1))
        return;
    int j0 = (int)floor(y0 / sy - ROW_SLACK), j1 = (int)ceil(y1 / sy + ROW_SLACK);
    *lo = j0 > *lo ? j0 : *lo;
    *hi = j1 < *hi ? j1 : *hi;
}

enum { PLANES_PER_CHUNK = 2 };

/* The live tets whose boxes reach each chunk of planes: with tets NULL,
 * counted into start[c + 2]; else each appended to tets at start[c + 1]
 * (which advances), in index order. */
static void chunk_tets(const struct vt_mesh *m, const int *n, const double *sp,
                       int64_t *start, vt_idx *tets)
{
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        int lo[3], hi[3];
        tet_box(m, t, n, sp, lo, hi);
        for (int c = lo[2] / PLANES_PER_CHUNK; c <= hi[2] / PLANES_PER_CHUNK; c++)
            if (tets)
                tets[start[c + 1]++] = t;
            else
                start[c + 2]++;
    }
}

struct resample {
    const struct vt_mesh *m;
    const int *n;
    const double *sp;
    float *met, *val;
    uint8_t *hit;
    /* per chunk of planes, the live tets whose boxes reach it, in index
     * order: tets[start[c] .. start[c + 1]) */
    const int64_t *start;
    const vt_idx *tets;
};

/* Fills the grid points of planes [kb, ke) (chunk c): every tet in index
 * order takes the points of those planes it contains that no earlier tet
 * took, so the result is that of one pass over the whole grid. */
static void resample_planes(void *vctx, int64_t c, int64_t kb, int64_t ke)
{
    const struct resample *x = vctx;
    const struct vt_mesh *m = x->m;
    const int n0 = x->n[0], n1 = x->n[1];
    const double sx = x->sp[0], sy = x->sp[1], sz = x->sp[2];
    float *gmet = x->met, *gval = x->val;
    uint8_t *hit = x->hit;
    for (int64_t q0 = x->start[c]; q0 < x->start[c + 1]; q0++) {
        vt_idx t = x->tets[q0];
        const vt_idx *tv = &m->tv[4 * t];
        const double *p[4];
        int lo[3], hi[3];
        for (int k = 0; k < 4; k++)
            p[k] = &m->xyz[3 * tv[k]];
        tet_box(m, t, x->n, x->sp, lo, hi);
        if (lo[2] < kb)
            lo[2] = (int)kb;
        if (hi[2] > ke - 1)
            hi[2] = (int)ke - 1;
        struct bary b;
        if (lo[2] > hi[2] || !bary_init(&b, p))
            continue;
        /* The tet's data in locals: the byte stores into hit may alias
         * anything, and would make every point load the mesh again. */
        double g[4], met[4][6], val[4];
        rowslope(&b, sx, g);
        for (int q = 0; q < 4; q++) {
            for (int cc = 0; cc < 6; cc++)
                met[q][cc] = m->met[6 * tv[q] + cc];
            val[q] = m->val[tv[q]];
        }
        for (int k = lo[2]; k <= hi[2]; k++) {
            int j0 = lo[1], j1 = hi[1];
            plane_rows(p, k * sz, sy, &j0, &j1);
            for (int j = j0; j <= j1; j++) {
                int i0 = lo[0], i1 = hi[0];
                row_range(&b, g, j * sy, k * sz, &i0, &i1);
                size_t row = (size_t)n0 * ((size_t)j + (size_t)n1 * k);
                for (int i = i0; i <= i1; i++) {
                    size_t gi = (size_t)i + row;
                    if (hit[gi])
                        continue;
                    double xp[3] = {i * sx, j * sy, k * sz}, w[4];
                    bary_at(&b, xp, w);
                    if (w[0] < -BARY_TOL || w[1] < -BARY_TOL || w[2] < -BARY_TOL ||
                        w[3] < -BARY_TOL)
                        continue;
                    for (int q = 0; q < 4; q++)
                        w[q] = w[q] > 0.0 ? w[q] : 0.0;
                    for (int cc = 0; cc < 6; cc++) {
                        double s = 0;
                        for (int q = 0; q < 4; q++)
                            s += w[q] * met[q][cc];
                        gmet[6 * gi + cc] = (float)s;
                    }
                    double vs = 0;
                    for (int q = 0; q < 4; q++)
                        vs += w[q] * val[q];
                    gval[gi] = (float)vs;
                    hit[gi] = 1;
                }
            }
        }
    }
}

enum vt_status vt_background_grid(const double hi[3], int n_max, int n[3], double sp[3])
{
    double ext = fmax(hi[0], fmax(hi[1], hi[2]));
    if (!(ext > 0) || n_max < 2)
        return VT_EINVAL;
    double h = ext / (n_max - 1);
    for (int d = 0; d < 3; d++) {
        n[d] = (int)fmax(2.0, ceil(hi[d] / h - 1e-9) + 1.0);
        sp[d] = hi[d] / (n[d] - 1);
    }
    return VT_OK;
}

int vt_background_fit_n_max(const struct vt_volume *vol)
{
    int n_max = vol->nx > vol->ny ? vol->nx : vol->ny;
    return n_max > vol->nz ? n_max : vol->nz;
}

enum vt_status vt_background_from_mesh(const struct vt_mesh *m, int n_max, int threads,
                                       struct vt_background *out, struct vt_error *err)
{
    memset(out, 0, sizeof *out);
    int n[3];
    double sp[3];
    if (vt_background_grid(m->box_hi, n_max, n, sp) != VT_OK)
        return vt_error_set(err, VT_EINVAL, "background: empty box or grid size < 2");
    enum vt_status st = vt_volume_create(&out->vol, n[0], n[1], n[2], sp);
    if (st != VT_OK)
        return vt_error_set(err, st, "background: cannot allocate a %dx%dx%d grid", n[0],
                            n[1], n[2]);
    size_t np = (size_t)n[0] * n[1] * n[2];
    out->field = calloc(1, sizeof *out->field);
    float *met = out->field ? vt_big_alloc(6 * np * sizeof *met) : NULL;
    uint8_t *hit = calloc(np, 1);
    if (!out->field || !met || !hit) {
        free(met);
        free(hit);
        vt_background_cleanup(out);
        return vt_error_set(err, VT_ENOMEM, "background: out of memory");
    }
    out->field->vol = out->vol;
    out->field->m = met;
    /* the tets of each chunk of planes, counted then filled in index order */
    int64_t nch = vt_parallel_nchunks(n[2], PLANES_PER_CHUNK);
    int64_t *start = calloc((size_t)nch + 2, sizeof *start), total = 0;
    vt_idx *tets = NULL;
    if (start) {
        chunk_tets(m, n, sp, start, NULL);
        for (int64_t c = 0; c < nch; c++)
            start[c + 2] += start[c + 1];
        total = start[nch + 1];
        tets = vt_big_malloc(((size_t)total + 1) * sizeof *tets);
    }
    if (!start || !tets) {
        free(start);
        free(hit);
        vt_background_cleanup(out);
        return vt_error_set(err, VT_ENOMEM, "background: out of memory");
    }
    chunk_tets(m, n, sp, start, tets);
    struct resample x = {m, n, sp, met, out->vol->data, hit, start, tets};
    vt_parallel_for(threads, n[2], PLANES_PER_CHUNK, resample_planes, &x);
    free(start);
    free(tets);
    size_t missing = 0;
    for (size_t g = 0; g < np; g++)
        missing += !hit[g];
    free(hit);
    if (missing) {
        vt_background_cleanup(out);
        return vt_error_set(
            err, VT_EINVALIDMESH,
            "background: %zu grid points of the box are in no tet (the mesh "
            "does not fill its bounding box)",
            missing);
    }
    vt_volume_update_range(out->vol);
    return VT_OK;
}

void vt_background_cleanup(struct vt_background *bg)
{
    if (!bg)
        return;
    vt_metric_field_destroy(bg->field);
    vt_volume_destroy(bg->vol);
    bg->field = NULL;
    bg->vol = NULL;
}

enum vt_status vt_background_stage_field(const struct vt_volume *vol,
                                         const struct vt_params *p, int s,
                                         struct vt_metric_field **field,
                                         struct vt_error *err)
{
    struct vt_metric_params mp = vt_params_metric(p, s);
    enum vt_status rc =
        vt_metric_field_create(field, vol, p->hessian_rings, &mp, p->threads);
    if (rc != VT_OK)
        return vt_error_set(err, rc, "metric field: %s", vt_status_message(rc));
    return VT_OK;
}

/* Neighbour lists of every vertex (CSR over the unique edges). */
struct vadj {
    int64_t *start;
    vt_idx *nb;
};

static enum vt_status vadj_build(const struct vt_mesh *m, struct vadj *g)
{
    vt_idx *pairs = NULL;
    int64_t ne = 0;
    enum vt_status rc = vt_mesh_edges(m, &pairs, &ne);
    if (rc != VT_OK)
        return rc;
    g->start = calloc((size_t)m->nv + 1, sizeof *g->start);
    g->nb = malloc(((size_t)2 * ne + 1) * sizeof *g->nb);
    if (!g->start || !g->nb) {
        free(pairs);
        return VT_ENOMEM;
    }
    for (int64_t i = 0; i < 2 * ne; i++)
        g->start[pairs[i] + 1]++;
    for (vt_idx v = 0; v < m->nv; v++)
        g->start[v + 1] += g->start[v];
    int64_t *fill = malloc(((size_t)m->nv + 1) * sizeof *fill);
    if (!fill) {
        free(pairs);
        return VT_ENOMEM;
    }
    memcpy(fill, g->start, (size_t)m->nv * sizeof *fill);
    for (int64_t i = 0; i < ne; i++) {
        g->nb[fill[pairs[2 * i]]++] = pairs[2 * i + 1];
        g->nb[fill[pairs[2 * i + 1]]++] = pairs[2 * i];
    }
    free(fill);
    free(pairs);
    return VT_OK;
}

#define RING_MAX 512

/* Hessian of the normalised vertex intensities at v by quadratic fitting
 * over its 1-ring, or its 2-ring when the 1-ring does not determine a
 * quadratic.  False when neither does. */
static bool vertex_hessian(const struct vt_mesh *m, const struct vt_volume *vol,
                           const struct vadj *g, uint32_t *mark, uint32_t gen, vt_idx v,
                           double h[6])
{
    double pts[3 * RING_MAX], vals[RING_MAX];
    vt_idx ids[RING_MAX];
    int n = 0;
    ids[n++] = v;
    mark[v] = gen;
    for (int ring = 1; ring <= 2; ring++) {
        int end = n;
        for (int i = ring == 1 ? 0 : 1; i < end && n < RING_MAX; i++) {
            vt_idx c = ids[i];
            for (int64_t k = g->start[c]; k < g->start[c + 1] && n < RING_MAX; k++) {
                vt_idx w = g->nb[k];
                if (mark[w] == gen)
                    continue;
                mark[w] = gen;
                ids[n++] = w;
            }
        }
        for (int i = 0; i < n; i++) {
            memcpy(&pts[3 * i], &m->xyz[3 * ids[i]], 3 * sizeof(double));
            vals[i] = vt_volume_norm(vol, m->val[ids[i]]);
        }
        if (n >= 10 && vt_hessian_fit_points(&m->xyz[3 * v], pts, vals, n, h) == VT_OK)
            return true;
    }
    return false;
}

enum vt_status vt_background_fit_mesh(struct vt_mesh *m, const struct vt_volume *vol,
                                      const struct vt_metric_params *mp, int threads,
                                      struct vt_background *bg, struct vt_error *err)
{
    struct vadj g = {0};
    enum vt_status rc = vadj_build(m, &g);
    uint32_t *mark = calloc((size_t)m->nv + 1, sizeof *mark);
    if (rc != VT_OK || !mark) {
        free(g.start);
        free(g.nb);
        free(mark);
        return vt_error_set(err, VT_ENOMEM, "mesh metric: out of memory");
    }
    for (vt_idx v = 0; v < m->nv; v++) {
        double h[6] = {0, 0, 0, 0, 0, 0};
        if (!(m->vflag[v] & VT_VDEAD))
            vertex_hessian(m, vol, &g, mark, (uint32_t)v + 1, v, h);
        vt_metric_from_hessian(h, mp, &m->met[6 * v]);
    }
    free(g.start);
    free(g.nb);
    free(mark);
    return vt_background_from_mesh(m, vt_background_fit_n_max(vol), threads, bg, err);
}
