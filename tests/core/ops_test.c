/* Tests of the adaptation operators on small hand-built meshes of the box
 * [0,3]^3, with vt_mesh_check() and volume conservation after every
 * operation, and a random-operations stress test. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "adapt.h"
#include "remesh.h"
#include "remesh_fixture.h"
#include "slabs.h"

/* Identity plus a strong component along the cube diagonal. */
static void diagonal(const double x[3], double m[6])
{
    (void)x;
    double c = 30.0 / 3.0;
    m[0] = m[3] = m[5] = 1.0 + c;
    m[1] = m[2] = m[4] = c;
}

/* Resamples vertex v after a test moved it by hand; the remesher's quality
 * cache follows. */
static void resample(struct fixture *fx, vt_idx v)
{
    vt_remesh_sample_vertex(&fx->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&fx->r), VT_OK);
}

/* Fills the background with the constant metric mm, resamples. */
static void set_metric(struct fixture *fx, const double mm[6])
{
    for (int i = 0; i < 31 * 31 * 31; i++)
        for (int k = 0; k < 6; k++)
            fx->field.m[6 * i + k] = (float)mm[k];
    for (vt_idx v = 0; v < fx->m->nv; v++)
        if (!(fx->m->vflag[v] & VT_VDEAD))
            vt_remesh_sample_vertex(&fx->r, v);
    assert_int_equal(vt_remesh_refresh_qualities(&fx->r), VT_OK);
}

/* I + c u u^T for the unit direction of segment pq. */
static void set_uniaxial(struct fixture *fx, vt_idx p, vt_idx q, double c)
{
    const double *x = &fx->m->xyz[3 * p], *y = &fx->m->xyz[3 * q];
    double u[3] = {y[0] - x[0], y[1] - x[1], y[2] - x[2]};
    double l = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    for (int d = 0; d < 3; d++)
        u[d] /= l;
    double mm[6] = {1 + c * u[0] * u[0], c * u[0] * u[1], c * u[0] * u[2],
                    1 + c * u[1] * u[1], c * u[1] * u[2], 1 + c * u[2] * u[2]};
    set_metric(fx, mm);
}

/* Moves the interior grid vertices by a deterministic jitter of up to
 * +-amp/2 per axis, so the Kuhn grid loses its coplanar configurations. */
static void jitter(struct fixture *fx, double amp)
{
    uint64_t s = 7;
    for (vt_idx v = 0; v < fx->m->nv; v++)
        if (fx->m->vbnd[v] == 0)
            for (int d = 0; d < 3; d++) {
                s = s * 6364136223846793005ull + 1442695040888963407ull;
                fx->m->xyz[3 * v + d] +=
                    amp * ((double)(s >> 11) / 9007199254740992.0 - 0.5);
            }
    assert_int_equal(vt_remesh_refresh_qualities(&fx->r), VT_OK);
}

static double plan_min_quality(const struct fixture *fx)
{
    const struct vt_cavity_plan *pl = &fx->r.scratch.plan[0];
    double q = INFINITY;
    for (int i = 0; i < pl->nnew; i++) {
        const vt_idx *t = &pl->newtv[4 * i];
        q = fmin(q, vt_remesh_quality(fx->m, t[0], t[1], t[2], t[3]));
    }
    return q;
}

static void test_split_classes(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    /* interior diagonal edge: shell of 6, new vertex interior */
    vt_idx nv0 = m->nv, nt0 = vt_mesh_nt_live(m);
    assert_true(vt_op_split(&fx.r, vid(4, 1, 1, 1), vid(4, 2, 2, 2)));
    assert_valid(m);
    assert_int_equal(m->nv, nv0 + 1);
    assert_int_equal(vt_mesh_nt_live(m), nt0 + 6);
    assert_int_equal(vt_mesh_vclass(m, nv0), VT_INTERIOR);
    /* constant metric: the split point is the midpoint */
    assert_true(fabs(m->xyz[3 * nv0] - 1.5) < 1e-9);
    /* a box-face edge (z = 0 plane): a face vertex exactly on z = 0 */
    assert_true(vt_op_split(&fx.r, vid(4, 1, 1, 0), vid(4, 2, 2, 0)));
    assert_valid(m);
    assert_int_equal(vt_mesh_vclass(m, nv0 + 1), VT_BOXFACE);
    assert_true(m->xyz[3 * (nv0 + 1) + 2] == 0.0);
    /* a box edge (x axis): a box-edge vertex */
    assert_true(vt_op_split(&fx.r, vid(4, 0, 0, 0), vid(4, 1, 0, 0)));
    assert_valid(m);
    assert_int_equal(vt_mesh_vclass(m, nv0 + 2), VT_BOXEDGE);
    /* not an edge: refused, nothing changes */
    assert_false(vt_op_split(&fx.r, vid(4, 0, 0, 0), vid(4, 3, 3, 3)));
    assert_valid(m);
    assert_int_equal(fx.r.n_split, 3);
    teardown_fx(&fx);
}

/* A split whose midpoint lies within coarsen_len of a ring vertex c is
 * the fan of c: no new vertex, ab gone, c joined to the far side of the
 * ring, 2n - 4 tets for the n of the shell.  Without split_fan the same
 * edge is split. */
