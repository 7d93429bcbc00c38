"""The checks of tests/api/provenance.sh against a running voxtetd.

    provenance_check.py URL TOKEN VOLUME_FILE DATA_DIR PID T_BEFORE T_AFTER

T_BEFORE and T_AFTER bracket the daemon's start (seconds since the epoch).
Prints PASS name / FAIL name: why.  Covers the dry run (estimate, nothing
queued, the real job against it, the time predicted from the job's own
history), provenance (GET /v1/version against git describe, the job
document, stats.json), /metrics read by prometheus_client's parser, and
the outputs: sizes and SHA-256 in the job document, Content-Digest and
Repr-Digest against the bytes, gzip against the identity download.
"""
import base64
import gzip
import hashlib
import json
import os
import re
import subprocess
import sys
import time

from prometheus_client.parser import text_string_to_metric_families

from apicheck import Checks
from apicheck import request as http_request

URL, TOKEN, VOLFILE, DATA, PID = sys.argv[1:6]
T_BEFORE, T_AFTER = float(sys.argv[6]), float(sys.argv[7])
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
CHECKS = Checks()
report = CHECKS.report
calls = {}  # (method, route template) -> requests sent


def request(method, path, body=None, headers=None, route=None):
    """A request with the token, counted under its route template."""
    key = (method, route or path.split("?")[0])
    calls[key] = calls.get(key, 0) + 1
    return http_request(URL, method, path, body, headers, TOKEN)


def metrics():
    text = http_request(URL, "GET", "/metrics")[2].decode()
    return {f.name: f for f in text_string_to_metric_families(text)}, text


def sample(fams, family, name=None, **labels):
    for s in fams[family].samples:
        if (name is None or s.name == name) and all(s.labels.get(k) == v for k, v in labels.items()):
            return s.value
    return None


vol_bytes = open(VOLFILE, "rb").read()
st, _, data = request("POST", "/v1/volumes", body=vol_bytes,
                      headers={"Content-Type": "application/octet-stream"})
volume = json.loads(data)
VOL = volume["id"]
report("volume_sha256_is_the_upload", volume["sha256"] == hashlib.sha256(vol_bytes).hexdigest())

# ---- dry run ----
body = {"volume_id": VOL, "params": {"telm": 5}, "outputs": ["vtu", "msh", "mesh"]}
st, _, data = request("POST", "/v1/jobs?dry_run=true", body=body, route="/v1/jobs")
dry = json.loads(data)
est = dry.get("estimate", {})
report("dry_run_200", st == 200 and dry.get("dry_run") is True, "status %d %s" % (st, data[:200]))
report("dry_run_fills_defaults", dry["params"]["telm"] == 5 and dry["params"]["stretch"] == 20
       and dry["params"]["hmin"] > 0 and dry["params"]["hmax"] >= dry["params"]["hmin"]
       and dry["outputs"] == ["vtu", "msh", "mesh"], json.dumps(dry.get("params"))[:300])
report("dry_run_estimate", est.get("peak_bytes", 0) > 0 and est.get("expected_tets", 0) > 0
       and est.get("expected_vertices", 0) > 0 and est.get("limit_bytes", 0) >= est["peak_bytes"],
       json.dumps(est))
t = est.get("time", {})
report("dry_run_time_unknown_without_history",
       t.get("seconds", 0) is None and t.get("from_jobs") == 0 and "unknown" in t.get("basis", ""),
       json.dumps(t))
st, _, data = request("GET", "/v1/jobs")
fams, _ = metrics()
queued = sum(s.value for s in fams["voxtet_jobs"].samples)
report("dry_run_queues_nothing", st == 200 and json.loads(data)["items"] == [] and queued == 0,
       "jobs listed %s, in the store %s" % (json.loads(data)["items"], queued))
st, _, data = request("POST", "/v1/jobs?dry_run=maybe", body=body, route="/v1/jobs")
report("dry_run_bad_value_400", st == 400 and "dry_run" in json.loads(data)["detail"])
st, _, data = request("POST", "/v1/jobs?dry_run=true", body=dict(body, params={"telm": -1}),
                      route="/v1/jobs")
