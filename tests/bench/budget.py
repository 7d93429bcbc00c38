"""Element budgets (issue 17): target_tets against its targets, as tables.

    budget.py BUILD OUT [--quick] [--runs N] [--only counts,cost,jobcost,create,recipes]
              [--volumes sphere,trunk,noisy]   (the recipes' volumes; all three by default)
              [--recipes defaults,one-stage,...]  (the recipes compared, by
              the start of their names, '-' for a space; all by default)
              [--cost-recipe one-stage]  (the CLI cost table with that recipe's
              options in both runs of each pair)

- counts: for N in {5k, 10k, 30k, 50k, 200k}, `voxtet mesh --target-tets N`
  with no other parameter on the 100^3 sphere, the trunk phantom and the
  noisy trunk (sigma 30, 3% of the brightest tissue), anisotropic and
  isotropic: the final count, its ratio to N (target: within 10%), the
  TELM chosen, the stages run (one more for each rerun of the last stage
  that corrected a miss), the time.
- cost: a target_tets job against a telm job at the TELM the first one
  ended with (the same count): median wall times of RUNS runs and their
  ratio (target: at most 1.5).
  With --cost-recipe, both runs of a pair take the recipe's options.
- jobcost: the same pairs as jobs on the real voxtetd on 127.0.0.1 (one
  worker): each job's run from its `started` to its `finished`, the
  spectrum having been computed once at upload as the server does.
- create: the real voxtetd on 127.0.0.1 with the 352x352x70 trunk volume
  uploaded; POST /v1/jobs latency over 40 creations each of a telm job, a
  target_tets job and a three-stage job (median, p99, max; target: 20 ms),
  against the full computation (`voxtet estimate --field`), and the upload
  time the spectra add.
- recipes: the recipes the paper and the README describe, at equal counts
  (each through target_tets): on the sphere the volume of the tets fully
  inside over the dual mesh's 3.97 (target: 97% at 10,000 by default, 97%
  at 7,000 as the stretch); on the trunk phantoms the mean over the six
  structures of |1 - volume ratio| and of the symmetric Hausdorff distance
  over the structure's diagonal (smaller is better for both), at 10,000,
  30,000 and 50,000 tets; the wall time of each run next to it.

Nothing is adjusted; a missed target prints MISSED.  With --quick: small
phantoms and budgets, one run each (the smoke run of make test).
"""
import contextlib
import datetime
import http.client
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time

args = [a for a in sys.argv[1:] if not a.startswith("--")]
BUILD, OUT = args[0], args[1]
QUICK = "--quick" in sys.argv
RUNS = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else (1 if QUICK else 3)
ONLY = (sys.argv[sys.argv.index("--only") + 1].split(",") if "--only" in sys.argv
        else ["counts", "cost", "jobcost", "create", "recipes"])
RECIPE_VOLUMES = (sys.argv[sys.argv.index("--volumes") + 1].split(",") if "--volumes" in sys.argv
                  else ["sphere", "trunk", "noisy"])
RECIPE_PICK = (sys.argv[sys.argv.index("--recipes") + 1].split(",") if "--recipes" in sys.argv
               else None)
COST_RECIPE = (sys.argv[sys.argv.index("--cost-recipe") + 1] if "--cost-recipe" in sys.argv
               else None)
VOXTET = os.path.join(BUILD, "voxtet")
VOXTETD = os.path.join(BUILD, "voxtetd")
WORK = os.path.join(OUT, "work", "budget")
os.makedirs(WORK, exist_ok=True)
T0 = time.time()

if QUICK:
    SPHERE_N, TRUNK_DIMS, TRUNK_SPACING = 40, "88,88,18", "4,4,12"
    BUDGETS = [3000]
    COST_CASES = [("sphere", False, 3000)]
    CREATE_N = 5
    RECIPE_SPHERE = [3000]
    RECIPE_TRUNK = []