static void test_split_fan(void **state)
{
    (void)state;
    for (int use_fan = 1; use_fan >= 0; use_fan--) {
        struct fixture fx;
        setup_with(&fx, identity, 4);
        struct vt_mesh *m = fx.m;
        fx.p.split_fan = use_fan;
        /* the Kuhn diagonal (1,1,1)-(2,2,2), length sqrt 3 > 1.54, ring
         * (2,1,1) (2,2,1) (1,2,1) (1,2,2) (1,1,2) (2,1,2); (2,1,1) moved to
         * 0.52 of the midpoint (1.5,1.5,1.5), the others at 0.87 */
        vt_idx a = vid(4, 1, 1, 1), b = vid(4, 2, 2, 2), c = vid(4, 2, 1, 1);
        vt_idx far = vid(4, 1, 2, 2);
        const double to[3] = {1.8, 1.2, 1.2};
        memcpy(&m->xyz[3 * c], to, sizeof to);
        resample(&fx, c);
        assert_valid(m);
        assert_int_equal(shell_size(m, a, b), 6);
        assert_int_equal(shell_size(m, c, far), 0);
        vt_idx nv0 = m->nv, nt0 = vt_mesh_nt_live(m);
        assert_true(vt_op_split(&fx.r, a, b));
        assert_valid(m);
        if (use_fan) {
            assert_int_equal(m->nv, nv0);
            assert_int_equal(vt_mesh_nt_live(m), nt0 - 6 + 2 * 6 - 4);
            assert_int_equal(shell_size(m, a, b), 0);
            assert_true(shell_size(m, c, far) > 0);
            assert_int_equal(fx.r.n_split, 0);
            assert_int_equal(fx.r.n_swap, 1);
        } else {
            assert_int_equal(m->nv, nv0 + 1);
            assert_int_equal(vt_mesh_nt_live(m), nt0 + 6);
            assert_int_equal(fx.r.n_split, 1);
        }
        teardown_fx(&fx);
    }
}

static void test_collapse_rules(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    /* A collapse of a grid vertex onto its neighbour flattens the tets of
     * the link faces through the neighbour: refused, mesh untouched. */
    size_t tvbytes = 4 * sizeof(vt_idx) * (size_t)m->nt;
    vt_idx *before = malloc(tvbytes);
    memcpy(before, m->tv, tvbytes);
    assert_false(vt_op_collapse(&fx.r, vid(4, 1, 1, 1), vid(4, 2, 1, 1)));
    assert_memory_equal(before, m->tv, tvbytes);
    free(before);
    /* Split an edge, then collapse the new vertex back: valid (with a metric
     * in which the restored diagonal is shorter than refine_len; its
     * midpoint is then within coarsen_len of the ring, so split_fan is off
     * for the split to make a vertex). */
    fx.p.split_fan = false;
    const double quarter[6] = {0.25, 0, 0, 0.25, 0, 0.25};
    set_metric(&fx, quarter);
    vt_idx a = vid(4, 1, 1, 1), b = vid(4, 2, 2, 2), w = m->nv;
    assert_true(vt_op_split(&fx.r, a, b));
    vt_idx nt_split = vt_mesh_nt_live(m);
    assert_true(vt_op_collapse(&fx.r, w, a));
    assert_valid(m);
    assert_int_equal(vt_mesh_nt_live(m), nt_split - 6);
    assert_true((m->vflag[w] & VT_VDEAD) || (m->vflag[a] & VT_VDEAD));
    /* A face vertex may not merge into an interior vertex, a corner never
     * moves: split a face edge, then try to pull the face vertex inside. */
    vt_idx f0 = vid(4, 1, 1, 0), f1 = vid(4, 2, 2, 0);
    w = m->nv;
    assert_true(vt_op_split(&fx.r, f0, f1));
    /* its interior neighbours: any vertex with z > 0 sharing a tet */
    vt_idx *ball = NULL;
    int cap = 0, n = vt_mesh_ball(m, w, &ball, &cap);
    for (int i = 0; i < n; i++)
        for (int k = 0; k < 4; k++) {
            vt_idx u = m->tv[4 * ball[i] + k];
            if (u != w && vt_mesh_vclass(m, u) == VT_INTERIOR) {
                struct vt_remesh *r = &fx.r;
                /* w onto u is forbidden; u onto w is the only direction */
                vt_idx nt0 = vt_mesh_nt_live(m);
                bool ok = vt_op_collapse(r, w, u);
                if (ok) {
                    assert_true(m->vflag[u] & VT_VDEAD);
                    assert_false(m->vflag[w] & VT_VDEAD);
                    assert_true(m->xyz[3 * w + 2] == 0.0);
                } else {
                    assert_int_equal(vt_mesh_nt_live(m), nt0);
                }
                assert_valid(m);
                i = n;
                break;
            }
        }
    free(ball);
    /* corners: a corner can absorb nothing that is not a corner itself and
     * never moves */
    assert_false(vt_op_collapse(&fx.r, vid(4, 0, 0, 0), vid(4, 3, 0, 0)));
    double c0[3];
    memcpy(c0, &m->xyz[0], sizeof c0);
    double d;
    assert_false(vt_op_move(&fx.r, 0, &d));
    assert_memory_equal(c0, &m->xyz[0], sizeof c0);
    teardown_fx(&fx);
}

