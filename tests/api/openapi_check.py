"""The checks of tests/api/openapi.sh against a running voxtetd.

    openapi_check.py URL TOKEN VOLUME_FILE WORKDIR

Prints PASS name / FAIL name: why.  The document is validated by the
OpenAPI validator vendored in tests/api/openapi/vendor/ (node); its routes
are compared with the route table read from api/router.c, and every
operation is sent to the daemon (its status and the headers said to be
always there must be documented and present); the bodies the daemon
sends are validated against the document's own schemas (python3-jsonschema, draft 2020-12,
which is what OpenAPI 3.1 schemas are); the parameter ranges it states are
tried just inside and outside on POST /v1/jobs?dry_run=true.
"""
import json
import math
import os
import re
import subprocess
import sys
import time
import uuid

import jsonschema

from apicheck import Checks
from apicheck import request as http_request

URL, TOKEN, VOLFILE, WORK = sys.argv[1:5]
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
CHECKS = Checks()
report = CHECKS.report


def request(method, path, body=None, headers=None, token=True):
    return http_request(URL, method, path, body, headers, TOKEN if token else None)


st, _, data = request("POST", "/v1/volumes", body=open(VOLFILE, "rb").read(),
                      headers={"Content-Type": "application/octet-stream"})
report("volume_uploaded", st == 201, "status %d" % st)
VOL = json.loads(data)["id"]

# ---- the document, and a real validator's verdict ----
status, hdrs, raw = request("GET", "/v1/openapi.json", token=False)
doc = json.loads(raw)
report("openapi_served_without_token",
       status == 200 and hdrs.get("content-type", "").startswith("application/json"),
       "status %d" % status)
report("openapi_is_3_1", doc.get("openapi", "").startswith("3.1."), doc.get("openapi"))
path = os.path.join(WORK, "openapi.json")
with open(path, "wb") as f:
    f.write(raw)
v = subprocess.run(["node", os.path.join(ROOT, "tests/api/openapi/vendor/validate.mjs"), path],
                   capture_output=True, text=True)
verdict = json.loads(v.stdout) if v.stdout.strip().startswith("{") else {}
report("openapi_valid", v.returncode == 0 and verdict.get("valid") is True
       and verdict.get("version") == "3.1", (v.stdout + v.stderr)[:600])
status, hdrs2, _ = request("GET", "/v1/openapi.json", token=False,
                           headers={"If-None-Match": hdrs.get("etag", "-")})
report("openapi_304_on_etag", status == 304, "status %d" % status)

# ---- the routes: the router's table, read from its source ----
src = open(os.path.join(ROOT, "api/router.c")).read()
table = src[src.index("static const struct api_route routes[]"):]
table = table[:table.index("};")]
router = {(m, re.sub(r"\{\}", "{}", p)) for m, p in
          re.findall(r'\{"(GET|POST|PUT|PATCH|DELETE)",\s*"([^"]+)"', table)}
documented = set()
ops = []
for p, item in doc.get("paths", {}).items():
    for m, op in item.items():
        documented.add((m.upper(), re.sub(r"\{[^}]+\}", "{}", p)))
        ops.append((m.upper(), p, op))
report("openapi_routes_equal_router", router == documented and len(router) >= 15,
       "only in the router: %s; only in the document: %s"
       % (sorted(router - documented), sorted(documented - router)))
ids = [op.get("operationId") for _, _, op in ops]
report("openapi_operation_ids_unique", len(ids) == len(set(ids)) and None not in ids)

def operation(method, path):
    """The document's operation for a request path, or None."""
    for m, p, op in ops:
        if m == method and re.fullmatch(re.sub(r"\{[^}]+\}", "[^/]+", p), path.split("?")[0]):
            return op
    return None


def missing_headers(method, path, status, hdrs):
    """The headers the document says this reply always has and it lacks."""
    op = operation(method, path) or {}
    want = op.get("responses", {}).get(str(status), {}).get("headers", {})
    return [h for h, d in want.items() if d.get("required") and h.lower() not in hdrs]


# Every operation, sent with made-up ids: the router has it (no "no route"
# 404, no 405), and the status it answers is one the document lists.
bad = []
for m, p, op in ops:
    fill = {"volume_id": str(uuid.uuid4()), "job_id": str(uuid.uuid4()),
            "name": "mesh.vtu" if "outputs" in p else "nope"}
    real = re.sub(r"\{([^}]+)\}", lambda g: fill[g.group(1)], p)
    body = {} if m == "POST" and "jobs" in p else (b"" if m == "POST" else None)
    st, h, data = request(m, real, body=body)
    detail = ""
    if st >= 400 and h.get("content-type", "").startswith("application/problem+json"):
        detail = json.loads(data).get("detail", "")
    if st == 405 or detail == "no route for this path":
        bad.append("%s %s: not routed (%d)" % (m, real, st))
    elif str(st) not in op.get("responses", {}):
        bad.append("%s %s: %d not documented" % (m, p, st))
    lack = missing_headers(m, real, st, h)
    if lack:
        bad.append("%s %s %d: no %s" % (m, p, st, ", ".join(lack)))
    if op.get("security") == [] and st == 401:
        bad.append("%s %s: documented without a token, answered 401" % (m, p))
