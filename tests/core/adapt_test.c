/* Tests of the adaptation loop on small phantoms and analytic metrics:
 * validity of every output, the targets of the engine at a size that keeps
 * the test fast, determinism across thread counts, progress, cancellation,
 * multi-stage runs, the dual start, and the parameter rules. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "adapt.h"
#include "eval.h"
#include "phantom.h"

static struct vt_volume *sphere(int n)
{
    struct vt_phantom_sphere_params sp;
    vt_phantom_sphere_defaults(&sp);
    sp.n = n;
    struct vt_volume *vol = NULL;
    assert_int_equal(vt_phantom_sphere(&vol, &sp, NULL), VT_OK);
    return vol;
}

/* The paper's Table I settings, which the engine's tests below are about:
 * the one-ring Hessian fit and a far field of a sixth of the box (the
 * defaults now fit two rings and allow half the box). */
static void table1_params(struct vt_params *p, const struct vt_volume *vol)
{
    vt_params_default(p);
    p->hessian_rings = 1;
    double hi[3];
    vt_volume_box(vol, hi);
    p->hmax_mm = fmax(hi[0], fmax(hi[1], hi[2])) / 6.0;
}

struct progress_log {
    int calls, bad_order, stages_seen;
    double last;
    enum vt_phase last_phase;
    int cancel_after;
    atomic_int *cancel;
};

static void on_progress(const struct vt_stats *st, void *user)
{
    struct progress_log *pl = user;
    if (st->progress < pl->last || st->progress < 0 || st->progress > 1)
        pl->bad_order++;
    pl->last = st->progress;
    pl->last_phase = st->phase;
    pl->stages_seen |= 1 << st->stage;
    if (++pl->calls == pl->cancel_after && pl->cancel)
        atomic_store(pl->cancel, 1);
}

static void assert_valid(const struct vt_mesh *m)
{
    struct vt_error err = {0};
    if (vt_mesh_check(m, &err) != VT_OK)
        fail_msg("mesh_check: %s", err.msg);
    for (vt_idx t = 0; t < m->nt; t++)
        assert_true(vt_mesh_tet_volume(m, t) > 0);
    assert_true(fabs(vt_mesh_volume(m) - 27.0) < 27.0 * 1e-9);
}

/* The 40^3 sphere at TELM 5: a valid mesh that follows the boundary.  The
 * numbers asserted are those of this size (the 100^3 case is the
 * benchmark's): in-band share, vertex count, volume inside the sphere. */
static void test_sphere_40(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(40);
    struct vt_params p;
    table1_params(&p, vol);
    struct progress_log pl = {0};
    struct vt_adapt_hooks hooks = {on_progress, &pl, NULL, NULL};
    struct vt_mesh *m = NULL;
    struct vt_stats st;
    struct vt_error err = {0};
    assert_int_equal(vt_adapt_run(vol, &p, &hooks, &m, &st, &err), VT_OK);
    assert_valid(m);
    print_message("40^3 TELM 5: %lld vertices %lld tets, in band %.3f, qmin %.3f, "
                  "nc mean %.2f\n",
                  (long long)st.nv, (long long)st.nt, st.len_in_band, st.q_min,
                  st.nc_mean);
    assert_int_equal(st.nv, m->nv);
    assert_int_equal(st.nt, m->nt);
    /* the up-front estimate is of the right size */
    struct vt_estimate est;
    assert_int_equal(vt_adapt_estimate(vol, &p, &est, NULL), VT_OK);
    print_message("estimated %.0f tets, got %lld\n", est.expected_tets, (long long)st.nt);
    assert_true(st.nt > est.expected_tets / 2 && st.nt < est.expected_tets * 2);
    assert_true(st.len_in_band >= 0.78);
    assert_true(st.q_min > 0.05);
    assert_true(st.nv > 500 && st.nv < 5000);
    assert_int_equal(pl.bad_order, 0);
    assert_true(pl.calls >= 4);
    assert_true(pl.last == 1.0);
    assert_int_equal(pl.last_phase, VT_PHASE_DONE);
    /* intensities come from the background: the sphere is 1 inside */
    for (vt_idx v = 0; v < m->nv; v++)
        assert_true(m->val[v] >= 0.0f && m->val[v] <= 1.0f);
    /* the volume of the tets inside the analytic sphere: the mesh follows
     * the boundary; the 40^3 dual grid (64,000 vertices) holds 3.7023
     * inside, the adapted mesh must keep at least 90% of that */
    struct vt_region reg = {.is_sphere = true, .c = {1.5, 1.5, 1.5}, .r = 1.0};
    double vin = vt_eval_inside_volume(m, &reg, NULL);
    print_message("inside volume %.4f (%.1f%% of the dual grid's)\n", vin,
                  100 * vin / 3.7023);
    assert_true(vin >= 0.90 * 3.7023 && vin < 4.19);
    vt_mesh_destroy(m);
    /* without the split guard, edges of 1.3 to 1.4 are split into halves
     * the coarsening collapses again: fewer edges end in the band */
    p.split_guard = false;
    struct vt_stats st_off;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &m, &st_off, &err), VT_OK);
    assert_valid(m);
    print_message("without the split guard: %lld vertices, in band %.3f\n",
                  (long long)st_off.nv, st_off.len_in_band);
    assert_true(st.len_in_band > st_off.len_in_band + 0.01);
    vt_mesh_destroy(m);
    vt_volume_destroy(vol);
}

