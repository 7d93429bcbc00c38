/* VTK XML UnstructuredGrid (.vtu), appended raw binary; see meshio.h.
 *
 * Layout (VTK file format 1.0, header_type UInt64): an XML header whose
 * DataArrays all say format="appended" and an offset, then
 * <AppendedData encoding="raw"> followed by '_' and the arrays back to
 * back, each preceded by its byte count as a UInt64.  The offsets count
 * from the byte after '_'.  A newline follows the last array, before
 * </AppendedData>, because meshio's reader cuts the data at the last
 * newline.  Offsets are written without padding (meshio matches them as
 * exact strings).  The data holds the arrays in the reverse of the
 * header's order: meshio's reader (5.3) finds each array by its offset in
 * data order and rewrites that offset as it goes, so in header order an
 * array already rewritten could take the offset of the next one and be
 * found in its place (132 points and 628 tets: the nonconformity's new
 * offset was 20112, the Points' own, and meshio called the file corrupt).
 * In reverse order the arrays not yet found all come before the ones
 * rewritten, and the first match is the right one.
 *
 * Binary values are serialised byte by byte with shifts, least significant
 * first, so the file is LittleEndian on any host without an endianness
 * test.  The reader decodes the same way.
 *
 * The reader is for files we wrote (voxtet eval re-reading its output): it
 * checks the header attributes it relies on and refuses other layouts
 * (ASCII, base64, compressed, other types) as unsupported, and checks every
 * block's declared size against both the expected size and the file.
 */
#include "vtu.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "meshio_util.h"

/* ---- writer -------------------------------------------------------------- */

/* Byte encoder in front of the output file. */
struct enc {
    struct vt_meshio_out *o;
    size_t n;
    unsigned char buf[1 << 15];
};

static void enc_flush(struct enc *e)
{
    vt_meshio_out_write(e->o, e->buf, e->n);
    e->n = 0;
}

static void enc_le(struct enc *e, uint64_t u, int bytes)
{
    if (e->n + 8 > sizeof e->buf)
        enc_flush(e);
    for (int i = 0; i < bytes; i++)
        e->buf[e->n++] = (unsigned char)(u >> (8 * i));
}

static void enc_f64(struct enc *e, double x)
{
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    enc_le(e, u, 8);
}

static void enc_f32(struct enc *e, float x)
{
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    enc_le(e, u, 4);
}

/* The arrays, in the header's order; the data holds them in the reverse. */
enum {
    A_INTENSITY,
    A_METRIC,
    A_QUALITY,
    A_NONCONF,
    A_POINTS,
    A_CONN,
    A_OFFS,
    A_TYPES,
    A_N
};

/* Whether array a is written: the cell arrays only when given. */
static bool present(int a, const double *quality, const double *nonconf)
{
    return a == A_QUALITY ? quality != NULL : a == A_NONCONF ? nonconf != NULL : true;
}

static void array_sizes(const struct vt_mesh *m, const double *quality,
                        const double *nonconf, uint64_t size[A_N], uint64_t off[A_N])
{
    uint64_t nv = (uint64_t)m->nv, nt = (uint64_t)m->nt;
    size[A_INTENSITY] = 4 * nv;
    size[A_METRIC] = 72 * nv;
    size[A_QUALITY] = quality ? 8 * nt : 0;
    size[A_NONCONF] = nonconf ? 8 * nt : 0;
    size[A_POINTS] = 24 * nv;
    size[A_CONN] = 32 * nt;
    size[A_OFFS] = 8 * nt;
    size[A_TYPES] = nt;
    uint64_t o = 0;
    for (int a = A_N - 1; a >= 0; a--) {
        off[a] = o;
        if (present(a, quality, nonconf))
            o += 8 + size[a];
    }
}

