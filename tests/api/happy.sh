#!/bin/sh
# The happy path end to end on a small sphere phantom: upload, job with
# every output, poll until succeeded (progress never decreasing, statistics
# present), the progress history, ETag/304, each output downloaded and read
# back with meshio, byte ranges, paging, idempotent retries, cancellation
# of a running job, deletion, and a clean SIGTERM exit.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
# Every progress report stored: the history below does not depend on how
# fast the job runs.
start_daemon --workers 2 --progress-interval-ms 0 || exit 1
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"

phantom "$TMP/s.nii.gz" 24
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
if [ "$CODE" = 201 ] && [ "$(jget dims)" = "[24, 24, 24]" ] &&
    [ "$(jget bytes)" = "$(wc -c <"$TMP/s.nii.gz" | tr -d ' ')" ]; then pass upload_201; else fail upload_201; fi
VOL=$(jget id)
req GET "/v1/volumes/$VOL" -H "$AA"
if [ "$CODE" = 200 ] && [ "$(jget id)" = "$VOL" ]; then pass volume_get; else fail volume_get; fi

BODY="{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5},\"outputs\":[\"vtu\",\"msh\",\"mesh\"]}"
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k-1" -d "$BODY"
if [ "$CODE" = 201 ] && [ "$(header Location)" = "/v1/jobs/$(jget id)" ]; then pass job_201; else fail job_201; fi
JOB=$(jget id)
# Same key, same body (other spacing): the same job, 200.
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k-1" \
    -d "{ \"outputs\": [\"vtu\",\"msh\",\"mesh\"], \"params\": {\"telm\": 5}, \"volume_id\": \"$VOL\" }"
if [ "$CODE" = 200 ] && [ "$(jget id)" = "$JOB" ]; then pass idempotent_replay; else fail idempotent_replay; fi
req POST /v1/jobs -H "$AA" -H "$JS" -H "Idempotency-Key: k-1" \
    -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":6}}"
if [ "$CODE" = 422 ] && is_problem && detail_has Idempotency-Key; then pass idempotent_other_body_422; else fail idempotent_other_body_422; fi
req GET /v1/jobs -H "$AA"
if [ "$(jget items.0.id)" = "$JOB" ] && [ "$(jget items.1)" = null ]; then pass idempotent_one_job; else fail idempotent_one_job; fi

# Poll until done, recording progress.
: >"$TMP/progress"
t=0
status=queued
while [ $t -lt 900 ]; do
    req GET "/v1/jobs/$JOB" -H "$AA"
    status=$(jget status)
    jget progress >>"$TMP/progress"
    case $status in succeeded | failed | cancelled) break ;; esac
    sleep 0.1
    t=$((t + 1))
done
check job_succeeded [ "$status" = succeeded ] || { jget error; tail -n 5 "$TMP/daemon.log"; }
check progress_monotone $PY -c "
v = [float(x) for x in open('$TMP/progress')]
assert all(b >= a for a, b in zip(v, v[1:])) and v[-1] == 1.0, v"
cp "$TMP/body" "$TMP/job.json"
check job_document $PY - "$TMP/job.json" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1]))
s = d['stats']
assert s['vertices'] > 0 and s['tets'] > 0, s
assert 0 < s['quality']['min'] <= s['quality']['mean'] <= 1, s['quality']
assert 0 < s['edge_length']['mean'] and 0 <= s['edge_length']['in_band'] <= 1
assert s['phase'] == 'done' and d['phase'] == 'done'
assert d['params']['telm'] == 5 and d['params']['hmax'] > 0 and d['params']['relaxation'] == 1
assert d['attempts'] == 1 and d['started'] and d['finished'] and d['error'] is None
assert sorted(d['outputs']) == ['mesh.mesh', 'mesh.msh', 'mesh.sol', 'mesh.vtu', 'stats.json']
PYEOF
ETAG=$(header ETag)
req GET "/v1/jobs/$JOB" -H "$AA" -H "If-None-Match: $ETAG"
check job_etag_304 [ "$CODE" = 304 ]

req GET "/v1/jobs/$JOB/progress" -H "$AA"
check progress_history $PY - "$TMP/body" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1]))
rows = d['items']
assert d['count'] == len(rows) >= 3, d['count']
assert rows[0]['phase'] == 'init' and rows[-1]['phase'] == 'done'
p = [r['progress'] for r in rows]
assert all(b >= a for a, b in zip(p, p[1:])), p
assert all('edge_length' in r and 'nonconformity' in r for r in rows)
PYEOF

NV=$(jget stats.vertices "$TMP/job.json")
NT=$(jget stats.tets "$TMP/job.json")
for name in mesh.vtu mesh.msh mesh.mesh mesh.sol stats.json; do
    req GET "/v1/jobs/$JOB/outputs/$name" -H "$AA"
    cp "$TMP/body" "$TMP/$name"
    size=$(wc -c <"$TMP/$name" | tr -d ' ')
    if [ "$CODE" = 200 ] && [ "$(header Content-Length)" = "$size" ] &&
        [ -n "$(header ETag)" ] && [ "$size" -gt 0 ]; then pass "download_$name"; else fail "download_$name"; fi
