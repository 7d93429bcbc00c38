/* Medit .mesh + .sol (ASCII, MeshVersionFormatted 2), the input and output
 * of Mmg-style remeshers; see meshio.h for the layout.
 *
 * Medit is 1-based and stores a symmetric tensor as m11 m12 m22 m13 m23 m33
 * (the lower triangle row by row), while our metric is xx xy xz yy yz zz:
 * the two orders differ in the middle, so both directions go through one
 * table, MEDIT_ORDER.
 *
 * The reader is driven by keywords.  Vertices and Tetrahedra are parsed;
 * any other keyword starts a section that is skipped by reading numbers up
 * to the next keyword, which copes with every section Medit and Mmg write
 * (Triangles, Edges, Corners, Ridges, Required*, Normals, ...) without a
 * table of their widths.  A count that promises more entries than follow is
 * caught when a keyword turns up where a number was expected, one that
 * promises fewer when a number turns up where a keyword was expected.
 */
#include "medit.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "meshio_util.h"

/* MEDIT_ORDER[k] = our component stored as the k-th Medit value. */
static const int MEDIT_ORDER[6] = {0, 1, 3, 2, 4, 5};

/* Outward faces of a positively oriented tet: face i, opposite vertex i,
 * ordered so that its normal points away from vertex i. */
static const int OUT_FACE[4][3] = {{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}};

/* Number of boundary faces when the adjacency is present, symmetric and
 * every boundary face lies on a box plane; -1 when it cannot be trusted (for
 * instance never built: every slot VT_NONE). */
static long boundary_faces(const struct vt_mesh *m)
{
    if (!m->tadj)
        return -1;
    long nb = 0;
    for (vt_idx t = 0; t < m->nt; t++)
        for (int i = 0; i < 4; i++) {
            vt_idx n = m->tadj[4 * t + i];
            if (n != VT_NONE) {
                if (n < 0 || n / 4 >= m->nt || m->tadj[n] != 4 * t + i)
                    return -1;
                continue;
            }
            const vt_idx *q = &m->tv[4 * t];
            const int *f = OUT_FACE[i];
            if (!(m->vbnd[q[f[0]]] & m->vbnd[q[f[1]]] & m->vbnd[q[f[2]]]))
                return -1;
            nb++;
        }
    return nb;
}

static void write_mesh(struct vt_meshio_out *o, const struct vt_mesh *m,
                       const struct vt_meshio_xf *x)
{
    vt_meshio_out_printf(o, "MeshVersionFormatted 2\n\nDimension 3\n\nVertices\n%d\n",
                         (int)m->nv);
    for (vt_idx v = 0; v < m->nv; v++) {
        double q[3];
        vt_meshio_xf_point(x, &m->xyz[3 * v], q);
        vt_meshio_out_printf(o, "%.17g %.17g %.17g %d\n", q[0], q[1], q[2],
                             (int)m->vbnd[v]);
    }
    vt_meshio_out_printf(o, "\nTetrahedra\n%d\n", (int)m->nt);
    for (vt_idx t = 0; t < m->nt; t++) {
        vt_idx q[4];
        vt_meshio_xf_tet(x, m, t, q);
        vt_meshio_out_printf(o, "%d %d %d %d 1\n", (int)q[0] + 1, (int)q[1] + 1,
                             (int)q[2] + 1, (int)q[3] + 1);
    }
    long nb = boundary_faces(m);
    if (nb > 0) {
        vt_meshio_out_printf(o, "\nTriangles\n%ld\n", nb);
        for (vt_idx t = 0; t < m->nt; t++)
            for (int i = 0; i < 4; i++) {
                if (m->tadj[4 * t + i] != VT_NONE)
                    continue;
                const vt_idx *q = &m->tv[4 * t];
                const int *f = OUT_FACE[i];
                unsigned common = m->vbnd[q[f[0]]] & m->vbnd[q[f[1]]] & m->vbnd[q[f[2]]];
                /* a reflection turns outward into inward */
                int b = x->flip ? 2 : 1, c = x->flip ? 1 : 2;
                vt_meshio_out_printf(o, "%d %d %d %d\n", (int)q[f[0]] + 1,
                                     (int)q[f[b]] + 1, (int)q[f[c]] + 1,
                                     __builtin_ctz(common) + 1);
            }
    }
    vt_meshio_out_printf(o, "\nEnd\n");
}