static void write_header(struct vt_meshio_out *o, const struct vt_mesh *m,
                         const double *quality, const double *nonconf,
                         const uint64_t off[A_N])
{
#define DA                                                                               \
    "        <DataArray type=\"%s\" Name=\"%s\" NumberOfComponents=\"%d\" "              \
    "format=\"appended\" offset=\"%llu\"/>\n"
#define OFF(a) (unsigned long long)off[a]
    vt_meshio_out_printf(o,
                         "<?xml version=\"1.0\"?>\n"
                         "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" "
                         "byte_order=\"LittleEndian\" header_type=\"UInt64\">\n"
                         "  <UnstructuredGrid>\n"
                         "    <Piece NumberOfPoints=\"%d\" NumberOfCells=\"%d\">\n"
                         "      <PointData Scalars=\"intensity\" Tensors=\"metric\">\n",
                         (int)m->nv, (int)m->nt);
    vt_meshio_out_printf(o, DA, "Float32", "intensity", 1, OFF(A_INTENSITY));
    vt_meshio_out_printf(o, DA, "Float64", "metric", 9, OFF(A_METRIC));
    vt_meshio_out_printf(o, "      </PointData>\n");
    if (quality || nonconf) {
        vt_meshio_out_printf(o, "      <CellData Scalars=\"%s\">\n",
                             quality ? "quality" : "nonconformity");
        if (quality)
            vt_meshio_out_printf(o, DA, "Float64", "quality", 1, OFF(A_QUALITY));
        if (nonconf)
            vt_meshio_out_printf(o, DA, "Float64", "nonconformity", 1, OFF(A_NONCONF));
        vt_meshio_out_printf(o, "      </CellData>\n");
    }
    vt_meshio_out_printf(o, "      <Points>\n");
    vt_meshio_out_printf(o, DA, "Float64", "Points", 3, OFF(A_POINTS));
    vt_meshio_out_printf(o, "      </Points>\n      <Cells>\n");
    vt_meshio_out_printf(o, DA, "Int64", "connectivity", 1, OFF(A_CONN));
    vt_meshio_out_printf(o, DA, "Int64", "offsets", 1, OFF(A_OFFS));
    vt_meshio_out_printf(o, DA, "UInt8", "types", 1, OFF(A_TYPES));
    vt_meshio_out_printf(o, "      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n"
                            "  <AppendedData encoding=\"raw\">\n   _");
#undef OFF
#undef DA
}

static void write_array(struct enc *e, int a, const struct vt_mesh *m,
                        const struct vt_meshio_xf *x, const double *quality,
                        const double *nonconf, uint64_t size)
{
    enc_le(e, size, 8);
    switch (a) {
    case A_INTENSITY:
        for (vt_idx v = 0; v < m->nv; v++)
            enc_f32(e, m->val[v]);
        break;
    case A_METRIC:
        for (vt_idx v = 0; v < m->nv; v++) {
            double t[9];
            vt_meshio_xf_metric(x, &m->met[6 * v], t);
            for (int k = 0; k < 9; k++)
                enc_f64(e, t[k]);
        }
        break;
    case A_QUALITY:
    case A_NONCONF: {
        const double *c = a == A_QUALITY ? quality : nonconf;
        for (vt_idx t = 0; t < m->nt; t++)
            enc_f64(e, c[t]);
        break;
    }
    case A_POINTS:
        for (vt_idx v = 0; v < m->nv; v++) {
            double q[3];
            vt_meshio_xf_point(x, &m->xyz[3 * v], q);
            for (int d = 0; d < 3; d++)
                enc_f64(e, q[d]);
        }
        break;
    case A_CONN:
        for (vt_idx t = 0; t < m->nt; t++) {
            vt_idx q[4];
            vt_meshio_xf_tet(x, m, t, q);
            for (int k = 0; k < 4; k++)
                enc_le(e, (uint64_t)(int64_t)q[k], 8);
        }
        break;
    case A_OFFS:
        for (uint64_t t = 1; t <= (uint64_t)m->nt; t++)
            enc_le(e, 4 * t, 8);
        break;
    case A_TYPES:
        for (vt_idx t = 0; t < m->nt; t++)
            enc_le(e, 10, 1); /* VTK_TETRA */
        break;
    }
}

/* The arrays in the reverse of the header's order (see the top). */
static void write_data(struct enc *e, const struct vt_mesh *m,
                       const struct vt_meshio_xf *x, const double *quality,
                       const double *nonconf, const uint64_t size[A_N])
{
    for (int a = A_N - 1; a >= 0; a--)
        if (present(a, quality, nonconf))
            write_array(e, a, m, x, quality, nonconf, size[a]);
    enc_flush(e);
}

enum vt_status vt_meshio_write_vtu(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err)
{
    struct vt_meshio_xf x;
    struct vt_meshio_out o;
    enum vt_status st = vt_meshio_check_writable(m, path, err);
    if (st || (st = vt_meshio_xf_init(&x, xf, path, err)))
        return st;
    struct enc *e = malloc(sizeof *e);
    if (!e)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
    if ((st = vt_meshio_out_open(&o, path, err))) {
        free(e);
        return st;
    }
    uint64_t size[A_N], off[A_N];
    array_sizes(m, quality, nonconf, size, off);
    write_header(&o, m, quality, nonconf, off);
    e->o = &o;
    e->n = 0;
    write_data(e, m, &x, quality, nonconf, size);
    free(e);
    vt_meshio_out_printf(&o, "\n  </AppendedData>\n</VTKFile>\n");
    if ((st = vt_meshio_out_finish(&o, err)) == VT_OK)
        st = vt_meshio_out_commit(&o, err);
    return st;
}

