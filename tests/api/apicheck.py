"""Helpers of the Python halves of the API tests (openapi_check.py,
provenance_check.py): PASS/FAIL lines as common.inc prints them, and one
HTTP request to the daemon with Python's http.client."""
import http.client
import json
import urllib.parse


class Checks:
    """Prints PASS name / FAIL name: why and counts the failures."""

    def __init__(self):
        self.failed = 0

    def report(self, name, ok, why=""):
        if ok:
            print("PASS " + name)
        else:
            self.failed += 1
            print("FAIL %s%s" % (name, ": " + why if why else ""))


def request(url, method, path, body=None, headers=None, token=None):
    """(status, headers with lower-case names, body bytes); a dict or list
    body is sent as JSON, a token as the bearer header."""
    u = urllib.parse.urlparse(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=120)
    h = dict(headers or {})
    if token:
        h["Authorization"] = "Bearer " + token
    if isinstance(body, (dict, list)):
        body = json.dumps(body).encode()
        h["Content-Type"] = "application/json"
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    data = r.read()
    hdrs = {k.lower(): v for k, v in r.getheaders()}
    c.close()
    return r.status, hdrs, data
