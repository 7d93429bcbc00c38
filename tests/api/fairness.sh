#!/bin/sh
# Fair scheduling, priority and quotas (issue 20, item 3), over HTTP
# against the real daemon (SQLite store), with tiny phantom volumes and
# each output file held 1 s by VOXTET_FAULT=slow-outputs so the order of
# starts is decided by the claim, not by how fast a job runs (the first job
# of a check writes three formats: the jobs after it are all queued before
# it ends, however loaded the machine):
#   fair      one worker; A queues 20 jobs, then B queues 2: both of B's
#             jobs start before A's 5th (the jobs' `started` timestamps)
#   priority  inside one token: high, then normal, then low, each in
#             creation order; a bad priority is a precise 400
#   running   two workers, A limited to 1 running job (token set): A's
#             second job waits while B's job runs beside A's first
#   queued    --quota-queued 3: the job past it is 429 problem+json with
#             Retry-After (a replayed Idempotency-Key is still answered);
#             room again once one is cancelled
#   bytes     token create --max-bytes: an upload that does not fit is 422
#             quota-exceeded, refused before its body (Content-Length) and
#             after it (chunked); a succeeded job's outputs count; a new
#             job at the limit is 422; deleting makes room; GET /v1/quota
. "$(dirname "$0")/common.inc"

ok() {
    if eval "$2"; then pass "$1"; else fail "$1" "$CODE: $(head -c 300 "$TMP/body")"; fi
}

mkdir -p "$TMP/var"
TA=$(new_token alpha)
TB=$(new_token beta)
TC=$(new_token gamma)
JS="Content-Type: application/json"
OCT="Content-Type: application/octet-stream"
phantom "$TMP/s.nii.gz" 10

# upload TOKEN: prints the new volume's id.
upload() {
    req POST /v1/volumes -H "Authorization: Bearer $1" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
    jget id
}

