/* Mesh files, the toolkit under the formats (see meshio_util.h): atomic
 * output files, the image-to-scanner transform of points and metrics, the
 * tokenizer of the ASCII readers, and the one function that turns parsed
 * arrays into a mesh of a box.
 *
 * Output files are written beside their target and renamed over it only
 * after fsync, so a crash or a full disk leaves either the old file or the
 * new one, never a truncated one; the fsync of the directory that makes the
 * rename itself durable is best effort.  Write errors are made sticky in
 * struct vt_meshio_out, so the format code prints without checking each
 * call and the one check at the end reports the first errno.
 *
 * The readers feed untrusted text: every number is converted strictly
 * (whole token, finite, in range) and every count is capped, and arrays
 * grow with what was actually read so that a file announcing a billion
 * vertices costs nothing until it delivers them.
 */
#include "meshio_util.h"

#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

/* ---- paths --------------------------------------------------------------- */

const char *vt_meshio_extension(const char *path)
{
    const char *slash = strrchr(path, '/');
    const char *dot = strrchr(path, '.');
    if (!dot || (slash && dot < slash))
        return "";
    return dot + 1;
}

/* ---- atomic output files ----------------------------------------------- */

enum vt_status vt_meshio_out_open(struct vt_meshio_out *o, const char *path,
                                  struct vt_error *err)
{
    memset(o, 0, sizeof *o);
    o->path = path;
    size_t n = strlen(path);
    o->tmp = malloc(n + sizeof ".tmp.XXXXXX");
    if (!o->tmp)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
    memcpy(o->tmp, path, n);
    memcpy(o->tmp + n, ".tmp.XXXXXX", sizeof ".tmp.XXXXXX");
    int fd = mkstemp(o->tmp);
    if (fd < 0) {
        int e = errno;
        free(o->tmp);
        o->tmp = NULL;
        return vt_error_set(err, VT_EIO, "cannot create a temporary file for %s: %s",
                            path, VT_MESHIO_STRERROR(e));
    }
    /* mkstemp creates 0600; a mesh is meant to be read by others. */
    (void)fchmod(fd, 0644);
    o->f = fdopen(fd, "wb");
    if (!o->f) {
        int e = errno;
        close(fd);
        vt_meshio_out_abort(o);
        return vt_error_set(err, VT_EIO, "cannot open %s: %s", path,
                            VT_MESHIO_STRERROR(e));
    }
    (void)setvbuf(o->f, NULL, _IOFBF, 1 << 16);
    return VT_OK;
}

void vt_meshio_out_printf(struct vt_meshio_out *o, const char *fmt, ...)
{
    if (o->errnum)
        return;
    va_list ap;
    va_start(ap, fmt);
    if (vfprintf(o->f, fmt, ap) < 0)
        o->errnum = errno ? errno : EIO;
    va_end(ap);
}

void vt_meshio_out_write(struct vt_meshio_out *o, const void *buf, size_t n)
{
    if (o->errnum || n == 0)
        return;
    if (fwrite(buf, 1, n, o->f) != n)
        o->errnum = errno ? errno : EIO;
}

enum vt_status vt_meshio_out_finish(struct vt_meshio_out *o, struct vt_error *err)
{
    if (!o->errnum && fflush(o->f) != 0)
        o->errnum = errno ? errno : EIO;
    if (!o->errnum && fsync(fileno(o->f)) != 0)
        o->errnum = errno;
    if (fclose(o->f) != 0 && !o->errnum)
        o->errnum = errno ? errno : EIO;
    o->f = NULL;
    if (o->errnum) {
        int e = o->errnum;
        vt_meshio_out_abort(o);
        return vt_error_set(err, VT_EIO, "cannot write %s: %s", o->path,
                            VT_MESHIO_STRERROR(e));
    }
    return VT_OK;
}

/* Makes a rename durable; best effort, a failure changes nothing visible. */
static void sync_dir(const char *path)
{
    const char *slash = strrchr(path, '/');
    char *dir = slash ? strndup(path, (size_t)(slash - path) + 1) : strdup(".");
    if (!dir)
        return;
    int fd = open(dir, O_RDONLY | O_DIRECTORY);
    if (fd >= 0) {
        (void)fsync(fd);
        close(fd);
    }
    free(dir);
}

enum vt_status vt_meshio_out_commit(struct vt_meshio_out *o, struct vt_error *err)
{
    if (rename(o->tmp, o->path) != 0) {
        int e = errno;
        vt_meshio_out_abort(o);
        return vt_error_set(err, VT_EIO, "cannot write %s: rename failed: %s", o->path,
                            VT_MESHIO_STRERROR(e));
    }
    free(o->tmp);
    o->tmp = NULL;
    sync_dir(o->path);
    return VT_OK;
}

