/* Tests of the cavity replacement (cavity.h), the one place where the
 * topology changes, on hand-built configurations of a small grid of the
 * box [0,3]^3: a 2-3 replacement written out by hand, refused mismatches
 * that leave the mesh as it was, and the collapse path against the general
 * one; vt_mesh_check() and the total volume after each. */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "cavity.h"
#include "remesh.h"
#include "remesh_fixture.h"

/* The mesh's topology, to tell that a refused replacement changed
 * nothing. */
struct snapshot {
    vt_idx nt, nt_free, free_head;
    vt_idx *tv, *tadj, *v2t;
};

static void snap(const struct vt_mesh *m, struct snapshot *s)
{
    s->nt = m->nt;
    s->nt_free = m->nt_free;
    s->free_head = m->free_head;
    s->tv = malloc(4 * (size_t)m->nt * sizeof *s->tv);
    s->tadj = malloc(4 * (size_t)m->nt * sizeof *s->tadj);
    s->v2t = malloc((size_t)m->nv * sizeof *s->v2t);
    assert_non_null(s->tv);
    assert_non_null(s->tadj);
    assert_non_null(s->v2t);
    memcpy(s->tv, m->tv, 4 * (size_t)m->nt * sizeof *s->tv);
    memcpy(s->tadj, m->tadj, 4 * (size_t)m->nt * sizeof *s->tadj);
    memcpy(s->v2t, m->v2t, (size_t)m->nv * sizeof *s->v2t);
}

static void assert_unchanged(const struct vt_mesh *m, struct snapshot *s)
{
    assert_int_equal(m->nt, s->nt);
    assert_int_equal(m->nt_free, s->nt_free);
    assert_int_equal(m->free_head, s->free_head);
    assert_memory_equal(m->tv, s->tv, 4 * (size_t)m->nt * sizeof *s->tv);
    assert_memory_equal(m->tadj, s->tadj, 4 * (size_t)m->nt * sizeof *s->tadj);
    assert_memory_equal(m->v2t, s->v2t, (size_t)m->nv * sizeof *s->v2t);
    free(s->tv);
    free(s->tadj);
    free(s->v2t);
}

/* A metric of edge length 5 mm, so that the 1.5 mm edges of the grid are
 * short and collapse. */
static void coarse(const double x[3], double m[6])
{
    (void)x;
    m[0] = m[3] = m[5] = 0.04;
    m[1] = m[2] = m[4] = 0.0;
}

/* The 3-grid (8 cubes, one interior vertex c = vid(3,1,1,1)) with c moved
 * off the grid planes, so the faces around it are in general position. */
static void setup_offset_centre(struct fixture *fx)
{
    setup_with(fx, coarse, 3);
    double *c = &fx->m->xyz[3 * vid(3, 1, 1, 1)];
    c[0] = 1.6, c[1] = 1.35, c[2] = 1.45;
    vt_remesh_sample_vertex(&fx->r, vid(3, 1, 1, 1));
    assert_int_equal(vt_remesh_refresh_qualities(&fx->r), VT_OK);
    assert_valid(fx->m);
}

/* Finds an interior face (t, f) whose two tets (p q r d) and (q p r e)
 * have a valid 2-3 replacement: the three tets around edge de, each
 * positively oriented.  Writes the old tets and the new ones. */
static bool find_23(const struct vt_mesh *m, vt_idx old[2], vt_idx tv[12], vt_idx *d,
                    vt_idx *e)
{
    for (vt_idx t = 0; t < m->nt; t++)
        for (int f = 0; f < 4; f++) {
            vt_idx o = m->tadj[4 * t + f];
            if (o == VT_NONE || o / 4 < t)
                continue;
            const vt_idx *a = &m->tv[4 * t];
            vt_idx ring[3] = {a[VT_FACE[f][0]], a[VT_FACE[f][1]], a[VT_FACE[f][2]]};
            vt_idx apex = a[f], other = m->tv[4 * (o / 4) + o % 4];
            /* the ring and the two apexes: tets (ring[i], ring[i+1], apex,
             * other) in both orientations, whichever is positive */
            vt_idx cand[12];
            bool ok = true;
            for (int i = 0; i < 3 && ok; i++) {
                vt_idx x = ring[i], y = ring[(i + 1) % 3];
                vt_idx *c = &cand[4 * i];
                c[0] = x, c[1] = y, c[2] = apex, c[3] = other;
                if (vt_tet_volume_pts(&m->xyz[3 * x], &m->xyz[3 * y], &m->xyz[3 * apex],
                                      &m->xyz[3 * other]) < 0)
                    c[0] = y, c[1] = x;
                ok = vt_mesh_tet_valid_pts(&m->xyz[3 * c[0]], &m->xyz[3 * c[1]],
                                           &m->xyz[3 * c[2]], &m->xyz[3 * c[3]]);
            }
            if (!ok)
                continue;
            old[0] = t;
            old[1] = o / 4;
            memcpy(tv, cand, sizeof cand);
            *d = apex;
            *e = other;
            return true;
        }
    return false;
}

