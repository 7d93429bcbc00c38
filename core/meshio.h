/* Mesh files: VTK XML .vtu, Gmsh MSH 4.1 and Medit .mesh + .sol
 * (DESIGN.md section 7).
 *
 * Writers
 * -------
 * Every writer takes a compacted mesh (no dead vertex, no tet on the free
 * list: run vt_mesh_compact() first; anything else is refused with
 * VT_EINVAL, as is an empty mesh), an optional affine transform xf mapping
 * the image frame (mm) to scanner coordinates,
 *
 *     scanner = A * p + b,   A = xf[0..2][0..2], b = xf[0..2][3],
 *
 * (NULL: identity, the file is in the image frame) and optional per-tet
 * arrays quality[nt] and nonconf[nt] (NULL: not written).  The metric is
 * stored in the mesh in the image frame; written next to transformed points
 * it is transformed too, M' = A^-T M A^-1, so that edge lengths measured in
 * the file (e'^T M' e' with e' = A e) equal those of the mesh.  A singular A
 * is refused with VT_EINVAL.  When det A < 0 (a reflection, as in many
 * NIfTI qforms) every tet is written with its last two vertices swapped, so
 * that the tets of the file are positively oriented in the file's frame.
 *
 * A file is written under a temporary name in the target's directory
 * (path + ".tmp.XXXXXX"), flushed, fsync'ed and renamed over the target, so
 * readers never see half a file; on failure the temporary is removed and the
 * message names the path and the system error.  Files get mode 0644.
 *
 *   .vtu   UnstructuredGrid, appended raw binary, UInt64 block headers,
 *          little endian whatever the host.  Points Float64; cells Int64
 *          connectivity/offsets, UInt8 types (10, VTK_TETRA); point data
 *          "intensity" (Float32) and "metric" (Float64, 9 components, the
 *          full symmetric tensor row by row, as ParaView expects tensors);
 *          cell data "quality" and "nonconformity" (Float64) when given.
 *   .msh   Gmsh MSH 4.1 ASCII: one volume entity, node tags 1..nv, element
 *          tags 1..nt of type 4 (4-node tetrahedron, same orientation as
 *          ours), $NodeData "intensity" (1 component) and "metric"
 *          (9 components, row by row), $ElementData "quality" and
 *          "nonconformity" when given.
 *   .mesh  Medit ASCII, MeshVersionFormatted 2: Vertices with the vertex's
 *          box-plane mask (mesh.h) as reference, Tetrahedra with reference
 *          1, and Triangles for the boundary faces (outward, reference
 *          1..6 = box plane bit + 1) when the adjacency is present and
 *          consistent with the box planes; beside it a .sol (the .mesh path
 *          with ".sol" instead of ".mesh", or ".sol" appended) holding the
 *          metric as SolAtVertices type 3 in Medit's order m11 m12 m22 m13
 *          m23 m33 (that is xx xy yy xz yz zz, not ours).  Medit stores no
 *          cell data: quality and nonconf are ignored.  Both files are
 *          renamed into place only once both were written.
 *
 * ASCII reals are printed with %.17g (doubles) and %.9g (float intensities),
 * which read back bit for bit.
 *
 * Readers
 * -------
 * A reader builds a new mesh: the bounding box [lo, hi] of the vertices is
 * taken as the box, the vertices are translated by -lo so that the box is
 * [0, hi - lo] (mesh.h) and lo is reported in shift (optional), so that
 * writing with xf = [I | shift] puts the mesh back where it was.  Tets with
 * negative orientation are flipped (two vertices swapped); degenerate tets
 * (|6V| <= 1e-12 l^3, l the longest edge) are refused; the adjacency is
 * built.  Vertices and tets keep the file's order (so ids are file ids - 1);
 * vertices within vt_mesh_add_vertex's tolerance of a box plane are snapped
 * onto it; vertices used by no tet are kept.  Vertices without a metric get
 * the identity, without an intensity 0.  Counts above VT_MESHIO_MAX_COUNT
 * are refused.  Malformed input never crashes: memory grows with the data
 * actually read, not with the counts a file announces.
 *
 * Statuses of the readers: VT_EIO (cannot open or read), VT_EFORMAT
 * (malformed number, missing or duplicated section, counts that do not
 * match, sol count different from the vertex count), VT_ERANGE (vertex index
 * out of range, non-positive size, non-SPD tensor), VT_EUNSUPPORTED
 * (dimension other than 3, binary MSH, other solution types, VTU layouts
 * other than ours), VT_ETOOLARGE (a count above the limit),
 * VT_EINVALIDMESH (degenerate tet, non-manifold face), VT_ENOMEM.
 */
