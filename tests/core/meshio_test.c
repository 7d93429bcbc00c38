/* Tests of the mesh files: each writer read back by our readers, bit for
 * bit; the image-to-scanner transform of points and metric checked through
 * metric edge lengths; every error of the Medit reader on hand-written
 * inputs; the atomic write leaving no temporary behind on failure.
 *
 * When VOXTET_MESHIO_OUT names a directory, the fixture is also written
 * there (mesh.vtu, mesh.msh, mesh.mesh + mesh.sol, the transformed
 * mesh_xf.vtu / mesh_xf.msh) with expected.json holding the values they
 * must contain, for tests/cli/formats.sh to check with meshio and gmsh.
 */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "meshio.h"

/* Dyadic box and spacing (1, 1.5, 2.25 mm) so that every coordinate, and
 * every coordinate plus the test translation, is exact in binary. */
static const double HI[3] = {2.0, 3.0, 4.5};

/* Transform of the scanner-coordinate tests: a rotation by 90 degrees about
 * z, a reflection of z (det < 0, as in many NIfTI qforms), anisotropic
 * scaling and a translation. */
static const double XF[3][4] = {{0, -2, 0, 10}, {0.5, 0, 0, -5}, {0, 0, -1.25, 3}};

/* Known fields: every metric component distinct and off-diagonal terms
 * nonzero, so that any component-order mistake changes the values. */
static void fixture_metric(vt_idx v, double m[6])
{
    m[0] = 4.0 + 0.25 * v;   /* xx */
    m[1] = 0.5 + 0.01 * v;   /* xy */
    m[2] = -0.3 - 0.002 * v; /* xz */
    m[3] = 9.0 + 0.1 * v;    /* yy */
    m[4] = 0.2 + 0.001 * v;  /* yz */
    m[5] = 16.5 + 0.3 * v;   /* zz */
}

static float fixture_val(vt_idx v)
{
    return 100.0f + 0.1f * (float)v;
}

static double fixture_quality(vt_idx t)
{
    return 0.5 + 0.01 * t;
}

static double fixture_nonconf(vt_idx t)
{
    return 1.0 / (1.0 + t);
}

struct fix {
    struct vt_mesh *m;
    double *quality, *nonconf;
    char dir[64];
};

static struct vt_mesh *fixture_mesh(void)
{
    int n[3] = {3, 3, 3};
    struct vt_mesh *m = NULL;
    assert_int_equal(vt_mesh_grid(&m, HI, n), VT_OK);
    assert_int_equal(m->nv, 27);
    assert_int_equal(m->nt, 48);
    for (vt_idx v = 0; v < m->nv; v++) {
        fixture_metric(v, &m->met[6 * v]);
        m->val[v] = fixture_val(v);
    }
    return m;
}

static int setup(void **state)
{
    struct fix *f = calloc(1, sizeof *f);
    assert_non_null(f);
    f->m = fixture_mesh();
    f->quality = malloc(f->m->nt * sizeof *f->quality);
    f->nonconf = malloc(f->m->nt * sizeof *f->nonconf);
    for (vt_idx t = 0; t < f->m->nt; t++) {
        f->quality[t] = fixture_quality(t);
        f->nonconf[t] = fixture_nonconf(t);
    }
    strcpy(f->dir, "/tmp/meshio_test.XXXXXX");
    assert_non_null(mkdtemp(f->dir));
    *state = f;
    return 0;
}

/* Removes dir and what it holds (files and empty subdirectories). */
static void rm_dir(const char *dir)
{
    DIR *d = opendir(dir);
    if (!d)
        return;
    struct dirent *e;
    char p[512];
    while ((e = readdir(d))) {
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
            continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        if (unlink(p) != 0)
            rmdir(p);
    }
    closedir(d);
    rmdir(dir);
}

static int teardown(void **state)
{
    struct fix *f = *state;
    rm_dir(f->dir);
    vt_mesh_destroy(f->m);
    free(f->quality);
    free(f->nonconf);
    free(f);
    return 0;
}

static void path_in(const struct fix *f, const char *name, char *out, size_t n)
{
    snprintf(out, n, "%s/%s", f->dir, name);
}

/* Number of directory entries whose name contains s. */
static int count_entries(const char *dir, const char *s)
{
    DIR *d = opendir(dir);
    assert_non_null(d);
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)))
        n += strstr(e->d_name, s) != NULL;
    closedir(d);
    return n;
}

static void write_text(const char *path, const char *text)
{
    FILE *fp = fopen(path, "wb");
    assert_non_null(fp);
    assert_int_equal(fwrite(text, 1, strlen(text), fp), strlen(text));
    assert_int_equal(fclose(fp), 0);
}

static char *read_text(const char *path)
{
    FILE *fp = fopen(path, "rb");
    assert_non_null(fp);
    fseek(fp, 0, SEEK_END);
    long n = ftell(fp);
    fseek(fp, 0, SEEK_SET);
    char *s = malloc((size_t)n + 1);
    assert_int_equal(fread(s, 1, (size_t)n, fp), (size_t)n);
    s[n] = '\0';
    fclose(fp);
    return s;
}

/* A read-back mesh equals the fixture: same counts, coordinates, tets and
 * (when the format carries them) metric and intensity, bit for bit. */
