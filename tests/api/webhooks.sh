#!/bin/sh
# Completion callbacks (webhooks) against the real daemon and a real
# receiver (tests/api/webhook_recv.py on 127.0.0.1, which verifies every
# Standard Webhooks signature with the secret `voxtetd token create`
# printed): the notify member's validation (400 naming the member, 422 for
# an address the policy refuses: loopback without --webhook-allow-loopback,
# link-local, unspecified, outside --webhook-allow; a token without a
# secret); a succeeded event whose first two deliveries get 500, retried
# with growing spacing under the same webhook-id and body, then delivered,
# every attempt in GET /v1/jobs/{id}/deliveries (tenant-scoped); progress
# events no closer together than --webhook-progress-seconds; 410 Gone ends
# the retries; a redirect is not followed; an answer slower than
# --webhook-timeout-seconds is an attempt without one; a daemon restart while a retry waits (the delivery still
# arrives, under the same id, and is recorded); after a restart without
# --webhook-allow-loopback the pending retry is refused at send time (the
# resolved address is checked when sending, not only at creation); a new
# secret from `token webhook-secret` signs the next deliveries.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$("$VD" token create --name alice --data-dir "$TMP/var" 2>"$TMP/tok.err")
SECRET=$(sed -n 's/^webhook secret: //p' "$TMP/tok.err")
TB=$(new_token bob 2>/dev/null)
case "$TA" in vtk_*) ;; *) TA="" ;; esac
if [ -n "$TA" ] && [ "$(printf '%s\n' "$TA" | wc -l)" = 1 ] &&
    printf '%s' "$SECRET" | grep -q '^whsec_[A-Za-z0-9+/]\{43\}=$'; then
    pass token_create_prints_webhook_secret
else
    fail token_create_prints_webhook_secret "token '$TA', stderr: $(cat "$TMP/tok.err")"
fi
printf '%s\n' "$SECRET" >"$TMP/secrets"

# The receiver.
$PY "$(dirname "$0")/webhook_recv.py" "$TMP/rport" "$TMP/recv.log" "$TMP/secrets" &
EXTRA_PIDS=$!
: >"$TMP/recv.log"
i=0
while [ ! -s "$TMP/rport" ] && [ $i -lt 100 ]; do sleep 0.1; i=$((i + 1)); done
RP=$(cat "$TMP/rport")
R="http://127.0.0.1:$RP"

FLAGS="--workers 1 --webhook-allow-loopback 1 --webhook-progress-seconds 1"
start_daemon $FLAGS --webhook-backoff-ms 1000 --webhook-timeout-seconds 2 || exit 1
AA="Authorization: Bearer $TA"
AB="Authorization: Bearer $TB"
JS="Content-Type: application/json"

phantom "$TMP/s.nii.gz" 16
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)

# job NOTIFY_JSON [PARAMS_JSON]: POST /v1/jobs with that notify member;
# JOB = its id.
job() {
    req POST /v1/jobs -H "$AA" -H "$JS" \
        -d "{\"volume_id\":\"$VOL\",\"params\":${2:-{\}},\"notify\":$1}"
    JOB=$(jget id)
}
# refused NAME CODE TEXT NOTIFY_JSON: the job is refused with CODE, a
# problem whose detail has TEXT.
refused() {
    job "$4"
    if [ "$CODE" = "$2" ] && is_problem && detail_has "$3"; then pass "$1"; else
        fail "$1" "$CODE $(cat "$TMP/body")"
    fi
}
refused notify_not_object 400 "notify:" '"https://example.org/"'
refused notify_url_missing 400 "notify.url" '{"events":["succeeded"]}'
refused notify_unknown_member 400 "notify.secret" '{"url":"https://example.org/","secret":1}'
refused notify_unknown_event 400 "notify.events[1]" '{"url":"'$R'/ok","events":["failed","done"]}'
refused notify_events_empty 400 "notify.events" '{"url":"'$R'/ok","events":[]}'
refused notify_event_twice 400 "listed twice" '{"url":"'$R'/ok","events":["failed","failed"]}'
refused notify_url_not_url 400 "notify.url" '{"url":"not a url"}'
refused notify_url_scheme 400 "scheme" '{"url":"ftp://127.0.0.1/x"}'
refused notify_url_credentials 400 "credentials" '{"url":"https://u:p@127.0.0.1/x"}'
refused notify_link_local_422 422 "link-local" '{"url":"https://169.254.169.254/latest"}'
refused notify_unspecified_422 422 "unspecified" '{"url":"https://0.0.0.0/x"}'
refused notify_multicast_422 422 "multicast" '{"url":"https://224.0.0.1/x"}'
refused notify_mapped_link_local_422 422 "link-local" '{"url":"https://[::ffff:169.254.1.1]/x"}'
check notify_refused_type [ "$(jget type | sed 's|.*:||')" = webhook-refused ]
req GET /v1/jobs -H "$AA"
check notify_refusals_store_nothing [ "$(jget items.0)" = null ]