done
check content_types [ "$(header Content-Type)" = application/json ]
for name in mesh.vtu mesh.msh mesh.mesh; do
    check "read_back_$name" $PY -c "
import meshio, warnings
warnings.simplefilter('ignore')
m = meshio.read('$TMP/$name')
nt = sum(len(c.data) for c in m.cells if c.type == 'tetra')
assert len(m.points) == $NV and nt == $NT, (len(m.points), nt)"
done
check stats_json $PY -c "
import json
d = json.load(open('$TMP/stats.json'))
assert d['stats']['tets'] == $NT and d['volume']['dims'] == [24, 24, 24]"

# Ranges.
req GET "/v1/jobs/$JOB/outputs/mesh.msh" -H "$AA" -H "Range: bytes=0-99"
if [ "$CODE" = 206 ] && [ "$(wc -c <"$TMP/body" | tr -d ' ')" = 100 ] &&
    header Content-Range | grep -q "^bytes 0-99/" && cmp -s -n 100 "$TMP/body" "$TMP/mesh.msh"; then pass range_206; else fail range_206; fi
req GET "/v1/jobs/$JOB/outputs/mesh.msh" -H "$AA" -H "Range: bytes=-10"
if [ "$CODE" = 206 ] && [ "$(tail -c 10 "$TMP/mesh.msh" | od -An -tx1)" = "$(od -An -tx1 <"$TMP/body")" ]; then pass range_suffix; else fail range_suffix; fi
req GET "/v1/jobs/$JOB/outputs/mesh.msh" -H "$AA" -H "Range: bytes=999999999-"
if [ "$CODE" = 416 ] && header Content-Range | grep -q '^bytes \*/'; then pass range_416; else fail range_416; fi
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA"
OETAG=$(header ETag)
req GET "/v1/jobs/$JOB/outputs/mesh.vtu" -H "$AA" -H "If-None-Match: $OETAG"
check output_etag_304 [ "$CODE" = 304 ]

# Cancellation of a running job: a larger phantom keeps the worker busy.
phantom "$TMP/big.nii.gz" 40
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/big.nii.gz"
VOL2=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL2\",\"params\":{\"telm\":2}}"
JOB2=$(jget id)
wait_status "$JOB2" running 30 "$TA"
check cancel_target_running [ "$(jget status)" = running ]
req POST "/v1/jobs/$JOB2/cancel" -H "$AA"
if [ "$CODE" = 202 ] && [ "$(jget cancel_requested)" = True ]; then pass cancel_202; else fail cancel_202; fi
T0=$(date +%s%N)
wait_status "$JOB2" cancelled 5 "$TA"
T1=$(date +%s%N)
if [ "$(jget status)" = cancelled ] && [ $(((T1 - T0) / 1000000)) -lt 3000 ]; then pass cancelled_within_3s; else fail cancelled_within_3s; fi
echo "# cancel honoured in $(((T1 - T0) / 1000000)) ms"
req GET "/v1/jobs/$JOB2/outputs/mesh.vtu" -H "$AA"
check cancelled_no_outputs [ "$CODE" = 409 ]

# Paging, newest first.
req GET "/v1/jobs?limit=1" -H "$AA"
CUR=$(jget next_cursor)
if [ "$(jget items.0.id)" = "$JOB2" ] && [ "$CUR" != null ]; then pass page_1; else fail page_1; fi
req GET "/v1/jobs?limit=1&cursor=$CUR" -H "$AA"
check page_2 [ "$(jget items.0.id)" = "$JOB" ]
req GET "/v1/jobs?status=succeeded" -H "$AA"
if [ "$(jget items.0.id)" = "$JOB" ] && [ "$(jget items.1)" = null ]; then pass filter_status; else fail filter_status; fi

req POST "/v1/jobs/$JOB/cancel" -H "$AA"
check cancel_succeeded_409 [ "$CODE" = 409 ]
req POST "/v1/jobs/$JOB2/cancel" -H "$AA"
check cancel_again_202 [ "$CODE" = 202 ]

# Deleting a running job stops it and leaves nothing behind.
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL2\",\"params\":{\"telm\":2}}"
JOB3=$(jget id)
wait_status "$JOB3" running 30 "$TA"
req DELETE "/v1/jobs/$JOB3" -H "$AA"
check delete_running_204 [ "$CODE" = 204 ]
req GET "/v1/jobs/$JOB3" -H "$AA"
check deleted_running_gone [ "$CODE" = 404 ]
sleep 1.5
check deleted_running_no_files [ ! -d "$TMP/var/jobs/$JOB3" ]
req GET /v1/jobs?status=running -H "$AA"
check no_job_running [ "$(jget items)" = "[]" ]
req DELETE "/v1/volumes/$VOL2" -H "$AA"
check volume_free_after_delete [ "$CODE" = 204 ]

req DELETE "/v1/jobs/$JOB" -H "$AA"
if [ "$CODE" = 204 ] && [ ! -d "$TMP/var/jobs/$JOB" ]; then pass delete_job; else fail delete_job; fi

stop_daemon
check sigterm_exit_0 [ "$DRC" = 0 ]
check sanitizers_clean sanitizer_clean
finish
