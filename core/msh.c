/* Gmsh MSH 4.1, ASCII; see meshio.h for the layout.
 *
 * The writer emits the smallest file Gmsh 4 and meshio accept as a volume
 * mesh: one volume entity (tag 1) without boundary entities, one node block
 * and one element block of type 4, node and element tags 1..n in our order,
 * so a tag is our index + 1.  Gmsh's 4-node tetrahedron has the reference
 * vertices (0,0,0) (1,0,0) (0,1,0) (0,0,1), the same positive orientation as
 * ours, so connectivity is copied as is.  Fields are $NodeData/$ElementData
 * views with the usual tags (name; time 0; step 0, components, count), one
 * tag per line as Gmsh writes them.
 *
 * The reader accepts what we write plus what Gmsh writes for a volume mesh:
 * several node and element blocks, tags in any order as long as the node
 * tags are 1..numNodes, element types other than tets skipped, unknown
 * sections and views skipped.  Binary files and parametric nodes are
 * refused as unsupported.
 */
#include "msh.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "meshio_util.h"

/* ---- writer -------------------------------------------------------------- */

static void write_view(struct vt_meshio_out *o, const char *sec, const char *name,
                       int ncomp, vt_idx n)
{
    vt_meshio_out_printf(o, "$%s\n1\n\"%s\"\n1\n0\n3\n0\n%d\n%d\n", sec, name, ncomp,
                         (int)n);
}

static void write_cell_view(struct vt_meshio_out *o, const char *name, const double *a,
                            vt_idx nt)
{
    if (!a)
        return;
    write_view(o, "ElementData", name, 1, nt);
    for (vt_idx t = 0; t < nt; t++)
        vt_meshio_out_printf(o, "%d %.17g\n", (int)t + 1, a[t]);
    vt_meshio_out_printf(o, "$EndElementData\n");
}

static void write_msh(struct vt_meshio_out *o, const struct vt_mesh *m,
                      const struct vt_meshio_xf *x, const double *quality,
                      const double *nonconf)
{
    double lo[3] = {INFINITY, INFINITY, INFINITY},
           hi[3] = {-INFINITY, -INFINITY, -INFINITY};
    for (vt_idx v = 0; v < m->nv; v++) {
        double q[3];
        vt_meshio_xf_point(x, &m->xyz[3 * v], q);
        for (int d = 0; d < 3; d++) {
            lo[d] = fmin(lo[d], q[d]);
            hi[d] = fmax(hi[d], q[d]);
        }
    }
    int nv = (int)m->nv, nt = (int)m->nt;
    vt_meshio_out_printf(o, "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n");
    vt_meshio_out_printf(o,
                         "$Entities\n0 0 0 1\n1 %.17g %.17g %.17g %.17g %.17g %.17g 0 0\n"
                         "$EndEntities\n",
                         lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
    vt_meshio_out_printf(o, "$Nodes\n1 %d 1 %d\n3 1 0 %d\n", nv, nv, nv);
    for (int v = 0; v < nv; v++)
        vt_meshio_out_printf(o, "%d\n", v + 1);
    for (vt_idx v = 0; v < m->nv; v++) {
        double q[3];
        vt_meshio_xf_point(x, &m->xyz[3 * v], q);
        vt_meshio_out_printf(o, "%.17g %.17g %.17g\n", q[0], q[1], q[2]);
    }
    vt_meshio_out_printf(o, "$EndNodes\n$Elements\n1 %d 1 %d\n3 1 4 %d\n", nt, nt, nt);
    for (vt_idx t = 0; t < m->nt; t++) {
        vt_idx q[4];
        vt_meshio_xf_tet(x, m, t, q);
        vt_meshio_out_printf(o, "%d %d %d %d %d\n", (int)t + 1, (int)q[0] + 1,
                             (int)q[1] + 1, (int)q[2] + 1, (int)q[3] + 1);
    }
    vt_meshio_out_printf(o, "$EndElements\n");
    write_view(o, "NodeData", "intensity", 1, m->nv);
    for (vt_idx v = 0; v < m->nv; v++)
        vt_meshio_out_printf(o, "%d %.9g\n", (int)v + 1, (double)m->val[v]);
    vt_meshio_out_printf(o, "$EndNodeData\n");
    write_view(o, "NodeData", "metric", 9, m->nv);
    for (vt_idx v = 0; v < m->nv; v++) {
        double t[9];
        vt_meshio_xf_metric(x, &m->met[6 * v], t);
        vt_meshio_out_printf(o, "%d", (int)v + 1);
        for (int k = 0; k < 9; k++)
            vt_meshio_out_printf(o, " %.17g", t[k]);
        vt_meshio_out_printf(o, "\n");
    }
    vt_meshio_out_printf(o, "$EndNodeData\n");
    write_cell_view(o, "quality", quality, m->nt);
    write_cell_view(o, "nonconformity", nonconf, m->nt);
}

enum vt_status vt_meshio_write_msh(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err)
{
    struct vt_meshio_xf x;
    struct vt_meshio_out o;
    enum vt_status st = vt_meshio_check_writable(m, path, err);
    if (st || (st = vt_meshio_xf_init(&x, xf, path, err)) ||
        (st = vt_meshio_out_open(&o, path, err)))
        return st;
    write_msh(&o, m, &x, quality, nonconf);
    if ((st = vt_meshio_out_finish(&o, err)) == VT_OK)
        st = vt_meshio_out_commit(&o, err);
    return st;
}

/* ---- reader -------------------------------------------------------------- */

struct msh {
    struct vt_meshio_tok t;
    /* nodes in file order, then permuted to tag order */
    long long *ntag;
    size_t ntag_cap;
    double *xyz;
    size_t xyz_cap;
    vt_idx nv;
    int seen_nodes, seen_elems;
    long long *tv; /* node tags as read */
    size_t tv_cap;
    vt_idx nt;
    float *val;
    double *met;
};

static enum vt_status expect(struct vt_meshio_tok *t, const char *word,
                             struct vt_error *err)
{
    enum vt_status st = vt_meshio_tok_next(t, err);
    if (st)
        return st;
    if (t->eof || strcmp(t->buf, word))
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: expected %s, found '%s'", t->path,
                            t->line, word, t->eof ? "end of file" : t->buf);
    return VT_OK;
}