report("openapi_every_operation_routed_and_status_documented", not bad, "; ".join(bad))
bad = [(m, p) for m, p, op in ops
       if op.get("security") and {} not in op["security"] and str(request(m, re.sub(r"\{[^}]+\}", "x", p),
                                                   token=False)[0]) != "401"]
report("openapi_token_routes_answer_401", not bad, str(bad))

# ---- the bodies the daemon sends, against the document's schemas ----
def validator(name):
    root = dict(doc)
    root["$ref"] = "#/components/schemas/" + name
    return jsonschema.Draft202012Validator(root, format_checker=jsonschema.FormatChecker())


def conforms(label, name, data, reply=None):
    """data valid against schema name; reply (method, path, status, headers):
    the headers the document says it always has are there."""
    errs = sorted(validator(name).iter_errors(json.loads(data)), key=lambda e: e.path)
    why = ["%s: %s" % (list(e.path), e.message[:200]) for e in errs[:3]]
    if reply:
        why += ["no header %s" % h for h in missing_headers(*reply)]
    report("schema_" + label, not why, "; ".join(why))


body = {"volume_id": VOL, "params": {"telm": 6}, "outputs": ["vtu", "msh", "mesh"]}
st, h, data = request("POST", "/v1/jobs?dry_run=true", body=body)
conforms("dry_run", "DryRun", data, ("POST", "/v1/jobs", st, h))
dry = json.loads(data)
st, h, data = request("POST", "/v1/jobs", body=body)
report("job_created", st == 201, "status %d" % st)
job = json.loads(data)["id"]
conforms("job_queued", "Job", data, ("POST", "/v1/jobs", st, h))
for _ in range(1200):
    st, h, data = request("GET", "/v1/jobs/" + job)
    if json.loads(data)["status"] in ("succeeded", "failed", "cancelled"):
        break
    time.sleep(0.1)
report("job_succeeded", json.loads(data)["status"] == "succeeded", json.loads(data)["status"])
conforms("job_succeeded", "Job", data, ("GET", "/v1/jobs/" + job, st, h))
for label, name, p in [("job_list", "JobList", "/v1/jobs"),
                       ("progress", "Progress", "/v1/jobs/%s/progress" % job),
                       ("volume", "Volume", "/v1/volumes/" + VOL),
                       ("volume_list", "VolumeList", "/v1/volumes"),
                       ("params", "ParamList", "/v1/params"),
                       ("version", "Version", "/v1/version"),
                       ("quota", "Quota", "/v1/quota"),
                       ("healthz", "Health", "/healthz"),
                       ("readyz", "Health", "/readyz")]:
    st, h, data = request("GET", p)
    conforms(label, name, data, ("GET", p, st, h))
for label, m, p, b, tok in [("problem_401", "GET", "/v1/jobs", None, False),
                            ("problem_404", "GET", "/v1/jobs/" + str(uuid.uuid4()), None, True),
                            ("problem_400", "POST", "/v1/jobs", {"volume_id": VOL, "x": 1}, True),
                            ("problem_405", "PUT", "/v1/jobs", None, True),
                            ("problem_409", "POST", "/v1/jobs/%s/cancel" % job, None, True)]:
    st, h, data = request(m, p, body=b, token=tok)
    conforms(label, "Problem", data, (m, p, st, h) if st != 405 else None)
    report(label + "_type_listed", json.loads(data)["type"] in
           validator("Problem").schema["components"]["schemas"]["Problem"]["properties"]["type"]["enum"])

# the downloads: each output, whole, in part, compressed, unchanged
bad = []
for name in ("mesh.vtu", "mesh.msh", "mesh.mesh", "mesh.sol", "stats.json"):
    p = "/v1/jobs/%s/outputs/%s" % (job, name)
    for extra in ({}, {"Range": "bytes=0-9"}, {"Accept-Encoding": "gzip"}):
        st, h, _ = request("GET", p, headers=extra)
        lack = missing_headers("GET", p, st, h)
        if str(st) not in operation("GET", p)["responses"] or lack:
            bad.append("%s %s: %d lacks %s" % (name, extra, st, lack))
        st2, h2, _ = request("GET", p, headers=dict(extra, **{"If-None-Match": h.get("etag", "")}))
        if st2 != 304 or missing_headers("GET", p, st2, h2):
            bad.append("%s %s: revalidated %d" % (name, extra, st2))
        for hd, d in operation("GET", p)["responses"][str(st)].get("headers", {}).items():
            if hd.lower() in h and hd not in ("X-Request-Id",) and not d.get("description"):
                bad.append("%s: %s undescribed" % (name, hd))
