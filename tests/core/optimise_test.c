/* Tests of the shape operators (optimise.h): an edge removal over a shell
 * of six that must raise the worst quality, a smoothing that must raise a
 * known worst quality, collapses for shape that must be refused when they
 * do not pay, slivers that the phase must remove, and the phase's rule
 * that keeps the edges in the band.  Small grids of the
 * box [0,3]^3 under a constant metric; vt_mesh_check() and the volume after
 * every operation. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "optimise.h"

#define GRID 31 /* background points per axis, spacing 0.1 */

struct box {
    struct vt_volume *vol;
    struct vt_metric_field field;
    struct vt_mesh *m;
    struct vt_params p;
    struct vt_remesh r;
};

/* A 4^3-vertex Kuhn grid of [0,3]^3 under the constant metric mm. */
static void box_setup(struct box *b, const double mm[6])
{
    double sp[3] = {0.1, 0.1, 0.1};
    assert_int_equal(vt_volume_create(&b->vol, GRID, GRID, GRID, sp), VT_OK);
    b->field.vol = b->vol;
    b->field.m = malloc(6 * sizeof(float) * GRID * GRID * GRID);
    assert_non_null(b->field.m);
    for (int i = 0; i < GRID * GRID * GRID; i++)
        for (int c = 0; c < 6; c++)
            b->field.m[6 * i + c] = (float)mm[c];
    double hi[3] = {3, 3, 3};
    int n[3] = {4, 4, 4};
    assert_int_equal(vt_mesh_grid(&b->m, hi, n), VT_OK);
    vt_params_default(&b->p);
    assert_int_equal(vt_remesh_init(&b->r, b->m, &b->field, b->vol, &b->p), VT_OK);
    for (vt_idx v = 0; v < b->m->nv; v++)
        vt_remesh_sample_vertex(&b->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&b->r), VT_OK);
}

static void box_teardown(struct box *b)
{
    vt_remesh_cleanup(&b->r);
    vt_mesh_destroy(b->m);
    free(b->field.m);
    vt_volume_destroy(b->vol);
}

static const double IDENTITY[6] = {1, 0, 0, 1, 0, 1};

static void assert_valid(const struct vt_mesh *m)
{
    struct vt_error err = {0};
    if (vt_mesh_check(m, &err) != VT_OK)
        fail_msg("mesh_check: %s", err.msg);
    assert_true(fabs(vt_mesh_volume(m) - 27.0) < 27.0 * 1e-9);
}

static vt_idx vid(int i, int j, int k)
{
    return i + 4 * (j + 4 * k);
}

/* Moves v to x by hand and measures the mesh again. */
static void place(struct box *b, vt_idx v, const double x[3])
{
    memcpy(&b->m->xyz[3 * v], x, sizeof(double[3]));
    vt_remesh_sample_vertex(&b->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&b->r), VT_OK);
}

/* Moves v from where it is toward target, by the largest of the fractions
 * 1, 0.95, 0.9, ... that keeps every tet valid; returns that fraction. */
static double pull(struct box *b, vt_idx v, const double target[3])
{
    double x0[3];
    memcpy(x0, &b->m->xyz[3 * v], sizeof x0);
    for (double w = 1.0; w > 0.01; w -= 0.05) {
        double x[3];
        for (int d = 0; d < 3; d++)
            x[d] = x0[d] + w * (target[d] - x0[d]);
        place(b, v, x);
        if (vt_mesh_check(b->m, NULL) == VT_OK)
            return w;
    }
    place(b, v, x0);
    return 0;
}

static double ball_min(const struct box *b, vt_idx v)
{
    vt_idx *ball = NULL;
    int cap = 0, n = vt_mesh_ball(b->m, v, &ball, &cap);
    assert_true(n > 0);
    double q = INFINITY;
    for (int i = 0; i < n; i++)
        q = fmin(q, vt_remesh_tet_quality(b->m, ball[i]));
    free(ball);
    return q;
}

static double mesh_min(const struct vt_mesh *m)
{
    double q = INFINITY;
    for (vt_idx t = 0; t < m->nt; t++)
        if (vt_mesh_tet_live(m, t))
            q = fmin(q, vt_remesh_tet_quality(m, t));
    return q;
}

/* The Kuhn tet of a unit cube under the identity: edges 1, 1, 1, sqrt2,
 * sqrt2, sqrt3 and volume 1/6, so q = 12 (1/2)^(2/3) / 10. */
static double kuhn_quality(void)
{
    return 1.2 * pow(0.5, 2.0 / 3.0);
}