static enum vt_status read_format(struct vt_meshio_tok *t, struct vt_error *err)
{
    double version;
    long long type, size;
    enum vt_status st;
    if ((st = vt_meshio_next_double(t, "$MeshFormat version", &version, err)) ||
        (st = vt_meshio_next_long(t, "$MeshFormat file type", &type, err)) ||
        (st = vt_meshio_next_long(t, "$MeshFormat data size", &size, err)))
        return st;
    if (version != 4.1)
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s:%ld: MSH version %g: only 4.1 is read", t->path, t->line,
                            version);
    if (type != 0)
        return vt_error_set(err, VT_EUNSUPPORTED, "%s:%ld: binary MSH is not supported",
                            t->path, t->line);
    return expect(t, "$EndMeshFormat", err);
}

/* Sorts the nodes into tag order; tags must be a permutation of 1..nv. */
static enum vt_status nodes_by_tag(struct msh *r, struct vt_error *err)
{
    double *xyz = malloc(3 * (size_t)r->nv * sizeof *xyz + 1);
    uint8_t *seen = calloc((size_t)r->nv + 1, 1);
    enum vt_status st = VT_OK;
    if (!xyz || !seen) {
        st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", r->t.path);
        goto done;
    }
    for (vt_idx i = 0; i < r->nv; i++) {
        long long tag = r->ntag[i];
        if (tag < 1 || tag > r->nv || seen[tag - 1]) {
            st = vt_error_set(err, VT_EFORMAT,
                              "%s: node tag %lld: the tags must be 1..%d, each once",
                              r->t.path, tag, (int)r->nv);
            goto done;
        }
        seen[tag - 1] = 1;
        memcpy(&xyz[3 * (tag - 1)], &r->xyz[3 * (size_t)i], 3 * sizeof *xyz);
    }
    free(r->xyz);
    r->xyz = xyz;
    xyz = NULL;
done:
    free(xyz);
    free(seen);
    return st;
}