static void assert_same_mesh(const struct vt_mesh *a, const struct vt_mesh *b,
                             int has_met, int has_val)
{
    assert_int_equal(b->nv, a->nv);
    assert_int_equal(b->nt, a->nt);
    for (int d = 0; d < 3; d++)
        assert_true(b->box_hi[d] == a->box_hi[d]);
    assert_memory_equal(b->xyz, a->xyz, 3 * (size_t)a->nv * sizeof(double));
    assert_memory_equal(b->tv, a->tv, 4 * (size_t)a->nt * sizeof(vt_idx));
    assert_memory_equal(b->vbnd, a->vbnd, (size_t)a->nv);
    if (has_met)
        assert_memory_equal(b->met, a->met, 6 * (size_t)a->nv * sizeof(double));
    if (has_val)
        assert_memory_equal(b->val, a->val, (size_t)a->nv * sizeof(float));
    struct vt_error err = {0};
    assert_int_equal(vt_mesh_check(b, &err), VT_OK);
}

static void test_medit_roundtrip(void **state)
{
    struct fix *f = *state;
    char p[256], sol[256];
    struct vt_error err = {0};
    path_in(f, "a.mesh", p, sizeof p);
    path_in(f, "a.sol", sol, sizeof sol);
    assert_int_equal(vt_meshio_write(p, f->m, NULL, f->quality, f->nonconf, &err), VT_OK);
    struct vt_mesh *r = NULL;
    double shift[3] = {-1, -1, -1};
    assert_int_equal(vt_meshio_read_medit(p, sol, &r, shift, &err), VT_OK);
    assert_same_mesh(f->m, r, 1, 0);
    for (int d = 0; d < 3; d++)
        assert_true(shift[d] == 0.0);
    vt_mesh_destroy(r);
    /* 6 box faces x 4 squares x 2 triangles, references 1..6 by plane, and
     * the sol in Medit order m11 m12 m22 m13 m23 m33 (vertex 0 first). */
    char *text = read_text(p);
    assert_non_null(strstr(text, "\nTriangles\n48\n"));
    free(text);
    text = read_text(sol);
    assert_non_null(strstr(
        text, "SolAtVertices\n27\n1 3\n4 0.5 9 -0.29999999999999999 0.20000000000000001 "
              "16.5\n"));
    free(text);
    /* The dispatching reader finds the .sol beside the .mesh. */
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_OK);
    assert_same_mesh(f->m, r, 1, 0);
    vt_mesh_destroy(r);
    assert_int_equal(count_entries(f->dir, ".tmp."), 0);
    /* Adjacency never built (all VT_NONE): interior faces would pass for
     * boundary ones, so no Triangles are written at all. */
    struct vt_mesh *m = fixture_mesh();
    for (size_t k = 0; k < 4 * (size_t)m->nt; k++)
        m->tadj[k] = VT_NONE;
    assert_int_equal(vt_meshio_write(p, m, NULL, NULL, NULL, &err), VT_OK);
    text = read_text(p);
    assert_null(strstr(text, "Triangles"));
    assert_non_null(strstr(text, "Tetrahedra\n48\n"));
    free(text);
    vt_mesh_destroy(m);
}

static void test_msh_roundtrip(void **state)
{
    struct fix *f = *state;
    char p[256];
    struct vt_error err = {0};
    path_in(f, "a.msh", p, sizeof p);
    assert_int_equal(vt_meshio_write(p, f->m, NULL, f->quality, f->nonconf, &err), VT_OK);
    struct vt_mesh *r = NULL;
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_OK);
    assert_same_mesh(f->m, r, 1, 1);
    vt_mesh_destroy(r);
    char *text = read_text(p);
    assert_non_null(strstr(text, "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n"));
    assert_non_null(strstr(text, "$Nodes\n1 27 1 27\n3 1 0 27\n1\n2\n"));
    assert_non_null(strstr(text, "$Elements\n1 48 1 48\n3 1 4 48\n1 "));
    assert_non_null(
        strstr(text, "\"quality\"\n1\n0\n3\n0\n1\n48\n1 0.5\n2 0.51000000000000001\n"));
    assert_non_null(strstr(text, "\"nonconformity\"\n1\n0\n3\n0\n1\n48\n1 1\n2 0.5\n"));
    free(text);
}

static void test_vtu_roundtrip(void **state)
{
    struct fix *f = *state;
    char p[256];
    struct vt_error err = {0};
    path_in(f, "a.vtu", p, sizeof p);
    assert_int_equal(vt_meshio_write(p, f->m, NULL, f->quality, f->nonconf, &err), VT_OK);
    struct vt_mesh *r = NULL;
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_OK);
    assert_same_mesh(f->m, r, 1, 1);
    vt_mesh_destroy(r);
    /* Size: header + 8 blocks of 8-byte counts + payload. */
    struct stat sb;
    assert_int_equal(stat(p, &sb), 0);
    long payload = 27 * (4 + 72 + 24) + 48 * (8 + 8 + 32 + 8 + 1) + 8 * 8;
    assert_true(sb.st_size > payload && sb.st_size < payload + 2000);
    assert_int_equal(sb.st_mode & 0777, 0644);
    /* The data holds the arrays in the reverse of the header's order, so
     * the types come first (48 bytes of VTK_TETRA, 10) and the intensities
     * last; little endian whatever the host: the block counts, 48 and
     * 27 * 4 = 108, and the first intensity 100.0f = 0x42c80000. */
    char *text = read_text(p);
    const unsigned char *u = (const unsigned char *)strstr(text, "   _") + 4;
    const unsigned char want[12] = {48, 0, 0, 0, 0, 0, 0, 0, 10, 10, 10, 10};
    assert_memory_equal(u, want, sizeof want);
    static const char tail[] = "\n  </AppendedData>\n</VTKFile>\n";
    assert_memory_equal(text + sb.st_size - (sizeof tail - 1), tail, sizeof tail - 1);
    const unsigned char *end =
        (const unsigned char *)text + sb.st_size - (sizeof tail - 1);
    const unsigned char last[12] = {108, 0, 0, 0, 0, 0, 0, 0, 0x00, 0x00, 0xc8, 0x42};
    assert_memory_equal(end - 27 * 4 - 8, last, sizeof last);
    free(text);
}

