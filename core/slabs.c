/* The slab phases of bulk passes (see slabs.h): the box is cut across z
 * into VT_SLABS slabs, or half as many on a smaller mesh (cut_of), each
 * with its box, the slab widened by
 * VT_SLAB_MARGIN of its thickness.  The even slabs run at once, each on a
 * worker of the crew taking its own candidates in the pass's order, then
 * the odd ones; what a slab cannot do inside its box waits for the
 * caller's sequential rest of the pass, again in the pass's order.  Two
 * slabs of one parity are a slab apart and widened by less than half of
 * it, so what one writes (tets in its box) the other neither writes nor
 * reads (tets holding an end of one of its candidates, in its box;
 * vt_op_collapse_in): each slab's result, its order of freed slots
 * included, is the same on any thread, and the freed slots join the free
 * list slab by slab.  On the 100^3 dual grid, 97% of the run's collapses
 * happen in the slabs.
 */
#include "slabs.h"

#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#include "bigmem.h"
#include "parallel.h"

#define VT_SLAB_MARGIN 0.45

/* The workers of a slab phase, each with its own scratch on the shared
 * mesh (vt_remesh_worker_init); a slab takes a free one for its run. */
struct crew {
    struct vt_remesh **w;
    struct vt_mesh *wm;
    bool *busy;
    int nw;
    pthread_mutex_t lock;
};

static void crew_free(struct crew *cw)
{
    for (int k = 0; cw->w && k < cw->nw; k++)
        if (cw->w[k]) {
            vt_remesh_worker_cleanup(cw->w[k]);
            free(cw->w[k]);
        }
    free(cw->w);
    free(cw->wm);
    free(cw->busy);
    pthread_mutex_destroy(&cw->lock);
}

/* The cut of a phase: how many slabs, how thick. */
struct cut {
    int n;
    double width;
};

/* VT_SLABS slabs on a mesh of at least VT_SLABS_FINE_NV vertex slots, half
 * as many below (a count of the mesh, not of the threads: the result is
 * the same on any thread), unless a test sets the count. */
static struct cut cut_of(const struct vt_remesh *r)
{
    const struct vt_mesh *m = r->m;
    int n = r->test.slabs               ? r->test.slabs
            : m->nv >= VT_SLABS_FINE_NV ? VT_SLABS
                                        : VT_SLABS / 2;
    return (struct cut){n, m->box_hi[2] / n};
}

static enum vt_status crew_init(struct crew *cw, const struct vt_remesh *r,
                                const struct cut *c)
{
    *cw = (struct crew){.nw = r->p->threads < c->n / 2 ? r->p->threads : c->n / 2};
    pthread_mutex_init(&cw->lock, NULL);
    cw->w = calloc((size_t)cw->nw, sizeof *cw->w);
    cw->wm = calloc((size_t)cw->nw, sizeof *cw->wm);
    cw->busy = calloc((size_t)cw->nw, sizeof *cw->busy);
    if (!cw->w || !cw->wm || !cw->busy)
        goto fail;
    for (int k = 0; k < cw->nw; k++)
        if (!(cw->w[k] = malloc(sizeof *cw->w[k])) ||
            vt_remesh_worker_init(cw->w[k], &cw->wm[k], r) != VT_OK) {
            free(cw->w[k]);
            cw->w[k] = NULL;
            goto fail;
        }
    return VT_OK;
fail:
    crew_free(cw);
    return VT_ENOMEM;
}

static int crew_take(struct crew *cw)
{
    pthread_mutex_lock(&cw->lock);
    int k = 0;
    while (cw->busy[k])
        k++;
    cw->busy[k] = true;
    pthread_mutex_unlock(&cw->lock);
    return k;
}

static void crew_give(struct crew *cw, int k)
{
    pthread_mutex_lock(&cw->lock);
    cw->busy[k] = false;
    pthread_mutex_unlock(&cw->lock);
}

/* The order of a parity pass over the slabs without its barrier: the even
 * slabs first, in order, and an odd slab as soon as both its even
 * neighbours are done (only they share any of its box), so a worker that
 * ends early starts an odd slab while another still runs an even one.
 * Every slab still sees its region as both its neighbours left it, so the
 * result is the one of the two passes with a barrier between them. */
