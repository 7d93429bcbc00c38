/* The manifest of a succeeded job's outputs: DIR/jobs/ID/outputs.json.
 *
 * Written by the worker after every output file and before the job is
 * committed as succeeded (so a succeeded job written by this build always
 * has one): each file's name, size and SHA-256 (read back from the disk,
 * so the digest is of the bytes a download serves), the SHA-256 of the
 * volume it was made from, and the version, build and attempt that wrote
 * them.  The job document lists the files from it (api/jobs.c) and the
 * downloads send the digest as Content-Digest (api/outputs.c).
 *
 *   {"files": [{"name": "mesh.vtu", "bytes": 123, "sha256": "..."}, ...],
 *    "volume_sha256": "...", "voxtetd": {"version", "build", "attempt"}}
 */
#ifndef SRV_MANIFEST_H
#define SRV_MANIFEST_H

#include <jansson.h>
#include <stddef.h>
#include <stdint.h>

#include "error.h"
#include "files.h"

/* SHA-256 (64 hex digits) and size of the file at path. */
enum srv_status srv_file_sha256(const char *path, char hex[65], int64_t *bytes,
                                struct srv_error *err);

/* Hashes the job's files names[0..n) and writes the manifest. */
enum srv_status srv_manifest_write(const struct srv_files *f, const char *job_id,
                                   const char *const *names, size_t n,
                                   const char *volume_sha256, int attempt,
                                   struct srv_error *err);

/* The job's manifest (new reference), or NULL when it has none (a job not
 * succeeded, or finished by a build that wrote none). */
json_t *srv_manifest_read(const struct srv_files *f, const char *job_id);

/* The entry of file `name` in a manifest (borrowed), or NULL. */
json_t *srv_manifest_file(json_t *manifest, const char *name);

#endif
