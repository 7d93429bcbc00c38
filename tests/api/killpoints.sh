#!/bin/sh
# kill -9 at many points: during an upload, just after a worker claimed a
# job, while it runs, while its outputs are written (VOXTET_FAULT=
# slow-outputs widens that window); after every crash the database passes
# PRAGMA integrity_check, every output under its final name is complete
# (only complete files are ever renamed into place, so only those can be
# served), and the daemon restarts.  At the end every job acknowledged with
# 201 exists exactly once, in a terminal state, and each succeeded one
# serves every requested output complete; an upload cut by the crash left
# no volume and no temporary.  KILL_ROUNDS (default 2; the bench runs more) rounds of the four
# points; prints the counts.
. "$(dirname "$0")/common.inc"

ROUNDS=${KILL_ROUNDS:-2}
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"
mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
db() { sqlite3 -cmd '.timeout 2000' "$TMP/var/voxtetd.db" "$1"; }
export VOXTET_FAULT=slow-outputs=250
FLAGS="--workers 2 --max-attempts 20 --grace-seconds 0"

# Every output file under its final name in DIR/jobs is complete.
outputs_complete() {
    find "$TMP/var/jobs" -type f \( -name 'mesh.*' -o -name stats.json \) ! -name '*.tmp.*' \
        >"$TMP/files" 2>/dev/null
    $PY - "$TMP/files" <<'PYEOF'
import json, sys, warnings
import meshio
warnings.simplefilter('ignore')
bad = []
for p in open(sys.argv[1]).read().split():
    try:
        if p.endswith('.json'):
            json.load(open(p))
        elif p.endswith('.sol'):
            assert open(p).read().split()[-1] == 'End'
        else:
            fmt = {'vtu': 'vtu', 'msh': 'gmsh', 'mesh': 'medit'}[p.rsplit('.', 1)[1]]
            assert len(meshio.read(p, file_format=fmt).points) > 0
    except Exception as e:
        bad.append('%s: %s' % (p, e))
if bad:
    print('\n'.join(bad))
sys.exit(1 if bad else 0)
PYEOF
}

submit() {
    req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\",\"msh\",\"mesh\"]}"
    if [ "$CODE" = 201 ]; then
        jget id >>"$TMP/acked"
        LAST=$(jget id)
    fi
}

crash() {
    kill -9 "$DPID"
    wait "$DPID" 2>/dev/null
    DPID=""
    KILLS=$((KILLS + 1))
    [ "$(db 'PRAGMA integrity_check')" = ok ] || BADDB=$((BADDB + 1))
    outputs_complete >>"$TMP/incomplete" || INCOMPLETE=$((INCOMPLETE + 1))
}

# wait_until SQL: polls (20 ms) until the query prints 1; 0 on timeout.
wait_until() {
    _i=0
    while [ $_i -lt 1500 ]; do
        [ "$(db "$1")" = 1 ] && return 0
        sleep 0.02
        _i=$((_i + 1))
    done
    return 1
}

phantom "$TMP/s.nii.gz" 10
# A larger plain volume, uploaded slowly so that the crash cuts it.
$PY - "$TMP/big.nii" <<'PYEOF'
import struct, sys
n = 40
h = bytearray(348)
struct.pack_into('<i', h, 0, 348)
struct.pack_into('<8h', h, 40, 3, n, n, n, 1, 1, 1, 1)
struct.pack_into('<hh', h, 70, 16, 32)
struct.pack_into('<8f', h, 76, 1, 1, 1, 1, 1, 1, 1, 1)
struct.pack_into('<ff', h, 108, 352.0, 1.0)
h[344:348] = b'n+1\0'
open(sys.argv[1], 'wb').write(bytes(h) + b'\0' * 4 + b'\0\0\x80\x3f' * n ** 3)
PYEOF
: >"$TMP/acked"
: >"$TMP/incomplete"
KILLS=0
BADDB=0
INCOMPLETE=0
MISSED=0
CUT_ACKED=0
start_daemon $FLAGS || exit 1
req POST /v1/volumes -H "$AA" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)

