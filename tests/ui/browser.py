#!/usr/bin/env python3
"""The dashboard in a real browser: Debian's chromium, headless, driven over
the DevTools protocol (websocket-client), against the real daemon that
tests/ui/dashboard.sh started.

    browser.py URL TOKEN_A TOKEN_B VOLUME.nii.gz OUTDIR

Prints "PASS name" / "FAIL name: why" lines (tests/run.sh counts them).
Walk-through as user A: sign in, a parameter refused next to its field,
upload the volume and start a job, wait for it on the list, open its page:
the plots have points, the preview was drawn, the 3D canvas drew the mesh
(and a key press rotates it), the console shows no error.  Screenshots of
the list and of the job page go to OUTDIR and must not be blank; back on
the list, the status filter, delete, and cancel of a waiting job.  User B
(another browser context, so another sessionStorage) sees none of A's jobs,
not even by the job's address.  Every request the pages make is recorded:
all go to the daemon.  The browser itself cannot reach anything but
loopback (no name resolves, every other host goes to a closed local port).
"""
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import websocket
from PIL import Image

URL, TOKEN_A, TOKEN_B, VOLUME, OUT = sys.argv[1:6]
NFAIL = 0


T0 = time.time()


def mark(what):
    print("# %5.1f s  %s" % (time.time() - T0, what), flush=True)


def ok(name):
    print("PASS " + name, flush=True)


def fail(name, why=""):
    global NFAIL
    NFAIL += 1
    print("FAIL " + name + (": " + why if why else ""), flush=True)


def check(name, cond, why=""):
    if cond:
        ok(name)
    else:
        fail(name, why)
    return cond


# ---- screenshots ----

def blank_reason(path):
    """None when the image has content: many colours and no single colour
    covering nearly everything; else why it looks blank."""
    im = Image.open(path).convert("RGB")
    counts = im.reduce(2).getcolors(maxcolors=1 << 22)
    total = sum(n for n, _ in counts)
    top = max(n for n, _ in counts)
    if len(counts) < 16 or top > 0.97 * total:
        return "%dx%d: %d colours, the commonest covers %.1f%%" % (im.width, im.height, len(counts),
                                                                   100.0 * top / total)
    return None


# ---- the DevTools protocol ----

class Browser:
    def __init__(self):
        self.profile = tempfile.mkdtemp(prefix="vt-chromium-")
        exe = shutil.which("chromium") or shutil.which("chromium-browser")
        if not exe:
            raise RuntimeError("chromium is not installed (deploy/deps.sh installs it)")
        args = [
            exe, "--headless=new", "--remote-debugging-port=0",
            "--user-data-dir=" + self.profile, "--window-size=1280,800",
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions",
            "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--disable-default-apps", "--disable-breakpad",
            "--disable-domain-reliability", "--no-pings", "--metrics-recording-only",
            "--disable-features=Translate,OptimizationHints,MediaRouter,AutofillServerCommunication",
            # Loopback only: no name resolves, other hosts go to a closed port.
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            "--proxy-server=http://127.0.0.1:9",
            "--password-store=basic", "about:blank",
        ]
        if os.geteuid() == 0:
            args.insert(1, "--no-sandbox")
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL,
                                     stderr=open(os.path.join(OUT, "chromium.log"), "w"))
        port_file = os.path.join(self.profile, "DevToolsActivePort")
        t0 = time.time()
        while not os.path.exists(port_file) or os.path.getsize(port_file) == 0:
            if time.time() - t0 > 30 or self.proc.poll() is not None:
                raise RuntimeError("chromium did not start (see chromium.log)")
            time.sleep(0.1)
        time.sleep(0.1)
        port, path = open(port_file).read().split("\n")[:2]
        self.ws = websocket.create_connection("ws://127.0.0.1:%s%s" % (port, path),
                                              timeout=60, suppress_origin=True)
        self.next_id = 0
        self.events = []

    def send(self, method, params=None, session=None, timeout=60):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        t0 = time.time()
        while True:
            if time.time() - t0 > timeout:
                raise RuntimeError(method + ": no answer")
            m = json.loads(self.ws.recv())
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError("%s: %s" % (method, m["error"]))
                return m["result"]
            if "method" in m:
                self.events.append(m)

    def close(self):
        try:
            self.send("Browser.close", timeout=10)
        except Exception:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.profile, ignore_errors=True)