/* ---- reader -------------------------------------------------------------- */

struct vtu {
    const char *path;
    unsigned char *buf; /* whole file, NUL-terminated */
    size_t len;
    size_t data; /* offset of the byte after '_' */
    size_t hdr;  /* length of the XML header (up to <AppendedData) */
};

static enum vt_status slurp(struct vtu *r, struct vt_error *err)
{
    FILE *f = fopen(r->path, "rb");
    if (!f)
        return vt_error_set(err, VT_EIO, "cannot open %s: %s", r->path,
                            VT_MESHIO_STRERROR(errno));
    size_t cap = 0;
    enum vt_status st = VT_OK;
    for (;;) {
        if (vt_meshio_grow((void **)&r->buf, &cap, r->len + 65537, 1)) {
            st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", r->path);
            break;
        }
        size_t n = fread(r->buf + r->len, 1, cap - r->len - 1, f);
        r->len += n;
        if (n == 0) {
            if (ferror(f))
                st = vt_error_set(err, VT_EIO, "cannot read %s: %s", r->path,
                                  VT_MESHIO_STRERROR(errno));
            break;
        }
    }
    fclose(f);
    if (!st)
        r->buf[r->len] = '\0';
    return st;
}

/* Value of attribute name in the tag [s, e), into out; 0 when absent. */
static int attr(const char *s, const char *e, const char *name, char *out, size_t outsz)
{
    size_t n = strlen(name);
    for (const char *p = s + 1; p + n + 2 < e; p++) {
        if ((p[-1] != ' ' && p[-1] != '\t' && p[-1] != '\n' && p[-1] != '\r') ||
            strncmp(p, name, n) || p[n] != '=' || p[n + 1] != '"')
            continue;
        const char *v = p + n + 2, *q = memchr(v, '"', (size_t)(e - v));
        if (!q || (size_t)(q - v) >= outsz)
            return 0;
        memcpy(out, v, (size_t)(q - v));
        out[q - v] = '\0';
        return 1;
    }
    return 0;
}

static int attr_is(const char *s, const char *e, const char *name, const char *want)
{
    char v[64];
    return attr(s, e, name, v, sizeof v) && !strcmp(v, want);
}

static uint64_t get_le(const unsigned char *p, int bytes)
{
    uint64_t u = 0;
    for (int i = 0; i < bytes; i++)
        u |= (uint64_t)p[i] << (8 * i);
    return u;
}

/* *out = start of the appended block of exactly want bytes. */
static enum vt_status block(const struct vtu *r, const char *tag_s, const char *tag_e,
                            const char *name, uint64_t want, const unsigned char **out,
                            struct vt_error *err)
{
    char v[32], *end;
    if (!attr(tag_s, tag_e, "offset", v, sizeof v) ||
        !attr_is(tag_s, tag_e, "format", "appended"))
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s: array '%s' is not appended raw data", r->path, name);
    errno = 0;
    unsigned long long off = strtoull(v, &end, 10);
    size_t avail = r->len - r->data;
    if (*end || errno || v[0] == '-' || off > avail || avail - off < 8)
        return vt_error_set(err, VT_EFORMAT, "%s: array '%s': offset %s outside the file",
                            r->path, name, v);
    const unsigned char *p = r->buf + r->data + off;
    uint64_t n = get_le(p, 8);
    if (n != want || n > avail - off - 8)
        return vt_error_set(
            err, VT_EFORMAT,
            "%s: array '%s' has %llu bytes, expected %llu within the file", r->path, name,
            (unsigned long long)n, (unsigned long long)want);
    *out = p + 8;
    return VT_OK;
}

struct vtu_arrays {
    const unsigned char *points, *conn, *offs, *types, *intensity, *metric;
};

/* Checks a DataArray's type and components; VT_EUNSUPPORTED otherwise. */
static enum vt_status typed(const struct vtu *r, const char *s, const char *e,
                            const char *name, const char *type, int ncomp,
                            struct vt_error *err)
{
    char nc[16] = "1";
    attr(s, e, "NumberOfComponents", nc, sizeof nc);
    if (!attr_is(s, e, "type", type) || atoi(nc) != ncomp)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s: array '%s' must be %s with %d components", r->path, name,
                            type, ncomp);
    return VT_OK;
}

