#!/bin/sh
# Load and soak of voxtetd on loopback (bounded, stops by itself):
#
#   sh tests/bench/load.sh [BUILD=build/release] [DEBUG_BUILD=build/debug]
#
#  1. load: a release daemon with 2 workers kept busy (4 jobs adapting a
#     48^3 sphere at telm 2.5, so two always run), and wrk (installed here
#     when missing and root) for LOAD_SECONDS (10) per run; LOAD_RUNS
#     ("status:16 status:32 status:64 mixed:32") names each run's kind and
#     client count: "status" polls GET /v1/jobs/ID of the running jobs,
#     "mixed" adds the list GET /v1/jobs?limit=20.  Reports requests/s,
#     p50/p90/p99/max latency and errors (socket errors, timeouts, non-2xx);
#     zero errors and both workers busy are required of every run, and the
#     runs with LOAD_CONNECTIONS (32) clients must also reach >= 2000
#     requests/s with p99 < 50 ms (the other counts show the curve).
#  2. leaks: the debug (ASan + LeakSanitizer) daemon under a shorter
#     polling run (LSAN_SECONDS, 5), then SIGTERM: exit 0 and no report.
#  3. memory: a release daemon polled for SOAK_SECONDS (60) with VmRSS
#     sampled every second; flat means the mean of the last quarter is
#     within 5% (or 2 MiB) of the mean of the second quarter (the first
#     quarter is warm-up: caches, SQLite pages, thread stacks).
# Prints a table and "load: PASS" / "load: FAIL ..." lines; exit status 1
# when a target is missed.
B=${1:-build/release}
BD=${2:-build/debug}
SECS=${LOAD_SECONDS:-10}
CONN=${LOAD_CONNECTIONS:-32}
RUNS=${LOAD_RUNS:-status:16 status:32 status:64 mixed:32}
LSAN_SECS=${LSAN_SECONDS:-5}
SOAK=${SOAK_SECONDS:-60}
PY=/usr/bin/python3
T=$(mktemp -d /tmp/vt-load-XXXXXX)
DPID=""
trap '[ -n "$DPID" ] && kill -9 $DPID 2>/dev/null; rm -rf "$T"' EXIT
trap 'exit 1' INT TERM
FAILS=""
miss() { FAILS="$FAILS; $1"; echo "load: FAIL $1"; }

if ! command -v wrk >/dev/null; then
    if [ "$(id -u)" = 0 ]; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq wrk >/dev/null 2>&1
    fi
    command -v wrk >/dev/null || { echo "load: wrk missing (apt-get install wrk)"; exit 1; }
fi
for b in "$B/voxtetd" "$B/voxtet"; do
    [ -x "$b" ] || { echo "load: $b is not built"; exit 1; }
done
LSAN=1
[ -x "$BD/voxtetd" ] || { LSAN=""; echo "# $BD/voxtetd is not built (make): leak check skipped"; }

