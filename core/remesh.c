/* What the operators share: context, background sampling, metric quality
 * and length (see remesh.h).  The cavity replacement that rewires the
 * adjacency after every operation is cavity.c.
 */
#include "remesh.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "parallel.h"

/* Empties the length cache. */
static void lslot_clear(struct vt_remesh *r)
{
    for (size_t i = 0; r->cache.lslot && i <= r->cache.lslot_mask; i++)
        r->cache.lslot[i].a = r->cache.lslot[i].b = VT_NONE;
}

enum vt_status vt_remesh_init(struct vt_remesh *r, struct vt_mesh *m,
                              const struct vt_metric_field *field,
                              const struct vt_volume *vol, const struct vt_params *p)
{
    memset(r, 0, VT_REMESH_CLEARED);
    r->m = m;
    r->field = field;
    r->vol = vol;
    r->p = p;
    r->pass = 1;
    if (!(r->scratch.fslot = malloc(VT_FSLOTS * sizeof *r->scratch.fslot)))
        return VT_ENOMEM;
    enum vt_status st = vt_length_accel_init(&r->acc, field);
    if (st == VT_OK)
        st = vt_remesh_length_cache_fit(r, (int64_t)vt_mesh_nt_live(m) * 5 / 4);
    return st != VT_OK ? st : vt_remesh_sync(r);
}

/* Frees what a worker owns as well: scratch, marks and length cache. */
static void free_own(struct vt_remesh *r)
{
    free(r->scratch.tmark);
    free(r->scratch.vmark);
    free(r->created);
    free(r->scratch.ball);
    free(r->scratch.ball2);
    free(r->scratch.shell);
    free(r->cache.lslot);
    free(r->scratch.fslot);
    r->scratch.tmark = r->scratch.vmark = NULL;
    r->created = r->scratch.ball = r->scratch.ball2 = r->scratch.shell = NULL;
    r->cache.lslot = NULL;
    r->cache.lslot_mask = 0;
    r->scratch.fslot = NULL;
}

void vt_remesh_cleanup(struct vt_remesh *r)
{
    if (!r)
        return;
    vt_length_accel_cleanup(&r->acc);
    free_own(r);
    free(r->cache.vstamp);
    free(r->cache.vmoved);
    free(r->cache.vver);
    free(r->cache.vchange);
    free(r->cache.tswapfail);
    free(r->cache.tq);
    free(r->cache.tnc);
    r->cache.vstamp = r->cache.vver = r->cache.vchange = r->cache.tswapfail = NULL;
    r->cache.vmoved = NULL;
    r->cache.tq = r->cache.tnc = NULL;
    r->cache.tq_cap = 0;
}

enum vt_status vt_remesh_worker_init(struct vt_remesh *w, struct vt_mesh *wm,
                                     const struct vt_remesh *r)
{
    memcpy(w, r, VT_REMESH_CLEARED);
    *wm = *r->m;
    wm->free_head = wm->free_tail = VT_NONE;
    wm->nt_free = 0;
    w->m = wm;
    w->scratch.tmark = w->scratch.vmark = NULL;
    w->scratch.tmark_cap = w->scratch.vmark_cap = 0;
    w->scratch.tgen = w->scratch.vgen = 0;
    w->record_created = false;
    w->created = NULL;
    w->ncreated = w->created_cap = 0;
    w->n_split = w->n_collapse = w->n_swap = w->n_move = 0;
    w->worker = true;
    w->deferred = false;
    w->box_lo = w->box_hi = NULL;
    w->test.swap_memo_known = w->test.swap_memo_wrong = 0;
    w->scratch.ball = w->scratch.ball2 = w->scratch.shell = NULL;
    w->scratch.ball_cap = w->scratch.ball2_cap = w->scratch.shell_cap = 0;
    w->cache.lslot = NULL; /* see vt_remesh_length */
    w->cache.lslot_mask = 0;
    w->scratch.fslot = malloc(VT_FSLOTS * sizeof *w->scratch.fslot);
    if (!w->scratch.fslot) {
        vt_remesh_worker_cleanup(w);
        return VT_ENOMEM;
    }
    return VT_OK;
}

void vt_remesh_worker_cleanup(struct vt_remesh *w)
{
    free_own(w);
}

