/* Small JSON and HTTP helpers shared by the handlers: times, ids, ETags
 * and paging arguments. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <uuid/uuid.h>

#include "http.h"

json_t *api_time(int64_t ms)
{
    if (ms <= 0)
        return json_null();
    time_t t = (time_t)(ms / 1000);
    struct tm tm;
    char buf[40];
    gmtime_r(&t, &tm);
    size_t n = strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
    snprintf(buf + n, sizeof buf - n, ".%03dZ", (int)(ms % 1000));
    return json_string(buf);
}

bool api_is_uuid(const char *s)
{
    if (!s || strlen(s) != 36)
        return false;
    for (int i = 0; i < 36; i++) {
        char c = s[i];
        if (i == 8 || i == 13 || i == 18 || i == 23) {
            if (c != '-')
                return false;
        } else if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) {
            return false;
        }
    }
    return true;
}

bool api_uuid_normalize(char *s)
{
    if (!s || strlen(s) != 36)
        return false;
    char low[37];
    for (int i = 0; i < 36; i++)
        low[i] = (s[i] >= 'A' && s[i] <= 'F') ? (char)(s[i] - 'A' + 'a') : s[i];
    low[36] = '\0';
    if (!api_is_uuid(low))
        return false;
    memcpy(s, low, 37);
    return true;
}

void api_new_uuid(char out[37])
{
    uuid_t u;
    uuid_generate_random(u);
    uuid_unparse_lower(u, out);
}

void api_etag(const char *data, size_t n, char out[40])
{
    char hex[65];
    srv_sha256_hex(data, n, hex);
    snprintf(out, 40, "\"%.32s\"", hex);
}

bool api_etag_match(const char *inm, const char *etag)
{
    if (!inm)
        return false;
    size_t el = strlen(etag);
    const char *p = inm;
    while (*p) {
        while (*p == ' ' || *p == ',')
            p++;
        if (*p == '*')
            return true;
        if (strncmp(p, "W/", 2) == 0)
            p += 2; /* weak comparison is what If-None-Match uses */
        if (strncmp(p, etag, el) == 0 && (p[el] == '\0' || p[el] == ',' || p[el] == ' '))
            return true;
        while (*p && *p != ',')
            p++;
    }
    return false;
}

bool api_paging(struct api_req *r, int def, int *limit, const char **cursor,
                enum MHD_Result *rc)
{
    const char *l = api_query(r, "limit"), *c = api_query(r, "cursor");
    *limit = def;
    *cursor = NULL;
    if (l) {
        char *end;
        long v = strtol(l, &end, 10);
        if (*l == '\0' || *end || v < 1 || v > 100) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "limit: must be an integer from 1 to 100");
            return false;
        }
        *limit = (int)v;
    }
    if (c) {
        snprintf(r->cursor, sizeof r->cursor, "%s", c);
        if (strlen(c) != 36 || !api_uuid_normalize(r->cursor)) {
            *rc = api_problem_typed(r, 400, "invalid-parameter", NULL,
                                    "cursor: not a cursor returned by this list");
            return false;
        }
        *cursor = r->cursor;
    }
    return true;
}
