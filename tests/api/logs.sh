#!/bin/sh
# Log lines (issue 19, item 15): job events name the job and the tenant in
# fields of their own (req is only ever an HTTP request id), job_created
# comes before job_started, and a client's X-Request-Id and W3C
# traceparent are adopted (the id is echoed and logged, the trace id
# logged with the request and the job it created).
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
start_daemon --workers 1 || exit 1
phantom "$TMP/s.nii.gz" 10
req POST /v1/volumes -H "Authorization: Bearer $TA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
TP="00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01"
req POST /v1/jobs -H "Authorization: Bearer $TA" -H "Content-Type: application/json" \
    -H "X-Request-Id: client-req.42" -H "traceparent: $TP" \
    -d "{\"volume_id\":\"$VOL\",\"outputs\":[\"vtu\"]}"
JOB=$(jget id)
ECHO=$(header X-Request-Id)
wait_status "$JOB" succeeded 120 "$TA" || fail logs_job "did not succeed"
req GET /healthz -H "X-Request-Id: bad id with spaces"
OURS=$(header X-Request-Id)
stop_daemon
$PY - "$TMP/daemon.log" "$JOB" "$ECHO" "$OURS" <<'PYEOF' || NFAIL=$((NFAIL + 1))
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1]) if l.startswith('{')]
job, echo, ours = sys.argv[2], sys.argv[3], sys.argv[4]
fails = 0
def check(name, ok, why=''):
    global fails
    print(('PASS ' if ok else 'FAIL ') + name + ('' if ok else ': ' + why))
    fails += 0 if ok else 1
ev = [l for l in lines if l.get('job') == job]
names = [l['event'] for l in ev]
check('logs_job_events_have_job_field', 'job_created' in names and 'job_started' in names
      and 'job_finished' in names, repr(names))
check('logs_job_events_have_tenant', all(isinstance(l.get('tenant'), int) for l in ev), repr(ev[:2]))
check('logs_req_is_never_a_job_id', not any(l.get('req') == job for l in lines))
check('logs_created_before_started',
      'job_created' in names and 'job_started' in names and
      names.index('job_created') < names.index('job_started'), repr(names))
created = [l for l in ev if l['event'] == 'job_created']
check('logs_request_id_adopted', echo == 'client-req.42' and bool(created) and
      created[0].get('req') == 'client-req.42', repr(created))
check('logs_trace_id', bool(created) and created[0].get('trace_id') == '4bf92f3577b34da6a3ce929d0e0e4736' and
      any(l.get('event') == 'http' and l.get('req') == 'client-req.42' and
          l.get('trace_id') == '4bf92f3577b34da6a3ce929d0e0e4736' for l in lines))
check('logs_bad_request_id_replaced', ours != '' and ' ' not in ours and ours != 'bad', ours)
sys.exit(1 if fails else 0)
PYEOF
check logs_clean_exit [ "$DRC" = 0 ]
check logs_sanitizers_clean sanitizer_clean
finish
