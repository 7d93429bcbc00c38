/* Volume and surface measures of the paper's evaluation; see eval.h for the
 * design (surfaces, the bucket grid, the sampling). */
#include "eval.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

bool vt_region_inside(const struct vt_region *reg, const double x[3])
{
    if (reg->is_sphere) {
        double d2 = 0;
        for (int k = 0; k < 3; k++)
            d2 += (x[k] - reg->c[k]) * (x[k] - reg->c[k]);
        return d2 <= reg->r * reg->r;
    }
    const struct vt_volume *v = reg->mask;
    double y[3];
    for (int r = 0; r < 3; r++)
        y[r] = reg->to_mask[r][0] * x[0] + reg->to_mask[r][1] * x[1] +
               reg->to_mask[r][2] * x[2] + reg->to_mask[r][3];
    int idx[3], n[3] = {v->nx, v->ny, v->nz};
    for (int d = 0; d < 3; d++) {
        double f = floor(y[d] / v->spacing_mm[d] + 0.5);
        if (f < 0 || f >= n[d])
            return false;
        idx[d] = (int)f;
    }
    float val = v->data[idx[0] + (size_t)v->nx * (idx[1] + (size_t)v->ny * idx[2])];
    return reg->label < 0 ? val != 0.0f : lrintf(val) == reg->label;
}

double vt_region_volume(const struct vt_region *reg)
{
    if (reg->is_sphere)
        return 4.0 / 3.0 * M_PI * reg->r * reg->r * reg->r;
    const struct vt_volume *v = reg->mask;
    size_t n = (size_t)v->nx * v->ny * v->nz, k = 0;
    for (size_t i = 0; i < n; i++)
        k += reg->label < 0 ? v->data[i] != 0.0f : lrintf(v->data[i]) == reg->label;
    return (double)k * v->spacing_mm[0] * v->spacing_mm[1] * v->spacing_mm[2];
}

double vt_eval_inside_mark(const struct vt_mesh *m, const struct vt_region *reg,
                           uint8_t *keep, int64_t *count)
{
    double vol = 0;
    int64_t n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (keep)
            keep[t] = 0;
        if (!vt_mesh_tet_live(m, t))
            continue;
        bool in = true;
        for (int k = 0; k < 4 && in; k++)
            in = vt_region_inside(reg, &m->xyz[3 * m->tv[4 * t + k]]);
        if (in) {
            vol += vt_mesh_tet_volume(m, t);
            n++;
            if (keep)
                keep[t] = 1;
        }
    }
    if (count)
        *count = n;
    return vol;
}

double vt_eval_inside_volume(const struct vt_mesh *m, const struct vt_region *reg,
                             int64_t *count)
{
    return vt_eval_inside_mark(m, reg, NULL, count);
}

double vt_eval_threshold(const struct vt_mesh *m, double frac, uint8_t *keep,
                         int64_t *count)
{
    float vmax = -INFINITY;
    for (vt_idx v = 0; v < m->nv; v++)
        if (!(m->vflag[v] & VT_VDEAD))
            vmax = fmaxf(vmax, m->val[v]);
    double thr = frac * vmax, vol = 0;
    int64_t n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        keep[t] = 0;
        if (!vt_mesh_tet_live(m, t))
            continue;
        bool in = true;
        for (int k = 0; k < 4 && in; k++)
            in = m->val[m->tv[4 * t + k]] >= thr;
        if (in) {
            keep[t] = 1;
            vol += vt_mesh_tet_volume(m, t);
            n++;
        }
    }
    if (count)
        *count = n;
    return vol;
}

/* ---- surfaces ----------------------------------------------------------- */

void vt_surface_destroy(struct vt_surface *s)
{
    if (!s)
        return;
    free(s->tri);
    free(s);
}

static enum vt_status surface_new(struct vt_surface **out, struct vt_error *err)
{
    struct vt_surface *s = calloc(1, sizeof *s);
    if (!s)
        return vt_error_set(err, VT_ENOMEM, "surface: out of memory");
    for (int d = 0; d < 3; d++) {
        s->lo[d] = INFINITY;
        s->hi[d] = -INFINITY;
    }
    *out = s;
    return VT_OK;
}

