"""Element shape against the metric (issue 16): voxtet next to Mmg on the
same inputs, with the targets, as a table.

    shape.py BUILD OUT [--mmg MMG3D] [--runs 3] [--quick]

- Sphere 100^3 at TELM 5, from the coarse start and from the dual grid, on
  2 threads: tets, in-band share, non-conformity mean and median, worst
  quality, wall time and peak RSS (medians of RUNS runs), and the volume
  of the tets fully inside the sphere over the dual mesh's 3.97.
- Mmg on the same metric: `voxtet metric` writes the dual grid and its
  .sol, mmg3d adapts it with gradation off (one run; when --mmg is given).
- The UGAWG cases through ugawg.py (5 passes each, Mmg side by side when
  --mmg is given, else its recorded figures); not with --quick, whose
  small sphere is the smoke run of make test.

Every mesh, voxtet's and Mmg's, is judged by the same measure: `voxtet
stats MESH --volume sphere.nii.gz --telm 5`, edge lengths integrated
against the image metric (the trilinear background of DESIGN.md section
1), quality and non-conformity with the mean of the vertex metrics.  For
UGAWG the analytic metric is the judge (ugawg.py).  Nothing is adjusted;
a missed target prints MISSED.
"""
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import ugawg  # noqa: E402

DUAL_INSIDE = 3.97
SPHERE = "1.5,1.5,1.5,1"

# Issue 16's figures for Mmg 5.8 fed voxtet's exported metric of the 100^3
# sphere at TELM 5 (the dual grid and its .sol, gradation off), measured on
# this machine class when the issue was filed.
MMG_SPHERE_RECORDED = {"nt": 25900, "in_band": 0.731, "nc_mean": 11.9, "nc_median": 3.37,
                       "q_min": 0.076, "wall": 57.5}


# The metric of the comparison: Table I's settings (the one-ring Hessian
# fit, a far field of a sixth of the box, 0.5 mm), fixed so that the
# figures stay comparable whatever the defaults (issue 17 moved them).
METRIC = ["--telm", "5", "--hessian-rings", "1", "--hmax", "0.5"]


