/* Tests of the mesh container: grid construction, adjacency, traversal,
 * compaction and the invariant checker (which must catch each violation). */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "mesh.h"

static struct vt_mesh *grid(int n)
{
    double hi[3] = {3, 3, 3};
    int nn[3] = {n, n, n};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, hi, nn), VT_OK);
    return m;
}

static void test_grid_counts_volume(void **state)
{
    (void)state;
    struct vt_mesh *m = grid(4);
    struct vt_error err = {0};
    assert_int_equal(m->nv, 64);
    assert_int_equal(vt_mesh_nt_live(m), 6 * 27);
    assert_int_equal(vt_mesh_check(m, &err), VT_OK);
    assert_true(fabs(vt_mesh_volume(m) - 27.0) < 1e-12);
    /* Kuhn tets of a cube of edge 1 have volume 1/6 each. */
    for (vt_idx t = 0; t < m->nt; t++)
        assert_true(fabs(vt_mesh_tet_volume(m, t) - 1.0 / 6.0) < 1e-12);
    /* classes: 8 corners, 12*2 edge vertices, 6*4 face vertices, 8 interior */
    int cls[4] = {0};
    for (vt_idx v = 0; v < m->nv; v++)
        cls[vt_mesh_vclass(m, v)]++;
    assert_int_equal(cls[VT_CORNER], 8);
    assert_int_equal(cls[VT_BOXEDGE], 24);
    assert_int_equal(cls[VT_BOXFACE], 24);
    assert_int_equal(cls[VT_INTERIOR], 8);
    /* boundary faces: 6 faces x 9 squares x 2 triangles */
    int nbf = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        for (int f = 0; f < 4; f++)
            nbf += m->tadj[4 * t + f] == VT_NONE;
    assert_int_equal(nbf, 108);
    vt_mesh_destroy(m);
}

/* The grid writes its adjacency from a table of the Kuhn tets' neighbours:
 * it must be what matching the faces of the same tets gives, v2t included,
 * on a grid with a different count along each axis, and the same on any
 * number of threads. */
static void test_grid_adjacency_matches_faces(void **state)
{
    (void)state;
    double hi[3] = {2, 3, 4};
    int nn[3] = {3, 4, 6};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, hi, nn), VT_OK);
    size_t n = 4 * (size_t)m->nt;
    vt_idx *adj = malloc(n * sizeof *adj), *v2t = malloc((size_t)m->nv * sizeof *v2t);
    assert_non_null(adj);
    assert_non_null(v2t);
    memcpy(adj, m->tadj, n * sizeof *adj);
    memcpy(v2t, m->v2t, (size_t)m->nv * sizeof *v2t);
    assert_int_equal(vt_mesh_build_adjacency(m, NULL), VT_OK);
    int interior = 0;
    for (size_t i = 0; i < n; i++) {
        assert_int_equal(adj[i], m->tadj[i]);
        interior += adj[i] != VT_NONE;
    }
    for (vt_idx v = 0; v < m->nv; v++)
        assert_int_equal(v2t[v], m->v2t[v]);
    /* 2 x 3 x 5 cells of 6 tets; the box has 2 (2*3 + 2*5 + 3*5) squares,
     * two boundary triangles each */
    assert_int_equal(m->nt, 180);
    assert_int_equal((int)n - interior, 4 * (6 + 10 + 15));
    struct vt_error err = {0};
    assert_int_equal(vt_mesh_check(m, &err), VT_OK);
    /* written layer by layer on three threads: the same grid */
    struct vt_mesh *g = NULL;
    assert_int_equal(vt_mesh_grid_threads(&g, hi, nn, 3), VT_OK);
    assert_int_equal(g->nv, m->nv);
    assert_int_equal(g->nt, m->nt);
    assert_memory_equal(g->xyz, m->xyz, 3 * (size_t)m->nv * sizeof *m->xyz);
    assert_memory_equal(g->met, m->met, 6 * (size_t)m->nv * sizeof *m->met);
    assert_memory_equal(g->vbnd, m->vbnd, (size_t)m->nv);
    assert_memory_equal(g->v2t, v2t, (size_t)m->nv * sizeof *v2t);
    assert_memory_equal(g->tv, m->tv, n * sizeof *m->tv);
    assert_memory_equal(g->tadj, adj, n * sizeof *adj);
    vt_mesh_destroy(g);
    free(adj);
    free(v2t);
    vt_mesh_destroy(m);
}