# The Python client of the checks below (each runs it first): submit, read,
# wait for starts or ends, cancel.
cat >"$TMP/jobs.py" <<'PYEOF'
import http.client, json, sys, time
port = int(sys.argv[1])
def call(token, method, path, body=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    h = {"Authorization": "Bearer " + token, "Content-Type": "application/json"}
    c.request(method, path, body=json.dumps(body) if body is not None else None, headers=h)
    r = c.getresponse()
    d = r.read()
    c.close()
    return r.status, (json.loads(d) if d else None)
def submit(token, vol, n, prio=None, outputs=("vtu",)):
    ids = []
    for i in range(n):
        b = {"volume_id": vol, "outputs": list(outputs)}
        if prio:
            b["priority"] = prio
        st, d = call(token, "POST", "/v1/jobs", b)
        assert st == 201, (st, d)
        ids.append(d["id"])
    return ids
def get(token, j):
    return call(token, "GET", "/v1/jobs/" + j)[1]
def wait_started(token, ids, secs=120):
    t = time.time() + secs
    while time.time() < t:
        docs = [get(token, j) for j in ids]
        if all(d["started"] for d in docs):
            return docs
        time.sleep(0.1)
    raise SystemExit("jobs did not start: " + " ".join(d["status"] for d in docs))
def wait_final(token, ids, secs=120):
    t = time.time() + secs
    while time.time() < t:
        docs = [get(token, j) for j in ids]
        if all(d["status"] in ("succeeded", "failed", "cancelled") for d in docs):
            return docs
        time.sleep(0.1)
    raise SystemExit("jobs did not finish")
def cancel_all(token, ids):
    for j in ids:
        call(token, "POST", "/v1/jobs/%s/cancel" % j, {})
    wait_final(token, ids)
PYEOF

# ---- fair + priority: one worker ----
VOXTET_FAULT=slow-outputs=1000 start_daemon --workers 1 || exit 1
VA=$(upload "$TA")
VB=$(upload "$TB")
VC=$(upload "$TC")
JOBS_PY="$TMP/jobs.py" $PY - "$PORT" "$TA" "$TB" "$VA" "$VB" >"$TMP/fair.out" 2>&1 <<'PYEOF'
import os, sys
exec(open(os.environ["JOBS_PY"]).read())
ta, tb, va, vb = sys.argv[2:6]
# A's first job writes three formats (3 s): however slowly the machine
# takes the submissions, A's and B's are all queued long before A could
# have started four.
a = submit(ta, va, 1, outputs=("vtu", "msh", "mesh")) + submit(ta, va, 19)
b = submit(tb, vb, 2)
# B's two and A's fifth have started (A's first ones, B's, then the rest).
docs_b = wait_started(tb, b)
docs_a = wait_started(ta, a[:5])
a5 = docs_a[4]["started"]
print("A started:", [d["started"] for d in docs_a])
print("B started:", [d["started"] for d in docs_b])
ok = all(d["started"] < a5 for d in docs_b)
# and A's own jobs started in their creation order
ok = ok and [d["started"] for d in docs_a] == sorted(d["started"] for d in docs_a)
print("fair_ok" if ok else "fair_bad")
cancel_all(ta, a)
wait_final(tb, b)
PYEOF
cat "$TMP/fair.out" | sed 's/^/# /'
ok fair_b_before_a5 'grep -q "^fair_ok" "$TMP/fair.out"'

JOBS_PY="$TMP/jobs.py" $PY - "$PORT" "$TC" "$VC" >"$TMP/prio.out" 2>&1 <<'PYEOF'
import os, sys
exec(open(os.environ["JOBS_PY"]).read())
tc, vc = sys.argv[2:4]
first = submit(tc, vc, 1, outputs=("vtu", "msh", "mesh"))  # the worker's for 3 s
wait_started(tc, first)
low = submit(tc, vc, 2, "low")
norm = submit(tc, vc, 1) + submit(tc, vc, 1, "normal")
high = submit(tc, vc, 2, "high")
order = high + norm + low
docs = wait_started(tc, order)
starts = [d["started"] for d in docs]
print("priorities:", [d["priority"] for d in docs])
print("started:", starts)
ok = starts == sorted(starts) and len(set(starts)) == len(starts)
ok = ok and [d["priority"] for d in docs] == ["high"] * 2 + ["normal"] * 2 + ["low"] * 2
print("prio_ok" if ok else "prio_bad")
wait_final(tc, first + order)
PYEOF
cat "$TMP/prio.out" | sed 's/^/# /'
ok priority_order_inside_token 'grep -q "^prio_ok" "$TMP/prio.out"'

AC="Authorization: Bearer $TC"
req POST /v1/jobs -H "$AC" -H "$JS" -d "{\"volume_id\":\"$VC\",\"priority\":\"urgent\"}"
ok priority_bad_name '[ "$CODE" = 400 ] && is_problem && detail_has "priority: must be" &&
    [ "$(jget type)" = urn:voxtet:problem:invalid-parameter ]'
req POST /v1/jobs -H "$AC" -H "$JS" -d "{\"volume_id\":\"$VC\",\"priority\":2}"
ok priority_bad_type '[ "$CODE" = 400 ] && is_problem && detail_has "\"low\", \"normal\""'
req GET /v1/quota -H "$AC"
ok quota_doc_unlimited '[ "$CODE" = 200 ] && [ "$(jget share)" = 1 ] &&
    [ "$(jget running.limit)" = null ] && [ "$(jget queued.used)" = 0 ] &&
    [ "$(jget stored_bytes.from)" = server ] && [ "$(jget stored_bytes.used)" -gt 0 ]'
stop_daemon

# ---- running limit: two workers, alpha at 1 running ----
"$VD" token set alpha --max-running 1 --data-dir "$TMP/var" >"$TMP/set.out"
ok token_set_prints 'grep -q "max_running=1 max_queued=default" "$TMP/set.out"'
VOXTET_FAULT=slow-outputs=1000 start_daemon --workers 2 || exit 1
JOBS_PY="$TMP/jobs.py" $PY - "$PORT" "$TA" "$TB" "$VA" "$VB" >"$TMP/run.out" 2>&1 <<'PYEOF'
import os, sys
exec(open(os.environ["JOBS_PY"]).read())
ta, tb, va, vb = sys.argv[2:6]
a = submit(ta, va, 1, outputs=("vtu", "msh", "mesh")) + submit(ta, va, 2)
b = submit(tb, vb, 1)
db = wait_started(tb, b)[0]
da = wait_final(ta, a)
print("A:", [(d["started"], d["finished"]) for d in da])
print("B:", db["started"])
ok = db["started"] < da[0]["finished"]          # B ran beside A's first
ok = ok and da[1]["started"] >= da[0]["finished"]  # A's second waited for it
ok = ok and da[2]["started"] >= da[1]["finished"]
ok = ok and all(d["status"] == "succeeded" for d in da)
print("run_ok" if ok else "run_bad")
wait_final(tb, b)
PYEOF
cat "$TMP/run.out" | sed 's/^/# /'
ok running_limit_other_token_runs 'grep -q "^run_ok" "$TMP/run.out"'
req GET /v1/quota -H "Authorization: Bearer $TA"
ok quota_doc_token_limit '[ "$CODE" = 200 ] && [ "$(jget running.limit)" = 1 ] &&
    [ "$(jget running.from)" = token ] && [ "$(jget running.used)" = 0 ]'
# Back to the daemon's default, while it runs; bad values are usage errors.
"$VD" token set alpha --max-running default --share 2 --data-dir "$TMP/var" >"$TMP/set.out"
req GET /v1/quota -H "Authorization: Bearer $TA"
ok token_set_default_live 'grep -q "share=2 max_running=default" "$TMP/set.out" &&
    [ "$(jget running.from)" = server ] && [ "$(jget running.limit)" = null ] &&
    [ "$(jget share)" = 2 ]'
"$VD" token set alpha --max-queued -1 --data-dir "$TMP/var" 2>/dev/null
rc1=$?
"$VD" token set nobody --max-queued 1 --data-dir "$TMP/var" 2>"$TMP/set.err"
rc2=$?
ok token_set_refusals '[ $rc1 = 2 ] && [ $rc2 = 1 ] && grep -q "no active token" "$TMP/set.err"'
stop_daemon

# ---- queued quota: the daemon's default, 3 ----
VOXTET_FAULT=slow-outputs=1000 start_daemon --workers 1 --quota-queued 3 || exit 1
AB="Authorization: Bearer $TB"
got429=""
n=0
: >"$TMP/queued.ids"
while [ $n -lt 10 ]; do
    req POST /v1/jobs -H "$AB" -H "$JS" -H "Idempotency-Key: q$n" -d "{\"volume_id\":\"$VB\"}"
    if [ "$CODE" = 429 ]; then got429=$n; break; fi
    [ "$CODE" = 201 ] && jget id >>"$TMP/queued.ids"
    n=$((n + 1))
done
ok queued_quota_429 '[ -n "$got429" ] && is_problem &&
    [ "$(jget type)" = urn:voxtet:problem:queue-quota-exceeded ] &&
    [ "$(jget quota)" = queued ] && [ "$(jget used)" = 3 ] && [ "$(jget limit)" = 3 ] &&
    detail_has "3 queued jobs"'
ok queued_quota_retry_after '[ "$(header Retry-After)" -gt 0 ]'
echo "# 429: $(jget detail)"
req POST /v1/jobs -H "$AB" -H "$JS" -H "Idempotency-Key: q0" -d "{\"volume_id\":\"$VB\"}"
ok queued_quota_replay_answered '[ "$CODE" = 200 ]'
req GET /v1/quota -H "$AB"
ok quota_doc_default_queued '[ "$(jget queued.limit)" = 3 ] && [ "$(jget queued.from)" = server ]'
# Room again once a queued one is cancelled.
LAST=$(tail -n 1 "$TMP/queued.ids")
req POST "/v1/jobs/$LAST/cancel" -H "$AB" -H "$JS" -d '{}'
req POST /v1/jobs -H "$AB" -H "$JS" -d "{\"volume_id\":\"$VB\"}"
ok queued_quota_room_after_cancel '[ "$CODE" = 201 ]'
JOBS_PY="$TMP/jobs.py" $PY - "$PORT" "$TB" $(cat "$TMP/queued.ids") "$(jget id)" <<'PYEOF'
import os, sys
exec(open(os.environ["JOBS_PY"]).read())
cancel_all(sys.argv[2], sys.argv[3:])
PYEOF
stop_daemon

# ---- stored bytes: a token of its own ----
SIZE=$(wc -c <"$TMP/s.nii.gz")
TZ=$("$VD" token create --name zeta --max-bytes $((SIZE + 1)) --data-dir "$TMP/var")
AZ="Authorization: Bearer $TZ"
VOXTET_FAULT=slow-outputs=200 start_daemon --workers 1 || exit 1
req POST /v1/volumes -H "$AZ" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
ok bytes_first_volume_fits '[ "$CODE" = 201 ]'
VZ=$(jget id)
req POST /v1/volumes -H "$AZ" -H "$OCT" --data-binary @"$TMP/s.nii.gz"
ok bytes_upload_422 '[ "$CODE" = 422 ] && is_problem &&
    [ "$(jget type)" = urn:voxtet:problem:quota-exceeded ] &&
    [ "$(jget used)" = "$SIZE" ] && [ "$(jget limit)" = $((SIZE + 1)) ] &&
    [ "$(jget adding)" = "$SIZE" ] && detail_has "do not fit"'
echo "# 422: $(jget detail)"
req POST /v1/volumes -H "$AZ" -H "$OCT" -H "Transfer-Encoding: chunked" \
    --data-binary @"$TMP/s.nii.gz"
ok bytes_upload_chunked_422 '[ "$CODE" = 422 ] && [ "$(jget quota)" = stored_bytes ]'
req GET /v1/volumes -H "$AZ"
ok bytes_refused_not_stored '[ "$(jget items.1)" = null ] && [ "$(jget items.0.id)" = "$VZ" ]'
req POST /v1/jobs -H "$AZ" -H "$JS" -d "{\"volume_id\":\"$VZ\"}"
ok bytes_job_fits '[ "$CODE" = 201 ]'
JZ=$(jget id)
wait_status "$JZ" succeeded 120 "$TZ" || fail bytes_job_succeeded "$(jget status)"
OUT=$(jget output_files | $PY -c 'import json,sys; print(sum(f["bytes"] for f in json.load(sys.stdin)))')
req GET /v1/quota -H "$AZ"
ok bytes_outputs_counted '[ "$(jget stored_bytes.used)" = $((SIZE + OUT)) ] && [ "$OUT" -gt 0 ] &&
    [ "$(jget stored_bytes.from)" = token ]'
req POST /v1/jobs -H "$AZ" -H "$JS" -d "{\"volume_id\":\"$VZ\"}"
ok bytes_job_422 '[ "$CODE" = 422 ] && is_problem &&
    [ "$(jget type)" = urn:voxtet:problem:quota-exceeded ] &&
    [ "$(jget used)" = $((SIZE + OUT)) ] && detail_has "its limit is"'
echo "# 422: $(jget detail)"
req DELETE "/v1/jobs/$JZ" -H "$AZ"
req POST /v1/jobs -H "$AZ" -H "$JS" -d "{\"volume_id\":\"$VZ\"}"
ok bytes_room_after_delete '[ "$CODE" = 201 ]'
wait_status "$(jget id)" any 120 "$TZ"
stop_daemon
ok clean_exit '[ "$DRC" = 0 ] && sanitizer_clean'
finish
