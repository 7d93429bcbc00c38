"""The paper's experiments, regenerated (issue 5): drives the real `voxtet`
binaries on the phantoms, writes the raw numbers (CSV, JSON), the plots
(gnuplot) and report.md.  Called by tests/bench/run.sh.

Every run goes through /usr/bin/time -f '%e %M' (wall seconds, peak RSS
in KiB).  The report prints the measured numbers next to the paper's and
their ratios; nothing is adjusted.  The element counts of the trunk
comparison come from `target_tets` and, where it lands more than 5% off,
from a few runs at TELMs found by a secant (matched_mesh); the counts
actually obtained are the ones reported.

Usage: bench.py BUILD OUT [--quick]
"""
import csv
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time

BUILD, OUT = sys.argv[1], sys.argv[2]
QUICK = "--quick" in sys.argv[3:]
VOXTET = os.path.join(BUILD, "voxtet")
HERE = os.path.dirname(os.path.abspath(__file__))
RAW = os.path.join(OUT, "raw")
WORK = os.path.join(OUT, "work")
os.makedirs(RAW, exist_ok=True)
os.makedirs(WORK, exist_ok=True)
T0 = time.time()

# The paper (Figure 6, Table I, section 3.2).
PAPER_FIG6 = {2: (35600, 201780), 5: (5832, 32959), 10: (1109, 6054), 20: (200, 938)}
PAPER_DUAL_INSIDE = 3.97  # tets of the dual mesh fully inside the sphere
SPHERE = "1.5,1.5,1.5,1"
SPHERE_VOL = 4 / 3 * math.pi

if QUICK:
    SPHERE_N = 30
    FIG6_TELM = [5, 10]
    BUDGETS = [1000, 3000]
    STAGED_FIRST, STAGED_SWEEP = 3, [6]
    STAGED2_FIRST, STAGED2_SWEEP = 3, [6]
    STAGED2H_SWEEP = [6]
    FIG7_N = [30, 20]
    TRUNK_DIMS, TRUNK_SPACING = "64,64,12", "5.5,5.5,17.5"
    TRUNK_TARGETS = [1500]
    TIMING_RUNS = 1
    SAMPLES = 2000
    TRUNK_SAMPLES = 2000
else:
    SPHERE_N = 100
    FIG6_TELM = [2, 5, 10, 20]
    # Figure 4a at matched counts: aniso and iso through target_tets
    BUDGETS = [2000, 5000, 7000, 10000, 20000, 50000, 100000, 200000]
    # the paper's way: a TELM 3 mesh first, later stages from it with the
    # metric fitted on its vertices (its density held to the image's at
    # the stage's TELM, so the last TELMs span about 5,000 to 12,000 tets)
    STAGED_FIRST, STAGED_SWEEP = 3, [3.5, 4, 5, 6.5]
    # the same from a TELM 2 mesh with the two-ring fit: the wider stencil
    # smooths the staircase of the binary sphere out of the fitted metric
    STAGED2_FIRST, STAGED2_SWEEP = 2, [3, 3.5, 4, 5]
    # and with a far field up to 1.5 mm (hmax; the coarse start keeps 0.5 mm)
    STAGED2H_SWEEP = [3.5, 3.8, 4.2, 4.8]
    FIG7_N = [100, 75, 45]
    TRUNK_DIMS, TRUNK_SPACING = "352,352,70", "1,1,3"
    TRUNK_TARGETS = [10000, 30000, 50000]
    TIMING_RUNS = 3
    SAMPLES = 20000
    # per structure of the trunk: voxel surfaces of up to 10^6 triangles
    TRUNK_SAMPLES = 5000

runs = []  # every timed run: name, wall s, peak RSS MiB


def log(msg):
    print("[bench %6.1fs] %s" % (time.time() - T0, msg), file=sys.stderr, flush=True)


class Timeout(Exception):
    """One run killed after its time limit."""


class Budget(Exception):
    """The time budget of a search is spent."""