static void test_ball_and_shell(void **state)
{
    (void)state;
    struct vt_mesh *m = grid(4);
    vt_idx *buf = NULL;
    int cap = 0;
    /* interior vertex (1,1,1): in the Kuhn split every vertex has 24 tets */
    vt_idx v = 1 + 4 * (1 + 4 * 1);
    int n = vt_mesh_ball(m, v, &buf, &cap);
    assert_int_equal(n, 24);
    double vol = 0;
    for (int i = 0; i < n; i++) {
        vt_idx t = buf[i];
        int has = 0;
        for (int k = 0; k < 4; k++)
            has |= m->tv[4 * t + k] == v;
        assert_true(has);
        vol += vt_mesh_tet_volume(m, t);
    }
    assert_true(fabs(vol - 4.0) < 1e-12); /* 24 / 6 */
    /* corner 0 lies in 1 tet of its cell (the Kuhn split has the diagonal
     * through corner 000, so all 6 tets of cell 0 contain it) */
    assert_int_equal(vt_mesh_ball(m, 0, &buf, &cap), 6);

    /* shell of an interior diagonal edge (1,1,1)-(2,2,2): 6 tets, closed */
    bool open = true;
    vt_idx w = 2 + 4 * (2 + 4 * 2);
    n = vt_mesh_shell(m, v, w, &buf, &cap, &open);
    assert_int_equal(n, 6);
    assert_false(open);
    for (int i = 0; i < n; i++) {
        /* consecutive tets share a face */
        vt_idx t = buf[i], u = buf[(i + 1) % n];
        int shared = 0;
        for (int f = 0; f < 4; f++)
            shared |= m->tadj[4 * t + f] != VT_NONE && m->tadj[4 * t + f] / 4 == u;
        assert_true(shared);
    }
    /* a box-edge edge (0,0,0)-(1,0,0) lies in a fan, open */
    n = vt_mesh_shell(m, 0, 1, &buf, &cap, &open);
    assert_true(n >= 1);
    assert_true(open);
    for (int i = 0; i + 1 < n; i++) {
        vt_idx t = buf[i], u = buf[i + 1];
        int shared = 0;
        for (int f = 0; f < 4; f++)
            shared |= m->tadj[4 * t + f] != VT_NONE && m->tadj[4 * t + f] / 4 == u;
        assert_true(shared);
    }
    /* an open interior-face edge: (1,1,0)-(2,2,0) on the z=0 face */
    n = vt_mesh_shell(m, 1 + 4 * 1, 2 + 4 * 2, &buf, &cap, &open);
    assert_int_equal(n, 2);
    assert_true(open);
    /* not an edge */
    assert_int_equal(vt_mesh_shell(m, 0, 63, &buf, &cap, &open), 0);
    free(buf);
    vt_mesh_destroy(m);
}