static void write_sol(struct vt_meshio_out *o, const struct vt_mesh *m,
                      const struct vt_meshio_xf *x)
{
    vt_meshio_out_printf(
        o, "MeshVersionFormatted 2\n\nDimension 3\n\nSolAtVertices\n%d\n1 3\n",
        (int)m->nv);
    for (vt_idx v = 0; v < m->nv; v++) {
        double t[9], s[6];
        vt_meshio_xf_metric(x, &m->met[6 * v], t);
        s[0] = t[0], s[1] = t[1], s[2] = t[2], s[3] = t[4], s[4] = t[5], s[5] = t[8];
        vt_meshio_out_printf(o, "%.17g %.17g %.17g %.17g %.17g %.17g\n",
                             s[MEDIT_ORDER[0]], s[MEDIT_ORDER[1]], s[MEDIT_ORDER[2]],
                             s[MEDIT_ORDER[3]], s[MEDIT_ORDER[4]], s[MEDIT_ORDER[5]]);
    }
    vt_meshio_out_printf(o, "\nEnd\n");
}

char *vt_meshio_sol_path(const char *mesh_path)
{
    size_t n = strlen(mesh_path);
    char *s = malloc(n + 5);
    if (!s)
        return NULL;
    memcpy(s, mesh_path, n + 1);
    const char *ext = vt_meshio_extension(mesh_path);
    if (!strcasecmp(ext, "mesh"))
        strcpy(s + (ext - mesh_path) - 1, ".sol");
    else
        strcpy(s + n, ".sol");
    return s;
}

enum vt_status vt_meshio_write_medit(const char *path, const struct vt_mesh *m,
                                     const double xf[3][4], const double *quality,
                                     const double *nonconf, struct vt_error *err)
{
    (void)quality;
    (void)nonconf;
    struct vt_meshio_xf x;
    enum vt_status st = vt_meshio_check_writable(m, path, err);
    if (st || (st = vt_meshio_xf_init(&x, xf, path, err)))
        return st;
    char *sol = vt_meshio_sol_path(path);
    if (!sol)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
    struct vt_meshio_out om = {0}, os = {0};
    if ((st = vt_meshio_out_open(&om, path, err)))
        goto fail;
    if ((st = vt_meshio_out_open(&os, sol, err)))
        goto fail;
    write_mesh(&om, m, &x);
    write_sol(&os, m, &x);
    if ((st = vt_meshio_out_finish(&om, err)) || (st = vt_meshio_out_finish(&os, err)))
        goto fail;
    if ((st = vt_meshio_out_commit(&om, err)) || (st = vt_meshio_out_commit(&os, err)))
        goto fail;
    free(sol);
    return VT_OK;
fail:
    vt_meshio_out_abort(&os);
    vt_meshio_out_abort(&om);
    free(sol);
    return st;
}

/* ---- reader -------------------------------------------------------------- */

struct medit {
    struct vt_meshio_tok t;
    double *xyz;
    size_t xyz_cap;
    vt_idx nv;
    long long *tv; /* 1-based as read, checked against nv at the end */
    size_t tv_cap;
    vt_idx nt;
    int seen_v, seen_t;
};

/* A keyword starts with a letter and is not something strtod reads whole:
 * "nan" and "inf" are malformed numbers, not sections. */
static int is_keyword(const struct vt_meshio_tok *t)
{
    char *end;
    if (t->eof || !(isalpha((unsigned char)t->buf[0]) || t->buf[0] == '_'))
        return 0;
    (void)strtod(t->buf, &end);
    return *end != '\0';
}