/* Two tets sharing a face become the three around the edge joining their
 * apexes: one more live tet, a new edge with a shell of 3, the box filled
 * exactly, v2t still pointing at live tets holding each vertex, the
 * quality cache equal to a fresh evaluation.  The 3-2 replacement of that
 * shell by the two first tets then restores their count and removes the
 * edge. */
static void test_two_three(void **state)
{
    (void)state;
    struct fixture fx;
    setup_offset_centre(&fx);
    struct vt_mesh *m = fx.m;
    vt_idx old[2], tv[12], d, e;
    assert_true(find_23(m, old, tv, &d, &e));
    vt_idx two[8];
    memcpy(two, &m->tv[4 * old[0]], 4 * sizeof *two);
    memcpy(two + 4, &m->tv[4 * old[1]], 4 * sizeof *two);
    vt_idx nt0 = vt_mesh_nt_live(m);
    assert_int_equal(shell_size(m, d, e), 0);
    assert_int_equal(vt_cavity_apply(&fx.r, old, 2, tv, 3, NULL), VT_OK);
    assert_valid(m);
    assert_int_equal(vt_mesh_nt_live(m), nt0 + 1);
    assert_int_equal(shell_size(m, d, e), 3);
    for (vt_idx v = 0; v < m->nv; v++) {
        vt_idx t = m->v2t[v];
        assert_true(vt_mesh_tet_live(m, t));
        const vt_idx *w = &m->tv[4 * t];
        assert_true(w[0] == v || w[1] == v || w[2] == v || w[3] == v);
    }
    for (vt_idx t = 0; t < m->nt; t++)
        if (vt_mesh_tet_live(m, t))
            assert_true(vt_remesh_tet_q(&fx.r, t) == vt_remesh_tet_quality(m, t));
    /* and back */
    vt_idx *sh = NULL;
    int cap = 0;
    bool open;
    assert_int_equal(vt_mesh_shell(m, d, e, &sh, &cap, &open), 3);
    assert_false(open);
    assert_int_equal(vt_cavity_apply(&fx.r, sh, 3, two, 2, NULL), VT_OK);
    free(sh);
    assert_valid(m);
    assert_int_equal(vt_mesh_nt_live(m), nt0);
    assert_int_equal(shell_size(m, d, e), 0);
    teardown_fx(&fx);
}

/* Replacements of the same two tets that do not close up are refused and
 * change nothing: two of the three tets (a hole), the three with one apex
 * swapped for a far vertex (faces unmatched, one outside twice), the two
 * tets and one of the three (a face in three tets). */
static void test_refused_mismatch(void **state)
{
    (void)state;
    struct fixture fx;
    setup_offset_centre(&fx);
    struct vt_mesh *m = fx.m;
    vt_idx old[2], tv[12], d, e;
    assert_true(find_23(m, old, tv, &d, &e));
    struct snapshot s;
    snap(m, &s);
    vt_idx nt0 = vt_mesh_nt_live(m);
    assert_int_equal(vt_cavity_apply(&fx.r, old, 2, tv, 2, NULL), VT_EINVALIDMESH);
    vt_idx far[12];
    memcpy(far, tv, sizeof far);
    vt_idx corner =
        vid(3, 2, 2, 2) == d || vid(3, 2, 2, 2) == e ? vid(3, 0, 0, 0) : vid(3, 2, 2, 2);
    for (int k = 0; k < 4; k++)
        if (far[k] == e)
            far[k] = corner;
    assert_int_equal(vt_cavity_apply(&fx.r, old, 2, far, 3, NULL), VT_EINVALIDMESH);
    vt_idx extra[12];
    memcpy(extra, &m->tv[4 * old[0]], 4 * sizeof *extra);
    memcpy(extra + 4, &m->tv[4 * old[1]], 4 * sizeof *extra);
    memcpy(extra + 8, tv, 4 * sizeof *extra);
    assert_int_equal(vt_cavity_apply(&fx.r, old, 2, extra, 3, NULL), VT_EINVALIDMESH);
    assert_unchanged(m, &s);
    assert_int_equal(vt_mesh_nt_live(m), nt0);
    assert_valid(m);
    teardown_fx(&fx);
}