/* Compaction renumbers the vertices and keeps each one's touched and moved
 * flags; the mesh stays valid. */
static void test_compact_keeps_flags(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 5);
    struct vt_mesh *m = fx.m;
    struct vt_remesh *r = &fx.r;
    const double small[6] = {0.01, 0, 0, 0.01, 0, 0.01};
    set_metric(&fx, small);
    vt_remesh_clear_moved(r);
    vt_remesh_new_pass(r);
    int ncol = 0;
    for (vt_idx v = 0; v < m->nv && ncol < 6; v++)
        if (!(m->vflag[v] & VT_VDEAD) && vt_mesh_vclass(m, v) == VT_INTERIOR &&
            vt_op_collapse(r, v, v + 1))
            ncol++;
    assert_true(ncol >= 3);
    vt_idx split_a = vid(5, 2, 2, 2), split_b = vid(5, 3, 2, 2);
    if (!(m->vflag[split_a] & VT_VDEAD) && !(m->vflag[split_b] & VT_VDEAD))
        assert_true(vt_op_split(r, split_a, split_b)); /* a vertex new to the flags */
    r->cache.vmoved[vid(5, 4, 4, 4)] = 1;
    vt_idx nv0 = m->nv, nlive = vt_mesh_nv_live(m);
    size_t nvs = (uint32_t)nv0; /* a count, never negative */
    double *xyz = malloc(3 * sizeof(double) * nvs);
    bool *touched = malloc(nvs * sizeof *touched);
    bool *moved = malloc(nvs * sizeof *moved);
    memcpy(xyz, m->xyz, 3 * sizeof(double) * nvs);
    for (vt_idx v = 0; v < nv0; v++) {
        touched[v] = vt_remesh_touched(r, v);
        moved[v] = vt_remesh_moved(r, v);
    }
    vt_idx *vmap = NULL;
    assert_int_equal(vt_remesh_compact(r, &vmap), VT_OK);
    assert_int_equal(m->nv, nlive);
    assert_int_equal(m->nt, vt_mesh_nt_live(m));
    int ntouched = 0;
    for (vt_idx v = 0; v < nv0; v++) {
        if (vmap[v] == VT_NONE)
            continue;
        vt_idx w = vmap[v];
        assert_memory_equal(&xyz[3 * v], &m->xyz[3 * w], 3 * sizeof(double));
        assert_int_equal(vt_remesh_touched(r, w), touched[v]);
        assert_int_equal(vt_remesh_moved(r, w), moved[v]);
        ntouched += touched[v];
    }
    assert_true(ntouched > 0);
    assert_true(vt_remesh_moved(r, vmap[vid(5, 4, 4, 4)]));
    assert_valid(m);
    free(vmap);
    free(xyz);
    free(touched);
    free(moved);
    teardown_fx(&fx);
}

static void test_face_swap_and_edge_removal(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    jitter(&fx, 0.3);
    assert_valid(m);
    /* Pull the apex d of a tet toward the middle of its face f, making the
     * tet a sliver, as far as d's ball stays valid: then the 2-3 swap of
     * that face (around d and the apex e across it) must pay. */
    vt_idx t = VT_NONE, d = VT_NONE, e = VT_NONE;
    int f = -1;
    double qold = 0;
    vt_idx nt0 = vt_mesh_nt_live(m);
    for (vt_idx s = 0; s < m->nt && t == VT_NONE; s++)
        for (int g = 0; g < 4 && t == VT_NONE; g++) {
            vt_idx adj = m->tadj[4 * s + g], dd = m->tv[4 * s + g];
            if (adj == VT_NONE || m->vbnd[dd])
                continue;
            double c[3] = {0, 0, 0}, x0[3];
            for (int k = 0; k < 3; k++)
                for (int q = 0; q < 3; q++)
                    c[q] += m->xyz[3 * m->tv[4 * s + VT_FACE[g][k]] + q] / 3.0;
            memcpy(x0, &m->xyz[3 * dd], sizeof x0);
            for (double w = 0.1; w < 0.5 && t == VT_NONE; w += 0.1) {
                for (int q = 0; q < 3; q++)
                    m->xyz[3 * dd + q] = c[q] + w * (x0[q] - c[q]);
                resample(&fx, dd);
                if (vt_mesh_check(m, NULL) != VT_OK)
                    continue;
                double q0 =
                    fmin(vt_remesh_tet_quality(m, s), vt_remesh_tet_quality(m, adj / 4));
                vt_idx ee = m->tv[adj];
                if (vt_op_face_swap(&fx.r, s, g)) {
                    t = s, f = g, d = dd, e = ee, qold = q0;
                }
            }
            if (t == VT_NONE) {
                memcpy(&m->xyz[3 * dd], x0, sizeof x0);
                resample(&fx, dd);
            }
        }
    assert_true(t != VT_NONE);
    (void)f;
    assert_valid(m);
    assert_int_equal(vt_mesh_nt_live(m), nt0 + 1);
    assert_true(plan_min_quality(&fx) > qold);
    bool open;
    assert_int_equal(
        vt_mesh_shell(m, d, e, &fx.r.scratch.shell, &fx.r.scratch.shell_cap, &open), 3);
    assert_false(open);
    /* Now stretch the metric along de: the edge is long, removing it
     * (3 -> 2) must pay and give the two tets back. */
    set_uniaxial(&fx, d, e, 50.0);
    qold = INFINITY;
    for (int i = 0; i < 3; i++)
        qold = fmin(qold, vt_remesh_tet_quality(m, fx.r.scratch.shell[i]));
    assert_true(vt_op_edge_swap(&fx.r, VT_NONE, d, e));
    assert_valid(m);
    assert_int_equal(vt_mesh_nt_live(m), nt0);
    assert_true(plan_min_quality(&fx) > qold);
    assert_int_equal(
        vt_mesh_shell(m, d, e, &fx.r.scratch.shell, &fx.r.scratch.shell_cap, &open), 0);
    /* and nothing more to gain: the same edge removal is refused now */
    assert_false(vt_op_edge_swap(&fx.r, VT_NONE, d, e));
    teardown_fx(&fx);
}