r=0
while [ $r -lt "$ROUNDS" ]; do
    # 1. during an upload (256 KiB at 100 KiB/s)
    curl -s -o "$TMP/up.json" -w '%{http_code}' --limit-rate 100k -H "$AA" -H "$OCT" \
        --data-binary @"$TMP/big.nii" "$URL/v1/volumes" >"$TMP/up.code" 2>/dev/null &
    UP=$!
    sleep 0.8
    crash
    wait $UP 2>/dev/null
    [ "$(cat "$TMP/up.code")" = 201 ] && CUT_ACKED=$((CUT_ACKED + 1))
    start_daemon $FLAGS || exit 1

    # 2. just after the claim
    submit
    wait_until "SELECT state = 'running' FROM jobs WHERE id = '$LAST'" || MISSED=$((MISSED + 1))
    crash
    start_daemon $FLAGS || exit 1

    # 3. while it runs (progress stored)
    submit
    wait_until "SELECT state = 'running' AND phase IS NOT NULL FROM jobs WHERE id = '$LAST'" ||
        MISSED=$((MISSED + 1))
    crash
    start_daemon $FLAGS || exit 1

    # 4. while its outputs are written
    submit
    wait_until "SELECT 1 FROM jobs WHERE id = '$LAST' AND state = 'running'" >/dev/null
    i=0
    until ls "$TMP/var/jobs/$LAST" 2>/dev/null | grep -q . || [ $i -ge 1500 ]; do
        sleep 0.02
        i=$((i + 1))
    done
    [ $i -ge 1500 ] && MISSED=$((MISSED + 1))
    crash
    start_daemon $FLAGS || exit 1
    r=$((r + 1))
done
NACK=$(wc -l <"$TMP/acked" | tr -d ' ')
echo "# $KILLS kills ($ROUNDS rounds x 4 points), $NACK jobs acknowledged, $MISSED points missed"
check integrity_after_every_crash [ "$BADDB" = 0 ]
if [ "$INCOMPLETE" = 0 ]; then pass final_names_always_complete; else fail final_names_always_complete "$(head -n 3 "$TMP/incomplete")"; fi
check kill_points_reached [ "$MISSED" = 0 ]
check cut_upload_not_acknowledged [ "$CUT_ACKED" = 0 ]
# The cut uploads left nothing: one volume, tmp/ empty after the restarts.
check cut_upload_no_volume [ "$(db 'SELECT count(*) FROM volumes')" = 1 ]
ls "$TMP/var/tmp" | grep -q . && fail cut_upload_tmp_cleaned || pass cut_upload_tmp_cleaned

# Let everything finish (no more crashes).
t=0
while [ $t -lt 900 ]; do
    [ "$(db "SELECT count(*) FROM jobs WHERE state IN ('queued', 'running')")" = 0 ] && break
    sleep 0.1
    t=$((t + 1))
done
nterm=0
nsucc=0
bad=""
for j in $(cat "$TMP/acked"); do
    n=$(db "SELECT count(*) FROM jobs WHERE id = '$j'")
    req GET "/v1/jobs/$j" -H "$AA"
    s=$(jget status)
    case "$s" in succeeded | failed | cancelled) [ "$n" = 1 ] && nterm=$((nterm + 1)) ;; *) bad="$bad $j:$s" ;; esac
    if [ "$s" = succeeded ]; then
        nsucc=$((nsucc + 1))
        for name in mesh.vtu mesh.msh mesh.mesh mesh.sol stats.json; do
            req GET "/v1/jobs/$j/outputs/$name" -H "$AA"
            size=$(stat -c %s "$TMP/var/jobs/$j/$name" 2>/dev/null)
            got=$(wc -c <"$TMP/body" | tr -d ' ')
            if [ "$CODE" != 200 ] || [ "$got" != "$size" ]; then bad="$bad $j/$name:$CODE"; fi
        done
    fi
done
echo "# $nterm of $NACK acknowledged jobs terminal ($nsucc succeeded); attempts: $(db "SELECT group_concat(attempts, ' ') FROM jobs")"
if [ "$nterm" = "$NACK" ] && [ -z "$bad" ]; then pass acknowledged_jobs_one_terminal_state; else fail acknowledged_jobs_one_terminal_state "$bad"; fi
check succeeded_outputs_complete outputs_complete
echo "# temporaries left in job directories: $(find "$TMP/var/jobs" -name "*.tmp.*" | wc -l)"
check no_duplicate_jobs [ "$(db 'SELECT count(*) FROM jobs')" = "$NACK" ]
stop_daemon
check final_clean_exit [ "$DRC" = 0 ]
check final_integrity [ "$(db 'PRAGMA integrity_check')" = ok ]
check sanitizers_clean sanitizer_clean
finish