class Page:
    """A tab in its own browser context (own sessionStorage)."""

    def __init__(self, b):
        self.b = b
        ctx = b.send("Target.createBrowserContext")["browserContextId"]
        tid = b.send("Target.createTarget", {"url": "about:blank", "browserContextId": ctx})["targetId"]
        self.s = b.send("Target.attachToTarget", {"targetId": tid, "flatten": True})["sessionId"]
        for d in ("Page", "Runtime", "Network", "Log", "DOM"):
            self.cmd(d + ".enable")
        self.cmd("Emulation.setDeviceMetricsOverride",
                 {"width": 1280, "height": 800, "deviceScaleFactor": 1, "mobile": False})

    def cmd(self, method, params=None, timeout=60):
        return self.b.send(method, params, self.s, timeout)

    def events(self, method):
        return [e["params"] for e in self.b.events
                if e.get("sessionId") == self.s and e["method"] == method]

    def js(self, expr):
        r = self.cmd("Runtime.evaluate", {"expression": expr, "returnByValue": True,
                                          "awaitPromise": True})
        if "exceptionDetails" in r:
            raise RuntimeError("page: " + json.dumps(r["exceptionDetails"])[:300])
        return r["result"].get("value")

    def wait(self, expr, seconds=20):
        t0 = time.time()
        while time.time() - t0 < seconds:
            v = self.js(expr)
            if v:
                return v
            time.sleep(0.2)
        return None

    def type_into(self, selector, text):
        self.js("(() => { const e = document.querySelector(%s); e.value = ''; e.focus(); })()"
                % json.dumps(selector))
        self.cmd("Input.insertText", {"text": text})

    def click(self, selector):
        self.js("document.querySelector(%s).click()" % json.dumps(selector))

    def key(self, key, code, vk):
        for t in ("keyDown", "keyUp"):
            self.cmd("Input.dispatchKeyEvent", {"type": t, "key": key, "code": code,
                                                "windowsVirtualKeyCode": vk})

    def screenshot(self, path, full=False):
        p = {"format": "png"}
        if full:
            m = self.cmd("Page.getLayoutMetrics")["cssContentSize"]
            p.update({"captureBeyondViewport": True,
                      "clip": {"x": 0, "y": 0, "width": 1280,
                               "height": min(4000, m["height"]), "scale": 1}})
        data = base64.b64decode(self.cmd("Page.captureScreenshot", p)["data"])
        open(path, "wb").write(data)

    def errors(self, expected):
        """Console errors, exceptions and failed loads, except the loads of
        the (method-less) URLs in expected."""
        out = []
        for e in self.events("Runtime.consoleAPICalled"):
            if e["type"] in ("error", "assert"):
                out.append("console: " + json.dumps(e["args"])[:200])
        for e in self.events("Runtime.exceptionThrown"):
            out.append("exception: " + json.dumps(e["exceptionDetails"])[:300])
        for e in self.events("Log.entryAdded"):
            en = e["entry"]
            if en["level"] == "error" and not (en.get("source") == "network" and
                                               en.get("url") in expected):
                out.append("log: %s %s" % (en.get("url", ""), en["text"][:200]))
        return out


# Pixels drawn on a canvas (for WebGL: copied through a 2D canvas; the
# renderer keeps its drawing buffer): how many differ from the background
# colour, and how many distinct colours there are.
PIXELS_JS = """(() => {
  const src = %s;
  if (!src || !src.width) return null;
  const c = document.createElement('canvas');
  c.width = src.width; c.height = src.height;
  const g = c.getContext('2d');
  g.drawImage(src, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data;
  const bg = [d[0], d[1], d[2], d[3]];
  let differ = 0; const colours = new Set();
  for (let i = 0; i < d.length; i += 4) {
    if (d[i] !== bg[0] || d[i+1] !== bg[1] || d[i+2] !== bg[2] || d[i+3] !== bg[3]) differ++;
    if (colours.size < 5000) colours.add((d[i] << 24) ^ (d[i+1] << 16) ^ (d[i+2] << 8) ^ d[i+3]);
  }
  let h = 0;
  for (let i = 0; i < d.length; i += 97) h = (h * 31 + d[i]) | 0;
  return {w: c.width, h: c.height, differ, share: differ / (d.length / 4), colours: colours.size, hash: h};
})()"""


