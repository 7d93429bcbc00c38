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
 * (meshio_util.h) are refused.  Malformed input never crashes: memory grows with the data
 * actually read, not with the counts a file announces.
 *
 * Statuses of the readers: VT_EIO (cannot open or read), VT_EFORMAT
 * (malformed number, missing or duplicated section, counts that do not
 * match, sol count different from the vertex count), VT_ERANGE (vertex index
 * out of range, non-positive size, non-SPD tensor), VT_EUNSUPPORTED
 * (dimension other than 3, binary MSH, other solution types, VTU layouts
 * other than ours), VT_ETOOLARGE (a count above the limit),
 * VT_EINVALIDMESH (degenerate tet, non-manifold face), VT_ENOMEM.
 *
 * The formats are one file pair each, included here so that a caller of
 * this header sees every reader and writer: vtu.c/.h, msh.c/.h and
 * medit.c/.h.  This file dispatches on the extension (meshio.c); what the
 * formats share (atomic output files, the transform, the tokenizer, the
 * mesh builder) is the toolkit below them, meshio_util.c/.h.
 */
#ifndef VT_MESHIO_H
#define VT_MESHIO_H

#include "medit.h"
#include "mesh.h"
#include "msh.h"
#include "status.h"
#include "vtu.h"

/* Writes m to path in the format given by its extension (.vtu, .msh or
 * .mesh, case-insensitive); VT_EINVAL for any other extension. */
enum vt_status vt_meshio_write(const char *path, const struct vt_mesh *m,
                               const double xf[3][4], const double *quality,
                               const double *nonconf, struct vt_error *err);

/* Whether the format vt_meshio_write() picks for path stores the per-tet
 * quality and non-conformity (.vtu and .msh do; Medit .mesh does not). */
bool vt_meshio_writes_cell_data(const char *path);

/* Dispatches on the extension: .mesh (with the .sol beside it when that
 * file exists), .msh, .vtu. */
enum vt_status vt_meshio_read(const char *path, struct vt_mesh **out, double shift[3],
                              struct vt_error *err);

#endif