/* Written in scanner coordinates and read back: positions are A p + b
 * (minus the inferred shift) and every edge has the same metric length
 * e^T M e in both frames. */
static void check_transformed(const struct vt_mesh *m, const struct vt_mesh *r,
                              const double shift[3], int has_met)
{
    assert_int_equal(r->nv, m->nv);
    assert_int_equal(r->nt, m->nt);
    for (vt_idx v = 0; v < m->nv; v++) {
        const double *p = &m->xyz[3 * v];
        for (int i = 0; i < 3; i++) {
            double q = XF[i][0] * p[0] + XF[i][1] * p[1] + XF[i][2] * p[2] + XF[i][3];
            assert_true(fabs(r->xyz[3 * v + i] + shift[i] - q) <= 1e-12);
        }
    }
    if (!has_met)
        return;
    for (vt_idx t = 0; t < m->nt; t++)
        for (int i = 0; i < 4; i++)
            for (int j = i + 1; j < 4; j++) {
                vt_idx a = m->tv[4 * t + i], b = m->tv[4 * t + j];
                double e[3], e2[3];
                for (int d = 0; d < 3; d++) {
                    e[d] = m->xyz[3 * b + d] - m->xyz[3 * a + d];
                    e2[d] = r->xyz[3 * b + d] - r->xyz[3 * a + d];
                }
                const double *M = &m->met[6 * a], *M2 = &r->met[6 * a];
                double l = 0, l2 = 0;
                const int ix[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
                for (int x = 0; x < 3; x++)
                    for (int y = 0; y < 3; y++) {
                        l += e[x] * M[ix[x][y]] * e[y];
                        l2 += e2[x] * M2[ix[x][y]] * e2[y];
                    }
                assert_true(l > 0);
                assert_true(fabs(l2 - l) <= 1e-12 * l);
            }
}

static void test_transform(void **state)
{
    struct fix *f = *state;
    const char *names[3] = {"x.msh", "x.vtu", "x.mesh"};
    for (int k = 0; k < 3; k++) {
        char p[256];
        struct vt_error err = {0};
        path_in(f, names[k], p, sizeof p);
        assert_int_equal(vt_meshio_write(p, f->m, XF, NULL, NULL, &err), VT_OK);
        struct vt_mesh *r = NULL;
        double shift[3];
        assert_int_equal(vt_meshio_read(p, &r, shift, &err), VT_OK);
        /* lo of the transformed box: x' = -2y + 10 >= 4, y' = x/2 - 5 >= -5,
         * z' = 3 - 1.25 z >= -2.625. */
        assert_true(shift[0] == 4.0 && shift[1] == -5.0 && shift[2] == -2.625);
        assert_true(r->box_hi[0] == 6.0 && r->box_hi[1] == 1.0 && r->box_hi[2] == 5.625);
        check_transformed(f->m, r, shift, 1);
        vt_mesh_destroy(r);
    }
    /* The reflection is undone in the file: tet 1 is written (a b d c). */
    char p0[256], want[96];
    path_in(f, "x.msh", p0, sizeof p0);
    const vt_idx *q = f->m->tv;
    snprintf(want, sizeof want, "3 1 4 48\n1 %d %d %d %d\n", q[0] + 1, q[1] + 1, q[3] + 1,
             q[2] + 1);
    char *text = read_text(p0);
    assert_non_null(strstr(text, want));
    free(text);
    /* A translation only: shift is the translation and the coordinates come
     * back exactly (the values are dyadic). */
    const double tr[3][4] = {{1, 0, 0, 10}, {0, 1, 0, -5}, {0, 0, 1, 3}};
    char p[256];
    struct vt_error err = {0};
    path_in(f, "t.mesh", p, sizeof p);
    assert_int_equal(vt_meshio_write(p, f->m, tr, NULL, NULL, &err), VT_OK);
    struct vt_mesh *r = NULL;
    double shift[3];
    assert_int_equal(vt_meshio_read(p, &r, shift, &err), VT_OK);
    assert_true(shift[0] == 10 && shift[1] == -5 && shift[2] == 3);
    assert_same_mesh(f->m, r, 1, 0);
    vt_mesh_destroy(r);
}

static void test_write_refuses(void **state)
{
    struct fix *f = *state;
    char p[256];
    struct vt_error err = {0};
    path_in(f, "r.msh", p, sizeof p);
    const double sing[3][4] = {{1, 0, 0, 0}, {2, 0, 0, 0}, {0, 0, 1, 0}};
    assert_int_equal(vt_meshio_write(p, f->m, sing, NULL, NULL, &err), VT_EINVAL);
    assert_non_null(strstr(err.msg, "singular"));
    path_in(f, "r.stl", p, sizeof p);
    assert_int_equal(vt_meshio_write(p, f->m, NULL, NULL, NULL, &err), VT_EINVAL);
    assert_non_null(strstr(err.msg, ".stl"));

    struct vt_mesh *m = fixture_mesh();
    m->vflag[5] |= VT_VDEAD;
    const char *ext[3] = {"d.vtu", "d.msh", "d.mesh"};
    for (int k = 0; k < 3; k++) {
        path_in(f, ext[k], p, sizeof p);
        assert_int_equal(vt_meshio_write(p, m, NULL, NULL, NULL, &err), VT_EINVAL);
        assert_non_null(strstr(err.msg, "vertex 5 is dead"));
    }
    m->vflag[5] = 0;
    vt_mesh_free_tet(m, 7);
    for (int k = 0; k < 3; k++) {
        path_in(f, ext[k], p, sizeof p);
        assert_int_equal(vt_meshio_write(p, m, NULL, NULL, NULL, &err), VT_EINVAL);
        assert_non_null(strstr(err.msg, "free tet"));
    }
    vt_mesh_destroy(m);
    assert_int_equal(count_entries(f->dir, "d."), 0);
}

/* The formats that store the per-tet quality are those that say so: each
 * is written with the arrays, and the array's name is in the file exactly
 * when vt_meshio_writes_cell_data() holds. */
static void test_cell_data_formats(void **state)
{
    struct fix *f = *state;
    struct vt_error err = {0};
    const char *name[4] = {"c.vtu", "c.msh", "c.mesh", "C.MSH"};
    const bool stores[4] = {true, true, false, true};
    for (int k = 0; k < 4; k++) {
        char p[256];
        path_in(f, name[k], p, sizeof p);
        assert_int_equal(vt_meshio_writes_cell_data(p), stores[k]);
        assert_int_equal(vt_meshio_write(p, f->m, NULL, f->quality, f->nonconf, &err),
                         VT_OK);
        FILE *in = fopen(p, "rb");
        assert_non_null(in);
        static char buf[1 << 20];
        size_t n = fread(buf, 1, sizeof buf - 1, in);
        fclose(in);
        buf[n] = '\0';
        bool found = false;
        for (size_t i = 0; i + 7 <= n && !found; i++)
            found = !memcmp(buf + i, "quality", 7);
        assert_int_equal(found, stores[k]);
    }
    assert_false(vt_meshio_writes_cell_data("x.stl"));
    assert_false(vt_meshio_writes_cell_data("noextension"));
}

static void test_write_failures_clean(void **state)
{
    struct fix *f = *state;
    struct vt_error err = {0};
    const char *ext[3] = {"vtu", "msh", "mesh"};
    for (int k = 0; k < 3; k++) {
        char p[256];
        /* the directory does not exist: mkstemp fails */
        snprintf(p, sizeof p, "%s/missing/out.%s", f->dir, ext[k]);
        assert_int_equal(vt_meshio_write(p, f->m, NULL, NULL, NULL, &err), VT_EIO);
        assert_non_null(strstr(err.msg, p));
        assert_non_null(strstr(err.msg, "No such file or directory"));
        /* the target is a directory: everything is written, the rename
         * fails, and the temporary must be gone */
        snprintf(p, sizeof p, "%s/busy.%s", f->dir, ext[k]);
        assert_int_equal(mkdir(p, 0755), 0);
        assert_int_equal(vt_meshio_write(p, f->m, NULL, f->quality, NULL, &err), VT_EIO);
        assert_non_null(strstr(err.msg, p));
        assert_non_null(strstr(err.msg, "rename"));
        assert_int_equal(count_entries(f->dir, ".tmp."), 0);
        assert_int_equal(rmdir(p), 0);
    }
    /* neither half of a Medit pair is left when the .mesh cannot be placed */
    assert_int_equal(count_entries(f->dir, "busy.sol"), 0);
    /* a read-only directory (root ignores permissions, so only as a user) */
    if (geteuid() != 0) {
        char d[256], p[300];
        path_in(f, "ro", d, sizeof d);
        assert_int_equal(mkdir(d, 0555), 0);
        snprintf(p, sizeof p, "%s/out.vtu", d);
        assert_int_equal(vt_meshio_write(p, f->m, NULL, NULL, NULL, &err), VT_EIO);
        assert_non_null(strstr(err.msg, "Permission denied"));
        assert_int_equal(count_entries(d, "out"), 0);
        rmdir(d);
    }
}

static void test_overwrite(void **state)
{
    struct fix *f = *state;
    char p[256];
    struct vt_error err = {0};
    path_in(f, "o.msh", p, sizeof p);
    write_text(p, "old content, longer than nothing\n");
    assert_int_equal(vt_meshio_write(p, f->m, NULL, NULL, NULL, &err), VT_OK);
    struct vt_mesh *r = NULL;
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_OK);
    assert_same_mesh(f->m, r, 1, 1);
    vt_mesh_destroy(r);
    assert_int_equal(count_entries(f->dir, ".tmp."), 0);
}

