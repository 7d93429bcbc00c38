/* Mesh cut over the image slice, written as PNG with cairo; see preview.h.
 *
 * The plane x_axis = c cuts a tet in a triangle or a quadrilateral whose
 * corners are the crossings of its edges; the corners are ordered by angle
 * around their centroid, which is exact for the convex cut of a convex tet.
 */
#include "preview.h"

#include <cairo.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "adapt.h"

/* Colour ramp from red (0) to blue (1), as the paper's figures. */
static void ramp(double t, double *r, double *g, double *b)
{
    t = t < 0 ? 0 : t > 1 ? 1 : t;
    *r = 1.0 - t;
    *g = 0.3 + 0.4 * (1.0 - fabs(2 * t - 1));
    *b = t;
}

static int cmp_angle(const void *x, const void *y)
{
    const double *a = x, *b = y;
    return (a[2] > b[2]) - (a[2] < b[2]);
}

/* The cut polygon of tet t with the plane; returns the corner count (0, 3
 * or 4) with 2D corners (u, v) in pts. */
static int cut(const struct vt_mesh *m, vt_idx t, int axis, double c, double pts[4][3])
{
    static const int E[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
    int u = (axis + 1) % 3, v = (axis + 2) % 3, n = 0;
    if (axis == 1)
        u = 0, v = 2;
    for (int e = 0; e < 6; e++) {
        const double *a = &m->xyz[3 * m->tv[4 * t + E[e][0]]];
        const double *b = &m->xyz[3 * m->tv[4 * t + E[e][1]]];
        double da = a[axis] - c, db = b[axis] - c;
        if ((da < 0) == (db < 0) || da == db)
            continue;
        double s = da / (da - db);
        pts[n][0] = a[u] + s * (b[u] - a[u]);
        pts[n][1] = a[v] + s * (b[v] - a[v]);
        n++;
        if (n == 4)
            break;
    }
    if (n < 3)
        return 0;
    double cu = 0, cv = 0;
    for (int i = 0; i < n; i++)
        cu += pts[i][0] / n, cv += pts[i][1] / n;
    for (int i = 0; i < n; i++)
        pts[i][2] = atan2(pts[i][1] - cv, pts[i][0] - cu);
    qsort(pts, (size_t)n, sizeof pts[0], cmp_angle);
    return n;
}

enum vt_status vt_preview_write(const char *path, const struct vt_mesh *m,
                                const struct vt_volume *vol,
                                const struct vt_preview_opts *opts, struct vt_error *err)
{
    int axis = opts->axis;
    if (axis < 0 || axis > 2 || !(opts->at >= 0 && opts->at <= 1))
        return vt_error_set(err, VT_EINVAL,
                            "preview: axis must be 0..2 and at in [0, 1]");
    int u = axis == 0 ? 1 : 0, v = axis == 2 ? 1 : 2;
    double hi[3];
    vt_volume_box(vol, hi);
    double c = opts->at * hi[axis];
    int wpx = opts->width_px > 0 ? opts->width_px : 1024;
    double scale = wpx / hi[u];
    int hpx = (int)ceil(hi[v] * scale);
    if (hpx < 1 || hpx > 16384 || wpx > 16384)
        return vt_error_set(err, VT_EINVAL, "preview: image size %dx%d out of range", wpx,
                            hpx);
    cairo_surface_t *surf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, wpx, hpx);
    if (cairo_surface_status(surf) != CAIRO_STATUS_SUCCESS) {
        cairo_surface_destroy(surf);
        return vt_error_set(err, VT_ENOMEM, "preview: cannot create a %dx%d image", wpx,
                            hpx);
    }
    unsigned char *px = cairo_image_surface_get_data(surf);
    int stride = cairo_image_surface_get_stride(surf);
    cairo_surface_flush(surf);
    for (int y = 0; y < hpx; y++)
        for (int x = 0; x < wpx; x++) {
            double p[3];
            p[axis] = c;
            p[u] = (x + 0.5) / scale;
            p[v] = hi[v] - (y + 0.5) / scale; /* up is +v */
            float g = vt_volume_norm(vol, vt_volume_sample(vol, p));
            uint32_t k = (uint32_t)lrintf(255.0f * fminf(fmaxf(g, 0.0f), 1.0f));
            *(uint32_t *)(px + (size_t)y * stride + 4 * (size_t)x) = k << 16 | k << 8 | k;
        }
    cairo_surface_mark_dirty(surf);
    cairo_t *cr = cairo_create(surf);
    double *vals = NULL;
    if (opts->colour != VT_PREVIEW_PLAIN && !opts->cell_values) {
        vals = malloc(((size_t)m->nt + 1) * sizeof *vals);
        if (vals)
            vt_mesh_cell_measures(m, opts->colour == VT_PREVIEW_QUALITY ? vals : NULL,
                                  opts->colour == VT_PREVIEW_NONCONF ? vals : NULL);
    }
    const double *cv = opts->cell_values ? opts->cell_values : vals;
    cairo_set_line_width(cr, fmax(0.6, wpx / 1600.0));
    for (vt_idx t = 0; t < m->nt; t++) {
        if (!vt_mesh_tet_live(m, t))
            continue;
        double pts[4][3];
        int n = cut(m, t, axis, c, pts);
        if (!n)
            continue;
        for (int i = 0; i < n; i++) {
            double X = pts[i][0] * scale, Y = (hi[v] - pts[i][1]) * scale;
            if (i == 0)
                cairo_move_to(cr, X, Y);
            else
                cairo_line_to(cr, X, Y);
        }
        cairo_close_path(cr);
        if (cv) {
            double r, g, b, val = cv[t];
            /* quality in [0,1]; non-conformity mapped so 0 is blue, >= 10 red */
            double s =
                opts->colour == VT_PREVIEW_QUALITY ? val : 1.0 - fmin(val, 10.0) / 10.0;
            ramp(s, &r, &g, &b);
            cairo_set_source_rgba(cr, r, g, b, 0.35);
            cairo_fill_preserve(cr);
        }
        cairo_set_source_rgb(cr, 0.1, 0.75, 1.0);
        cairo_stroke(cr);
    }
    free(vals);
    cairo_destroy(cr);
    char *tmp = malloc(strlen(path) + 16);
    enum vt_status st = VT_OK;
    if (!tmp) {
        st = vt_error_set(err, VT_ENOMEM, "preview: out of memory");
    } else {
        snprintf(tmp, strlen(path) + 16, "%s.tmp.%ld", path, (long)getpid());
        if (cairo_surface_write_to_png(surf, tmp) != CAIRO_STATUS_SUCCESS ||
            rename(tmp, path) != 0) {
            st = vt_error_set(err, VT_EIO, "%s: cannot write the PNG: %s", path,
                              strerror(errno));
            unlink(tmp);
        }
    }
    free(tmp);
    cairo_surface_destroy(surf);
    return st;
}