struct slab_sched {
    pthread_mutex_t lock;
    pthread_cond_t ready;
    bool taken[VT_SLABS], done[VT_SLABS];
    int n; /* slabs of the cut */
    struct crew *cw;
    void (*run)(void *ctx, struct vt_remesh *w, int s);
    void *ctx;
};

static bool slab_ready(const struct slab_sched *sc, int s)
{
    return s % 2 == 0 || (sc->done[s - 1] && (s + 1 == sc->n || sc->done[s + 1]));
}

/* The next slab for a free worker, or -1 when every one is taken. */
static int slab_next(struct slab_sched *sc)
{
    pthread_mutex_lock(&sc->lock);
    int s = -1;
    for (;;) {
        bool left = false;
        for (int k = 0; k < sc->n && s < 0; k++) {
            int c = k < sc->n / 2 ? 2 * k : 2 * (k - sc->n / 2) + 1;
            if (sc->taken[c])
                continue;
            left = true;
            if (slab_ready(sc, c))
                s = c;
        }
        if (s >= 0 || !left)
            break;
        pthread_cond_wait(&sc->ready, &sc->lock);
    }
    if (s >= 0)
        sc->taken[s] = true;
    pthread_mutex_unlock(&sc->lock);
    return s;
}

static void slab_worker(void *ctx, int64_t chunk, int64_t begin, int64_t end)
{
    struct slab_sched *sc = ctx;
    (void)chunk, (void)begin, (void)end;
    int k = crew_take(sc->cw);
    for (int s; (s = slab_next(sc)) >= 0;) {
        sc->run(sc->ctx, sc->cw->w[k], s);
        pthread_mutex_lock(&sc->lock);
        sc->done[s] = true;
        pthread_cond_broadcast(&sc->ready);
        pthread_mutex_unlock(&sc->lock);
    }
    crew_give(sc->cw, k);
}

/* Runs run(ctx, worker, s) for every slab on the crew, in that order. */
static void run_slabs(struct crew *cw, const struct cut *c,
                      void (*run)(void *, struct vt_remesh *, int), void *ctx)
{
    struct slab_sched sc = {.n = c->n, .cw = cw, .run = run, .ctx = ctx};
    pthread_mutex_init(&sc.lock, NULL);
    pthread_cond_init(&sc.ready, NULL);
    vt_parallel_for(cw->nw, cw->nw, 1, slab_worker, &sc);
    pthread_cond_destroy(&sc.ready);
    pthread_mutex_destroy(&sc.lock);
}

static int slab_at(const struct cut *c, const struct vt_mesh *m, vt_idx v)
{
    int s = (int)floor(m->xyz[3 * v + 2] / c->width);
    return s < 0 ? 0 : s >= c->n ? c->n - 1 : s;
}

/* The box slab s writes in: the slab widened by VT_SLAB_MARGIN of its
 * thickness, open at the ends of the stack. */
static void slab_box(const struct cut *c, int s, double lo[3], double hi[3])
{
    double mg = VT_SLAB_MARGIN * c->width;
    for (int d = 0; d < 2; d++)
        lo[d] = -INFINITY, hi[d] = INFINITY;
    lo[2] = s == 0 ? -INFINITY : s * c->width - mg;
    hi[2] = s == c->n - 1 ? INFINITY : (s + 1) * c->width + mg;
}

/* Whether vertex v lies in slab s's box. */
static bool in_slab_box(const struct cut *c, const struct vt_mesh *m, vt_idx v, int s)
{
    double lo[3], hi[3];
    slab_box(c, s, lo, hi);
    return m->xyz[3 * v + 2] >= lo[2] && m->xyz[3 * v + 2] <= hi[2];
}

/* Whether a slab worker at its k-th item stops: every `every` items it
 * reads the cancel flag, and the first to see it stops the others. */
static bool slab_stop(atomic_bool *stop, const atomic_int *cancel, int64_t k,
                      int64_t every)
{
    if (k % every != 0)
        return false;
    if (atomic_load(stop) || (cancel && atomic_load(cancel))) {
        atomic_store(stop, true);
        return true;
    }
    return false;
}

/* Puts a slab's list of n free slots (head to tail through tadj) in
 * front of the mesh's free list. */
