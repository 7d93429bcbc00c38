/* Tests of the evaluation (DESIGN.md section 8) against analytic answers:
 * point-to-triangle distances in each Voronoi region and on degenerate
 * triangles, the bucket grid against brute force, volumes inside an
 * axis-aligned mask region of a Kuhn grid (also through a flipped affine and
 * a reader's shift), the threshold, the dual mesh of the sphere phantom
 * against an independent count of its Kuhn tets, the sphere mask against the
 * analytic sphere, and the Hausdorff distances of a unit cube's faces
 * against its inscribed sphere and against a mask whose voxel faces are the
 * cube's faces. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "eval.h"
#include "mesh.h"
#include "phantom.h"
#include "volume.h"

static void check_dist(const double p[3], const double a[3], const double b[3],
                       const double c[3], double want_d2, const double want_q[3])
{
    double q[3];
    double d2 = vt_point_triangle_dist2(p, a, b, c, q);
    assert_true(fabs(d2 - want_d2) < 1e-12);
    for (int d = 0; d < 3; d++)
        assert_true(fabs(q[d] - want_q[d]) < 1e-12);
}

static void test_point_triangle_regions(void **state)
{
    (void)state;
    const double a[3] = {0, 0, 0}, b[3] = {1, 0, 0}, c[3] = {0, 1, 0};
    /* face */
    check_dist((double[]){0.25, 0.25, 2}, a, b, c, 4, (double[]){0.25, 0.25, 0});
    check_dist((double[]){0.1, 0.2, -0.5}, a, b, c, 0.25, (double[]){0.1, 0.2, 0});
    /* vertices */
    check_dist((double[]){-1, -1, 0.5}, a, b, c, 2.25, a);
    check_dist((double[]){2, -1, 0}, a, b, c, 2, b);
    check_dist((double[]){-0.5, 3, 0}, a, b, c, 4.25, c);
    /* edges ab, bc (the hypotenuse), ca */
    check_dist((double[]){0.5, -2, 1}, a, b, c, 5, (double[]){0.5, 0, 0});
    check_dist((double[]){1, 1, 0}, a, b, c, 0.5, (double[]){0.5, 0.5, 0});
    check_dist((double[]){-3, 0.5, -4}, a, b, c, 25, (double[]){0, 0.5, 0});
    /* a point on the triangle */
    check_dist((double[]){0.3, 0.3, 0}, a, b, c, 0, (double[]){0.3, 0.3, 0});
    /* vertex order does not matter */
    check_dist((double[]){1, 1, 0}, c, a, b, 0.5, (double[]){0.5, 0.5, 0});
    /* degenerate: collinear, then all three coincident */
    const double e[3] = {2, 0, 0};
    check_dist((double[]){1.5, 1, 0}, a, b, e, 1, (double[]){1.5, 0, 0});
    check_dist((double[]){3, 0, 0}, a, e, b, 1, e);
    const double o[3] = {1, 1, 1};
    check_dist((double[]){1, 1, 3}, o, o, o, 4, o);
    /* two coincident vertices: the segment */
    check_dist((double[]){0.5, 2, 0}, a, a, b, 4, (double[]){0.5, 0, 0});
}