free_port() { $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
start() { # BIN DATA [FLAGS]: sets DPID, URL
    _bin=$1
    _data=$2
    shift 2
    PORT=$(free_port)
    URL="http://127.0.0.1:$PORT"
    # All of wrk's connections come from one address, as from a reverse
    # proxy: the per-client limit is raised to the runs' largest count.
    "$_bin" --listen "127.0.0.1:$PORT" --data-dir "$_data" --log-level warn \
        --max-connections 512 --max-connections-per-client 256 "$@" \
        >>"$T/daemon.log" 2>&1 &
    DPID=$!
    _i=0
    until curl -s -o /dev/null "$URL/healthz"; do
        _i=$((_i + 1))
        [ $_i -ge 100 ] && { echo "load: daemon did not start"; tail -n 5 "$T/daemon.log"; exit 1; }
        sleep 0.1
    done
}
stop() {
    kill -TERM "$DPID"
    wait "$DPID"
    DRC=$?
    DPID=""
}
jfield() { $PY -c "import json,sys; print(json.load(open('$1'))$2)"; }

# wrk script: tests/bench/paths.lua (paths from $T/paths, round robin).
LUA_SCRIPT="$(dirname "$0")/paths.lua"

# ---- 1. load while two jobs adapt ----
mkdir -p "$T/var"
TOKEN=$("$B/voxtetd" token create --name load --data-dir "$T/var")
start "$B/voxtetd" "$T/var" --workers 2
"$B/voxtet" phantom sphere -o "$T/s48.nii.gz" --n 48 >/dev/null
curl -s -o "$T/vol.json" -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/octet-stream' \
    --data-binary @"$T/s48.nii.gz" "$URL/v1/volumes"
VOL=$(jfield "$T/vol.json" "['id']")
: >"$T/jobs"
for i in 1 2 3 4 5 6; do
    curl -s -o "$T/job.json" -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/json' \
        -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":2.5,\"threads\":1},\"outputs\":[\"vtu\"]}" \
        "$URL/v1/jobs"
    jfield "$T/job.json" "['id']" >>"$T/jobs"
done
running() {
    curl -s -o "$T/list.json" -H "Authorization: Bearer $TOKEN" "$URL/v1/jobs?status=running&limit=10"
    $PY -c "import json; print(len(json.load(open('$T/list.json'))['items']))"
}
i=0
until [ "$(running)" = 2 ] || [ $i -ge 100 ]; do sleep 0.1; i=$((i + 1)); done
export LOAD_TOKEN="$TOKEN" LOAD_PATHS="$T/paths"
printf '%-14s %9s %9s %8s %8s %8s %8s %7s %8s\n' run requests req/s p50_ms p90_ms p99_ms max_ms errors busy
for rc in $RUNS; do
    run=${rc%%:*}
    c=${rc#*:}
    head -n 2 "$T/jobs" | sed 's|^|/v1/jobs/|' >"$T/paths"
    [ $run = mixed ] && echo "/v1/jobs?limit=20" >>"$T/paths"
    before=$(running)
    wrk -t 2 -c "$c" -d "${SECS}s" --timeout 5s -s "$LUA_SCRIPT" "$URL" >"$T/wrk.$run" 2>&1
    after=$(running)
    tail -n 1 "$T/wrk.$run" >"$T/$run.json"
    $PY - "$T/$run.json" "$run x$c" "$before/$after" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1]))
print('%-14s %9d %9.0f %8.2f %8.2f %8.2f %8.2f %7d %8s' % (
    sys.argv[2], d['requests'], d['rps'],
    d['p50_ms'], d['p90_ms'], d['p99_ms'], d['max_ms'],
    d['socket_errors'] + d['non_2xx'] + d['timeouts'], sys.argv[3]))