/* The isotropic mode (stretch 1) refines the sphere's boundary band
 * everywhere to its finest size, so from the same coarse start it must
 * find the band and hold more vertices than the anisotropic mesh. */
static void test_iso_finds_the_band(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_params p;
    table1_params(&p, vol);
    struct vt_mesh *aniso = NULL, *iso = NULL;
    struct vt_stats sa, si;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &aniso, &sa, NULL), VT_OK);
    p.iso = true;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &iso, &si, NULL), VT_OK);
    assert_valid(iso);
    struct vt_region reg = {.is_sphere = true, .c = {1.5, 1.5, 1.5}, .r = 1.0};
    double va = vt_eval_inside_volume(aniso, &reg, NULL);
    double vi = vt_eval_inside_volume(iso, &reg, NULL);
    print_message(
        "30^3: aniso %lld vertices (inside %.3f), iso %lld vertices (inside %.3f)\n",
        (long long)sa.nv, va, (long long)si.nv, vi);
    assert_true(si.nv > 2 * sa.nv);
    assert_true(vi > 3.0);
    vt_mesh_destroy(aniso);
    vt_mesh_destroy(iso);
    vt_volume_destroy(vol);
}

static void run_threads(const struct vt_volume *vol, int threads, struct vt_mesh **m)
{
    struct vt_params p;
    vt_params_default(&p);
    p.telm = 6;
    p.threads = threads;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, m, NULL, NULL), VT_OK);
}

/* Bitwise the same mesh: vertex positions and tets, slot by slot. */
static void assert_same_mesh(const struct vt_mesh *a, const struct vt_mesh *b)
{
    assert_int_equal(a->nv, b->nv);
    assert_int_equal(a->nt, b->nt);
    assert_memory_equal(a->xyz, b->xyz, 3 * sizeof(double) * (size_t)a->nv);
    assert_memory_equal(a->tv, b->tv, 4 * sizeof(vt_idx) * (size_t)a->nt);
}

static void test_threads_bitwise(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_mesh *a = NULL, *b = NULL;
    run_threads(vol, 1, &a);
    run_threads(vol, 2, &b);
    assert_same_mesh(a, b);
    assert_memory_equal(a->met, b->met, 6 * sizeof(double) * (size_t)a->nv);
    vt_mesh_destroy(a);
    vt_mesh_destroy(b);
    vt_volume_destroy(vol);
}

/* A bulk coarsening pass (in slabs on the threads) from the 30^3 dual
 * grid: a valid mesh, the same on 1, 2 and 3 threads, of the size the
 * sequential pass gives, but not its mesh (the slabs ran: another order). */
