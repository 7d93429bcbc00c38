#!/bin/sh
# Request parsing and framing (issue 19, items 2 to 6), raw bytes over a
# socket: each attack's answer, that the connection closes when the framing
# is in doubt (so no byte of a body is read as a next request), and that
# the daemon keeps answering others meanwhile.
#   2  smuggling: two Content-Length, Content-Length with chunked
#   3  %00 in the target (it would cut the decoded path short)
#   4  malformed Content-Length / chunk size / oversized head / version:
#      answered by libmicrohttpd itself, closed, counted in /metrics
#      (a bad version is refused before any callback: not counted)
#   5  a transfer coding other than chunked: 501 and a close
#   6  no Host, two Host, two Authorization, Expect other than
#      100-continue, absolute-form target
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
AA="Authorization: Bearer $TA"
start_daemon --workers 1 || exit 1
phantom "$TMP/s.nii.gz" 10
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
VOL=$(jget id)
req POST /v1/jobs -H "$AA" -H "Content-Type: application/json" \
    -d "{\"volume_id\":\"$VOL\",\"params\":{\"telm\":5},\"outputs\":[\"vtu\"]}"
JOB=$(jget id)
wait_status "$JOB" succeeded 120 "$TA" || fail framing_setup_job "job $JOB did not succeed"

PYTHONPATH="$(dirname "$0")" $PY - "$PORT" "$TA" "$JOB" <<'PYEOF' || NFAIL=$((NFAIL + 1))
import re, sys, time
from rawhttp import Result, exchange, responses, is_problem, detail, healthz_within
port, token, job = int(sys.argv[1]), sys.argv[2].encode(), sys.argv[3].encode()
R = Result()
auth = b'Authorization: Bearer ' + token + b'\r\n'
JS = b'Content-Type: application/json\r\n'

def metric(route, code):
    raw, _ = exchange(port, b'GET /metrics HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n')
    text = responses(raw)[0][2].decode()
    m = re.search(r'voxtet_http_requests_total\{method="[^"]*",route="%s",code="%d"\} (\d+)'
                  % (re.escape(route), code), text)
    return int(m.group(1)) if m else 0

def one_problem(name, data, status, words, timeout=10.0):
    """Exactly one answer, a problem of that status naming words; closed."""
    t0 = time.time()
    raw, closed = exchange(port, data, timeout=timeout)
    rs = responses(raw)
    ok = len(rs) == 1 and is_problem(rs[0], status) and words in detail(rs[0])
    ok = ok and rs[0][1].get('connection', '').lower() == 'close' and closed
    R.check(name, ok, '%d answers, closed %s after %.1f s: %r' %
            (len(rs), closed, time.time() - t0, raw[:300]))

# ---- 2: smuggling ----
one_problem('framing_two_content_lengths',
            b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
            b'Content-Length: 2\r\nContent-Length: 40\r\n\r\n'
            b'{}GET /smuggled HTTP/1.1\r\nHost: t\r\n\r\n', 400, 'Content-Length once')
one_problem('framing_length_and_chunked',
            b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
            b'Content-Length: 0\r\nTransfer-Encoding: chunked\r\n\r\n'
            b'2\r\n{}\r\n0\r\n\r\nGET /smuggled HTTP/1.1\r\nHost: t\r\n\r\n', 400, 'not both')
one_problem('framing_two_transfer_encodings',
            b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
            b'Transfer-Encoding: chunked\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n',
            400, 'once')
R.check('framing_smuggling_others_served', healthz_within(port, 2.0))

# ---- 3: %00 ----
for name, target in (('progress', b'/v1/jobs/' + job + b'%00/progress'),
                     ('output', b'/v1/jobs/' + job + b'/outputs/mesh.vtu%00.txt'),
                     ('metrics', b'/metrics%00.html'),
                     ('query', b'/v1/jobs?status=queued%00x'),
                     ('control', b'/v1/jobs/' + job + b'%0a')):
    one_problem('target_encoded_control_' + name,
                b'GET ' + target + b' HTTP/1.1\r\nHost: t\r\n' + auth + b'\r\n', 400,
                'request target contains')
R.check('target_others_served', healthz_within(port, 2.0))