PYEOF
    ok=$($PY -c "
import json
d = json.load(open('$T/$run.json'))
bad = []
if $c == $CONN and d['rps'] < 2000: bad.append('%.0f req/s < 2000' % d['rps'])
if $c == $CONN and d['p99_ms'] >= 50: bad.append('p99 %.1f ms >= 50' % d['p99_ms'])
e = d['socket_errors'] + d['non_2xx'] + d['timeouts']
if e: bad.append('%d errors' % e)
print('; '.join(bad))")
    [ -n "$ok" ] && miss "$run x$c: $ok"
    [ "$before" = 2 ] && [ "$after" = 2 ] || miss "$run x$c: workers busy before/after $before/$after, not 2/2"
done
echo "# targets at $CONN connections; 2 wrk threads, ${SECS}s per run, 2 of 6 jobs (48^3 sphere, telm 2.5) adapting; $(nproc) CPUs, load average $(cut -d' ' -f1-3 /proc/loadavg)"
stop
[ "$DRC" = 0 ] || miss "release daemon exit $DRC after SIGTERM"

# ---- 2. LeakSanitizer on the debug build (the release daemon without it) ----
mkdir -p "$T/dvar"
DB=${LSAN:+$BD}
DB=${DB:-$B}
DTOKEN=$("$DB/voxtetd" token create --name leak --data-dir "$T/dvar")
: >"$T/daemon.log"
ASAN_OPTIONS=detect_leaks=1 start "$DB/voxtetd" "$T/dvar" --workers 1
"$B/voxtet" phantom sphere -o "$T/s10.nii.gz" --n 10 >/dev/null
curl -s -o "$T/dvol.json" -H "Authorization: Bearer $DTOKEN" -H 'Content-Type: application/octet-stream' \
    --data-binary @"$T/s10.nii.gz" "$URL/v1/volumes"
DVOL=$(jfield "$T/dvol.json" "['id']")
curl -s -o "$T/djob.json" -H "Authorization: Bearer $DTOKEN" -H 'Content-Type: application/json' \
    -d "{\"volume_id\":\"$DVOL\",\"outputs\":[\"vtu\"]}" "$URL/v1/jobs"
DJOB=$(jfield "$T/djob.json" "['id']")
i=0
until curl -s -H "Authorization: Bearer $DTOKEN" "$URL/v1/jobs/$DJOB" | grep -q '"succeeded"' || [ $i -ge 600 ]; do
    sleep 0.1
    i=$((i + 1))
done
printf '%s\n' "/v1/jobs/$DJOB" "/v1/jobs?limit=20" "/v1/jobs/$DJOB/progress" "/v1/volumes/$DVOL" \
    "/v1/jobs/$DJOB/outputs/mesh.vtu" "/v1/jobs/$DJOB/outputs/stats.json" "/v1/nothing" \
    "/v1/jobs/00000000-0000-4000-8000-000000000000" "/metrics" >"$T/paths"
LOAD_TOKEN="$DTOKEN" wrk -t 2 -c 16 -d "${LSAN_SECS}s" --timeout 5s -s "$LUA_SCRIPT" "$URL" >"$T/wrk.lsan" 2>&1
stop
lreq=$(tail -n 1 "$T/wrk.lsan" | $PY -c "import json,sys; print(json.load(sys.stdin)['requests'])" 2>/dev/null)
if [ -z "$LSAN" ]; then
    echo "leaks: not checked (no debug build); release daemon exit $DRC after $lreq requests"
elif [ "$DRC" = 0 ] && ! grep -q -E 'LeakSanitizer|AddressSanitizer|runtime error' "$T/daemon.log"; then
    echo "leaks: debug daemon, ${LSAN_SECS}s of polling ($lreq requests over 9 routes incl. downloads and 404s), SIGTERM exit 0, no LeakSanitizer report"
else
    miss "leak check: exit $DRC; $(grep -m 3 -E 'LeakSanitizer|SUMMARY' "$T/daemon.log")"
fi

# ---- 3. RSS over a longer release soak ----
start "$B/voxtetd" "$T/dvar" --workers 1
LOAD_TOKEN="$DTOKEN" wrk -t 2 -c 32 -d "${SOAK}s" --timeout 5s -s "$LUA_SCRIPT" "$URL" >"$T/wrk.soak" 2>&1 &
WPID=$!
: >"$T/rss"
s=0
while [ $s -lt "$SOAK" ]; do
    sleep 1
    sed -n 's/^VmRSS:[[:space:]]*\([0-9]*\) kB/\1/p' "/proc/$DPID/status" >>"$T/rss"
    s=$((s + 1))
done
wait $WPID
stop
sreq=$(tail -n 1 "$T/wrk.soak" | $PY -c "import json,sys; print(json.load(sys.stdin)['requests'])" 2>/dev/null)
res=$($PY - "$T/rss" <<'PYEOF'
import sys
v = [int(x) for x in open(sys.argv[1]).read().split()]
q = max(1, len(v) // 4)
a = sum(v[q:2 * q]) / q
b = sum(v[-q:]) / q
flat = b - a <= max(0.05 * a, 2048)
print('%s %.1f %.1f %.1f %.1f' % ('flat' if flat else 'GROWING', a / 1024, b / 1024, min(v) / 1024, max(v) / 1024))
PYEOF
)
set -- $res
echo "memory: release daemon, ${SOAK}s soak, $sreq requests: VmRSS second quarter ${2} MiB, last quarter ${3} MiB (min ${4}, max ${5} MiB): $1"
[ "$1" = flat ] || miss "RSS grows: ${2} -> ${3} MiB"
if [ -z "$FAILS" ]; then echo "load: PASS"; else exit 1; fi