report("dry_run_refuses_like_a_job", st == 400 and json.loads(data)["detail"].startswith("params.telm"))

st, _, data = request("POST", "/v1/jobs", body=body)
job = json.loads(data)
JOB = job["id"]
report("job_created", st == 201)
report("job_estimate_is_the_dry_runs", job["estimate"]["peak_bytes"] == est["peak_bytes"]
       and job["params"] == dry["params"], "%s vs %s" % (job["estimate"], est["peak_bytes"]))
for _ in range(1800):
    st, _, data = request("GET", "/v1/jobs/" + JOB, route="/v1/jobs/{}")
    job = json.loads(data)
    if job["status"] in ("succeeded", "failed", "cancelled"):
        break
    time.sleep(0.1)
report("job_succeeded", job["status"] == "succeeded", job["status"])
tets = job["stats"]["tets"]
ratio = tets / est["expected_tets"]
# The count must lie within the error the estimate states for it.
err = est.get("expected_tets_rel_error")
report("final_tets_within_stated_error", err is not None and
       abs(tets - est["expected_tets"]) <= err * est["expected_tets"],
       "%d vs %.0f (+-%s)" % (tets, est["expected_tets"], err))
print("# dry run predicted %.0f tets (+-%s), %.0f vertices, %.2f MiB; the job made %d tets,"
      " %d vertices (ratio %.3f)" %
      (est["expected_tets"], err, est["expected_vertices"], est["peak_bytes"] / 1048576, tets,
       job["stats"]["vertices"], ratio))
spt = job["stats"]["elapsed_s"] / tets
st, _, data = request("POST", "/v1/jobs?dry_run=true", body=body, route="/v1/jobs")
t2 = json.loads(data)["estimate"]["time"]
report("dry_run_time_from_history", t2["from_jobs"] == 1 and
       abs(t2["median_seconds_per_tet"] - spt) <= 1e-9 * spt and
       abs(t2["seconds"] - spt * est["expected_tets"]) <= 1e-6 * t2["seconds"], json.dumps(t2))

# ---- provenance ----
st, _, data = request("GET", "/v1/version")
ver = json.loads(data)
mk = open(os.path.join(ROOT, "Makefile")).read()
want_version = re.search(r"^VERSION := (\S+)", mk, re.M).group(1)
g = subprocess.run(["git", "-C", ROOT, "describe", "--always", "--dirty"], capture_output=True, text=True)
want_build = g.stdout.strip() if g.returncode == 0 and g.stdout.strip() else "unknown"
report("version_route", st == 200 and ver["version"] == want_version and ver["name"] == "voxtetd",
       json.dumps(ver))
report("version_build_is_git_describe", ver["build"] == want_build,
       "%s, git describe says %s (rebuild after committing)" % (ver["build"], want_build))
me = {"version": ver["version"], "build": ver["build"]}
pv = job.get("provenance", {})
report("job_provenance", pv.get("served_by") == me and
       pv.get("outputs_by") == dict(me, attempt=1) and pv.get("volume_sha256") == volume["sha256"],
       json.dumps(pv))
st, _, data = request("GET", "/v1/jobs", route="/v1/jobs")
report("job_list_provenance", json.loads(data)["items"][0].get("provenance") == pv)
st, _, sj = request("GET", "/v1/jobs/%s/outputs/stats.json" % JOB, route="/v1/jobs/{}/outputs/{}")
stats = json.loads(sj)
keys = {p["key"] for p in json.loads(request("GET", "/v1/params")[2])["items"]}
report("stats_json_provenance", stats.get("voxtetd") == dict(me, attempt=1) and
       stats["volume"].get("sha256") == volume["sha256"] and stats["params"] == job["params"] and
       set(stats["params"]) == keys, json.dumps({k: stats.get(k) for k in ("voxtetd", "volume")}))

# ---- outputs: sizes, digests, gzip ----
files = {f["name"]: f for f in job.get("output_files", [])}
report("output_files_listed", set(files) == {"mesh.vtu", "mesh.msh", "mesh.mesh", "mesh.sol",
                                             "stats.json"} and set(files) == set(job["outputs"]),
       str(sorted(files)))
