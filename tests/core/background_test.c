/* The metric of a mesh resampled on a grid (vt_background_from_mesh, the
 * background of `voxtet adapt`): a metric and an intensity linear in x
 * are reproduced at every grid point (each point lies in some tet, where
 * linear interpolation is exact), on a jittered grid mesh with many thin
 * tets, and on one whose first columns are needles and plates thinner
 * than a grid cell; the grid is byte for byte the same on 1, 2 and 3 threads; a mesh
 * that does not fill its box is refused with the count of points missed.
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "background.h"

/* The linear metric and intensity at x. */
static void linear_metric(const double *x, double m[6], float *val)
{
    m[0] = 1 + x[0];
    m[1] = 0.1 * x[1];
    m[2] = 0.05 * x[2];
    m[3] = 2 + x[1] + 0.5 * x[0];
    m[4] = 0.2 * x[0];
    m[5] = 3 + x[2];
    *val = (float)(x[0] + 2 * x[1] - x[2]);
}

/* A 9 x 7 x 6 Kuhn grid of [0,2] x [0,1.5] x [0,1] with its interior
 * vertices moved by a deterministic jitter (a third of a cell), carrying
 * the linear metric. */
static struct vt_mesh *jittered_box(void)
{
    const double hi[3] = {2, 1.5, 1};
    const int n[3] = {9, 7, 6};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, hi, n), VT_OK);
    unsigned s = 12345;
    for (vt_idx v = 0; v < m->nv; v++) {
        double *x = &m->xyz[3 * v];
        for (int d = 0; d < 3; d++) {
            double h = hi[d] / (n[d] - 1);
            s = s * 1103515245u + 12345u;
            double u = (double)(s >> 8) / (double)(1u << 24) - 0.5;
            if (x[d] > 1e-12 && x[d] < hi[d] - 1e-12)
                x[d] += u * h / 3;
        }
        linear_metric(x, &m->met[6 * v], &m->val[v]);
    }
    return m;
}

/* The largest difference, over every grid point, between the resampled
 * metric and intensity and the linear ones at that point. */
static double worst_linear_error(const struct vt_background *bg)
{
    const struct vt_volume *vol = bg->vol;
    double worst = 0;
    for (int k = 0; k < vol->nz; k++)
        for (int j = 0; j < vol->ny; j++)
            for (int i = 0; i < vol->nx; i++) {
                double x[3] = {i * vol->spacing_mm[0], j * vol->spacing_mm[1],
                               k * vol->spacing_mm[2]},
                       want[6];
                float wv;
                linear_metric(x, want, &wv);
                size_t g = (size_t)i + (size_t)vol->nx * (j + (size_t)vol->ny * k);
                for (int c = 0; c < 6; c++)
                    worst = fmax(worst, fabs(bg->field->m[6 * g + c] - want[c]));
                worst = fmax(worst, fabs(vol->data[g] - wv));
            }
    print_message("worst difference %.2e\n", worst);
    return worst;
}

static void test_linear_exact(void **state)
{
    (void)state;
    struct vt_mesh *m = jittered_box();
    struct vt_background bg;
    assert_int_equal(vt_background_from_mesh(m, 41, 2, &bg, NULL), VT_OK);
    assert_int_equal(bg.vol->nx, 41);
    double worst = worst_linear_error(&bg);
    assert_true(worst < 1e-5); /* float storage of values up to 5 */
    vt_background_cleanup(&bg);
    vt_mesh_destroy(m);
}

/* A 6 x 6 x 4 Kuhn grid of the unit cube with x taken to x^6 and z to
 * z^3 (the vertex metric linear in the new positions): the first columns
 * of tets are needles and plates far thinner than a grid cell, crossing
 * many grid planes and rows that hold none of their points, the cases
 * where the row bounds of the resampling work hardest. */
static void test_needles_exact(void **state)
{
    (void)state;
    const double hi[3] = {1, 1, 1};
    const int n[3] = {6, 6, 4};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, hi, n), VT_OK);
    for (vt_idx v = 0; v < m->nv; v++) {
        double *x = &m->xyz[3 * v];
        x[0] = pow(x[0], 6);
        x[2] = pow(x[2], 3);
        linear_metric(x, &m->met[6 * v], &m->val[v]);
    }
    for (vt_idx t = 0; t < m->nt; t++) {
        const vt_idx *tv = &m->tv[4 * t];
        assert_true(vt_mesh_tet_valid_pts(&m->xyz[3 * tv[0]], &m->xyz[3 * tv[1]],
                                          &m->xyz[3 * tv[2]], &m->xyz[3 * tv[3]]));
    }
    struct vt_background bg;
    assert_int_equal(vt_background_from_mesh(m, 97, 2, &bg, NULL), VT_OK);
    double worst = worst_linear_error(&bg);
    assert_true(worst < 1e-5);
    vt_background_cleanup(&bg);
    vt_mesh_destroy(m);
}

static void test_threads_same_grid(void **state)
{
    (void)state;
    struct vt_mesh *m = jittered_box();
    struct vt_background b1, bn;
    assert_int_equal(vt_background_from_mesh(m, 57, 1, &b1, NULL), VT_OK);
    size_t np = (size_t)b1.vol->nx * b1.vol->ny * b1.vol->nz;
    for (int t = 2; t <= 3; t++) {
        assert_int_equal(vt_background_from_mesh(m, 57, t, &bn, NULL), VT_OK);
        assert_int_equal(bn.vol->nx * bn.vol->ny * bn.vol->nz, (int)np);
        assert_memory_equal(b1.field->m, bn.field->m, 6 * np * sizeof(float));
        assert_memory_equal(b1.vol->data, bn.vol->data, np * sizeof(float));
        vt_background_cleanup(&bn);
    }
    vt_background_cleanup(&b1);
    vt_mesh_destroy(m);
}

static void test_hole_refused(void **state)
{
    (void)state;
    struct vt_mesh *m = jittered_box();
    /* drop the tets of a corner: the box keeps its extent, points go
     * uncovered */
    for (vt_idx t = 0; t < m->nt; t++) {
        const vt_idx *tv = &m->tv[4 * t];
        bool corner = true;
        for (int k = 0; k < 4; k++)
            corner = corner && m->xyz[3 * tv[k]] < 0.3 && m->xyz[3 * tv[k] + 1] < 0.3;
        if (corner)
            m->tv[4 * t] = VT_NONE; /* dead to the resampling */
    }
    struct vt_background bg;
    struct vt_error err = {0};
    assert_int_equal(vt_background_from_mesh(m, 41, 2, &bg, &err), VT_EINVALIDMESH);
    assert_non_null(strstr(err.msg, "grid points of the box are in no tet"));
    assert_null(bg.field);
    vt_mesh_destroy(m);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_linear_exact),
        cmocka_unit_test(test_needles_exact),
        cmocka_unit_test(test_threads_same_grid),
        cmocka_unit_test(test_hole_refused),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
