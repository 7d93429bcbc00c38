#!/bin/sh
# Scale-out benchmarks on a throw-away PostgreSQL 15 (tests/pg/pgtmp.sh,
# fsync on as in production), release build (make bench):
#
#   sh tests/bench/cluster.sh [BUILD=build/release]
#
#  1. queue: tests/bench/queue_bench drains QUEUE_JOBS (2,000) tiny jobs (a 16^3 volume)
#     with 1, 2 and 4 nodes of 2 workers: jobs/s, claim latency p50/p99,
#     queue overhead per job (claim + heartbeat + progress + finish; target
#     < 20 ms).  The same with the jobs spread over 4 tokens (the fair
#     claim's choice between tokens, 4 nodes), and with the SQLite store
#     (1 node) for comparison.
#  2. wake-up: three idle nodes; 20 jobs submitted one at a time, each
#     after the previous finished: started - created per job (the LISTEN
#     wake-up; target < 100 ms).
#  3. polling: three nodes, two workers each kept busy (48^3 jobs), one wrk
#     per node polling running jobs' status for POLL_SECONDS (10) with
#     POLL_CONNECTIONS (16) clients each, twice:
#       paced: each client waits POLL_PACE_MS (12) after an answer before its
#         next request, so the load offered is set (at most 3 x 16 / 12 ms,
#         4,000 req/s) and the latency is the service's: requests/s in total
#         (target >= 2,000) and p99 (target < 50 ms);
#       flood: no pause, the saturation throughput; its latency is the
#         clients' own queue (48 connections / throughput), shown, no target.
#     The nodes allow 64 connections per client address (--max-connections-
#     per-client): the bench's 48 clients all come from 127.0.0.1.
# Prints tables and "cluster: PASS|MISS ..." lines; never fails on time.
B=${1:-build/release}
NJOBS=${QUEUE_JOBS:-2000}
SECS=${POLL_SECONDS:-10}
CONN=${POLL_CONNECTIONS:-16}
PACE=${POLL_PACE_MS:-12}
PY=/usr/bin/python3
here=$(dirname "$0")
PGTMP="$here/../pg/pgtmp.sh"
T=$(mktemp -d /tmp/vt-cluster-XXXXXX)
PIDS=""
trap '[ -n "$PIDS" ] && kill -9 $PIDS 2>/dev/null; sh "$PGTMP" stop "$T/pg"; rm -rf "$T"' EXIT
trap 'exit 1' INT TERM
for b in "$B/voxtetd" "$B/voxtet" "$B/tests/bench/queue_bench"; do
    [ -x "$b" ] || { echo "cluster: $b is not built (make bench)"; exit 1; }
