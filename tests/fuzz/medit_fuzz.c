/* libFuzzer target: the Medit reader, vt_meshio_read_medit().
 *
 * An input is a .mesh text, optionally followed by a line "#SOL" and the
 * text of its .sol (the reader takes the two files together); both go in
 * as memfds.  Checked besides memory safety: a failure has a message and
 * no mesh; a success is a mesh whose tets index existing vertices and
 * whose coordinates and metric entries are finite.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <unistd.h>

#include "fuzz_util.h"
#include "mesh.h"
#include "meshio.h"

static int fuzz_medit(const uint8_t *data, size_t n)
{
    static const char sep[] = "\n#SOL\n";
    size_t mesh_n = n, sol_off = n;
    for (size_t i = 0; i + sizeof sep - 1 <= n; i++)
        if (memcmp(data + i, sep, sizeof sep - 1) == 0) {
            mesh_n = i + 1;
            sol_off = i + sizeof sep - 1;
            break;
        }
    char mpath[64], spath[64];
    int mfd = fuzz_memfile(data, mesh_n, mpath), sfd = -1;
    if (mfd < 0)
        return 0;
    if (sol_off < n || mesh_n < n) {
        sfd = fuzz_memfile(data + sol_off, n - sol_off, spath);
        if (sfd < 0) {
            close(mfd);
            return 0;
        }
    }
    struct vt_mesh *m = NULL;
    struct vt_error err;
    vt_error_clear(&err);
    double shift[3];
    enum vt_status st =
        vt_meshio_read_medit(mpath, sfd >= 0 ? spath : NULL, &m, shift, &err);
    close(mfd);
    if (sfd >= 0)
        close(sfd);
    if (st != VT_OK) {
        FUZZ_CHECK(m == NULL);
        FUZZ_CHECK(err.msg[0] != '\0');
        return 0;
    }
    FUZZ_CHECK(m != NULL);
    /* A fresh read has no free tet slots, so every tet is live. */
    FUZZ_CHECK(m->nt_free == 0);
    for (vt_idx t = 0; t < m->nt; t++)
        for (int k = 0; k < 4; k++)
            FUZZ_CHECK(m->tv[4 * t + k] >= 0 && m->tv[4 * t + k] < m->nv);
    for (vt_idx v = 0; v < m->nv; v++) {
        for (int d = 0; d < 3; d++)
            FUZZ_CHECK(isfinite(m->xyz[3 * v + d]));
        for (int d = 0; d < 6; d++)
            FUZZ_CHECK(isfinite(m->met[6 * v + d]));
    }
    vt_mesh_destroy(m);
    return 1;
}

#ifndef FUZZ_NO_ENTRY
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n)
{
    fuzz_medit(data, n);
    return 0;
}
#endif
