/* Helpers shared by the voxtet subcommands: parameter options, progress
 * printing, statistics as JSON. */
#ifndef SRV_CMD_UTIL_H
#define SRV_CMD_UTIL_H

#include <jansson.h>
#include <stdbool.h>
#include <stdio.h>

#include "adapt.h"
#include "params.h"

/* If opt is "--KEY" for a parameter of VT_PARAMS (dashes or underscores),
 * sets it from the next argument (*i advances past it; booleans take no
 * argument unless it is true/false) and returns 1; returns 0 when opt is
 * not a parameter option; -1 with a message on stderr when the value is bad. */
int srv_cli_param(struct vt_params *p, int argc, char **argv, int *i);

/* vt_params_default() with threads set to every online core (at most
 * 256): what the offline tool runs with unless --threads says otherwise;
 * the mesh is the same for any count. */
void srv_cli_params_default(struct vt_params *p);

/* Prints the parameter options, one line each, for --help. */
void srv_cli_param_help(FILE *f);

/* Parses a whole non-negative integer / finite double; false when malformed. */
bool srv_parse_int(const char *s, int *out);
bool srv_parse_double(const char *s, double *out);

/* What srv_cli_positional() made of an argument. */
enum { SRV_ARG_OK = 0, SRV_ARG_HELP = 1, SRV_ARG_BAD = 2 };

/* The tail of every subcommand's argument loop: --help/-h, the one
 * positional argument (stored in *in), or an unexpected argument (message
 * on stderr naming cmd). */
int srv_cli_positional(const char *cmd, const char *arg, const char **in);

/* Reads the volume at path: a NIfTI file, or a directory of DICOM files
 * (vt_dicom_read: the series of UID series, or the only one when NULL).
 * ro may be NULL.  Prints the reason (naming
 * cmd; for several series, each with its UID) and returns false on failure. */
bool srv_cli_read_volume(const char *cmd, const char *path, const char *series,
                         const struct vt_volume_read_opts *ro, struct vt_volume **vol);

/* Reads the volume at path (srv_cli_read_volume), fills in p's automatic sizes and builds
 * the image metric field of p's last stage (the TELM a run's mesh is adapted to).  Prints
 * the reason and returns false on failure (nothing to free then). */
bool srv_cli_image_field(const char *cmd, const char *path, const char *series,
                         struct vt_params *p, struct vt_volume **vol,
                         struct vt_metric_field **field);

/* Prints j on stdout, indented, and releases it; NULL is reported. */
void srv_print_json(json_t *j);

/* Progress hook for the command line: a bar on a terminal, one line per
 * phase otherwise (stderr).  user is a struct srv_progress. */
struct srv_progress {
    bool tty;
    bool quiet;
};
void srv_progress_print(const struct vt_stats *st, void *user);

#endif