static enum vt_status find_arrays(const struct vtu *r, vt_idx nv, vt_idx nt,
                                  struct vtu_arrays *a, struct vt_error *err)
{
    const char *h = (const char *)r->buf, *end = h + r->hdr;
    enum { S_NONE, S_POINTDATA, S_POINTS, S_CELLS } sec = S_NONE;
    for (const char *p = h; (p = memchr(p, '<', (size_t)(end - p))); p++) {
        const char *e = memchr(p, '>', (size_t)(end - p));
        if (!e)
            break;
        if (!strncmp(p, "<PointData", 10))
            sec = S_POINTDATA;
        else if (!strncmp(p, "<Points", 7))
            sec = S_POINTS;
        else if (!strncmp(p, "<Cells", 6))
            sec = S_CELLS;
        else if ((!strncmp(p, "</", 2) && strncmp(p, "</DataArray", 11)) ||
                 !strncmp(p, "<CellData", 9))
            sec = S_NONE;
        if (strncmp(p, "<DataArray", 10) || sec == S_NONE)
            continue;
        char name[64] = "";
        attr(p, e, "Name", name, sizeof name);
        const unsigned char **slot = NULL;
        uint64_t want = 0;
        enum vt_status st = VT_OK;
        if (sec == S_POINTS) {
            slot = &a->points, want = 24 * (uint64_t)nv;
            st = typed(r, p, e, "Points", "Float64", 3, err);
        } else if (sec == S_CELLS && !strcmp(name, "connectivity")) {
            slot = &a->conn, want = 32 * (uint64_t)nt;
            st = typed(r, p, e, name, "Int64", 1, err);
        } else if (sec == S_CELLS && !strcmp(name, "offsets")) {
            slot = &a->offs, want = 8 * (uint64_t)nt;
            st = typed(r, p, e, name, "Int64", 1, err);
        } else if (sec == S_CELLS && !strcmp(name, "types")) {
            slot = &a->types, want = nt;
            st = typed(r, p, e, name, "UInt8", 1, err);
        } else if (sec == S_POINTDATA && !strcmp(name, "intensity")) {
            slot = &a->intensity, want = 4 * (uint64_t)nv;
            st = typed(r, p, e, name, "Float32", 1, err);
        } else if (sec == S_POINTDATA && !strcmp(name, "metric")) {
            slot = &a->metric, want = 72 * (uint64_t)nv;
            st = typed(r, p, e, name, "Float64", 9, err);
        }
        if (st ||
            (slot && (st = block(r, p, e, name[0] ? name : "Points", want, slot, err))))
            return st;
    }
    if (!a->points || !a->conn || !a->offs || !a->types)
        return vt_error_set(err, VT_EFORMAT,
                            "%s: Points, connectivity, offsets and types are required",
                            r->path);
    return VT_OK;
}

/* true when needle occurs in the first n bytes of h. */
static int contains(const char *h, size_t n, const char *needle)
{
    size_t k = strlen(needle);
    for (size_t i = 0; i + k <= n; i++)
        if (!memcmp(h + i, needle, k))
            return 1;
    return 0;
}

/* Locates the header and the appended data; checks the file attributes. */
static enum vt_status parse_header(struct vtu *r, vt_idx *nv, vt_idx *nt,
                                   struct vt_error *err)
{
    const char *h = (const char *)r->buf;
    const char *ad = strstr(h, "<AppendedData");
    const char *vf = strstr(h, "<VTKFile");
    const char *pc = strstr(h, "<Piece");
    if (!ad || !vf || !pc || vf > ad || pc > ad)
        return vt_error_set(err, VT_EFORMAT, "%s: not a VTK XML file with appended data",
                            r->path);
    const char *vfe = strchr(vf, '>'), *pce = strchr(pc, '>'), *ade = strchr(ad, '>');
    if (!vfe || !pce || !ade)
        return vt_error_set(err, VT_EFORMAT, "%s: truncated XML header", r->path);
    if (!attr_is(vf, vfe, "type", "UnstructuredGrid") ||
        !attr_is(vf, vfe, "byte_order", "LittleEndian") ||
        !attr_is(vf, vfe, "header_type", "UInt64") ||
        contains(h, (size_t)(ad - h), "compressor=") ||
        !attr_is(ad, ade, "encoding", "raw"))
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s: only uncompressed LittleEndian UInt64-header raw "
                            "UnstructuredGrid files are read",
                            r->path);
    char v[32];
    long long n[2];
    const char *names[2] = {"NumberOfPoints", "NumberOfCells"};
    for (int i = 0; i < 2; i++) {
        char *end;
        if (!attr(pc, pce, names[i], v, sizeof v))
            return vt_error_set(err, VT_EFORMAT, "%s: Piece has no %s", r->path,
                                names[i]);
        errno = 0;
        n[i] = strtoll(v, &end, 10);
        if (*end || errno || n[i] < 0)
            return vt_error_set(err, VT_EFORMAT, "%s: %s = '%s'", r->path, names[i], v);
        if (n[i] > VT_MESHIO_MAX_COUNT)
            return vt_error_set(err, VT_ETOOLARGE, "%s: %s = %lld exceeds the limit %d",
                                r->path, names[i], n[i], VT_MESHIO_MAX_COUNT);
    }
    const char *u = ade + 1;
    while (*u == ' ' || *u == '\n' || *u == '\r' || *u == '\t')
        u++;
    if (*u != '_')
        return vt_error_set(err, VT_EFORMAT,
                            "%s: the appended data does not start with '_'", r->path);
    r->hdr = (size_t)(ad - h);
    r->data = (size_t)(u + 1 - h);
    *nv = (vt_idx)n[0];
    *nt = (vt_idx)n[1];
    return VT_OK;
}