static uint64_t rng_next(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double urand(uint64_t *s)
{
    return (double)(rng_next(s) >> 11) * 0x1.0p-53;
}

/* Random triangles and points: the exact distance is at most the distance
 * to any point of a dense barycentric lattice on the triangle, and at
 * least that minimum minus the lattice's spacing. */
static void test_point_triangle_against_lattice(void **state)
{
    (void)state;
    uint64_t s = 7;
    const int k = 120;
    for (int it = 0; it < 60; it++) {
        double v[3][3], p[3];
        for (int i = 0; i < 3; i++)
            for (int d = 0; d < 3; d++)
                v[i][d] = 2 * urand(&s) - 1;
        for (int d = 0; d < 3; d++)
            p[d] = 4 * urand(&s) - 2;
        double d = sqrt(vt_point_triangle_dist2(p, v[0], v[1], v[2], NULL));
        double best = INFINITY, emax = 0;
        for (int i = 0; i < 3; i++) {
            double l = 0;
            for (int c = 0; c < 3; c++)
                l += (v[i][c] - v[(i + 1) % 3][c]) * (v[i][c] - v[(i + 1) % 3][c]);
            emax = fmax(emax, sqrt(l));
        }
        for (int i = 0; i <= k; i++)
            for (int j = 0; i + j <= k; j++) {
                double u = (double)i / k, w = (double)j / k, q2 = 0;
                for (int c = 0; c < 3; c++) {
                    double q =
                        v[0][c] + u * (v[1][c] - v[0][c]) + w * (v[2][c] - v[0][c]);
                    q2 += (p[c] - q) * (p[c] - q);
                }
                best = fmin(best, sqrt(q2));
            }
        assert_true(d <= best + 1e-12);
        assert_true(d >= best - emax / k);
    }
}

/* n small random triangles in [0, 3]^3. */
static struct vt_surface *random_surface(int n, uint64_t seed)
{
    struct vt_surface *sf = calloc(1, sizeof *sf);
    assert_non_null(sf);
    sf->tri = malloc((size_t)n * 9 * sizeof *sf->tri);
    assert_non_null(sf->tri);
    sf->ntri = sf->cap = n;
    for (int d = 0; d < 3; d++) {
        sf->lo[d] = INFINITY;
        sf->hi[d] = -INFINITY;
    }
    uint64_t s = seed;
    for (int t = 0; t < n; t++) {
        double c[3];
        for (int d = 0; d < 3; d++)
            c[d] = 3 * urand(&s);
        for (int i = 0; i < 3; i++)
            for (int d = 0; d < 3; d++) {
                double x = c[d] + 0.3 * (urand(&s) - 0.5);
                sf->tri[9 * t + 3 * i + d] = x;
                sf->lo[d] = fmin(sf->lo[d], x);
                sf->hi[d] = fmax(sf->hi[d], x);
            }
    }
    return sf;
}

/* The index returns exactly the brute-force minimum, for points inside the
 * grid, near it and far outside it. */
static void test_index_matches_brute_force(void **state)
{
    (void)state;
    struct vt_surface *sf = random_surface(400, 11);
    struct vt_tri_index *ix = NULL;
    assert_int_equal(vt_tri_index_create(&ix, sf, NULL), VT_OK);
    uint64_t s = 3;
    for (int q = 0; q < 600; q++) {
        double span = q < 400 ? 3.4 : 40;
        double p[3];
        for (int d = 0; d < 3; d++)
            p[d] = 1.5 + span * (urand(&s) - 0.5);
        double best = INFINITY;
        for (int64_t t = 0; t < sf->ntri; t++) {
            const double *tr = &sf->tri[9 * t];
            best = fmin(best, vt_point_triangle_dist2(p, tr, tr + 3, tr + 6, NULL));
        }
        int64_t which = -1;
        double d = vt_tri_index_nearest(ix, p, &which);
        assert_true(which >= 0 && which < sf->ntri);
        assert_true(d == sqrt(best));
    }
    vt_tri_index_destroy(ix);
    /* a single flat triangle: one-cell-thick grid */
    sf->ntri = 1;
    double *t = sf->tri;
    double flat[9] = {0, 0, 1, 1, 0, 1, 0, 1, 1};
    memcpy(t, flat, sizeof flat);
    sf->lo[0] = sf->lo[1] = 0;
    sf->lo[2] = sf->hi[2] = 1;
    sf->hi[0] = sf->hi[1] = 1;
    assert_int_equal(vt_tri_index_create(&ix, sf, NULL), VT_OK);
    assert_true(fabs(vt_tri_index_nearest(ix, (double[]){0.2, 0.2, -2}, NULL) - 3) <
                1e-12);
    assert_true(fabs(vt_tri_index_nearest(ix, (double[]){2, 0, 1}, NULL) - 1) < 1e-12);
    vt_tri_index_destroy(ix);
    vt_surface_destroy(sf);
    /* an empty surface has no index */
    struct vt_surface empty = {0};
    assert_int_equal(vt_tri_index_create(&ix, &empty, NULL), VT_EINVAL);
}

/* Kuhn grid of [0,2]^3 with 4 cells per axis (h = 0.5). */
static struct vt_mesh *box_grid(void)
{
    struct vt_mesh *m = NULL;
    double hi[3] = {2, 2, 2};
    int n[3] = {5, 5, 5};
    assert_int_equal(vt_mesh_grid(&m, hi, n), VT_OK);
    return m;
}

/* A mask on the mesh's vertex grid whose label-1 voxels are those with
 * all indices <= 2, i.e. the vertices of [0,1]^3; tets with all four
 * vertices inside are exactly the 8 cells of [0,1]^3: volume 1, 48 tets. */
static void test_inside_axis_aligned_mask(void **state)
{
    (void)state;
    struct vt_mesh *m = box_grid();
    struct vt_volume *v = NULL;
    assert_int_equal(vt_volume_create(&v, 5, 5, 5, (double[]){0.5, 0.5, 0.5}), VT_OK);
    for (int k = 0; k <= 2; k++)
        for (int j = 0; j <= 2; j++)
            for (int i = 0; i <= 2; i++)
                v->data[i + 5 * (j + 5 * k)] = 1;
    v->data[4 + 5 * (4 + 5 * 4)] = 2; /* another label, ignored */
    struct vt_region reg;
    double zero[3] = {0, 0, 0};
    assert_int_equal(vt_region_set_mask(&reg, v, 1, zero, NULL), VT_OK);
    int64_t n = 0;
    assert_true(fabs(vt_eval_inside_volume(m, &reg, &n) - 1.0) < 1e-12);
    assert_int_equal(n, 48);
    assert_true(fabs(vt_region_volume(&reg) - 27 * 0.125) < 1e-12);
    /* label < 0: any non-zero voxel; the extra voxel adds no tet */
    reg.label = -1;
    assert_true(fabs(vt_region_volume(&reg) - 28 * 0.125) < 1e-12);
    assert_true(fabs(vt_eval_inside_volume(m, &reg, &n) - 1.0) < 1e-12);

    /* the same mask in scanner coordinates x = 2 - 0.5 i (flipped axis) and
     * y, z offset by 10 and 20, for a mesh the reader shifted by (0,10,20):
     * the region is now [1,2] x [0,1] x [0,1] of the mesh */
    double aff[3][4] = {{-0.5, 0, 0, 2}, {0, 0.5, 0, 10}, {0, 0, 0.5, 20}};
    memcpy(v->affine, aff, sizeof aff);
    assert_int_equal(vt_region_set_mask(&reg, v, 1, (double[]){0, 10, 20}, NULL), VT_OK);
    uint8_t *keep = malloc((size_t)m->nt);
    assert_non_null(keep);
    assert_true(fabs(vt_eval_inside_mark(m, &reg, keep, &n) - 1.0) < 1e-12);
    assert_int_equal(n, 48);
    for (vt_idx t = 0; t < m->nt; t++) {
        double cx = 0;
        for (int k = 0; k < 4; k++)
            cx += m->xyz[3 * m->tv[4 * t + k]] / 4;
        bool want = cx > 1;
        for (int k = 0; k < 4 && want; k++)
            want = m->xyz[3 * m->tv[4 * t + k] + 1] <= 1 &&
                   m->xyz[3 * m->tv[4 * t + k] + 2] <= 1;
        assert_int_equal(keep[t], want);
    }
    /* a singular affine is refused */
    memset(v->affine, 0, sizeof v->affine);
    assert_int_equal(vt_region_set_mask(&reg, v, 1, zero, NULL), VT_EINVAL);
    free(keep);
    vt_volume_destroy(v);
    vt_mesh_destroy(m);
}

/* Intensity = x on [0,2]^3, threshold 0.5 of the max: tets with all
 * vertices at x >= 1, half the box. */
static void test_threshold_half_box(void **state)
{
    (void)state;
    struct vt_mesh *m = box_grid();
    for (vt_idx v = 0; v < m->nv; v++)
        m->val[v] = (float)m->xyz[3 * v];
    uint8_t *keep = malloc((size_t)m->nt);
    assert_non_null(keep);
    int64_t n = 0;
    assert_true(fabs(vt_eval_threshold(m, 0.5, keep, &n) - 4.0) < 1e-12);
    assert_int_equal(n, 6 * 32);
    vt_idx sum = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        sum += keep[t];
    assert_int_equal(sum, 6 * 32);
    free(keep);
    vt_mesh_destroy(m);
}

/* The dual mesh of the 100^3 sphere phantom (vertices at the voxel centres,
 * Kuhn split).  Independent value: the 6 Kuhn tets of every cell counted
 * from the phantom's exact index-space test, without the mesh. */
static void test_dual_sphere_inside(void **state)
{
    (void)state;
    const int n = 100;
    struct vt_mesh *m = NULL;
    double hi[3] = {3, 3, 3};
    assert_int_equal(vt_mesh_grid(&m, hi, (int[]){n, n, n}), VT_OK);
    struct vt_region reg = {.is_sphere = true, .c = {1.5, 1.5, 1.5}, .r = 1};
    int64_t cnt = 0;
    double vol = vt_eval_inside_volume(m, &reg, &cnt);
    vt_mesh_destroy(m);

    /* in index units the sphere is sum (i - 49.5)^2 <= 33^2; doubled to
     * stay in integers: sum (2i - 99)^2 <= 66^2 */
    static const int perm[6][3] = {{0, 1, 2}, {0, 2, 1}, {1, 0, 2},
                                   {1, 2, 0}, {2, 0, 1}, {2, 1, 0}};
    int64_t ref = 0;
    for (int k = 0; k + 1 < n; k++)
        for (int j = 0; j + 1 < n; j++)
            for (int i = 0; i + 1 < n; i++) {
                for (int q = 0; q < 6; q++) {
                    int c[3] = {i, j, k};
                    bool in = true;
                    for (int s = 0; s <= 3 && in; s++) {
                        if (s > 0)
                            c[perm[q][s - 1]]++;
                        int64_t r2 = 0;
                        for (int d = 0; d < 3; d++)
                            r2 += (int64_t)(2 * c[d] - (n - 1)) * (2 * c[d] - (n - 1));
                        in = r2 <= 66 * 66;
                    }
                    ref += in;
                }
            }
    double h = 3.0 / (n - 1), vref = (double)ref * h * h * h / 6;
    assert_int_equal(cnt, ref);
    assert_true(fabs(vol - vref) < 1e-9);
    /* the paper's dual-mesh value, for the 6-tet Kuhn split */
    assert_true(fabs(vol - 3.9839) < 0.002);
}

/* The 100^3 sphere phantom used as a mask: voxel count x voxel volume
 * against 4 pi / 3, and its staircase surface against the sphere. */
static void test_sphere_mask_vs_analytic(void **state)
{
    (void)state;
    struct vt_phantom_sphere_params sp;
    vt_phantom_sphere_defaults(&sp);
    struct vt_volume *v = NULL;
    assert_int_equal(vt_phantom_sphere(&v, &sp, NULL), VT_OK);
    struct vt_region mask;
    assert_int_equal(vt_region_set_mask(&mask, v, 1, (double[]){0, 0, 0}, NULL), VT_OK);
    double ratio = vt_region_volume(&mask) / (4.0 / 3.0 * M_PI);
    assert_true(fabs(ratio - 1) < 0.005);

    struct vt_surface *sf = NULL;
    assert_int_equal(vt_surface_from_mask(&sf, &mask, NULL), VT_OK);
    double h = 3.0 / 99, vdiag = h * sqrt(3.0);
    /* a staircase's area tends to 1.5 times the sphere's (mean |n|_1) */
    double area = vt_surface_area(sf) / (4 * M_PI);
    assert_true(area > 1.4 && area < 1.6);
    struct vt_region sph = {.is_sphere = true, .c = {1.5, 1.5, 1.5}, .r = 1};
    struct vt_hausdorff_opts o = {20000, 1};
    struct vt_hausdorff hd;
    assert_int_equal(vt_eval_hausdorff_surface(sf, &sph, &o, &hd, NULL), VT_OK);
    assert_true(hd.symmetric.max < vdiag);
    assert_true(hd.ref_to_mesh.mean < 0.5 * h && hd.mesh_to_ref.mean < 0.5 * h);
    assert_true(hd.ref_to_mesh.mean > 0.01 * h);
    assert_true(fabs(hd.diagonal - 2 * sqrt(3.0)) < 1e-12);
    assert_int_equal(hd.ref_to_mesh.samples, 20000);
    assert_int_equal(hd.symmetric.samples, 40000);
    vt_surface_destroy(sf);
    vt_volume_destroy(v);
}

/* The kept tets of [0,1]^3 inside the [0,2]^3 grid: their surface is the
 * unit cube's (48 triangles, area 6).  Against the inscribed sphere
 * (centre 0.5, r 0.5): mesh->ref max is the corner's sqrt(3)/2 - 1/2,
 * ref->mesh max is reached towards the corners, 1/2 - 1/(2 sqrt 3); the
 * means are quadratures done here. */
static void test_hausdorff_cube_faces(void **state)
{
    (void)state;
    struct vt_mesh *m = box_grid();
    uint8_t *keep = calloc((size_t)m->nt, 1);
    assert_non_null(keep);
    for (vt_idx t = 0; t < m->nt; t++) {
        bool in = true;
        for (int k = 0; k < 4; k++)
            for (int d = 0; d < 3; d++)
                in = in && m->xyz[3 * m->tv[4 * t + k] + d] <= 1;
        keep[t] = in;
    }
    struct vt_surface *sf = NULL;
    assert_int_equal(vt_surface_from_tets(&sf, m, keep, NULL), VT_OK);
    assert_int_equal(sf->ntri, 48);
    assert_true(fabs(vt_surface_area(sf) - 6) < 1e-12);

    struct vt_region sph = {.is_sphere = true, .c = {0.5, 0.5, 0.5}, .r = 0.5};
    struct vt_hausdorff_opts o = {20000, 5};
    struct vt_hausdorff hd;
    assert_int_equal(vt_eval_hausdorff(m, keep, &sph, &o, &hd, NULL), VT_OK);
    double m2r_max = sqrt(3.0) / 2 - 0.5, r2m_max = 0.5 - 0.5 / sqrt(3.0);
    assert_true(fabs(hd.mesh_to_ref.max - m2r_max) < 1e-12);
    assert_true(hd.ref_to_mesh.max <= r2m_max + 1e-12);
    assert_true(hd.ref_to_mesh.max > r2m_max - 2e-3);
    assert_true(fabs(hd.symmetric.max - m2r_max) < 1e-12);
    assert_true(fabs(hd.diagonal - sqrt(3.0)) < 1e-12);
    assert_int_equal(hd.mesh_triangles, 48);

    /* mean over a face of the cube: sqrt(x^2 + y^2 + 1/4) - 1/2 over
     * [-1/2, 1/2]^2, midpoint rule */
    const int q = 600;
    double fm = 0;
    for (int i = 0; i < q; i++)
        for (int j = 0; j < q; j++) {
            double x = (i + 0.5) / q - 0.5, y = (j + 0.5) / q - 0.5;
            fm += sqrt(x * x + y * y + 0.25) - 0.5;
        }
    fm /= (double)q * q;
    /* mean over the sphere of 1/2 - max_d |u_d| / 2, z = cos(theta) uniform */
    double sm = 0;
    for (int i = 0; i < q; i++)
        for (int j = 0; j < q; j++) {
            double z = -1 + 2 * (i + 0.5) / q, phi = 2 * M_PI * (j + 0.5) / q;
            double rr = sqrt(1 - z * z);
            double u = fmax(fabs(z), fmax(fabs(rr * cos(phi)), fabs(rr * sin(phi))));
            sm += 0.5 - 0.5 * u;
        }
    sm /= (double)q * q;
    /* random samples on the cube: standard error about 0.05 / sqrt(20000) */
    assert_true(fabs(hd.mesh_to_ref.mean - fm) < 2e-3);
    /* the Fibonacci lattice is equal-area: a quadrature itself */
    assert_true(fabs(hd.ref_to_mesh.mean - sm) < 1e-3);
    assert_true(fabs(hd.symmetric.mean -
                     (hd.ref_to_mesh.mean + hd.mesh_to_ref.mean) / 2) < 1e-12);

    /* a mask whose voxel faces are the cube's faces: voxels of 0.25 with
     * image-frame centres at i/4, the mesh shifted by 1/8: voxels 1..4 */
    struct vt_volume *v = NULL;
    assert_int_equal(vt_volume_create(&v, 8, 8, 8, (double[]){0.25, 0.25, 0.25}), VT_OK);
    for (int k = 1; k <= 4; k++)
        for (int j = 1; j <= 4; j++)
            for (int i = 1; i <= 4; i++)
                v->data[i + 8 * (j + 8 * k)] = 3;
    struct vt_region mask;
    assert_int_equal(
        vt_region_set_mask(&mask, v, 3, (double[]){0.125, 0.125, 0.125}, NULL), VT_OK);
    struct vt_surface *ms = NULL;
    assert_int_equal(vt_surface_from_mask(&ms, &mask, NULL), VT_OK);
    assert_int_equal(ms->ntri, 6 * 16 * 2);
    assert_true(fabs(vt_surface_area(ms) - 6) < 1e-12);
    for (int d = 0; d < 3; d++)
        assert_true(fabs(ms->lo[d]) < 1e-12 && fabs(ms->hi[d] - 1) < 1e-12);
    assert_int_equal(vt_eval_hausdorff(m, keep, &mask, &o, &hd, NULL), VT_OK);
    assert_true(hd.symmetric.max < 1e-12 && hd.symmetric.mean < 1e-12);
    assert_true(fabs(hd.diagonal - sqrt(3.0)) < 1e-12);
    assert_int_equal(hd.ref_triangles, 192);
    /* a label absent from the mask has no surface to measure against */
    mask.label = 7;
    assert_int_equal(vt_eval_hausdorff(m, keep, &mask, &o, &hd, NULL), VT_EINVAL);

    /* errors: empty region, no samples, sphere has no mask surface */
    memset(keep, 0, (size_t)m->nt);
    assert_int_equal(vt_eval_hausdorff(m, keep, &sph, &o, &hd, NULL), VT_EINVAL);
    o.samples = 0;
    assert_int_equal(vt_eval_hausdorff_surface(sf, &sph, &o, &hd, NULL), VT_EINVAL);
    assert_int_equal(vt_surface_from_mask(&ms, &sph, NULL), VT_EINVAL);
    vt_surface_destroy(ms);
    vt_volume_destroy(v);
    vt_surface_destroy(sf);
    free(keep);
    vt_mesh_destroy(m);
}

/* Every tet kept: the surface is the box's boundary. */
static void test_surface_of_whole_box(void **state)
{
    (void)state;
    struct vt_mesh *m = box_grid();
    uint8_t *keep = malloc((size_t)m->nt);
    assert_non_null(keep);
    memset(keep, 1, (size_t)m->nt);
    struct vt_surface *sf = NULL;
    assert_int_equal(vt_surface_from_tets(&sf, m, keep, NULL), VT_OK);
    assert_int_equal(sf->ntri, 6 * 16 * 2);
    assert_true(fabs(vt_surface_area(sf) - 24) < 1e-12);
    for (int d = 0; d < 3; d++)
        assert_true(sf->lo[d] == 0 && sf->hi[d] == 2);
    vt_surface_destroy(sf);
    vt_surface_destroy(NULL);
    vt_tri_index_destroy(NULL);
    free(keep);
    vt_mesh_destroy(m);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_point_triangle_regions),
        cmocka_unit_test(test_point_triangle_against_lattice),
        cmocka_unit_test(test_index_matches_brute_force),
        cmocka_unit_test(test_inside_axis_aligned_mask),
        cmocka_unit_test(test_threshold_half_box),
        cmocka_unit_test(test_dual_sphere_inside),
        cmocka_unit_test(test_sphere_mask_vs_analytic),
        cmocka_unit_test(test_hausdorff_cube_faces),
        cmocka_unit_test(test_surface_of_whole_box),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
