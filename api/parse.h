/* The request parsers of api/ that take untrusted text, exposed for the
 * fuzz targets (tests/fuzz/http_fuzz.c) and their replay test.  Internal
 * to api/ otherwise; the handlers keep calling the static originals.
 */
#ifndef API_PARSE_H
#define API_PARSE_H

#include <stdbool.h>
#include <stdint.h>

/* The Range header h against a file of size bytes (api/outputs.c): 1 with
 * [*lo, *hi] for one satisfiable range, 0 to serve the whole file (absent,
 * malformed or several ranges), -1 when unsatisfiable. */
int api_parse_range(const char *h, int64_t size, int64_t *lo, int64_t *hi);

/* Matches url against a route pattern such as "/v1/jobs/{}/outputs/{}"
 * (api/router.c), capturing each {} segment (1..63 bytes, no '/'). */
bool api_route_match(const char *pattern, const char *url, char arg[2][64]);

#endif