static enum vt_status surface_add(struct vt_surface *s, const double *a, const double *b,
                                  const double *c, struct vt_error *err)
{
    if (s->ntri == s->cap) {
        int64_t cap = s->cap ? 2 * s->cap : 1024;
        double *t = realloc(s->tri, (size_t)cap * 9 * sizeof *t);
        if (!t)
            return vt_error_set(err, VT_ENOMEM, "surface: out of memory (%lld triangles)",
                                (long long)cap);
        s->tri = t;
        s->cap = cap;
    }
    double *t = &s->tri[9 * s->ntri++];
    const double *v[3] = {a, b, c};
    for (int i = 0; i < 3; i++)
        for (int d = 0; d < 3; d++) {
            t[3 * i + d] = v[i][d];
            s->lo[d] = fmin(s->lo[d], v[i][d]);
            s->hi[d] = fmax(s->hi[d], v[i][d]);
        }
    return VT_OK;
}

static double tri_area(const double *t)
{
    double u[3], w[3], n[3];
    for (int d = 0; d < 3; d++) {
        u[d] = t[3 + d] - t[d];
        w[d] = t[6 + d] - t[d];
    }
    n[0] = u[1] * w[2] - u[2] * w[1];
    n[1] = u[2] * w[0] - u[0] * w[2];
    n[2] = u[0] * w[1] - u[1] * w[0];
    return 0.5 * sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
}

double vt_surface_area(const struct vt_surface *s)
{
    double a = 0;
    for (int64_t i = 0; i < s->ntri; i++)
        a += tri_area(&s->tri[9 * i]);
    return a;
}

enum vt_status vt_surface_from_tets(struct vt_surface **out, const struct vt_mesh *m,
                                    const uint8_t *keep, struct vt_error *err)
{
    struct vt_surface *s = NULL;
    enum vt_status st = surface_new(&s, err);
    if (st != VT_OK)
        return st;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!keep[t] || !vt_mesh_tet_live(m, t))
            continue;
        for (int f = 0; f < 4; f++) {
            vt_idx a = m->tadj[4 * t + f];
            if (a != VT_NONE && keep[a >> 2])
                continue;
            const vt_idx *tv = &m->tv[4 * t];
            st = surface_add(s, &m->xyz[3 * tv[VT_FACE[f][0]]],
                             &m->xyz[3 * tv[VT_FACE[f][1]]],
                             &m->xyz[3 * tv[VT_FACE[f][2]]], err);
            if (st != VT_OK)
                goto fail;
        }
    }
    *out = s;
    return VT_OK;
fail:
    vt_surface_destroy(s);
    return st;
}

static bool mask_has(const struct vt_region *reg, int i, int j, int k)
{
    const struct vt_volume *v = reg->mask;
    if (i < 0 || j < 0 || k < 0 || i >= v->nx || j >= v->ny || k >= v->nz)
        return false;
    float val = v->data[i + (size_t)v->nx * (j + (size_t)v->ny * k)];
    return reg->label < 0 ? val != 0.0f : lrintf(val) == reg->label;
}

/* Inverse of the affine map x -> A x + b given as [A | b]. */
static bool affine_inverse(double a[3][4], double inv[3][4])
{
    double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
                 a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                 a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    double scale = 0;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            scale = fmax(scale, fabs(a[r][c]));
    if (!isfinite(det) || fabs(det) <= 1e-300 ||
        fabs(det) <= 1e-12 * scale * scale * scale)
        return false;
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++) {
            int r1 = (c + 1) % 3, r2 = (c + 2) % 3, c1 = (r + 1) % 3, c2 = (r + 2) % 3;
            inv[r][c] = (a[r1][c1] * a[r2][c2] - a[r1][c2] * a[r2][c1]) / det;
        }
    for (int r = 0; r < 3; r++)
        inv[r][3] = -(inv[r][0] * a[0][3] + inv[r][1] * a[1][3] + inv[r][2] * a[2][3]);
    return true;
}

