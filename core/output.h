/* Writing an adapted mesh the way users expect it: in scanner coordinates
 * (the volume's affine), with the per-tet quality and non-conformity. */
#ifndef VT_OUTPUT_H
#define VT_OUTPUT_H

#include "mesh.h"
#include "status.h"
#include "volume.h"

/* The transform from the image frame (mm, x = i*dx) to scanner coordinates:
 * the NIfTI affine composed with the inverse spacing. */
void vt_volume_frame_xf(const struct vt_volume *vol, double xf[3][4]);

/* Writes compacted mesh m to path (.vtu, .msh or .mesh + .sol), in scanner
 * coordinates when vol is given (else the image frame), with cell data
 * quality and nonconformity computed from the vertex metrics. */
enum vt_status vt_output_write(const char *path, const struct vt_mesh *m,
                               const struct vt_volume *vol, struct vt_error *err);

/* Maps the vertices of a mesh read from a file written by vt_output_write
 * (scanner coordinates, translated by -shift by the reader) back to vol's
 * image frame, and sets its box to vol's.  VT_EINVAL for a singular
 * affine. */
enum vt_status vt_mesh_to_image_frame(struct vt_mesh *m, const struct vt_volume *vol,
                                      const double shift[3]);

#endif