/* Hand-written Medit file: comments, keyword case, sections we skip, an
 * origin away from 0 and a negatively oriented tet. */
static void test_medit_lenient(void **state)
{
    struct fix *f = *state;
    char p[256], s[256];
    struct vt_error err = {0};
    path_in(f, "h.mesh", p, sizeof p);
    path_in(f, "h.sol", s, sizeof s);
    write_text(p, "# written by hand\nMeshVersionFormatted 1\n dimension\n 3\n"
                  "RequiredVertices 2 1 2\n"
                  "VERTICES # four\n4\n5 5 5 0\n7 5 5 3\n5 7 5 0 # comment\n5 5 7 0\n"
                  "Edges 1\n1 2 0\nCorners\n2\n1 2\nRidges 1 1\n"
                  "Triangles\n1\n1 2 3 4\n"
                  "tetrahedra\n1\n1 3 2 4 7\n"
                  "Identifier \"a name\" End\n");
    write_text(s, "MeshVersionFormatted 2\nDimension 3\nSolAtVertices\n4\n1 1\n"
                  "0.5\n0.25 1e-1\n2.0\nEnd\n");
    struct vt_mesh *r = NULL;
    double shift[3];
    assert_int_equal(vt_meshio_read_medit(p, s, &r, shift, &err), VT_OK);
    assert_int_equal(r->nv, 4);
    assert_int_equal(r->nt, 1);
    assert_true(shift[0] == 5 && shift[1] == 5 && shift[2] == 5);
    assert_true(r->box_hi[0] == 2 && r->box_hi[1] == 2 && r->box_hi[2] == 2);
    assert_true(r->xyz[3] == 2 && r->xyz[4] == 0 && r->xyz[5] == 0);
    /* flipped to positive: (1 3 2 4) -> (1 3 4 2), 0-based */
    assert_int_equal(r->tv[0], 0);
    assert_int_equal(r->tv[1], 2);
    assert_int_equal(r->tv[2], 3);
    assert_int_equal(r->tv[3], 1);
    assert_true(vt_mesh_tet_volume(r, 0) > 0);
    /* scalar sizes h -> I / h^2 */
    const double h[4] = {0.5, 0.25, 0.1, 2.0};
    for (int v = 0; v < 4; v++) {
        const double *m = &r->met[6 * v];
        double q = 1 / (h[v] * h[v]);
        assert_true(m[0] == q && m[3] == q && m[5] == q);
        assert_true(m[1] == 0 && m[2] == 0 && m[4] == 0);
    }
    /* no sol: identity metric */
    vt_mesh_destroy(r);
    assert_int_equal(vt_meshio_read_medit(p, NULL, &r, NULL, &err), VT_OK);
    assert_true(r->met[0] == 1 && r->met[1] == 0 && r->met[3] == 1 && r->met[5] == 1);
    vt_mesh_destroy(r);
}

