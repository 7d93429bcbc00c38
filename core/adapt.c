/* The adaptation loop: the paper's Algorithm 1 with the caps of Table I
 * (DESIGN.md section 5).
 *
 *   repeat (global loop: until std of metric edge lengths < global_tol,
 *           at most global_max times)
 *     smoothing:   swap sweeps (<= swap_max), then move sweeps (<= move_max,
 *                  until the mean metric displacement < move_tol)
 *     refinement:  repeat (<= refine_max) { split L > refine_len (and, with
 *                  split_guard, L > 2 coarsen_len; with split_fan, a split
 *                  point within coarsen_len of a shell vertex is that
 *                  vertex's fan instead); swaps; moves }
 *     coarsening:  repeat (<= coarsen_max) { collapse L < coarsen_len; swaps;
 *                  moves }
 *
 * Swap candidates are the tets whose quality is below mean - swap_k * std.
 * Split and collapse candidates are gathered, with their integrated
 * lengths, into one array per pass and processed in a fixed order (longest
 * first for splits, shortest first for collapses; ties by vertex ids), so
 * every pass is deterministic.  Statistics go to the progress hook after
 * every phase; the cancel flag is read between batches of operations.
 */
#include "adapt.h"

#include <math.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "bigmem.h"

#include "background.h"
#include "candidates.h"
#include "optimise.h"
#include "parallel.h"
#include "remesh.h"
#include "slabs.h"

/* Relative decrease of the length spread per global iteration below which
 * the loop has stalled and stops before global_max. */
#define VT_STALL 0.01
#define VT_STALL_NV 0.01
/* Below this fraction of coarsen_len for the mean edge length, the first
 * smoothing of a stage moves no vertex (run_stage). */
#define VT_TOO_FINE 0.5
/* A target_tets count this far off (relative) reruns the last stage: the
 * paper's comparisons are at 10k, 30k and 50k tets each within 5% (the
 * anisotropic trunk at 10,000 gave 10,626 with 8%; 10,196 with 5%, after
 * one rerun). */
#define VT_TARGET_SLACK 0.05
/* At most this many reruns of the last stage for a missed count (the
 * isotropic trunk phantom at 10,000 tets needs three: its count falls
 * with TELM^-5 to ^-7 where the complexity predicts ^-2.6). */
#define VT_TARGET_CORRECTIONS 3
/* The first correction moves the TELM by at most this factor either way.
 * It follows the model's slope, which is far too shallow where the count
 * model is far off (the isotropic trunk phantom: 8,686 tets where 30,000
 * were predicted, then 93,449 after the full step); the later ones follow
 * the slope measured between the last two attempts. */
#define VT_TARGET_FIRST_STEP 1.25
/* An anisotropic attempt at a target that a correction can still follow
 * stops as soon as a global iteration from the third on leaves its count
 * within VT_EARLY_MOVE of the previous one (or the loop ends) and the
 * count cannot land within VT_TARGET_SLACK whatever the rest of the run
 * does.  The rest (the remaining iterations and the shape phase) removes
 * tets where the loop left them badly shaped: the final count over the
 * count then is 1 - VT_EARLY_SHAPE_LOSS x the share of tets under
 * shape_quality there.  Measured on 35 runs of the sphere, the trunk
 * phantom and the noisy trunk at two sizes each (700 to 95,000 tets; shares
 * of 0 to 44%, the final count 0.90 to 1.02 times the count then), on the
 * 28 of at least 2,000 tets it is within 3.4% of the final count (rms
 * 1.4%), where one factor for every volume (0.966) was up to 6.2% off (rms
 * 3.6%), 3% too high on the noisy trunk, whose shape phase has almost
 * nothing to do, which made its second attempt miss as well; below 2,000
 * tets both are up to 7% off.  An iteration that moved the count by 30%
 * projects nearly as well as a steady one (within 3.4%, against 2.4% for
 * the first within 3%, which comes an iteration later on average).  A
 * miss is certain when the count projected, widened by
 * VT_EARLY_SHAPE_BAND either way, stays outside the slack.  Isotropic
 * attempts run to their end: there the loss per bad tet differs with the
 * volume (0.24 to 0.34 on the sphere, 0.37 to 0.67 on the trunk, whose
 * thin bands the shape phase thins out by 15 to 37%), so no projection
 * from the loop is accurate enough for a correction. */
#define VT_EARLY_MOVE 0.3
#define VT_EARLY_SHAPE_LOSS 0.24
#define VT_EARLY_SHAPE_BAND 0.05

/* Every edge (vt_mesh_edges() order) with its integrated length. */
struct vt_edge_lengths {
    vt_idx *pairs; /* 2 * ne */
    double *len;   /* ne */
    int64_t ne;
};

struct run {
    struct vt_remesh r;
    const struct vt_adapt_hooks *hooks;
    struct vt_stats st;
    struct timespec t0;
    int stage, nstages, iter;
    double progress;
    double telm, predicted; /* of the stage running, and the job's count (0: none) */
    /* The edges and integrated lengths of the last full measurement, still
     * those of the mesh while no operation has been applied since
     * (edges_ops): the pass that follows a report takes them as they are,
     * and the next measurement reuses the lengths of unchanged edges. */
    struct vt_edge_lengths edges;
    int64_t edges_ops;
    /* Set while a coarsening phase whose first pass was a bulk one runs
     * (all its passes and sweeps are bulk ones). */
    bool bulk_phase;
    /* The count an attempt at a target aims at, while a correction can
     * still follow it (0: none), and for an attempt stopped early as a
     * certain miss (early_miss), the final count projected. */
    double early_n, early_count;
};

/* The share of the live tets of the mesh under the shape phase's
 * threshold (from the quality cache, on during a stage). */
static double bad_share(const struct run *u)
{
    const struct vt_mesh *m = u->r.m;
    int64_t live = 0, bad = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        if (vt_mesh_tet_live(m, t)) {
            live++;
            bad += vt_remesh_tet_q(&u->r, t) < u->r.p->shape_quality;
        }
    return live > 0 ? (double)bad / (double)live : 0.0;
}