static void test_boundary_flip(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    /* The face diagonal (1,1,0)-(2,2,0) on z = 0 has a fan of 2 tets.  With
     * the metric stretched along it the 2-2 flip to the other diagonal
     * (2,1,0)-(1,2,0) must pay, and the face stays the box face. */
    vt_idx a = vid(4, 1, 1, 0), b = vid(4, 2, 2, 0);
    set_uniaxial(&fx, a, b, 20.0);
    bool open;
    assert_int_equal(
        vt_mesh_shell(m, a, b, &fx.r.scratch.shell, &fx.r.scratch.shell_cap, &open), 2);
    assert_true(open);
    assert_true(vt_op_edge_swap(&fx.r, VT_NONE, a, b));
    assert_valid(m);
    assert_int_equal(
        vt_mesh_shell(m, a, b, &fx.r.scratch.shell, &fx.r.scratch.shell_cap, &open), 0);
    assert_int_equal(vt_mesh_shell(m, vid(4, 2, 1, 0), vid(4, 1, 2, 0),
                                   &fx.r.scratch.shell, &fx.r.scratch.shell_cap, &open),
                     2);
    /* a box edge is never swapped away */
    assert_false(vt_op_edge_swap(&fx.r, VT_NONE, vid(4, 0, 0, 0), vid(4, 1, 0, 0)));
    teardown_fx(&fx);
}

static double ball_min_quality(struct fixture *fx, vt_idx v)
{
    vt_idx *ball = NULL;
    int cap = 0, n = vt_mesh_ball(fx->m, v, &ball, &cap);
    double q = INFINITY;
    for (int i = 0; i < n; i++)
        q = fmin(q, vt_remesh_tet_quality(fx->m, ball[i]));
    free(ball);
    return q;
}

static void test_move(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    vt_idx v = vid(4, 1, 1, 1);
    double *x = &m->xyz[3 * v];
    x[0] = 1.3, x[1] = 1.2, x[2] = 1.1;
    resample(&fx, v);
    double q0 = ball_min_quality(&fx, v), d0 = sqrt(0.09 + 0.04 + 0.01), disp;
    assert_true(vt_op_move(&fx.r, v, &disp));
    assert_true(disp > 0);
    assert_valid(m);
    double d1 =
        sqrt((x[0] - 1) * (x[0] - 1) + (x[1] - 1) * (x[1] - 1) + (x[2] - 1) * (x[2] - 1));
    assert_true(d1 < d0);
    assert_true(ball_min_quality(&fx, v) >= q0);
    /* a face vertex slides within its face: z stays exactly 0 */
    vt_idx w = vid(4, 1, 2, 0);
    m->xyz[3 * w] = 1.25;
    resample(&fx, w);
    assert_true(vt_op_move(&fx.r, w, &disp));
    assert_valid(m);
    assert_true(m->xyz[3 * w + 2] == 0.0);
    assert_true(fabs(m->xyz[3 * w] - 1.0) < 0.25);
    /* a box-edge vertex moves along its edge only */
    vt_idx e = vid(4, 1, 0, 0);
    m->xyz[3 * e] = 1.3;
    resample(&fx, e);
    assert_true(vt_op_move(&fx.r, e, &disp));
    assert_valid(m);
    assert_true(m->xyz[3 * e + 1] == 0.0 && m->xyz[3 * e + 2] == 0.0);
    teardown_fx(&fx);
}