static void slots_back(struct vt_mesh *m, vt_idx head, vt_idx tail, vt_idx n)
{
    if (n <= 0)
        return;
    m->tadj[4 * tail] = m->free_head;
    if (m->free_head == VT_NONE)
        m->free_tail = tail;
    m->free_head = head;
    m->nt_free += n;
}

struct slabs {
    const atomic_int *cancel;
    const struct vt_edge_item *c;
    int64_t *idx; /* the candidates of slab s: idx[start[s], start[s + 1]) */
    int64_t start[VT_SLABS + 1];
    uint8_t *later; /* per candidate: for the sequential rest */
    struct cut cut;
    uint32_t clock0; /* the clock at the start, every slab's first */
    struct crew cw;
    atomic_bool stop;
    /* per slab: its freed slots (a list through tadj) and counters */
    vt_idx head[VT_SLABS], tail[VT_SLABS], nfree[VT_SLABS];
    int64_t done[VT_SLABS];
    uint32_t clock[VT_SLABS];
};

static void slab_run(void *ctx, struct vt_remesh *w, int s)
{
    struct slabs *sl = ctx;
    const struct vt_mesh *m = w->m;
    double lo[3], hi[3];
    slab_box(&sl->cut, s, lo, hi);
    w->clock = sl->clock0;
    int64_t done = 0;
    for (int64_t j = sl->start[s]; j < sl->start[s + 1]; j++) {
        if (slab_stop(&sl->stop, sl->cancel, j - sl->start[s], VT_CANCEL_EVERY))
            break;
        int64_t i = sl->idx[j];
        vt_idx a = sl->c[i].a, b = sl->c[i].b;
        if ((m->vflag[a] | m->vflag[b]) & VT_VDEAD)
            continue;
        int rc = vt_op_collapse_in(w, a, b, lo, hi);
        if (rc < 0)
            sl->later[i] = 1;
        else
            done += rc;
    }
    sl->head[s] = w->m->free_head;
    sl->tail[s] = w->m->free_tail;
    sl->nfree[s] = w->m->nt_free;
    w->m->free_head = w->m->free_tail = VT_NONE;
    w->m->nt_free = 0;
    sl->done[s] = done;
    sl->clock[s] = w->clock;
}

/* The slab part of a bulk pass over c[0..n); the candidates left for the
 * sequential rest get later[i] = 1. */
enum vt_status vt_slabs_coarsen(struct vt_remesh *r, const atomic_int *cancel,
                                const struct vt_edge_item *c, int64_t n, uint8_t *later,
                                int64_t *done)
{
    struct vt_mesh *m = r->m;
    struct slabs sl = {.cancel = cancel, .c = c, .later = later, .clock0 = r->clock};
    sl.cut = cut_of(r);
    int64_t cnt[VT_SLABS] = {0};
    if (!(sl.idx = vt_big_malloc(((size_t)n + 1) * sizeof *sl.idx)))
        return VT_ENOMEM;
    if (crew_init(&sl.cw, r, &sl.cut) != VT_OK) {
        free(sl.idx);
        return VT_ENOMEM;
    }
    for (int64_t i = 0; i < n; i++) {
        int sa = slab_at(&sl.cut, m, c[i].a);
        if (in_slab_box(&sl.cut, m, c[i].b, sa))
            cnt[sa]++;
        else
            later[i] = 1;
    }
    sl.start[0] = 0;
    for (int s = 0; s < sl.cut.n; s++)
        sl.start[s + 1] = sl.start[s] + cnt[s];
    int64_t fill[VT_SLABS];
    memcpy(fill, sl.start, sizeof fill);
    for (int64_t i = 0; i < n; i++)
        if (!later[i])
            sl.idx[fill[slab_at(&sl.cut, m, c[i].a)]++] = i;
    atomic_init(&sl.stop, false);
    run_slabs(&sl.cw, &sl.cut, slab_run, &sl);
    /* the freed slots, slab by slab; the counters */
    for (int s = 0; s < sl.cut.n; s++) {
        slots_back(m, sl.head[s], sl.tail[s], sl.nfree[s]);
        *done += sl.done[s];
        r->n_collapse += sl.done[s];
        if (sl.clock[s] > r->clock)
            r->clock = sl.clock[s];
    }
    crew_free(&sl.cw);
    free(sl.idx);
    return atomic_load(&sl.stop) ? VT_ECANCELLED : VT_OK;
}