static void test_smooth_raises_known_worst(void **state)
{
    (void)state;
    struct box b;
    box_setup(&b, IDENTITY);
    /* on the grid every tet is a Kuhn tet, the ball's worst is known */
    vt_idx v = vid(1, 1, 1);
    assert_true(fabs(ball_min(&b, v) - kuhn_quality()) < 1e-12);
    /* and the grid point is where the worst is best: nothing to gain */
    assert_false(vt_op_smooth(&b.r, v));
    /* pushed off toward a corner of its cell, the worst drops well below;
     * smoothing must bring it back near the Kuhn value */
    const double off[3] = {1.9, 1.7, 1.5};
    assert_true(pull(&b, v, off) > 0.3);
    double q0 = ball_min(&b, v);
    assert_true(q0 < 0.5);
    assert_true(vt_op_smooth(&b.r, v));
    assert_valid(b.m);
    double q1 = ball_min(&b, v);
    assert_true(q1 > q0 + 0.25);
    /* and calls again climb to the grid point's value */
    for (int i = 0; i < 20 && vt_op_smooth(&b.r, v); i++)
        assert_true(ball_min(&b, v) > q1);
    assert_true(ball_min(&b, v) > 0.98 * kuhn_quality());
    /* the cache follows the move */
    vt_idx *ball = NULL;
    int cap = 0, n = vt_mesh_ball(b.m, v, &ball, &cap);
    for (int i = 0; i < n; i++)
        assert_true(vt_remesh_tet_q(&b.r, ball[i]) ==
                    vt_remesh_tet_quality(b.m, ball[i]));
    free(ball);
    /* a face vertex stays in its face, a box-edge vertex on its edge */
    vt_idx f = vid(1, 2, 0), e = vid(2, 0, 0);
    const double foff[3] = {1.35, 2.3, 0}, eoff[3] = {2.4, 0, 0};
    assert_true(pull(&b, f, foff) > 0.3);
    assert_true(pull(&b, e, eoff) > 0.3);
    double qf = ball_min(&b, f), qe = ball_min(&b, e);
    assert_true(vt_op_smooth(&b.r, f));
    assert_true(vt_op_smooth(&b.r, e));
    assert_valid(b.m);
    assert_true(b.m->xyz[3 * f + 2] == 0.0);
    assert_true(b.m->xyz[3 * e + 1] == 0.0 && b.m->xyz[3 * e + 2] == 0.0);
    assert_true(ball_min(&b, f) > qf);
    assert_true(ball_min(&b, e) > qe);
    /* corners never move */
    assert_false(vt_op_smooth(&b.r, vid(0, 0, 0)));
    box_teardown(&b);
}

/* Moves every interior vertex by a deterministic jitter of up to +-amp/2
 * per axis: the grid loses its symmetric, unswappable shells. */
static void jitter(struct box *b, double amp)
{
    uint64_t s = 11;
    for (vt_idx v = 0; v < b->m->nv; v++)
        if (b->m->vbnd[v] == 0)
            for (int d = 0; d < 3; d++) {
                s = s * 6364136223846793005ull + 1442695040888963407ull;
                b->m->xyz[3 * v + d] +=
                    amp * ((double)(s >> 11) / 9007199254740992.0 - 0.5);
            }
    for (vt_idx v = 0; v < b->m->nv; v++)
        vt_remesh_sample_vertex(&b->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&b->r), VT_OK);
}

static bool in_set(const vt_idx *set, int n, vt_idx v)
{
    for (int i = 0; i < n; i++)
        if (set[i] == v)
            return true;
    return false;
}

/* Tries the edge removal of ab; when it is done, checks that the 2n - 4
 * tets filling the ring all beat the worst of the n it replaced.  Returns
 * the shell size removed, 0 when refused. */