def timed(name, args, timeout=None):
    """Runs args under /usr/bin/time; returns (stdout, wall s, RSS MiB).
    A run longer than timeout seconds is killed (its process group) and
    raises Timeout."""
    tf = os.path.join(WORK, "time.txt")
    cmd = ["/usr/bin/time", "-f", "%e %M", "-o", tf] + args
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        so, se = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, 9)
        p.communicate()
        runs.append({"name": name + " (killed after %d s)" % timeout, "wall_s": timeout,
                     "rss_mib": float("nan"), "command": " ".join(args)})
        raise Timeout(name)
    if p.returncode != 0:
        raise RuntimeError("%s failed (%d): %s" % (" ".join(args), p.returncode, se[-2000:]))
    wall, rss = open(tf).read().split()[-2:]
    wall, rss = float(wall), int(rss) / 1024
    runs.append({"name": name, "wall_s": wall, "rss_mib": rss, "command": " ".join(args)})
    return so, wall, rss


def phantom_sphere(n):
    path = os.path.join(WORK, "sphere%d.nii.gz" % n)
    if not os.path.exists(path):
        timed("phantom sphere n=%d" % n, [VOXTET, "phantom", "sphere", "-o", path, "--n", str(n)])
    return path


def phantom_trunk():
    img, lab = os.path.join(WORK, "trunk.nii.gz"), os.path.join(WORK, "trunk_labels.nii.gz")
    if not os.path.exists(img):
        timed("phantom trunk %s" % TRUNK_DIMS, [VOXTET, "phantom", "trunk", "-o", img, "--dims",
                                                TRUNK_DIMS, "--spacing", TRUNK_SPACING,
                                                "--labels", lab])
    return img, lab


mesh_cache = {}


def mesh(vol, tag, telm, iso=False, extra=(), timeout=None, target=None):
    """voxtet mesh at a TELM, or with target set at that many tets
    (--target-tets); returns (stats dict, wall, rss, path).  Cached."""
    key = (vol, telm, iso, tuple(extra), target)
    if key in mesh_cache:
        return mesh_cache[key]
    size = "n%d" % target if target else "telm%g" % telm
    name = "%s_%s%s%s" % (tag, size, "_iso" if iso else "", "".join(extra).replace("-", "_"))
    out = os.path.join(WORK, name + ".vtu")
    args = [VOXTET, "mesh", vol, "-o", out, "--json", "--quiet"]
    args += ["--target-tets", str(target)] if target else ["--telm", str(telm)]
    args += ["--iso"] if iso else []
    args += list(extra)
    log("mesh %s" % name)
    so, wall, rss = timed("mesh " + name, args, timeout)
    st = json.loads(so)
    json.dump(st, open(os.path.join(RAW, name + ".mesh.json"), "w"), indent=1)
    mesh_cache[key] = (st, wall, rss, out)
    return mesh_cache[key]


def evaluate(path, ref_args, name, samples=None):
    so, wall, rss = timed("eval " + name, [VOXTET, "eval", path] + ref_args +
                          ["--samples", str(samples or SAMPLES), "--json"])
    d = json.loads(so)
    json.dump(d, open(os.path.join(RAW, name + ".eval.json"), "w"), indent=1)
    return d