done
sh "$PGTMP" available || { echo "cluster: PostgreSQL 15 not installed (deploy/deps.sh)"; exit 1; }
if ! command -v wrk >/dev/null && [ "$(id -u)" = 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -qq wrk \
        >/dev/null 2>&1
fi
PG=$(PG_FSYNC=on sh "$PGTMP" start "$T/pg") || { echo "cluster: PostgreSQL did not start"; exit 1; }

echo "== queue: $NJOBS jobs, PostgreSQL (fsync on)"
"$B/tests/bench/queue_bench" "$PG" migrations "$NJOBS" 1 2 4
echo "== queue: $NJOBS jobs over 4 tokens, PostgreSQL, 4 nodes"
QUEUE_TENANTS=4 "$B/tests/bench/queue_bench" "$PG" migrations "$NJOBS" 4 | tail -n 1
echo "== queue: $NJOBS jobs, SQLite (synchronous=FULL), one node"
"$B/tests/bench/queue_bench" "$T/queue.db" migrations "$NJOBS" 1 | tail -n 1

free_port() { $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
mkdir -p "$T/var"
URLS=""
for n in 1 2 3; do
    p=$(free_port)
    "$B/voxtetd" --listen "127.0.0.1:$p" --data-dir "$T/var" --store "$PG" --workers 2 \
        --max-connections-per-client 64 --log-level warn --node-id "bench-$n" >>"$T/node$n.log" 2>&1 &
    PIDS="$PIDS $!"
    URLS="$URLS http://127.0.0.1:$p"
done
for u in $URLS; do
    i=0
    until curl -s -o /dev/null "$u/healthz"; do
        i=$((i + 1))
        [ $i -ge 100 ] && { echo "cluster: a node did not start"; exit 1; }
        sleep 0.1
    done
done
TOKEN=$("$B/voxtetd" token create --name poll --store "$PG" --data-dir "$T/var")
"$B/voxtet" phantom sphere -o "$T/s16.nii.gz" --n 16 >/dev/null
"$B/voxtet" phantom sphere -o "$T/s48.nii.gz" --n 48 >/dev/null

# 2. wake-up latency on an idle cluster (Python client, one job at a time).
$PY - "$TOKEN" "$T/s16.nii.gz" $URLS <<'PYEOF'
import http.client, json, sys, time
from urllib.parse import urlparse
token, vol_path, urls = sys.argv[1], sys.argv[2], sys.argv[3:]
def call(base, method, path, body=None, ctype="application/json"):
    u = urlparse(base)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    c.request(method, path, body=body, headers={"Authorization": "Bearer " + token,
                                                "Content-Type": ctype})
    r = c.getresponse()
    d = r.read()
    c.close()
    return r.status, json.loads(d) if d else None
st, v = call(urls[0], "POST", "/v1/volumes", open(vol_path, "rb").read(),
             "application/octet-stream")
lat = []
for i in range(20):
    time.sleep(0.7)  # every worker idle, waiting on LISTEN
    st, j = call(urls[i % 3], "POST", "/v1/jobs",
                 json.dumps({"volume_id": v["id"], "outputs": ["vtu"]}))
    while True:
        st, d = call(urls[(i + 1) % 3], "GET", "/v1/jobs/" + j["id"])
        if d["status"] in ("succeeded", "failed", "cancelled"):
            break
        time.sleep(0.05)
    def ms(t):
        from datetime import datetime
        return datetime.strptime(t, "%Y-%m-%dT%H:%M:%S.%fZ").timestamp() * 1000
    lat.append(ms(d["started"]) - ms(d["created"]))
lat.sort()
print("== wake-up: created -> started on an idle 3-node cluster, 20 jobs")
print("%-8s %8s %8s %8s %8s" % ("jobs", "p50_ms", "p90_ms", "max_ms", "target"))
print("%-8d %8.1f %8.1f %8.1f %8s" % (len(lat), lat[len(lat) // 2], lat[int(len(lat) * 0.9)],
                                     lat[-1], "<100ms"))
print("cluster: %s wake-up max %.1f ms" % ("PASS" if lat[-1] < 100 else "MISS", lat[-1]))
PYEOF

# 3. polling through three nodes while every worker adapts a 48^3 sphere.
U1=$(echo $URLS | cut -d' ' -f1)
curl -s -o "$T/vol.json" -H "Authorization: Bearer $TOKEN" \
    -H 'Content-Type: application/octet-stream' --data-binary @"$T/s48.nii.gz" "$U1/v1/volumes"
VOL=$($PY -c "import json; print(json.load(open('$T/vol.json'))['id'])")
: >"$T/jobs"
for i in 1 2 3 4 5 6 7 8 9 10 11 12; do
    curl -s -o "$T/job.json" -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/json' \
        -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":1.5,\"threads\":1},\"outputs\":[\"vtu\"]}" \
        "$U1/v1/jobs"
    $PY -c "import json; print(json.load(open('$T/job.json'))['id'])" >>"$T/jobs"
done
running() {
    curl -s -o "$T/list.json" -H "Authorization: Bearer $TOKEN" "$U1/v1/jobs?status=running&limit=20"
    $PY -c "import json; print(len(json.load(open('$T/list.json'))['items']))"
}
i=0
until [ "$(running)" -ge 6 ] || [ $i -ge 150 ]; do sleep 0.1; i=$((i + 1)); done
sed 's|^|/v1/jobs/|' "$T/jobs" >"$T/paths"
export LOAD_TOKEN="$TOKEN" LOAD_PATHS="$T/paths"
# poll MODE PACE_MS: one wrk per node for SECS seconds, then the table.
poll() {
    busy_before=$(running)
    n=0
    WPIDS=""
    for u in $URLS; do
        n=$((n + 1))
        LOAD_DELAY_MS=$2 wrk -t 1 -c "$CONN" -d "${SECS}s" --timeout 5s -s "$here/paths.lua" \
            "$u" >"$T/wrk.$n" 2>&1 &
        WPIDS="$WPIDS $!"
    done
    wait $WPIDS
    busy_after=$(running)
    echo "== polling, $1: 3 nodes x $CONN clients, ${SECS} s, $busy_before/$busy_after jobs running (before/after)"
    for n in 1 2 3; do tail -n 1 "$T/wrk.$n"; done | $PY -c '
import json, sys
mode = sys.argv[1]
rows = [json.loads(l) for l in sys.stdin if l.startswith("{")]
print("%-6s %9s %9s %8s %8s %8s %7s" % ("node", "requests", "req/s", "p50_ms", "p99_ms", "max_ms", "errors"))
tot = 0
for i, r in enumerate(rows):
    rps = r["rps"]
    r["errors"] = r["socket_errors"] + r["non_2xx"] + r["timeouts"]
    tot += rps
    print("%-6d %9d %9.1f %8.2f %8.2f %8.2f %7d" % (i + 1, r["requests"], rps, r["p50_ms"],
          r["p99_ms"], r["max_ms"], r["errors"]))
p99 = max(r["p99_ms"] for r in rows) if rows else 0
errs = sum(r["errors"] for r in rows)
print("%-6s %9d %9.1f %8s %8.2f %8s %7d" % ("total", sum(r["requests"] for r in rows), tot, "",
      p99, "", errs))
for i, r in enumerate(rows):
    if r["errors"]:
        print("node %d errors: connect %d, read %d, write %d, non-2xx %d, timeouts %d"
              % (i + 1, r["connect"], r["read"], r["write"], r["non_2xx"], r["timeouts"]))
if mode == "paced":
    ok = len(rows) == 3 and tot >= 2000 and p99 < 50 and errs == 0
    print("cluster: %s polling %.0f req/s, worst p99 %.1f ms (target >= 2000 req/s, p99 < 50 ms)"
          % ("PASS" if ok else "MISS", tot, p99))
else:
    print("cluster: flood %.0f req/s, worst p99 %.1f ms, %d errors (saturation, no target)"
          % (tot, p99, errs))' "$1"
}
poll paced "$PACE"
poll flood 0
exit 0