static void test_check_catches(void **state)
{
    (void)state;
    struct vt_error err = {0};
    struct vt_mesh *m = grid(3);
    /* inverted tet */
    vt_idx t0 = m->tv[0];
    m->tv[0] = m->tv[1];
    m->tv[1] = t0;
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    assert_non_null(strstr(err.msg, "volume"));
    m->tv[1] = m->tv[0];
    m->tv[0] = t0;
    assert_int_equal(vt_mesh_check(m, &err), VT_OK);
    /* vertex pushed off its plane */
    m->xyz[0] = 0.01;
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    m->xyz[0] = 0.0;
    /* broken adjacency symmetry */
    vt_idx a = m->tadj[4 * 5 + 0];
    if (a == VT_NONE)
        a = m->tadj[4 * 5 + 1];
    vt_idx save = m->tadj[a];
    m->tadj[a] = VT_NONE;
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    m->tadj[a] = save;
    /* a hole: removing a tet breaks the volume and leaves faces off-plane */
    vt_idx tv[4];
    memcpy(tv, &m->tv[4 * 20], sizeof tv);
    vt_mesh_free_tet(m, 20);
    assert_int_equal(vt_mesh_build_adjacency(m, &err), VT_OK);
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    assert_null(strstr(err.msg, "free list"));
    /* a free list whose tail or count is not what the mesh says */
    assert_int_equal(m->free_head, 20);
    assert_int_equal(m->free_tail, 20);
    m->free_tail = 21;
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    assert_non_null(strstr(err.msg, "free list"));
    m->free_tail = 20;
    m->nt_free = 2;
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    assert_non_null(strstr(err.msg, "free list"));
    m->nt_free = 1;
    vt_idx t;
    assert_int_equal(vt_mesh_add_tet(m, tv, &t), VT_OK);
    assert_int_equal(m->free_tail, VT_NONE);
    assert_int_equal(t, 20); /* the free slot is reused */
    assert_int_equal(vt_mesh_build_adjacency(m, &err), VT_OK);
    assert_int_equal(vt_mesh_check(m, &err), VT_OK);
    vt_mesh_destroy(m);
}

/* A clone is the same mesh, free list and dead vertices included, and
 * independent of the original. */
static void test_clone(void **state)
{
    (void)state;
    struct vt_mesh *m = grid(3), *c = NULL;
    double p[3] = {1.2, 1.3, 1.4};
    vt_idx v;
    assert_int_equal(vt_mesh_add_vertex(m, p, NULL, 7.0f, &v), VT_OK);
    m->vflag[v] |= VT_VDEAD;
    vt_mesh_free_tet(m, 5);
    vt_mesh_free_tet(m, 2);
    assert_int_equal(vt_mesh_clone(m, &c), VT_OK);
    assert_int_equal(c->nv, m->nv);
    assert_int_equal(c->nt, m->nt);
    assert_int_equal(c->nt_free, 2);
    assert_int_equal(vt_mesh_nt_live(c), vt_mesh_nt_live(m));
    assert_memory_equal(c->box_hi, m->box_hi, sizeof m->box_hi);
    assert_memory_equal(c->xyz, m->xyz, 3 * sizeof(double) * (size_t)m->nv);
    assert_memory_equal(c->met, m->met, 6 * sizeof(double) * (size_t)m->nv);
    assert_memory_equal(c->val, m->val, sizeof(float) * (size_t)m->nv);
    assert_memory_equal(c->vflag, m->vflag, (size_t)m->nv);
    assert_memory_equal(c->vbnd, m->vbnd, (size_t)m->nv);
    assert_memory_equal(c->v2t, m->v2t, sizeof(vt_idx) * (size_t)m->nv);
    assert_memory_equal(c->tv, m->tv, 4 * sizeof(vt_idx) * (size_t)m->nt);
    assert_memory_equal(c->tadj, m->tadj, 4 * sizeof(vt_idx) * (size_t)m->nt);
    /* both reuse the same free slots, on their own */
    vt_idx tv[4] = {0, 1, 3, 9}, a, b;
    assert_int_equal(vt_mesh_add_tet(c, tv, &a), VT_OK);
    assert_int_equal(c->nt_free, 1);
    assert_int_equal(m->nt_free, 2);
    assert_int_equal(vt_mesh_add_tet(m, tv, &b), VT_OK);
    assert_int_equal(a, b);
    c->xyz[0] = 99;
    assert_true(m->xyz[0] != 99);
    vt_mesh_destroy(c);
    vt_mesh_destroy(m);
}