/* Whether an attempt at a target can stop: from the third iteration on,
 * its count moved by at most VT_EARLY_MOVE (or the loop is done), and the
 * final count projected from it misses the target even
 * VT_EARLY_SHAPE_BAND off; early_count then receives the one projected. */
static bool early_miss(struct run *u, int64_t prev_nt, bool loop_done)
{
    double nt = (double)u->st.nt, n = u->early_n;
    bool settled = u->iter >= 2 && fabs(nt - (double)prev_nt) <= VT_EARLY_MOVE * nt;
    if (!(n > 0) || u->r.p->iso || !(settled || loop_done))
        return false;
    double keep = 1 - VT_EARLY_SHAPE_LOSS * bad_share(u);
    if (nt * (keep - VT_EARLY_SHAPE_BAND) <= (1 + VT_TARGET_SLACK) * n &&
        nt * (keep + VT_EARLY_SHAPE_BAND) >= (1 - VT_TARGET_SLACK) * n)
        return false;
    u->early_count = nt * keep;
    return true;
}

/* Whether a pass over n items (candidate edges, or the vertices of the
 * mesh for swap and move sweeps) runs in slabs. */
static bool bulk(const struct run *u, int64_t n)
{
    int64_t min = u->r.p->bulk_min;
    return min > 0 && (n >= min || u->bulk_phase);
}

/* Operations applied so far in this stage: any change to the mesh counts. */
static int64_t ops_done(const struct vt_remesh *r)
{
    return r->n_split + r->n_collapse + r->n_swap + r->n_move;
}

static void drop_edges(struct run *u)
{
    free(u->edges.pairs);
    free(u->edges.len);
    u->edges = (struct vt_edge_lengths){0};
    u->edges_ops = -1;
}

static double now_since(const struct timespec *t0)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)(t.tv_sec - t0->tv_sec) + 1e-9 * (double)(t.tv_nsec - t0->tv_nsec);
}

static const atomic_int *cancel_flag(const struct run *u)
{
    return u->hooks ? u->hooks->cancel : NULL;
}

static bool cancelled(const struct run *u)
{
    const atomic_int *c = cancel_flag(u);
    return c && atomic_load(c);
}

/* Integrated lengths of n edges of pairs, the k-th being edge sel[k] (or k
 * when sel is NULL), into len[edge]: from the remesher's length cache
 * where it has them, the others integrated on the run's threads and stored
 * there. */
static enum vt_status edge_lengths(struct vt_remesh *r, const vt_idx *pairs,
                                   const int64_t *sel, int64_t n, double *len)
{
    int64_t nm = 0, *miss = vt_big_malloc(((size_t)n + 1) * sizeof *miss);
    vt_idx *mp = vt_big_malloc(((size_t)n + 1) * 2 * sizeof *mp);
    double *ml = NULL;
    enum vt_status rc = VT_ENOMEM;
    if (!miss || !mp)
        goto done;
    for (int64_t k = 0; k < n; k++) {
        int64_t i = sel ? sel[k] : k;
        vt_idx a = pairs[2 * i], b = pairs[2 * i + 1];
        if (vt_remesh_length_cached(r, a, b, &len[i]))
            continue;
        miss[nm] = i;
        mp[2 * nm] = a;
        mp[2 * nm + 1] = b;
        nm++;
    }
    if (!(ml = vt_big_malloc(((size_t)nm + 1) * sizeof *ml)))
        goto done;
    if ((rc = vt_edge_lengths(r->m, &r->acc, mp, nm, r->p->threads, ml)) != VT_OK)
        goto done;
    for (int64_t k = 0; k < nm; k++) {
        len[miss[k]] = ml[k];
        vt_remesh_length_store(r, mp[2 * k], mp[2 * k + 1], ml[k]);
    }
done:
    free(miss);
    free(mp);
    free(ml);
    return rc;
}

/* Every edge of the mesh with its integrated length, kept as the run's
 * edges (edges_ops, moved flags cleared).  Lengths of the previous
 * measurement are reused for the edges that still exist with neither end
 * moved: both lists are sorted by (a, b), so one merge finds them, and only
 * the other edges are looked up in the length cache or integrated.  The
 * lengths are exactly those a fresh measurement gives. */
static enum vt_status measure_edges(struct run *u)
{
    struct vt_remesh *r = &u->r;
    const struct vt_edge_lengths *old = &u->edges;
    vt_idx *pairs = NULL;
    double *len = NULL;
    int64_t ne = 0, *todo = NULL;
    enum vt_status rc = vt_mesh_edges_threads(r->m, r->p->threads, &pairs, &ne);
    if (rc != VT_OK)
        return rc;
    if ((rc = vt_remesh_length_cache_fit(r, ne)) != VT_OK)
        goto done;
    len = vt_big_malloc(((size_t)ne + 1) * sizeof *len);
    todo = vt_big_malloc(((size_t)ne + 1) * sizeof *todo);
    if (!len || !todo) {
        rc = VT_ENOMEM;
        goto done;
    }
    if (old->ne == 0) {
        /* the first measurement of the stage: every edge, straight into
         * len (what the cache holds is the same), then into the cache */
        if ((rc = vt_edge_lengths(r->m, &r->acc, pairs, ne, r->p->threads, len)) != VT_OK)
            goto done;
        for (int64_t i = 0; i < ne; i++)
            vt_remesh_length_store(r, pairs[2 * i], pairs[2 * i + 1], len[i]);
    } else {
        int64_t j = 0, nt = 0;
        for (int64_t i = 0; i < ne; i++) {
            vt_idx a = pairs[2 * i], b = pairs[2 * i + 1];
            while (j < old->ne && (old->pairs[2 * j] < a ||
                                   (old->pairs[2 * j] == a && old->pairs[2 * j + 1] < b)))
                j++;
            if (j < old->ne && old->pairs[2 * j] == a && old->pairs[2 * j + 1] == b &&
                !vt_remesh_moved(r, a) && !vt_remesh_moved(r, b))
                len[i] = old->len[j];
            else
                todo[nt++] = i;
        }
        if ((rc = edge_lengths(r, pairs, todo, nt, len)) != VT_OK)
            goto done;
    }
    drop_edges(u);
    u->edges = (struct vt_edge_lengths){pairs, len, ne};
    u->edges_ops = ops_done(r);
    vt_remesh_clear_moved(r);
    pairs = NULL;
    len = NULL;
done:
    free(pairs);
    free(len);
    free(todo);
    return rc;
}

