/* libFuzzer target: the parsers of request text, api_parse_range() (the
 * Range header of output downloads), api_route_match() (path segments of
 * every route) and api_is_uuid() (ids taken from the path).
 *
 * Input layout: byte 0 picks the parser, bytes 1..8 a little-endian file
 * size for Range (the top bits cleared half of the time so that small
 * files are common), the rest is the header or path text up to its first
 * NUL (libmicrohttpd hands out C strings).  Properties checked:
 *  - Range: 1 means 0 <= lo <= hi < size; -1 never for a header that is
 *    not "bytes=" followed by one range; a well-formed "bytes=a-b" with
 *    a <= b < size gives exactly [a, b];
 *  - route: a match captures non-empty segments without '/' that, put
 *    back into the pattern, give the url again;
 *  - uuid: accepted ids are 36 bytes of lowercase hex and dashes at 8, 13,
 *    18, 23, the only form the server ever creates.
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fuzz_util.h"
#include "http.h"
#include "parse.h"

static const char *const fuzz_patterns[] = {
    "/healthz",
    "/v1/volumes",
    "/v1/volumes/{}",
    "/v1/jobs/{}",
    "/v1/jobs/{}/progress",
    "/v1/jobs/{}/cancel",
    "/v1/jobs/{}/outputs/{}",
};

static void fuzz_range(const char *h, int64_t size)
{
    int64_t lo = -7, hi = -7;
    int r = api_parse_range(h, size, &lo, &hi);
    FUZZ_CHECK(r >= -1 && r <= 1);
    if (r == 1)
        FUZZ_CHECK(0 <= lo && lo <= hi && hi < size);
    else
        FUZZ_CHECK(lo == -7 && hi == -7);
    if (r != 0)
        FUZZ_CHECK(strncmp(h, "bytes=", 6) == 0 && !strchr(h, ','));
    /* An independent strict reading of "bytes=DIGITS-DIGITS". */
    long long ab[2] = {0, 0};
    int nd[2] = {0, 0}, part = 0;
    bool strict = strncmp(h, "bytes=", 6) == 0;
    for (const char *c = h + 6; strict && *c; c++) {
        if (*c >= '0' && *c <= '9' && nd[part] < 15) {
            ab[part] = ab[part] * 10 + (*c - '0');
            nd[part]++;
        } else if (*c == '-' && part == 0 && nd[0] > 0) {
            part = 1;
        } else {
            strict = false;
        }
    }
    if (strict && part == 1 && nd[1] > 0 && ab[0] <= ab[1] && ab[1] < size)
        FUZZ_CHECK(r == 1 && lo == ab[0] && hi == ab[1]);
}

static void fuzz_route(const char *url)
{
    for (size_t i = 0; i < sizeof fuzz_patterns / sizeof fuzz_patterns[0]; i++) {
        char arg[2][64];
        memset(arg, 0x55, sizeof arg);
        if (!api_route_match(fuzz_patterns[i], url, arg))
            continue;
        char back[400];
        size_t o = 0;
        int na = 0;
        for (const char *p = fuzz_patterns[i]; *p; p++) {
            if (p[0] == '{' && p[1] == '}') {
                size_t n = strnlen(arg[na], 64);
                FUZZ_CHECK(n > 0 && n < 64 && !memchr(arg[na], '/', n));
                FUZZ_CHECK(o + n < sizeof back);
                memcpy(back + o, arg[na], n);
                o += n;
                na++;
                p++;
            } else {
                FUZZ_CHECK(o + 1 < sizeof back);
                back[o++] = *p;
            }
        }
        back[o] = '\0';
        FUZZ_CHECK(strcmp(back, url) == 0);
    }
}

static void fuzz_uuid(const char *s)
{
    if (!api_is_uuid(s))
        return;
    FUZZ_CHECK(strlen(s) == 36);
    for (int i = 0; i < 36; i++) {
        if (i == 8 || i == 13 || i == 18 || i == 23)
            FUZZ_CHECK(s[i] == '-');
        else
            FUZZ_CHECK((s[i] >= '0' && s[i] <= '9') || (s[i] >= 'a' && s[i] <= 'f'));
    }
}

static int fuzz_http(const uint8_t *data, size_t n)
{
    if (n < 9)
        return 0;
    uint64_t u = 0;
    for (int i = 0; i < 8; i++)
        u |= (uint64_t)data[1 + i] << (8 * i);
    int64_t size = (int64_t)(u & (data[0] & 8 ? INT64_MAX : 0xffffu));
    char *s = malloc(n - 9 + 1);
    if (!s)
        return 0;
    memcpy(s, data + 9, n - 9);
    s[n - 9] = '\0';
    switch (data[0] % 3) {
    case 0:
        fuzz_range(s, size);
        break;
    case 1:
        fuzz_route(s);
        break;
    default:
        fuzz_uuid(s);
        break;
    }
    free(s);
    return 1;
}

#ifndef FUZZ_NO_ENTRY
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t n)
{
    fuzz_http(data, n);
    return 0;
}
#endif
