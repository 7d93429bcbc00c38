/* Mesh output in scanner coordinates with cell measures; see output.h. */
#include "output.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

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

enum vt_status vt_mesh_to_image_frame(struct vt_mesh *m, const struct vt_volume *vol,
                                      const double shift[3])
{
    double a[3][4], inv[3][3];
    vt_volume_frame_xf(vol, a);
    double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
                 a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                 a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    if (!(fabs(det) > 0))
        return VT_EINVAL;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            int i1 = (j + 1) % 3, i2 = (j + 2) % 3, j1 = (i + 1) % 3, j2 = (i + 2) % 3;
            inv[i][j] = (a[i1][j1] * a[i2][j2] - a[i1][j2] * a[i2][j1]) / det;
        }
    for (vt_idx v = 0; v < m->nv; v++) {
        double s[3], x[3];
        for (int d = 0; d < 3; d++)
            s[d] = m->xyz[3 * v + d] + shift[d] - a[d][3];
        for (int d = 0; d < 3; d++)
            x[d] = inv[d][0] * s[0] + inv[d][1] * s[1] + inv[d][2] * s[2];
        memcpy(&m->xyz[3 * v], x, sizeof x);
    }
    vt_volume_box(vol, m->box_hi);
    return VT_OK;
}
