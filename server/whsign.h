/* Webhook signing as the Standard Webhooks specification has it
 * (https://www.standardwebhooks.com, "symmetric" scheme):
 *
 *   secret     "whsec_" + base64 of 32 random bytes (the HMAC key)
 *   signed     "{webhook-id}.{webhook-timestamp}.{body}"
 *   signature  "v1," + base64(HMAC-SHA256(key, signed))
 *
 * HMAC-SHA256 (RFC 2104) over server/sha256.h and base64 (RFC 4648, with
 * padding) are here because nothing else in the daemon needs them.
 */
#ifndef SRV_WHSIGN_H
#define SRV_WHSIGN_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"

/* "whsec_" + 44 base64 characters + NUL. */
#define SRV_WHSEC_LEN 50
/* "v1," + 44 base64 characters + NUL. */
#define SRV_WHSIG_LEN 48

/* HMAC-SHA256 of data under key. */
void srv_hmac_sha256(const void *key, size_t nkey, const void *data, size_t n,
                     uint8_t out[32]);

/* Base64 of n bytes into out (4 * ((n + 2) / 3) + 1 bytes); returns the
 * length written (without the NUL). */
size_t srv_base64_encode(const uint8_t *in, size_t n, char *out);
/* Decodes text (padding required, no whitespace) into out (cap bytes);
 * returns the number of bytes, or -1 for malformed text or too small a
 * buffer. */
long srv_base64_decode(const char *text, uint8_t *out, size_t cap);

/* A fresh secret from /dev/urandom into out.  SRV_EIO when it cannot be
 * read. */
enum srv_status srv_whsec_generate(char out[SRV_WHSEC_LEN + 1], struct srv_error *err);

/* The webhook-signature value for (msg_id, timestamp_s, body) under
 * secret ("whsec_..."); SRV_EINVAL when the secret is malformed. */
enum srv_status srv_whsign(const char *secret, const char *msg_id, int64_t timestamp_s,
                           const char *body, size_t nbody, char out[SRV_WHSIG_LEN + 1]);

#endif