struct bad {
    const char *mesh, *sol;
    enum vt_status st;
    const char *msg;
};

#define HDR "MeshVersionFormatted 2\nDimension 3\n"
#define V4 "Vertices\n4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
#define T1 "Tetrahedra\n1\n1 2 3 4 1\n"
#define SOLH HDR "SolAtVertices\n"

static const struct bad BAD[] = {
    {HDR "Vertices\n4\n0 0 0 0\n1 0.0.1 0 0\n0 1 0 0\n0 0 1 0\n" T1, NULL, VT_EFORMAT,
     "h.mesh:6: Vertices: '0.0.1' is not a finite number"},
    {HDR "Vertices\n4\n0 0 0 0\n1 nan 0 0\n0 1 0 0\n0 0 1 0\n" T1, NULL, VT_EFORMAT,
     "'nan' is not a finite number"},
    {HDR V4 "Tetrahedra\n1\n1 2 3 5 1\n", NULL, VT_ERANGE,
     "tetrahedron 1: vertex index 5 out of range 1..4"},
    {HDR V4 "Tetrahedra\n1\n0 2 3 4 1\n", NULL, VT_ERANGE, "vertex index 0 out of range"},
    {HDR V4 "Tetrahedra\n1\n1 2 3 4.5 1\n", NULL, VT_EFORMAT, "'4.5' is not an integer"},
    {HDR "Vertices\n5\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n" T1, NULL, VT_EFORMAT,
     "Vertices: the count says 5 entries but entry 5 is incomplete (found 'Tetrahedra')"},
    {HDR "Vertices\n3\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n" T1, NULL, VT_EFORMAT,
     "Vertices: more entries than the count 3 announces"},
    {HDR V4 "Tetrahedra\n2\n1 2 3 4 1\n", NULL, VT_EFORMAT,
     "Tetrahedra: the count says 2 entries but entry 2 is incomplete (found 'end of "
     "file')"},
    {HDR "Vertices\n200000000\n0 0 0 0\n", NULL, VT_ETOOLARGE,
     "count 200000000 exceeds the limit 100000000"},
    {HDR "Vertices\n-4\n", NULL, VT_EFORMAT, "negative count"},
    {HDR "Vertices\n5\n0 0 0 0\n1 0 0 0\n0 1 0 0\n1 1 0 0\n0 0 1 0\n" T1, NULL,
     VT_EINVALIDMESH, "tetrahedron 1 (1 2 3 4) is degenerate"},
    {HDR V4 "Tetrahedra\n1\n1 2 3 3 1\n", NULL, VT_EINVALIDMESH, "is degenerate"},
    {HDR V4 "Tetrahedra\n3\n1 2 3 4 1\n1 2 3 4 1\n1 2 3 4 1\n", NULL, VT_EINVALIDMESH,
     "is shared by more than two tets"},
    {"MeshVersionFormatted 2\nDimension 2\n" V4 T1, NULL, VT_EUNSUPPORTED,
     "Dimension 2: only 3"},
    {HDR V4, NULL, VT_EFORMAT, "no Tetrahedra section"},
    {HDR T1, NULL, VT_EFORMAT, "no Vertices section"},
    {"", NULL, VT_EFORMAT, "no Vertices section"},
    {HDR V4 V4 T1, NULL, VT_EFORMAT, "a second Vertices section"},
    {HDR "12 Vertices\n", NULL, VT_EFORMAT, "expected a keyword, found '12'"},
    {HDR V4 T1, SOLH "3\n1 1\n1\n1\n1\n", VT_EFORMAT,
     "SolAtVertices has 3 values but the mesh has 4 vertices"},
    {HDR V4 T1, SOLH "4\n1 3\n1 0 1 0 0 1\n1 0 1 0 0 1\n1 2 1 0 0 1\n1 0 1 0 0 1\n",
     VT_ERANGE, "vertex 3: the tensor is not symmetric positive definite"},
    {HDR V4 T1, SOLH "4\n1 3\n1 0 1 0 0 1\n1 0 1 0 0 1\n1 0 1 0 0 -1\n1 0 1 0 0 1\n",
     VT_ERANGE, "vertex 3: the tensor is not symmetric positive definite"},
    {HDR V4 T1, SOLH "4\n1 1\n1\n0\n1\n1\n", VT_ERANGE, "vertex 2: size 0 is not > 0"},
    {HDR V4 T1, SOLH "4\n1 2\n1 0 0\n", VT_EUNSUPPORTED, "solution type 2"},
    {HDR V4 T1, SOLH "4\n2 1 1\n", VT_EUNSUPPORTED, "with 2 fields"},
    {HDR V4 T1, SOLH "4\n1 1\n1\n1\n1\n", VT_EFORMAT,
     "SolAtVertices: the count says 4 entries but entry 4 is incomplete"},
    {HDR V4 T1, SOLH "4\n1 1\n1\n1\n1\n1\n1\n", VT_EFORMAT,
     "SolAtVertices: more entries than the count 4 announces"},
    {HDR V4 T1, HDR, VT_EFORMAT, "no SolAtVertices section"},
};