#ifndef VT_MESHIO_H
#define VT_MESHIO_H

#include <stdio.h>

#include "mesh.h"
#include "status.h"

/* Largest vertex or tet count a reader accepts. */
#define VT_MESHIO_MAX_COUNT 100000000

/* Writes m to path in the format given by its extension (.vtu, .msh or
 * .mesh, case-insensitive); VT_EINVAL for any other extension. */
enum vt_status vt_meshio_write(const char *path, const struct vt_mesh *m,
                               const double xf[3][4], const double *quality,
                               const double *nonconf, struct vt_error *err);

enum vt_status vt_meshio_write_vtu(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err);
enum vt_status vt_meshio_write_msh(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err);
/* Writes path (.mesh) and its .sol (see above); quality and nonconf are
 * accepted for symmetry with the other writers and ignored. */
enum vt_status vt_meshio_write_medit(const char *path, const struct vt_mesh *m,
                                     const double xf[3][4], const double *quality,
                                     const double *nonconf, struct vt_error *err);

/* Path of the .sol beside a .mesh path: malloc'ed, the caller frees; NULL
 * when out of memory. */
char *vt_meshio_sol_path(const char *mesh_path);

/* Reads a Medit .mesh and, when sol_path is not NULL, its .sol: type 1
 * (scalar size h, metric I / h^2) or type 3 (tensor, Medit order).  Comments
 * (#), keyword case and sections other than Vertices and Tetrahedra
 * (Triangles, Edges, Corners, Ridges, Required*, ...) are accepted and
 * ignored.  On success *out is a new mesh the caller destroys and shift (if
 * not NULL) receives the translation that was removed. */
enum vt_status vt_meshio_read_medit(const char *mesh_path, const char *sol_path,
                                    struct vt_mesh **out, double shift[3],
                                    struct vt_error *err);

/* Reads the MSH 4.1 ASCII layout we write: $Nodes, the 4-node tets of
 * $Elements (other element types are skipped), $NodeData "intensity" and
 * "metric" (9 components; other views and sections are skipped). */
enum vt_status vt_meshio_read_msh(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err);

/* Reads the .vtu layout we write (appended raw, UInt64 headers, little
 * endian, Float64 points, Int64 cells, all tets, optional Float32
 * "intensity" and Float64 9-component "metric"). */
enum vt_status vt_meshio_read_vtu(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err);

/* Dispatches on the extension: .mesh (with the .sol beside it when that
 * file exists), .msh, .vtu. */
enum vt_status vt_meshio_read(const char *path, struct vt_mesh **out, double shift[3],
                              struct vt_error *err);

/* ------------------------------------------------------------------------
 * Shared by core/meshio.c, core/vtu.c, core/msh.c and core/medit.c only;
 * not part of the contract for other modules.
 */

/* A file being written under a temporary name. */
struct vt_meshio_out {
    FILE *f;
    char *tmp;        /* temporary path (malloc'ed) */
    const char *path; /* target, borrowed */
    int errnum;       /* first errno of a failed write, 0 if none */
};

enum vt_status vt_meshio_out_open(struct vt_meshio_out *o, const char *path,
                                  struct vt_error *err);