/* The run's edges, measured again unless the mesh is unchanged since. */
static enum vt_status current_edges(struct run *u)
{
    if (u->edges.pairs && u->edges_ops == ops_done(&u->r))
        return VT_OK;
    return measure_edges(u);
}

/* Whether a report has a reader: without a progress hook, the reports
 * only the hook reads (the smoothing and refinement phases') are not made,
 * and the others compute only the counts and lengths the loop reads. */
static bool report_read(const struct run *u)
{
    return u->hooks && u->hooks->progress;
}

/* Computes the statistics and reports them; VT_ECANCELLED when asked to
 * stop.  Without a reader (report_read), an optional report only checks
 * for the stop, and the others compute the counts and lengths alone (all
 * the loop reads; the end, VT_PHASE_DONE, computes everything). */
static enum vt_status report_if(struct run *u, enum vt_phase ph, bool optional)
{
    struct vt_remesh *r = &u->r;
    bool due = ph == VT_PHASE_DONE || report_read(u);
    if (optional && !due)
        return cancelled(u) ? VT_ECANCELLED : VT_OK;
    enum vt_status rc = current_edges(u);
    if (rc == VT_OK && due)
        rc = vt_stats_from_lengths(r->m, u->edges.len, u->edges.ne, r->cache.tq,
                                   r->cache.tnc, r->p->threads, &u->st);
    else if (rc == VT_OK)
        rc =
            vt_stats_lengths_only(r->m, u->edges.len, u->edges.ne, r->p->threads, &u->st);
    if (rc != VT_OK)
        return rc;
    if (!due)
        return cancelled(u) ? VT_ECANCELLED : VT_OK;
    int gmax = r->p->global_max > 0 ? r->p->global_max : 1;
    double within = (u->iter * 3.0 + (ph == VT_PHASE_SMOOTH    ? 1
                                      : ph == VT_PHASE_REFINE  ? 2
                                      : ph == VT_PHASE_COARSEN ? 3
                                                               : 0)) /
                    (3.0 * gmax);
    double pr = ph == VT_PHASE_DONE ? 1.0 : (u->stage + fmin(within, 1.0)) / u->nstages;
    u->progress = fmax(u->progress, fmin(pr, 1.0));
    u->st.n_split = r->n_split;
    u->st.n_collapse = r->n_collapse;
    u->st.n_swap = r->n_swap;
    u->st.n_move = r->n_move;
    u->st.elapsed_s = now_since(&u->t0);
    u->st.stage = u->stage;
    u->st.nstages = u->nstages;
    u->st.iteration = u->iter;
    u->st.telm = u->telm;
    u->st.predicted_tets = u->predicted;
    u->st.phase = ph;
    u->st.progress = u->progress;
    if (u->hooks && u->hooks->progress)
        u->hooks->progress(&u->st, u->hooks->user);
    return cancelled(u) ? VT_ECANCELLED : VT_OK;
}

static enum vt_status report(struct run *u, enum vt_phase ph)
{
    return report_if(u, ph, false);
}

/* Swaps the candidates c[0..nc) (tets below thr, sorted worst first), on
 * a mesh of at least bulk_min vertices (or in a bulk coarsening phase)
 * most of them in slabs first (vt_slabs_swap); returns the number of swaps
 * done or -1 on cancel. */
static int64_t swap_candidates(struct run *u, struct vt_tet_item *c, int64_t nc,
                               double thr)
{
    struct vt_remesh *r = &u->r;
    struct vt_mesh *m = r->m;
    int64_t done = 0;
    uint8_t *later = NULL;
    if (bulk(u, m->nv)) {
        enum vt_status rc = VT_ENOMEM;
        if ((later = calloc((size_t)nc + 1, 1)))
            rc = vt_slabs_swap(r, cancel_flag(u), c, nc, thr, later, &done);
        if (rc != VT_OK) {
            free(later);
            return -1;
        }
    }
    for (int64_t i = 0; i < nc; i++) {
        if (i % VT_CANCEL_EVERY == 0 && cancelled(u)) {
            free(later);
            return -1;
        }
        if (later && !later[i])
            continue;
        vt_idx t = c[i].t;
        /* The slot may have been freed or reused by an earlier swap. */
        if (!vt_mesh_tet_live(m, t) || vt_remesh_tet_q(r, t) >= thr)
            continue;
        done += vt_op_swap_tet(r, t);
    }
    free(later);
    return done;
}

/* The swap sweeps of a phase: the first over every tet below mean - k std
 * (the threshold is fixed then), each next one over the tets the previous
 * sweep created that are still below it, until a sweep swaps nothing or
 * swap_max sweeps were done. */