else:
    SPHERE_N, TRUNK_DIMS, TRUNK_SPACING = 100, "352,352,70", "1,1,3"
    BUDGETS = [5000, 10000, 30000, 50000, 200000]
    COST_CASES = [("sphere", False, 10000), ("trunk", False, 30000), ("trunk", True, 30000),
                  ("noisy trunk", False, 30000)]
    CREATE_N = 40
    RECIPE_SPHERE = [7000, 10000]
    RECIPE_TRUNK = [10000, 30000, 50000]
NOISE = 30
SPHERE = "1.5,1.5,1.5,1"
DUAL_INSIDE = 3.97
LABELS = [1, 2, 3, 4, 5, 6]
SAMPLES = 2000 if QUICK else 5000

# The recipes compared: the defaults (a first stage at 0.6 of the TELM,
# the last stage's metric fitted on its mesh, anisotropic), the one-stage
# defaults before them, the README's and the paper's recipes, and the
# defaults changed in one respect each.  Sizes in mm are given relative to
# the largest box extent E (the sphere's 1.5 mm hmax and 0.5 mm coarse
# spacing are E/2 and E/6).
RECIPES = [
    ("defaults", []),
    ("one stage", ["--first-stage", 0]),
    ("older defaults: one stage, rings 1, hmax E/6",
     ["--first-stage", 0, "--hessian-rings", "1", "--hmax-rel", 1 / 6]),
    ("rings 1", ["--hessian-rings", "1"]),
    ("hmax E/6", ["--hmax-rel", 1 / 6]),
    ("coarse E/12", ["--coarse-rel", 1 / 12]),
    ("stretch 40", ["--stretch", "40"]),
    ("first stage 0.45", ["--first-stage", 0.45]),
    ("first stage 0.75", ["--first-stage", 0.75]),
    ("first stage, image metric", ["--metric-source", "image"]),
    ("paper: staged 2,5.3 on mesh", ["--stage-ratio", 2 / 5.3, "--metric-source", "mesh"]),
]


def picked(name):
    """Whether --recipes names the recipe: a pick is the start of its name,
    '-' for a space ("defaults", "one-stage", "paper")."""
    return RECIPE_PICK is None or any(name.startswith(k.replace("-", " ")) for k in RECIPE_PICK)


def log(msg):
    print("[budget %6.1fs] %s" % (time.time() - T0, msg), file=sys.stderr, flush=True)


def run(cmd, timeout=None):
    t = time.perf_counter()
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                       timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError("%s failed (%d): %s" % (" ".join(cmd), p.returncode, p.stderr[-2000:]))
    return p.stdout, time.perf_counter() - t


def phantoms():
    sph = os.path.join(WORK, "sphere%d.nii.gz" % SPHERE_N)
    if not os.path.exists(sph):
        run([VOXTET, "phantom", "sphere", "-o", sph, "--n", str(SPHERE_N)])
    tr = os.path.join(WORK, "trunk.nii.gz")
    lab = os.path.join(WORK, "trunk_labels.nii.gz")
    if not os.path.exists(tr):
        run([VOXTET, "phantom", "trunk", "-o", tr, "--dims", TRUNK_DIMS, "--spacing",
             TRUNK_SPACING, "--labels", lab])
    trn = os.path.join(WORK, "trunk_noisy.nii.gz")
    if not os.path.exists(trn):
        run([VOXTET, "phantom", "trunk", "-o", trn, "--dims", TRUNK_DIMS, "--spacing",
             TRUNK_SPACING, "--noise", str(NOISE)])
    return {"sphere": sph, "trunk": tr, "noisy trunk": trn}, lab


def extent(vol):
    if "sphere" in vol:
        return 3.0
    d = [int(x) for x in TRUNK_DIMS.split(",")]
    s = [float(x) for x in TRUNK_SPACING.split(",")]
    return max((n - 1) * h for n, h in zip(d, s))