# A succeeded event: two 500s, then 200.
job '{"url":"'$R'/fail2/a","events":["succeeded"]}'
check notify_job_201 [ "$CODE" = 201 ]
check notify_in_job_document [ "$(jget notify)" = "{\"url\": \"$R/fail2/a\", \"events\": [\"succeeded\"]}" ]
JA=$JOB
req GET "/v1/jobs/$JA" -H "$AA"
check notify_in_job_get [ "$(jget notify)" = "{\"url\": \"$R/fail2/a\", \"events\": [\"succeeded\"]}" ]
req POST /v1/jobs -H "$AA" -H "$JS" -d "{\"volume_id\":\"$VOL\",\"params\":{}}"
JN=$(jget id)
req GET "/v1/jobs/$JN" -H "$AA"
if [ "$CODE" = 200 ] && [ "$(jget notify)" = null ] && ! grep -q '"notify"' "$TMP/body"; then
    pass no_notify_in_plain_job
else
    fail no_notify_in_plain_job
fi
req DELETE "/v1/jobs/$JN" -H "$AA"
wait_status "$JA" succeeded 300 "$TA" && pass job_a_succeeded || fail job_a_succeeded
# recv_wait JOB TYPE STATUS SECONDS: until the receiver has answered an
# event TYPE of JOB with STATUS.
recv_wait() {
    $PY - "$TMP/recv.log" "$1" "$2" "$3" "$4" <<'PYEOF'
import json, sys, time
log, job, typ, status, secs = sys.argv[1:6]
end = time.time() + float(secs)
while time.time() < end:
    for line in open(log):
        r = json.loads(line)
        b = json.loads(r['body'])
        if b['data']['id'] == job and b['type'] == typ and r['status'] == int(status):
            sys.exit(0)
    time.sleep(0.1)
sys.exit(1)
PYEOF
}
recv_wait "$JA" job.succeeded 200 60 && pass retried_until_delivered || fail retried_until_delivered
check retries_signed_spaced $PY - "$TMP/recv.log" "$JA" "$VOL" <<'PYEOF'
import json, sys
recs = [r for r in map(json.loads, open(sys.argv[1]))
        if json.loads(r['body'])['data']['id'] == sys.argv[2]]
