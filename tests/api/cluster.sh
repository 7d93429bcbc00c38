#!/bin/sh
# Scale-out on PostgreSQL: a real PostgreSQL 15 server started by the test
# (tests/pg/pgtmp.sh: initdb + pg_ctl as an unprivileged user on a free
# loopback port), voxtetd nodes on their own loopback ports sharing it and
# one data directory.
#   - two nodes started at the same moment on the empty database: the
#     migrations are applied once (one node applies them, voxtet_schema has
#     one row per file);
#   - 30 tiny jobs created round-robin on three nodes: each succeeds exactly
#     once (attempt 1, one job_finished line in all the logs), its output is
#     downloadable from every node, byte-identical; GET /v1/nodes (admin
#     only) and /metrics show the three nodes;
#   - 12 jobs with a webhook whose first delivery gets 500, created
#     round-robin: every event reaches the receiver exactly twice (500,
#     then 200) whichever node's senders claim it (SKIP LOCKED and a
#     lease: no attempt sent twice), signed, every attempt recorded;
#   - a token made, rotated and revoked with the CLI on the database is
#     accepted, then refused, by every node at once;
#   - kill -9 of a node while it runs jobs: the other nodes reclaim them
#     after the (3 s) lease and all succeed; the killed attempt's late
#     writes (its heartbeat, progress and finish statements, replayed on the
#     database) change nothing;
#   - PostgreSQL stopped while jobs run: /readyz answers 503, nothing is
#     claimed; back up: /readyz 200 and every job succeeds, none lost.
# Skipped (SKIP line, no failure) only when the PostgreSQL binaries are
# absent; deploy/deps.sh installs them.
. "$(dirname "$0")/common.inc"
. "$(dirname "$0")/pgcluster.inc"
pg_cluster cluster
NODE_FLAGS="--lease-seconds 3 --workers 2 --webhook-allow-loopback 1 --webhook-backoff-ms 300"

# Two nodes at the same moment on the empty database.
start_node na
start_node nb
if wait_up "$na_URL" && wait_up "$nb_URL"; then pass two_nodes_up; else
    fail two_nodes_up
    tail -n 5 "$TMP/na.log" "$TMP/nb.log"
    exit 1