static enum vt_status read_nodes(struct msh *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    vt_idx nblocks, total;
    long long lo, hi;
    enum vt_status st;
    if ((st = vt_meshio_next_count(t, "$Nodes numEntityBlocks", &nblocks, err)) ||
        (st = vt_meshio_next_count(t, "$Nodes numNodes", &total, err)) ||
        (st = vt_meshio_next_long(t, "$Nodes minNodeTag", &lo, err)) ||
        (st = vt_meshio_next_long(t, "$Nodes maxNodeTag", &hi, err)))
        return st;
    size_t nread = 0;
    for (vt_idx b = 0; b < nblocks; b++) {
        long long dim, tag, param;
        vt_idx n;
        if ((st = vt_meshio_next_long(t, "$Nodes entityDim", &dim, err)) ||
            (st = vt_meshio_next_long(t, "$Nodes entityTag", &tag, err)) ||
            (st = vt_meshio_next_long(t, "$Nodes parametric", &param, err)) ||
            (st = vt_meshio_next_count(t, "$Nodes numNodesInBlock", &n, err)))
            return st;
        if (param != 0)
            return vt_error_set(err, VT_EUNSUPPORTED,
                                "%s:%ld: parametric nodes are not supported", t->path,
                                t->line);
        if ((size_t)n > (size_t)total - nread)
            return vt_error_set(err, VT_EFORMAT,
                                "%s:%ld: the node blocks hold more than numNodes = %d",
                                t->path, t->line, (int)total);
        for (vt_idx i = 0; i < n; i++) {
            if (vt_meshio_grow((void **)&r->ntag, &r->ntag_cap, nread + i + 1,
                               sizeof(long long)))
                return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
            if ((st = vt_meshio_next_long(t, "$Nodes nodeTag", &r->ntag[nread + i], err)))
                return st;
        }
        for (size_t k = 0; k < 3 * (size_t)n; k++) {
            if (vt_meshio_grow((void **)&r->xyz, &r->xyz_cap, 3 * nread + k + 1,
                               sizeof(double)))
                return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
            if ((st = vt_meshio_next_double(t, "$Nodes coordinate",
                                            &r->xyz[3 * nread + k], err)))
                return st;
        }
        nread += (size_t)n;
    }
    if (nread != (size_t)total)
        return vt_error_set(err, VT_EFORMAT,
                            "%s:%ld: numNodes = %d but the blocks hold %zu", t->path,
                            t->line, (int)total, nread);
    r->nv = total;
    if ((st = nodes_by_tag(r, err)))
        return st;
    return expect(t, "$EndNodes", err);
}

/* Nodes per element of the types a volume mesh file may carry. */
static int type_nodes(long long type)
{
    switch (type) {
    case 1:
        return 2; /* line */
    case 2:
        return 3; /* triangle */
    case 3:
        return 4; /* quadrangle */
    case 4:
        return 4; /* tetrahedron */
    case 5:
        return 8; /* hexahedron */
    case 6:
        return 6; /* prism */
    case 7:
        return 5; /* pyramid */
    case 15:
        return 1; /* point */
    default:
        return 0;
    }
}

static enum vt_status read_elements(struct msh *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    vt_idx nblocks, total;
    long long lo, hi, x;
    enum vt_status st;
    if ((st = vt_meshio_next_count(t, "$Elements numEntityBlocks", &nblocks, err)) ||
        (st = vt_meshio_next_count(t, "$Elements numElements", &total, err)) ||
        (st = vt_meshio_next_long(t, "$Elements minElementTag", &lo, err)) ||
        (st = vt_meshio_next_long(t, "$Elements maxElementTag", &hi, err)))
        return st;
    size_t nread = 0;
    for (vt_idx b = 0; b < nblocks; b++) {
        long long dim, tag, type;
        vt_idx n;
        if ((st = vt_meshio_next_long(t, "$Elements entityDim", &dim, err)) ||
            (st = vt_meshio_next_long(t, "$Elements entityTag", &tag, err)) ||
            (st = vt_meshio_next_long(t, "$Elements elementType", &type, err)) ||
            (st = vt_meshio_next_count(t, "$Elements numElementsInBlock", &n, err)))
            return st;
        int nn = type_nodes(type);
        if (!nn)
            return vt_error_set(err, VT_EUNSUPPORTED, "%s:%ld: element type %lld",
                                t->path, t->line, type);
        if ((size_t)n > (size_t)total - nread)
            return vt_error_set(
                err, VT_EFORMAT,
                "%s:%ld: the element blocks hold more than numElements = %d", t->path,
                t->line, (int)total);
        for (vt_idx i = 0; i < n; i++) {
            if ((st = vt_meshio_next_long(t, "$Elements elementTag", &x, err)))
                return st;
            if (type == 4 && vt_meshio_grow((void **)&r->tv, &r->tv_cap,
                                            4 * (size_t)r->nt + 4, sizeof(long long)))
                return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
            for (int k = 0; k < nn; k++) {
                if ((st = vt_meshio_next_long(t, "$Elements nodeTag", &x, err)))
                    return st;
                if (type == 4)
                    r->tv[4 * (size_t)r->nt + k] = x;
            }
            if (type == 4 && ++r->nt > VT_MESHIO_MAX_COUNT)
                return vt_error_set(err, VT_ETOOLARGE, "%s: more than %d tetrahedra",
                                    t->path, VT_MESHIO_MAX_COUNT);
        }
        nread += (size_t)n;
    }
    if (nread != (size_t)total)
        return vt_error_set(err, VT_EFORMAT,
                            "%s:%ld: numElements = %d but the blocks hold %zu", t->path,
                            t->line, (int)total, nread);
    return expect(t, "$EndElements", err);
}