assert [r['status'] for r in recs] == [500, 500, 200], [r['status'] for r in recs]
assert all(r['verified'] == 0 for r in recs), 'a signature did not verify'
assert all(r['content_type'] == 'application/json' for r in recs)
assert len({r['id'] for r in recs}) == 1 and recs[0]['id'].startswith('msg_')
assert len({r['body'] for r in recs}) == 1, 'the body changed between attempts'
g1, g2 = recs[1]['t'] - recs[0]['t'], recs[2]['t'] - recs[1]['t']
# --webhook-backoff-ms 1000: the first retry 0.75 to 1 s later, the second
# 1.5 to 2 s later, plus the senders' poll (0.2 s) and the machine's noise.
assert 0.6 < g1 < 4 and g2 > 1.3 * g1 and g2 > 1.35, (g1, g2)
b = json.loads(recs[0]['body'])
d = b['data']
assert b['type'] == 'job.succeeded' and b['timestamp'].endswith('Z'), b
assert d['status'] == 'succeeded' and d['attempt'] == 1 and d['volume_id'] == sys.argv[3], d
assert d['stats']['tets'] > 0 and d['stats']['vertices'] > 0 and d['stats']['elapsed_s'] > 0, d
assert d['outputs']['mesh.vtu'] == '/v1/jobs/%s/outputs/mesh.vtu' % sys.argv[2], d
assert d['self'] == '/v1/jobs/' + sys.argv[2]
print('# retry gaps %.2f s, %.2f s' % (g1, g2))
PYEOF
req GET "/v1/jobs/$JA/deliveries" -H "$AA"
cp "$TMP/body" "$TMP/deliveries_a.json"
check deliveries_recorded $PY - "$TMP/deliveries_a.json" "$JA" "$R" <<'PYEOF'
import json, sys
d = json.load(open(sys.argv[1]))
assert d['job_id'] == sys.argv[2] and d['count'] == 1, d
assert d['notify'] == {'url': sys.argv[3] + '/fail2/a', 'events': ['succeeded']}, d
e = d['items'][0]
assert e['type'] == 'job.succeeded' and e['status'] == 'delivered', e
assert e['job_attempt'] == 1 and e['next_attempt'] is None and e['event_id'].startswith('msg_')
a = e['attempts']
assert [x['attempt'] for x in a] == [1, 2, 3], a
assert [x['http_status'] for x in a] == [500, 500, 200], a
assert all(x['error'] is None and x['duration_ms'] >= 0 for x in a), a
assert a[0]['next_attempt'] and a[1]['next_attempt'] and a[2]['next_attempt'] is None, a
assert a[0]['at'] < a[0]['next_attempt'] <= a[1]['at'] < a[1]['next_attempt'] <= a[2]['at'], a
PYEOF
check deliveries_event_id_is_header $PY -c "
import json
d = json.load(open('$TMP/deliveries_a.json'))
ids = {json.loads(l)['id'] for l in open('$TMP/recv.log')}
assert d['items'][0]['event_id'] in ids"
req GET /v1/openapi.json
cp "$TMP/body" "$TMP/openapi.json"
check deliveries_schema $PY - "$TMP/openapi.json" "$TMP/deliveries_a.json" "$VOL" "$R" <<'PYEOF'
import json, sys
import jsonschema
doc = json.load(open(sys.argv[1]))
def valid(name, data):
    root = dict(doc, **{'$ref': '#/components/schemas/' + name})
    jsonschema.Draft202012Validator(root, format_checker=jsonschema.FormatChecker()).validate(data)
valid('DeliveryList', json.load(open(sys.argv[2])))
valid('JobRequest', {'volume_id': sys.argv[3], 'notify': {'url': sys.argv[4] + '/ok',
                                                          'events': ['progress']}})
op = doc['paths']['/v1/jobs/{job_id}/deliveries']['get']
assert op['operationId'] == 'getJobDeliveries' and '200' in op['responses'], op
PYEOF
req GET "/v1/jobs/$JA/deliveries" -H "$AB"
check deliveries_other_tenant_404 [ "$CODE" = 404 ]
req GET "/v1/jobs/00000000-0000-4000-8000-000000000000/deliveries" -H "$AA"
check deliveries_unknown_job_404 [ "$CODE" = 404 ]

# Progress events: at most one a second (--webhook-progress-seconds 1),
# each signed, the last before the final event; a larger sphere at 20,000
# tets, so that the job runs for a few seconds (6 s in the test build here;
# 6,000 tets took under one, too short for a second event).
phantom "$TMP/p.nii.gz" 40
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/p.nii.gz"
VP=$(jget id)
VOL0=$VOL
VOL=$VP
job '{"url":"'$R'/ok/p","events":["progress","succeeded","failed"]}' '{"target_tets":20000}'
JP=$JOB
VOL=$VOL0
wait_status "$JP" succeeded 300 "$TA" && pass job_p_succeeded || fail job_p_succeeded
recv_wait "$JP" job.succeeded 200 30 && pass progress_job_final_delivered || fail progress_job_final_delivered
req GET "/v1/jobs/$JP/progress" -H "$AA"
cp "$TMP/body" "$TMP/progress_p.json"
req GET "/v1/jobs/$JP/deliveries" -H "$AA"
cp "$TMP/body" "$TMP/deliveries_p.json"
check progress_rate_limited $PY - "$TMP/recv.log" "$JP" "$TMP/deliveries_p.json" \
    "$TMP/progress_p.json" <<'PYEOF'
import json, sys
from datetime import datetime
def ms(t):
    return datetime.strptime(t, '%Y-%m-%dT%H:%M:%S.%fZ').timestamp() * 1000