def pixels(page, selector):
    return page.js(PIXELS_JS % ("document.querySelector(%s)" % json.dumps(selector)))


def user_a(b):
    p = Page(b)
    expected = set()
    p.cmd("Page.navigate", {"url": URL + "/"})
    check("signin_shown", p.wait("document.readyState === 'complete' && "
                                 "!document.getElementById('view-signin').hidden"))
    docs = [e for e in p.events("Network.responseReceived") if e["type"] == "Document"]
    csp = docs and {k.lower(): v for k, v in docs[0]["response"]["headers"].items()}.get(
        "content-security-policy", "")
    check("csp_header", csp and "default-src 'self'" in csp, "got %r" % csp)

    p.type_into("#token", TOKEN_A)
    p.click("#signin-submit")
    check("signin_jobs_empty", p.wait("location.hash === '#/jobs' && "
                                      "!document.getElementById('jobs-empty').hidden"))
    check("token_not_in_url_or_cookie",
          p.js("!location.href.includes(%s) && document.cookie === '' && "
               "sessionStorage.getItem('voxtet.token') === %s"
               % (json.dumps(TOKEN_A), json.dumps(TOKEN_A))))

    p.click("#nav-new")
    n = p.wait("document.querySelectorAll('#params .param').length")
    check("form_from_parameter_table", n and n >= 20, "got %r fields" % n)
    doc = p.cmd("DOM.getDocument")["root"]["nodeId"]
    node = p.cmd("DOM.querySelector", {"nodeId": doc, "selector": "#file"})["nodeId"]
    p.cmd("DOM.setFileInputFiles", {"files": [os.path.abspath(VOLUME)], "nodeId": node})
    check("file_picked", p.wait("document.getElementById('file-info').textContent.includes('bytes')"))

    # A refused parameter: the API's message next to the field.
    p.type_into("#p-telm", "-1")
    p.click("#new-submit")
    msg = p.wait("document.getElementById('err-telm').textContent")
    expected.add(URL + "/v1/jobs")
    check("param_error_next_to_field", msg and msg.startswith("params.telm:") and
          "must be > 0" in msg, "got %r" % msg)
    check("param_error_field_marked", p.js("document.getElementById('row-telm').classList.contains('bad')"))

    p.type_into("#p-telm", "5")
    p.click("#new-submit")
    h = p.wait("/^#\\/job\\/[0-9a-f-]{36}$/.test(location.hash) && location.hash", 30)
    check("job_started", h, "hash %r, error %r" % (p.js("location.hash"),
                                                   p.js("document.getElementById('new-error').textContent")))
    if not h:
        return p, None, expected
    job = h.split("/")[-1]

    mark("job started")
    p.click("#nav-jobs")
    row = "#jobs-body tr[data-job='%s']" % job
    t0 = time.time()
    done = p.wait("(() => { const r = document.querySelector(%s); return r && r.dataset.status === 'succeeded'; })()"
                  % json.dumps(row), 120)
    check("job_succeeded_on_list", done, "status %r after %.0f s" % (
        p.js("(document.querySelector(%s) || {dataset: {}}).dataset.status" % json.dumps(row)),
        time.time() - t0))
    cells = p.js("[...document.querySelector(%s).cells].map(c => c.textContent)" % json.dumps(row))
    check("list_row_filled", cells and cells[1] == "succeeded" and cells[5].replace(",", "").isdigit()
          and cells[6].endswith("%"), "cells %r" % cells)
    time.sleep(0.5)
    shot = os.path.join(OUT, "jobs.png")
    p.screenshot(shot)
    why = blank_reason(shot)
    check("screenshot_jobs_not_blank", why is None, why)

    mark("job succeeded")
    p.click(row + " a")
    plots = ["plot-band", "plot-nc", "plot-count", "plot-hlen", "plot-hq"]
    pts = p.wait("(() => { const v = %s.map(i => +(document.getElementById(i).dataset.points || 0));"
                 " return v.every(x => x > 0) && v; })()" % json.dumps(plots), 30)
    check("plots_have_points", pts, "points %r" % p.js(
        "%s.map(i => document.getElementById(i).dataset.points)" % json.dumps(plots)))
    mark("plots have points")
    drawn = [pixels(p, "#%s canvas" % i) for i in plots]
    check("plots_drew", all(d and d["differ"] > 500 and d["colours"] > 3 for d in drawn),
          json.dumps(drawn))
    loaded = p.wait("document.getElementById('preview').dataset.loaded", 30)
    pv = pixels(p, "#preview")
    check("preview_loaded", loaded == "z 0.50" and pv and pv["w"] >= 256 and pv["colours"] > 16
          and pv["share"] > 0.2, "loaded %r pixels %r" % (loaded, pv))
    mark("preview drawn")
    tri = p.wait("+document.getElementById('view3d').dataset.triangles", 30)
    time.sleep(0.3)
    v3 = pixels(p, "#view3d")
    check("view3d_drew", tri and v3 and v3["share"] > 0.05 and v3["colours"] > 20,
          "triangles %r pixels %r (%s)" % (tri, v3, p.js("document.getElementById('v3-legend').textContent")))
    p.js("document.getElementById('view3d').focus()")
    p.key("ArrowLeft", "ArrowLeft", 37)
    time.sleep(0.3)
    v3b = pixels(p, "#view3d")
    check("view3d_key_rotates", v3 and v3b and v3b["hash"] != v3["hash"] and v3b["share"] > 0.05,
          "%r -> %r" % (v3, v3b))
    mark("3D view drawn")
    # The slider draws another slice.
    p.js("(() => { const s = document.getElementById('at'); s.value = '0.3';"
         " s.dispatchEvent(new Event('input')); })()")
    check("preview_slider", p.wait("document.getElementById('preview').dataset.loaded === 'z 0.30'", 30))
    mark("second slice drawn")
    p.js("window.scrollTo(0, 0)")
    p.screenshot(os.path.join(OUT, "job-top.png"))
    p.js("document.getElementById('plot-hlen').scrollIntoView()")
    time.sleep(0.2)
    p.screenshot(os.path.join(OUT, "job-views.png"))
    p.js("window.scrollTo(0, 0)")
    shot = os.path.join(OUT, "job.png")
    p.screenshot(shot, full=True)
    why = blank_reason(shot)
    check("screenshot_job_not_blank", why is None, why)
    mark("screenshots taken")
    # No sideways scrolling at 1280 px, nor on a smaller laptop screen.
    wide = p.js("document.documentElement.scrollWidth")
    p.cmd("Emulation.setDeviceMetricsOverride",
          {"width": 1024, "height": 640, "deviceScaleFactor": 1, "mobile": False})
    time.sleep(0.5)
    narrow = p.js("document.documentElement.scrollWidth")
    p.screenshot(os.path.join(OUT, "job-1024.png"))
    p.cmd("Emulation.setDeviceMetricsOverride",
          {"width": 1280, "height": 800, "deviceScaleFactor": 1, "mobile": False})
    check("fits_1280_and_1024", wide <= 1280 and narrow <= 1024, "scroll widths %r, %r" % (wide, narrow))
    errs = p.errors(expected)
    check("console_no_error", not errs, "; ".join(errs)[:600])
    return p, job, expected


