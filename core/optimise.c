/* The shape optimisation phase (see optimise.h): rounds of swaps,
 * smoothing and collapses on the tets under q_bad, worst first, until a
 * round changes nothing. */
#include "optimise.h"

#include <math.h>
#include <stdlib.h>

/* Look at the cancel flag every this many operations (as the driver does:
 * a few milliseconds of work at most between looks). */
#define VT_OPTIMISE_CANCEL_EVERY 512

void vt_optimise_opts_from(struct vt_optimise_opts *o, const struct vt_params *p,
                           atomic_int *cancel)
{
    o->q_bad = p->shape_quality;
    o->rounds = p->shape_rounds;
    o->cancel = cancel;
}

struct bad {
    double q;
    vt_idx t;
};

/* Worst first; equal qualities by slot (a total order, so the sort is
 * deterministic). */
static int cmp_bad(const void *x, const void *y)
{
    const struct bad *a = x, *b = y;
    if (a->q != b->q)
        return a->q < b->q ? -1 : 1;
    return (a->t > b->t) - (a->t < b->t);
}

struct list {
    struct bad *b;
    int64_t n, cap;
    vt_idx *v;
    int64_t nv, vcap;
};

static enum vt_status collect(const struct vt_remesh *r, double q_bad, struct list *l)
{
    const struct vt_mesh *m = r->m;
    l->n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t) || !(vt_remesh_tet_q(r, t) < q_bad))
            continue;
        if (l->n == l->cap) {
            int64_t cap = l->cap ? 2 * l->cap : 1024;
            struct bad *g = realloc(l->b, (size_t)cap * sizeof *g);
            if (!g)
                return VT_ENOMEM;
            l->b = g, l->cap = cap;
        }
        l->b[l->n++] = (struct bad){vt_remesh_tet_q(r, t), t};
    }
    if (l->n > 1)
        qsort(l->b, (size_t)l->n, sizeof *l->b, cmp_bad);
    return VT_OK;
}

static int cmp_idx(const void *x, const void *y)
{
    vt_idx a = *(const vt_idx *)x, b = *(const vt_idx *)y;
    return (a > b) - (a < b);
}

/* The distinct vertices of the listed tets, in id order. */
static enum vt_status bad_vertices(struct vt_remesh *r, struct list *l)
{
    enum vt_status rc = vt_remesh_vmark_begin(r);
    if (rc != VT_OK)
        return rc;
    l->nv = 0;
    for (int64_t i = 0; i < l->n; i++) {
        vt_idx t = l->b[i].t;
        if (!vt_mesh_tet_live(r->m, t))
            continue;
        for (int k = 0; k < 4; k++) {
            vt_idx v = r->m->tv[4 * t + k];
            if (vt_remesh_vmark(r, v))
                continue;
            if (l->nv == l->vcap) {
                int64_t cap = l->vcap ? 2 * l->vcap : 1024;
                vt_idx *g = realloc(l->v, (size_t)cap * sizeof *g);
                if (!g)
                    return VT_ENOMEM;
                l->v = g, l->vcap = cap;
            }
            l->v[l->nv++] = v;
        }
    }
    if (l->nv > 1)
        qsort(l->v, (size_t)l->nv, sizeof *l->v, cmp_idx);
    return VT_OK;
}

static bool cancelled(const struct vt_optimise_opts *o, int64_t i)
{
    return o->cancel && i % VT_OPTIMISE_CANCEL_EVERY == 0 && atomic_load(o->cancel);
}

/* Collapses of the edges of tet t, shortest first, until one is done. */
static bool collapse_tet(struct vt_remesh *r, vt_idx t)
{
    static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    const vt_idx *tv = &r->m->tv[4 * t];
    vt_idx a[6], b[6];
    double len[6];
    for (int e = 0; e < 6; e++) {
        a[e] = tv[E[e][0]], b[e] = tv[E[e][1]];
        len[e] = vt_remesh_length(r, a[e], b[e]);
    }
    for (int done = 0; done < 6; done++) {
        int best = -1;
        for (int e = 0; e < 6; e++)
            if (len[e] >= 0 && (best < 0 || len[e] < len[best]))
                best = e;
        len[best] = -1;
        if (vt_op_collapse_improve(r, a[best], b[best]))
            return true;
    }
    return false;
}

