/* voxtet adapt: adapt a Medit mesh of a box to the tensor metric of its .sol,
 * as mmg3d does, so voxtet can be compared with other remeshers on the same
 * input.  The metric is resampled once onto a regular grid (background.h). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "adapt.h"
#include "background.h"
#include "cmd_util.h"
#include "commands.h"
#include "meshio.h"
#include "output.h"
#include "paramjson.h"

/* A given metric is judged by the conformity of the mesh to it alone (the
 * UGAWG benchmark, tests/bench/ugawg.py): collapsing the edges under 0.77
 * rather than Table I's 0.7 leaves a mesh with a mean length near 1 where
 * 0.7 leaves one of 0.91-0.97, so 20-28% fewer tets with more of them in
 * band, a better worst quality and a lower non-conformity on all three
 * cases (README, "A given metric").  An image's mesh keeps 0.7: at a given
 * TELM it is judged by its fit of the image, which the denser mesh wins. */
#define SRV_ADAPT_COARSEN_LEN 0.77
/* For the same reason the shape phase works on the tets under 0.45 rather
 * than 0.4: the worst tet of a UGAWG mesh is often one of the few between
 * the two, which the image meshing's phase leaves alone (README, "A given
 * metric", with the measured worst qualities). */
#define SRV_ADAPT_SHAPE_QUALITY 0.45
/* The swap, move and coarsening passes of meshes of 10,000 vertices or
 * candidates and more run in slabs on the threads (adapt.c): the UGAWG
 * polar loops take 0.81-0.87 of the time (README, "A given metric").
 * Image meshing keeps its 1,000,000, which only a dual-grid start
 * reaches: with 10,000 the isotropic trunk phantom at a target of 5,000
 * tets ended at 4,071 after its corrections (5,046 with 1,000,000). */
#define SRV_ADAPT_BULK_MIN 10000
/* The background is the P1 interpolant of the vertex metrics resampled on
 * the grid, smooth at the grid's scale: lengths are integrated with
 * strides of up to two cells where the point lengths at a stride's ends
 * agree within 25% (edgelength.h).  On the UGAWG cases that is 15-20% less
 * time with the same conformity (README, "A given metric"). */
#define SRV_ADAPT_WALK_CELLS 2
/* A split whose point lies within coarsen_len of a vertex of the edge's
 * shell makes the shell that vertex's fan (vt_op_split): in the UGAWG
 * polar-2 loop 78% of the vertices of a pass's second refinement were
 * merged away by the coarsening after it, and the loops take 0.89-0.94 of
 * the time with the same targets met (README, "A given metric").  Image
 * meshing leaves it off: there it fitted the small sphere phantoms worse
 * and made the corrections of a target dearer next to the run they
 * correct (README, the split rules). */
#define SRV_ADAPT_SPLIT_FAN true

static void usage(FILE *f)
{
    fprintf(
        f,
        "usage: voxtet adapt IN.mesh --sol IN.sol -o OUT.{mesh,vtu,msh} [--grid N]\n"
        "         [--json] [--quiet] [loop parameters]\n"
        "  --grid N   points of the background grid along the longest side (128)\n"
        "  --walk-cells N  lengths integrated in strides of up to N grid cells where\n"
        "             the metric is smooth along the edge, 1 = every cell (%d)\n"
        "  (here --coarsen-len defaults to %g, not the image meshing's 0.7,\n"
        "  --shape-quality to %g, not 0.4, --bulk-min to %d, not 1000000, and\n"
        "  --split-fan to %s, not false)\n\n",
        SRV_ADAPT_WALK_CELLS, SRV_ADAPT_COARSEN_LEN, SRV_ADAPT_SHAPE_QUALITY,
        SRV_ADAPT_BULK_MIN, SRV_ADAPT_SPLIT_FAN ? "true" : "false");
    srv_cli_param_help(f);
}