static int removal_checked(struct box *b, vt_idx a, vt_idx c)
{
    vt_idx *shell = NULL;
    int cap = 0;
    bool open;
    int n = vt_mesh_shell(b->m, a, c, &shell, &cap, &open);
    if (open || n < 5) {
        free(shell);
        return 0;
    }
    vt_idx set[2 + 4 * 8];
    int ns = 0;
    set[ns++] = a, set[ns++] = c;
    double qold = INFINITY;
    for (int i = 0; i < n; i++) {
        qold = fmin(qold, vt_remesh_tet_quality(b->m, shell[i]));
        for (int k = 0; k < 4; k++)
            if (!in_set(set, ns, b->m->tv[4 * shell[i] + k]))
                set[ns++] = b->m->tv[4 * shell[i] + k];
    }
    assert_int_equal(ns, n + 2); /* a, c and the ring */
    vt_idx nt0 = vt_mesh_nt_live(b->m);
    bool done = vt_op_edge_swap(&b->r, VT_NONE, a, c);
    if (!done) {
        free(shell);
        return 0;
    }
    assert_valid(b->m);
    assert_int_equal(vt_mesh_nt_live(b->m), nt0 + n - 4);
    assert_int_equal(vt_mesh_shell(b->m, a, c, &shell, &cap, &open), 0);
    int nnew = 0;
    for (vt_idx t = 0; t < b->m->nt; t++) {
        if (!vt_mesh_tet_live(b->m, t))
            continue;
        const vt_idx *tv = &b->m->tv[4 * t];
        bool inside = true, apex = false;
        for (int k = 0; k < 4; k++) {
            inside &= in_set(set, ns, tv[k]);
            apex |= tv[k] == a || tv[k] == c;
        }
        if (inside && apex) {
            assert_true(vt_remesh_tet_quality(b->m, t) > qold);
            nnew++;
        }
    }
    assert_int_equal(nnew, 2 * n - 4);
    free(shell);
    return n;
}

static void test_edge_removal_of_wide_shells(void **state)
{
    (void)state;
    static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    struct box b;
    /* a metric stretched along the cells' main diagonals makes those
     * edges long, and the jitter breaks the symmetric rings whose
     * triangulations would all be invalid */
    const double diag[6] = {11, 10, 10, 11, 10, 11};
    box_setup(&b, diag);
    jitter(&b, 0.4);
    assert_valid(b.m);
    /* every interior edge of 5 to 7 tets whose removal pays is removed,
     * each checked; at least one must pay on this grid */
    int removed = 0;
    for (vt_idx t = 0; t < b.m->nt; t++)
        for (int e = 0; e < 6 && vt_mesh_tet_live(b.m, t); e++)
            removed += removal_checked(&b, b.m->tv[4 * t + E[e][0]],
                                       b.m->tv[4 * t + E[e][1]]) > 0;
    assert_true(removed >= 1);
    box_teardown(&b);
}

static void test_collapse_improve_refuses(void **state)
{
    (void)state;
    struct box b;
    box_setup(&b, IDENTITY);
    /* on the regular grid every collapse makes worse tets */
    vt_idx nv = vt_mesh_nv_live(b.m);
    assert_false(vt_op_collapse_improve(&b.r, vid(1, 1, 1), vid(2, 1, 1)));
    assert_false(vt_op_collapse_improve(&b.r, vid(1, 1, 1), vid(1, 2, 2)));
    assert_int_equal(vt_mesh_nv_live(b.m), nv);
    assert_valid(b.m);
    /* a face vertex never leaves its face: (1,1,0) into (1,1,1) is refused,
     * whichever way (an interior vertex into a face one is allowed by the
     * classes, but here it does not pay) */
    assert_false(vt_op_collapse_improve(&b.r, vid(1, 1, 0), vid(1, 1, 1)));
    assert_valid(b.m);
    box_teardown(&b);
}

/* Slivers made by hand: vertices pulled almost onto the plane of a face
 * of their ball.  The phase must leave no tet under its threshold. */
static void test_phase_removes_slivers(void **state)
{
    (void)state;
    struct box b;
    box_setup(&b, IDENTITY);
    /* (1,1,1) and (2,2,2) pushed toward the centre of their shared cell's
     * diagonal, and (2,1,1) nearly onto the face plane x = 1.5 of its
     * neighbours: flat tets appear */
    const double p1[3] = {1.45, 1.45, 1.42}, p2[3] = {1.55, 1.52, 1.55},
                 p3[3] = {1.55, 1.05, 1.5};
    assert_true(pull(&b, vid(1, 1, 1), p1) > 0);
    assert_true(pull(&b, vid(2, 2, 2), p2) > 0);
    assert_true(pull(&b, vid(2, 1, 1), p3) > 0);
    assert_valid(b.m);
    double q0 = mesh_min(b.m);
    assert_true(q0 < 0.1);
    struct vt_optimise_opts o;
    vt_optimise_opts_from(&o, &b.p, NULL);
    assert_int_equal(vt_optimise_run(&b.r, &o), VT_OK);
    assert_valid(b.m);
    double q1 = mesh_min(b.m);
    assert_true(q1 > 0.3);
    /* the cache still equals a fresh evaluation everywhere */
    for (vt_idx t = 0; t < b.m->nt; t++)
        if (vt_mesh_tet_live(b.m, t))
            assert_true(vt_remesh_tet_q(&b.r, t) == vt_remesh_tet_quality(b.m, t));
    box_teardown(&b);
}