static enum vt_status swap_sweeps(struct run *u)
{
    struct vt_remesh *r = &u->r;
    struct vt_mesh *m = r->m;
    if (r->p->swap_max <= 0)
        return VT_OK;
    double s = 0, s2 = 0;
    int64_t n = 0;
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        double q = vt_remesh_tet_q(r, t);
        s += q;
        s2 += q * q;
        n++;
    }
    double mean = n ? s / n : 0, sd = n ? sqrt(fmax(0, s2 / n - mean * mean)) : 0;
    double thr = mean - r->p->swap_k * sd;
    int64_t nc = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        nc += vt_mesh_tet_live(m, t) && vt_remesh_tet_q(r, t) < thr;
    struct vt_tet_item *c = vt_big_malloc(((size_t)nc + 1) * sizeof *c);
    if (!c)
        return VT_ENOMEM;
    nc = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        if (vt_mesh_tet_live(m, t) && vt_remesh_tet_q(r, t) < thr)
            c[nc++] = (struct vt_tet_item){vt_remesh_tet_q(r, t), t};
    enum vt_status rc = VT_OK;
    r->record_created = true;
    for (int sweep = 0; sweep < r->p->swap_max && nc > 0; sweep++) {
        vt_tet_items_sort(c, nc);
        r->ncreated = 0;
        int64_t k = swap_candidates(u, c, nc, thr);
        if (k < 0) {
            rc = VT_ECANCELLED;
            break;
        }
        if (k == 0)
            break;
        struct vt_tet_item *grown = realloc(c, ((size_t)r->ncreated + 1) * sizeof *c);
        if (!grown) {
            rc = VT_ENOMEM;
            break;
        }
        c = grown;
        nc = 0;
        for (int64_t i = 0; i < r->ncreated; i++) {
            vt_idx t = r->created[i];
            if (!vt_mesh_tet_live(m, t))
                continue;
            double q = vt_remesh_tet_q(r, t);
            if (q < thr)
                c[nc++] = (struct vt_tet_item){q, t};
        }
    }
    r->record_created = false;
    free(c);
    return rc;
}

/* Whether vertex v moves in a sweep over every vertex (all) or over the
 * vertices touched in the current pass. */
static bool to_move(struct run *u, bool all, vt_idx v)
{
    const struct vt_mesh *m = u->r.m;
    return !(m->vflag[v] & VT_VDEAD) && vt_mesh_vclass(m, v) != VT_CORNER &&
           (all || vt_remesh_touched(&u->r, v));
}

/* One sweep of moves over every vertex (all == true) or over the vertices
 * touched in the current pass, in id order; on a mesh of at least bulk_min
 * vertices (or in a bulk coarsening phase) most of them move in slabs
 * first (vt_slabs_move).  Returns the mean metric displacement, or -1 on
 * cancel. */
static double move_sweep(struct run *u, bool all)
{
    struct vt_mesh *m = u->r.m;
    double sum = 0;
    int64_t n = 0;
    uint8_t *inslab = NULL;
    if (bulk(u, m->nv)) {
        enum vt_status rc = VT_ENOMEM;
        if ((inslab = calloc((size_t)m->nv + 1, 1))) {
            for (vt_idx v = 0; v < m->nv; v++)
                inslab[v] = to_move(u, all, v);
            rc = vt_slabs_move(&u->r, cancel_flag(u), inslab, &sum, &n);
        }
        if (rc != VT_OK) {
            free(inslab);
            return -1;
        }
    }
    for (vt_idx v = 0; v < m->nv; v++) {
        if (v % (8 * VT_CANCEL_EVERY) == 0 && cancelled(u)) {
            free(inslab);
            return -1;
        }
        if ((inslab && inslab[v]) || !to_move(u, all, v))
            continue;
        double d;
        vt_op_move(&u->r, v, &d);
        sum += d;
        n++;
    }
    free(inslab);
    return n ? sum / n : 0;
}

/* Swaps, then moves: of every vertex in the smoothing phase (all), of the
 * vertices the phase's splits, collapses and swaps touched otherwise. */
static enum vt_status swaps_and_moves(struct run *u, bool all)
{
    const struct vt_params *p = u->r.p;
    enum vt_status rc = swap_sweeps(u);
    if (rc != VT_OK)
        return rc;
    for (int i = 0; i < p->move_max; i++) {
        double d = move_sweep(u, all);
        if (d < 0)
            return VT_ECANCELLED;
        if (d < p->move_tol)
            break;
    }
    return VT_OK;
}

/* The edges with an end touched in the current pass, sorted: from the
 * balls of the touched vertices while they are few, else by filtering
 * every edge (the same list either way). */
static enum vt_status touched_edges(struct vt_remesh *r, vt_idx **pairs, int64_t *ne)
{
    struct vt_mesh *m = r->m;
    int64_t n = 0;
    for (vt_idx v = 0; v < m->nv; v++)
        n += !(m->vflag[v] & VT_VDEAD) && vt_remesh_touched(r, v);
    if (4 * n <= (int64_t)m->nv) {
        vt_idx *verts = malloc(((size_t)n + 1) * sizeof *verts);
        if (!verts)
            return VT_ENOMEM;
        n = 0;
        for (vt_idx v = 0; v < m->nv; v++)
            if (!(m->vflag[v] & VT_VDEAD) && vt_remesh_touched(r, v))
                verts[n++] = v;
        enum vt_status rc = vt_mesh_edges_around(m, verts, n, r->p->threads, pairs, ne);
        free(verts);
        return rc;
    }
    enum vt_status rc = vt_mesh_edges_threads(m, r->p->threads, pairs, ne);
    if (rc != VT_OK)
        return rc;
    int64_t k = 0;
    for (int64_t i = 0; i < *ne; i++)
        if (vt_remesh_touched(r, (*pairs)[2 * i]) ||
            vt_remesh_touched(r, (*pairs)[2 * i + 1])) {
            (*pairs)[2 * k] = (*pairs)[2 * i];
            (*pairs)[2 * k + 1] = (*pairs)[2 * i + 1];
            k++;
        }
    *ne = k;
    return VT_OK;
}

/* Edges whose integrated length is beyond the threshold (above it when
 * longer, else below), sorted for processing.  With touched_only, only the
 * edges with an end touched in the current pass are measured: a later
 * coarsening pass only needs to look where the previous one changed
 * something; every edge otherwise, through the run's edges. */