def timed(args, cwd):
    """Runs args; returns (wall s, peak RSS MiB)."""
    out = subprocess.run(["/usr/bin/time", "-f", "%e %M"] + args, cwd=cwd, check=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall, rss = out.stderr.strip().splitlines()[-1].split()
    return float(wall), float(rss) / 1024


def stats(vt, mesh, vol, cwd):
    out = subprocess.run([vt, "stats", mesh, "--volume", vol] + METRIC, cwd=cwd,
                         check=True, capture_output=True, text=True)
    s = json.loads(out.stdout)
    return {"nt": s["tets"], "nv": s["vertices"], "in_band": s["edge_length"]["in_band"],
            "nc_mean": s["nonconformity"]["mean"],
            "nc_median": s["nonconformity"]["median"], "q_min": s["quality"]["min"]}


def inside(vt, mesh, cwd):
    out = subprocess.run([vt, "eval", mesh, "--sphere", SPHERE], cwd=cwd, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout)["inside"]["volume"]


def sphere_case(vt, work, initial, runs):
    walls, rss = [], []
    mesh = os.path.join(work, "sphere-%s.vtu" % initial)
    for _ in range(runs):
        w, r = timed([vt, "mesh", "sphere.nii.gz", "-o", mesh] + METRIC +
                     ["--initial", initial, "--threads", "2", "--quiet"], work)
        walls.append(w)
        rss.append(r)
    row = stats(vt, mesh, "sphere.nii.gz", work)
    row.update(wall=statistics.median(walls), walls=walls, rss=statistics.median(rss))
    row["inside"] = inside(vt, mesh, work)
    return row


def mmg_sphere(vt, mmg, work):
    subprocess.run([vt, "metric", "sphere.nii.gz", "-o", "dual.mesh"] + METRIC,
                   cwd=work, check=True, stdout=subprocess.DEVNULL)
    w, r = timed([mmg, "-in", "dual.mesh", "-sol", "dual.sol", "-out", "mmg.mesh",
                  "-hgrad", "-1", "-v", "-1"], work)
    row = stats(vt, "mmg.mesh", "sphere.nii.gz", work)
    row.update(wall=w, rss=r)
    return row


def mark(ok):
    return "met" if ok else "MISSED"


def sphere_table(rows, mmg_row):
    coarse, dual = rows["coarse"], rows["dual"]
    m = mmg_row or MMG_SPHERE_RECORDED
    lines = ["| case | tets | in band | nc mean | nc median | worst q | wall s (median) "
             "| peak RSS MiB | inside / 3.97 | targets |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    tc = [("band >= 85%", coarse["in_band"] >= 0.85), ("nc mean <= 8", coarse["nc_mean"] <= 8),
          ("nc median <= 3", coarse["nc_median"] <= 3), ("q >= 0.2", coarse["q_min"] >= 0.2),
          ("<= 2 s", coarse["wall"] <= 2.0),
          (">= 98% inside", coarse["inside"] / DUAL_INSIDE >= 0.98)]
    td = [("band >= 80%", dual["in_band"] >= 0.80), ("nc mean <= 10", dual["nc_mean"] <= 10),
          ("q >= 0.15", dual["q_min"] >= 0.15), ("<= 15 s", dual["wall"] <= 15.0),
          ("RSS < 1.5 GB", dual["rss"] < 1536)]
    for name, r, t in (("voxtet, coarse start", coarse, tc), ("voxtet, dual start", dual, td)):
        lines.append("| %s | %d | %.1f%% | %.2f | %.2f | %.3f | %.2f | %.0f | %.1f%% | %s |" % (
            name, r["nt"], 100 * r["in_band"], r["nc_mean"], r["nc_median"], r["q_min"],
            r["wall"], r["rss"], 100 * r["inside"] / DUAL_INSIDE,
            ", ".join("%s %s" % (k, mark(ok)) for k, ok in t)))
    lines.append("| Mmg 5.8, dual grid + .sol%s | %d | %.1f%% | %.2f | %.2f | %.3f | %.1f | %s | - "
                 "| - |" % ("" if mmg_row else " (recorded)", m["nt"], 100 * m["in_band"],
                            m["nc_mean"], m["nc_median"], m["q_min"], m["wall"],
                            "%.0f" % m["rss"] if "rss" in m else "-"))
    return "\n".join(lines)


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    build, out = argv[0], argv[1]
    opts = {"--mmg": None, "--runs": "3"}
    rest, quick = argv[2:], False
    while rest:
        if rest[0] == "--quick":
            quick, rest = True, rest[1:]
        elif rest[0] in opts and len(rest) > 1:
            opts[rest[0]], rest = rest[1], rest[2:]
        else:
            print("shape.py: unknown option %s" % rest[0], file=sys.stderr)
            return 2
    vt = os.path.abspath(os.path.join(build, "voxtet"))
    mmg = opts["--mmg"] and os.path.abspath(opts["--mmg"])
    runs = int(opts["--runs"])
    work = os.path.join(out, "work", "shape")
    os.makedirs(work, exist_ok=True)
    n = "40" if quick else "100"
    subprocess.run([vt, "phantom", "sphere", "-o", "sphere.nii.gz", "--n", n], cwd=work,
                   check=True, stdout=subprocess.DEVNULL)
    rows = {ini: sphere_case(vt, work, ini, 1 if quick else runs)
            for ini in ("coarse", "dual")}
    mmg_row = mmg_sphere(vt, mmg, work) if mmg else None
    text = ["## Shape against the metric (issue 16)", "",
            "Sphere %s^3, TELM 5, 2 threads, release build; every mesh judged by `voxtet "
            "stats MESH --volume sphere.nii.gz --telm 5`; inside: `voxtet eval MESH "
            "--sphere %s` over the dual mesh's 3.97." % (n, SPHERE), "",
            sphere_table(rows, mmg_row), ""]
    ug_rows = []
    if quick:
        text += ["UGAWG: not run with --quick (`make bench` runs it).", ""]
    else:
        ug_rows = ugawg.run_all(build, os.path.join(out, "work", "ugawg"), mmg, 5, runs, 2,
                                os.path.join(HERE, "..", "..", "..", "shared", "data",
                                             "ugawg"))
        text += ["UGAWG, judged against the analytic metric (tests/bench/ugawg.py):", "",
                 ugawg.report(ug_rows, mmg is not None, 2, 5), ""]
    body = "\n".join(text)
    with open(os.path.join(out, "shape.md"), "w") as f:
        f.write(body + "\n")
    with open(os.path.join(out, "shape.json"), "w") as f:
        json.dump({"sphere": rows, "mmg_sphere": mmg_row, "ugawg": ug_rows}, f, indent=1)
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