static uint64_t next_rand(uint64_t *s)
{
    uint64_t z = (*s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

/* The six edges of a tet, by local vertex. */
static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};

/* The shortest edge of tet t in fx's metric into *a, *b, which hold one of
 * its edges (kept on a tie). */
static void shortest_edge(struct fixture *fx, vt_idx t, vt_idx *a, vt_idx *b)
{
    const vt_idx *tv = &fx->m->tv[4 * t];
    for (int k = 0; k < 6; k++) {
        vt_idx c = tv[E[k][0]], c2 = tv[E[k][1]];
        if (vt_remesh_length(&fx->r, c, c2) < vt_remesh_length(&fx->r, *a, *b))
            *a = c, *b = c2;
    }
}

/* A live tet drawn at random. */
static vt_idx random_live_tet(const struct vt_mesh *m, uint64_t *seed)
{
    vt_idx t;
    do
        t = (vt_idx)(next_rand(seed) % (uint64_t)m->nt);
    while (!vt_mesh_tet_live(m, t));
    return t;
}

static void varying(const double x[3], double m[6])
{
    m[0] = 1.0 + 4.0 * x[0] * x[0];
    m[1] = 0.5 * x[1];
    m[2] = 0.0;
    m[3] = 2.0 + x[2];
    m[4] = 0.3;
    m[5] = 1.0 + x[0] * x[1];
}

/* Strongly anisotropic and varying: the diagonal metric plus a shear that
 * grows along x, so that many configurations are worth swapping. */
static void varying_aniso(const double x[3], double m[6])
{
    diagonal(x, m);
    double v[6];
    varying(x, v);
    for (int c = 0; c < 6; c++)
        m[c] += v[c];
    m[1] += 0.8 * x[0];
    m[0] += x[0];
    m[3] += x[0];
}

static void test_random_operations(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, varying_aniso, 5);
    struct vt_mesh *m = fx.m;
    uint64_t seed = 12345;
    int64_t ok[5] = {0};
    for (int it = 0; it < 3000; it++) {
        vt_idx t = random_live_tet(m, &seed);
        int e = (int)(next_rand(&seed) % 6), kind = (int)(next_rand(&seed) % 5);
        vt_idx a = m->tv[4 * t + E[e][0]], b = m->tv[4 * t + E[e][1]];
        bool done = false;
        double d;
        switch (kind) {
        case 0:
            done = vt_mesh_nv_live(m) < 600 && vt_op_split(&fx.r, a, b);
            break;
        case 1:
            /* the shortest edge of the tet: long ones would create long edges */
            for (int k = 0; k < 6; k++) {
                vt_idx c = m->tv[4 * t + E[k][0]], d2 = m->tv[4 * t + E[k][1]];
                if (vt_remesh_length(&fx.r, c, d2) < vt_remesh_length(&fx.r, a, b))
                    a = c, b = d2;
            }
            done = vt_op_collapse(&fx.r, a, b);
            break;
        case 2:
            done = vt_op_edge_swap(&fx.r, VT_NONE, a, b);
            break;
        case 3:
            done = vt_op_face_swap(&fx.r, t, e % 4);
            break;
        default:
            done = vt_op_move(&fx.r, a, &d);
            break;
        }
        assert_int_equal(vt_remesh_sync(&fx.r), VT_OK);
        ok[kind] += done;
        if (done)
            assert_valid(m);
        /* the quality cache always holds what a fresh evaluation gives, and
         * the non-conformity cache either that or "not measured" */
        double *q = malloc(((size_t)m->nt + 1) * sizeof *q);
        double *nc = malloc(((size_t)m->nt + 1) * sizeof *nc);
        assert_non_null(q);
        assert_non_null(nc);
        vt_mesh_cell_measures(m, q, nc);
        for (vt_idx u = 0; u < m->nt; u++) {
            if (!vt_mesh_tet_live(m, u))
                continue;
            if (vt_remesh_tet_q(&fx.r, u) != vt_remesh_tet_quality(m, u))
                fail_msg("cached quality of tet %d stale after operator %d", (int)u,
                         kind);
            if (fx.r.cache.tnc[u] >= 0 && fx.r.cache.tnc[u] != nc[u])
                fail_msg("cached non-conformity of tet %d stale after operator %d",
                         (int)u, kind);
            fx.r.cache.tnc[u] = nc[u]; /* as a report leaves it */
        }
        free(q);
        free(nc);
        /* the length cache: a hit is exactly a fresh integration */
        vt_idx *pairs;
        int64_t ne;
        assert_int_equal(vt_mesh_edges(m, &pairs, &ne), VT_OK);
        for (int64_t i = 0; i < ne; i++) {
            vt_idx ea = pairs[2 * i], eb = pairs[2 * i + 1];
            double fresh = vt_length_accel_length(&fx.r.acc, &m->xyz[3 * ea],
                                                  &m->xyz[3 * eb], NULL),
                   got;
            if (vt_remesh_length_cached(&fx.r, eb, ea, &got) && got != fresh)
                fail_msg("cached length of %d-%d stale after operator %d", (int)ea,
                         (int)eb, kind);
            assert_true(vt_remesh_length(&fx.r, ea, eb) == fresh);
        }
        free(pairs);
    }
    for (int k = 0; k < 5; k++)
        print_message("operator %d acted %lld times\n", k, (long long)ok[k]);
    /* each operator must have acted, or the test proves nothing (2-3 face
     * swaps pay rarely on these meshes; they also have their own test) */
    for (int k = 0; k < 5; k++)
        assert_true(ok[k] >= (k == 3 ? 3 : 10));
    teardown_fx(&fx);
}

/* The swap memo: a tet whose swaps all failed is not tried again while no
 * vertex of it has changed.  With the check on, every known failure is
 * tried anyway, over thousands of random operations: none may succeed. */