static void test_medit_errors(void **state)
{
    struct fix *f = *state;
    char p[256], s[256], big[400];
    path_in(f, "h.mesh", p, sizeof p);
    path_in(f, "h.sol", s, sizeof s);
    for (size_t k = 0; k < sizeof BAD / sizeof BAD[0]; k++) {
        struct vt_error err = {0};
        struct vt_mesh *r = NULL;
        write_text(p, BAD[k].mesh);
        if (BAD[k].sol)
            write_text(s, BAD[k].sol);
        enum vt_status st =
            vt_meshio_read_medit(p, BAD[k].sol ? s : NULL, &r, NULL, &err);
        if (st != BAD[k].st || !strstr(err.msg, BAD[k].msg))
            fail_msg("case %zu: got %s '%s', want %s '%s'", k, vt_status_name(st),
                     err.msg, vt_status_name(BAD[k].st), BAD[k].msg);
        assert_null(r);
        assert_int_equal(err.code, BAD[k].st);
    }
    /* missing files */
    struct vt_error err = {0};
    struct vt_mesh *r = NULL;
    path_in(f, "none.mesh", big, sizeof big);
    assert_int_equal(vt_meshio_read_medit(big, NULL, &r, NULL, &err), VT_EIO);
    assert_non_null(strstr(err.msg, "none.mesh: No such file or directory"));
    write_text(p, HDR V4 T1);
    path_in(f, "none.sol", big, sizeof big);
    assert_int_equal(vt_meshio_read_medit(p, big, &r, NULL, &err), VT_EIO);
    assert_non_null(strstr(err.msg, "none.sol: No such file or directory"));
    /* a token longer than any number */
    memset(big, '7', sizeof big - 1);
    big[sizeof big - 1] = '\0';
    FILE *fp = fopen(p, "wb");
    fprintf(fp, HDR "Vertices\n%s\n", big);
    fclose(fp);
    assert_int_equal(vt_meshio_read_medit(p, NULL, &r, NULL, &err), VT_EFORMAT);
    assert_non_null(strstr(err.msg, "token longer than"));
    assert_null(r);
}

/* Every prefix of a valid file, and the file with bytes overwritten by
 * junk, is either read or refused with a status: never a crash (ASan and
 * UBSan watch) and never a half-built mesh. */
static void test_truncated_and_junk(void **state)
{
    struct fix *f = *state;
    const char *names[3] = {"z.mesh", "z.msh", "z.vtu"};
    char p[256], q[256];
    for (int k = 0; k < 3; k++) {
        struct vt_error err = {0};
        path_in(f, names[k], p, sizeof p);
        snprintf(q, sizeof q, "%s/cut.%s", f->dir, strrchr(names[k], '.') + 1);
        /* a smaller mesh keeps the prefix loop short */
        int n[3] = {2, 2, 2};
        struct vt_mesh *m = NULL;
        assert_int_equal(vt_mesh_grid(&m, HI, n), VT_OK);
        assert_int_equal(vt_meshio_write(p, m, NULL, NULL, NULL, &err), VT_OK);
        vt_mesh_destroy(m);
        FILE *fp = fopen(p, "rb");
        unsigned char buf[16384];
        size_t len = fread(buf, 1, sizeof buf, fp);
        fclose(fp);
        assert_true(len > 100 && len < sizeof buf);
        int refused = 0;
        uint32_t seed = 12345;
        for (size_t cut = 0; cut < len; cut += 1 + cut / 64) {
            for (int junk = 0; junk < 2; junk++) {
                unsigned char tmp[16384];
                memcpy(tmp, buf, len);
                size_t l = junk ? len : cut;
                if (junk)
                    for (int j = 0; j < 4; j++) {
                        seed = seed * 1103515245u + 12345u;
                        tmp[(seed >> 8) % len] = (unsigned char)(seed >> 3);
                    }
                fp = fopen(q, "wb");
                fwrite(tmp, 1, l, fp);
                fclose(fp);
                struct vt_mesh *r = NULL;
                enum vt_status st = vt_meshio_read(q, &r, NULL, &err);
                if (st != VT_OK) {
                    assert_null(r);
                    assert_true(err.msg[0] != '\0');
                    refused++;
                } else {
                    assert_non_null(r);
                    vt_mesh_destroy(r);
                }
            }
        }
        /* a cut file must not be accepted, except when only the tail after
         * the last needed token is lost */
        assert_true(refused > 40);
    }
}