b64 = lambda b: "sha-256=:%s:" % base64.b64encode(hashlib.sha256(b).digest()).decode()
bad = []
identity = {}
for name, f in sorted(files.items()):
    url = "/v1/jobs/%s/outputs/%s" % (JOB, name)
    st, h, data = request("GET", url, route="/v1/jobs/{}/outputs/{}")
    identity[name] = data
    if st != 200 or len(data) != f["bytes"] or hashlib.sha256(data).hexdigest() != f["sha256"]:
        bad.append("%s: size or sha256 differs from the document" % name)
    if h.get("content-digest") != b64(data) or h.get("repr-digest") != b64(data):
        bad.append("%s: digest %s, bytes give %s" % (name, h.get("content-digest"), b64(data)))
    if "content-encoding" in h:
        bad.append("%s: encoded without Accept-Encoding" % name)
report("outputs_size_sha256_and_content_digest", not bad, "; ".join(bad))
bad = []
for name, data in sorted(identity.items()):
    url = "/v1/jobs/%s/outputs/%s" % (JOB, name)
    ascii_ = name != "mesh.vtu"
    for ae in ("gzip", "br, gzip;q=0.5", "*"):
        st, h, raw = request("GET", url, headers={"Accept-Encoding": ae}, route="/v1/jobs/{}/outputs/{}")
        if not ascii_:
            if "content-encoding" in h or raw != data:
                bad.append("%s (%s): binary output encoded" % (name, ae))
            continue
        if h.get("content-encoding") != "gzip" or h.get("vary") != "Accept-Encoding":
            bad.append("%s (%s): encoding %s vary %s" % (name, ae, h.get("content-encoding"), h.get("vary")))
        elif gzip.decompress(raw) != data:
            bad.append("%s (%s): gzip decodes to other bytes" % (name, ae))
        elif h.get("content-digest") != b64(raw):
            bad.append("%s (%s): Content-Digest is not of the gzip bytes" % (name, ae))
        elif len(raw) >= len(data):
            bad.append("%s: gzip %d bytes, plain %d" % (name, len(raw), len(data)))
    st, h, raw = request("GET", url, headers={"Accept-Encoding": "gzip;q=0, identity"},
                         route="/v1/jobs/{}/outputs/{}")
    if "content-encoding" in h or raw != data:
        bad.append("%s: gzip;q=0 still encoded" % name)
report("outputs_gzip_for_ascii_formats", not bad, "; ".join(bad[:5]))
st, h, part = request("GET", "/v1/jobs/%s/outputs/mesh.msh" % JOB, headers={"Range": "bytes=10-99"},
                      route="/v1/jobs/{}/outputs/{}")
report("outputs_range_has_repr_digest_only", st == 206 and part == identity["mesh.msh"][10:100]
       and h.get("repr-digest") == b64(identity["mesh.msh"]) and "content-digest" not in h,
       "status %d %s" % (st, {k: v for k, v in h.items() if "digest" in k}))
# curl, as a user would: --compressed asks for gzip and decodes it
for name in ("mesh.msh", "stats.json"):
    out = os.path.join(DATA, "..", "curl-" + name)
    c = subprocess.run(["curl", "-s", "--compressed", "-D", "-", "-o", out, "-H",
                        "Authorization: Bearer " + TOKEN,
                        "%s/v1/jobs/%s/outputs/%s" % (URL, JOB, name)], capture_output=True, text=True)
    calls[("GET", "/v1/jobs/{}/outputs/{}")] += 1
    got = open(out, "rb").read()
    report("curl_compressed_" + name, "content-encoding: gzip" in c.stdout.lower() and got == identity[name],
           c.stdout[:300])

# ---- /metrics, read by prometheus_client's parser ----
# A request is counted once its reply has gone out, which may be just
# after the client has read it: scrape until the last one is in.
for _ in range(50):
    fams, text = metrics()
    got = {(s.labels.get("method"), s.labels.get("route")): s.value
           for s in fams["voxtet_http_request_duration_seconds"].samples if s.name.endswith("_count")}
    if all(got.get(k, 0) >= n for k, n in calls.items()):
        break
    time.sleep(0.1)