/* printf into the file; a failure is remembered and reported by finish. */
void vt_meshio_out_printf(struct vt_meshio_out *o, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
void vt_meshio_out_write(struct vt_meshio_out *o, const void *buf, size_t n);
/* Flushes, fsyncs and closes; on failure removes the temporary. */
enum vt_status vt_meshio_out_finish(struct vt_meshio_out *o, struct vt_error *err);
/* Renames a finished temporary over the target; on failure removes it. */
enum vt_status vt_meshio_out_commit(struct vt_meshio_out *o, struct vt_error *err);
/* Closes (if open) and removes the temporary; safe after commit. */
void vt_meshio_out_abort(struct vt_meshio_out *o);

/* Writer preconditions: compacted, non-empty mesh. */
enum vt_status vt_meshio_check_writable(const struct vt_mesh *m, const char *path,
                                        struct vt_error *err);

/* The transform of a writer: xf (or identity) and A^-1. */
struct vt_meshio_xf {
    double a[3][4];
    double ainv[3][3];
    int flip; /* det A < 0: tets are written with two vertices swapped */
};
enum vt_status vt_meshio_xf_init(struct vt_meshio_xf *x, const double xf[3][4],
                                 const char *path, struct vt_error *err);
void vt_meshio_xf_point(const struct vt_meshio_xf *x, const double p[3], double q[3]);
/* Vertices of tet t as they go to the file, positively oriented in the
 * file's frame (0-based). */
void vt_meshio_xf_tet(const struct vt_meshio_xf *x, const struct vt_mesh *m, vt_idx t,
                      vt_idx q[4]);
/* Transformed metric as a full row-major 3x3 tensor. */
void vt_meshio_xf_metric(const struct vt_meshio_xf *x, const double met[6], double t[9]);

/* Builds a mesh from what a reader parsed (see "Readers" above).  tv is
 * modified (negative tets flipped); met (6 per vertex) and val may be NULL.
 * Indices must already be checked against nv. */
enum vt_status vt_meshio_build(vt_idx nv, double *xyz, const double *met,
                               const float *val, vt_idx nt, vt_idx *tv,
                               struct vt_mesh **out, double shift[3], const char *path,
                               struct vt_error *err);

/* true when met (xx xy xz yy yz zz) is symmetric positive definite by
 * Sylvester's criterion and finite. */
int vt_meshio_spd(const double met[6]);

/* Whitespace tokenizer over a file, with line numbers for messages. */
struct vt_meshio_tok {
    FILE *f;
    const char *path;
    long line;    /* line of the current token, 1-based */
    int comments; /* '#' starts a comment to the end of the line */
    int eof;      /* set by next when no token was left */
    int held;     /* buf holds a token given back by unget */
    char buf[256];
};
/* Next token into t->buf (a double-quoted string is one token, quotes
 * removed).  At end of file returns VT_OK with t->eof set and buf empty.
 * VT_EFORMAT for a token longer than the buffer, VT_EIO on a read error. */
enum vt_status vt_meshio_tok_next(struct vt_meshio_tok *t, struct vt_error *err);
/* Gives the current token back: the next call returns it again. */
void vt_meshio_tok_unget(struct vt_meshio_tok *t);
/* Strict conversions of t->buf; they record a message naming what was being
 * read and return the status. */
enum vt_status vt_meshio_tok_double(struct vt_meshio_tok *t, const char *what, double *x,
                                    struct vt_error *err);
enum vt_status vt_meshio_tok_long(struct vt_meshio_tok *t, const char *what, long long *x,
                                  struct vt_error *err);
/* Reads the next token as a number (a missing token is an error). */
enum vt_status vt_meshio_next_double(struct vt_meshio_tok *t, const char *what, double *x,
                                     struct vt_error *err);
enum vt_status vt_meshio_next_long(struct vt_meshio_tok *t, const char *what,
                                   long long *x, struct vt_error *err);
/* Reads a count in [0, VT_MESHIO_MAX_COUNT]. */
enum vt_status vt_meshio_next_count(struct vt_meshio_tok *t, const char *what, vt_idx *n,
                                    struct vt_error *err);

/* Text of errno value e, thread-safe (workers write meshes concurrently);
 * the text lives in the caller's struct. */
struct vt_meshio_errbuf {
    char s[128];
};
const char *vt_meshio_strerror(int e, struct vt_meshio_errbuf *b);
/* For use as a printf argument: the buffer lives until the end of the
 * enclosing block. */
#define VT_MESHIO_STRERROR(e) vt_meshio_strerror((e), &(struct vt_meshio_errbuf){{0}})

/* Grows *p (elements of elem bytes) so that it holds need elements. */
enum vt_status vt_meshio_grow(void **p, size_t *cap, size_t need, size_t elem);

#endif
