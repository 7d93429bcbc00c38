/* Bearer tokens.
 *
 * A token is "vtk_" followed by 64 hex digits of /dev/urandom (256 bits);
 * only its SHA-256 is stored, so a leaked database does not leak tokens.
 * A token is a tenant: it sees only the volumes and jobs made with it.
 */
#ifndef SRV_TOKEN_H
#define SRV_TOKEN_H

#include <stddef.h>

#include "error.h"

#define SRV_TOKEN_LEN 68 /* "vtk_" + 64 hex digits, without the NUL */

/* Fresh random token into out (SRV_TOKEN_LEN + 1 bytes).  SRV_EIO when the
 * system's random source cannot be read. */
enum srv_status srv_token_generate(char out[SRV_TOKEN_LEN + 1], struct srv_error *err);

/* n bytes from the kernel's random source (/dev/urandom) into out. */
enum srv_status srv_random_bytes(void *out, size_t n, struct srv_error *err);

/* Stored form of a token: its SHA-256 as hex. */
void srv_token_hash(const char *token, char out[65]);

/* Extracts the token of an "Authorization: Bearer TOKEN" header value into
 * out; returns 0 on success, -1 when the header is missing or malformed. */
int srv_token_from_header(const char *value, char *out, size_t cap);

#endif