def recipe_args(vol, spec):
    """The recipe's options for vol (relative sizes made absolute)."""
    out, i = [], 0
    while i < len(spec):
        k, v = spec[i], spec[i + 1] if i + 1 < len(spec) else None
        if k == "--hmax-rel":
            out += ["--hmax", "%.6g" % (v * extent(vol))]
        elif k == "--coarse-rel":
            out += ["--coarse-spacing", "%.6g" % (v * extent(vol))]
        elif k == "--stage-ratio":
            out += ["--stages", "%.6g,1" % v]
        else:
            out += [k, v]
        i += 2
    return [str(x) for x in out]


cache = {}


def given_back(extra, st):
    """The options of the telm run that gives the mesh of the target run
    whose stats are st: its TELM, or for a run of several stages the TELM
    each stage ran at, as stages (a correction reruns the last stage only)."""
    if "stage_telms" not in st:
        return list(extra), st["telm"]
    out, i = [], 0
    while i < len(extra):
        if extra[i] in ("--first-stage", "--stages"):
            i += 2
            continue
        out.append(extra[i])
        i += 1
    return out + ["--stages", ",".join(repr(float(t)) for t in st["stage_telms"])], None


def mesh(vol, n, extra=(), telm=None):
    key = (vol, n, tuple(extra), telm)
    if key in cache:
        return cache[key]
    name = "m%d" % len(cache)
    path = os.path.join(WORK, name + ".vtu")
    cmd = [VOXTET, "mesh", vol, "-o", path, "--json", "--quiet"] + list(extra)
    if telm:
        cmd += ["--telm", repr(float(telm))]
    elif "--stages" not in extra:
        cmd += ["--target-tets", str(n)]
    log(" ".join(cmd[2:]))
    so, wall = run(cmd)
    st = json.loads(so)
    cache[key] = (st, wall, path)
    return cache[key]


def table(head, rows):
    s = "| " + " | ".join(head) + " |\n|" + "|".join("---" for _ in head) + "|\n"
    for r in rows:
        s += "| " + " | ".join(str(v) for v in r) + " |\n"
    return s


report = []


def section(title, text):
    report.append("## %s\n\n%s\n" % (title, text))
    print("== %s\n%s" % (title, text), flush=True)


VOLS, LAB = phantoms()

# ------------------------------------------------------------------ counts
if "counts" in ONLY:
    rows, missed = [], 0
    for vname, vol in VOLS.items():
        if QUICK and vname == "noisy trunk":
            continue
        for iso in (False, True):
            for n in BUDGETS:
                st, wall, _ = mesh(vol, n, ["--iso"] if iso else [])
                r = st["tets"] / n
                ok = abs(r - 1) <= 0.10
                missed += not ok
                rows.append([vname, "iso" if iso else "aniso", n, st["tets"], "%.3f" % r,
                             "ok" if ok else "MISSED", "%.3f" % st["telm"],
                             st.get("predicted_tets", "-"), st["nstages"], "%.1f" % wall])
    section("Counts: target_tets alone",
            table(["volume", "mode", "target", "tets", "ratio", "within 10%", "TELM",
                   "predicted", "stages", "wall s"], rows) +
            "\n%d of %d runs within 10%% of their target.  `stages`: the stages run (two "
            "anisotropic, a first stage at 0.6 of the TELM and the last, one isotropic), and "
            "one more for each rerun of the last stage from the mesh it started from, at the "
            "TELM corrected for a count that missed by more than 5%%.\n"
            % (len(rows) - missed, len(rows)))

# ------------------------------------------------------------------ cost
def cost_row(vname, iso, n, tt, tl, target_st, telm_tets):
    """A row of the cost tables: the target_tets runs' times tt against the
    telm runs' tl (medians), with the target run's statistics."""
    ratio = statistics.median(tt) / statistics.median(tl)
    return [vname, "iso" if iso else "aniso", n, target_st["tets"], target_st["nstages"],
            "%.2f" % statistics.median(tt), "%.3f" % target_st["telm"], telm_tets,
            "%.2f" % statistics.median(tl), "%.2f" % ratio, "ok" if ratio <= 1.5 else "MISSED"]