def user_b(b, job_a):
    mark("job page checked")
    p = Page(b)
    p.cmd("Page.navigate", {"url": URL + "/"})
    p.wait("document.readyState === 'complete' && !document.getElementById('view-signin').hidden")
    p.type_into("#token", TOKEN_B)
    p.click("#signin-submit")
    ok_empty = p.wait("location.hash === '#/jobs' && !document.getElementById('jobs-empty').hidden")
    time.sleep(2.5)  # at least one more poll of the list
    rows = p.js("document.querySelectorAll('#jobs-body tr').length")
    text = p.js("document.body.innerText")
    check("other_token_sees_no_jobs", ok_empty and rows == 0 and job_a[:8] not in text,
          "rows %r" % rows)
    p.cmd("Page.navigate", {"url": URL + "/#/job/" + job_a})
    msg = p.wait("document.getElementById('job-error').textContent", 20)
    check("other_token_job_page_not_found", msg and "No such job" in msg and
          p.js("document.getElementById('job-summary').children.length") == 0
          and p.js("document.getElementById('job-views').hidden"), "got %r" % msg)
    errs = p.errors({URL + "/v1/jobs/" + job_a})
    check("console_no_error_b", not errs, "; ".join(errs)[:600])
    return p


def select(p, selector, value):
    p.js("(() => { const s = document.querySelector(%s); s.value = %s;"
         " s.dispatchEvent(new Event('change')); })()" % (json.dumps(selector), json.dumps(value)))