static enum vt_status collect_edges(struct run *u, bool longer, double thr,
                                    bool touched_only, struct vt_edge_item **out,
                                    int64_t *nout)
{
    struct vt_remesh *r = &u->r;
    const vt_idx *pairs;
    const double *len;
    int64_t ne;
    vt_idx *own_pairs = NULL;
    double *own_len = NULL;
    struct vt_edge_item *c = NULL;
    enum vt_status rc = VT_OK;
    if (!touched_only) {
        if ((rc = current_edges(u)) != VT_OK)
            return rc;
        pairs = u->edges.pairs;
        len = u->edges.len;
        ne = u->edges.ne;
    } else {
        if ((rc = touched_edges(r, &own_pairs, &ne)) != VT_OK)
            return rc;
        if (!(own_len = vt_big_malloc(((size_t)ne + 1) * sizeof *own_len))) {
            rc = VT_ENOMEM;
            goto done;
        }
        if ((rc = edge_lengths(r, own_pairs, NULL, ne, own_len)) != VT_OK)
            goto done;
        pairs = own_pairs;
        len = own_len;
    }
    if (!(c = vt_big_malloc(((size_t)ne + 1) * sizeof *c))) {
        rc = VT_ENOMEM;
        goto done;
    }
    int64_t n = 0;
    for (int64_t i = 0; i < ne; i++)
        if (longer ? len[i] > thr : len[i] < thr)
            c[n++] = (struct vt_edge_item){len[i], pairs[2 * i], pairs[2 * i + 1]};
    if ((rc = vt_edge_items_sort(c, n, longer, r->p->threads)) != VT_OK) {
        free(c);
        goto done;
    }
    *out = c;
    *nout = n;
done:
    free(own_pairs);
    free(own_len);
    return rc;
}

/* One split pass; *done receives the count. */
static enum vt_status refine_pass(struct run *u, int64_t *done)
{
    struct vt_edge_item *c;
    int64_t n;
    *done = 0;
    enum vt_status rc =
        collect_edges(u, true, vt_params_split_len(u->r.p), false, &c, &n);
    if (rc != VT_OK)
        return rc;
    vt_remesh_new_pass(&u->r);
    for (int64_t i = 0; i < n; i++) {
        if (i % VT_CANCEL_EVERY == 0 && cancelled(u)) {
            free(c);
            return VT_ECANCELLED;
        }
        *done += vt_op_split(&u->r, c[i].a, c[i].b);
    }
    free(c);
    return VT_OK;
}

/* Drops the dead slots once they are the majority (a dual-grid start
 * kills most of its 5.8 M tets in the first coarsening pass, and every
 * later sweep would walk them).  The run's edges follow the renumbering;
 * vt_mesh_compact() keeps the order of the live items, so the edge list
 * stays sorted. */
static enum vt_status compact_if_sparse(struct run *u)
{
    struct vt_mesh *m = u->r.m;
    if (2 * (int64_t)vt_mesh_nt_live(m) > (int64_t)m->nt)
        return VT_OK;
    vt_idx *vmap;
    enum vt_status rc = vt_remesh_compact(&u->r, &vmap);
    if (rc != VT_OK)
        return rc;
    struct vt_edge_lengths *e = &u->edges;
    int64_t k = 0;
    for (int64_t i = 0; i < e->ne; i++) {
        vt_idx a = vmap[e->pairs[2 * i]], b = vmap[e->pairs[2 * i + 1]];
        if (a == VT_NONE || b == VT_NONE)
            continue;
        e->pairs[2 * k] = a;
        e->pairs[2 * k + 1] = b;
        e->len[k++] = e->len[i];
    }
    e->ne = k;
    free(vmap);
    return VT_OK;
}

static enum vt_status coarsen_pass(struct run *u, bool first, int64_t *done)
{
    struct vt_remesh *r = &u->r;
    struct vt_edge_item *c;
    int64_t n;
    *done = 0;
    enum vt_status rc = collect_edges(u, false, r->p->coarsen_len, !first, &c, &n);
    if (rc != VT_OK)
        return rc;
    vt_remesh_new_pass(r);
    uint8_t *later = NULL;
    if (first)
        u->bulk_phase = bulk(u, n);
    if (bulk(u, n)) {
        if (!(later = vt_big_malloc((size_t)n + 1))) {
            free(c);
            return VT_ENOMEM;
        }
        memset(later, 0, (size_t)n + 1);
        if ((rc = vt_slabs_coarsen(r, cancel_flag(u), c, n, later, done)) != VT_OK) {
            free(later);
            free(c);
            return rc;
        }
    }
    for (int64_t i = 0; i < n; i++) {
        if (i % VT_CANCEL_EVERY == 0 && cancelled(u)) {
            free(later);
            free(c);
            return VT_ECANCELLED;
        }
        if (later && !later[i])
            continue;
        vt_idx a = c[i].a, b = c[i].b;
        if ((r->m->vflag[a] | r->m->vflag[b]) & VT_VDEAD)
            continue;
        /* The length is still exact: it depends on the two ends' positions
         * and the background only, and no vertex moves within a pass (the
         * collapses then cascade within one pass, which a dual-grid start
         * needs). */
        *done += vt_op_collapse(r, a, b);
    }
    free(later);
    free(c);
    return compact_if_sparse(u);
}

#define TRY(x)                                                                           \
    do {                                                                                 \
        if ((rc = (x)) != VT_OK)                                                         \
            return rc;                                                                   \
    } while (0)