def cost_head(time):
    return ["volume", "mode", "target", "tets", "stages", time, "TELM", "telm job tets",
            "telm job " + time, "ratio", "<= 1.5"]


if "cost" in ONLY:
    rows = []
    cost_recipe = next((r for r in RECIPES if r[0].startswith(COST_RECIPE.replace("-", " "))),
                       None) if COST_RECIPE else RECIPES[0]
    if cost_recipe is None:
        raise SystemExit("--cost-recipe %s: no such recipe" % COST_RECIPE)
    for vname, iso, n in COST_CASES:
        vol = VOLS[vname]
        extra = (["--iso"] if iso else []) + recipe_args(vol, cost_recipe[1])
        tt, tl = [], []
        for k in range(RUNS):
            cache.clear()
            st, wall, _ = mesh(vol, n, extra)
            tt.append(wall)
            back, telm = given_back(extra, st)
            st2, wall2, _ = mesh(vol, n, back, telm=telm)
            tl.append(wall2)
        rows.append(cost_row(vname, iso, n, tt, tl, st, st2["tets"]))
    section("Cost: a target_tets job against the telm job of the same count" +
            ("" if cost_recipe is RECIPES[0] else ", recipe: " + cost_recipe[0]),
            table(cost_head("wall s"), rows) +
            "\nMedians of %d runs each; the telm job runs at the TELM the target_tets job "
            "ended with (a staged recipe's: at the TELM each stage ran at, as stages).\n"
            % RUNS)


# ------------------------------------------------------------------ create
def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def pct(v, q):
    v = sorted(v)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


@contextlib.contextmanager
def daemon_session():
    """The real voxtetd on 127.0.0.1 with one worker and a data directory of
    its own: (connection, auth headers) once /healthz answers; the daemon
    stopped and its directory removed after."""
    d = tempfile.mkdtemp(prefix="voxtet-budget-")
    try:
        tok = subprocess.run([VOXTETD, "token", "create", "--name", "bench", "--data-dir", d],
                             stdout=subprocess.PIPE, text=True, check=True).stdout.strip()
        port = free_port()
        dlog = open(os.path.join(d, "daemon.log"), "w")
        daemon = subprocess.Popen([VOXTETD, "--listen", "127.0.0.1:%d" % port, "--data-dir", d,
                                   "--workers", "1"], stdout=dlog, stderr=dlog)
        try:
            for _ in range(100):
                try:
                    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
                    c.request("GET", "/healthz")
                    if c.getresponse().status == 200:
                        break
                except OSError:
                    time.sleep(0.1)
            yield (http.client.HTTPConnection("127.0.0.1", port, timeout=600),
                   {"Authorization": "Bearer " + tok})
        finally:
            daemon.terminate()
            daemon.wait(60)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def post_job(c, hdr, vid, params):
    """POST /v1/jobs: the job's document (201 expected)."""
    c.request("POST", "/v1/jobs", json.dumps({"volume_id": vid, "params": params}),
              dict(hdr, **{"Content-Type": "application/json"}))
    r = c.getresponse()
    doc = json.loads(r.read())
    if r.status != 201:
        raise RuntimeError("POST /v1/jobs: %d %s" % (r.status, doc))
    return doc


def upload(c, hdr, path):
    """POST /v1/volumes: (volume id, seconds)."""
    t = time.perf_counter()
    c.request("POST", "/v1/volumes", open(path, "rb").read(),
              dict(hdr, **{"Content-Type": "application/octet-stream"}))
    r = c.getresponse()
    up = json.loads(r.read())
    if r.status not in (200, 201):
        raise RuntimeError("POST /v1/volumes: %d %s" % (r.status, up))
    return up["id"], time.perf_counter() - t


