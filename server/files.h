/* The data directory: layout, exclusive lock, durable file commits.
 *
 *   DIR/voxtetd.lock      flock(LOCK_EX) held by the running daemon
 *   DIR/voxtetd.db        SQLite job store (+ -wal, -shm)
 *   DIR/tmp/              uploads and outputs being written
 *   DIR/volumes/ID.nii[.gz]
 *   DIR/volumes/ID.spectrum1, ID.spectrum2   its Hessian spectra (spectra.h)
 *   DIR/jobs/ID/mesh.vtu, mesh.msh, mesh.mesh, mesh.sol, stats.json
 *   DIR/jobs/ID/outputs.json   the outputs' sizes and digests (manifest.h)
 *   DIR/jobs/ID/NAME.gz        an ASCII output gzip-compressed, made on the
 *                              first request that accepts it (api/outputs.c)
 *
 * A file becomes visible under its final name only complete: written under
 * tmp/, fsynced, renamed (same file system), and the directory fsynced, so a
 * crash leaves either the old state or the new one.  Names are built from
 * server-made UUIDs and fixed output names only, never from client input.
 */
#ifndef SRV_FILES_H
#define SRV_FILES_H

#include <stdbool.h>
#include <stddef.h>

#include "error.h"

struct srv_files;

/* Creates the directory tree if needed.  With lock, takes the exclusive
 * lock on DIR/voxtetd.lock without waiting: SRV_ELOCKED when another
 * process holds it.  The lock lives as long as the srv_files. */
enum srv_status srv_files_open(struct srv_files **out, const char *dir, bool lock,
                               struct srv_error *err);
void srv_files_close(struct srv_files *f);

/* Path builders; they return -1 when cap is too small, else 0. */
int srv_files_db_path(const struct srv_files *f, char *buf, size_t cap);
int srv_files_volume_path(const struct srv_files *f, const char *id, bool gz, char *buf,
                          size_t cap);
int srv_files_spectrum_path(const struct srv_files *f, const char *id, int rings,
                            char *buf, size_t cap);
int srv_files_job_dir(const struct srv_files *f, const char *job_id, char *buf,
                      size_t cap);
int srv_files_job_output(const struct srv_files *f, const char *job_id, const char *name,
                         char *buf, size_t cap);

/* Creates and opens a fresh temporary file under tmp/ (suffix appended to
 * the random name, e.g. ".vtu" when a writer dispatches on extension).
 * path receives its name; the caller owns the descriptor. */
enum srv_status srv_files_temp(const struct srv_files *f, const char *suffix, char *path,
                               size_t cap, int *fd, struct srv_error *err);

/* fsync(tmp), rename(tmp, final), fsync(final's directory). */
enum srv_status srv_files_commit(const char *tmp, const char *final,
                                 struct srv_error *err);

/* Writes all n bytes to fd (retrying short writes and EINTR); SRV_EIO
 * with the reason otherwise. */
enum srv_status srv_files_write_all(int fd, const void *data, size_t n,
                                    struct srv_error *err);

/* Writes n bytes of data to final the durable way: a temporary file under
 * tmp/, then srv_files_commit.  Nothing is left behind on failure. */
enum srv_status srv_files_write(const struct srv_files *f, const char *final,
                                const void *data, size_t n, struct srv_error *err);

/* Makes DIR/jobs/ID (mode 0700). */
enum srv_status srv_files_make_job_dir(const struct srv_files *f, const char *job_id,
                                       struct srv_error *err);

/* Removes a job's directory and everything in it; missing is fine. */
void srv_files_remove_job(const struct srv_files *f, const char *job_id);

/* Removes a stored volume (both spellings) and its spectra; missing is fine. */
void srv_files_remove_volume(const struct srv_files *f, const char *id);

/* Empties tmp/ (leftovers of a crash).  Only call with the lock held. */
void srv_files_clean_tmp(const struct srv_files *f);

#endif