/* A failure in entry i of n of a section: a keyword (or the end) where a
 * number belonged means the count promised more than there is. */
static enum vt_status entry_fail(const struct vt_meshio_tok *t, const char *sec, vt_idx i,
                                 vt_idx n, enum vt_status st, struct vt_error *err)
{
    if (st == VT_EFORMAT && (t->eof || is_keyword(t)))
        return vt_error_set(
            err, VT_EFORMAT,
            "%s:%ld: %s: the count says %d entries but entry %d is incomplete "
            "(found '%s')",
            t->path, t->line, sec, (int)n, (int)i + 1, t->eof ? "end of file" : t->buf);
    return st;
}

/* After a section of announced length: the next token must not be a
 * number (the count promised fewer entries than there are). */
static enum vt_status section_end(struct vt_meshio_tok *t, const char *sec, vt_idx n,
                                  struct vt_error *err)
{
    enum vt_status st = vt_meshio_tok_next(t, err);
    if (st)
        return st;
    if (!t->eof && !is_keyword(t))
        return vt_error_set(
            err, VT_EFORMAT,
            "%s:%ld: %s: more entries than the count %d announces (found '%s')", t->path,
            t->line, sec, (int)n, t->buf);
    vt_meshio_tok_unget(t);
    return VT_OK;
}

/* Skips the numbers of a section we do not read, up to the next keyword. */
static enum vt_status skip_section(struct vt_meshio_tok *t, struct vt_error *err)
{
    for (;;) {
        enum vt_status st = vt_meshio_tok_next(t, err);
        if (st || t->eof)
            return st;
        if (is_keyword(t)) {
            vt_meshio_tok_unget(t);
            return VT_OK;
        }
    }
}

static enum vt_status read_header_value(struct vt_meshio_tok *t, const char *kw,
                                        struct vt_error *err)
{
    long long x;
    enum vt_status st = vt_meshio_next_long(t, kw, &x, err);
    if (st)
        return st;
    if (!strcasecmp(kw, "Dimension") && x != 3)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s:%ld: Dimension %lld: only 3 is supported", t->path,
                            t->line, x);
    if (!strcasecmp(kw, "MeshVersionFormatted") && (x < 1 || x > 4))
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s:%ld: MeshVersionFormatted %lld unknown", t->path, t->line,
                            x);
    return VT_OK;
}

static enum vt_status read_vertices(struct medit *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    vt_idx n;
    enum vt_status st = vt_meshio_next_count(t, "Vertices count", &n, err);
    if (st)
        return st;
    for (vt_idx i = 0; i < n; i++) {
        if (vt_meshio_grow((void **)&r->xyz, &r->xyz_cap, 3 * (size_t)i + 3,
                           sizeof(double)))
            return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
        for (int d = 0; d < 3; d++)
            if ((st = vt_meshio_next_double(t, "Vertices", &r->xyz[3 * (size_t)i + d],
                                            err)))
                return entry_fail(t, "Vertices", i, n, st, err);
        long long ref;
        if ((st = vt_meshio_next_long(t, "Vertices reference", &ref, err)))
            return entry_fail(t, "Vertices", i, n, st, err);
    }
    r->nv = n;
    return section_end(t, "Vertices", n, err);
}

static enum vt_status read_tetrahedra(struct medit *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    vt_idx n;
    enum vt_status st = vt_meshio_next_count(t, "Tetrahedra count", &n, err);
    if (st)
        return st;
    for (vt_idx i = 0; i < n; i++) {
        if (vt_meshio_grow((void **)&r->tv, &r->tv_cap, 4 * (size_t)i + 4,
                           sizeof(long long)))
            return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
        for (int k = 0; k < 4; k++)
            if ((st = vt_meshio_next_long(t, "Tetrahedra", &r->tv[4 * (size_t)i + k],
                                          err)))
                return entry_fail(t, "Tetrahedra", i, n, st, err);
        long long ref;
        if ((st = vt_meshio_next_long(t, "Tetrahedra reference", &ref, err)))
            return entry_fail(t, "Tetrahedra", i, n, st, err);
    }
    r->nt = n;
    return section_end(t, "Tetrahedra", n, err);
}