static void test_msh_errors(void **state)
{
    struct fix *f = *state;
    static const struct bad MBAD[] = {
        {"$MeshFormat\n2.2 0 8\n$EndMeshFormat\n", NULL, VT_EUNSUPPORTED, "version 2.2"},
        {"$MeshFormat\n4.1 1 8\n$EndMeshFormat\n", NULL, VT_EUNSUPPORTED, "binary"},
        {"$Nodes\n", NULL, VT_EFORMAT, "must begin with $MeshFormat"},
        {"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 2 1 2\n3 1 0 2\n1\n3\n0 0 0\n1 "
         "1 "
         "1\n$EndNodes\n",
         NULL, VT_EFORMAT, "node tag 3: the tags must be 1..2"},
        {"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 4 1 4\n3 1 0 4\n1\n2\n3\n4\n"
         "0 0 0\n1 0 0\n0 1 0\n0 0 1\n$EndNodes\n$Elements\n1 1 1 1\n3 1 4 1\n1 1 2 3 "
         "9\n$EndElements\n",
         NULL, VT_ERANGE, "node tag 9 out of range 1..4"},
        {"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 4 1 4\n3 1 0 4\n1\n2\n3\n4\n"
         "0 0 0\n1 0 0\n0 1 0\n0 0 1\n$EndNodes\n$Elements\n1 1 1 1\n3 1 4 1\n1 1 2 3 "
         "4\n$EndElements\n$NodeData\n1\n\"metric\"\n1\n0\n3\n0\n9\n4\n"
         "1 1 0 0 0 1 0 0 0 1\n2 1 0 0 0 1 0 0 0 -1\n",
         NULL, VT_ERANGE, "node 2: the metric is not symmetric positive definite"},
        {"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 4 1 4\n3 1 0 4\n1\n2\n3\n4\n"
         "0 0 0\n1 0 0\n0 1 0\n0 0 1\n$EndNodes\n$Comments\nanything at all\n",
         NULL, VT_EFORMAT, "end of file before $EndComments"},
        {"$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 4 1 4\n3 1 0 4\n1\n2\n3\n4\n"
         "0 0 0\n1 0 0\n0 1 0\n0 0 1\n$EndNodes\n",
         NULL, VT_EFORMAT, "no $Elements section"},
    };
    char p[256];
    path_in(f, "b.msh", p, sizeof p);
    for (size_t k = 0; k < sizeof MBAD / sizeof MBAD[0]; k++) {
        struct vt_error err = {0};
        struct vt_mesh *r = NULL;
        write_text(p, MBAD[k].mesh);
        enum vt_status st = vt_meshio_read_msh(p, &r, NULL, &err);
        if (st != MBAD[k].st || !strstr(err.msg, MBAD[k].msg))
            fail_msg("case %zu: got %s '%s', want %s '%s'", k, vt_status_name(st),
                     err.msg, vt_status_name(MBAD[k].st), MBAD[k].msg);
        assert_null(r);
    }
    /* what Gmsh itself writes for a volume: extra point/surface blocks,
     * nodes in two blocks out of order, comments */
    struct vt_error err = {0};
    struct vt_mesh *r = NULL;
    write_text(
        p, "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Comments\nhi\n$EndComments\n"
           "$Entities\n1 0 0 1\n1 0 0 0 0\n1 0 0 0 1 1 1 0 0\n$EndEntities\n"
           "$Nodes\n2 4 1 4\n0 1 0 1\n3\n0 1 0\n3 1 0 3\n4\n1\n2\n0 0 1\n0 0 0\n1 0 "
           "0\n$EndNodes\n$Elements\n2 2 1 2\n0 1 15 1\n1 3\n3 1 4 1\n2 1 2 3 "
           "4\n$EndElements\n$NodeData\n1\n\"other\"\n1\n0\n3\n0\n1\n4\n1 1\n2 2\n3 3\n4 "
           "4\n$EndNodeData\n");
    assert_int_equal(vt_meshio_read_msh(p, &r, NULL, &err), VT_OK);
    assert_int_equal(r->nv, 4);
    assert_int_equal(r->nt, 1);
    assert_true(r->xyz[3 * 2 + 1] == 1 && r->xyz[3 * 3 + 2] == 1); /* tag 3 at (0,1,0) */
    assert_true(vt_mesh_tet_volume(r, 0) > 0);
    vt_mesh_destroy(r);
}

static void test_vtu_errors(void **state)
{
    struct fix *f = *state;
    char p[256];
    struct vt_error err = {0};
    path_in(f, "e.vtu", p, sizeof p);
    assert_int_equal(vt_meshio_write(p, f->m, NULL, NULL, NULL, &err), VT_OK);
    char *text = read_text(p);
    struct stat sb;
    stat(p, &sb);
    /* a block size that disagrees with the header's counts (the first block
     * holds the types, vtu.c) */
    char *us = strstr(text, "   _") + 4;
    us[0] ^= 1;
    FILE *fp = fopen(p, "wb");
    fwrite(text, 1, (size_t)sb.st_size, fp);
    fclose(fp);
    struct vt_mesh *r = NULL;
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_EFORMAT);
    assert_non_null(strstr(err.msg, "array 'types' has 49 bytes, expected 48"));
    us[0] ^= 1;
    /* an unsupported layout */
    char *hdr = strstr(text, "header_type=\"UInt64\"");
    memcpy(hdr, "header_type=\"UInt32\"", 20);
    fp = fopen(p, "wb");
    fwrite(text, 1, (size_t)sb.st_size, fp);
    fclose(fp);
    assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_EUNSUPPORTED);
    assert_null(r);
    free(text);
}

/* ---- fixture export for tests/cli/formats.sh --------------------------- */

static void json_array(FILE *fp, const char *key, const double *a, size_t n, int last)
{
    fprintf(fp, "  \"%s\": [", key);
    for (size_t i = 0; i < n; i++)
        fprintf(fp, "%s%.17g", i ? ", " : "", a[i]);
    fprintf(fp, "]%s\n", last ? "" : ",");
}