static void test_bulk_collapse(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_params p;
    struct vt_mesh *m[3] = {NULL}, *seq = NULL;
    struct vt_stats st[3], ss;
    for (int k = 0; k < 3; k++) {
        table1_params(&p, vol);
        p.initial = VT_INITIAL_DUAL;
        p.bulk_min = 1000;
        p.threads = k + 1;
        assert_int_equal(vt_adapt_run(vol, &p, NULL, &m[k], &st[k], NULL), VT_OK);
        assert_valid(m[k]);
    }
    for (int k = 1; k < 3; k++) {
        assert_same_mesh(m[k], m[0]);
        assert_int_equal(st[k].n_collapse, st[0].n_collapse);
    }
    p.bulk_min = 0;
    p.threads = 2;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &seq, &ss, NULL), VT_OK);
    assert_valid(seq);
    print_message("30^3 dual: %lld vertices %.3f in band from the slabs, %lld %.3f from "
                  "one sequential pass\n",
                  (long long)st[0].nv, st[0].len_in_band, (long long)ss.nv,
                  ss.len_in_band);
    assert_true(seq->nv != m[0]->nv ||
                memcmp(seq->xyz, m[0]->xyz, 3 * sizeof(double) * (size_t)seq->nv) != 0);
    assert_true(2 * st[0].nv > ss.nv && st[0].nv < 2 * ss.nv);
    assert_true(st[0].len_in_band > ss.len_in_band - 0.05);
    for (int k = 0; k < 3; k++)
        vt_mesh_destroy(m[k]);
    vt_mesh_destroy(seq);
    vt_volume_destroy(vol);
}

/* Bulk swap and move sweeps (in slabs on the threads) on the 30^3 dual
 * grid, with no split, no collapse and no shape phase: swaps and moves only, so their
 * slabs are what differs from the sequential sweeps.  A valid mesh, the
 * same on 1, 2 and 3 threads with the same swaps and moves, and not the
 * sequential sweeps' mesh.  The order differs (here about half of the
 * vertices touch a slab boundary and move after the slabs), and so do the
 * moves that pass the quality test: fewer, but of the same order, for the
 * same mean quality and non-conformity. */
static void test_bulk_smoothing(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_params p;
    struct vt_mesh *m[3] = {NULL}, *seq = NULL;
    struct vt_stats st[3], ss;
    for (int k = 0; k < 4; k++) {
        vt_params_default(&p);
        p.initial = VT_INITIAL_DUAL;
        p.global_max = 1;
        p.refine_max = p.coarsen_max = 0;
        p.shape_rounds = 0; /* its collapses too */
        p.bulk_min = k < 3 ? 1000 : 0;
        p.threads = k < 3 ? k + 1 : 2;
        struct vt_mesh **out = k < 3 ? &m[k] : &seq;
        assert_int_equal(vt_adapt_run(vol, &p, NULL, out, k < 3 ? &st[k] : &ss, NULL),
                         VT_OK);
        assert_valid(*out);
    }
    assert_true(st[0].n_move > 1000);
    for (int k = 1; k < 3; k++) {
        assert_same_mesh(m[k], m[0]);
        assert_memory_equal(m[k]->met, m[0]->met, 6 * sizeof(double) * (size_t)m[0]->nv);
        assert_int_equal(st[k].n_move, st[0].n_move);
        assert_int_equal(st[k].n_swap, st[0].n_swap);
    }
    print_message(
        "30^3 dual, swaps and moves only: %lld swaps, %lld moves, quality mean %.4f, nc "
        "mean %.2f from the slabs; %lld, %lld, %.4f, %.2f sequential\n",
        (long long)st[0].n_swap, (long long)st[0].n_move, st[0].q_mean, st[0].nc_mean,
        (long long)ss.n_swap, (long long)ss.n_move, ss.q_mean, ss.nc_mean);
    assert_int_equal(seq->nv, m[0]->nv);
    assert_true(memcmp(seq->xyz, m[0]->xyz, 3 * sizeof(double) * (size_t)seq->nv) != 0);
    assert_true(2 * st[0].n_move > ss.n_move && st[0].n_move < 2 * ss.n_move);
    assert_true(fabs(st[0].q_mean - ss.q_mean) < 0.01 * ss.q_mean);
    assert_true(fabs(st[0].nc_mean - ss.nc_mean) < 0.05 * ss.nc_mean);
    for (int k = 0; k < 3; k++)
        vt_mesh_destroy(m[k]);
    vt_mesh_destroy(seq);
    vt_volume_destroy(vol);
}