static void test_compact(void **state)
{
    (void)state;
    struct vt_error err = {0};
    struct vt_mesh *m = grid(3);
    double p[3] = {1.2, 1.3, 1.4};
    vt_idx v, *vmap = NULL, *tmap = NULL;
    assert_int_equal(vt_mesh_add_vertex(m, p, NULL, 7.0f, &v), VT_OK);
    assert_int_equal(vt_mesh_vclass(m, v), VT_INTERIOR);
    m->vflag[v] |= VT_VDEAD;
    vt_idx tv[4];
    memcpy(tv, &m->tv[4 * 3], sizeof tv);
    vt_mesh_free_tet(m, 3);
    vt_idx t;
    assert_int_equal(vt_mesh_add_vertex(m, p, NULL, 0.0f, &t), VT_OK); /* dummy */
    m->vflag[t] |= VT_VDEAD;
    assert_int_equal(vt_mesh_add_tet(m, tv, &t), VT_OK);
    vt_idx tv0[4];
    memcpy(tv0, &m->tv[0], sizeof tv0);
    vt_mesh_free_tet(m, 0);
    vt_idx nt_before = vt_mesh_nt_live(m);
    assert_int_equal(vt_mesh_compact(m, &vmap, &tmap), VT_OK);
    assert_int_equal(m->nv, 27);
    assert_int_equal(m->nt, nt_before);
    assert_int_equal(vmap[v], VT_NONE);
    assert_int_equal(tmap[0], VT_NONE);
    assert_int_equal(tmap[1], 0);
    assert_int_equal(vt_mesh_build_adjacency(m, &err), VT_OK);
    /* one tet is missing: the check must fail until it is back */
    assert_int_equal(vt_mesh_check(m, &err), VT_EINVALIDMESH);
    /* the grid vertices come first, so compaction kept their ids */
    for (int i = 0; i < 4; i++)
        assert_int_equal(vmap[tv0[i]], tv0[i]);
    assert_int_equal(vt_mesh_add_tet(m, tv0, &t), VT_OK);
    assert_int_equal(vt_mesh_build_adjacency(m, &err), VT_OK);
    assert_int_equal(vt_mesh_check(m, &err), VT_OK);
    assert_true(fabs(vt_mesh_volume(m) - 27.0) < 1e-12);
    free(vmap);
    free(tmap);
    vt_mesh_destroy(m);
}

/* The squared longest edge, all six compared. */
static double longest_squared(double p[4][3])
{
    double l2 = 0;
    for (int i = 0; i < 4; i++)
        for (int j = i + 1; j < 4; j++) {
            double d2 = 0;
            for (int k = 0; k < 3; k++)
                d2 += (p[i][k] - p[j][k]) * (p[i][k] - p[j][k]);
            if (d2 > l2)
                l2 = d2;
        }
    return l2;
}

/* Validity by its definition: a positive volume above VT_VOLUME_RTOL
 * times the cube of the longest edge. */
static bool valid_by_definition(double p[4][3])
{
    double vol = vt_tet_volume_pts(p[0], p[1], p[2], p[3]), l2 = longest_squared(p);
    return vol > 0 && vol > VT_VOLUME_RTOL * l2 * sqrt(l2);
}

static double uniform(uint64_t *s)
{
    *s = *s * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(*s >> 11) / 9007199254740992.0;
}

/* vt_mesh_tet_valid_pts() accepts most tets from a bound on the longest
 * edge; it must still answer as the definition does, whichever vertex the
 * long edges avoid, on random tets and on slivers flattened to within a
 * factor 2 of the threshold either way. */
static void test_valid_matches_definition(void **state)
{
    (void)state;
    uint64_t s = 7;
    int near_valid = 0, near_invalid = 0;
    for (int it = 0; it < 200000; it++) {
        double p[4][3];
        for (int k = 0; k < 4; k++)
            for (int d = 0; d < 3; d++)
                p[k][d] = 2 * uniform(&s) - 1;
        if (it % 2) {
            /* p3 onto the plane of the others, then off it by the height
             * that gives f times the threshold volume, f in [1/2, 2) */
            double u[3], v[3], n[3];
            for (int d = 0; d < 3; d++)
                u[d] = p[1][d] - p[0][d], v[d] = p[2][d] - p[0][d];
            n[0] = u[1] * v[2] - u[2] * v[1];
            n[1] = u[2] * v[0] - u[0] * v[2];
            n[2] = u[0] * v[1] - u[1] * v[0];
            double nn = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
            if (nn < 1e-3)
                continue;
            double h = 0;
            for (int d = 0; d < 3; d++)
                h += (p[3][d] - p[0][d]) * n[d] / nn;
            for (int d = 0; d < 3; d++)
                p[3][d] -= h * n[d] / nn;
            double l2 = longest_squared(p);
            double f = 0.5 + 1.5 * uniform(&s);
            double target = 6 * f * VT_VOLUME_RTOL * l2 * sqrt(l2) / nn;
            for (int d = 0; d < 3; d++)
                p[3][d] += target * n[d] / nn;
            bool ok = valid_by_definition(p);
            near_valid += ok;
            near_invalid += !ok;
        }
        assert_int_equal(vt_mesh_tet_valid_pts(p[0], p[1], p[2], p[3]),
                         valid_by_definition(p));
    }
    /* the slivers land on both sides of the threshold */
    assert_true(near_valid > 10000);
    assert_true(near_invalid > 10000);
}