/* Writes the fixture files (to VOXTET_MESHIO_OUT when set, else to the
 * test's directory) and reads each back. */
static void test_export(void **state)
{
    struct fix *f = *state;
    const char *dir = getenv("VOXTET_MESHIO_OUT");
    if (!dir || !*dir)
        dir = f->dir;
    const struct vt_mesh *m = f->m;
    const char *plain[3] = {"mesh.vtu", "mesh.msh", "mesh.mesh"};
    const char *xfd[2] = {"mesh_xf.vtu", "mesh_xf.msh"};
    char p[512];
    struct vt_error err = {0};
    for (int k = 0; k < 3; k++) {
        snprintf(p, sizeof p, "%s/%s", dir, plain[k]);
        if (vt_meshio_write(p, m, NULL, f->quality, f->nonconf, &err) != VT_OK)
            fail_msg("%s", err.msg);
    }
    for (int k = 0; k < 2; k++) {
        snprintf(p, sizeof p, "%s/%s", dir, xfd[k]);
        if (vt_meshio_write(p, m, XF, f->quality, f->nonconf, &err) != VT_OK)
            fail_msg("%s", err.msg);
    }
    snprintf(p, sizeof p, "%s/expected.json", dir);
    FILE *fp = fopen(p, "w");
    assert_non_null(fp);
    size_t nv = (size_t)m->nv, nt = (size_t)m->nt;
    double *tv = malloc(4 * nt * sizeof *tv), *val = malloc(nv * sizeof *val);
    for (size_t k = 0; k < 4 * nt; k++)
        tv[k] = m->tv[k];
    for (size_t v = 0; v < nv; v++)
        val[v] = m->val[v];
    fprintf(fp, "{\n  \"nv\": %zu,\n  \"nt\": %zu,\n  \"boundary_triangles\": 48,\n", nv,
            nt);
    fprintf(fp, "  \"metric_order\": \"xx xy xz yy yz zz\",\n");
    json_array(fp, "xf", &XF[0][0], 12, 0);
    json_array(fp, "points", m->xyz, 3 * nv, 0);
    json_array(fp, "tets", tv, 4 * nt, 0);
    json_array(fp, "intensity", val, nv, 0);
    json_array(fp, "metric", m->met, 6 * nv, 0);
    json_array(fp, "quality", f->quality, nt, 0);
    json_array(fp, "nonconformity", f->nonconf, nt, 1);
    fprintf(fp, "}\n");
    assert_int_equal(fclose(fp), 0);
    free(tv);
    free(val);
    /* 132 vertices and 628 tets: with the arrays in the header's order,
     * meshio's reader took the nonconformity for the Points (vtu.c); the
     * fixture's grid with isolated vertices and repeated tets added. */
    struct vt_mesh *c = NULL;
    assert_int_equal(vt_mesh_clone(m, &c), VT_OK);
    while (c->nv < 132) {
        double x[3] = {0.01 * (double)c->nv, 0.5, 0.5};
        vt_idx id;
        assert_int_equal(vt_mesh_add_vertex(c, x, NULL, 1.0f, &id), VT_OK);
    }
    while (c->nt < 628) {
        vt_idx id;
        assert_int_equal(vt_mesh_add_tet(c, &m->tv[4 * (c->nt % m->nt)], &id), VT_OK);
    }
    double *cq = malloc((size_t)c->nt * sizeof *cq);
    assert_non_null(cq);
    for (vt_idx t = 0; t < c->nt; t++)
        cq[t] = fixture_quality(t);
    snprintf(p, sizeof p, "%s/collide.vtu", dir);
    if (vt_meshio_write(p, c, NULL, cq, cq, &err) != VT_OK)
        fail_msg("%s", err.msg);
    free(cq);
    vt_mesh_destroy(c);
    const char *all[5] = {"mesh.vtu", "mesh.msh", "mesh.mesh", "mesh_xf.vtu",
                          "mesh_xf.msh"};
    for (int k = 0; k < 5; k++) {
        struct vt_mesh *r = NULL;
        snprintf(p, sizeof p, "%s/%s", dir, all[k]);
        assert_int_equal(vt_meshio_read(p, &r, NULL, &err), VT_OK);
        if (k < 3)
            assert_same_mesh(m, r, 1, k < 2);
        else
            assert_int_equal(vt_mesh_check(r, &err), VT_OK);
        vt_mesh_destroy(r);
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup_teardown(test_medit_roundtrip, setup, teardown),
        cmocka_unit_test_setup_teardown(test_msh_roundtrip, setup, teardown),
        cmocka_unit_test_setup_teardown(test_vtu_roundtrip, setup, teardown),
        cmocka_unit_test_setup_teardown(test_transform, setup, teardown),
        cmocka_unit_test_setup_teardown(test_write_refuses, setup, teardown),
        cmocka_unit_test_setup_teardown(test_cell_data_formats, setup, teardown),
        cmocka_unit_test_setup_teardown(test_write_failures_clean, setup, teardown),
        cmocka_unit_test_setup_teardown(test_overwrite, setup, teardown),
        cmocka_unit_test_setup_teardown(test_medit_lenient, setup, teardown),
        cmocka_unit_test_setup_teardown(test_medit_errors, setup, teardown),
        cmocka_unit_test_setup_teardown(test_msh_errors, setup, teardown),
        cmocka_unit_test_setup_teardown(test_vtu_errors, setup, teardown),
        cmocka_unit_test_setup_teardown(test_truncated_and_junk, setup, teardown),
        cmocka_unit_test_setup_teardown(test_export, setup, teardown),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