types = {"voxtet_build_info": "gauge", "voxtet_http_request_duration_seconds": "histogram",
         "voxtet_queue_wait_seconds": "histogram", "voxtet_data_disk_free_bytes": "gauge",
         "process_resident_memory_bytes": "gauge", "process_start_time_seconds": "gauge",
         "voxtet_job_duration_seconds": "histogram", "voxtet_http_requests": "counter"}
report("metrics_families", all(n in fams and fams[n].type == ty for n, ty in types.items()),
       str({n: fams[n].type if n in fams else None for n in types}))
bi = [s for s in fams["voxtet_build_info"].samples]
report("metrics_build_info", len(bi) == 1 and bi[0].value == 1 and bi[0].labels == me, str(bi))


def histograms_sane(fam):
    """Buckets cumulative and ending at +Inf == _count, per label set."""
    series = {}
    for s in fams[fam].samples:
        lab = tuple(sorted((k, v) for k, v in s.labels.items() if k != "le"))
        series.setdefault(lab, {"b": [], "count": None, "sum": None})
        if s.name.endswith("_bucket"):
            series[lab]["b"].append((float(s.labels["le"]), s.value))
        elif s.name.endswith("_count"):
            series[lab]["count"] = s.value
        elif s.name.endswith("_sum"):
            series[lab]["sum"] = s.value
    for lab, v in series.items():
        b = sorted(v["b"])
        if not b or b[-1][0] != float("inf") or b[-1][1] != v["count"] or v["sum"] < 0:
            return False, "%s %s" % (fam, lab)
        if any(b[i][1] > b[i + 1][1] for i in range(len(b) - 1)):
            return False, "%s %s not cumulative" % (fam, lab)
    return True, series


ok, series = histograms_sane("voxtet_http_request_duration_seconds")
report("metrics_latency_histogram_sane", ok, "" if ok else series)
bad = []
for (m, route), n in calls.items():
    s = series.get((("method", m), ("route", route))) if ok else None
    if s is None or s["count"] != n:
        bad.append("%s %s: %s counted, %d sent" % (m, route, s and s["count"], n))
report("metrics_latency_counts_every_request", not bad, "; ".join(bad))
ok, wait = histograms_sane("voxtet_queue_wait_seconds")
waited = (time.mktime(time.strptime(job["started"][:19], "%Y-%m-%dT%H:%M:%S")) +
          float(job["started"][19:-1] or 0)) - \
         (time.mktime(time.strptime(job["created"][:19], "%Y-%m-%dT%H:%M:%S")) +
          float(job["created"][19:-1] or 0))
w = wait.get((), {}) if ok else {}
report("metrics_queue_wait", ok and w.get("count") == 1 and abs(w["sum"] - waited) < 0.002,
       "%s vs started - created %.3f s" % (w, waited))
free = sample(fams, "voxtet_data_disk_free_bytes")
size = sample(fams, "voxtet_data_disk_size_bytes")
vfs = os.statvfs(DATA)
report("metrics_data_disk", size == vfs.f_blocks * vfs.f_frsize and
       abs(free - vfs.f_bavail * vfs.f_frsize) < max(2 ** 30, 0.02 * free),
       "%s free, statvfs says %d" % (free, vfs.f_bavail * vfs.f_frsize))
rss = sample(fams, "process_resident_memory_bytes")
vm = int(re.search(r"VmRSS:\s+(\d+) kB", open("/proc/%s/status" % PID).read()).group(1)) * 1024
report("metrics_resident_memory", rss > 4 * 2 ** 20 and 0.5 * vm < rss < 2 * vm,
       "%s, /proc says %d" % (rss, vm))
start = sample(fams, "process_start_time_seconds")
report("metrics_start_time", T_BEFORE - 1 <= start <= T_AFTER + 1,
       "%s not within [%.2f, %.2f]" % (start, T_BEFORE, T_AFTER))
sys.exit(1 if CHECKS.failed else 0)
