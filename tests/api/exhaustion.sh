#!/bin/sh
# Connection exhaustion and slow clients (issue 19, item 1), raw sockets:
# more connections from 127.0.0.1 than the per-address limit are closed at
# once while /healthz from 127.0.0.2 answers within 1 s; the total limit
# holds across addresses (a new client waits until the head deadline frees
# a slot); a head sent one line at a time, a head never
# finished and a body trickled slower than --min-body-rate are cut off;
# an idle keep-alive connection is closed after the head timeout; a normal
# upload still succeeds; the log stays within --log-lines-per-client.
. "$(dirname "$0")/common.inc"

mkdir -p "$TMP/var"
TA=$(new_token alice)
start_daemon --workers 1 --http-threads 2 --max-connections 12 \
    --max-connections-per-client 8 --head-timeout-seconds 3 --min-body-rate 2000 \
    --log-lines-per-client 10 || exit 1
phantom "$TMP/s.nii.gz" 10

PYTHONPATH="$(dirname "$0")" $PY - "$PORT" "$TA" "$TMP/daemon.log" <<'PYEOF' || NFAIL=$((NFAIL + 1))
import json, socket, sys, time
from rawhttp import Result, healthz_within
port, token, logpath = int(sys.argv[1]), sys.argv[2].encode(), sys.argv[3]
R = Result()

def opened(src, n, data=b'GET /healthz HTTP/1.1\r\nHost: t\r\n'):
    out = []
    for _ in range(n):
        s = socket.socket()
        s.bind((src, 0))
        s.connect(('127.0.0.1', port))
        try:
            s.sendall(data)
        except OSError:
            pass
        out.append(s)
    return out

def is_closed(s, wait=0.01):
    s.settimeout(wait)
    try:
        return s.recv(100) == b''
    except socket.timeout:
        return False
    except OSError:
        return True

def closed_count(socks):
    return sum(1 for s in socks if is_closed(s))

def log_lines():
    return [json.loads(l) for l in open(logpath) if l.startswith('{')]

n_log0 = len(log_lines())
# ---- per-address limit: 40 unfinished heads from one address ----
socks = opened('127.0.0.1', 40)
time.sleep(0.5)
answered = [healthz_within(port, 1.0, src='127.0.0.2') for _ in range(5)]
R.check('exhaustion_other_address_answers_within_1s', all(answered), repr(answered))
cut = closed_count(socks)
R.check('exhaustion_beyond_per_client_limit_closed', cut >= 40 - 8, '%d of 40 closed' % cut)
# ---- head deadline: the 8 held ones are closed after 3 s ----
deadline = time.time() + 3 + 8
while time.time() < deadline and closed_count(socks) < 40:
    time.sleep(0.2)
R.check('exhaustion_unfinished_heads_closed', closed_count(socks) == 40)
for s in socks:
    s.close()

# ---- total limit across addresses ----
# 8 + 8 unfinished heads from two addresses fill the 12 slots: a third
# address waits (its connection queues in the listen backlog) until the
# head deadline frees the slots.
a = opened('127.0.0.1', 8)
b = opened('127.0.0.3', 8)
time.sleep(0.5)
t0 = time.time()
waited = not healthz_within(port, 1.0, src='127.0.0.2')
R.check('exhaustion_total_limit_holds', waited)
R.check('exhaustion_total_limit_recovers', healthz_within(port, 3 + 8, src='127.0.0.2'),
        '%.1f s' % (time.time() - t0))
for s in a + b:
    s.close()
time.sleep(0.5)

# ---- a header line every second: closed by the head deadline ----
s = socket.socket()
s.connect(('127.0.0.1', port))
s.sendall(b'GET /healthz HTTP/1.1\r\nHost: t\r\n')
t0 = time.time()
for _ in range(15):
    time.sleep(1.0)
    try:
        s.sendall(b'X-Slow: 1\r\n')
    except OSError:
        break
    if is_closed(s):
        break
took = time.time() - t0
R.check('exhaustion_trickled_head_closed', 2.5 <= took < 10, '%.1f s' % took)
s.close()

# ---- a body slower than --min-body-rate ----
s = socket.socket()
s.connect(('127.0.0.1', port))
s.sendall(b'POST /v1/volumes HTTP/1.1\r\nHost: t\r\nAuthorization: Bearer ' + token +
          b'\r\nContent-Type: application/octet-stream\r\nContent-Length: 100000\r\n\r\n\x1f\x8b')
t0 = time.time()
for _ in range(30):
    time.sleep(0.5)
    try:
        s.sendall(b'\0' * 10)
    except OSError:
        break
    if is_closed(s):
        break
took = time.time() - t0
R.check('exhaustion_slow_body_closed', took < 13, '%.1f s' % took)
s.close()

# ---- an idle keep-alive connection after a request ----
s = socket.socket()
s.connect(('127.0.0.1', port))
s.sendall(b'GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n')
s.settimeout(5)
first = s.recv(1000)
t0 = time.time()
closed = is_closed(s, 10)
R.check('exhaustion_idle_keepalive_closed', first.startswith(b'HTTP/1.1 200') and closed and
        time.time() - t0 < 9, '%.1f s' % (time.time() - t0))
s.close()
R.check('exhaustion_still_serving', healthz_within(port, 2.0))

# ---- log volume: at most the cap per client and minute (+ the library's share) ----
lines = log_lines()[n_log0:]
dropped = [l for l in lines if l.get('event') == 'connection_dropped']
httpd = [l for l in lines if l.get('event') == 'httpd']
R.check('exhaustion_log_capped', len(dropped) <= 2 * 10 and len(httpd) <= 2 * 10,
        '%d dropped lines, %d httpd lines' % (len(dropped), len(httpd)))
R.check('exhaustion_drops_logged', len(dropped) >= 1)
sys.exit(1 if R.failed else 0)
PYEOF
req POST /v1/volumes -H "Authorization: Bearer $TA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/s.nii.gz"
check exhaustion_normal_upload [ "$CODE" = 201 ]
stop_daemon
check exhaustion_clean_exit [ "$DRC" = 0 ]
check exhaustion_sanitizers_clean sanitizer_clean
finish