# ---- 4: what libmicrohttpd answers itself: a status, a close, a count ----
before = {c: metric('unparsed', c) for c in (400, 413, 431)}
chunk_before = metric('/v1/jobs', 400)
for name, value, status in (('minus', b'-1', 400), ('plus', b'+2', 400),
                            ('list', b'2, 2', 400),
                            ('huge', b'99999999999999999999', 413)):
    raw, closed = exchange(port, b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
                           b'Content-Length: ' + value + b'\r\n\r\n{}GET /smuggled HTTP/1.1'
                           b'\r\nHost: t\r\n\r\n')
    first = raw.split(b'\r\n', 1)[0]
    R.check('framing_content_length_' + name,
            first == b'HTTP/1.1 %d' % status + first[12:] and closed and
            b'404' not in raw and b'smuggled' not in raw, repr(raw[:200]))
raw, closed = exchange(port, b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
                       b'Transfer-Encoding: chunked\r\n\r\nzz\r\n{}\r\n0\r\n\r\n')
R.check('framing_bad_chunk_size', raw.startswith(b'HTTP/1.1 400 ') and closed, repr(raw[:120]))
raw, closed = exchange(port, b'GET /healthz HTTP/1.1\r\nHost: t\r\nX-Big: ' + b'a' * 40000 +
                       b'\r\n\r\n')
R.check('framing_head_too_large', raw.startswith(b'HTTP/1.1 431 ') and closed, repr(raw[:120]))
raw, closed = exchange(port, b'GET /healthz HTTP/2.5\r\nHost: t\r\n\r\n')
R.check('framing_bad_version', raw.startswith(b'HTTP/1.1 505 ') and closed, repr(raw[:120]))
time.sleep(0.5)  # the counts are taken when MHD has closed the connections
after = {c: metric('unparsed', c) for c in (400, 413, 431)}
R.check('framing_refusals_counted',
        after[400] - before[400] >= 3 and after[413] - before[413] >= 1 and
        after[431] - before[431] >= 1 and
        metric('/v1/jobs', 400) - chunk_before >= 1, '%r -> %r' % (before, after))
R.check('framing_refusals_others_served', healthz_within(port, 2.0))

# ---- 5: unknown transfer codings ----
for name, te in (('gzip_chunked', b'gzip, chunked'), ('identity', b'identity')):
    t0 = time.time()
    one_problem('framing_transfer_coding_' + name,
                b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
                b'Transfer-Encoding: ' + te + b'\r\n\r\n', 501, 'only \'chunked\'')
    R.check('framing_transfer_coding_%s_prompt' % name, time.time() - t0 < 5.0)

# ---- 6: lenient parsing ----
one_problem('framing_no_host', b'GET /healthz HTTP/1.1\r\n\r\n', 400, 'needs a Host header')
one_problem('framing_two_hosts', b'GET /healthz HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n', 400,
            'Host header once')
one_problem('framing_two_authorizations',
            b'GET /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth +
            b'Authorization: Bearer vtk_other\r\n\r\n', 400, 'Authorization header once')
one_problem('framing_expect_unknown',
            b'POST /v1/jobs HTTP/1.1\r\nHost: t\r\n' + auth + JS +
            b'Expect: foo\r\nContent-Length: 2\r\n\r\n{}', 417, '100-continue')
raw, _ = exchange(port, b'GET http://t/healthz HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n')
rs = responses(raw)
R.check('framing_absolute_form', len(rs) == 1 and rs[0][0] == 200 and b'"ok"' in rs[0][2],
        repr(raw[:200]))
raw, _ = exchange(port, b'GET /healthz HTTP/1.0\r\n\r\n')
rs = responses(raw)
R.check('framing_http10_without_host', len(rs) == 1 and rs[0][0] == 200, repr(raw[:200]))
R.check('framing_others_served', healthz_within(port, 2.0))
sys.exit(1 if R.failed else 0)
PYEOF
req GET /healthz
check framing_daemon_alive [ "$CODE" = 200 ]
stop_daemon
check framing_clean_exit [ "$DRC" = 0 ]
check framing_sanitizers_clean sanitizer_clean
finish