static enum vt_status run_stage(struct run *u)
{
    const struct vt_params *p = u->r.p;
    enum vt_status rc;
    double prev_std = INFINITY;
    int64_t prev_nv = 0, prev_nt = 0;
    u->early_count = 0;
    for (u->iter = 0; u->iter < p->global_max; u->iter++) {
        /* A mesh whose edges are on average shorter than half the collapse
         * length (a dual-grid start: 0.1 against 0.35 on the 100^3 sphere
         * at TELM 5) loses nearly every vertex in its first coarsening.
         * Its first smoothing swaps, which shapes what the collapses
         * merge, but moves no vertex: on that sphere the moves took a fifth
         * of the run, and keeping them left the worst quality at 0.238
         * instead of 0.208 for the same share in band (82.9%, 82.4%). */
        bool too_fine = u->iter == 0 && u->st.len_mean < VT_TOO_FINE * p->coarsen_len;
        TRY(too_fine ? swap_sweeps(u) : swaps_and_moves(u, true));
        TRY(report_if(u, VT_PHASE_SMOOTH, true));
        for (int i = 0; i < p->refine_max; i++) {
            int64_t k;
            TRY(refine_pass(u, &k));
            TRY(vt_remesh_sync(&u->r));
            if (k == 0)
                break;
            TRY(swaps_and_moves(u, false));
        }
        TRY(report_if(u, VT_PHASE_REFINE, true));
        for (int i = 0; i < p->coarsen_max; i++) {
            int64_t k;
            TRY(coarsen_pass(u, i == 0, &k));
            if (k == 0)
                break;
            TRY(swaps_and_moves(u, false));
        }
        u->bulk_phase = false;
        TRY(report(u, VT_PHASE_COARSEN));
        /* Converged (Table I), or stalled: over the last iteration the
         * spread of the lengths shrank by less than VT_STALL of itself and
         * the vertex count moved by less than VT_STALL_NV of itself (splits
         * and collapses only trade places near the thresholds). */
        bool steady = fabs((double)(u->st.nv - prev_nv)) < VT_STALL_NV * (double)u->st.nv;
        bool done = u->st.len_std < p->global_tol ||
                    (steady && prev_std - u->st.len_std < VT_STALL * prev_std);
        if (early_miss(u, prev_nt, done || u->iter == p->global_max - 1))
            return VT_OK;
        if (done)
            break;
        prev_std = u->st.len_std;
        prev_nv = u->st.nv;
        prev_nt = u->st.nt;
    }
    /* A last smoothing phase, so that the mesh handed out is the smoothed
     * one and not the raw result of the last collapses, then the shape
     * phase on the worst tets. */
    TRY(swaps_and_moves(u, true));
    struct vt_optimise_opts o;
    vt_optimise_opts_from(&o, p, u->hooks ? u->hooks->cancel : NULL);
    TRY(vt_optimise_run(&u->r, &o));
    return report(u, VT_PHASE_SMOOTH);
}

/* The initial mesh of stage 0 with background samples at its vertices. */
static enum vt_status initial_mesh(const struct vt_volume *vol, const struct vt_params *p,
                                   struct vt_mesh **out)
{
    double hi[3];
    int n[3];
    vt_volume_box(vol, hi);
    const int nv[3] = {vol->nx, vol->ny, vol->nz};
    for (int d = 0; d < 3; d++) {
        if (p->initial == VT_INITIAL_DUAL)
            n[d] = nv[d];
        else
            n[d] = (int)fmax(2.0, ceil(hi[d] / p->coarse_mm - 1e-9) + 1.0);
        if (hi[d] <= 0 || n[d] < 2)
            return VT_EINVAL;
    }
    return vt_mesh_grid_threads(out, hi, n, p->threads);
}

static void sample_chunk(void *ctx, int64_t c, int64_t begin, int64_t end)
{
    struct vt_remesh *r = ctx;
    (void)c;
    for (int64_t v = begin; v < end; v++)
        if (!(r->m->vflag[v] & VT_VDEAD))
            vt_remesh_sample_vertex(r, (vt_idx)v);
}

/* The background at every vertex (each vertex on its own: any split of
 * the work gives the same samples). */
static enum vt_status sample_all(struct vt_remesh *r)
{
    return vt_parallel_for(r->p->threads, r->m->nv, 16384, sample_chunk, r);
}

static void run_init(struct run *u, const struct vt_adapt_hooks *hooks, int nstages)
{
    /* the remesher's scratch (plan onwards) needs no clearing */
    memset(&u->r, 0, VT_REMESH_CLEARED);
    u->st = (struct vt_stats){0};
    u->stage = u->iter = 0;
    u->progress = 0;
    u->edges = (struct vt_edge_lengths){0};
    u->edges_ops = -1;
    u->bulk_phase = false;
    u->telm = u->predicted = 0;
    u->early_n = u->early_count = 0;
    u->hooks = hooks;
    u->nstages = nstages;
    clock_gettime(CLOCK_MONOTONIC, &u->t0);
}

/* One stage on mesh m against field: samples, adapts, reports. */
static enum vt_status stage(struct run *u, struct vt_mesh *m,
                            const struct vt_metric_field *field,
                            const struct vt_volume *vol, const struct vt_params *p)
{
    enum vt_status rc;
    vt_remesh_cleanup(&u->r);
    drop_edges(u);
    if ((rc = vt_remesh_init(&u->r, m, field, vol, p)) != VT_OK)
        return rc;
    if ((rc = sample_all(&u->r)) != VT_OK ||
        (rc = vt_remesh_refresh_qualities(&u->r)) != VT_OK)
        return rc;
    u->iter = 0;
    if ((rc = report(u, VT_PHASE_INIT)) != VT_OK)
        return rc;
    return run_stage(u);
}

/* Compacts, reports the end, checks the invariants. */
static enum vt_status finish(struct run *u, struct vt_mesh *m, struct vt_error *err)
{
    enum vt_status rc;
    drop_edges(u); /* compaction renumbers the vertices */
    if ((rc = vt_remesh_compact(&u->r, NULL)) != VT_OK)
        return rc;
    u->stage = u->nstages - 1;
    if ((rc = report(u, VT_PHASE_DONE)) != VT_OK)
        return rc;
    return vt_mesh_check(m, err);
}

static enum vt_status fail_message(enum vt_status rc, struct vt_error *err)
{
    if (rc == VT_ECANCELLED)
        vt_error_set(err, rc, "cancelled");
    else if (err && err->code == VT_OK)
        vt_error_set(err, rc, "adaptation failed: %s", vt_status_message(rc));
    return rc;
}

/* The spectrum of vol for p's Hessian fit: the hook's when it matches,
 * else computed (*owned then receives it). */