vt_idx vt_remesh_take_slots(struct vt_remesh *r, vt_idx n, vt_idx *head, vt_idx *tail_out)
{
    struct vt_mesh *m = r->m;
    vt_idx k = n < m->nt_free ? n : m->nt_free;
    *head = *tail_out = VT_NONE;
    if (k <= 0)
        return 0;
    vt_idx tail = m->free_head;
    for (vt_idx i = 1; i < k; i++)
        tail = m->tadj[4 * tail];
    *head = m->free_head;
    m->free_head = m->tadj[4 * tail];
    m->tadj[4 * tail] = VT_NONE;
    m->nt_free -= k;
    if (m->free_head == VT_NONE)
        m->free_tail = VT_NONE;
    *tail_out = tail;
    return k;
}

enum vt_status vt_remesh_sync(struct vt_remesh *r)
{
    if (r->m->nv <= r->cache.vstamp_cap)
        return VT_OK;
    vt_idx cap = r->m->nv_cap > r->m->nv ? r->m->nv_cap : r->m->nv;
    uint32_t *s = realloc(r->cache.vstamp, (size_t)cap * sizeof *s);
    if (!s)
        return VT_ENOMEM;
    r->cache.vstamp = s;
    uint8_t *mv = realloc(r->cache.vmoved, (size_t)cap);
    if (!mv)
        return VT_ENOMEM; /* vstamp keeps its old size: all stay consistent */
    r->cache.vmoved = mv;
    uint32_t *vv = realloc(r->cache.vver, (size_t)cap * sizeof *vv);
    if (!vv)
        return VT_ENOMEM;
    r->cache.vver = vv;
    uint32_t *vc = realloc(r->cache.vchange, (size_t)cap * sizeof *vc);
    if (!vc)
        return VT_ENOMEM;
    r->cache.vchange = vc;
    /* unchanged so far: a vertex born of a split is stamped by the
     * vt_cavity_apply that gives it its tets */
    memset(vc + r->cache.vstamp_cap, 0, (size_t)(cap - r->cache.vstamp_cap) * sizeof *vc);
    memset(s + r->cache.vstamp_cap, 0, (size_t)(cap - r->cache.vstamp_cap) * sizeof *s);
    memset(vv + r->cache.vstamp_cap, 0, (size_t)(cap - r->cache.vstamp_cap) * sizeof *vv);
    /* a new vertex counts as moved: no earlier length holds for it */
    memset(mv + r->cache.vstamp_cap, 1, (size_t)(cap - r->cache.vstamp_cap));
    r->cache.vstamp_cap = cap;
    return VT_OK;
}

enum vt_status vt_remesh_compact(struct vt_remesh *r, vt_idx **vmap_out)
{
    vt_idx nv_old = r->m->nv, nt_old = r->m->nt, *vmap, *tmap;
    enum vt_status st = vt_mesh_compact(r->m, &vmap, &tmap);
    if (st != VT_OK)
        return st;
    if (r->cache.tq) /* tmap is increasing on the live tets too */
        for (vt_idx t = 0; t < nt_old; t++)
            if (tmap[t] != VT_NONE) {
                r->cache.tq[tmap[t]] = r->cache.tq[t];
                r->cache.tnc[tmap[t]] = r->cache.tnc[t];
                r->cache.tswapfail[tmap[t]] = 0;
            }
    free(tmap);
    /* vmap is increasing on the live vertices: compact the flags in place */
    vt_idx n = nv_old < r->cache.vstamp_cap ? nv_old : r->cache.vstamp_cap, covered = 0;
    for (vt_idx v = 0; v < n; v++)
        if (vmap[v] != VT_NONE) {
            r->cache.vstamp[vmap[v]] = r->cache.vstamp[v];
            r->cache.vmoved[vmap[v]] = r->cache.vmoved[v];
            covered = vmap[v] + 1;
        }
    /* vertices beyond what was covered are new to the flags (sync) */
    r->cache.vstamp_cap = covered;
    /* the cache is keyed by vertex ids, which have changed */
    memset(r->cache.vver, 0, (size_t)covered * sizeof *r->cache.vver);
    lslot_clear(r);
    /* and so are the swap failures */
    memset(r->cache.vchange, 0, (size_t)covered * sizeof *r->cache.vchange);
    if (vmap_out)
        *vmap_out = vmap;
    else
        free(vmap);
    return vt_remesh_sync(r);
}

void vt_remesh_clear_moved(struct vt_remesh *r)
{
    if (r->cache.vstamp_cap)
        memset(r->cache.vmoved, 0, (size_t)r->cache.vstamp_cap);
}