static void test_swap_memo(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, varying_aniso, 5);
    struct vt_mesh *m = fx.m;
    fx.r.test.swap_memo_check = true;
    uint64_t seed = 777;
    int64_t swaps = 0;
    for (int it = 0; it < 4000; it++) {
        vt_idx t = random_live_tet(m, &seed);
        int e = (int)(next_rand(&seed) % 6), kind = (int)(next_rand(&seed) % 8);
        vt_idx a = m->tv[4 * t + E[e][0]], b = m->tv[4 * t + E[e][1]];
        double d;
        if (kind == 0)
            (void)(vt_mesh_nv_live(m) < 600 && vt_op_split(&fx.r, a, b));
        else if (kind == 1)
            (void)vt_op_collapse(&fx.r, a, b);
        else if (kind == 2)
            (void)vt_op_move(&fx.r, a, &d);
        else
            swaps += vt_op_swap_tet(&fx.r, t);
        /* now and then a sweep over every tet, as the adaptation does: most
         * tries repeat an earlier one */
        if (it % 200 == 199)
            for (vt_idx u = 0; u < m->nt; u++)
                if (vt_mesh_tet_live(m, u))
                    swaps += vt_op_swap_tet(&fx.r, u);
        assert_int_equal(vt_remesh_sync(&fx.r), VT_OK);
    }
    assert_valid(m);
    print_message("swaps %lld, known failures %lld, of which succeeded %lld\n",
                  (long long)swaps, (long long)fx.r.test.swap_memo_known,
                  (long long)fx.r.test.swap_memo_wrong);
    assert_true(swaps > 10);
    assert_true(fx.r.test.swap_memo_known > 1000);
    assert_int_equal(fx.r.test.swap_memo_wrong, 0);
    teardown_fx(&fx);
}

/* A move sweep's slab phase at 4 and at 8 slabs, the two cuts a mesh's
 * size chooses between (slabs.h): on 1, 2 and 3 threads the same mesh, bit
 * for bit, and a valid one; at 4 slabs, whose boxes are twice as thick,
 * more of the vertices move in the slabs than at 8. */
static void test_slab_cuts(void **state)
{
    (void)state;
    int64_t in_slabs[2] = {0, 0};
    for (int c = 0; c < 2; c++) {
        double *xyz = NULL;
        int64_t moved0 = 0;
        for (int th = 1; th <= 3; th++) {
            struct fixture fx;
            setup_with(&fx, varying_aniso, 13);
            struct vt_mesh *m = fx.m;
            fx.p.threads = th;
            fx.r.test.slabs = c == 0 ? VT_SLABS / 2 : VT_SLABS;
            uint8_t *inslab = malloc((size_t)m->nv + 1);
            assert_non_null(inslab);
            for (vt_idx v = 0; v < m->nv; v++)
                inslab[v] = vt_mesh_vclass(m, v) != VT_CORNER;
            double sum = 0;
            int64_t n = 0;
            assert_int_equal(vt_slabs_move(&fx.r, NULL, inslab, &sum, &n), VT_OK);
            assert_valid(m);
            if (th == 1) {
                in_slabs[c] = n;
                moved0 = fx.r.n_move;
                xyz = malloc(3 * sizeof(double) * (size_t)m->nv);
                assert_non_null(xyz);
                memcpy(xyz, m->xyz, 3 * sizeof(double) * (size_t)m->nv);
            } else {
                assert_int_equal(n, in_slabs[c]);
                assert_int_equal(fx.r.n_move, moved0);
                assert_memory_equal(m->xyz, xyz, 3 * sizeof(double) * (size_t)m->nv);
            }
            free(inslab);
            teardown_fx(&fx);
        }
        assert_true(moved0 > 100);
        free(xyz);
    }
    print_message("13^3 grid: %lld vertices move in 4 slabs, %lld in 8\n",
                  (long long)in_slabs[0], (long long)in_slabs[1]);
    assert_true(in_slabs[0] > in_slabs[1]);
}

/* A collapse rewrites its cavity through vt_cavity_apply_collapse, which
 * reads the new adjacency off the old one: over random collapses (of
 * interior, face, edge vertices alike) and moves, it must leave exactly
 * what the general face-matching rewrite leaves, slots and free list
 * included. */
static void test_collapse_rewrite_matches_general(void **state)
{
    (void)state;
    struct fixture fx, gx;
    setup_with(&fx, varying_aniso, 5);
    setup_with(&gx, varying_aniso, 5);
    gx.r.test.collapse_general = true;
    uint64_t seed = 4242;
    int64_t collapses = 0, boundary = 0;
    for (int it = 0; it < 8000; it++) {
        struct vt_mesh *m = fx.m, *g = gx.m;
        vt_idx t = random_live_tet(m, &seed);
        int e = (int)(next_rand(&seed) % 6), kind = (int)(next_rand(&seed) % 4);
        vt_idx a = m->tv[4 * t + E[e][0]], b = m->tv[4 * t + E[e][1]];
        double d;
        if (kind == 0) {
            /* splits and swaps make the configurations the collapses meet */
            bool x = vt_mesh_nv_live(m) < 600 && vt_op_split(&fx.r, a, b);
            assert_int_equal(x, vt_mesh_nv_live(g) < 600 && vt_op_split(&gx.r, a, b));
            assert_int_equal(vt_op_swap_tet(&fx.r, t), vt_op_swap_tet(&gx.r, t));
        } else if (kind == 1) {
            assert_int_equal(vt_op_move(&fx.r, a, &d), vt_op_move(&gx.r, a, &d));
        } else {
            shortest_edge(&fx, t, &a, &b);
            bool x = vt_op_collapse(&fx.r, a, b), y = vt_op_collapse(&gx.r, a, b);
            assert_int_equal(x, y);
            collapses += x;
            boundary += x && (m->vbnd[a] || m->vbnd[b]);
        }
        assert_int_equal(vt_remesh_sync(&fx.r), VT_OK);
        assert_int_equal(vt_remesh_sync(&gx.r), VT_OK);
        assert_same_topology(m, g);
    }
    assert_valid(fx.m);
    print_message("collapses %lld, with a boundary vertex %lld\n", (long long)collapses,
                  (long long)boundary);
    assert_true(collapses > 100);
    assert_true(boundary > 10);
    teardown_fx(&fx);
    teardown_fx(&gx);
}