void vt_meshio_out_abort(struct vt_meshio_out *o)
{
    if (o->f) {
        fclose(o->f);
        o->f = NULL;
    }
    if (o->tmp) {
        unlink(o->tmp);
        free(o->tmp);
        o->tmp = NULL;
    }
}

/* ---- writer preconditions and the transform ----------------------------- */

enum vt_status vt_meshio_check_writable(const struct vt_mesh *m, const char *path,
                                        struct vt_error *err)
{
    if (!m || m->nv <= 0 || m->nt <= 0)
        return vt_error_set(err, VT_EINVAL, "%s: the mesh is empty", path);
    if (m->nt_free != 0)
        return vt_error_set(err, VT_EINVAL,
                            "%s: the mesh has %d free tet slots: compact it first", path,
                            (int)m->nt_free);
    for (vt_idx v = 0; v < m->nv; v++)
        if (m->vflag[v] & VT_VDEAD)
            return vt_error_set(err, VT_EINVAL,
                                "%s: vertex %d is dead: compact the mesh first", path,
                                (int)v);
    return VT_OK;
}

enum vt_status vt_meshio_xf_init(struct vt_meshio_xf *x, const double xf[3][4],
                                 const char *path, struct vt_error *err)
{
    static const double ident[3][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}};
    memcpy(x->a, xf ? xf : ident, sizeof x->a);
    double(*a)[4] = x->a;
    double c[3][3]; /* cofactors */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            int i1 = (i + 1) % 3, i2 = (i + 2) % 3, j1 = (j + 1) % 3, j2 = (j + 2) % 3;
            c[i][j] = a[i1][j1] * a[i2][j2] - a[i1][j2] * a[i2][j1];
        }
    double det = a[0][0] * c[0][0] + a[0][1] * c[0][1] + a[0][2] * c[0][2];
    double amax = 0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) {
            if (!isfinite(a[i][j]))
                return vt_error_set(err, VT_EINVAL,
                                    "%s: the transform has a non-finite entry", path);
            if (j < 3)
                amax = fmax(amax, fabs(a[i][j]));
        }
    /* Relative to the scale of A, so that a transform in metres or microns
     * is not mistaken for a singular one. */
    if (!(fabs(det) > 1e-12 * amax * amax * amax))
        return vt_error_set(err, VT_EINVAL, "%s: the transform is singular (det %g)",
                            path, det);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            x->ainv[i][j] = c[j][i] / det;
    x->flip = det < 0;
    if (!xf) /* exact identity: 1/1, not a rounded inverse */
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                x->ainv[i][j] = i == j;
    return VT_OK;
}

void vt_meshio_xf_point(const struct vt_meshio_xf *x, const double p[3], double q[3])
{
    for (int i = 0; i < 3; i++)
        q[i] = x->a[i][0] * p[0] + x->a[i][1] * p[1] + x->a[i][2] * p[2] + x->a[i][3];
}

void vt_meshio_xf_tet(const struct vt_meshio_xf *x, const struct vt_mesh *m, vt_idx t,
                      vt_idx q[4])
{
    const vt_idx *v = &m->tv[4 * t];
    q[0] = v[0];
    q[1] = v[1];
    q[2] = v[x->flip ? 3 : 2];
    q[3] = v[x->flip ? 2 : 3];
}

void vt_meshio_xf_metric(const struct vt_meshio_xf *x, const double met[6], double t[9])
{
    const double m[3][3] = {
        {met[0], met[1], met[2]}, {met[1], met[3], met[4]}, {met[2], met[4], met[5]}};
    double mb[3][3]; /* M * A^-1 */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            mb[i][j] = m[i][0] * x->ainv[0][j] + m[i][1] * x->ainv[1][j] +
                       m[i][2] * x->ainv[2][j];
    /* Upper triangle of A^-T (M A^-1), mirrored so the tensor in the file is
     * exactly symmetric. */
    for (int i = 0; i < 3; i++)
        for (int j = i; j < 3; j++) {
            double s = x->ainv[0][i] * mb[0][j] + x->ainv[1][i] * mb[1][j] +
                       x->ainv[2][i] * mb[2][j];
            t[3 * i + j] = s;
            t[3 * j + i] = s;
        }
}

int vt_meshio_spd(const double m[6])
{
    for (int i = 0; i < 6; i++)
        if (!isfinite(m[i]))
            return 0;
    double d2 = m[0] * m[3] - m[1] * m[1];
    double d3 = m[0] * (m[3] * m[5] - m[4] * m[4]) - m[1] * (m[1] * m[5] - m[4] * m[2]) +
                m[2] * (m[1] * m[4] - m[3] * m[2]);
    return m[0] > 0 && d2 > 0 && d3 > 0;
}

/* ---- building a mesh from parsed arrays --------------------------------- */

