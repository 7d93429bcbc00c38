/* Subcommands of the offline tool `voxtet`; one file each (cmd_NAME.c).
 * Each takes argv after the subcommand name (argv[0] is the subcommand) and
 * returns the process exit code: 0 success, 1 failure (message on stderr),
 * 2 usage error. */
#ifndef SRV_COMMANDS_H
#define SRV_COMMANDS_H

int srv_cmd_phantom(int argc, char **argv);
int srv_cmd_metric(int argc, char **argv);
int srv_cmd_stats(int argc, char **argv);
int srv_cmd_mesh(int argc, char **argv);
int srv_cmd_estimate(int argc, char **argv);
int srv_cmd_adapt(int argc, char **argv);
int srv_cmd_eval(int argc, char **argv);
int srv_cmd_preview(int argc, char **argv);
int srv_cmd_convert(int argc, char **argv);

#endif
