#!/bin/sh
# Durability: kill -9 of the daemon while a job runs, restart, and the job
# finishes with nothing lost (the running one is reclaimed as attempt 2, a
# queued one acknowledged with 201 survives); 50 concurrent clients polling
# while jobs run, with no error; SIGTERM with no grace hands a running job
# back to the queue and the next start finishes it.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"
db() { sqlite3 "$TMP/var/voxtetd.db" "$1"; }

# Output files wait 1.5 s each (VOXTET_FAULT=slow-outputs): job A is still
# running when the daemon is killed, however fast the phantom meshes.
VOXTET_FAULT=slow-outputs=1500 start_daemon --workers 1 || exit 1
phantom "$TMP/s.nii.gz" 20
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
JA=$(jget id)
# Wait until A is running and has stored progress, then queue B and crash.
t=0
while [ $t -lt 300 ]; do
    req GET "/v1/jobs/$JA" -H "$AA"
    [ "$(jget status)" = running ] && [ "$(jget phase)" != null ] && break
    sleep 0.1
    t=$((t + 1))
done
SEEN=$(jget progress)
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"msh\"]}"
check queued_201 [ "$CODE" = 201 ]
JB=$(jget id)
kill -9 "$DPID"
wait "$DPID" 2>/dev/null
DPID=""
check crashed_while_running [ "$(db "SELECT state FROM jobs WHERE id = '$JA'")" = running ]

# Output files wait 1.5 s each (VOXTET_FAULT=slow-outputs): the job
# stopped without grace below is still running when SIGTERM comes.
# The 50 clients below all connect from 127.0.0.1, which the per-client
# connection limit (default 16) would treat as one client.  Every progress
# report is stored, so the restarted job's history has each phase however
# fast the phantom meshes.
VOXTET_FAULT=slow-outputs=1500 start_daemon --workers 2 --grace-seconds 0 \
    --max-connections-per-client 100 --progress-interval-ms 0 || exit 1
req GET /metrics
if grep -q '^voxtet_lease_reclaims_total 1$' "$TMP/body"; then pass reclaim_counted; else fail reclaim_counted; fi
req GET "/v1/jobs/$JA" -H "$AA"
if $PY -c "import sys; sys.exit(0 if float('$(jget progress)') >= float('$SEEN') else 1)"; then
    pass progress_not_lost_on_restart
else
    fail progress_not_lost_on_restart
fi

# 50 clients poll both jobs and the list while they run.
: >"$TMP/codes"
EXTRA_PIDS=""
c=0
while [ $c -lt 50 ]; do
    (
        i=0
        while [ $i -lt 4 ]; do
            for p in "/v1/jobs/$JA" "/v1/jobs/$JB" "/v1/jobs?limit=5"; do
                curl -s -o /dev/null -w '%{http_code}\n' --max-time 10 -H "$AA" "$URL$p"
            done
            i=$((i + 1))
        done
    ) >>"$TMP/codes.$c" &
    EXTRA_PIDS="$EXTRA_PIDS $!"
    c=$((c + 1))
done
wait $EXTRA_PIDS
EXTRA_PIDS=""
cat "$TMP"/codes.* >"$TMP/codes"
n=$(wc -l <"$TMP/codes" | tr -d ' ')
bad=$(grep -vc '^200$' "$TMP/codes")
echo "# concurrent polling: $n requests, $bad not 200"
if [ "$n" = 600 ] && [ "$bad" = 0 ]; then pass concurrent_50_clients; else fail concurrent_50_clients "$bad of $n"; fi

wait_status "$JA" succeeded 90 "$TA"
if [ "$(jget status)" = succeeded ] && [ "$(jget attempts)" = 2 ]; then
    pass crashed_job_finished_attempt_2
else
    fail crashed_job_finished_attempt_2 "$(jget status) attempts=$(jget attempts)"
fi
req GET "/v1/jobs/$JA/progress" -H "$AA"
if [ "$(jget items.0.phase)" = init ] && [ "$(jget count)" -ge 3 ]; then
    pass history_restarts_with_attempt
else
    fail history_restarts_with_attempt
fi
wait_status "$JB" succeeded 90 "$TA"
check queued_job_survived [ "$(jget status)" = succeeded ]
for j in "$JA:mesh.vtu" "$JB:mesh.msh"; do
    id=${j%%:*}
    name=${j#*:}
    req GET "/v1/jobs/$id/outputs/$name" -H "$AA"
    cp "$TMP/body" "$TMP/$name"
    if [ "$CODE" = 200 ] && $PY -c "
import meshio, warnings
warnings.simplefilter('ignore')
m = meshio.read('$TMP/$name')
assert len(m.points) > 0"; then pass "output_complete_$name"; else fail "output_complete_$name"; fi
done
ls "$TMP/var/tmp" | grep -q . && fail no_temporaries_left || pass no_temporaries_left

# SIGTERM without grace: the running job goes back to the queue, whether
# it is adapting or writing its outputs (the worker reads the cancel flag
# before each file).
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"mesh\"]}"
JC=$(jget id)
wait_status "$JC" running 30 "$TA"
stop_daemon
check drain_exit_0 [ "$DRC" = 0 ]
check drain_released [ "$(db "SELECT state FROM jobs WHERE id = '$JC'")" = queued ]
check sanitizers_clean_after_drain sanitizer_clean
# Output files wait 1.5 s each (VOXTET_FAULT=slow-outputs), so the job of
# the /readyz check below is still running 0.3 s after SIGTERM however
# fast the phantom meshes.
VOXTET_FAULT=slow-outputs=1500 start_daemon --workers 1 --grace-seconds 60 || exit 1
wait_status "$JC" succeeded 90 "$TA"
check released_job_finished [ "$(jget status)" = succeeded ]

# SIGTERM with grace: /readyz turns 503 on a live connection, the running
# job finishes, then the daemon exits.
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
JD=$(jget id)
wait_status "$JD" running 30 "$TA"
ready=$($PY - "$PORT" "$DPID" <<'PYEOF'
import http.client, os, signal, sys, time
c = http.client.HTTPConnection('127.0.0.1', int(sys.argv[1]), timeout=10)
c.request('GET', '/readyz')
r = c.getresponse()
r.read()
before = r.status
os.kill(int(sys.argv[2]), signal.SIGTERM)
time.sleep(0.3)
c.request('GET', '/readyz')
r = c.getresponse()
r.read()
print(before, r.status)
PYEOF
)
if [ "$ready" = "200 503" ]; then pass readyz_503_while_draining; else fail readyz_503_while_draining "$ready"; fi
wait "$DPID"
DRC=$?
DPID=""
check sigterm_exit_0 [ "$DRC" = 0 ]
check grace_lets_job_finish [ "$(db "SELECT state FROM jobs WHERE id = '$JD'")" = succeeded ]
check sanitizers_clean sanitizer_clean
finish