static enum vt_status parse_mesh(struct medit *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    for (;;) {
        enum vt_status st = vt_meshio_tok_next(t, err);
        if (st)
            return st;
        if (t->eof || !strcasecmp(t->buf, "End"))
            break;
        if (!is_keyword(t))
            return vt_error_set(err, VT_EFORMAT, "%s:%ld: expected a keyword, found '%s'",
                                t->path, t->line, t->buf);
        char kw[sizeof t->buf];
        strcpy(kw, t->buf);
        if (!strcasecmp(kw, "MeshVersionFormatted") || !strcasecmp(kw, "Dimension")) {
            st = read_header_value(t, kw, err);
        } else if (!strcasecmp(kw, "Vertices") || !strcasecmp(kw, "Tetrahedra")) {
            int vert = !strcasecmp(kw, "Vertices");
            int *seen = vert ? &r->seen_v : &r->seen_t;
            if (*seen)
                return vt_error_set(err, VT_EFORMAT, "%s:%ld: a second %s section",
                                    t->path, t->line, kw);
            *seen = 1;
            st = vert ? read_vertices(r, err) : read_tetrahedra(r, err);
        } else {
            st = skip_section(t, err);
        }
        if (st)
            return st;
    }
    if (!r->seen_v)
        return vt_error_set(err, VT_EFORMAT, "%s: no Vertices section", t->path);
    if (!r->seen_t)
        return vt_error_set(err, VT_EFORMAT, "%s: no Tetrahedra section", t->path);
    return VT_OK;
}

/* Reads the SolAtVertices of a .sol into met (6 per vertex, ours). */
static enum vt_status read_sol_values(struct vt_meshio_tok *t, vt_idx nv, double *met,
                                      struct vt_error *err)
{
    vt_idx n;
    long long nsol, type;
    enum vt_status st = vt_meshio_next_count(t, "SolAtVertices count", &n, err);
    if (st)
        return st;
    if (n != nv)
        return vt_error_set(
            err, VT_EFORMAT,
            "%s:%ld: SolAtVertices has %d values but the mesh has %d vertices", t->path,
            t->line, (int)n, (int)nv);
    if ((st = vt_meshio_next_long(t, "SolAtVertices number of fields", &nsol, err)))
        return st;
    if (nsol != 1)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s:%ld: SolAtVertices with %lld fields: only 1 is supported",
                            t->path, t->line, nsol);
    if ((st = vt_meshio_next_long(t, "SolAtVertices type", &type, err)))
        return st;
    if (type != 1 && type != 3)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s:%ld: solution type %lld: only 1 (scalar) and 3 (tensor)",
                            t->path, t->line, type);
    for (vt_idx v = 0; v < n; v++) {
        double s[6];
        for (int k = 0; k < (type == 1 ? 1 : 6); k++)
            if ((st = vt_meshio_next_double(t, "SolAtVertices", &s[k], err)))
                return entry_fail(t, "SolAtVertices", v, n, st, err);
        double *m = &met[6 * (size_t)v];
        if (type == 1) {
            if (!(s[0] > 0) || !isfinite(1 / (s[0] * s[0])))
                return vt_error_set(err, VT_ERANGE,
                                    "%s:%ld: vertex %d: size %g is not > 0", t->path,
                                    t->line, (int)v + 1, s[0]);
            double q = 1 / (s[0] * s[0]);
            m[0] = m[3] = m[5] = q;
            m[1] = m[2] = m[4] = 0;
        } else {
            for (int k = 0; k < 6; k++)
                m[MEDIT_ORDER[k]] = s[k];
            if (!vt_meshio_spd(m))
                return vt_error_set(err, VT_ERANGE,
                                    "%s:%ld: vertex %d: the tensor is not symmetric "
                                    "positive definite",
                                    t->path, t->line, (int)v + 1);
        }
    }
    return section_end(t, "SolAtVertices", n, err);
}