/* The slab part of a bulk move sweep.  A vertex of slab s moves in the
 * slab when every tet of its ball lies in the slab's box (slab_box) at the
 * start of the sweep; inslab[v] tells the sequential rest to skip it.  No
 * move changes the topology, so a move reads and writes only its ball and
 * its neighbours, which lay in the box then; the boxes of two slabs of one
 * parity are apart, so the even slabs move at once, each its vertices in
 * id order, then each odd one as soon as its even neighbours are done
 * (run_slabs), and the result is the same on any thread.  No swap failure
 * is recorded in a sweep, so every slab's clock starts at the sweep's.
 * The slab sums join in slab order. */
struct moves {
    const atomic_int *cancel;
    vt_idx *idx; /* the vertices of slab s: idx[start[s], start[s + 1]) */
    int64_t start[VT_SLABS + 1];
    uint32_t clock0;
    struct crew cw;
    atomic_bool stop;
    double sum[VT_SLABS];
    int64_t nmove[VT_SLABS];
    uint32_t clock[VT_SLABS];
};

static void move_run(void *ctx, struct vt_remesh *w, int s)
{
    struct moves *mv = ctx;
    w->clock = mv->clock0;
    w->n_move = 0;
    double sum = 0;
    for (int64_t j = mv->start[s]; j < mv->start[s + 1]; j++) {
        if (slab_stop(&mv->stop, mv->cancel, j - mv->start[s], 8 * VT_CANCEL_EVERY))
            break;
        double d;
        vt_op_move(w, mv->idx[j], &d);
        sum += d;
    }
    mv->sum[s] = sum;
    mv->nmove[s] = w->n_move;
    mv->clock[s] = w->clock;
}

enum vt_status vt_slabs_move(struct vt_remesh *r, const atomic_int *cancel,
                             uint8_t *inslab, double *sum, int64_t *n)
{
    const struct vt_mesh *m = r->m;
    struct moves mv = {.cancel = cancel, .clock0 = r->clock};
    struct cut cut = cut_of(r);
    uint8_t *sv = malloc((size_t)m->nv + 1);
    mv.idx = vt_big_malloc(((size_t)m->nv + 1) * sizeof *mv.idx);
    if (!sv || !mv.idx || crew_init(&mv.cw, r, &cut) != VT_OK) {
        free(sv);
        free(mv.idx);
        return VT_ENOMEM;
    }
    /* inslab: 1 for a vertex of a slab, 2 for one with a tet beyond its
     * slab's box */
    double lo[VT_SLABS], hi[VT_SLABS];
    for (int s = 0; s < cut.n; s++) {
        double blo[3], bhi[3];
        slab_box(&cut, s, blo, bhi);
        lo[s] = blo[2];
        hi[s] = bhi[2];
    }
    for (vt_idx v = 0; v < m->nv; v++) {
        sv[v] = (uint8_t)slab_at(&cut, m, v);
        inslab[v] = inslab[v] ? 1 : 2;
    }
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        const vt_idx *tv = &m->tv[4 * t];
        double zlo = INFINITY, zhi = -INFINITY;
        for (int k = 0; k < 4; k++) {
            double z = m->xyz[3 * tv[k] + 2]; /* compared, not fmin(): no call */
            zlo = z < zlo ? z : zlo;
            zhi = z > zhi ? z : zhi;
        }
        for (int k = 0; k < 4; k++)
            if (zlo < lo[sv[tv[k]]] || zhi > hi[sv[tv[k]]])
                inslab[tv[k]] = 2;
    }
    int64_t cnt[VT_SLABS] = {0};
    for (vt_idx v = 0; v < m->nv; v++)
        if (inslab[v] == 1)
            cnt[sv[v]]++;
    for (int s = 0; s < cut.n; s++)
        mv.start[s + 1] = mv.start[s] + cnt[s];
    int64_t fill[VT_SLABS];
    memcpy(fill, mv.start, sizeof fill);
    for (vt_idx v = 0; v < m->nv; v++) {
        if (inslab[v] == 1)
            mv.idx[fill[sv[v]]++] = v;
        else
            inslab[v] = 0;
    }
    free(sv);
    atomic_init(&mv.stop, false);
    run_slabs(&mv.cw, &cut, move_run, &mv);
    for (int s = 0; s < cut.n; s++) {
        *sum += mv.sum[s];
        r->n_move += mv.nmove[s];
        if (mv.clock[s] > r->clock)
            r->clock = mv.clock[s];
    }
    *n += mv.start[cut.n];
    crew_free(&mv.cw);
    free(mv.idx);
    return atomic_load(&mv.stop) ? VT_ECANCELLED : VT_OK;
}

