"""Raw HTTP/1.1 over a plain socket, for the API tests that send bytes no
ordinary client would (tests/api/framing.sh, exhaustion.sh).

exchange() sends bytes as given and reads until the server closes or a
timeout passes; responses() splits what came back into answers by their
own Content-Length, so a second (smuggled) answer is seen as one.
Imported by the tests' embedded Python (sys.path gets tests/api).
"""
import json
import socket
import time


class Result:
    def __init__(self):
        self.checks = 0
        self.failed = 0

    def check(self, name, ok, why=''):
        self.checks += 1
        if ok:
            print('PASS ' + name, flush=True)
        else:
            self.failed += 1
            print('FAIL %s%s' % (name, (': ' + why) if why else ''), flush=True)


def exchange(port, data, timeout=10.0, src=None, pause=None):
    """Sends data (bytes, or a list of bytes sent with pause seconds between
    them), reads until close or timeout.  Returns (reply bytes, closed)."""
    s = socket.socket()
    if src:
        s.bind((src, 0))
    s.settimeout(timeout)
    s.connect(('127.0.0.1', port))
    parts = data if isinstance(data, list) else [data]
    try:
        for i, p in enumerate(parts):
            if i and pause:
                time.sleep(pause)
            s.sendall(p)
    except OSError:
        pass
    out = b''
    closed = False
    try:
        while True:
            b = s.recv(65536)
            if not b:
                closed = True
                break
            out += b
    except socket.timeout:
        pass
    except OSError:
        closed = True
    s.close()
    return out, closed


def responses(raw):
    """Splits raw bytes into [(status, {lower-case header: value}, body)]."""
    out = []
    while raw.startswith(b'HTTP/'):
        end = raw.find(b'\r\n\r\n')
        if end < 0:
            break
        head = raw[:end].decode('latin1').split('\r\n')
        status = int(head[0].split(' ')[1])
        hdr = {}
        for line in head[1:]:
            k, _, v = line.partition(':')
            hdr[k.strip().lower()] = v.strip()
        n = int(hdr.get('content-length', '0'))
        body = raw[end + 4:end + 4 + n]
        raw = raw[end + 4 + n:]
        out.append((status, hdr, body))
    return out


def is_problem(resp, status):
    """An application/problem+json answer of that status with a request id."""
    st, hdr, body = resp
    if st != status or not hdr.get('content-type', '').startswith('application/problem+json'):
        return False
    try:
        d = json.loads(body)
    except ValueError:
        return False
    return d.get('status') == status and len(d.get('detail', '')) > 10 and \
        d.get('request_id') == hdr.get('x-request-id')


def detail(resp):
    try:
        return json.loads(resp[2]).get('detail', '')
    except ValueError:
        return ''


def healthz_within(port, seconds, src='127.0.0.1'):
    """True when GET /healthz answers 200 within the given seconds."""
    t0 = time.time()
    try:
        raw, _ = exchange(port, b'GET /healthz HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n',
                          timeout=seconds, src=src)
    except OSError:
        return False
    r = responses(raw)
    return bool(r) and r[0][0] == 200 and time.time() - t0 <= seconds