static void affine_apply(double a[3][4], const double x[3], double y[3])
{
    for (int r = 0; r < 3; r++)
        y[r] = a[r][0] * x[0] + a[r][1] * x[1] + a[r][2] * x[2] + a[r][3];
}

/* The quad of voxel (i,j,k)'s face on side sgn of axis d, mapped to mesh
 * coordinates, as two triangles. */
static enum vt_status add_voxel_face(struct vt_surface *s, const struct vt_region *reg,
                                     double inv[3][4], const int ijk[3], int d, int sgn,
                                     struct vt_error *err)
{
    const double *h = reg->mask->spacing_mm;
    int d1 = (d + 1) % 3, d2 = (d + 2) % 3;
    static const int corner[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
    double q[4][3];
    for (int c = 0; c < 4; c++) {
        double y[3];
        y[d] = (ijk[d] + 0.5 * sgn) * h[d];
        y[d1] = (ijk[d1] + 0.5 * corner[c][0]) * h[d1];
        y[d2] = (ijk[d2] + 0.5 * corner[c][1]) * h[d2];
        affine_apply(inv, y, q[c]);
    }
    enum vt_status st = surface_add(s, q[0], q[1], q[2], err);
    return st != VT_OK ? st : surface_add(s, q[0], q[2], q[3], err);
}

enum vt_status vt_surface_from_mask(struct vt_surface **out, const struct vt_region *reg,
                                    struct vt_error *err)
{
    double a[3][4], inv[3][4];
    if (reg->is_sphere || !reg->mask)
        return vt_error_set(err, VT_EINVAL, "surface: the region is not a mask");
    memcpy(a, reg->to_mask, sizeof a);
    if (!affine_inverse(a, inv))
        return vt_error_set(err, VT_EINVAL, "surface: singular transform to the mask");
    struct vt_surface *s = NULL;
    enum vt_status st = surface_new(&s, err);
    if (st != VT_OK)
        return st;
    const struct vt_volume *v = reg->mask;
    for (int k = 0; k < v->nz; k++)
        for (int j = 0; j < v->ny; j++)
            for (int i = 0; i < v->nx; i++) {
                if (!mask_has(reg, i, j, k))
                    continue;
                int ijk[3] = {i, j, k};
                for (int d = 0; d < 3; d++)
                    for (int sgn = -1; sgn <= 1; sgn += 2) {
                        int nb[3] = {i, j, k};
                        nb[d] += sgn;
                        if (mask_has(reg, nb[0], nb[1], nb[2]))
                            continue;
                        st = add_voxel_face(s, reg, inv, ijk, d, sgn, err);
                        if (st != VT_OK)
                            goto fail;
                    }
            }
    *out = s;
    return VT_OK;
fail:
    vt_surface_destroy(s);
    return st;
}

enum vt_status vt_region_set_mask(struct vt_region *reg, const struct vt_volume *mask,
                                  int label, const double shift[3], struct vt_error *err)
{
    double a[3][4], inv[3][4];
    memcpy(a, mask->affine, sizeof a);
    if (!affine_inverse(a, inv))
        return vt_error_set(err, VT_EINVAL, "mask: singular affine");
    memset(reg, 0, sizeof *reg);
    reg->mask = mask;
    reg->label = label;
    /* x -> S Ainv (x + shift) + S Ainv_b, Ainv_b = inv[.][3] = -Ainv b */
    for (int r = 0; r < 3; r++) {
        double sr = mask->spacing_mm[r];
        for (int c = 0; c < 3; c++)
            reg->to_mask[r][c] = sr * inv[r][c];
        reg->to_mask[r][3] = sr * (inv[r][0] * shift[0] + inv[r][1] * shift[1] +
                                   inv[r][2] * shift[2] + inv[r][3]);
    }
    return VT_OK;
}

/* ---- point to triangle -------------------------------------------------- */

static double dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static double point_segment_dist2(const double p[3], const double a[3], const double b[3],
                                  double q[3])
{
    double ab[3], ap[3];
    for (int d = 0; d < 3; d++) {
        ab[d] = b[d] - a[d];
        ap[d] = p[d] - a[d];
    }
    double l2 = dot3(ab, ab), t = l2 > 0 ? dot3(ap, ab) / l2 : 0;
    t = t < 0 ? 0 : t > 1 ? 1 : t;
    double d2 = 0;
    for (int d = 0; d < 3; d++) {
        q[d] = a[d] + t * ab[d];
        d2 += (p[d] - q[d]) * (p[d] - q[d]);
    }
    return d2;
}

/* Closest point by the Voronoi regions of the triangle (vertex, edge, face),
 * as in Ericson, Real-Time Collision Detection 5.1.5; the face case divides
 * by twice the squared area, so a degenerate triangle goes to its edges. */
static void closest_on_triangle(const double p[3], const double a[3], const double b[3],
                                const double c[3], double q[3])
{
    double ab[3], ac[3], ap[3], bp[3], cp[3];
    for (int d = 0; d < 3; d++) {
        ab[d] = b[d] - a[d];
        ac[d] = c[d] - a[d];
        ap[d] = p[d] - a[d];
        bp[d] = p[d] - b[d];
        cp[d] = p[d] - c[d];
    }
    double n[3] = {ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2],
                   ab[0] * ac[1] - ab[1] * ac[0]};
    double n2 = dot3(n, n), s2 = fmax(dot3(ab, ab), dot3(ac, ac));
    if (!(n2 > 1e-24 * s2 * s2)) {
        double e[3], d2 = point_segment_dist2(p, a, b, q);
        double d2b = point_segment_dist2(p, b, c, e);
        if (d2b < d2) {
            d2 = d2b;
            memcpy(q, e, sizeof e);
        }
        if (point_segment_dist2(p, c, a, e) < d2)
            memcpy(q, e, sizeof e);
        return;
    }
    double d1 = dot3(ab, ap), d2 = dot3(ac, ap);
    double d3 = dot3(ab, bp), d4 = dot3(ac, bp);
    double d5 = dot3(ab, cp), d6 = dot3(ac, cp);
    double vc = d1 * d4 - d3 * d2, vb = d5 * d2 - d1 * d6, va = d3 * d6 - d5 * d4;
    double u = 0, w = 0; /* q = a + u ab + w ac */
    if (d1 <= 0 && d2 <= 0) {
        /* vertex a */
    } else if (d3 >= 0 && d4 <= d3) {
        u = 1;
    } else if (d6 >= 0 && d5 <= d6) {
        w = 1;
    } else if (vc <= 0 && d1 >= 0 && d3 <= 0) {
        u = d1 / (d1 - d3);
    } else if (vb <= 0 && d2 >= 0 && d6 <= 0) {
        w = d2 / (d2 - d6);
    } else if (va <= 0 && d4 - d3 >= 0 && d5 - d6 >= 0) {
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        u = 1 - w;
    } else {
        double den = va + vb + vc;
        u = vb / den;
        w = vc / den;
    }
    for (int d = 0; d < 3; d++)
        q[d] = a[d] + u * ab[d] + w * ac[d];
}