report("downloads_statuses_and_headers_documented", not bad, "; ".join(bad[:4]))
undocumented = []
for name in ("mesh.msh",):
    p = "/v1/jobs/%s/outputs/%s" % (job, name)
    for extra in ({}, {"Range": "bytes=0-9"}, {"Accept-Encoding": "gzip"}):
        st, h, _ = request("GET", p, headers=extra)
        listed = {k.lower() for k in operation("GET", p)["responses"][str(st)].get("headers", {})}
        for hd in ("etag", "content-digest", "repr-digest", "content-encoding", "vary",
                   "content-range", "accept-ranges"):
            if hd in h and hd not in listed:
                undocumented.append("%d %s: %s" % (st, extra, hd))
report("downloads_headers_sent_are_documented", not undocumented, "; ".join(undocumented))

# ---- the job parameters: defaults, and the ranges the validator enforces ----
props = doc["components"]["schemas"]["JobParams"]["properties"]
listed = {p["key"]: p for p in json.loads(request("GET", "/v1/params")[2])["items"]}
report("params_every_key_documented", set(props) == set(listed),
       str(set(props) ^ set(listed)))
auto = {"hmin", "hmax", "coarse_spacing", "first_stage", "metric_source"}
plain = json.loads(request("POST", "/v1/jobs?dry_run=true", body={"volume_id": VOL})[2])
bad = [k for k, s in props.items() if k not in auto and plain["params"].get(k) != s.get("default")]
report("params_defaults_are_applied_defaults", not bad and len(plain["params"]) == len(props),
       str([(k, props[k].get("default"), plain["params"].get(k)) for k in bad]))
# the automatic stages: listed as automatic, applied as a first stage at 0.6
# fitted on the mesh (anisotropic), one stage on the image (isotropic)
iso = json.loads(request("POST", "/v1/jobs?dry_run=true",
                         body={"volume_id": VOL, "params": {"iso": True}})[2])
got = [(props["first_stage"].get("default"), props["metric_source"].get("default")),
       (plain["params"]["first_stage"], plain["params"]["metric_source"]),
       (iso["params"]["first_stage"], iso["params"]["metric_source"])]
report("params_auto_stages_applied", got == [(-1, "auto"), (0.6, "mesh"), (0, "image")],
       str(got))
bad = [k for k, s in props.items() if not s.get("description")]
report("params_described", not bad, str(bad))


def ranges(s):
    """The schema of a parameter's range: itself, or the bounded one of its
    anyOf (the other entries being special values, each a const)."""
    return next((a for a in s.get("anyOf", []) if "const" not in a), s)


numeric = [k for k, s in props.items() if s.get("type") in ("number", "integer")]
ranged = [k for k in numeric if any(b in ranges(props[k]) for b in ("minimum", "exclusiveMinimum"))
          and any(b in ranges(props[k]) for b in ("maximum", "exclusiveMaximum"))]
report("params_numeric_ranged", set(ranged) == set(numeric), str(set(numeric) - set(ranged)))


def dry_run(key, value):
    """The detail of a refusal naming params.KEY, or None when not refused for it."""
    v = [value] if props[key].get("type") == "array" else value
    st, h, data = request("POST", "/v1/jobs?dry_run=true",
                          body={"volume_id": VOL, "params": {key: v}})
    d = json.loads(data)
    if st == 400 and d.get("detail", "").startswith("params." + key):
        return d["detail"]
    return None


bad = []
for key, s in props.items():
    # a special value outside the range is taken, the range's ends
    # probed below
    for a in s.get("anyOf", []):
        if "const" in a and dry_run(key, a["const"]) is not None:
            bad.append("%s=%r refused (const)" % (key, a["const"]))
    sch = ranges(s.get("items", s))
    integer = sch.get("type") == "integer"
    step = (lambda x, d: x + d) if integer else (lambda x, d: math.nextafter(x, d * math.inf))
    for bound, outward in (("minimum", -1), ("exclusiveMinimum", -1), ("maximum", 1),
                           ("exclusiveMaximum", 1)):
        if bound not in sch:
            continue
        b = sch[bound]
        inside = b if not bound.startswith("exclusive") else step(b, -outward)
        outside = step(b, outward) if not bound.startswith("exclusive") else b
        if dry_run(key, inside) is not None:
            bad.append("%s=%r refused (%s %r)" % (key, inside, bound, b))
        if dry_run(key, outside) is None:
            bad.append("%s=%r taken (%s %r)" % (key, outside, bound, b))
report("params_ranges_are_what_the_api_enforces", not bad, "; ".join(bad[:6]))
print("# %d parameters, %d ranged; checked %d bounds on the API" %
      (len(props), len(ranged), sum(b in ranges(props[k].get("items", props[k])) for k in props
                                     for b in ("minimum", "exclusiveMinimum", "maximum",
                                               "exclusiveMaximum"))))
sys.exit(1 if CHECKS.failed else 0)
