/* SHA-256 (FIPS 180-4), streaming.
 *
 * Used for upload checksums (a volume's sha256 is computed while its body
 * streams to disk, so the file is never read twice) and for storing bearer
 * tokens as hashes only.  A plain portable implementation: throughput is
 * far above what a loopback upload delivers.
 */
#ifndef SRV_SHA256_H
#define SRV_SHA256_H

#include <stddef.h>
#include <stdint.h>

struct srv_sha256 {
    uint32_t h[8];
    uint64_t nbytes;
    uint8_t buf[64];
    size_t nbuf;
};

void srv_sha256_init(struct srv_sha256 *s);
void srv_sha256_update(struct srv_sha256 *s, const void *data, size_t n);
/* Writes the 32-byte digest; s must be re-initialised before reuse. */
void srv_sha256_final(struct srv_sha256 *s, uint8_t out[32]);

/* One-shot digest of data as 64 lowercase hex digits plus NUL. */
void srv_sha256_hex(const void *data, size_t n, char out[65]);

/* Lowercase hex of n bytes into out (2n+1 chars). */
void srv_hex(const uint8_t *bytes, size_t n, char *out);

#endif
