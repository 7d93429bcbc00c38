/* Mesh files, the dispatcher: the format of a path from its extension,
 * then the reader or writer of that format (vtu.c, msh.c, medit.c); see
 * meshio.h.  What the formats share is meshio_util.c.
 */
#include "meshio.h"

#include <stdlib.h>
#include <strings.h>
#include <unistd.h>

#include "meshio_util.h"

/* ---- dispatch ---------------------------------------------------------- */

enum vt_status vt_meshio_write(const char *path, const struct vt_mesh *m,
                               const double xf[3][4], const double *quality,
                               const double *nonconf, struct vt_error *err)
{
    const char *ext = vt_meshio_extension(path);
    if (!strcasecmp(ext, "vtu"))
        return vt_meshio_write_vtu(path, m, xf, quality, nonconf, err);
    if (!strcasecmp(ext, "msh"))
        return vt_meshio_write_msh(path, m, xf, quality, nonconf, err);
    if (!strcasecmp(ext, "mesh"))
        return vt_meshio_write_medit(path, m, xf, quality, nonconf, err);
    return vt_error_set(err, VT_EINVAL,
                        "%s: unknown mesh format '.%s' (use .vtu, .msh or .mesh)", path,
                        ext);
}

bool vt_meshio_writes_cell_data(const char *path)
{
    const char *ext = vt_meshio_extension(path);
    return !strcasecmp(ext, "vtu") || !strcasecmp(ext, "msh");
}

enum vt_status vt_meshio_read(const char *path, struct vt_mesh **out, double shift[3],
                              struct vt_error *err)
{
    const char *ext = vt_meshio_extension(path);
    if (!strcasecmp(ext, "msh"))
        return vt_meshio_read_msh(path, out, shift, err);
    if (!strcasecmp(ext, "vtu"))
        return vt_meshio_read_vtu(path, out, shift, err);
    if (strcasecmp(ext, "mesh"))
        return vt_error_set(err, VT_EUNSUPPORTED,
                            "%s: unknown mesh format '.%s' (use .vtu, .msh or .mesh)",
                            path, ext);
    char *sol = vt_meshio_sol_path(path);
    if (!sol)
        return vt_error_set(err, VT_ENOMEM, "%s: out of memory", path);
    enum vt_status st =
        vt_meshio_read_medit(path, access(sol, F_OK) == 0 ? sol : NULL, out, shift, err);
    free(sol);
    return st;
}