/* Twin meshes, one changed by an operator and the other by a worker: the
 * same tets in the same slots, vertex flags, adjacency and qualities. */
static void assert_twins(const struct fixture *f, const struct fixture *g)
{
    const struct vt_mesh *m = f->m, *n = g->m;
    assert_int_equal(m->nt, n->nt);
    assert_memory_equal(m->tv, n->tv, 4 * (size_t)m->nt * sizeof *m->tv);
    assert_memory_equal(m->v2t, n->v2t, (size_t)m->nv * sizeof *m->v2t);
    assert_memory_equal(m->vflag, n->vflag, (size_t)m->nv);
    for (vt_idx u = 0; u < m->nt; u++)
        if (vt_mesh_tet_live(m, u)) {
            assert_memory_equal(&m->tadj[4 * u], &n->tadj[4 * u], 4 * sizeof *m->tadj);
            assert_true(f->r.cache.tq[u] == g->r.cache.tq[u]);
        }
}

/* Two identical fixtures and a worker on the second (its mesh header in
 * *wm), for comparing an operator run in a slab box (SLAB_LO, SLAB_HI) with
 * the plain one. */
static const double SLAB_LO[3] = {-INFINITY, -INFINITY, 0.9},
                    SLAB_HI[3] = {INFINITY, INFINITY, 2.1};

static struct vt_remesh *worker_twins(struct fixture *fx, struct fixture *gx,
                                      struct vt_mesh *wm)
{
    setup_with(fx, varying, 13);
    setup_with(gx, varying, 13);
    struct vt_remesh *w = malloc(sizeof *w);
    assert_non_null(w);
    assert_int_equal(vt_remesh_worker_init(w, wm, &gx->r), VT_OK);
    return w;
}

static void worker_twins_free(struct vt_remesh *w, struct fixture *fx, struct fixture *gx)
{
    vt_remesh_worker_cleanup(w);
    free(w);
    teardown_fx(fx);
    teardown_fx(gx);
}

/* vt_op_collapse_in on a worker: inside its box (a slab across z) it
 * decides and writes as vt_op_collapse does on a twin mesh, and a collapse
 * that would write a tet with a vertex outside is left undone (-1, the
 * mesh untouched).  The slots the worker freed, handed back, leave both
 * meshes with the same free slots and valid. */
static void test_collapse_in_box(void **state)
{
    (void)state;
    struct fixture fx, gx;
    struct vt_mesh wm;
    struct vt_remesh *w = worker_twins(&fx, &gx, &wm);
    uint64_t seed = 99;
    int done = 0, outside = 0, refused = 0;
    for (int it = 0; it < 3000; it++) {
        struct vt_mesh *m = fx.m;
        vt_idx t = random_live_tet(m, &seed);
        int e = (int)(next_rand(&seed) % 6);
        vt_idx a = m->tv[4 * t + E[e][0]], b = m->tv[4 * t + E[e][1]];
        if (it % 2)
            shortest_edge(&fx, t, &a, &b);
        int x = vt_op_collapse_in(w, a, b, SLAB_LO, SLAB_HI);
        if (x < 0) {
            outside++;
        } else {
            assert_int_equal(x, vt_op_collapse(&fx.r, a, b));
            done += x;
            refused += x == 0;
        }
        assert_twins(&fx, &gx);
    }
    print_message("in the slab: %d collapses, %d refused, %d beyond it\n", done, refused,
                  outside);
    assert_true(done > 20 && refused > 20 && outside > 20);
    assert_int_equal(w->n_collapse, done);
    /* hand the worker's freed slots back, as a bulk pass does */
    assert_int_equal(gx.m->nt_free + wm.nt_free, fx.m->nt_free);
    vt_idx tail = wm.free_head;
    while (gx.m->tadj[4 * tail] != VT_NONE)
        tail = gx.m->tadj[4 * tail];
    assert_int_equal(tail, wm.free_tail);
    gx.m->tadj[4 * tail] = gx.m->free_head;
    if (gx.m->free_head == VT_NONE)
        gx.m->free_tail = tail;
    gx.m->free_head = wm.free_head;
    gx.m->nt_free += wm.nt_free;
    assert_valid(gx.m);
    assert_valid(fx.m);
    worker_twins_free(w, &fx, &gx);
}