static void test_cancel(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(30);
    struct vt_params p;
    vt_params_default(&p);
    atomic_int cancel;
    atomic_init(&cancel, 0);
    struct progress_log pl = {.cancel_after = 2, .cancel = &cancel};
    struct vt_adapt_hooks hooks = {on_progress, &pl, &cancel, NULL};
    struct vt_mesh *m = NULL;
    struct vt_error err = {0};
    assert_int_equal(vt_adapt_run(vol, &p, &hooks, &m, NULL, &err), VT_ECANCELLED);
    assert_null(m);
    assert_non_null(strstr(err.msg, "cancel"));
    /* cancelled at the first report after the flag: no phase ran after it */
    assert_int_equal(pl.calls, 2);
    vt_volume_destroy(vol);
}

static void test_stages_and_dual(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(24);
    struct vt_params p;
    vt_params_default(&p);
    struct vt_error err = {0};
    assert_int_equal(vt_params_set(&p, "stages", "4,8", &err), VT_OK);
    p.metric_source = VT_METRIC_SOURCE_IMAGE;
    struct progress_log pl = {0};
    struct vt_adapt_hooks hooks = {on_progress, &pl, NULL, NULL};
    struct vt_mesh *m = NULL;
    struct vt_stats st;
    assert_int_equal(vt_adapt_run(vol, &p, &hooks, &m, &st, &err), VT_OK);
    assert_valid(m);
    assert_int_equal(pl.stages_seen, 3); /* stages 0 and 1 reported */
    assert_int_equal(pl.bad_order, 0);
    assert_int_equal(st.nstages, 2);
    int64_t nv_image = st.nv;
    vt_mesh_destroy(m);

    /* the later stage's metric fitted on the mesh (the paper's way) */
    p.metric_source = VT_METRIC_SOURCE_MESH;
    memset(&pl, 0, sizeof pl);
    assert_int_equal(vt_adapt_run(vol, &p, &hooks, &m, &st, &err), VT_OK);
    assert_valid(m);
    assert_int_equal(pl.stages_seen, 3);
    assert_int_equal(pl.bad_order, 0);
    print_message(
        "stages 4,8: %lld vertices from the image metric, %lld from the mesh's\n",
        (long long)nv_image, (long long)st.nv);
    /* same target, another estimate of the same Hessian: same size class */
    assert_true(st.nv > nv_image / 3 && st.nv < nv_image * 3);
    vt_mesh_destroy(m);

    /* from the dual grid (one vertex per voxel), in one stage (the
     * statistics count the collapses of the last): coarsens to a valid
     * mesh */
    vt_params_default(&p);
    p.initial = VT_INITIAL_DUAL;
    p.first_stage = 0;
    assert_int_equal(vt_adapt_run(vol, &p, NULL, &m, &st, &err), VT_OK);
    assert_valid(m);
    assert_true(st.nv < 24 * 24 * 24 / 2);
    assert_true(st.n_collapse > 24 * 24 * 24 / 2);
    vt_mesh_destroy(m);
    vt_volume_destroy(vol);
}