/* A collapse through vt_cavity_apply_collapse (the adjacency read off the
 * old one) leaves exactly what the general face-matching rewrite leaves,
 * slots and free list included: every edge of the interior vertex c in
 * turn, on twin meshes, until one collapses (one must). */
static void test_collapse_path_equals_general(void **state)
{
    (void)state;
    struct fixture fx, gx;
    setup_offset_centre(&fx);
    setup_offset_centre(&gx);
    gx.r.test.collapse_general = true;
    struct vt_mesh *m = fx.m, *g = gx.m;
    vt_idx c = vid(3, 1, 1, 1);
    int done = 0;
    for (vt_idx b = 0; b < m->nv && !done; b++) {
        if (b == c || shell_size(m, c, b) == 0)
            continue;
        bool x = vt_op_collapse(&fx.r, c, b), y = vt_op_collapse(&gx.r, c, b);
        assert_int_equal(x, y);
        done += x;
    }
    assert_int_equal(done, 1);
    assert_true(m->vflag[c] & VT_VDEAD);
    assert_valid(m);
    assert_valid(g);
    assert_same_topology(m, g);
    teardown_fx(&fx);
    teardown_fx(&gx);
}

/* vt_cavity_apply refuses every replacement that does not close up against
 * the rest of the mesh, and leaves the mesh as it was. */
static void test_cavity_refusals(void **state)
{
    (void)state;
    struct fixture fx;
    setup_with(&fx, identity, 4);
    struct vt_mesh *m = fx.m;
    struct vt_remesh *r = &fx.r;
    vt_idx v = vid(4, 1, 1, 1);
    int n = vt_remesh_ball(r, v);
    assert_true(n >= 4);
    vt_idx old[64], tv[4 * 64];
    memcpy(old, r->scratch.ball, (size_t)n * sizeof *old);
    for (int i = 0; i < n; i++)
        memcpy(&tv[4 * i], &m->tv[4 * old[i]], 4 * sizeof *tv);
    vt_idx nt0 = vt_mesh_nt_live(m);
    size_t tvbytes = 4 * sizeof(vt_idx) * (size_t)m->nt;
    vt_idx *before = malloc(tvbytes);
    memcpy(before, m->tv, tvbytes);
    /* nothing in place of a tet: its outer faces are unmatched */
    assert_int_equal(vt_cavity_apply(r, old, 1, tv, 0, NULL), VT_EINVALIDMESH);
    /* the same tet twice: each face in three tets */
    vt_idx twice[8];
    memcpy(twice, tv, 4 * sizeof *tv);
    memcpy(twice + 4, tv, 4 * sizeof *tv);
    assert_int_equal(vt_cavity_apply(r, old, 1, twice, 2, NULL), VT_EINVALIDMESH);
    /* the ball without one of its tets: a hole inside the box */
    assert_int_equal(vt_cavity_apply(r, old, n, tv, n - 1, NULL), VT_EINVALIDMESH);
    /* one tet of the ball replaced by a tet reaching a far vertex */
    vt_idx far[4 * 64];
    memcpy(far, tv, (size_t)(4 * n) * sizeof *far);
    for (int k = 0; k < 4; k++)
        if (far[k] == v)
            far[k] = vid(4, 3, 3, 3);
    assert_int_equal(vt_cavity_apply(r, old, n, far, n, NULL), VT_EINVALIDMESH);
    assert_int_equal(vt_mesh_nt_live(m), nt0);
    assert_memory_equal(before, m->tv, tvbytes);
    assert_valid(m);
    /* the ball replaced by itself closes up exactly */
    assert_int_equal(vt_cavity_apply(r, old, n, tv, n, NULL), VT_OK);
    assert_int_equal(vt_mesh_nt_live(m), nt0);
    assert_valid(m);
    free(before);
    teardown_fx(&fx);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_two_three),
        cmocka_unit_test(test_refused_mismatch),
        cmocka_unit_test(test_cavity_refusals),
        cmocka_unit_test(test_collapse_path_equals_general),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
