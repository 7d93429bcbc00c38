/* Mesh output in scanner coordinates with cell measures; see output.h. */
#include "output.h"

#include <stdlib.h>

#include "adapt.h"
#include "meshio.h"

void vt_volume_frame_xf(const struct vt_volume *vol, double xf[3][4])
{
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++)
            xf[r][c] = vol->affine[r][c] / vol->spacing_mm[c];
        xf[r][3] = vol->affine[r][3];
    }
}

enum vt_status vt_output_write(const char *path, const struct vt_mesh *m,
                               const struct vt_volume *vol, struct vt_error *err)
{
    double xf[3][4];
    double *q = malloc(((size_t)m->nt + 1) * sizeof *q);
    double *nc = malloc(((size_t)m->nt + 1) * sizeof *nc);
    if (!q || !nc) {
        free(q);
        free(nc);
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory for cell data", path);
    }
    vt_mesh_cell_measures(m, q, nc);
    if (vol)
        vt_volume_frame_xf(vol, xf);
    enum vt_status st =
        vt_meshio_write(path, m, vol ? (const double(*)[4])xf : NULL, q, nc, err);
    free(q);
    free(nc);
    return st;
}