double vt_point_triangle_dist2(const double p[3], const double a[3], const double b[3],
                               const double c[3], double closest[3])
{
    double q[3];
    closest_on_triangle(p, a, b, c, q);
    if (closest)
        memcpy(closest, q, sizeof q);
    return (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) +
           (p[2] - q[2]) * (p[2] - q[2]);
}

/* ---- bucket grid ---------------------------------------------------------- */

struct vt_tri_index {
    const struct vt_surface *s;
    double lo[3], h[3];
    int n[3];
    int64_t *start; /* n0 n1 n2 + 1 offsets into items */
    int64_t *items; /* triangle ids, by cell */
    double *box;    /* 6 per triangle: lo, hi, to skip exact tests cheaply */
};

void vt_tri_index_destroy(struct vt_tri_index *ix)
{
    if (!ix)
        return;
    free(ix->start);
    free(ix->items);
    free(ix->box);
    free(ix);
}

static void tri_cells(const struct vt_tri_index *ix, const double *t, int c0[3],
                      int c1[3])
{
    for (int d = 0; d < 3; d++) {
        double lo = fmin(fmin(t[d], t[3 + d]), t[6 + d]);
        double hi = fmax(fmax(t[d], t[3 + d]), t[6 + d]);
        int a = (int)floor((lo - ix->lo[d]) / ix->h[d]);
        int b = (int)floor((hi - ix->lo[d]) / ix->h[d]);
        c0[d] = a < 0 ? 0 : a >= ix->n[d] ? ix->n[d] - 1 : a;
        c1[d] = b < 0 ? 0 : b >= ix->n[d] ? ix->n[d] - 1 : b;
    }
}