static void test_estimate(void **state)
{
    (void)state;
    struct vt_volume *vol = sphere(24);
    struct vt_params p;
    vt_params_default(&p);
    struct vt_estimate coarse, dual;
    assert_int_equal(vt_adapt_estimate(vol, &p, &coarse, NULL), VT_OK);
    p.initial = VT_INITIAL_DUAL;
    assert_int_equal(vt_adapt_estimate(vol, &p, &dual, NULL), VT_OK);
    assert_true(coarse.peak_bytes > 24.0 * 24 * 24 * 28);
    assert_true(dual.peak_bytes > coarse.peak_bytes);
    /* a finer target is a bigger job */
    p.initial = VT_INITIAL_COARSE;
    p.telm = 2;
    struct vt_estimate fine;
    assert_int_equal(vt_adapt_estimate(vol, &p, &fine, NULL), VT_OK);
    assert_true(fine.expected_tets > 3 * coarse.expected_tets);
    assert_true(fine.peak_bytes > coarse.peak_bytes);
    p.telm = -1;
    struct vt_error err = {0};
    assert_int_equal(vt_adapt_estimate(vol, &p, &dual, &err), VT_EPARAM);
    vt_volume_destroy(vol);

    /* A later stage fitted on the mesh resamples the fit on an isotropic
     * grid of the volume's largest dimension along the longest side: for
     * 64x64x8 voxels of 1x1x3 mm (a 63x63x21 mm box), 64x64x22 points of 29 B
     * in place of the image field's 24 B a voxel.  A constant volume keeps
     * both runs' meshes at the far-field size, so the difference is the
     * background's. */
    const double spacing[3] = {1, 1, 3};
    assert_int_equal(vt_volume_create(&vol, 64, 64, 8, spacing), VT_OK);
    vt_params_default(&p);
    struct vt_estimate image, fitted;
    p.first_stage = 0.6;
    p.metric_source = VT_METRIC_SOURCE_IMAGE;
    assert_int_equal(vt_adapt_estimate(vol, &p, &image, NULL), VT_OK);
    p.metric_source = VT_METRIC_SOURCE_MESH;
    assert_int_equal(vt_adapt_estimate(vol, &p, &fitted, NULL), VT_OK);
    double grid = 29.0 * 64 * 64 * 22, field = 24.0 * 64 * 64 * 8;
    assert_true(fitted.peak_bytes >= grid + 4.0 * 64 * 64 * 8);
    assert_true(fabs(fitted.peak_bytes - image.peak_bytes - (grid - field)) <
                1e-6 * grid);
    vt_volume_destroy(vol);
}