static double longest_edge(const double *p[4])
{
    double l2 = 0;
    for (int i = 0; i < 4; i++)
        for (int j = i + 1; j < 4; j++) {
            double dx = p[i][0] - p[j][0], dy = p[i][1] - p[j][1], dz = p[i][2] - p[j][2];
            l2 = fmax(l2, dx * dx + dy * dy + dz * dz);
        }
    return sqrt(l2);
}

/* Box of the vertices; the vertices are translated to start at 0. */
static enum vt_status infer_box(vt_idx nv, double *xyz, double lo[3], double hi[3],
                                const char *path, struct vt_error *err)
{
    for (int d = 0; d < 3; d++) {
        lo[d] = INFINITY;
        hi[d] = -INFINITY;
    }
    for (vt_idx v = 0; v < nv; v++)
        for (int d = 0; d < 3; d++) {
            double c = xyz[3 * v + d];
            if (!isfinite(c))
                return vt_error_set(err, VT_EFORMAT,
                                    "%s: vertex %d has a non-finite coordinate", path,
                                    (int)v + 1);
            lo[d] = fmin(lo[d], c);
            hi[d] = fmax(hi[d], c);
        }
    for (int d = 0; d < 3; d++) {
        if (!(hi[d] - lo[d] > 0))
            return vt_error_set(err, VT_EINVALIDMESH,
                                "%s: the vertices are flat along axis %d: no box", path,
                                d);
        hi[d] -= lo[d];
    }
    /* x - lo is exact for the extreme vertices (0 and hi - lo), so they lie
     * on the box planes exactly. */
    for (vt_idx v = 0; v < nv; v++)
        for (int d = 0; d < 3; d++)
            xyz[3 * v + d] -= lo[d];
    return VT_OK;
}

enum vt_status vt_meshio_build(vt_idx nv, double *xyz, const double *met,
                               const float *val, vt_idx nt, vt_idx *tv,
                               struct vt_mesh **out, double shift[3], const char *path,
                               struct vt_error *err)
{
    if (nv <= 0)
        return vt_error_set(err, VT_EFORMAT, "%s: no vertices", path);
    if (nt <= 0)
        return vt_error_set(err, VT_EFORMAT, "%s: no tetrahedra", path);
    double lo[3], box[3];
    enum vt_status st = infer_box(nv, xyz, lo, box, path, err);
    if (st)
        return st;
    struct vt_mesh *m = NULL;
    if (vt_mesh_create(&m, box, nv, nt) != VT_OK)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
    for (vt_idx v = 0; v < nv; v++) {
        vt_idx id;
        if (vt_mesh_add_vertex(m, &xyz[3 * v], met ? &met[6 * v] : NULL,
                               val ? val[v] : 0.0f, &id) != VT_OK) {
            st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
            goto fail;
        }
    }
    for (vt_idx t = 0; t < nt; t++) {
        vt_idx *q = &tv[4 * t];
        const double *p[4];
        for (int i = 0; i < 4; i++)
            p[i] = &m->xyz[3 * q[i]];
        double vol = vt_tet_volume_pts(p[0], p[1], p[2], p[3]);
        double l = longest_edge(p);
        /* 6V against l^3: scale free, and far below any tet worth keeping
         * (a regular tet has 6V = l^3 / sqrt(2)). */
        if (!(fabs(6 * vol) > 1e-12 * l * l * l)) {
            st = vt_error_set(err, VT_EINVALIDMESH,
                              "%s: tetrahedron %d (%d %d %d %d) is degenerate", path,
                              (int)t + 1, (int)q[0] + 1, (int)q[1] + 1, (int)q[2] + 1,
                              (int)q[3] + 1);
            goto fail;
        }
        if (vol < 0) {
            vt_idx s = q[2];
            q[2] = q[3];
            q[3] = s;
        }
        vt_idx id;
        if (vt_mesh_add_tet(m, q, &id) != VT_OK) {
            st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
            goto fail;
        }
    }
    struct vt_error e2 = {VT_OK, ""};
    if ((st = vt_mesh_build_adjacency(m, &e2)) != VT_OK) {
        vt_error_set(err, st, "%s: %s", path, e2.msg[0] ? e2.msg : vt_status_message(st));
        goto fail;
    }
    if (shift)
        memcpy(shift, lo, sizeof lo);
    *out = m;
    return VT_OK;
fail:
    vt_mesh_destroy(m);
    return st;
}

/* ---- tokenizer ----------------------------------------------------------- */