/* Cells about twice a typical triangle's size, so that a triangle touches
 * a handful of cells and a cell holds a handful of triangles; the count is
 * capped near the triangle count so a thin surface in a large box does not
 * allocate an empty lattice. */
static void index_layout(struct vt_tri_index *ix, const struct vt_surface *s)
{
    double ext[3], emax = 0;
    for (int d = 0; d < 3; d++) {
        ext[d] = s->hi[d] - s->lo[d];
        emax = fmax(emax, ext[d]);
    }
    if (!(emax > 0))
        emax = 1;
    double h = 2 * sqrt(2 * vt_surface_area(s) / (double)s->ntri);
    if (!(h > 1e-9 * emax))
        h = emax / 16;
    for (;;) {
        double cells = 1;
        for (int d = 0; d < 3; d++)
            cells *= fmin(ceil(ext[d] / h) + 1, 1024);
        if (cells <= 4.0 * (double)s->ntri + 64)
            break;
        h *= 1.25;
    }
    for (int d = 0; d < 3; d++) {
        int n = (int)fmin(ceil(ext[d] / h), 1024);
        ix->n[d] = n < 1 ? 1 : n;
        ix->lo[d] = s->lo[d];
        ix->h[d] = ext[d] > 0 ? ext[d] / ix->n[d] : h;
        /* the top face belongs to the last cell */
        ix->h[d] *= 1 + 1e-12;
    }
}

enum vt_status vt_tri_index_create(struct vt_tri_index **out, const struct vt_surface *s,
                                   struct vt_error *err)
{
    if (!s || s->ntri == 0)
        return vt_error_set(err, VT_EINVAL, "index: empty surface");
    struct vt_tri_index *ix = calloc(1, sizeof *ix);
    if (!ix)
        return vt_error_set(err, VT_ENOMEM, "index: out of memory");
    ix->s = s;
    index_layout(ix, s);
    size_t ncell = (size_t)ix->n[0] * ix->n[1] * ix->n[2];
    ix->start = calloc(ncell + 1, sizeof *ix->start);
    ix->box = malloc((size_t)s->ntri * 6 * sizeof *ix->box);
    if (!ix->start || !ix->box)
        goto nomem;
    for (int64_t t = 0; t < s->ntri; t++) {
        const double *tr = &s->tri[9 * t];
        for (int d = 0; d < 3; d++) {
            ix->box[6 * t + d] = fmin(fmin(tr[d], tr[3 + d]), tr[6 + d]);
            ix->box[6 * t + 3 + d] = fmax(fmax(tr[d], tr[3 + d]), tr[6 + d]);
        }
    }
    for (int pass = 0; pass < 2; pass++) {
        for (int64_t t = 0; t < s->ntri; t++) {
            int c0[3], c1[3];
            tri_cells(ix, &s->tri[9 * t], c0, c1);
            for (int k = c0[2]; k <= c1[2]; k++)
                for (int j = c0[1]; j <= c1[1]; j++)
                    for (int i = c0[0]; i <= c1[0]; i++) {
                        size_t c =
                            (size_t)i + (size_t)ix->n[0] * (j + (size_t)ix->n[1] * k);
                        if (pass == 0)
                            ix->start[c + 1]++;
                        else
                            ix->items[ix->start[c]++] = t;
                    }
        }
        if (pass == 0) {
            for (size_t c = 0; c < ncell; c++)
                ix->start[c + 1] += ix->start[c];
            ix->items = malloc((size_t)ix->start[ncell] * sizeof *ix->items);
            if (!ix->items)
                goto nomem;
        } else {
            /* the fill advanced every start to the next cell's: shift back */
            memmove(ix->start + 1, ix->start, ncell * sizeof *ix->start);
            ix->start[0] = 0;
        }
    }
    *out = ix;
    return VT_OK;
nomem:
    vt_tri_index_destroy(ix);
    return vt_error_set(err, VT_ENOMEM, "index: out of memory (%lld triangles)",
                        (long long)s->ntri);
}