/* vt_mesh_edges_around() must give exactly the edges of vt_mesh_edges()
 * with an end in the set, in the same order, on any thread count: for
 * sets from empty to every vertex, drawn at random. */
static void test_edges_around(void **state)
{
    (void)state;
    struct vt_mesh *m = grid(7);
    vt_idx *all = NULL;
    int64_t ne_all = 0;
    assert_int_equal(vt_mesh_edges(m, &all, &ne_all), VT_OK);
    vt_idx *verts = malloc((size_t)m->nv * sizeof *verts),
           *want = malloc((size_t)2 * ne_all * sizeof *want);
    uint8_t *in = malloc((size_t)m->nv);
    assert_non_null(verts);
    assert_non_null(want);
    assert_non_null(in);
    uint64_t seed = 7;
    const double share[] = {0, 0.003, 0.05, 0.3, 0.7, 1};
    for (size_t s = 0; s < sizeof share / sizeof *share; s++) {
        int64_t n = 0;
        for (vt_idx v = 0; v < m->nv; v++) {
            in[v] = uniform(&seed) < share[s];
            if (in[v])
                verts[n++] = v;
        }
        int64_t nw = 0;
        for (int64_t i = 0; i < ne_all; i++)
            if (in[all[2 * i]] || in[all[2 * i + 1]]) {
                want[2 * nw] = all[2 * i];
                want[2 * nw + 1] = all[2 * i + 1];
                nw++;
            }
        for (int threads = 1; threads <= 3; threads++) {
            vt_idx *got = NULL;
            int64_t ng = -1;
            assert_int_equal(vt_mesh_edges_around(m, verts, n, threads, &got, &ng),
                             VT_OK);
            assert_int_equal(ng, nw);
            if (nw)
                assert_memory_equal(got, want, (size_t)2 * nw * sizeof *got);
            free(got);
        }
        if (share[s] == 1)
            assert_int_equal(nw, ne_all);
    }
    free(in);
    free(want);
    free(verts);
    free(all);
    vt_mesh_destroy(m);
}

static void test_errors(void **state)
{
    (void)state;
    struct vt_mesh *m = NULL;
    double hi[3] = {1, 1, 1};
    int n1[3] = {1, 2, 2};
    assert_int_equal(vt_mesh_grid(&m, hi, n1), VT_EINVAL);
    double bad[3] = {1, 0, 1};
    int n2[3] = {2, 2, 2};
    assert_int_equal(vt_mesh_grid(&m, bad, n2), VT_EINVAL);
    int huge[3] = {5000, 5000, 5000};
    assert_int_equal(vt_mesh_grid(&m, hi, huge), VT_ETOOLARGE);
    vt_mesh_destroy(NULL);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_grid_counts_volume),
        cmocka_unit_test(test_grid_adjacency_matches_faces),
        cmocka_unit_test(test_ball_and_shell),
        cmocka_unit_test(test_check_catches),
        cmocka_unit_test(test_compact),
        cmocka_unit_test(test_clone),
        cmocka_unit_test(test_valid_matches_definition),
        cmocka_unit_test(test_edges_around),
        cmocka_unit_test(test_errors),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