if "create" in ONLY:
    with daemon_session() as (c, hdr):
        vid, t_up = upload(c, hdr, VOLS["trunk"])
        kinds = [("telm", lambda i: {"telm": 4 + 0.01 * i}),
                 ("target_tets", lambda i: {"target_tets": 20000 + 10 * i}),
                 ("stages 3,5,8", lambda i: {"stages": [3, 5, 8 + 0.01 * i]})]
        rows, jobs = [], []
        for kname, mk in kinds:
            lat = []
            for i in range(CREATE_N):
                t = time.perf_counter()
                doc = post_job(c, hdr, vid, mk(i))
                lat.append(1000 * (time.perf_counter() - t))
                jobs.append(doc["id"])
            p99 = pct(lat, 0.99)
            rows.append([kname, CREATE_N, "%.2f" % statistics.median(lat), "%.2f" % p99,
                         "%.2f" % max(lat), "ok" if p99 <= 20 else "MISSED"])
        for j in jobs:
            c.request("POST", "/v1/jobs/%s/cancel" % j, b"{}",
                      dict(hdr, **{"Content-Type": "application/json"}))
            c.getresponse().read()
    so, t_field = run([VOXTET, "estimate", VOLS["trunk"], "--threads", "1", "--field",
                       "--hessian-rings", "1"])
    est = json.loads(so)
    so, _ = run([VOXTET, "estimate", VOLS["trunk"], "--threads", "1", "--hessian-rings", "2"])
    est2 = json.loads(so)
    so, _ = run([VOXTET, "estimate", VOLS["trunk"], "--threads", "1", "--hessian-rings", "2",
                 "--iso"])
    est3 = json.loads(so)
    section("Job creation: POST /v1/jobs on the %s trunk" % TRUNK_DIMS.replace(",", "x"),
            table(["job", "creations", "median ms", "p99 ms", "max ms", "p99 <= 20 ms"], rows) +
            "\nThe estimate, the size limits and the target_tets solve read the volume's "
            "cached Hessian spectrum (%d cells); the upload (%.2f s in all) computes the "
            "spectra once: %.2f s for the one-ring fit and %.2f s for the two-ring fit on one "
            "thread, without the resolved isotropic sizes (%.2f s with them, two-ring).  The "
            "full computation the spectrum stands in for (`voxtet estimate --field`: the "
            "volume read, the spectrum and the metric field, one ring) takes %.2f s; "
            "complexity from the spectrum %.6g, from the field %.6g (%+.2e).\n"
            % (est["spectrum_cells"], t_up, est["spectrum_s"], est2["spectrum_s"],
               est3["spectrum_s"], t_field, est["complexity"], est["field_complexity"],
               est["complexity"] / est["field_complexity"] - 1))


# ------------------------------------------------------------------ job cost
def rfc3339(s):
    return datetime.datetime.strptime(s, "%Y-%m-%dT%H:%M:%S.%fZ").replace(
        tzinfo=datetime.timezone.utc).timestamp()


def run_job(c, hdr, vid, params):
    """A job run to its end on the daemon: (its document, finished - started in s)."""
    doc = post_job(c, hdr, vid, params)
    while doc["status"] in ("queued", "running"):
        time.sleep(0.2)
        c.request("GET", "/v1/jobs/" + doc["id"], headers=hdr)
        doc = json.loads(c.getresponse().read())
    if doc["status"] != "succeeded":
        raise RuntimeError("job %s: %s %s" % (doc["id"], doc["status"], doc.get("error")))
    return doc, rfc3339(doc["finished"]) - rfc3339(doc["started"])