static void visit_cell(const struct vt_tri_index *ix, int i, int j, int k,
                       const double p[3], double *best2, int64_t *best)
{
    size_t c = (size_t)i + (size_t)ix->n[0] * (j + (size_t)ix->n[1] * k);
    for (int64_t q = ix->start[c]; q < ix->start[c + 1]; q++) {
        /* the distance to the triangle's box bounds the exact one below:
         * far triangles and repeats from other cells cost six compares */
        const double *b = &ix->box[6 * ix->items[q]];
        double lb = 0;
        for (int d = 0; d < 3; d++) {
            double e = b[d] - p[d] > 0       ? b[d] - p[d]
                       : p[d] - b[3 + d] > 0 ? p[d] - b[3 + d]
                                             : 0;
            lb += e * e;
        }
        if (lb >= *best2)
            continue;
        const double *t = &ix->s->tri[9 * ix->items[q]];
        double d2 = vt_point_triangle_dist2(p, t, t + 3, t + 6, NULL);
        if (d2 < *best2) {
            *best2 = d2;
            *best = ix->items[q];
        }
    }
}

/* Lower bound on the distance from p to any cell outside the block of
 * Chebyshev radius r around cell c; INFINITY when the block covers the
 * grid.  Along each axis the cells beyond the block start at a plane, and
 * the Euclidean distance is at least the distance to that plane. */
static double outside_bound(const struct vt_tri_index *ix, const int c[3], int r,
                            const double p[3])
{
    double b = INFINITY;
    for (int d = 0; d < 3; d++) {
        if (c[d] - r > 0) {
            double e = p[d] - (ix->lo[d] + (c[d] - r) * ix->h[d]);
            e = e > 0 ? e : 0;
            b = e < b ? e : b;
        }
        if (c[d] + r < ix->n[d] - 1) {
            double e = ix->lo[d] + (c[d] + r + 1) * ix->h[d] - p[d];
            e = e > 0 ? e : 0;
            b = e < b ? e : b;
        }
    }
    return b;
}

double vt_tri_index_nearest(const struct vt_tri_index *ix, const double p[3],
                            int64_t *tri)
{
    int c[3];
    for (int d = 0; d < 3; d++) {
        double f = floor((p[d] - ix->lo[d]) / ix->h[d]);
        c[d] = f < 0 ? 0 : f >= ix->n[d] ? ix->n[d] - 1 : (int)f;
    }
    double best2 = INFINITY;
    int64_t best = -1;
    for (int r = 0;; r++) {
        for (int dk = -r; dk <= r; dk++) {
            int k = c[2] + dk;
            if (k < 0 || k >= ix->n[2])
                continue;
            for (int dj = -r; dj <= r; dj++) {
                int j = c[1] + dj;
                if (j < 0 || j >= ix->n[1])
                    continue;
                bool full = abs(dk) == r || abs(dj) == r;
                for (int di = -r; di <= r; di += full ? 1 : 2 * r) {
                    int i = c[0] + di;
                    if (i >= 0 && i < ix->n[0])
                        visit_cell(ix, i, j, k, p, &best2, &best);
                }
            }
        }
        double b = outside_bound(ix, c, r, p);
        if (b == INFINITY || b * b >= best2)
            break;
    }
    if (tri)
        *tri = best;
    return sqrt(best2);
}