/* vt_op_swap_tet_in on a worker: inside its box it decides and writes as
 * vt_op_swap_tet does on a twin mesh; a swap that would write a tet with a
 * vertex outside, or needs a slot its free list lacks, is left undone (-1,
 * the mesh untouched, no failure recorded).  The worker's list starts
 * empty like the twin's, so the slots it frees and reuses are the twin's
 * and both meshes stay the same and valid. */
static void test_swap_in_box(void **state)
{
    (void)state;
    struct fixture fx, gx;
    struct vt_mesh wm;
    struct vt_remesh *w = worker_twins(&fx, &gx, &wm);
    assert_int_equal(fx.m->nt_free, 0);
    uint64_t seed = 7;
    int done = 0, outside = 0, none = 0;
    for (int it = 0; it < 3000; it++) {
        struct vt_mesh *m = fx.m;
        vt_idx t = random_live_tet(m, &seed);
        int x = vt_op_swap_tet_in(w, t, SLAB_LO, SLAB_HI);
        if (x < 0) {
            outside++;
            assert_int_equal(gx.r.cache.tswapfail[t], fx.r.cache.tswapfail[t]);
        } else {
            assert_int_equal(x, vt_op_swap_tet(&fx.r, t));
            done += x;
            none += x == 0;
        }
        assert_int_equal(fx.m->nt_free, wm.nt_free);
        assert_twins(&fx, &gx);
    }
    print_message("in the slab: %d swaps, %d with none paying, %d beyond it\n", done,
                  none, outside);
    assert_true(done > 20 && none > 20 && outside > 20);
    assert_int_equal(w->n_swap, done);
    assert_int_equal(w->clock, fx.r.clock);
    /* hand the worker's free slots back, as a bulk sweep does */
    gx.m->free_head = wm.free_head;
    gx.m->free_tail = wm.free_tail;
    gx.m->nt_free = wm.nt_free;
    assert_valid(gx.m);
    assert_valid(fx.m);
    worker_twins_free(w, &fx, &gx);
}

static int cmp_pair(const void *x, const void *y)
{
    const vt_idx *a = x, *b = y;
    return a[0] != b[0] ? (a[0] > b[0]) - (a[0] < b[0]) : (a[1] > b[1]) - (a[1] < b[1]);
}

/* The edge list: on a mesh with dead tet slots (after collapses and
 * splits), the sorted distinct edges of the live tets, the same on 1, 2
 * and 3 threads. */
static void test_mesh_edges(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, varying_aniso, 6);
    struct vt_mesh *m = fx.m;
    uint64_t seed = 99;
    int64_t changed = 0;
    for (int it = 0; it < 400; it++) {
        vt_idx t = random_live_tet(m, &seed);
        vt_idx a = m->tv[4 * t], b = m->tv[4 * t + 1 + (int)(next_rand(&seed) % 3)];
        /* splits first, then collapses: slots die and stay dead */
        changed += it >= 200 ? vt_op_collapse(&fx.r, a, b) : vt_op_split(&fx.r, a, b);
        assert_int_equal(vt_remesh_sync(&fx.r), VT_OK);
    }
    assert_true(changed > 20);
    assert_true(m->nt_free > 0);
    /* brute force: every edge of every live tet, sorted, repeats dropped */
    vt_idx *all = malloc(12 * (size_t)m->nt * sizeof *all);
    assert_non_null(all);
    int64_t n = 0;
    for (vt_idx u = 0; u < m->nt; u++)
        if (vt_mesh_tet_live(m, u))
            for (int e = 0; e < 6; e++) {
                vt_idx x = m->tv[4 * u + E[e][0]], y = m->tv[4 * u + E[e][1]];
                all[2 * n] = x < y ? x : y;
                all[2 * n + 1] = x < y ? y : x;
                n++;
            }
    qsort(all, (size_t)n, 2 * sizeof *all, cmp_pair);
    int64_t k = 0;
    for (int64_t i = 0; i < n; i++)
        if (k == 0 || cmp_pair(&all[2 * i], &all[2 * (k - 1)]) != 0) {
            all[2 * k] = all[2 * i];
            all[2 * k + 1] = all[2 * i + 1];
            k++;
        }
    for (int th = 1; th <= 3; th++) {
        vt_idx *pairs;
        int64_t ne;
        assert_int_equal(vt_mesh_edges_threads(m, th, &pairs, &ne), VT_OK);
        assert_int_equal(ne, k);
        assert_memory_equal(pairs, all, 2 * (size_t)k * sizeof *all);
        free(pairs);
    }
    free(all);
    teardown_fx(&fx);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_split_classes),
        cmocka_unit_test(test_split_fan),
        cmocka_unit_test(test_collapse_rules),
        cmocka_unit_test(test_compact_keeps_flags),
        cmocka_unit_test(test_face_swap_and_edge_removal),
        cmocka_unit_test(test_boundary_flip),
        cmocka_unit_test(test_move),
        cmocka_unit_test(test_random_operations),
        cmocka_unit_test(test_swap_memo),
        cmocka_unit_test(test_slab_cuts),
        cmocka_unit_test(test_collapse_rewrite_matches_general),
        cmocka_unit_test(test_collapse_in_box),
        cmocka_unit_test(test_swap_in_box),
        cmocka_unit_test(test_mesh_edges),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