if "jobcost" in ONLY:
    with daemon_session() as (c, hdr):
        vids, rows = {}, []
        for vname, iso, n in COST_CASES:
            if vname not in vids:
                vids[vname] = upload(c, hdr, VOLS[vname])[0]
            extra = {"iso": True} if iso else {}
            tt, tl = [], []
            for k in range(RUNS):
                log("job %s %s target_tets %d" % (vname, "iso" if iso else "aniso", n))
                doc, secs = run_job(c, hdr, vids[vname], dict(extra, target_tets=n))
                tt.append(secs)
                st = doc["stats"]
                back = ({"stages": st["stage_telms"]} if "stage_telms" in st
                        else {"telm": st["telm"]})
                doc2, secs2 = run_job(c, hdr, vids[vname], dict(extra, **back))
                tl.append(secs2)
            rows.append(cost_row(vname, iso, n, tt, tl, doc["stats"], doc2["stats"]["tets"]))
    section("Cost of jobs: a target_tets job against the telm job of the same count, on "
            "the daemon",
            table(cost_head("run s"), rows) +
            "\nThe real voxtetd on 127.0.0.1, one worker; a job's run is its `finished` "
            "less its `started`: the volume read, the metric, the adaptation and the "
            "outputs, with the Hessian spectrum computed once at upload (the CLI's cost "
            "table above computes it in each target_tets run).  Medians of %d runs each; "
            "the telm job runs at the TELM the target_tets job ended with (a staged job's: "
            "at the TELM each stage ran at, as stages), in full.\n"
            % RUNS)


# ------------------------------------------------------------------ recipes
def evaluate(path, ref):
    so, _ = run([VOXTET, "eval", path] + ref + ["--samples", str(SAMPLES), "--json"])
    return json.loads(so)


def trunk_scores(path):
    dev, hs = [], []
    for L in LABELS:
        d = evaluate(path, ["--mask", LAB, "--label", str(L)])
        dev.append(abs(1 - d["inside"]["ratio"]))
        h = d.get("hausdorff")
        hs.append(h["symmetric"]["mean_ratio"] if h else 1.0)
    return statistics.mean(dev), statistics.mean(hs)


if "recipes" in ONLY:
    rows = []
    for n in RECIPE_SPHERE if "sphere" in RECIPE_VOLUMES else []:
        for rname, spec in [r for r in (RECIPES[:2] if QUICK else RECIPES) if picked(r[0])]:
            st, wall, path = mesh(VOLS["sphere"], n, recipe_args(VOLS["sphere"], spec))
            ins = evaluate(path, ["--sphere", SPHERE])["inside"]["volume"] / DUAL_INSIDE
            rows.append(["sphere", n, rname, st["tets"], "%.2f%%" % (100 * ins), "-", "-",
                         "%.1f" % wall])
    for vname in [v for v in ("trunk", "noisy trunk") if v.split()[0] in RECIPE_VOLUMES]:
        for n in RECIPE_TRUNK:
            for rname, spec in [r for r in RECIPES if picked(r[0])]:
                st, wall, path = mesh(VOLS[vname], n, recipe_args(VOLS[vname], spec))
                dev, h = trunk_scores(path)
                rows.append([vname, n, rname, st["tets"], "-", "%.4f" % dev, "%.4f" % h,
                             "%.1f" % wall])
    best = [r for r in rows if r[0] == "sphere" and r[2] == "defaults" and not QUICK]
    notes = "".join(
        "\nDefaults at %d: %s of 3.97 (target 97%%%s): %s." %
        (r[1], r[4], ", the stretch" if r[1] < 10000 else "",
         "ok" if float(r[4].rstrip("%")) >= 97 else "MISSED") for r in best)
    section("Recipes at equal counts",
            table(["volume", "target", "recipe", "tets", "inside / 3.97", "mean |1 - vol ratio|",
                   "mean H / diag", "wall s"], rows) +
            "\nEach recipe changes the defaults in one respect (the paper's stage "
            "recipe: a first stage at 2/5.3 of the last TELM, the metric of the last "
            "stage fitted on its mesh); E is the largest box extent.  Sphere: the volume "
            "of the tets with four vertices inside over the dual mesh's.  Trunk: over the "
            "six structures, tets fully inside against the label volume, and the symmetric "
            "Hausdorff distance over the structure's diagonal (%d samples a side).\n%s\n"
            % (SAMPLES, notes))

with open(os.path.join(OUT, "budget.md"), "w") as f:
    f.write("# Element budgets\n\n" + "\n".join(report))
log("done: %s" % os.path.join(OUT, "budget.md"))