static void test_phase_honours_cancel(void **state)
{
    (void)state;
    struct box b;
    box_setup(&b, IDENTITY);
    const double p1[3] = {1.45, 1.45, 1.42};
    assert_true(pull(&b, vid(1, 1, 1), p1) > 0);
    atomic_int flag = 1;
    struct vt_optimise_opts o;
    vt_optimise_opts_from(&o, &b.p, &flag);
    assert_int_equal(vt_optimise_run(&b.r, &o), VT_ECANCELLED);
    assert_valid(b.m);
    box_teardown(&b);
}

/* The mesh's edges in and out of the band [1/sqrt2, sqrt2], their lengths
 * integrated afresh. */
static void band_counts(struct box *b, int *in, int *out)
{
    vt_idx *pairs;
    int64_t ne;
    assert_int_equal(vt_mesh_edges(b->m, &pairs, &ne), VT_OK);
    *in = *out = 0;
    for (int64_t i = 0; i < ne; i++) {
        double len = vt_length_accel_length(&b->r.acc, &b->m->xyz[3 * pairs[2 * i]],
                                            &b->m->xyz[3 * pairs[2 * i + 1]], NULL);
        if (len >= 0.70710678118654752 && len <= 1.41421356237309505)
            (*in)++;
        else
            (*out)++;
    }
    free(pairs);
}

/* Counts an operation just done on b: one more in *done, and in *worse
 * when the mesh has fewer edges in the band than the in0 before it (or,
 * with outside, more out of it than out0). */
static void tally(struct box *b, int in0, int out0, bool outside, int *done, int *worse)
{
    int in1, out1;
    assert_valid(b->m);
    band_counts(b, &in1, &out1);
    (*done)++;
    *worse += in1 < in0 || (outside && out1 > out0);
}

/* Every swap and every smoothing move of every tet and vertex of a
 * jittered grid whose lengths straddle the band, on two twins: without
 * the shape phase's band rule some accepted operations lose edges from
 * the band (or add edges outside it), which is what the rule is for; with
 * it (r.shape_band) none does, and operations still happen. */
static void test_shape_band_rule(void **state)
{
    (void)state;
    static const double M[6] = {0.81, 0, 0, 0.81, 0, 0.81}; /* edges 0.9, 1.27, 1.56 */
    int worse[2][2] = {{0, 0}, {0, 0}}, done[2][2] = {{0, 0}, {0, 0}};
    for (int rule = 0; rule < 2; rule++) {
        struct box b;
        box_setup(&b, M);
        jitter(&b, 0.4);
        b.r.shape_band = rule;
        for (vt_idx t = 0; t < b.m->nt; t++) {
            if (!vt_mesh_tet_live(b.m, t))
                continue;
            int in0, out0;
            band_counts(&b, &in0, &out0);
            if (vt_op_swap_tet(&b.r, t))
                tally(&b, in0, out0, true, &done[rule][0], &worse[rule][0]);
        }
        for (vt_idx v = 0; v < b.m->nv; v++) {
            if (b.m->vbnd[v] != 0)
                continue;
            int in0, out0;
            band_counts(&b, &in0, &out0);
            if (vt_op_smooth(&b.r, v))
                tally(&b, in0, out0, false, &done[rule][1], &worse[rule][1]);
        }
        box_teardown(&b);
    }
    print_message("swaps %d (%d worse) -> %d (%d); moves %d (%d worse) -> %d (%d)\n",
                  done[0][0], worse[0][0], done[1][0], worse[1][0], done[0][1],
                  worse[0][1], done[1][1], worse[1][1]);
    assert_true(worse[0][0] > 0 && worse[0][1] > 0);
    assert_int_equal(worse[1][0], 0);
    assert_int_equal(worse[1][1], 0);
    assert_true(done[1][0] > 0 && done[1][1] > 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_smooth_raises_known_worst),
        cmocka_unit_test(test_edge_removal_of_wide_shells),
        cmocka_unit_test(test_collapse_improve_refuses),
        cmocka_unit_test(test_phase_removes_slivers),
        cmocka_unit_test(test_phase_honours_cancel),
        cmocka_unit_test(test_shape_band_rule),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