recs = [(r, json.loads(r['body'])) for r in map(json.loads, open(sys.argv[1]))]
recs = [(r, b) for r, b in recs if b['data']['id'] == sys.argv[2]]
prog = [b for r, b in recs if b['type'] == 'job.progress']
assert len(prog) >= 2, 'fewer than two progress events: %d' % len(prog)
assert all(r['verified'] == 0 for r, b in recs)
assert all(b['data']['status'] == 'running' for b in prog)
t = sorted(ms(b['timestamp']) for b in prog)
assert all(y - x >= 999 for x, y in zip(t, t[1:])), t
d = json.load(open(sys.argv[3]))
kinds = [e['type'] for e in d['items']]
assert kinds[-1] == 'job.succeeded' and set(kinds[:-1]) == {'job.progress'}, kinds
# every progress event was delivered or superseded by a newer one
assert all(e['status'] in ('delivered', 'superseded') for e in d['items']), d
ct = [ms(e['created']) for e in d['items'] if e['type'] == 'job.progress']
assert all(y - x >= 999 for x, y in zip(ct, ct[1:])), ct
# the job stored more progress rows than the events it was allowed
rows = json.load(open(sys.argv[4]))['count']
assert rows > len(ct), (rows, len(ct))
print('# %d progress events delivered, %d entered, %d progress rows' % (len(prog), len(ct), rows))
PYEOF

# 410 Gone: no retry.
job '{"url":"'$R'/gone/g","events":["succeeded"]}'
JG=$JOB
wait_status "$JG" succeeded 300 "$TA" && recv_wait "$JG" job.succeeded 410 30
t=0
while [ $t -lt 50 ]; do
    req GET "/v1/jobs/$JG/deliveries" -H "$AA"
    [ "$(jget items.0.status)" = failed ] && break
    sleep 0.1
    t=$((t + 1))
done
check gone_ends_retries $PY -c "
import json
e = json.load(open('$TMP/body'))['items'][0]
assert e['status'] == 'failed' and len(e['attempts']) == 1, e
assert e['attempts'][0]['http_status'] == 410 and e['attempts'][0]['next_attempt'] is None, e"

# A redirect is not followed (a failed attempt, retried); an answer slower
# than --webhook-timeout-seconds 2 is an attempt without one.
job '{"url":"'$R'/redirect/d","events":["succeeded"]}'
JD=$JOB
job '{"url":"'$R'/slow1/t","events":["succeeded"]}'
JT=$JOB
wait_status "$JT" succeeded 300 "$TA"
t=0
while [ $t -lt 150 ]; do
    req GET "/v1/jobs/$JT/deliveries" -H "$AA"
    [ "$(jget items.0.status)" = delivered ] && break
    sleep 0.1
    t=$((t + 1))
done
check timeout_then_delivered $PY -c "
import json
e = json.load(open('$TMP/body'))['items'][0]
a = e['attempts']
assert e['status'] == 'delivered' and len(a) == 2, e
assert a[0]['http_status'] is None and 'imeout' in a[0]['error'], a[0]
assert 1900 <= a[0]['duration_ms'] < 3900, a[0]
assert a[1]['http_status'] == 200, a"
req GET "/v1/jobs/$JD/deliveries" -H "$AA"
check redirect_not_followed $PY - "$TMP/body" "$TMP/recv.log" <<'PYEOF'
import json, sys
e = json.load(open(sys.argv[1]))['items'][0]
a = e['attempts']
assert a and a[0]['http_status'] == 302 and a[0]['next_attempt'], e
assert e['status'] == 'pending', e
assert not any('redirected' in json.loads(l)['path'] for l in open(sys.argv[2]))
PYEOF
stop_daemon
[ "$DRC" = 0 ] && pass daemon_clean_exit || fail daemon_clean_exit "exit $DRC"