struct short_edge {
    double len;
    vt_idx a, b;
};

/* Shortest first; equal lengths by ends (a total order). */
static int cmp_short(const void *x, const void *y)
{
    const struct short_edge *p = x, *q = y;
    if (p->len != q->len)
        return p->len < q->len ? -1 : 1;
    if (p->a != q->a)
        return p->a < q->a ? -1 : 1;
    return (p->b > q->b) - (p->b < q->b);
}

/* Collapses of the edges shorter than the band, shortest first, keeping
 * every new tet at q_bad or above the worst it replaces: what the
 * coarsening could not merge before the shape moves.  *done counts them. */
static enum vt_status collapse_short(struct vt_remesh *r,
                                     const struct vt_optimise_opts *o, int64_t *done)
{
    vt_idx *pairs;
    int64_t ne, n = 0;
    *done = 0;
    enum vt_status rc = vt_mesh_edges(r->m, &pairs, &ne);
    if (rc != VT_OK)
        return rc;
    struct short_edge *c = malloc(((size_t)ne + 1) * sizeof *c);
    if (!c) {
        free(pairs);
        return VT_ENOMEM;
    }
    for (int64_t i = 0; i < ne && rc == VT_OK; i++) {
        if (cancelled(o, i))
            rc = VT_ECANCELLED;
        double len = vt_remesh_length(r, pairs[2 * i], pairs[2 * i + 1]);
        if (len < VT_BAND_LO)
            c[n++] = (struct short_edge){len, pairs[2 * i], pairs[2 * i + 1]};
    }
    free(pairs);
    if (n > 1)
        qsort(c, (size_t)n, sizeof *c, cmp_short);
    for (int64_t i = 0; i < n && rc == VT_OK; i++) {
        if (cancelled(o, i))
            rc = VT_ECANCELLED;
        else if (!((r->m->vflag[c[i].a] | r->m->vflag[c[i].b]) & VT_VDEAD))
            *done += vt_op_collapse_keep(r, c[i].a, c[i].b, o->q_bad);
    }
    free(c);
    return rc;
}

/* One round; *changed counts the operations done. */
static enum vt_status round_once(struct vt_remesh *r, const struct vt_optimise_opts *o,
                                 struct list *l, int64_t *changed)
{
    enum vt_status rc;
    *changed = 0;
    if (cancelled(o, 0))
        return VT_ECANCELLED;
    if ((rc = collapse_short(r, o, changed)) != VT_OK ||
        (rc = collect(r, o->q_bad, l)) != VT_OK)
        return rc;
    for (int64_t i = 0; i < l->n; i++) {
        if (cancelled(o, i))
            return VT_ECANCELLED;
        vt_idx t = l->b[i].t;
        if (vt_mesh_tet_live(r->m, t) && vt_remesh_tet_q(r, t) < o->q_bad)
            *changed += vt_op_swap_tet(r, t);
    }
    if ((rc = collect(r, o->q_bad, l)) != VT_OK || (rc = bad_vertices(r, l)) != VT_OK)
        return rc;
    for (int64_t i = 0; i < l->nv; i++) {
        if (cancelled(o, i))
            return VT_ECANCELLED;
        if (!(r->m->vflag[l->v[i]] & VT_VDEAD))
            *changed += vt_op_smooth(r, l->v[i]);
    }
    if ((rc = collect(r, o->q_bad, l)) != VT_OK)
        return rc;
    for (int64_t i = 0; i < l->n; i++) {
        if (cancelled(o, i))
            return VT_ECANCELLED;
        vt_idx t = l->b[i].t;
        if (vt_mesh_tet_live(r->m, t) && vt_remesh_tet_q(r, t) < o->q_bad)
            *changed += collapse_tet(r, t);
    }
    return VT_OK;
}

enum vt_status vt_optimise_run(struct vt_remesh *r, const struct vt_optimise_opts *o)
{
    struct list l = {0};
    enum vt_status rc = VT_OK;
    r->shape_band = true;
    for (int k = 0; k < o->rounds && rc == VT_OK; k++) {
        int64_t changed;
        rc = round_once(r, o, &l, &changed);
        if (changed == 0)
            break;
    }
    r->shape_band = false;
    free(l.b);
    free(l.v);
    return rc;
}