/* One rule per line: key, bad value, a word the message must hold. */
static void test_params_rules(void **state)
{
    (void)state;
    static const char *const bad[][3] = {
        {"telm", "0", "telm"},
        {"telm", "-3", "telm"},
        {"stretch", "0.5", "stretch"},
        {"hmin", "-1", "hmin"},
        {"hessian_rings", "3", "hessian_rings"},
        {"coarsen_len", "1.2", "coarsen_len"},
        {"refine_len", "0.9", "refine_len"},
        {"relaxation", "0", "relaxation"},
        {"relaxation", "2.5", "relaxation"},
        {"threads", "0", "threads"},
        {"global_max", "-1", "global_max"},
        {"swap_k", "-1", "swap_k"},
        {"move_tol", "0", "move_tol"},
        {"first_stage", "1.5", "first_stage"},
        {"first_stage", "-0.5", "first_stage"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        struct vt_params p;
        struct vt_error err = {0};
        vt_params_default(&p);
        assert_int_equal(vt_params_validate(&p, NULL), VT_OK);
        assert_int_equal(vt_params_set(&p, bad[i][0], bad[i][1], &err), VT_OK);
        assert_int_equal(vt_params_validate(&p, &err), VT_EPARAM);
        if (!strstr(err.msg, bad[i][2]))
            fail_msg("%s=%s: message '%s' does not name the field", bad[i][0], bad[i][1],
                     err.msg);
    }
    struct vt_params p;
    struct vt_error err = {0};
    vt_params_default(&p);
    p.hmin_mm = 2;
    p.hmax_mm = 1;
    assert_int_equal(vt_params_validate(&p, &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "hmax"));
    /* malformed text and unknown keys */
    assert_int_equal(vt_params_set(&p, "telm", "abc", &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "number"));
    assert_int_equal(vt_params_set(&p, "nosuch", "1", &err), VT_EPARAM);
    assert_non_null(strstr(err.msg, "unknown"));
    assert_int_equal(vt_params_set(&p, "initial", "sideways", &err), VT_EPARAM);
    assert_int_equal(vt_params_set(&p, "stages", "3,x", &err), VT_EPARAM);
    assert_int_equal(vt_params_set(&p, "stages", "3,5,6", &err), VT_OK);
    assert_int_equal(p.nstages, 3);
    assert_true(p.stages[2] == 6.0);
    /* Table I defaults */
    vt_params_default(&p);
    assert_true(p.global_tol == 0.12 && p.global_max == 12);
    assert_true(p.move_tol == 0.1 && p.move_max == 10);
    assert_true(p.swap_k == 2 && p.swap_max == 20);
    assert_true(p.refine_len == 1.3 && p.refine_max == 1);
    assert_true(p.coarsen_len == 0.7 && p.coarsen_max == 10);
    assert_true(p.relaxation == 1.0);
    /* the split guard: splits need halves the coarsening keeps */
    assert_true(p.split_guard);
    assert_true(vt_params_split_len(&p) == 1.4);
    p.split_guard = false;
    assert_true(vt_params_split_len(&p) == 1.3);
    p.split_guard = true;
    p.coarsen_len = 0.6;
    assert_true(vt_params_split_len(&p) == 1.3);
    assert_int_equal(vt_params_set(&p, "split_guard", "false", &err), VT_OK);
    assert_false(p.split_guard);
    /* a split near a ring vertex stays a split unless split_fan asks */
    assert_false(p.split_fan);
    assert_int_equal(vt_params_set(&p, "split_fan", "true", &err), VT_OK);
    assert_true(p.split_fan);

    /* By default an anisotropic job runs a first stage at 0.6 of its TELM
     * and fits the second stage's metric on its mesh; an isotropic one
     * runs one stage on the image's metric.  Resolving fills both in, and
     * leaves what a job names alone. */
    struct vt_volume *vol = sphere(8);
    vt_params_default(&p);
    p.telm = 5;
    assert_int_equal(vt_params_stage_count(&p), 2);
    assert_true(vt_params_stage_telm(&p, 0) == 3.0 && vt_params_stage_telm(&p, 1) == 5.0);
    vt_params_resolve(&p, vol);
    assert_true(p.first_stage == VT_FIRST_STAGE_ANISO);
    assert_int_equal(p.metric_source, VT_METRIC_SOURCE_MESH);
    vt_params_default(&p);
    p.iso = true;
    assert_int_equal(vt_params_stage_count(&p), 1);
    vt_params_resolve(&p, vol);
    assert_true(p.first_stage == 0);
    assert_int_equal(p.metric_source, VT_METRIC_SOURCE_IMAGE);
    vt_params_default(&p);
    assert_int_equal(vt_params_set(&p, "first_stage", "0", &err), VT_OK);
    assert_int_equal(vt_params_set(&p, "metric_source", "image", &err), VT_OK);
    vt_params_resolve(&p, vol);
    assert_int_equal(vt_params_stage_count(&p), 1);
    assert_int_equal(p.metric_source, VT_METRIC_SOURCE_IMAGE);
    vt_params_default(&p);
    p.iso = true;
    assert_int_equal(vt_params_set(&p, "metric_source", "mesh", &err), VT_OK);
    assert_int_equal(vt_params_set(&p, "first_stage", "0.5", &err), VT_OK);
    vt_params_resolve(&p, vol);
    assert_int_equal(vt_params_stage_count(&p), 2);
    assert_int_equal(p.metric_source, VT_METRIC_SOURCE_MESH);
    vt_volume_destroy(vol);
}

/* An analytic planar shock layer (h_z small at z = 1/2, growing linearly
 * away from it; h_x = h_y = 0.1) on a 61^3 background over [0,1]^3,
 * adapted from a coarse grid: the mesh must conform to it. */
static void shock_metric(const double x[3], double m[6])
{
    double hz = 0.025 + 2.0 * (0.1 - 0.025) * fabs(x[2] - 0.5);
    m[0] = m[3] = 1.0 / (0.1 * 0.1);
    m[1] = m[2] = m[4] = 0;
    m[5] = 1.0 / (hz * hz);
}

/* Progress hook comparing the run's statistics, whose lengths partly come
 * from earlier measurements, with a fresh measurement of the same mesh. */
struct fresh_check {
    const struct vt_mesh *m;
    const struct vt_metric_field *f;
    int checked, differ;
};

static void check_fresh(const struct vt_stats *st, void *user)
{
    struct fresh_check *fc = user;
    struct vt_stats fresh;
    if (vt_stats_compute(fc->m, fc->f, 1, &fresh) != VT_OK) {
        fc->differ++;
        return;
    }
    fc->checked++;
    if (fresh.n_edges != st->n_edges || fresh.len_mean != st->len_mean ||
        fresh.len_std != st->len_std || fresh.len_min != st->len_min ||
        fresh.len_max != st->len_max || fresh.len_in_band != st->len_in_band ||
        memcmp(fresh.len_hist, st->len_hist, sizeof fresh.len_hist) != 0)
        fc->differ++;
    /* the qualities come from the remesher's cache: exactly the fresh ones */
    if (fresh.nt != st->nt || fresh.q_mean != st->q_mean || fresh.q_min != st->q_min ||
        memcmp(fresh.q_hist, st->q_hist, sizeof fresh.q_hist) != 0 ||
        fresh.nc_mean != st->nc_mean || fresh.nc_max != st->nc_max ||
        fresh.nc_median != st->nc_median || fresh.nc_infinite != st->nc_infinite)
        fc->differ++;
}

static void test_analytic_shock(void **state)
{
    (void)state;
    const int n = 61;
    double sp[3] = {1.0 / (n - 1), 1.0 / (n - 1), 1.0 / (n - 1)};
    struct vt_volume *vol = NULL;
    assert_int_equal(vt_volume_create(&vol, n, n, n, sp), VT_OK);
    struct vt_metric_field f = {.vol = vol,
                                .m = malloc(6 * sizeof(float) * (size_t)n * n * n)};
    assert_non_null(f.m);
    for (int k = 0; k < n; k++)
        for (int j = 0; j < n; j++)
            for (int i = 0; i < n; i++) {
                double x[3] = {i * sp[0], j * sp[1], k * sp[2]}, mm[6];
                shock_metric(x, mm);
                for (int c = 0; c < 6; c++)
                    f.m[6 * ((size_t)i + n * ((size_t)j + (size_t)n * k)) + c] =
                        (float)mm[c];
            }
    double hi[3] = {1, 1, 1};
    int nn[3] = {5, 5, 5};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, hi, nn), VT_OK);
    struct vt_params p;
    vt_params_default(&p);
    p.refine_len = M_SQRT2;
    p.coarsen_len = M_SQRT1_2;
    struct vt_stats st;
    struct vt_error err = {0};
    struct fresh_check fc = {m, &f, 0, 0};
    struct vt_adapt_hooks hooks = {check_fresh, &fc, NULL, NULL};
    assert_int_equal(vt_adapt_mesh(m, &f, NULL, &p, &hooks, &st, &err), VT_OK);
    if (vt_mesh_check(m, &err) != VT_OK)
        fail_msg("%s", err.msg);
    /* every phase's lengths and qualities are exactly those of a fresh
     * measurement */
    assert_true(fc.checked > 6);
    assert_int_equal(fc.differ, 0);
    print_message("shock: %lld vertices, in band %.3f, nc mean %.3f, qmin %.3f\n",
                  (long long)st.nv, st.len_in_band, st.nc_mean, st.q_min);
    assert_true(st.len_in_band >= 0.92);
    assert_true(st.nc_mean <= 1.8);
    /* the expected size of a unit mesh: the metric volume over the volume of
     * a unit regular tet, within a factor 1.5 */
    double mv = 0;
    for (int k = 0; k < 200; k++) {
        double z = (k + 0.5) / 200, mm[6];
        double x[3] = {0.5, 0.5, z};
        shock_metric(x, mm);
        mv += sqrt(mm[0] * mm[3] * mm[5]) / 200;
    }
    double expect = mv / (M_SQRT2 / 12.0);
    print_message("tets %lld, unit-mesh estimate %.0f\n", (long long)st.nt, expect);
    assert_true(st.nt > expect / 1.5 && st.nt < expect * 1.5);
    vt_mesh_destroy(m);
    free(f.m);
    vt_volume_destroy(vol);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_params_rules),    cmocka_unit_test(test_estimate),
        cmocka_unit_test(test_sphere_40),       cmocka_unit_test(test_iso_finds_the_band),
        cmocka_unit_test(test_threads_bitwise), cmocka_unit_test(test_bulk_collapse),
        cmocka_unit_test(test_bulk_smoothing),  cmocka_unit_test(test_cancel),
        cmocka_unit_test(test_stages_and_dual), cmocka_unit_test(test_analytic_shock),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
