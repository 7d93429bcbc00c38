/* Token generation and hashing; see token.h.  getrandom(2) would need
 * _GNU_SOURCE headers; /dev/urandom is as good and portable. */
#include "token.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>
#include <strings.h>

#include "sha256.h"

enum srv_status srv_random_bytes(void *out, size_t n, struct srv_error *err)
{
    FILE *f = fopen("/dev/urandom", "rb");
    if (!f)
        return srv_error_set(err, SRV_EIO, "/dev/urandom: %s", strerror(errno));
    size_t got = fread(out, 1, n, f);
    fclose(f);
    if (got != n)
        return srv_error_set(err, SRV_EIO, "/dev/urandom: short read");
    return SRV_OK;
}

enum srv_status srv_token_generate(char out[SRV_TOKEN_LEN + 1], struct srv_error *err)
{
    unsigned char raw[32];
    enum srv_status rc = srv_random_bytes(raw, sizeof raw, err);
    if (rc != SRV_OK)
        return rc;
    memcpy(out, "vtk_", 4);
    srv_hex(raw, sizeof raw, out + 4);
    return SRV_OK;
}

void srv_token_hash(const char *token, char out[65])
{
    srv_sha256_hex(token, strlen(token), out);
}

int srv_token_from_header(const char *value, char *out, size_t cap)
{
    if (!value || strncasecmp(value, "Bearer ", 7) != 0)
        return -1;
    const char *t = value + 7;
    while (*t == ' ')
        t++;
    size_t n = strlen(t);
    while (n > 0 && (t[n - 1] == ' ' || t[n - 1] == '\t'))
        n--;
    if (n == 0 || n >= cap)
        return -1;
    memcpy(out, t, n);
    out[n] = '\0';
    return 0;
}