/* Grows a mark array to cover n entries (new entries unmarked). */
static enum vt_status grow_marks(uint32_t **marks, vt_idx *cap, vt_idx n)
{
    if (n <= *cap)
        return VT_OK;
    vt_idx nc = n > 2 * *cap ? n : 2 * *cap;
    uint32_t *p = vt_big_realloc(*marks, (size_t)nc * sizeof *p);
    if (!p)
        return VT_ENOMEM;
    memset(p + *cap, 0, (size_t)(nc - *cap) * sizeof *p);
    *marks = p;
    *cap = nc;
    return VT_OK;
}

enum vt_status vt_remesh_tmark_begin(struct vt_remesh *r)
{
    if (grow_marks(&r->scratch.tmark, &r->scratch.tmark_cap, r->m->nt) != VT_OK)
        return VT_ENOMEM;
    if (++r->scratch.tgen == 0) {
        memset(r->scratch.tmark, 0,
               (size_t)r->scratch.tmark_cap * sizeof *r->scratch.tmark);
        r->scratch.tgen = 1;
    }
    return VT_OK;
}

int vt_remesh_ball_visit(struct vt_remesh *r, vt_idx v, bool (*visit)(void *, vt_idx),
                         void *ctx)
{
    const struct vt_mesh *m = r->m;
    if (vt_remesh_tmark_begin(r) != VT_OK)
        return -1;
    vt_idx t0 = m->v2t[v];
    if (t0 == VT_NONE)
        return 0;
    if (r->scratch.ball_cap < 64) {
        vt_idx *p = realloc(r->scratch.ball, 64 * sizeof *p);
        if (!p)
            return -1;
        r->scratch.ball = p;
        r->scratch.ball_cap = 64;
    }
    /* The walk's arrays in locals: the stores into the marks and the ball
     * could otherwise alias them, and every step would load them again. */
    const vt_idx *tv = m->tv, *tadj = m->tadj;
    uint32_t *mark = r->scratch.tmark, gen = r->scratch.tgen;
    vt_idx *ball = r->scratch.ball;
    int n = 0;
    ball[n++] = t0;
    mark[t0] = gen;
    if (visit && !visit(ctx, t0))
        return -2;
    for (int head = 0; head < n; head++) {
        vt_idx t = ball[head];
        for (int f = 0; f < 4; f++) {
            if (tv[4 * t + f] == v)
                continue;
            vt_idx a = tadj[4 * t + f];
            if (a == VT_NONE)
                continue;
            vt_idx u = (vt_idx)((uint32_t)a >> 2); /* a >= 0: a / 4 */
            if (mark[u] == gen)
                continue;
            if (n == r->scratch.ball_cap) {
                vt_idx *p = realloc(ball, 2 * (size_t)r->scratch.ball_cap * sizeof *p);
                if (!p)
                    return -1;
                r->scratch.ball = ball = p;
                r->scratch.ball_cap *= 2;
            }
            mark[u] = gen;
            ball[n++] = u;
            if (visit && !visit(ctx, u))
                return -2;
        }
    }
    return n;
}

int vt_remesh_ball(struct vt_remesh *r, vt_idx v)
{
    return vt_remesh_ball_visit(r, v, NULL, NULL);
}

enum vt_status vt_remesh_vmark_begin(struct vt_remesh *r)
{
    if (grow_marks(&r->scratch.vmark, &r->scratch.vmark_cap, r->m->nv) != VT_OK)
        return VT_ENOMEM;
    if (++r->scratch.vgen == 0) {
        memset(r->scratch.vmark, 0,
               (size_t)r->scratch.vmark_cap * sizeof *r->scratch.vmark);
        r->scratch.vgen = 1;
    }
    return VT_OK;
}

void vt_remesh_new_pass(struct vt_remesh *r)
{
    if (++r->pass == 0) {
        memset(r->cache.vstamp, 0, (size_t)r->cache.vstamp_cap * sizeof *r->cache.vstamp);
        r->pass = 1;
    }
}

void vt_remesh_sample_vertex(struct vt_remesh *r, vt_idx v)
{
    const double *p = &r->m->xyz[3 * v];
    vt_metric_field_sample(r->field, p, &r->m->met[6 * v]);
    r->m->val[v] = r->vol ? vt_volume_sample(r->vol, p) : 0.0f;
}

enum vt_status vt_remesh_cover_tets(struct vt_remesh *r, vt_idx n)
{
    if (n <= r->cache.tq_cap)
        return VT_OK;
    vt_idx nc = n > 2 * r->cache.tq_cap ? n : 2 * r->cache.tq_cap;
    double *p = vt_big_realloc(r->cache.tq, (size_t)nc * sizeof *p);
    if (!p)
        return VT_ENOMEM;
    r->cache.tq = p;
    if (!(p = vt_big_realloc(r->cache.tnc, (size_t)nc * sizeof *p)))
        return VT_ENOMEM; /* tq_cap unchanged: tq is only larger than needed */
    r->cache.tnc = p;
    uint32_t *f = vt_big_realloc(r->cache.tswapfail, (size_t)nc * sizeof *f);
    if (!f)
        return VT_ENOMEM;
    r->cache.tswapfail = f;
    r->cache.tq_cap = nc;
    return VT_OK;
}