/* Skips to $End<name>. */
static enum vt_status skip_to_end(struct vt_meshio_tok *t, const char *name,
                                  struct vt_error *err)
{
    char end[sizeof t->buf + 4];
    snprintf(end, sizeof end, "$End%s", name);
    for (;;) {
        enum vt_status st = vt_meshio_tok_next(t, err);
        if (st)
            return st;
        if (t->eof)
            return vt_error_set(err, VT_EFORMAT, "%s: end of file before %s", t->path,
                                end);
        if (!strcmp(t->buf, end))
            return VT_OK;
    }
}

/* A $NodeData view: "intensity" (1 component) and "metric" (9) are kept. */
static enum vt_status read_node_data(struct msh *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    enum vt_status st;
    long long ns, nr, ni, x;
    double y;
    char name[sizeof t->buf] = "";
    long long itag[3] = {0, 0, 0};
    if (!r->seen_nodes)
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: $NodeData before $Nodes", t->path,
                            t->line);
    if ((st = vt_meshio_next_long(t, "$NodeData numStringTags", &ns, err)))
        return st;
    for (long long i = 0; i < ns; i++) {
        if ((st = vt_meshio_tok_next(t, err)))
            return st;
        if (t->eof)
            return vt_error_set(err, VT_EFORMAT, "%s: end of file in $NodeData", t->path);
        if (i == 0)
            strcpy(name, t->buf);
    }
    if ((st = vt_meshio_next_long(t, "$NodeData numRealTags", &nr, err)))
        return st;
    for (long long i = 0; i < nr; i++)
        if ((st = vt_meshio_next_double(t, "$NodeData real tag", &y, err)))
            return st;
    if ((st = vt_meshio_next_long(t, "$NodeData numIntegerTags", &ni, err)))
        return st;
    for (long long i = 0; i < ni; i++) {
        if ((st = vt_meshio_next_long(t, "$NodeData integer tag", &x, err)))
            return st;
        if (i < 3)
            itag[i] = x;
    }
    int intensity = !strcmp(name, "intensity") && itag[1] == 1;
    int metric = !strcmp(name, "metric") && itag[1] == 9;
    if (!intensity && !metric)
        return skip_to_end(t, "NodeData", err);
    if (ni < 3 || itag[2] != r->nv)
        return vt_error_set(err, VT_EFORMAT,
                            "%s:%ld: view '%s' has %lld values but there are %d nodes",
                            t->path, t->line, name, itag[2], (int)r->nv);
    if (intensity ? r->val != NULL : r->met != NULL)
        return vt_error_set(err, VT_EFORMAT, "%s:%ld: a second view '%s'", t->path,
                            t->line, name);
    float *val = intensity ? malloc((size_t)r->nv * sizeof *val + 1) : NULL;
    double *met = metric ? malloc(6 * (size_t)r->nv * sizeof *met + 1) : NULL;
    if (intensity)
        r->val = val;
    else
        r->met = met;
    if (!val && !met)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", t->path);
    for (vt_idx i = 0; i < r->nv; i++) {
        if ((st = vt_meshio_next_long(t, "$NodeData nodeTag", &x, err)))
            return st;
        if (x < 1 || x > r->nv)
            return vt_error_set(err, VT_ERANGE,
                                "%s:%ld: node tag %lld out of range 1..%d", t->path,
                                t->line, x, (int)r->nv);
        double c[9];
        for (int k = 0; k < (intensity ? 1 : 9); k++)
            if ((st = vt_meshio_next_double(t, "$NodeData value", &c[k], err)))
                return st;
        if (intensity) {
            val[x - 1] = (float)c[0];
            continue;
        }
        double *m = &met[6 * (x - 1)];
        m[0] = c[0], m[1] = c[1], m[2] = c[2], m[3] = c[4], m[4] = c[5], m[5] = c[8];
        if (!vt_meshio_spd(m))
            return vt_error_set(err, VT_ERANGE,
                                "%s:%ld: node %lld: the metric is not symmetric positive "
                                "definite",
                                t->path, t->line, x);
    }
    return expect(t, "$EndNodeData", err);
}