static enum vt_status job_spectrum(const struct vt_volume *vol, const struct vt_params *p,
                                   const struct vt_adapt_hooks *hooks,
                                   const struct vt_spectrum **sp,
                                   struct vt_spectrum **owned)
{
    const struct vt_spectrum *h = hooks ? hooks->spectrum : NULL;
    if (h && h->rings == p->hessian_rings && h->nx == vol->nx && h->ny == vol->ny &&
        h->nz == vol->nz && (h->res || !p->iso)) {
        *sp = h;
        return VT_OK;
    }
    enum vt_status rc =
        vt_spectrum_create(owned, vol, p->hessian_rings, p->threads, p->iso);
    *sp = *owned;
    return rc;
}

/* The count model of a target_tets job: the final count is predicted as
 * ka * vt_estimate_tets(), where ka is the adaptation's own deviation,
 * measured once the last stage has run (a background fitted on the mesh
 * holds the image's complexity, stage_background). */
struct target {
    const struct vt_spectrum *sp; /* the volume's; NULL when nothing needs it */
    int n;                        /* 0: no target */
    double ka;
};

/* Sets the count model so that the solve for n lands at f times p's TELM
 * (every stage's). */
static void aim(struct target *t, const struct vt_params *p, double f, double n)
{
    struct vt_params q = *p;
    vt_params_scale_telm(&q, f);
    double pred = vt_estimate_tets(t->sp, &q);
    if (pred > 0)
        t->ka = n / pred;
}

/* The job's parameters: p_in validated and resolved, its TELM solved
 * first when it has a target (for the count n / ka of the spectrum's
 * prediction). */
static enum vt_status job_params(const struct vt_volume *vol,
                                 const struct vt_params *p_in, const struct target *t,
                                 struct vt_params *p, struct vt_error *err)
{
    struct vt_params q = *p_in;
    if (t->n > 0) {
        q.target_tets = (int)fmin(fmax(t->n / t->ka, 1.0), 1e9);
        vt_estimate_solve(t->sp, &q);
        q.target_tets = p_in->target_tets;
    }
    return vt_params_for_volume(vol, &q, p, err);
}

/* A fitted background whose complexity is within this of the image
 * metric's at the stage's TELM is taken as it is. */
#define VT_FIT_COMPLEXITY_TOL 0.03

/* The background of stage s of p on mesh m: the image field, or the
 * Hessian fitted on m for a later stage with metric_source "mesh".  The
 * fit takes the stage's TELM to the image's density: its complexity C
 * (the count's measure) is held to the image metric's at that TELM (from
 * the spectrum sp), so that a TELM means as many tets whichever metric
 * the stage follows, and the estimate of a job holds for either.  Fitted
 * on a mesh at 0.6 of the TELM, the fit has 1.0 (noisy trunk) to 2.2
 * (40^3 sphere) times the image's C, and a telm job's count followed
 * that.  When the two differ by more than VT_FIT_COMPLEXITY_TOL, the fit
 * is redone at the TELM that the slope of the image's C in TELM (about
 * -3 between the clamps) says brings it to the image's. */
static enum vt_status
stage_background(struct vt_mesh *m, const struct vt_volume *vol,
                 const struct vt_params *p, int s, const struct vt_spectrum *sp,
                 struct vt_metric_field **field, struct vt_background *bg,
                 const struct vt_metric_field **use, struct vt_error *err)
{
    enum vt_status rc;
    struct vt_metric_params mp = vt_params_metric(p, s);
    vt_metric_field_destroy(*field);
    *field = NULL;
    vt_background_cleanup(bg);
    if (s > 0 && p->metric_source == VT_METRIC_SOURCE_MESH) {
        if ((rc = vt_mesh_compact(m, NULL, NULL)) != VT_OK ||
            (rc = vt_background_fit_mesh(m, vol, &mp, p->threads, bg, err)) != VT_OK)
            return rc;
        double img = sp ? vt_spectrum_complexity(sp, &mp) : 0,
               fit = vt_metric_field_complexity(bg->field);
        if (img > 0 && fit > 0 && fabs(fit / img - 1) > VT_FIT_COMPLEXITY_TOL) {
            struct vt_metric_params q = mp;
            q.telm *= 1.05;
            double k = log(vt_spectrum_complexity(sp, &q) / img) / log(1.05);
            q.telm =
                mp.telm * pow(fit / img, -1.0 / (isfinite(k) && k < -0.5 ? k : -3.0));
            vt_background_cleanup(bg);
            if ((rc = vt_background_fit_mesh(m, vol, &q, p->threads, bg, err)) != VT_OK)
                return rc;
        }
        *use = bg->field;
        return VT_OK;
    }
    if ((rc = vt_background_stage_field(vol, p, s, field, err)) != VT_OK)
        return rc;
    *use = *field;
    return VT_OK;
}