/* ---- Hausdorff ---------------------------------------------------------- */

static uint64_t splitmix64(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uniform01(uint64_t *s)
{
    return (double)(splitmix64(s) >> 11) * 0x1.0p-53;
}

/* Distance from a point to the other surface: the analytic sphere, or a
 * triangle surface through its index. */
struct target {
    const struct vt_region *sphere; /* or NULL */
    const struct vt_tri_index *ix;
};

static double target_dist(const struct target *tg, const double p[3])
{
    if (tg->sphere) {
        const double *c = tg->sphere->c;
        double d2 = (p[0] - c[0]) * (p[0] - c[0]) + (p[1] - c[1]) * (p[1] - c[1]) +
                    (p[2] - c[2]) * (p[2] - c[2]);
        return fabs(sqrt(d2) - tg->sphere->r);
    }
    return vt_tri_index_nearest(tg->ix, p, NULL);
}

/* Samples surface s against tg: N area-weighted random points for the mean
 * (and max), every vertex and centroid for the max only.  *sum receives the
 * sum over the random points. */
static enum vt_status sample_surface(const struct vt_surface *s, const struct target *tg,
                                     int n, uint64_t seed, double *sum,
                                     struct vt_hausdorff_side *out, struct vt_error *err)
{
    double *cum = malloc((size_t)s->ntri * sizeof *cum);
    if (!cum)
        return vt_error_set(err, VT_ENOMEM, "hausdorff: out of memory");
    double acc = 0, mx = 0, total = 0;
    for (int64_t i = 0; i < s->ntri; i++)
        cum[i] = acc += tri_area(&s->tri[9 * i]);
    uint64_t rng = seed;
    for (int k = 0; k < n; k++) {
        double u = uniform01(&rng) * acc;
        int64_t lo = 0, hi = s->ntri - 1;
        while (lo < hi) {
            int64_t mid = lo + (hi - lo) / 2;
            if (cum[mid] > u)
                hi = mid;
            else
                lo = mid + 1;
        }
        const double *t = &s->tri[9 * lo];
        double r1 = sqrt(uniform01(&rng)), r2 = uniform01(&rng), p[3];
        for (int d = 0; d < 3; d++)
            p[d] = (1 - r1) * t[d] + r1 * (1 - r2) * t[3 + d] + r1 * r2 * t[6 + d];
        double dist = target_dist(tg, p);
        total += dist;
        mx = fmax(mx, dist);
    }
    /* every triangle up to n of them, then every k-th: a voxel surface of
     * a large structure has far more triangles than samples, and 4 queries
     * per triangle would dominate the whole evaluation */
    int64_t stride = s->ntri <= n ? 1 : (s->ntri + n - 1) / n;
    for (int64_t i = 0; i < s->ntri; i += stride) {
        const double *t = &s->tri[9 * i];
        double g[3];
        for (int d = 0; d < 3; d++)
            g[d] = (t[d] + t[3 + d] + t[6 + d]) / 3;
        mx = fmax(mx, target_dist(tg, g));
        for (int v = 0; v < 3; v++)
            mx = fmax(mx, target_dist(tg, t + 3 * v));
    }
    free(cum);
    out->mean = total / n;
    out->max = mx;
    out->samples = n;
    *sum = total;
    return VT_OK;
}

/* The sphere's side: a Fibonacci lattice, N points at equal area. */
static void sample_sphere(const struct vt_region *reg, const struct vt_tri_index *ix,
                          int n, double *sum, struct vt_hausdorff_side *out)
{
    const double golden = M_PI * (3 - sqrt(5.0));
    double total = 0, mx = 0;
    for (int i = 0; i < n; i++) {
        double z = 1 - (2.0 * i + 1) / n, rad = sqrt(fmax(0, 1 - z * z)),
               phi = golden * i;
        double p[3] = {reg->c[0] + reg->r * rad * cos(phi),
                       reg->c[1] + reg->r * rad * sin(phi), reg->c[2] + reg->r * z};
        double d = vt_tri_index_nearest(ix, p, NULL);
        total += d;
        mx = fmax(mx, d);
    }
    out->mean = total / n;
    out->max = mx;
    out->samples = n;
    *sum = total;
}

enum vt_status vt_eval_hausdorff_surface(const struct vt_surface *s,
                                         const struct vt_region *reg,
                                         const struct vt_hausdorff_opts *opts,
                                         struct vt_hausdorff *out, struct vt_error *err)
{
    if (!s || s->ntri == 0)
        return vt_error_set(err, VT_EINVAL, "hausdorff: the kept region is empty");
    if (!opts || opts->samples < 1)
        return vt_error_set(err, VT_EINVAL, "hausdorff: samples must be >= 1");
    struct vt_hausdorff h = {0};
    struct vt_tri_index *ix = NULL, *rix = NULL;
    struct vt_surface *rs = NULL;
    double sr = 0, sm = 0;
    enum vt_status st = vt_tri_index_create(&ix, s, err);
    if (st != VT_OK)
        return st;
    if (reg->is_sphere) {
        sample_sphere(reg, ix, opts->samples, &sr, &h.ref_to_mesh);
        struct target tg = {reg, NULL};
        st = sample_surface(s, &tg, opts->samples, opts->seed, &sm, &h.mesh_to_ref, err);
        if (st != VT_OK)
            goto fail;
        h.diagonal = 2 * reg->r * sqrt(3.0);
    } else {
        st = vt_surface_from_mask(&rs, reg, err);
        if (st != VT_OK)
            goto fail;
        if (rs->ntri == 0) {
            st = vt_error_set(err, VT_EINVAL,
                              "hausdorff: the mask holds no voxel of label %d",
                              reg->label);
            goto fail;
        }
        st = vt_tri_index_create(&rix, rs, err);
        if (st != VT_OK)
            goto fail;
        struct target to_mesh = {NULL, ix}, to_ref = {NULL, rix};
        st = sample_surface(rs, &to_mesh, opts->samples, opts->seed ^ 0x5bd1e995u, &sr,
                            &h.ref_to_mesh, err);
        if (st == VT_OK)
            st = sample_surface(s, &to_ref, opts->samples, opts->seed, &sm,
                                &h.mesh_to_ref, err);
        if (st != VT_OK)
            goto fail;
        double d2 = 0;
        for (int d = 0; d < 3; d++)
            d2 += (rs->hi[d] - rs->lo[d]) * (rs->hi[d] - rs->lo[d]);
        h.diagonal = sqrt(d2);
        h.ref_triangles = rs->ntri;
    }
    h.mesh_triangles = s->ntri;
    h.symmetric.samples = h.ref_to_mesh.samples + h.mesh_to_ref.samples;
    h.symmetric.mean = (sr + sm) / (double)h.symmetric.samples;
    h.symmetric.max = fmax(h.ref_to_mesh.max, h.mesh_to_ref.max);
    *out = h;
fail:
    vt_tri_index_destroy(rix);
    vt_surface_destroy(rs);
    vt_tri_index_destroy(ix);
    return st;
}

enum vt_status vt_eval_hausdorff(const struct vt_mesh *m, const uint8_t *keep,
                                 const struct vt_region *reg,
                                 const struct vt_hausdorff_opts *opts,
                                 struct vt_hausdorff *out, struct vt_error *err)
{
    struct vt_surface *s = NULL;
    enum vt_status st = vt_surface_from_tets(&s, m, keep, err);
    if (st == VT_OK)
        st = vt_eval_hausdorff_surface(s, reg, opts, out, err);
    vt_surface_destroy(s);
    return st;
}