def a_filter_and_delete(p, job, expected):
    """Back on A's list: the status filter, then the two-step delete."""
    p.click("#nav-jobs")
    row = "#jobs-body tr[data-job='%s']" % job
    p.wait("!!document.querySelector(%s)" % json.dumps(row))
    select(p, "#filter", "failed")
    gone = p.wait("document.getElementById('jobs-body').dataset.filter === 'failed' && "
                  "!document.querySelector(%s) && !document.getElementById('jobs-empty').hidden"
                  % json.dumps(row))
    select(p, "#filter", "succeeded")
    back = p.wait("document.getElementById('jobs-body').dataset.filter === 'succeeded' && "
                  "!!document.querySelector(%s)" % json.dumps(row))
    check("list_filter_by_status", gone and back)
    select(p, "#filter", "")
    p.wait("document.getElementById('jobs-body').dataset.filter === '' && "
           "!!document.querySelector(%s)" % json.dumps(row))
    btn = row + " button.danger"
    p.click(btn)
    armed = p.js("document.querySelector(%s).textContent" % json.dumps(btn))
    still = p.js("!!document.querySelector(%s)" % json.dumps(row))
    p.click(btn)
    deleted = p.wait("!document.querySelector(%s)" % json.dumps(row), 20)
    check("list_delete_two_steps", armed == "Confirm delete" and still and deleted,
          "armed %r" % armed)
    # The API agrees: the job is gone (the page asks it; a 404 expected).
    expected.add(URL + "/v1/jobs/" + job)
    p.cmd("Page.navigate", {"url": URL + "/#/job/" + job})
    msg = p.wait("document.getElementById('job-error').textContent", 20)
    check("deleted_job_not_found", msg and "No such job" in msg, "got %r" % msg)
    errs = p.errors(expected)
    check("console_no_error_after_delete", not errs, "; ".join(errs)[:600])


def api(token, method, path, body=None):
    import urllib.request
    req = urllib.request.Request(URL + path, method=method,
                                 data=json.dumps(body).encode() if body is not None else None,
                                 headers={"Authorization": "Bearer " + token,
                                          "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or b"null")


def a_cancel(p):
    """Two jobs with one worker: the second waits; its Cancel button on
    the list cancels it."""
    mark("other token and delete checked")
    vol = api(TOKEN_A, "GET", "/v1/volumes")["items"][0]["id"]
    body = {"volume_id": vol, "outputs": ["vtu"]}
    api(TOKEN_A, "POST", "/v1/jobs", body)
    second = api(TOKEN_A, "POST", "/v1/jobs", body)["id"]
    p.cmd("Page.navigate", {"url": URL + "/#/jobs"})
    row = "#jobs-body tr[data-job='%s']" % second
    btn = p.wait("(() => { const r = document.querySelector(%s);"
                 " return r && ['queued', 'running'].includes(r.dataset.status) &&"
                 " !!r.querySelector('button.secondary'); })()" % json.dumps(row), 20)
    p.click(row + " button.secondary")
    done = p.wait("(document.querySelector(%s) || {dataset: {}}).dataset.status === 'cancelled'"
                  % json.dumps(row), 30)
    check("list_cancel", btn and done and api(TOKEN_A, "GET", "/v1/jobs/" + second)["status"] == "cancelled",
          "button %r, status %r" % (btn, p.js("(document.querySelector(%s) || {dataset: {}}).dataset.status"
                                              % json.dumps(row))))


def main():
    os.makedirs(OUT, exist_ok=True)
    b = Browser()
    try:
        pa, job, expected = user_a(b)
        pages = [pa]
        if job:
            pages.append(user_b(b, job))
            a_filter_and_delete(pa, job, expected)
            a_cancel(pa)
        urls = [e["request"]["url"] for pg in pages for e in pg.events("Network.requestWillBeSent")]
        outside = [u for u in urls if not u.startswith(URL + "/") and not u.startswith(("data:", "blob:"))]
        check("no_external_request", len(urls) > 20 and not outside,
              "%d requests, outside: %r" % (len(urls), outside[:5]))
        with open(os.path.join(OUT, "requests.txt"), "w") as f:
            f.write("\n".join(urls) + "\n")
    finally:
        b.close()
    return 1 if NFAIL else 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception as e:  # a broken walk-through is a failure, with its reason
        fail("browser_walkthrough", str(e)[:500])
        sys.exit(1)