int srv_cmd_adapt(int argc, char **argv)
{
    const char *in = NULL, *sol = NULL, *out = NULL;
    bool json = false, quiet = false;
    int grid = 128, walk_cells = SRV_ADAPT_WALK_CELLS;
    struct vt_params p;
    srv_cli_params_default(&p);
    p.coarsen_len = SRV_ADAPT_COARSEN_LEN;
    p.shape_quality = SRV_ADAPT_SHAPE_QUALITY;
    p.bulk_min = SRV_ADAPT_BULK_MIN;
    p.split_fan = SRV_ADAPT_SPLIT_FAN;
    for (int i = 1; i < argc; i++) {
        int r = srv_cli_param(&p, argc, argv, &i);
        if (r < 0)
            return 2;
        if (r > 0)
            continue;
        if (!strcmp(argv[i], "-o") && i + 1 < argc) {
            out = argv[++i];
        } else if (!strcmp(argv[i], "--sol") && i + 1 < argc) {
            sol = argv[++i];
        } else if (!strcmp(argv[i], "--grid") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &grid) || grid < 2 || grid > 1024) {
                fprintf(stderr, "voxtet adapt: --grid needs an integer from 2 to 1024\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--walk-cells") && i + 1 < argc) {
            if (!srv_parse_int(argv[++i], &walk_cells) || walk_cells < 1 ||
                walk_cells > 8) {
                fprintf(stderr,
                        "voxtet adapt: --walk-cells needs an integer from 1 to 8\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--json")) {
            json = true;
        } else if (!strcmp(argv[i], "--quiet")) {
            quiet = true;
        } else {
            int a = srv_cli_positional("adapt", argv[i], &in);
            if (a != SRV_ARG_OK) {
                usage(a == SRV_ARG_HELP ? stdout : stderr);
                return a == SRV_ARG_HELP ? 0 : 2;
            }
        }
    }
    if (!in || !sol || !out) {
        usage(stderr);
        return 2;
    }
    struct vt_error err = {0};
    if (vt_params_validate(&p, &err) != VT_OK) {
        fprintf(stderr, "voxtet adapt: %s\n", err.msg);
        return 2;
    }
    struct vt_mesh *m = NULL;
    struct vt_background bg = {0};
    double shift[3];
    int rc = 1;
    if (vt_meshio_read_medit(in, sol, &m, shift, &err) != VT_OK) {
        fprintf(stderr, "voxtet adapt: %s\n", err.msg);
        return 1;
    }
    if (vt_background_from_mesh(m, grid, p.threads, &bg, &err) != VT_OK) {
        fprintf(stderr, "voxtet adapt: %s\n", err.msg);
        goto done;
    }
    bg.field->walk_cells = walk_cells;
    struct srv_progress pr = {isatty(2) != 0, quiet};
    /* quiet: no hook, so the loop makes only the reports it reads itself */
    struct vt_adapt_hooks hooks = {.progress = quiet ? NULL : srv_progress_print,
                                   .user = &pr};
    struct vt_stats st;
    if (vt_adapt_mesh(m, bg.field, NULL, &p, &hooks, &st, &err) != VT_OK) {
        fprintf(stderr, "voxtet adapt: %s\n", err.msg);
        goto done;
    }
    /* back to the input's frame: the reader moved the box to the origin */
    double xf[3][4] = {{1, 0, 0, shift[0]}, {0, 1, 0, shift[1]}, {0, 0, 1, shift[2]}};
    double *q = NULL, *nc = NULL;
    if (vt_meshio_writes_cell_data(out)) {
        q = calloc((size_t)m->nt + 1, sizeof *q);
        nc = calloc((size_t)m->nt + 1, sizeof *nc);
        if (!q || !nc) {
            fprintf(stderr, "voxtet adapt: out of memory\n");
            free(q);
            free(nc);
            goto done;
        }
        vt_mesh_cell_measures(m, q, nc);
    }
    enum vt_status ws = vt_meshio_write(out, m, (const double(*)[4])xf, q, nc, &err);
    free(q);
    free(nc);
    if (ws != VT_OK) {
        fprintf(stderr, "voxtet adapt: %s\n", err.msg);
        goto done;
    }
    if (json) {
        srv_print_json(srv_stats_to_json(&st));
    }
    rc = 0;
done:
    vt_background_cleanup(&bg);
    vt_mesh_destroy(m);
    return rc;
}
