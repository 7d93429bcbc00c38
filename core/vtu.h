/* The VTK XML .vtu reader and writer (see meshio.h for the layout, the
 * conventions of every writer and reader, and their statuses). */
#ifndef VT_VTU_H
#define VT_VTU_H

#include "mesh.h"
#include "status.h"

enum vt_status vt_meshio_write_vtu(const char *path, const struct vt_mesh *m,
                                   const double xf[3][4], const double *quality,
                                   const double *nonconf, struct vt_error *err);
/* Reads the .vtu layout we write (appended raw, UInt64 headers, little
 * endian, Float64 points, Int64 cells, all tets, optional Float32
 * "intensity" and Float64 9-component "metric"). */
enum vt_status vt_meshio_read_vtu(const char *path, struct vt_mesh **out, double shift[3],
                                  struct vt_error *err);

#endif
