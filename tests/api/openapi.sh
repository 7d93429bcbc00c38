#!/bin/sh
# GET /v1/openapi.json: the OpenAPI 3.1 document the daemon builds from its
# route, parameter and problem tables.  Validated by a real OpenAPI
# validator (@seriousme/openapi-schema-validator, vendored in
# tests/api/openapi/vendor/, run with node); its routes equal the router's
# table (read from api/router.c) and every operation is routed and answers
# a status it lists, with the headers it lists (downloads: whole, in part,
# compressed, revalidated; and nothing sent that it does not list); the
# bodies the daemon sends (jobs queued and succeeded, lists, dry run,
# volumes, progress, parameters, version, health, problems) conform to the
# document's schemas; the parameter defaults are the applied ones and each
# stated bound is where the API starts refusing (tests/api/openapi_check.py
# has the checks).
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
start_daemon --workers 1 || exit 1
phantom "$TMP/s.nii.gz" 16
$PY "$(dirname "$0")/openapi_check.py" "$URL" "$TA" "$TMP/s.nii.gz" "$TMP" || NFAIL=$((NFAIL + 1))
stop_daemon
[ "$DRC" = 0 ] && pass daemon_clean_exit || fail daemon_clean_exit "exit $DRC"
sanitizer_clean && pass openapi_sanitizer_clean || fail openapi_sanitizer_clean "$(grep -m3 -E 'ERROR|runtime error' "$TMP/daemon.log")"
finish
