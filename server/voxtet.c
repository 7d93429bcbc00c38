/* voxtet: the offline tool.  Dispatches to one subcommand per file. */
#include <stdio.h>
#include <string.h>

#include "commands.h"

struct command {
    const char *name;
    int (*run)(int argc, char **argv);
    const char *summary;
};

static const struct command commands[] = {
    {"phantom", srv_cmd_phantom, "write a test volume (sphere, trunk) as NIfTI"},
    {"metric", srv_cmd_metric,
     "write the dual mesh of a volume with its metric (.mesh/.sol)"},
    {"stats", srv_cmd_stats, "print the statistics of a mesh as JSON"},
    {"estimate", srv_cmd_estimate,
     "predict a job's tet count and memory (and TELM for --target-tets)"},
    {"mesh", srv_cmd_mesh, "adapt a mesh to the image metric of a volume"},
    {"convert", srv_cmd_convert, "write a volume (NIfTI, DICOM directory) as NIfTI"},
    {"adapt", srv_cmd_adapt, "adapt a Medit mesh to a given tensor metric (.sol)"},
    {"preview", srv_cmd_preview, "draw a cut of a mesh over the image slice (PNG)"},
    {"eval", srv_cmd_eval, "volume and surface measures of a mesh against a reference"},
};

static void usage(FILE *f)
{
    fprintf(f, "usage: voxtet COMMAND [ARGS]   (voxtet COMMAND --help for details)\n\n");
    for (size_t i = 0; i < sizeof commands / sizeof commands[0]; i++)
        fprintf(f, "  %-9s %s\n", commands[i].name, commands[i].summary);
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return 2;
    }
    if (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0 ||
        strcmp(argv[1], "help") == 0) {
        usage(stdout);
        return 0;
    }
    for (size_t i = 0; i < sizeof commands / sizeof commands[0]; i++)
        if (strcmp(argv[1], commands[i].name) == 0)
            return commands[i].run(argc - 1, argv + 1);
    fprintf(stderr, "voxtet: unknown command '%s'\n\n", argv[1]);
    usage(stderr);
    return 2;
}