# A restart while a retry waits: attempt 1 gets 500, the daemon stops
# before attempt 2 is due (--webhook-backoff-ms 3000: at least 2.25 s), the
# next daemon sends it.
start_daemon $FLAGS --webhook-backoff-ms 3000 || exit 1
job '{"url":"'$R'/fail1/r","events":["succeeded"]}'
JR=$JOB
wait_status "$JR" succeeded 300 "$TA" && recv_wait "$JR" job.succeeded 500 30
stop_daemon
n_before=$($PY -c "
import json
print(sum(json.loads(json.loads(l)['body'])['data']['id'] == '$JR' for l in open('$TMP/recv.log')))")
check restart_before_retry [ "$n_before" = 1 ]
start_daemon $FLAGS --webhook-backoff-ms 3000 || exit 1
recv_wait "$JR" job.succeeded 200 30 && pass delivered_after_restart || fail delivered_after_restart
req GET "/v1/jobs/$JR/deliveries" -H "$AA"
check restart_deliveries_recorded $PY - "$TMP/body" "$TMP/recv.log" "$JR" <<'PYEOF'
import json, sys
e = json.load(open(sys.argv[1]))['items'][0]
assert e['status'] == 'delivered', e
assert [a['http_status'] for a in e['attempts']] == [500, 200], e
recs = [r for r in map(json.loads, open(sys.argv[2]))
        if json.loads(r['body'])['data']['id'] == sys.argv[3]]
assert {r['id'] for r in recs} == {e['event_id']}, 'webhook-id changed across the restart'
assert all(r['verified'] == 0 for r in recs)
PYEOF

# A new secret (token webhook-secret) signs the next deliveries.
NEW=$("$VD" token webhook-secret alice --data-dir "$TMP/var" 2>/dev/null)
printf '%s\n%s\n' "$NEW" "$SECRET" >"$TMP/secrets"
job '{"url":"'$R'/ok/s","events":["succeeded"]}'
JS2=$JOB
wait_status "$JS2" succeeded 300 "$TA" && recv_wait "$JS2" job.succeeded 200 30
check new_secret_signs $PY -c "
import json
r = [json.loads(l) for l in open('$TMP/recv.log')]
r = [x for x in r if json.loads(x['body'])['data']['id'] == '$JS2']
assert '$NEW'.startswith('whsec_') and '$NEW' != '$SECRET'
assert r and all(x['verified'] == 0 for x in r), [x['verified'] for x in r]"
"$VD" token webhook-secret nobody --data-dir "$TMP/var" >/dev/null 2>&1
check webhook_secret_unknown_token [ $? = 1 ]

# An event pending when the daemon restarts without loopback: the retry
# is refused at send time and recorded; the receiver hears nothing more.
job '{"url":"'$R'/always500/x","events":["succeeded"]}'
JX=$JOB
wait_status "$JX" succeeded 300 "$TA" && recv_wait "$JX" job.succeeded 500 30
stop_daemon
start_daemon --workers 1 --webhook-backoff-ms 3000 --webhook-allow 10.0.0.0/8,fd00::/8 || exit 1
t=0
while [ $t -lt 100 ]; do
    req GET "/v1/jobs/$JX/deliveries" -H "$AA"
    [ "$(jget items.0.attempts.1.attempt)" = 2 ] && break
    sleep 0.1
    t=$((t + 1))
done
check send_time_refusal $PY - "$TMP/body" "$TMP/recv.log" "$JX" <<'PYEOF'
import json, sys
e = json.load(open(sys.argv[1]))['items'][0]
a = e['attempts']
assert len(a) >= 2 and a[0]['http_status'] == 500, e
assert a[1]['http_status'] is None and 'loopback' in a[1]['error'], a[1]
assert e['status'] == 'pending' and a[1]['next_attempt'], e
n = sum(json.loads(json.loads(l)['body'])['data']['id'] == sys.argv[3] for l in open(sys.argv[2]))
assert n == 1, n
PYEOF
refused loopback_refused_without_flag 422 "loopback" '{"url":"'$R'/ok"}'
refused localhost_refused_without_flag 422 "loopback" '{"url":"https://localhost/x"}'
refused ipv6_loopback_refused 422 "loopback" '{"url":"https://[::1]/x"}'
refused outside_allow_list 422 "--webhook-allow" '{"url":"https://192.0.2.1/x"}'
refused http_only_to_loopback 422 "https" '{"url":"http://10.1.2.3/x"}'

# A token without a webhook secret (one made before this schema version).
sqlite3 "$TMP/var/voxtetd.db" "UPDATE tokens SET webhook_secret = NULL WHERE name = 'bob'"
req POST /v1/volumes -H "$AB" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VB=$(jget id)
req POST /v1/jobs -H "$AB" -H "$JS" -d "{\"volume_id\":\"$VB\",\"notify\":{\"url\":\"https://10.1.2.3/x\"}}"
if [ "$CODE" = 422 ] && is_problem && detail_has "webhook-secret"; then pass token_without_secret_422; else
    fail token_without_secret_422 "$CODE $(cat "$TMP/body")"
fi
stop_daemon
[ "$DRC" = 0 ] && pass daemon_clean_exit_2 || fail daemon_clean_exit_2 "exit $DRC"
sanitizer_clean && pass webhooks_sanitizer_clean || fail webhooks_sanitizer_clean "$(grep -m3 -E 'ERROR|runtime error' "$TMP/daemon.log")"
finish