def write_csv(fname, rows, keys):
    with open(os.path.join(OUT, fname), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def fmt(x, f="%.4g"):
    if x is None:
        return "-"
    if isinstance(x, int):
        return str(x)
    return f % x


def table(head, rows):
    s = "| " + " | ".join(head) + " |\n|" + "|".join("---" for _ in head) + "|\n"
    for r in rows:
        s += "| " + " | ".join(fmt(v) if not isinstance(v, str) else v for v in r) + " |\n"
    return s


def in_band(el):
    """Share of edges in the band (the key was renamed once)."""
    v = el.get("share_in_band", el.get("in_band"))
    return float(v) if v is not None else None


def hd(d, side, what):
    h = d.get("hausdorff")
    return h[side][what] if h else None


report = []  # markdown sections
console = []  # the same tables for stdout


def section(title, text):
    report.append("## %s\n\n%s\n" % (title, text))
    console.append("== %s\n%s" % (title, text))


# ------------------------------------------------------------ dual mesh
def dual_inside(n):
    """Volume of the dual mesh's tets (vertices at the voxel centres, 6 Kuhn
    tets per cell, as vt_mesh_grid) with four vertices in the ball: counted
    with numpy from the phantom's index-space test (tests/core/eval_test.c
    checks the C code against the same count)."""
    import numpy as np
    i = np.arange(n)
    q = (2 * i - (n - 1)) ** 2
    r = (n - 1) * 2 / 3  # radius 1 of the edge 3 in doubled index units
    b = (q[:, None, None] + q[None, :, None] + q[None, None, :]) <= r * r + 1e-9
    perms = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    count = 0
    for pm in perms:
        c = [0, 0, 0]
        acc = None
        for s in range(4):
            if s:
                c[pm[s - 1]] = 1
            sl = b[c[0]:n - 1 + c[0], c[1]:n - 1 + c[1], c[2]:n - 1 + c[2]]
            acc = sl.copy() if acc is None else acc & sl
        count += int(acc.sum())
    h = 3 / (n - 1)
    return count * h ** 3 / 6


sph = phantom_sphere(SPHERE_N)
DUAL_IN = dual_inside(SPHERE_N)
log("dual mesh inside volume %.5f" % DUAL_IN)

# BENCH_SECTIONS=fig4,trunk (say) runs only those sections (timing needs
# trunk); every section by default.
SECTIONS = os.environ.get("BENCH_SECTIONS", "fig6,fig4,fig7,trunk,timing,metric").split(",")
fig6, fig4, fig7, trunk_rows, timing = [], [], [], [], []

# ------------------------------------------------------------ Figure 6
if "fig6" in SECTIONS:
    fig6 = []
    for t in FIG6_TELM:
        st, wall, rss, _ = mesh(sph, "sphere%d" % SPHERE_N, t)
        el = st["edge_length"]
        pv, pt = PAPER_FIG6.get(t, (None, None))
        fig6.append({"telm": t, "vertices": st["vertices"], "tets": st["tets"],
                     "len_mean": el["mean"], "len_std": el["std"], "len_min": el["min"],
                     "len_max": el["max"], "in_band": in_band(el),
                     "nonconf_mean": st["nonconformity"]["mean"],
                     "nonconf_max": st["nonconformity"]["max"],
                     "quality_min": st["quality"]["min"], "wall_s": wall, "rss_mib": rss,
                     "paper_vertices": pv, "paper_tets": pt,
                     "vertices_ratio": st["vertices"] / pv if pv else None,
                     "tets_ratio": st["tets"] / pt if pt else None})
    write_csv("fig6.csv", fig6, list(fig6[0].keys()))
    section("Figure 6: TELM on the %d^3 sphere (anisotropic)" % SPHERE_N,
            table(["TELM", "vertices", "paper", "ratio", "tets", "paper", "ratio", "len mean",
                   "len std", "len min", "len max", "in band", "nonconf mean", "wall s",
                   "RSS MiB"],
                  [[r["telm"], r["vertices"], r["paper_vertices"], r["vertices_ratio"], r["tets"],
                    r["paper_tets"], r["tets_ratio"], r["len_mean"], r["len_std"], r["len_min"],
                    r["len_max"], r["in_band"], r["nonconf_mean"], r["wall_s"], r["rss_mib"]]
                   for r in fig6]) +
            "\nEdge lengths are in the metric (target 1); \"in band\" is the share of "
            "edges in the adaptation's band.  The paper's counts are for its 100^3 "
            "sphere%s.\n" % ("" if SPHERE_N == 100 else " (this quick run uses %d^3)" % SPHERE_N))

# ------------------------------------------------------------ Figure 4
if "fig4" in SECTIONS:
    fig4 = []
    FIG4_MODES = ("aniso", "iso", "staged", "staged2", "staged2h")
    FIG4_EXTRA = {
        "aniso": lambda t: (),
        "iso": lambda t: (),
        "staged": lambda t: ("--stages", "%g,%g" % (STAGED_FIRST, t), "--metric-source", "mesh"),
        "staged2": lambda t: ("--stages", "%g,%g" % (STAGED2_FIRST, t), "--metric-source", "mesh",
                              "--hessian-rings", "2"),
        "staged2h": lambda t: FIG4_EXTRA["staged2"](t) + ("--hmax", "1.5", "--coarse-spacing", "0.5"),
    }
    for mode, sweep in zip(FIG4_MODES, (BUDGETS, BUDGETS, STAGED_SWEEP, STAGED2_SWEEP,
                                          STAGED2H_SWEEP)):
        for t in sweep:
            iso = mode == "iso"
            budget = mode in ("aniso", "iso")
            if budget:
                st, wall, rss, path = mesh(sph, "sphere%d" % SPHERE_N, None, iso, (), target=t)
                name = "sphere%d_n%d%s" % (SPHERE_N, t, "" if mode == "aniso" else "_" + mode)
            else:
                st, wall, rss, path = mesh(sph, "sphere%d" % SPHERE_N, t, iso, FIG4_EXTRA[mode](t))
                name = "sphere%d_telm%g_%s" % (SPHERE_N, t, mode)
            d = evaluate(path, ["--sphere", SPHERE], name)
            ins = d["inside"]
            fig4.append({"mode": mode, "telm": round(st.get("telm", t), 3),
                         "target": t if budget else None, "tets": st["tets"],
                         "vertices": st["vertices"], "inside_volume": ins["volume"],
                         "inside_over_dual": ins["volume"] / DUAL_IN,
                         "inside_over_paper_dual": ins["volume"] / PAPER_DUAL_INSIDE,
                         "inside_over_sphere": ins["ratio"],
                         "threshold_over_sphere": d["threshold"]["ratio"],
                         "r2m_mean_ratio": hd(d, "ref_to_mesh", "mean_ratio"),
                         "r2m_max_ratio": hd(d, "ref_to_mesh", "max_ratio"),
                         "sym_mean_ratio": hd(d, "symmetric", "mean_ratio"),
                         "sym_max_ratio": hd(d, "symmetric", "max_ratio"),
                         "wall_s": wall, "rss_mib": rss})
    fig4.sort(key=lambda r: (r["mode"], r["tets"]))
    write_csv("fig4.csv", fig4, list(fig4[0].keys()))
    for mode in FIG4_MODES:
        write_csv("fig4_%s.csv" % mode, [r for r in fig4 if r["mode"] == mode], list(fig4[0].keys()))
    def fewest_at(share):
        """Per mode, the run with the fewest tets holding share of 3.97."""
        out = []
        for mode in FIG4_MODES:
            ok = [r for r in fig4 if r["mode"] == mode and r["inside_over_paper_dual"] >= share]
            if ok:
                r = min(ok, key=lambda r: r["tets"])
                out.append("%s %d tets (TELM %g, %.1f%%)" % (mode, r["tets"], r["telm"],
                                                          100 * r["inside_over_paper_dual"]))
            else:
                out.append("%s none" % mode)
        return ", ".join(out)


    section("Figure 4a/4b: inside-sphere volume and Hausdorff against the element count",
            "Dual mesh (%d^3, Kuhn split): %.4f inside the sphere (the paper: %.2f; "
            "exact sphere %.4f).\n\n" % (SPHERE_N, DUAL_IN, PAPER_DUAL_INSIDE, SPHERE_VOL) +
            table(["mode", "target", "TELM", "tets", "inside vol", "/ dual", "/ 3.97", "/ sphere",
                   "H r->m mean/diag", "H r->m max/diag", "H sym mean/diag", "H sym max/diag",
                   "wall s"],
                  [[r["mode"], r["target"] or "-", r["telm"], r["tets"], r["inside_volume"],
                    r["inside_over_dual"],
                    r["inside_over_paper_dual"], r["inside_over_sphere"], r["r2m_mean_ratio"],
                    r["r2m_max_ratio"], r["sym_mean_ratio"], r["sym_max_ratio"], r["wall_s"]]
                   for r in fig4]) +
            "\nModes: aniso and iso: the defaults with `target_tets` alone (the count "
            "asked is `target`; TELM the one solved); staged: stages %g,TELM "
            "with `metric_source: mesh` (the paper's way: later meshes derived from a "
            "finer one, the metric fitted on its vertices); staged2: stages %g,TELM, the "
            "same with `hessian_rings: 2`; staged2h: staged2 with `hmax: 1.5` and "
            "`coarse_spacing: 0.5`; TELM is the last stage's.  "
            "The paper's anchors: 97%% of 3.97 with 10,000 elements (anisotropic, TELM 5); "
            "the isotropic method needs over 150,000 elements for 95%%.  Hausdorff "
            "distances are divided by the diagonal of the sphere's bounding box "
            "(2 sqrt 3); r->m: %d points of a Fibonacci lattice on the sphere to the "
            "boundary of the tets fully inside it; sym: both directions.\n\n"
            "Fewest tets holding 97%% of 3.97: %s.\n\n"
            "![Figure 4a](fig4a.png)\n\n![Figure 4b](fig4b.png)\n"
            % (STAGED_FIRST, STAGED2_FIRST, SAMPLES, fewest_at(0.97)))

# ------------------------------------------------------------ Figure 7
if "fig7" in SECTIONS:
    fig7 = []
    for n in FIG7_N:
        vol = phantom_sphere(n)
        st, wall, rss, path = mesh(vol, "sphere%d" % n, 5)
        d = evaluate(path, ["--sphere", SPHERE], "fig7_sphere%d" % n)
        fig7.append({"n": n, "vertices": st["vertices"], "tets": st["tets"],
                     "inside_volume": d["inside"]["volume"],
                     "inside_over_sphere": d["inside"]["ratio"],
                     "inside_over_dual100": d["inside"]["volume"] / DUAL_IN,
                     "r2m_mean_ratio": hd(d, "ref_to_mesh", "mean_ratio"),
                     "r2m_max_ratio": hd(d, "ref_to_mesh", "max_ratio"),
                     "sym_max_ratio": hd(d, "symmetric", "max_ratio"),
                     "len_mean": st["edge_length"]["mean"], "in_band": in_band(st["edge_length"]),
                     "wall_s": wall, "rss_mib": rss})
    write_csv("fig7.csv", fig7, list(fig7[0].keys()))
    section("Figure 7: initial precision of the metric (sphere resampled), TELM 5",
            table(["n^3", "vertices", "tets", "inside vol", "/ sphere", "/ dual %d" % SPHERE_N,
                   "H r->m mean/diag", "H r->m max/diag", "H sym max/diag", "len mean",
                   "in band", "wall s", "RSS MiB"],
                  [[r["n"], r["vertices"], r["tets"], r["inside_volume"], r["inside_over_sphere"],
                    r["inside_over_dual100"], r["r2m_mean_ratio"], r["r2m_max_ratio"],
                    r["sym_max_ratio"], r["len_mean"], r["in_band"], r["wall_s"], r["rss_mib"]]
                   for r in fig7]) +
            "\nTELM is in voxels, so a coarser volume asks for longer edges in mm.\n")

# ------------------------------------------------------------ trunk, Tables II-IV
# The comparison is at matched counts: `target_tets` first (it promises 10%),
# then, while the nearest mesh is more than MATCH_TOL off, up to MATCH_TRIES
# runs with `--telm`, each at the TELM that a secant of log count against log
# TELM through the two tries nearest the target gives (its slope bounded to
# [-8, -1.5]; -3, a count going as TELM^-3, while there is one try).  The try
# nearest the target is compared, whatever its count, and that count is
# printed.
MATCH_TOL, MATCH_TRIES = 0.05, 4


def matched_mesh(img, target, iso):
    """(stats, wall, rss, path) of the trunk mesh nearest target tets, and the
    number of TELM runs it took after target_tets."""
    st, wall, rss, path = mesh(img, "trunk", None, iso, (), target=target)
    tries = [(st["telm"], st["tets"], (st, wall, rss, path))]

    def off(tr):
        return abs(math.log(tr[1] / target))

    for k in range(MATCH_TRIES):
        near = sorted(tries, key=off)
        if abs(near[0][1] / target - 1) <= MATCH_TOL:
            break
        slope = -3.0
        if len(near) > 1 and near[0][0] != near[1][0] and near[0][1] != near[1][1]:
            slope = math.log(near[0][1] / near[1][1]) / math.log(near[0][0] / near[1][0])
            slope = -3.0 if slope >= 0 else min(max(slope, -8.0), -1.5)
        telm = near[0][0] * math.exp(math.log(target / near[0][1]) / slope)
        r = mesh(img, "trunk_match%d" % (k + 1), telm, iso)
        tries.append((telm, r[0]["tets"], r))
    return min(tries, key=off)[2], len(tries) - 1


if "trunk" in SECTIONS:
    img, lab = phantom_trunk()
    LABELS = [1, 2, 3, 4, 5, 6]
    NAMES = {1: "skin", 2: "fat", 3: "muscle", 4: "organ", 5: "left breast", 6: "right breast"}


    trunk_rows, wins, comps = [], {"aniso": 0, "iso": 0, "tie": 0}, 0
    hwins, hcomps, off_count = {"aniso": 0, "iso": 0, "tie": 0}, 0, []
    runs_taken = {}
    for target in TRUNK_TARGETS:
        chosen = {}
        for iso in (False, True):
            mode = "iso" if iso else "aniso"
            (st, wall, rss, path), extra_runs = matched_mesh(img, target, iso)
            runs_taken[(target, mode)] = extra_runs
            chosen[mode] = (st["telm"], (), st, wall, rss, path)
            if abs(st["tets"] / target - 1) > MATCH_TOL:
                off_count.append("%s %d: %d tets" % (mode, target, st["tets"]))
        per = {}
        for mode, (telm, extra, st, wall, rss, path) in chosen.items():
            for L in LABELS:
                name = "trunk%d_%s_label%d" % (target, mode, L)
                d = evaluate(path, ["--mask", lab, "--label", str(L)], name, TRUNK_SAMPLES)
                per[(mode, L)] = d
        for L in LABELS:
            row = {"target": target, "label": L, "structure": NAMES[L]}
            for mode in ("aniso", "iso"):
                telm, extra, st, wall, rss, path = chosen[mode]
                d = per[(mode, L)]
                row[mode + "_telm"] = telm
                row[mode + "_hmax"] = extra[1] if extra else "auto"
                row[mode + "_tets"] = st["tets"]
                row[mode + "_telm_runs"] = runs_taken[(target, mode)]
                row[mode + "_ratio"] = d["inside"]["ratio"]
                row[mode + "_hmean"] = hd(d, "symmetric", "mean_ratio")
                row[mode + "_hmax_ratio"] = hd(d, "symmetric", "max_ratio")
            marks = {}
            for key, better in (("ratio", lambda a, i: abs(1 - a) < abs(1 - i)),
                                ("hmean", lambda a, i: a < i), ("hmax_ratio", lambda a, i: a < i)):
                a, i = row["aniso_" + key], row["iso_" + key]
                if a is None or i is None:
                    w = "iso" if a is None and i is not None else "aniso" if i is None and a is not None else "tie"
                elif a == i:
                    w = "tie"
                else:
                    w = "aniso" if better(a, i) else "iso"
                marks[key] = w
                wins[w] += 1
                comps += 1
                if key != "ratio":
                    hwins[w] += 1
                    hcomps += 1
                row[key + "_winner"] = w
            trunk_rows.append(row)
    keys = list(trunk_rows[0].keys())
    write_csv("trunk.csv", trunk_rows, keys)


    def found(k):
        return "target_tets" if k == 0 else "target_tets, then %d TELM run%s" % (
            k, "" if k == 1 else "s")


    def cell(row, mode, key, f="%.4g"):
        v = row[mode + "_" + key]
        s = fmt(v, f)
        return "**%s**" % s if row[key + "_winner"] == mode else s


    txt = ""
    for target in TRUNK_TARGETS:
        rs = [r for r in trunk_rows if r["target"] == target]
        r0 = rs[0]
        txt += ("### %d elements: anisotropic %d tets (TELM %.6g, hmax %s, %s), isotropic %d "
                "tets (TELM %.6g, hmax %s, %s)\n\n" % (
                    target, r0["aniso_tets"], r0["aniso_telm"], r0["aniso_hmax"],
                    found(r0["aniso_telm_runs"]), r0["iso_tets"], r0["iso_telm"],
                    r0["iso_hmax"], found(r0["iso_telm_runs"])))
        txt += table(["structure", "vol ratio aniso", "vol ratio iso", "H mean aniso",
                      "H mean iso", "H max aniso", "H max iso"],
                     [[r["structure"], cell(r, "aniso", "ratio"), cell(r, "iso", "ratio"),
                       cell(r, "aniso", "hmean"), cell(r, "iso", "hmean"),
                       cell(r, "aniso", "hmax_ratio"), cell(r, "iso", "hmax_ratio")] for r in rs])
        txt += "\n"
    txt += ("Comparisons won: anisotropic %d of %d (%.0f%%), isotropic %d (%.0f%%), ties %d.  "
            "Bold marks the winner of each comparison (volume ratio: closer to 1; Hausdorff: "
            "smaller).  Volume ratio: tets with four vertices inside the structure's labels "
            "over the label's voxel volume; H: symmetric Hausdorff between the boundary of "
            "those tets and the label's voxel surface, divided by the diagonal of the label's "
            "bounding box, %d samples per side; -: no tet lies fully inside the structure (an empty region loses "
            "the comparison).  Phantom %s voxels at %s mm; both modes with the defaults, "
            "at the count of `target_tets` or, where it lands more than 5%% off, of up to "
            "%d runs at TELMs from a secant (the nearest try is compared), the count "
            "printed next to each table.\n\n"
            "Volume-ratio comparisons won by the anisotropic mode: %d of %d (target 90%%: %s); "
            "Hausdorff comparisons: %d of %d (target: the majority, %s).  Counts off their "
            "target by more than 5%%: %s.\n"
            % (wins["aniso"], comps, 100 * wins["aniso"] / comps, wins["iso"],
               100 * wins["iso"] / comps, wins["tie"], TRUNK_SAMPLES, TRUNK_DIMS, TRUNK_SPACING,
               MATCH_TRIES,
               wins["aniso"] - hwins["aniso"], comps - hcomps,
               "ok" if wins["aniso"] - hwins["aniso"] >= 0.9 * (comps - hcomps) else "MISSED",
               hwins["aniso"], hcomps, "ok" if 2 * hwins["aniso"] > hcomps else "MISSED",
               ", ".join(off_count) or "none"))
    section("Tables II-IV analogue: trunk phantom, anisotropic against isotropic", txt)

# ------------------------------------------------------------ mesh timing (issue 3)
if "timing" in SECTIONS:
    timing = []
    big_trunk = max(TRUNK_TARGETS)
    tr_aniso = [r for r in trunk_rows if r["target"] == big_trunk][0]
    # the quick run times the smallest sphere: the dual start is slow under
    # the sanitizers
    tn = min(FIG7_N) if QUICK else SPHERE_N
    tsph = phantom_sphere(tn)
    cases = [("sphere %d^3 TELM 5 coarse" % tn, tsph, 5, ("--initial", "coarse")),
             ("sphere %d^3 TELM 5 dual" % tn, tsph, 5, ("--initial", "dual"))]
    trunk_extra = ("--hmax", tr_aniso["aniso_hmax"]) if tr_aniso["aniso_hmax"] != "auto" else ()
    trunk_label = "trunk %s TELM %.3g (%d tets target)" % (TRUNK_DIMS, tr_aniso["aniso_telm"], big_trunk)
    cases.append((trunk_label, img, tr_aniso["aniso_telm"], trunk_extra))
    # both cores (the output is the same for any thread count)
    cases.append(("sphere %d^3 TELM 5 coarse, 2 threads" % tn, tsph, 5,
                  ("--initial", "coarse", "--threads", "2")))
    cases.append(("sphere %d^3 TELM 5 dual, 2 threads" % tn, tsph, 5,
                  ("--initial", "dual", "--threads", "2")))
    cases.append((trunk_label + ", 2 threads", img, tr_aniso["aniso_telm"],
                  trunk_extra + ("--threads", "2")))
    for label, vol, telm, extra in cases:
        walls, rsss, tets = [], [], []
        for k in range(TIMING_RUNS):
            out = os.path.join(WORK, "timing.vtu")
            log("timing %s run %d" % (label, k + 1))
            so, wall, rss = timed("timing " + label, [VOXTET, "mesh", vol, "-o", out, "--telm",
                                                      str(telm), "--json", "--quiet"] + list(extra))
            walls.append(wall)
            rsss.append(rss)
            tets.append(json.loads(so)["tets"])
        timing.append({"case": label, "runs": TIMING_RUNS, "median_wall_s": statistics.median(walls),
                       "min_wall_s": min(walls), "max_wall_s": max(walls),
                       "median_rss_mib": statistics.median(rsss), "tets": statistics.median(tets)})
    write_csv("timing.csv", timing, list(timing[0].keys()))
    section("Mesh timing (issue 3): `voxtet mesh`, median of %d runs" % TIMING_RUNS,
            table(["case", "tets", "median wall s", "min", "max", "median peak RSS MiB"],
                  [[r["case"], r["tets"], r["median_wall_s"], r["min_wall_s"], r["max_wall_s"],
                    r["median_rss_mib"]] for r in timing]))

# ------------------------------------------------------------ metric field bench
if "metric" in SECTIONS:
    mb = os.path.join(BUILD, "tests", "bench", "metric_bench")
    if QUICK:
        section("Metric field benchmark", "Skipped in --quick (run `make bench`).\n")
    elif os.access(mb, os.X_OK):
        log("metric_bench")
        so, wall, rss = timed("metric_bench", [mb])
        open(os.path.join(OUT, "metric_bench.txt"), "w").write(so)
        section("Metric field benchmark (tests/bench/metric_bench)", "```\n" + so.rstrip() + "\n```\n")
    else:
        section("Metric field benchmark", "%s not built.\n" % mb)

# ------------------------------------------------------------ plots, runs, report
plots = []
if shutil.which("gnuplot"):
    for gp in ("fig4a", "fig4b"):
        p = subprocess.run(["gnuplot", "-e", "outdir='%s'" % OUT, os.path.join(HERE, gp + ".gp")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if p.returncode == 0 and os.path.exists(os.path.join(OUT, gp + ".png")):
            plots.append(gp + ".png")
        else:
            log("gnuplot %s failed: %s" % (gp, p.stderr[-500:]))
else:
    log("gnuplot not found: no plots (deploy/deps.sh installs gnuplot-nox)")

write_csv("runs.csv", runs, ["name", "wall_s", "rss_mib", "command"])
section("Every run: wall time and peak memory (/usr/bin/time)",
        table(["run", "wall s", "peak RSS MiB"], [[r["name"], r["wall_s"], r["rss_mib"]] for r in runs]))

git = subprocess.run(["git", "-C", HERE, "rev-parse", "--short", "HEAD"], stdout=subprocess.PIPE,
                     stderr=subprocess.DEVNULL, text=True).stdout.strip()
head = ("# voxtet benchmark report%s\n\nGenerated by `tests/bench/run.sh %s%s` at %s, "
        "commit %s, on %d CPU(s); total %.0f s.  Raw numbers: the CSV files beside this "
        "report, and raw/*.json (mesh statistics and eval output of each run).%s\n\n"
        % (" (quick)" if QUICK else "", BUILD, " --quick" if QUICK else "",
           time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), git or "?",
           os.cpu_count() or 1, time.time() - T0,
           "" if plots else "  No plots: gnuplot missing or failed."))
open(os.path.join(OUT, "report.md"), "w").write(head + "\n".join(report))
json.dump({"fig6": fig6, "fig4": fig4, "fig7": fig7, "trunk": trunk_rows, "timing": timing,
           "dual_inside": DUAL_IN, "runs": runs}, open(os.path.join(OUT, "bench.json"), "w"),
          indent=1)
print("\n".join(console))
print("report: %s (%.0f s)" % (os.path.join(OUT, "report.md"), time.time() - T0))
