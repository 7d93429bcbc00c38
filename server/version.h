/* What this binary is: the release version of the sources and the build,
 * for provenance (GET /v1/version, every job document, stats.json and
 * voxtet_build_info in /metrics).
 *
 * The build is `git describe --always --dirty` of the checkout the binary
 * was compiled from, taken by the Makefile (its BUILD_ID, which a packager
 * building outside a git checkout may set; "unknown" when neither says).
 * Only server/version.o is compiled with it, so a new commit recompiles
 * one file.
 */
#ifndef SRV_VERSION_H
#define SRV_VERSION_H

/* "0.1.0": the version of the sources (VERSION in the Makefile). */
const char *srv_version(void);

/* "d9b1f9d", "v0.1.0-3-gd9b1f9d-dirty", or "unknown". */
const char *srv_build(void);

#endif