fi
APPLIED=$(cat "$TMP/na.log" "$TMP/nb.log" | $PY -c '
import json, sys
print(sum(json.loads(l).get("migrations_applied", 0) for l in sys.stdin if l.startswith("{")))')
NMIG=$(ls migrations/postgresql/*.sql | wc -l | tr -d ' ')
check migrations_applied_once [ "$APPLIED" = "$NMIG" ]
check schema_rows_once [ "$(psql_q 'SELECT count(*), count(DISTINCT version) FROM voxtet_schema')" = "$NMIG|$NMIG" ]
start_node nc
wait_up "$nc_URL" || { fail third_node_up; exit 1; }
URLS="$na_URL $nb_URL $nc_URL"

TA=$("$VD" token create --name alice --store "$PG" --data-dir "$TMP/var" 2>"$TMP/ta.err")
sed -n 's/^webhook secret: //p' "$TMP/ta.err" >"$TMP/secrets"
TADM=$("$VD" token create --name ops --admin --store "$PG" --data-dir "$TMP/var")
AA="Authorization: Bearer $TA"
phantom "$TMP/s.nii.gz" 16
URL=$na_URL
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
check upload_on_a [ "$CODE" = 201 ]
VOL=$(jget id)

# The bulk work in Python (http.client): create jobs round-robin, wait for
# them, download every output from every node.
cat >"$TMP/cl.py" <<'PYEOF'
import hashlib, http.client, json, sys, time
from urllib.parse import urlparse

def call(base, method, path, token, body=None):
    u = urlparse(base)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    h = {"Authorization": "Bearer " + token}
    if body is not None:
        h["Content-Type"] = "application/json"
        body = json.dumps(body)
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, data

cmd, token = sys.argv[1], sys.argv[2]
urls = sys.argv[3].split()
if cmd == "create":  # create VOL N OUT: N jobs round-robin, ids to OUT
    vol, n, out = sys.argv[4], int(sys.argv[5]), sys.argv[6]
    ids = []
    for i in range(n):
        st, data = call(urls[i % len(urls)], "POST", "/v1/jobs", token,
                        {"volume_id": vol, "outputs": ["vtu"]})
        if st != 201:
            sys.exit("create %d on %s: %d %s" % (i, urls[i % len(urls)], st, data[:200]))
        ids.append(json.loads(data)["id"])
    open(out, "w").write("\n".join(ids) + "\n")
elif cmd == "wait":  # wait IDS SECONDS: every job final, polling all nodes
    ids = open(sys.argv[4]).read().split()
    deadline = time.time() + float(sys.argv[5])
    final = {}
    k = 0
    while time.time() < deadline and len(final) < len(ids):
        for j in ids:
            if j in final:
                continue
            try:
                st, data = call(urls[k % len(urls)], "GET", "/v1/jobs/" + j, token)
            except OSError:
                st = 0
            k += 1
            if st == 200:
                d = json.loads(data)
                if d["status"] in ("succeeded", "failed", "cancelled"):
                    final[j] = d
        time.sleep(0.2)
    bad = [(j, final.get(j, {}).get("status")) for j in ids
           if final.get(j, {}).get("status") != "succeeded"]
    print("# %d/%d succeeded" % (len(ids) - len(bad), len(ids)))
    if bad:
        sys.exit("not succeeded: %s" % bad[:5])
elif cmd == "outputs":  # outputs IDS: each output from every node, identical
    ids = open(sys.argv[4]).read().split()
    for j in ids:
        digests = set()
        for u in urls:
            st, data = call(u, "GET", "/v1/jobs/%s/outputs/mesh.vtu" % j, token)
            if st != 200 or len(data) < 100:
                sys.exit("output of %s from %s: %d" % (j, u, st))
            digests.add(hashlib.sha256(data).hexdigest())
        if len(digests) != 1:
            sys.exit("output of %s differs between nodes" % j)
PYEOF
cl() { $PY "$TMP/cl.py" "$@"; }
# job_finished lines per job id over every node's log.
finished_once() {
    cat "$TMP"/n?.log | $PY -c '
import collections, json, sys
ids = open(sys.argv[1]).read().split()
n = collections.Counter()
for l in sys.stdin:
    if l.startswith("{"):
        d = json.loads(l)
        if d.get("event") == "job_finished" and d.get("status") == "succeeded":
            n[d.get("job")] += 1
sys.exit(0 if all(n[j] == 1 for j in ids) else 1)' "$1"
}

if cl create "$TA" "$URLS" "$VOL" 30 "$TMP/ids1"; then pass create_30_round_robin; else fail create_30_round_robin; fi
if cl wait "$TA" "$URLS" "$TMP/ids1" 240; then pass all_30_succeeded; else fail all_30_succeeded; fi
IDLIST=$(sed "s/.*/'&'/" "$TMP/ids1" | paste -sd, -)
check each_attempt_1 [ "$(psql_q "SELECT count(*) FROM jobs WHERE id IN ($IDLIST) AND state = 'succeeded' AND attempts = 1")" = 30 ]
check finished_exactly_once finished_once "$TMP/ids1"
if cl outputs "$TA" "$URLS" "$TMP/ids1"; then pass outputs_from_every_node; else fail outputs_from_every_node; fi
RAN_ON=$(for n in na nb nc; do grep -q '"event":"job_started"' "$TMP/$n.log" && echo "$n"; done | wc -l)
echo "# jobs ran on $RAN_ON of 3 nodes"

# Webhooks on the shared store: every node's senders claim from one outbox.
$PY "$(dirname "$0")/webhook_recv.py" "$TMP/rport" "$TMP/recv.log" "$TMP/secrets" &
EXTRA_PIDS=$!
: >"$TMP/recv.log"
i=0
while [ ! -s "$TMP/rport" ] && [ $i -lt 100 ]; do sleep 0.1; i=$((i + 1)); done
HOOK="http://127.0.0.1:$(cat "$TMP/rport")/fail1"
: >"$TMP/ids_wh"
i=0
for u in $URLS $URLS $URLS $URLS; do
    curl -s -H "$AA" -H "Content-Type: application/json" \
        -d "{\"volume_id\":\"$VOL\",\"notify\":{\"url\":\"$HOOK/$i\"}}" "$u/v1/jobs" |
        $PY -c 'import json, sys; print(json.load(sys.stdin)["id"])' >>"$TMP/ids_wh"
    i=$((i + 1))
done
if cl wait "$TA" "$URLS" "$TMP/ids_wh" 240; then pass webhook_jobs_succeeded; else fail webhook_jobs_succeeded; fi
check webhooks_each_attempt_once $PY - "$TMP/recv.log" "$TMP/ids_wh" <<'PYEOF'
import collections, json, sys, time
ids = set(open(sys.argv[2]).read().split())
end = time.time() + 60
while True:
    recs = [r for r in map(json.loads, open(sys.argv[1]))
            if json.loads(r['body'])['data']['id'] in ids]
    done = {json.loads(r['body'])['data']['id'] for r in recs if r['status'] == 200}
    if done == ids or time.time() > end:
        break
    time.sleep(0.2)
time.sleep(1)  # a duplicate would come now
recs = [r for r in map(json.loads, open(sys.argv[1]))
        if json.loads(r['body'])['data']['id'] in ids]
per = collections.defaultdict(list)
for r in recs:
    per[r['id']].append(r['status'])
assert len(per) == len(ids) == 12, (len(per), len(ids))
assert all(v == [500, 200] for v in per.values()), dict(per)
assert all(r['verified'] == 0 for r in recs), 'a signature did not verify'
PYEOF
SENT_BY=$(for n in na nb nc; do grep -q '"event":"webhook_attempt"' "$TMP/$n.log" && echo "$n"; done | wc -l)
echo "# webhook attempts sent by $SENT_BY of 3 nodes"
WJ=$(head -n 1 "$TMP/ids_wh")
URL=$nc_URL
req GET "/v1/jobs/$WJ/deliveries" -H "$AA"
check webhook_deliveries_any_node [ "$(jget items.0.status):$(jget items.0.attempts.1.http_status)" = delivered:200 ]
IDLIST=$(sed "s/.*/'&'/" "$TMP/ids_wh" | paste -sd, -)
check webhook_attempts_in_store [ "$(psql_q "SELECT count(*) FROM webhook_attempts a JOIN webhook_events e ON e.seq = a.event_seq WHERE e.job_id IN ($IDLIST)")" = 24 ]

# The cluster view: admin only.
URL=$nb_URL
req GET /v1/nodes -H "Authorization: Bearer $TADM"
if [ "$CODE" = 200 ] && $PY -c "
import json, sys
d = json.load(open('$TMP/body'))
ids = sorted(n['id'] for n in d['nodes'] if n['alive'])
self_ = [n['id'] for n in d['nodes'] if n['self']]
sys.exit(0 if ids == ['na', 'nb', 'nc'] and self_ == ['nb'] and d['store'] == 'postgresql' else 1)"; then
    pass nodes_listed
else
    fail nodes_listed "$CODE $(head -c 300 "$TMP/body")"
fi
req GET /v1/nodes -H "$AA"
check nodes_need_admin [ "$CODE" = 403 ]
req GET /metrics
check metrics_nodes grep -q '^voxtet_nodes_alive 3$' "$TMP/body"

# The token lifecycle on the shared store: a rotation or a revocation made
# with the CLI holds on every node at once (no node caches a token).
TB=$("$VD" token create --name bob --store "$PG" --data-dir "$TMP/var")
URL=$nc_URL
req GET /v1/jobs -H "Authorization: Bearer $TB"
check token_on_any_node [ "$CODE" = 200 ]
TB2=$("$VD" token rotate bob --grace-seconds 0 --store "$PG" --data-dir "$TMP/var" 2>/dev/null)
URL=$na_URL
req GET /v1/jobs -H "Authorization: Bearer $TB"
c_old=$CODE
req GET /v1/jobs -H "Authorization: Bearer $TB2"
check token_rotated_on_every_node [ "${TB2:+new}:$c_old:$CODE" = new:401:200 ]
"$VD" token revoke bob --store "$PG" --data-dir "$TMP/var" >/dev/null
URL=$nb_URL
req GET /v1/jobs -H "Authorization: Bearer $TB2"
check token_revoked_on_every_node [ "$CODE" = 401 ]
"$VD" token list --store "$PG" --data-dir "$TMP/var" >"$TMP/tokens"
check token_list_shared grep -q "bob .* 20[0-9][0-9]-.*Z  *revoked" "$TMP/tokens"

# kill -9 of a node while it runs jobs.  Node nb is restarted with slow
# output writing (3 s per file) so its jobs are still running when killed.
kill -TERM "$nb_PID"
wait "$nb_PID" 2>/dev/null
VOXTET_FAULT=slow-outputs=3000 start_node nb
wait_up "$nb_URL" || { fail restart_nb; exit 1; }
URLS="$na_URL $nb_URL $nc_URL"
: >"$TMP/ids2"
cl create "$TA" "$nb_URL" "$VOL" 8 "$TMP/ids2" || fail create_for_kill
t=0
while [ $t -lt 200 ]; do
    [ "$(grep -c '"event":"job_started"' "$TMP/nb.log")" -ge 1 ] && break
    sleep 0.1
    t=$((t + 1))
done
sleep 0.5
kill -9 "$nb_PID"
wait "$nb_PID" 2>/dev/null
# The jobs the killed node had started and not finished: its lost attempts.
LOST=$($PY -c '
import json, sys
started, done = {}, set()
for l in open(sys.argv[1]):
    if not l.startswith("{"):
        continue
    d = json.loads(l)
    if d.get("event") == "job_started":
        started[d["job"]] = d["attempt"]
    elif d.get("event") in ("job_finished", "job_released"):
        done.add(d["job"])
print(" ".join("%s:%d" % (j, a) for j, a in started.items() if j not in done))' "$TMP/nb.log")
check killed_while_running [ -n "$LOST" ]
URLS="$na_URL $nc_URL"
if cl wait "$TA" "$URLS" "$TMP/ids2" 180; then pass reclaimed_and_succeeded; else fail reclaimed_and_succeeded; fi
check reclaim_logged grep -q '"event":"lease_reclaim"' "$TMP/na.log" "$TMP/nc.log"
# Replay the killed attempts' late writes, exactly as the worker's guarded
# statements (server/store_pg.c), with the old attempt numbers.
late_ok=1
for la in $LOST; do
    j=${la%:*}
    a=${la#*:}
    before=$(psql_q "SELECT state, attempts, finished_ms, progress FROM jobs WHERE id = '$j'")
    r1=$(psql "$PG" -Atq -c "UPDATE jobs SET lease_until_ms = 1 WHERE id = '$j' AND attempts = $a AND state = 'running' RETURNING cancel_requested" | wc -l)
    r2=$(psql "$PG" -At -c "UPDATE jobs SET progress = GREATEST(progress, 0.5), stage = 9 WHERE id = '$j' AND attempts = $a AND state = 'running'")
    r3=$(psql "$PG" -At -c "UPDATE jobs SET state = 'failed', error = 'late', finished_ms = 1 WHERE id = '$j' AND attempts = $a AND state = 'running'")
    after=$(psql_q "SELECT state, attempts, finished_ms, progress FROM jobs WHERE id = '$j'")
    if [ "$r1" != 0 ] || [ "$r2" != "UPDATE 0" ] || [ "$r3" != "UPDATE 0" ] ||
        [ "$before" != "$after" ] || [ "${after%%|*}" != succeeded ]; then
        late_ok=0
        echo "# late write of $j attempt $a: $r1 / $r2 / $r3, $before -> $after"
    fi
    [ "$(psql_q "SELECT attempts > $a FROM jobs WHERE id = '$j'")" = t ] || late_ok=0
done
[ -n "$LOST" ] || late_ok=0 # nothing replayed proves nothing
check late_writes_refused [ "$late_ok" = 1 ]
if cl outputs "$TA" "$URLS" "$TMP/ids2"; then pass outputs_after_kill; else fail outputs_after_kill; fi

# PostgreSQL goes away while jobs run, then comes back.
: >"$TMP/ids3"
cl create "$TA" "$URLS" "$VOL" 8 "$TMP/ids3" || fail create_for_restart
t=0
while [ $t -lt 100 ]; do
    [ "$(psql_q "SELECT count(*) FROM jobs WHERE state = 'running'")" -ge 2 ] && break
    sleep 0.1
    t=$((t + 1))
done
sh "$PGTMP" down "$TMP/pg"
sleep 1
URL=$na_URL
req GET /readyz
check readyz_503_without_db [ "$CODE" = 503 ]
sleep 2
sh "$PGTMP" up "$TMP/pg"
t=0
while [ $t -lt 100 ]; do
    req GET /readyz
    [ "$CODE" = 200 ] && break
    sleep 0.1
    t=$((t + 1))
done
check readyz_200_when_back [ "$CODE" = 200 ]
if cl wait "$TA" "$URLS" "$TMP/ids3" 180; then pass none_lost_after_db_restart; else fail none_lost_after_db_restart; fi
check ids3_each_once finished_once "$TMP/ids3"

# Idle nodes while the database is away: their claims fail (logged once),
# and they claim again when it is back.
sh "$PGTMP" down "$TMP/pg"
sleep 2
check claims_stop_without_db grep -q '"event":"claim_failed"' "$TMP/na.log"
sh "$PGTMP" up "$TMP/pg"
t=0
while [ $t -lt 100 ]; do
    grep -q '"event":"claim_resumed"' "$TMP/na.log" && break
    sleep 0.1
    t=$((t + 1))
done
check claims_resumed grep -q '"event":"claim_resumed"' "$TMP/na.log"
: >"$TMP/ids4"
cl create "$TA" "$URLS" "$VOL" 2 "$TMP/ids4" || fail create_after_db_back
if cl wait "$TA" "$URLS" "$TMP/ids4" 120; then pass runs_after_db_back; else fail runs_after_db_back; fi
check total_succeeded [ "$(psql_q "SELECT count(*) FROM jobs WHERE state = 'succeeded'")" = 60 ] # 48 + 12 with webhooks

for n in na nc; do
    eval "kill -TERM \$${n}_PID; wait \$${n}_PID"
    _rc=$?
    check "${n}_clean_exit" [ $_rc = 0 ]
done
NODE_PIDS=""
if ! grep -q -E 'ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:' "$TMP"/n?.log; then
    pass sanitizer_clean
else
    fail sanitizer_clean
fi
finish
