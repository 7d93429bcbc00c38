/* Standard Webhooks signing; see whsign.h. */
#include "whsign.h"

#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "sha256.h"
#include "token.h"

/* HMAC (RFC 2104) as a stream: init with the key, update, final. */
struct hmac {
    struct srv_sha256 h;
    uint8_t k[64];
};

static void hmac_init(struct hmac *m, const void *key, size_t nkey)
{
    uint8_t pad[64];
    memset(m->k, 0, sizeof m->k);
    if (nkey > sizeof m->k) {
        srv_sha256_init(&m->h);
        srv_sha256_update(&m->h, key, nkey);
        srv_sha256_final(&m->h, m->k);
    } else if (nkey) {
        memcpy(m->k, key, nkey);
    }
    for (int i = 0; i < 64; i++)
        pad[i] = m->k[i] ^ 0x36;
    srv_sha256_init(&m->h);
    srv_sha256_update(&m->h, pad, sizeof pad);
}

static void hmac_final(struct hmac *m, uint8_t out[32])
{
    uint8_t pad[64], inner[32];
    srv_sha256_final(&m->h, inner);
    for (int i = 0; i < 64; i++)
        pad[i] = m->k[i] ^ 0x5c;
    srv_sha256_init(&m->h);
    srv_sha256_update(&m->h, pad, sizeof pad);
    srv_sha256_update(&m->h, inner, sizeof inner);
    srv_sha256_final(&m->h, out);
}

void srv_hmac_sha256(const void *key, size_t nkey, const void *data, size_t n,
                     uint8_t out[32])
{
    struct hmac m;
    hmac_init(&m, key, nkey);
    srv_sha256_update(&m.h, data, n);
    hmac_final(&m, out);
}

static const char b64[] =
    "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

size_t srv_base64_encode(const uint8_t *in, size_t n, char *out)
{
    size_t o = 0;
    for (size_t i = 0; i < n; i += 3) {
        uint32_t v = (uint32_t)in[i] << 16;
        if (i + 1 < n)
            v |= (uint32_t)in[i + 1] << 8;
        if (i + 2 < n)
            v |= in[i + 2];
        out[o++] = b64[(v >> 18) & 63];
        out[o++] = b64[(v >> 12) & 63];
        out[o++] = i + 1 < n ? b64[(v >> 6) & 63] : '=';
        out[o++] = i + 2 < n ? b64[v & 63] : '=';
    }
    out[o] = '\0';
    return o;
}

static int b64_value(char c)
{
    const char *p = c ? strchr(b64, c) : NULL;
    return p ? (int)(p - b64) : -1;
}

long srv_base64_decode(const char *text, uint8_t *out, size_t cap)
{
    size_t len = strlen(text), o = 0;
    if (len % 4)
        return -1;
    for (size_t i = 0; i < len; i += 4) {
        int v[4], pad = 0;
        for (int j = 0; j < 4; j++) {
            char c = text[i + j];
            /* '=' only at the end: "x===" is never valid */
            if (c == '=' && i + 4 == len && j >= 2) {
                v[j] = 0;
                pad++;
                continue;
            }
            if (pad || (v[j] = b64_value(c)) < 0)
                return -1;
        }
        uint32_t w = (uint32_t)v[0] << 18 | (uint32_t)v[1] << 12 | (uint32_t)v[2] << 6 |
                     (uint32_t)v[3];
        size_t nb = 3 - (size_t)pad;
        if (o + nb > cap)
            return -1;
        out[o++] = (uint8_t)(w >> 16);
        if (nb > 1)
            out[o++] = (uint8_t)(w >> 8);
        if (nb > 2)
            out[o++] = (uint8_t)w;
    }
    return (long)o;
}

enum srv_status srv_whsec_generate(char out[SRV_WHSEC_LEN + 1], struct srv_error *err)
{
    uint8_t raw[32];
    enum srv_status rc = srv_random_bytes(raw, sizeof raw, err);
    if (rc != SRV_OK)
        return rc;
    memcpy(out, "whsec_", 6);
    srv_base64_encode(raw, sizeof raw, out + 6);
    return SRV_OK;
}

enum srv_status srv_whsign(const char *secret, const char *msg_id, int64_t timestamp_s,
                           const char *body, size_t nbody, char out[SRV_WHSIG_LEN + 1])
{
    uint8_t key[64], mac[32];
    if (!secret || strncmp(secret, "whsec_", 6) != 0)
        return SRV_EINVAL;
    long nkey = srv_base64_decode(secret + 6, key, sizeof key);
    /* The specification asks for 24 to 64 bytes. */
    if (nkey < 24)
        return SRV_EINVAL;
    char head[128];
    int nh = snprintf(head, sizeof head, "%s.%" PRId64 ".", msg_id, timestamp_s);
    if (nh < 0 || (size_t)nh >= sizeof head)
        return SRV_EINVAL;
    struct hmac m;
    hmac_init(&m, key, (size_t)nkey);
    srv_sha256_update(&m.h, head, (size_t)nh);
    srv_sha256_update(&m.h, body, nbody);
    hmac_final(&m, mac);
    memcpy(out, "v1,", 3);
    srv_base64_encode(mac, sizeof mac, out + 3);
    return SRV_OK;
}