static enum vt_status parse_sol(struct vt_meshio_tok *t, vt_idx nv, double *met,
                                struct vt_error *err)
{
    int seen = 0;
    for (;;) {
        enum vt_status st = vt_meshio_tok_next(t, err);
        if (st)
            return st;
        if (t->eof || !strcasecmp(t->buf, "End"))
            break;
        if (!is_keyword(t))
            return vt_error_set(err, VT_EFORMAT, "%s:%ld: expected a keyword, found '%s'",
                                t->path, t->line, t->buf);
        char kw[sizeof t->buf];
        strcpy(kw, t->buf);
        if (!strcasecmp(kw, "MeshVersionFormatted") || !strcasecmp(kw, "Dimension")) {
            st = read_header_value(t, kw, err);
        } else if (!strcasecmp(kw, "SolAtVertices")) {
            if (seen++)
                return vt_error_set(err, VT_EFORMAT,
                                    "%s:%ld: a second SolAtVertices section", t->path,
                                    t->line);
            st = read_sol_values(t, nv, met, err);
        } else {
            st = skip_section(t, err);
        }
        if (st)
            return st;
    }
    if (!seen)
        return vt_error_set(err, VT_EFORMAT, "%s: no SolAtVertices section", t->path);
    return VT_OK;
}

static FILE *open_input(const char *path, struct vt_error *err)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        vt_error_set(err, VT_EIO, "cannot open %s: %s", path, VT_MESHIO_STRERROR(errno));
    return f;
}

enum vt_status vt_meshio_read_medit(const char *mesh_path, const char *sol_path,
                                    struct vt_mesh **out, double shift[3],
                                    struct vt_error *err)
{
    struct medit r;
    memset(&r, 0, sizeof r);
    double *met = NULL;
    vt_idx *tv = NULL;
    FILE *fs = NULL;
    enum vt_status st;
    r.t.f = open_input(mesh_path, err);
    if (!r.t.f)
        return VT_EIO;
    r.t.path = mesh_path;
    r.t.line = 1;
    r.t.comments = 1;
    if ((st = parse_mesh(&r, err)))
        goto fail;
    tv = malloc((size_t)r.nt * 4 * sizeof *tv + 1);
    if (!tv) {
        st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", mesh_path);
        goto fail;
    }
    for (size_t k = 0; k < 4 * (size_t)r.nt; k++) {
        if (r.tv[k] < 1 || r.tv[k] > r.nv) {
            st = vt_error_set(err, VT_ERANGE,
                              "%s: tetrahedron %zu: vertex index %lld out of range 1..%d",
                              mesh_path, k / 4 + 1, r.tv[k], (int)r.nv);
            goto fail;
        }
        tv[k] = (vt_idx)(r.tv[k] - 1);
    }
    if (sol_path) {
        struct vt_meshio_tok ts = {0};
        if (!(fs = open_input(sol_path, err))) {
            st = VT_EIO;
            goto fail;
        }
        met = malloc(6 * (size_t)r.nv * sizeof *met + 1);
        if (!met) {
            st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", sol_path);
            goto fail;
        }
        ts.f = fs;
        ts.path = sol_path;
        ts.line = 1;
        ts.comments = 1;
        if ((st = parse_sol(&ts, r.nv, met, err)))
            goto fail;
    }
    st = vt_meshio_build(r.nv, r.xyz, met, NULL, r.nt, tv, out, shift, mesh_path, err);
fail:
    if (fs)
        fclose(fs);
    fclose(r.t.f);
    free(met);
    free(tv);
    free(r.tv);
    free(r.xyz);
    return st;
}
