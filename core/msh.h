/* The Gmsh MSH 4.1 reader and writer (see meshio.h for the layout, the
 * conventions of every writer and reader, and their statuses). */
#ifndef VT_MSH_H
#define VT_MSH_H

#include "mesh.h"
#include "status.h"

enum vt_status vt_meshio_write_msh(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err);
/* Reads the MSH 4.1 ASCII layout we write: $Nodes, the 4-node tets of
 * $Elements (other element types are skipped), $NodeData "intensity" and
 * "metric" (9 components; other views and sections are skipped). */
enum vt_status vt_meshio_read_msh(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err);

#endif
