#!/bin/sh
# The web dashboard: the static files and their headers with curl, then the
# walk-through in headless chromium (tests/ui/browser.py) against the real
# daemon, as two tokens.  Screenshots and the list of the pages' requests
# land in tests/ui/out/.
. "$(dirname "$0")/../api/common.inc"

OUT="$(dirname "$0")/out"
mkdir -p "$TMP/var" "$OUT"
TA=$(new_token alice)
TB=$(new_token bob)
# One worker, and each output file waits 1.5 s (VOXTET_FAULT=slow-outputs):
# the second of two jobs started together is still waiting when the list
# cancels it.
VOXTET_FAULT=slow-outputs=1500 start_daemon --workers 1 || exit 1

req GET /
csp=$(header Content-Security-Policy)
case "$csp" in *"default-src 'self'"*) pass ui_index_csp ;; *) fail ui_index_csp "got '$csp'" ;; esac
if [ "$CODE" = 200 ] && grep -q '<script type="module" src="/ui/app.js">' "$TMP/body" &&
    ! grep -q -i -E '<script>|<style|style=|https?://' "$TMP/body"; then
    pass ui_index_no_inline
else fail ui_index_no_inline "code $CODE"; fi
# Every file the page names is served, with the CSP, and nothing refers
# to another origin.
bad=""
for f in app.js plots.js view3d.js app.css icon.svg uPlot.iife.min.js uPlot.min.css three.min.js; do
    req GET "/ui/$f"
    [ "$CODE" = 200 ] && [ -n "$(header Content-Security-Policy)" ] &&
        [ "$(header X-Content-Type-Options)" = nosniff ] || bad="$bad $f($CODE)"
done
[ -z "$bad" ] && pass ui_files_served || fail ui_files_served "$bad"
etag=$(curl -s -D - -o /dev/null "$URL/ui/app.js" | grep -i '^etag:' | cut -d' ' -f2- | tr -d '\r')
code=$(curl -s -o /dev/null -w '%{http_code}' -H "If-None-Match: $etag" "$URL/ui/app.js")
[ -n "$etag" ] && [ "$code" = 304 ] && pass ui_etag_304 || fail ui_etag_304 "etag '$etag' code $code"
req GET /ui/../voxtetd.db --path-as-is
[ "$CODE" = 404 ] && pass ui_no_traversal || fail ui_no_traversal "code $CODE"
req GET /ui/secret.js
[ "$CODE" = 404 ] && is_problem && pass ui_unknown_404 || fail ui_unknown_404 "code $CODE"
req GET /v1/params
[ "$CODE" = 401 ] && is_problem && pass params_needs_token || fail params_needs_token "code $CODE"
req GET /v1/params -H "Authorization: Bearer $TA"
[ "$CODE" = 200 ] && [ "$(jget items.0.key)" = telm ] && [ "$(jget items.0.default)" = 5.0 ] &&
    pass params_table || fail params_table "code $CODE"

# The vendored libraries are the versions package-lock.json pins.
UI="$(dirname "$0")/../../api/ui"
if $PY - "$UI" <<'PYEOF'
import json, sys
d = sys.argv[1]
lock = json.load(open(d + '/package-lock.json'))['packages']
have = dict(l.split() for l in open(d + '/vendor/VERSIONS'))
want = {p: lock['node_modules/' + p]['version'] for p in ('three', 'uplot', 'esbuild')}
head = open(d + '/vendor/uPlot.iife.min.js').read(200)
sys.exit(0 if have == want and '(v%s)' % want['uplot'] in head else 1)
PYEOF
then pass ui_vendor_matches_lock; else fail ui_vendor_matches_lock; fi

phantom "$TMP/sphere.nii.gz" 24
t0=$(date +%s)
$PY "$(dirname "$0")/browser.py" "$URL" "$TA" "$TB" "$TMP/sphere.nii.gz" "$OUT"
echo "# browser walk-through: $(($(date +%s) - t0)) s"
check ui_sanitizer_clean sanitizer_clean
finish