static void refresh_chunk(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct vt_remesh *r = ctx;
    const struct vt_mesh *m = r->m;
    (void)c;
    for (vt_idx t = (vt_idx)begin; t < (vt_idx)end; t++) {
        r->cache.tq[t] = vt_mesh_tet_live(m, t) ? vt_remesh_tet_quality(m, t) : NAN;
        r->cache.tnc[t] = -1;
        r->cache.tswapfail[t] = 0;
    }
}

enum vt_status vt_remesh_refresh_qualities(struct vt_remesh *r)
{
    const struct vt_mesh *m = r->m;
    vt_idx n = m->nt_cap > m->nt ? m->nt_cap : m->nt;
    enum vt_status st =
        vt_remesh_cover_tets(r, n > 0 ? n : 1); /* tq != NULL: the cache is on */
    if (st != VT_OK)
        return st;
    /* each tet on its own: any thread count gives the same values */
    return vt_parallel_for(r->p ? r->p->threads : 1, m->nt, 16384, refresh_chunk, r);
}

double vt_remesh_quality(const struct vt_mesh *m, vt_idx a, vt_idx b, vt_idx c, vt_idx d)
{
    double mm[6];
    vt_metric_mean4(&m->met[6 * a], &m->met[6 * b], &m->met[6 * c], &m->met[6 * d], mm);
    return vt_metric_tet_quality_pts(&m->xyz[3 * a], &m->xyz[3 * b], &m->xyz[3 * c],
                                     &m->xyz[3 * d], mm);
}

static struct vt_len_slot *lslot_of(const struct vt_remesh *r, vt_idx a, vt_idx b)
{
    uint64_t h = ((uint64_t)(uint32_t)a << 32 | (uint32_t)b) * 0x9E3779B97F4A7C15ull;
    return &r->cache.lslot[(size_t)(h ^ (h >> 31)) & r->cache.lslot_mask];
}

/* Edge ab as the cache keys it: a < b. */
static void edge_key(vt_idx *a, vt_idx *b)
{
    if (*a > *b) {
        vt_idx x = *a;
        *a = *b;
        *b = x;
    }
}

bool vt_remesh_length_cached(const struct vt_remesh *r, vt_idx a, vt_idx b, double *len)
{
    if (!r->cache.lslot)
        return false;
    edge_key(&a, &b);
    const struct vt_len_slot *s = lslot_of(r, a, b);
    if (s->a != a || s->b != b || b >= r->cache.vstamp_cap || s->va != r->cache.vver[a] ||
        s->vb != r->cache.vver[b])
        return false;
    *len = s->len;
    return true;
}

void vt_remesh_length_store(struct vt_remesh *r, vt_idx a, vt_idx b, double len)
{
    edge_key(&a, &b);
    if (!r->cache.lslot || b >= r->cache.vstamp_cap)
        return; /* no cache, or not covered by the move counts yet (sync) */
    *lslot_of(r, a, b) =
        (struct vt_len_slot){a, b, r->cache.vver[a], r->cache.vver[b], len};
}

double vt_remesh_length(struct vt_remesh *r, vt_idx a, vt_idx b)
{
    double len;
    if (vt_remesh_length_cached(r, a, b, &len))
        return len;
    len = vt_length_accel_length(&r->acc, &r->m->xyz[3 * a], &r->m->xyz[3 * b], NULL);
    vt_remesh_length_store(r, a, b, len);
    return len;
}

enum vt_status vt_remesh_length_cache_fit(struct vt_remesh *r, int64_t ne)
{
    int lg = VT_LSLOTS_MIN_LOG2;
    while (lg < VT_LSLOTS_MAX_LOG2 && ((int64_t)1 << lg) < 2 * ne)
        lg++;
    size_t n = (size_t)1 << lg;
    if (r->cache.lslot && n <= r->cache.lslot_mask + 1)
        return VT_OK;
    struct vt_len_slot *p = vt_big_malloc(n * sizeof *p);
    if (!p)
        return VT_ENOMEM;
    free(r->cache.lslot);
    r->cache.lslot = p;
    r->cache.lslot_mask = n - 1;
    lslot_clear(r);
    return VT_OK;
}
