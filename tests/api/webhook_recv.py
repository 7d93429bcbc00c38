"""A webhook receiver on 127.0.0.1 for tests/api/webhooks.sh.

    webhook_recv.py PORT_FILE LOG SECRETS_FILE

Serves POSTs on a free port (written to PORT_FILE) and appends one JSON
line per request to LOG: arrival time, path, the Standard Webhooks headers,
the body, the status answered, how many times that webhook-id has come, and
which line of SECRETS_FILE (re-read at every request, so the test can
rotate it) verifies the signature (-1: none), checked as the specification
says: HMAC-SHA256 of "id.timestamp.body" under the base64-decoded whsec_
key, one of the space-separated "v1,..." entries, compared in constant
time, timestamp within five minutes.

The first path segment decides the answer: ok -> 200, fail2 -> 500 for the
first two deliveries of an id then 200, fail1 -> 500 once then 200,
always500 -> 500, gone -> 410, redirect -> 302 to /ok/redirected, slow1 ->
the first delivery of an id answered after 4 s (past the daemon's timeout)
then 200.
"""
import base64
import hashlib
import hmac
import http.server
import json
import os
import sys
import threading
import time

port_file, log_path, secrets_path = sys.argv[1:4]
seen = {}
lock = threading.Lock()


def verify(secrets, wid, ts, sig, body):
    if not (wid and ts and sig):
        return -1
    try:
        if abs(time.time() - int(ts)) > 300:
            return -1
    except ValueError:
        return -1
    for i, s in enumerate(secrets):
        key = base64.b64decode(s[len('whsec_'):])
        mac = hmac.new(key, f'{wid}.{ts}.'.encode() + body, hashlib.sha256).digest()
        want = 'v1,' + base64.b64encode(mac).decode()
        if any(hmac.compare_digest(want, e) for e in sig.split(' ')):
            return i
    return -1


class Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = 'HTTP/1.1'

    def do_POST(self):
        body = self.rfile.read(int(self.headers.get('Content-Length', '0')))
        wid = self.headers.get('webhook-id')
        ts = self.headers.get('webhook-timestamp')
        sig = self.headers.get('webhook-signature')
        secrets = [x.strip() for x in open(secrets_path) if x.strip()]
        mode = self.path.strip('/').split('/')[0]
        with lock:
            n = seen[wid] = seen.get(wid, 0) + 1
        status = {'ok': 200, 'gone': 410, 'always500': 500, 'redirect': 302}.get(mode, 200)
        if mode == 'fail2' and n <= 2 or mode == 'fail1' and n <= 1:
            status = 500
        rec = {'t': time.time(), 'path': self.path, 'id': wid, 'ts': ts, 'n': n,
               'status': status, 'verified': verify(secrets, wid, ts, sig, body),
               'content_type': self.headers.get('Content-Type'),
               'body': body.decode('utf-8', 'replace')}
        with lock, open(log_path, 'a') as f:
            f.write(json.dumps(rec) + '\n')
        if mode == 'slow1' and n == 1:
            time.sleep(4)
        self.send_response(status)
        if status == 302:
            self.send_header('Location', '/ok/redirected')
        self.send_header('Content-Length', '0')
        self.end_headers()

    def log_message(self, *args):
        pass


srv = http.server.ThreadingHTTPServer(('127.0.0.1', 0), Handler)
with open(port_file + '.tmp', 'w') as f:
    f.write(str(srv.server_address[1]))
os.rename(port_file + '.tmp', port_file)
srv.serve_forever()