enum vt_status vt_meshio_tok_next(struct vt_meshio_tok *t, struct vt_error *err)
{
    if (t->held) {
        t->held = 0;
        return VT_OK;
    }
    int c;
    for (;;) {
        c = getc(t->f);
        if (c == '\n')
            t->line++;
        else if (c == '#' && t->comments) {
            while ((c = getc(t->f)) != EOF && c != '\n')
                ;
            if (c == '\n')
                t->line++;
        } else if (c == EOF || !isspace(c))
            break;
    }
    t->buf[0] = '\0';
    if (c == EOF) {
        if (ferror(t->f))
            return vt_error_set(err, VT_EIO, "%s: read error: %s", t->path,
                                VT_MESHIO_STRERROR(errno));
        t->eof = 1;
        return VT_OK;
    }
    size_t n = 0;
    int quoted = c == '"';
    if (quoted)
        c = getc(t->f);
    while (c != EOF && (quoted ? c != '"' && c != '\n' : !isspace(c))) {
        if (n + 1 >= sizeof t->buf)
            return vt_error_set(err, VT_EFORMAT,
                                "%s:%ld: token longer than %zu characters", t->path,
                                t->line, sizeof t->buf - 1);
        t->buf[n++] = (char)c;
        c = getc(t->f);
    }
    t->buf[n] = '\0';
    /* The delimiter is consumed, but a newline still counts. */
    if (c == '\n')
        ungetc(c, t->f);
    if (c == EOF && ferror(t->f))
        return vt_error_set(err, VT_EIO, "%s: read error: %s", t->path,
                            VT_MESHIO_STRERROR(errno));
    return VT_OK;
}

void vt_meshio_tok_unget(struct vt_meshio_tok *t)
{
    t->held = 1;
}

enum vt_status vt_meshio_tok_double(struct vt_meshio_tok *t, const char *what, double *x,
                                    struct vt_error *err)
{
    char *end;
    errno = 0;
    double v = strtod(t->buf, &end);
    /* ERANGE on underflow is harmless (a subnormal or 0 came back). */
    if (!t->buf[0] || *end != '\0' || !isfinite(v) || (errno == ERANGE && fabs(v) > 1))
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: %s: '%s' is not a finite number",
                            t->path, t->line, what, t->buf);
    *x = v;
    return VT_OK;
}

enum vt_status vt_meshio_tok_long(struct vt_meshio_tok *t, const char *what, long long *x,
                                  struct vt_error *err)
{
    char *end;
    errno = 0;
    long long v = strtoll(t->buf, &end, 10);
    if (!t->buf[0] || *end != '\0' || errno == ERANGE)
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: %s: '%s' is not an integer",
                            t->path, t->line, what, t->buf);
    *x = v;
    return VT_OK;
}

static enum vt_status need_token(struct vt_meshio_tok *t, const char *what,
                                 struct vt_error *err)
{
    enum vt_status st = vt_meshio_tok_next(t, err);
    if (st)
        return st;
    if (t->eof)
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: %s: unexpected end of file",
                            t->path, t->line, what);
    return VT_OK;
}

enum vt_status vt_meshio_next_double(struct vt_meshio_tok *t, const char *what, double *x,
                                     struct vt_error *err)
{
    enum vt_status st = need_token(t, what, err);
    return st ? st : vt_meshio_tok_double(t, what, x, err);
}

enum vt_status vt_meshio_next_long(struct vt_meshio_tok *t, const char *what,
                                   long long *x, struct vt_error *err)
{
    enum vt_status st = need_token(t, what, err);
    return st ? st : vt_meshio_tok_long(t, what, x, err);
}

enum vt_status vt_meshio_next_count(struct vt_meshio_tok *t, const char *what, vt_idx *n,
                                    struct vt_error *err)
{
    long long x = 0;
    enum vt_status st = vt_meshio_next_long(t, what, &x, err);
    if (st)
        return st;
    if (x < 0)
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: %s: negative count %lld", t->path,
                            t->line, what, x);
    if (x > VT_MESHIO_MAX_COUNT)
        return vt_error_set(err, VT_ETOOLARGE,
                            "%s:%ld: %s: count %lld exceeds the limit %d", t->path,
                            t->line, what, x, VT_MESHIO_MAX_COUNT);
    *n = (vt_idx)x;
    return VT_OK;
}

const char *vt_meshio_strerror(int e, struct vt_meshio_errbuf *b)
{
    /* XSI strerror_r (no _GNU_SOURCE here): fills the buffer, returns 0. */
    if (strerror_r(e, b->s, sizeof b->s) != 0)
        snprintf(b->s, sizeof b->s, "error %d", e);
    return b->s;
}

enum vt_status vt_meshio_grow(void **p, size_t *cap, size_t need, size_t elem)
{
    if (need <= *cap)
        return VT_OK;
    size_t c = *cap ? *cap : 1024;
    while (c < need)
        c *= 2;
    if (c > SIZE_MAX / elem)
        return VT_ENOMEM;
    void *q = realloc(*p, c * elem);
    if (!q)
        return VT_ENOMEM;
    *p = q;
    *cap = c;
    return VT_OK;
}