static enum vt_status parse_msh(struct msh *r, struct vt_error *err)
{
    struct vt_meshio_tok *t = &r->t;
    int seen_format = 0;
    for (;;) {
        enum vt_status st = vt_meshio_tok_next(t, err);
        if (st)
            return st;
        if (t->eof)
            break;
        if (t->buf[0] != '$')
            return vt_error_set(err, VT_EFORMAT,
                                "%s:%ld: expected a $Section, found '%s'", t->path,
                                t->line, t->buf);
        const char *sec = t->buf + 1;
        if (!seen_format && strcmp(sec, "MeshFormat"))
            return vt_error_set(err, VT_EFORMAT,
                                "%s:%ld: the file must begin with $MeshFormat", t->path,
                                t->line);
        if (!strcmp(sec, "MeshFormat")) {
            if (seen_format++)
                return vt_error_set(err, VT_EFORMAT, "%s:%ld: a second $MeshFormat",
                                    t->path, t->line);
            st = read_format(t, err);
        } else if (!strcmp(sec, "Nodes") || !strcmp(sec, "Elements")) {
            int nodes = !strcmp(sec, "Nodes");
            int *seen = nodes ? &r->seen_nodes : &r->seen_elems;
            if (*seen)
                return vt_error_set(err, VT_EFORMAT, "%s:%ld: a second $%s", t->path,
                                    t->line, nodes ? "Nodes" : "Elements");
            *seen = 1;
            st = nodes ? read_nodes(r, err) : read_elements(r, err);
        } else if (!strcmp(sec, "NodeData")) {
            st = read_node_data(r, err);
        } else {
            char name[sizeof t->buf];
            strcpy(name, sec);
            st = skip_to_end(t, name, err);
        }
        if (st)
            return st;
    }
    if (!r->seen_nodes)
        return vt_error_set(err, VT_EFORMAT, "%s: no $Nodes section", t->path);
    if (!r->seen_elems)
        return vt_error_set(err, VT_EFORMAT, "%s: no $Elements section", t->path);
    return VT_OK;
}

enum vt_status vt_meshio_read_msh(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err)
{
    struct msh r;
    memset(&r, 0, sizeof r);
    vt_idx *tv = NULL;
    enum vt_status st;
    r.t.f = fopen(path, "rb");
    if (!r.t.f)
        return vt_error_set(err, VT_EIO, "cannot open %s: %s", path,
                            VT_MESHIO_STRERROR(errno));
    r.t.path = path;
    r.t.line = 1;
    if ((st = parse_msh(&r, err)))
        goto fail;
    tv = malloc(4 * (size_t)r.nt * sizeof *tv + 1);
    if (!tv) {
        st = vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
        goto fail;
    }
    for (size_t k = 0; k < 4 * (size_t)r.nt; k++) {
        if (r.tv[k] < 1 || r.tv[k] > r.nv) {
            st = vt_error_set(err, VT_ERANGE,
                              "%s: tetrahedron %zu: node tag %lld out of range 1..%d",
                              path, k / 4 + 1, r.tv[k], (int)r.nv);
            goto fail;
        }
        tv[k] = (vt_idx)(r.tv[k] - 1);
    }
    st = vt_meshio_build(r.nv, r.xyz, r.met, r.val, r.nt, tv, out, shift, path, err);
fail:
    fclose(r.t.f);
    free(tv);
    free(r.val);
    free(r.met);
    free(r.tv);
    free(r.xyz);
    free(r.ntag);
    return st;
}