/* The slab part of a bulk swap sweep over c[0..nc).  A candidate tet
 * belongs to the slab of its first vertex when it lies in that slab's box
 * (a tet a slab writes has its vertices in the box, one it reads a vertex
 * in it, as in a coarsening pass); the even slabs swap
 * at once, each on a worker taking its own candidates in the sweep's order,
 * then the odd ones, as in a bulk coarsening pass: a candidate whose tet
 * has left the box by then, or whose swap would write beyond it or need
 * more slots than the slab was given,
 * gets later[i] = 1 for the sequential rest.  Each slab starts with its
 * share of the free slots (an eighth at 8 slabs), at most VT_SWAP_SLOTS,
 * and adds those it
 * frees (vt_remesh_take_slots; the mesh never grows in the slabs, and the
 * slots are the same on any thread); what is left of them, its created
 * tets and its counters join slab by slab.  An odd slab's clock starts
 * past its even neighbours', so the swap memo sees every change after the
 * failures it may hide. */
#define VT_SWAP_SLOTS 4096

struct swaps {
    const atomic_int *cancel;
    const struct vt_tet_item *c;
    double thr;
    struct cut cut;
    int64_t *idx; /* the candidates of slab s: idx[start[s], start[s + 1]) */
    int64_t start[VT_SLABS + 1];
    uint8_t *later;
    uint32_t clock0;
    struct crew cw;
    atomic_bool stop;
    vt_idx head[VT_SLABS], tail[VT_SLABS], nfree[VT_SLABS];
    int64_t done[VT_SLABS], known[VT_SLABS], wrong[VT_SLABS];
    uint32_t clock[VT_SLABS];
    vt_idx *created[VT_SLABS];
    int64_t ncreated[VT_SLABS];
    bool nomem;
};

/* Whether tet t lies in slab s's box. */
static bool tet_in_slab(const struct vt_mesh *m, const struct cut *c, vt_idx t, int s)
{
    for (int k = 0; k < 4; k++)
        if (!in_slab_box(c, m, m->tv[4 * t + k], s))
            return false;
    return true;
}

static void swap_run(void *ctx, struct vt_remesh *w, int s)
{
    struct swaps *sw = ctx;
    struct vt_mesh *m = w->m;
    double lo[3], hi[3];
    slab_box(&sw->cut, s, lo, hi);
    m->free_head = sw->head[s];
    m->free_tail = sw->tail[s];
    m->nt_free = sw->nfree[s];
    /* an odd slab's changes come after its even neighbours' */
    w->clock = sw->clock0;
    for (int q = s - 1; s % 2 && q <= s + 1 && q < sw->cut.n; q += 2)
        if (sw->clock[q] > w->clock)
            w->clock = sw->clock[q];
    w->record_created = true;
    w->ncreated = 0;
    w->test.swap_memo_known = w->test.swap_memo_wrong = 0;
    int64_t done = 0;
    for (int64_t j = sw->start[s]; j < sw->start[s + 1]; j++) {
        if (slab_stop(&sw->stop, sw->cancel, j - sw->start[s], VT_CANCEL_EVERY))
            break;
        int64_t i = sw->idx[j];
        vt_idx t = sw->c[i].t;
        if (!vt_mesh_tet_live(m, t) || vt_remesh_tet_q(w, t) >= sw->thr)
            continue;
        int rc = tet_in_slab(m, &sw->cut, t, s) ? vt_op_swap_tet_in(w, t, lo, hi) : -1;
        if (rc < 0)
            sw->later[i] = 1;
        else
            done += rc;
    }
    sw->head[s] = m->free_head;
    sw->tail[s] = m->free_tail;
    sw->nfree[s] = m->nt_free;
    m->free_head = m->free_tail = VT_NONE;
    m->nt_free = 0;
    sw->done[s] = done;
    sw->known[s] = w->test.swap_memo_known;
    sw->wrong[s] = w->test.swap_memo_wrong;
    sw->clock[s] = w->clock;
    sw->ncreated[s] = w->ncreated;
    if (w->ncreated > 0 &&
        (sw->created[s] = malloc((size_t)w->ncreated * sizeof *w->created)))
        memcpy(sw->created[s], w->created, (size_t)w->ncreated * sizeof *w->created);
    else if (w->ncreated > 0)
        sw->nomem = true;
}