static enum vt_status decode(const struct vtu *r, const struct vtu_arrays *a, vt_idx nv,
                             vt_idx nt, double *xyz, double *met, float *val, vt_idx *tv,
                             struct vt_error *err)
{
    for (size_t k = 0; k < 3 * (size_t)nv; k++) {
        uint64_t u = get_le(a->points + 8 * k, 8);
        memcpy(&xyz[k], &u, 8);
    }
    for (size_t k = 0; k < 4 * (size_t)nt; k++) {
        int64_t id = (int64_t)get_le(a->conn + 8 * k, 8);
        if (id < 0 || id >= nv)
            return vt_error_set(err, VT_ERANGE,
                                "%s: cell %zu: point index %lld out of range 0..%d",
                                r->path, k / 4, (long long)id, (int)nv - 1);
        tv[k] = (vt_idx)id;
    }
    for (vt_idx t = 0; t < nt; t++)
        if (get_le(a->offs + 8 * (size_t)t, 8) != 4 * ((uint64_t)t + 1) ||
            a->types[t] != 10)
            return vt_error_set(err, VT_EUNSUPPORTED, "%s: cell %d is not a tetrahedron",
                                r->path, (int)t);
    for (vt_idx v = 0; a->intensity && v < nv; v++) {
        uint32_t u = (uint32_t)get_le(a->intensity + 4 * (size_t)v, 4);
        memcpy(&val[v], &u, 4);
    }
    for (vt_idx v = 0; a->metric && v < nv; v++) {
        double c[9];
        for (int k = 0; k < 9; k++) {
            uint64_t u = get_le(a->metric + 72 * (size_t)v + 8 * k, 8);
            memcpy(&c[k], &u, 8);
        }
        double *m = &met[6 * (size_t)v];
        m[0] = c[0], m[1] = c[1], m[2] = c[2], m[3] = c[4], m[4] = c[5], m[5] = c[8];
        if (!vt_meshio_spd(m))
            return vt_error_set(
                err, VT_ERANGE,
                "%s: point %d: the metric is not symmetric positive definite", r->path,
                (int)v);
    }
    return VT_OK;
}

enum vt_status vt_meshio_read_vtu(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err)
{
    struct vtu r = {path, NULL, 0, 0, 0};
    struct vtu_arrays a = {0};
    double *xyz = NULL, *met = NULL;
    float *val = NULL;
    vt_idx *tv = NULL, nv = 0, nt = 0;
    enum vt_status st;
    if ((st = slurp(&r, err)) || (st = parse_header(&r, &nv, &nt, err)) ||
        (st = find_arrays(&r, nv, nt, &a, err)))
        goto fail;
    xyz = malloc(3 * (size_t)nv * sizeof *xyz + 1);
    tv = malloc(4 * (size_t)nt * sizeof *tv + 1);
    met = a.metric ? malloc(6 * (size_t)nv * sizeof *met + 1) : NULL;
    val = a.intensity ? malloc((size_t)nv * sizeof *val + 1) : NULL;
    if (!xyz || !tv || (a.metric && !met) || (a.intensity && !val)) {
        st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
        goto fail;
    }
    if ((st = decode(&r, &a, nv, nt, xyz, met, val, tv, err)))
        goto fail;
    st = vt_meshio_build(nv, xyz, met, val, nt, tv, out, shift, path, err);
fail:
    free(val);
    free(met);
    free(tv);
    free(xyz);
    free(r.buf);
    return st;
}
