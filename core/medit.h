/* The Medit .mesh + .sol reader and writer (see meshio.h for the layout, the
 * conventions of every writer and reader, and their statuses). */
#ifndef VT_MEDIT_H
#define VT_MEDIT_H

#include "mesh.h"
#include "status.h"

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

#endif