enum vt_status vt_slabs_swap(struct vt_remesh *r, const atomic_int *cancel,
                             const struct vt_tet_item *c, int64_t nc, double thr,
                             uint8_t *later, int64_t *done)
{
    struct vt_mesh *m = r->m;
    struct swaps sw = {.cancel = cancel, .c = c, .thr = thr, .later = later};
    sw.cut = cut_of(r);
    enum vt_status rc = VT_ENOMEM;
    int64_t cnt[VT_SLABS] = {0};
    int8_t *of = malloc((size_t)nc + 1);
    sw.idx = vt_big_malloc(((size_t)nc + 1) * sizeof *sw.idx);
    if (!of || !sw.idx || crew_init(&sw.cw, r, &sw.cut) != VT_OK) {
        free(of);
        free(sw.idx);
        return VT_ENOMEM;
    }
    int ns = sw.cut.n;
    vt_idx per = m->nt_free / ns < VT_SWAP_SLOTS ? m->nt_free / ns : VT_SWAP_SLOTS;
    for (int s = 0; s < ns; s++)
        sw.nfree[s] = vt_remesh_take_slots(r, per, &sw.head[s], &sw.tail[s]);
    for (int64_t i = 0; i < nc; i++) {
        vt_idx t = c[i].t;
        of[i] = -1;
        if (vt_mesh_tet_live(m, t)) {
            int s = slab_at(&sw.cut, m, m->tv[4 * t]);
            if (tet_in_slab(m, &sw.cut, t, s))
                of[i] = (int8_t)s;
        }
        if (of[i] < 0)
            later[i] = 1;
        else
            cnt[of[i]]++;
    }
    for (int s = 0; s < ns; s++)
        sw.start[s + 1] = sw.start[s] + cnt[s];
    int64_t fill[VT_SLABS];
    memcpy(fill, sw.start, sizeof fill);
    for (int64_t i = 0; i < nc; i++)
        if (of[i] >= 0)
            sw.idx[fill[of[i]]++] = i;
    free(of);
    atomic_init(&sw.stop, false);
    sw.clock0 = r->clock;
    run_slabs(&sw.cw, &sw.cut, swap_run, &sw);
    r->clock = sw.clock0;
    for (int s = 0; s < ns; s++)
        if (sw.clock[s] > r->clock)
            r->clock = sw.clock[s];
    int64_t ncreated = r->ncreated;
    for (int s = 0; s < ns; s++)
        ncreated += sw.ncreated[s];
    if (sw.nomem)
        goto out;
    if (ncreated > r->created_cap) {
        vt_idx *p = realloc(r->created, (size_t)ncreated * sizeof *p);
        if (!p)
            goto out;
        r->created = p;
        r->created_cap = ncreated;
    }
    for (int s = 0; s < ns; s++) {
        slots_back(m, sw.head[s], sw.tail[s], sw.nfree[s]);
        if (sw.ncreated[s] > 0)
            memcpy(r->created + r->ncreated, sw.created[s],
                   (size_t)sw.ncreated[s] * sizeof *r->created);
        r->ncreated += sw.ncreated[s];
        *done += sw.done[s];
        r->n_swap += sw.done[s];
        r->test.swap_memo_known += sw.known[s];
        r->test.swap_memo_wrong += sw.wrong[s];
    }
    rc = atomic_load(&sw.stop) ? VT_ECANCELLED : VT_OK;
out:
    for (int s = 0; s < ns; s++)
        free(sw.created[s]);
    crew_free(&sw.cw);
    free(sw.idx);
    return rc;
}