enum vt_status vt_adapt_run(const struct vt_volume *vol, const struct vt_params *p_in,
                            const struct vt_adapt_hooks *hooks, struct vt_mesh **out,
                            struct vt_stats *final, struct vt_error *err)
{
    struct vt_params p;
    enum vt_status rc = vt_params_validate(p_in, err);
    if (rc != VT_OK)
        return rc;
    struct target t = {.sp = NULL, .n = p_in->target_tets, .ka = 1};
    struct vt_spectrum *own_sp = NULL;
    if ((t.n > 0 || vt_params_fits_mesh(p_in)) &&
        (rc = job_spectrum(vol, p_in, hooks, &t.sp, &own_sp)) != VT_OK)
        return fail_message(rc, err);
    if ((rc = job_params(vol, p_in, &t, &p, err)) != VT_OK) {
        vt_spectrum_destroy(own_sp);
        return rc;
    }
    struct run u;
    run_init(&u, hooks, vt_params_stage_count(&p));
    u.predicted = t.n > 0 ? vt_estimate_tets(t.sp, &p) : 0;
    struct vt_mesh *m = NULL, *start = NULL;
    struct vt_metric_field *field = NULL;
    struct vt_background bg = {0};
    const struct vt_metric_field *use;
    if ((rc = initial_mesh(vol, &p, &m)) != VT_OK) {
        vt_error_set(err, rc, "initial mesh: %s", vt_status_message(rc));
        goto fail;
    }
    for (u.stage = 0; u.stage < u.nstages; u.stage++) {
        /* a target's correction restarts the last stage from its start */
        if (t.n > 0 && u.stage > 0 && u.stage == u.nstages - 1 &&
            (rc = vt_mesh_clone(m, &start)) != VT_OK)
            goto fail;
        if ((rc = stage_background(m, vol, &p, u.stage, t.sp, &field, &bg, &use, err)) !=
            VT_OK)
            goto fail;
        u.telm = vt_params_stage_telm(&p, u.stage);
        /* the statistics' passes leave these alone (stats.h) */
        u.st.stage_telms[u.stage] = u.telm;
        u.st.n_stage_telms = u.stage + 1;
        u.early_n = t.n > 0 && u.stage == u.nstages - 1 ? t.n : 0;
        if ((rc = stage(&u, m, use, vol, &p)) != VT_OK)
            goto fail;
    }
    /* A count off the target by more than VT_TARGET_SLACK: the measured
     * ratio of count to the model's prediction corrects the solve, and the
     * last stage runs again at the corrected TELM from the mesh it started
     * from (the initial mesh of a one-stage run, rebuilt; the previous
     * stage's mesh, kept).  Adapting the finished mesh once more instead
     * does not land where a fresh run does (a coarser mesh re-adapted to a
     * finer metric stays coarser, and a Hessian fitted on the finished
     * mesh is a poorer fit than the one on the finer stage).  When the
     * ratio itself moves with TELM (isotropic meshes of thin boundaries:
     * the bands fill less of their metric volume as the sizes grow past
     * their thickness) that run misses too, and each later correction
     * follows the local power law between the last two counts measured.
     * An attempt that a correction can follow stops as soon as its count
     * is a certain miss (early_miss), with the count it projects. */
    double n = t.n, prev_telm = 0, prev_nt = 0;
    for (int c = 0;
         c < VT_TARGET_CORRECTIONS && t.n > 0 &&
         (u.early_count > 0 || fabs((double)u.st.nt - n) > VT_TARGET_SLACK * n);
         c++) {
        int last = vt_params_stage_count(&p) - 1;
        double telm = vt_params_stage_telm(&p, last),
               nt = u.early_count > 0 ? u.early_count : (double)u.st.nt;
        if (c == 0) {
            double model = t.ka * vt_estimate_tets(t.sp, &p);
            if (model > 0)
                t.ka *= nt / model;
            /* the model's step, bounded (VT_TARGET_FIRST_STEP) */
            struct vt_params q;
            if ((rc = job_params(vol, p_in, &t, &q, err)) != VT_OK)
                goto fail;
            double f = vt_params_stage_telm(&q, last) / telm;
            if (f > VT_TARGET_FIRST_STEP || f < 1 / VT_TARGET_FIRST_STEP)
                aim(&t, &p, fmin(fmax(f, 1 / VT_TARGET_FIRST_STEP), VT_TARGET_FIRST_STEP),
                    n);
        } else {
            double slope = log(prev_nt / nt) / log(telm / prev_telm);
            slope = isfinite(slope) ? fmin(fmax(slope, 1.0), 6.0) : 3.0;
            aim(&t, &p, pow(nt / n, 1.0 / slope), n);
        }
        prev_telm = telm, prev_nt = nt;
        if ((rc = job_params(vol, p_in, &t, &p, err)) != VT_OK)
            goto fail;
        u.stage = u.nstages++;
        vt_remesh_cleanup(&u.r);
        drop_edges(&u);
        vt_mesh_destroy(m);
        m = NULL;
        rc = start ? vt_mesh_clone(start, &m) : initial_mesh(vol, &p, &m);
        if (rc != VT_OK)
            goto fail;
        if ((rc = stage_background(m, vol, &p, last, t.sp, &field, &bg, &use, err)) !=
            VT_OK)
            goto fail;
        u.telm = u.st.stage_telms[last] = vt_params_stage_telm(&p, last);
        u.early_n = c + 1 < VT_TARGET_CORRECTIONS ? n : 0;
        if ((rc = stage(&u, m, use, vol, &p)) != VT_OK)
            goto fail;
    }
    if ((rc = finish(&u, m, err)) != VT_OK)
        goto fail;
    if (final)
        *final = u.st;
    vt_remesh_cleanup(&u.r);
    drop_edges(&u);
    vt_metric_field_destroy(field);
    vt_background_cleanup(&bg);
    vt_spectrum_destroy(own_sp);
    vt_mesh_destroy(start);
    *out = m;
    return VT_OK;
fail:
    vt_remesh_cleanup(&u.r);
    drop_edges(&u);
    vt_metric_field_destroy(field);
    vt_background_cleanup(&bg);
    vt_spectrum_destroy(own_sp);
    vt_mesh_destroy(start);
    vt_mesh_destroy(m);
    return fail_message(rc, err);
}

enum vt_status vt_adapt_mesh(struct vt_mesh *m, const struct vt_metric_field *field,
                             const struct vt_volume *vol, const struct vt_params *p,
                             const struct vt_adapt_hooks *hooks, struct vt_stats *final,
                             struct vt_error *err)
{
    enum vt_status rc = vt_params_validate(p, err);
    if (rc != VT_OK)
        return rc;
    struct run u;
    run_init(&u, hooks, 1);
    rc = stage(&u, m, field, vol, p);
    if (rc == VT_OK)
        rc = finish(&u, m, err);
    vt_remesh_cleanup(&u.r);
    drop_edges(&u);
    if (rc != VT_OK)
        return fail_message(rc, err);
    if (final)
        *final = u.st;
    return VT_OK;
}
