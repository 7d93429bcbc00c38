"""The UGAWG anisotropic benchmark cases (cube-linear, cube-polar-1,
cube-polar-2) run through voxtet and, when given, through Mmg, and every
result judged by one evaluator against the analytic metric.

    ugawg.py metric CASE IN.mesh OUT.sol      # the helper: metric at the vertices
    ugawg.py eval CASE IN.mesh                # measures of one mesh, as JSON
    ugawg.py run BUILD OUT [--mmg MMG3D] [--passes 5] [--runs 3] [--threads 2]
                 [--cases linear,polar-1,polar-2]

The metrics are those of the Unstructured Grid Adaptation Working Group
(Ibanez et al., AIAA 2017; NASA refine's definitions), on the unit cube with
h0 = 0.001 and M = R diag(h1^-2, h2^-2, h3^-2) R^T:
- linear: h_x = h_y = 0.1, h_z = h0 + 2 (0.1 - h0) |z - 0.5|, R = I;
- polar-1: r = sqrt(x^2 + y^2), t = atan2(y, x); h_r = h0 + 2 (0.1 - h0)
  |r - 0.5|, h_t = h_z = 0.1, R's columns (cos t, sin t, 0), (-sin t, cos t,
  0), (0, 0, 1);
- polar-2: as polar-1 with d0 = min(10 |r - 0.5|, 1) and h_t = 0.1 d0 +
  0.025 (1 - d0).

A run starts from the working group's coarse cube (shared/data/ugawg) and
makes PASSES passes: the metric is evaluated at the current mesh's vertices,
written as a Medit .sol, and the mesh is adapted to it (voxtet adapt, or
mmg3d with gradation off), the result being the next pass's input.

The evaluator is the same for every remesher and knows nothing of either:
- edge lengths integrated along each edge against the analytic metric
  (composite two-point Gauss over 16 pieces, so a thin band of small h
  between the ends is seen), in band when within [1/sqrt2, sqrt2];
- the mean-ratio quality 12 (3 V_M)^(2/3) / sum of squared metric edge
  lengths, M the mean of the four vertex metrics (DESIGN.md section 3);
- the non-conformity of the paper's Eq. 9 with the same mean metric.
"""
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time

import numpy as np

H0 = 0.001
CASES = ("linear", "polar-1", "polar-2")


def metric_at(case, p):
    """The 3x3 metrics (n x 3 x 3) of CASE at the points p (n x 3)."""
    p = np.asarray(p, dtype=float)
    n = len(p)
    if case == "linear":
        hz = H0 + 2 * (0.1 - H0) * np.abs(p[:, 2] - 0.5)
        m = np.zeros((n, 3, 3))
        m[:, 0, 0] = 1 / 0.01
        m[:, 1, 1] = 1 / 0.01
        m[:, 2, 2] = 1 / hz**2
        return m
    r = np.hypot(p[:, 0], p[:, 1])
    t = np.arctan2(p[:, 1], p[:, 0])
    hr = H0 + 2 * (0.1 - H0) * np.abs(r - 0.5)
    if case == "polar-1":
        ht = np.full(n, 0.1)
    elif case == "polar-2":
        d0 = np.minimum(10 * np.abs(r - 0.5), 1.0)
        ht = 0.1 * d0 + 0.025 * (1 - d0)
    else:
        raise ValueError("unknown case %r (cases: %s)" % (case, ", ".join(CASES)))
    c, s = np.cos(t), np.sin(t)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 1, 0] = c, s
    R[:, 0, 1], R[:, 1, 1] = -s, c
    R[:, 2, 2] = 1
    D = np.zeros((n, 3, 3))
    D[:, 0, 0] = 1 / hr**2
    D[:, 1, 1] = 1 / ht**2
    D[:, 2, 2] = 1 / 0.01
    return R @ D @ np.transpose(R, (0, 2, 1))


def read_medit(path):
    """Vertices (n x 3) and tetrahedra (m x 4, 0-based) of a Medit .mesh."""
    with open(path) as f:
        tok = f.read().split()
    pts = tets = None
    i = 0
    while i < len(tok):
        w = tok[i]
        if w == "Vertices":
            n = int(tok[i + 1])
            a = np.array(tok[i + 2:i + 2 + 4 * n], dtype=float).reshape(n, 4)
            pts = a[:, :3]
            i += 2 + 4 * n
        elif w == "Tetrahedra":
            n = int(tok[i + 1])
            a = np.array(tok[i + 2:i + 2 + 5 * n], dtype=np.int64).reshape(n, 5)
            tets = a[:, :4] - 1
            i += 2 + 5 * n
        elif w in ("Triangles", "Edges", "Corners", "RequiredVertices", "Ridges",
                   "Quadrilaterals", "Hexahedra", "Normals", "Tangents",
                   "NormalAtVertices", "TangentAtVertices", "RequiredEdges",
                   "RequiredTriangles", "Prisms"):
            n = int(tok[i + 1])
            width = {"Triangles": 4, "Edges": 3, "Corners": 1, "RequiredVertices": 1,
                     "Ridges": 1, "Quadrilaterals": 5, "Hexahedra": 9, "Normals": 3,
                     "Tangents": 3, "NormalAtVertices": 2, "TangentAtVertices": 2,
                     "RequiredEdges": 1, "RequiredTriangles": 1, "Prisms": 7}[w]
            i += 2 + width * n
        else:
            i += 1
    if pts is None or tets is None:
        raise ValueError("%s: no Vertices or no Tetrahedra" % path)
    return pts, tets


def write_sol(path, m):
    """A Medit tensor solution at the vertices (order xx xy yy xz yz zz)."""
    with open(path, "w") as f:
        f.write("MeshVersionFormatted 2\n\nDimension 3\n\nSolAtVertices\n%d\n1 3\n\n" % len(m))
        rows = np.stack([m[:, 0, 0], m[:, 0, 1], m[:, 1, 1], m[:, 0, 2], m[:, 1, 2],
                         m[:, 2, 2]], axis=1)
        np.savetxt(f, rows, fmt="%.15e")
        f.write("\nEnd\n")


EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def integrated_lengths(case, pts, edges, pieces=16):
    a, b = pts[edges[:, 0]], pts[edges[:, 1]]
    e = b - a
    g = 0.5 / math.sqrt(3)
    total = np.zeros(len(edges))
    for k in range(pieces):
        for s in (0.5 - g, 0.5 + g):
            t = (k + s) / pieces
            m = metric_at(case, a + t * e)
            total += np.sqrt(np.einsum("ni,nij,nj->n", e, m, e)) * 0.5
    return total / pieces


def evaluate(case, pts, tets):
    """The measures of one mesh against the analytic metric of CASE."""
    pairs = np.concatenate([tets[:, [i, j]] for i, j in EDGES])
    pairs.sort(axis=1)
    edges = np.unique(pairs, axis=0)
    lens = integrated_lengths(case, pts, edges)
    lo, hi = 1 / math.sqrt(2), math.sqrt(2)
    mv = metric_at(case, pts)
    mk = mv[tets].mean(axis=1)  # nt x 3 x 3
    x = pts[tets]
    ev = np.stack([x[:, j] - x[:, i] for i, j in EDGES], axis=1)  # nt x 6 x 3
    vol = np.einsum("ni,ni->n", ev[:, 0], np.cross(ev[:, 1], ev[:, 2])) / 6
    l2 = np.einsum("nki,nij,nkj->nk", ev, mk, ev)
    vm = np.abs(vol) * np.sqrt(np.linalg.det(mk))
    q = 12 * (3 * vm) ** (2 / 3) / l2.sum(axis=1)
    # Eq. 9: M_K solves e^T M_K e = 1 on the six edges (a 6x6 system)
    A = np.stack([ev[..., 0] ** 2, 2 * ev[..., 0] * ev[..., 1], 2 * ev[..., 0] * ev[..., 2],
                  ev[..., 1] ** 2, 2 * ev[..., 1] * ev[..., 2], ev[..., 2] ** 2], axis=2)
    c = np.linalg.solve(A, np.ones((len(tets), 6, 1)))[..., 0]
    MK = np.stack([np.stack([c[:, 0], c[:, 1], c[:, 2]], 1),
                   np.stack([c[:, 1], c[:, 3], c[:, 4]], 1),
                   np.stack([c[:, 2], c[:, 4], c[:, 5]], 1)], 1)
    eye = np.eye(3)
    spd = np.all(np.linalg.eigvalsh(MK) > 0, axis=1)
    nc = np.full(len(tets), np.inf)
    if spd.any():
        MKs, MSs = MK[spd], mk[spd]
        t = np.linalg.solve(MSs, MKs) + np.linalg.solve(MKs, MSs) - 2 * eye
        nc[spd] = np.sqrt((t**2).sum(axis=(1, 2)))
    fin = nc[np.isfinite(nc)]
    return {
        "nv": int(len(pts)), "nt": int(len(tets)), "n_edges": int(len(edges)),
        "in_band": float(np.mean((lens >= lo) & (lens <= hi))),
        "len_mean": float(lens.mean()), "len_std": float(lens.std()),
        "q_min": float(q.min()), "q_mean": float(q.mean()),
        "nc_mean": float(fin.mean()), "nc_median": float(np.median(fin)),
        "nc_infinite": int(len(nc) - len(fin)),
        "vol_min": float(vol.min()),
    }


def metric_file(case, mesh, sol):
    pts, _ = read_medit(mesh)
    write_sol(sol, metric_at(case, pts))


def adapt_loop(case, start, work, passes, adapter):
    """PASSES passes from START; returns (final mesh path, adapter seconds)."""
    cur = os.path.join(work, "pass0.mesh")
    shutil.copyfile(start, cur)
    secs = 0.0
    for k in range(1, passes + 1):
        sol = cur[:-5] + ".sol"
        metric_file(case, cur, sol)
        nxt = os.path.join(work, "pass%d.mesh" % k)
        t0 = time.monotonic()
        adapter(cur, sol, nxt)
        secs += time.monotonic() - t0
        cur = nxt
    return cur, secs


def voxtet_adapter(build, threads, extra=()):
    exe = os.path.join(build, "voxtet")

    def run(mesh, sol, out):
        subprocess.run([exe, "adapt", mesh, "--sol", sol, "-o", out, "--quiet",
                        "--threads", str(threads)] + list(extra), check=True,
                       stdout=subprocess.DEVNULL)
    return run


def mmg_adapter(mmg):
    def run(mesh, sol, out):
        subprocess.run([mmg, "-in", mesh, "-sol", sol, "-out", out, "-hgrad", "-1",
                        "-v", "-1"], check=True, stdout=subprocess.DEVNULL)
    return run


# Mmg 5.8 on this machine class, measured side by side when the issue was
# filed (5 passes, gradation off): quoted when no Mmg binary is given.
MMG_RECORDED = {
    "linear": {"nt": 48700, "in_band": 0.952, "q_min": 0.443, "nc_mean": 6.62,
               "seconds": 15.1},
    "polar-1": {"nt": 49500, "in_band": 0.827, "q_min": 0.053, "nc_mean": 25.5,
                "seconds": 23.9},
    "polar-2": {"nt": 79100, "in_band": 0.938, "q_min": 0.479, "nc_mean": 7.99,
                "seconds": 22.7},
}
# Issue 16's targets: in band at least, tets at most, worst quality at
# least, nc mean at most.
TARGETS = {
    "linear": (0.96, 50000, 0.45, 6.5),
    "polar-1": (0.86, 50000, 0.2, 25),
    "polar-2": (0.95, 80000, 0.45, 8),
}


def run_all(build, out, mmg, passes, runs, threads, data, cases=CASES):
    """Each case RUNS times for each remesher, alternating (voxtet, Mmg,
    voxtet, ...), so that a drift of the machine's speed hits both alike;
    the time ratio is taken pair by pair."""
    os.makedirs(out, exist_ok=True)
    rows = []
    for case in cases:
        start = os.path.join(data, "cube-linear-00.mesh")
        row = {"case": case}
        adapters = [("voxtet", voxtet_adapter(build, threads))]
        if mmg:
            adapters.append(("mmg", mmg_adapter(mmg)))
        times = {name: [] for name, _ in adapters}
        for r in range(runs):
            for name, adapter in adapters:
                work = os.path.join(out, "work", "%s-%s-%d" % (case, name, r))
                os.makedirs(work, exist_ok=True)
                final, secs = adapt_loop(case, start, work, passes, adapter)
                times[name].append(secs)
                pts, tets = read_medit(final)
                row[name] = evaluate(case, pts, tets)
        for name, _ in adapters:
            row[name]["seconds"] = statistics.median(times[name])
            row[name]["seconds_all"] = times[name]
        if mmg:
            pairs = [a / b for a, b in zip(times["voxtet"], times["mmg"])]
            row["voxtet"]["ratio_pairs"] = pairs
            row["voxtet"]["ratio"] = statistics.median(pairs)
        for name, _ in adapters:
            print("[ugawg] %s %s: %s" % (case, name, json.dumps(row[name])), file=sys.stderr,
                  flush=True)
        rows.append(row)
    with open(os.path.join(out, "ugawg.json"), "w") as f:
        json.dump(rows, f, indent=1)
    return rows


def report(rows, mmg_given, threads, passes):
    lines = ["| case | remesher | tets | in band | worst q | nc mean | nc median | "
             "time (s, median) | time / Mmg's | targets |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        case = row["case"]
        m = row.get("mmg") or MMG_RECORDED[case]
        src = "Mmg 5.8 (measured)" if row.get("mmg") else "Mmg 5.8 (recorded)"
        v = row["voxtet"]
        tb, tn, tq, tnc = TARGETS[case]
        ratio = v.get("ratio", v["seconds"] / m["seconds"])
        ok = [v["in_band"] >= tb, v["nt"] <= tn, v["q_min"] >= tq, v["nc_mean"] <= tnc,
              ratio <= 0.5]
        marks = ", ".join("%s %s" % (w, "met" if o else "MISSED") for w, o in
                          zip(("band", "tets", "q", "nc", "time"), ok))
        for name, r in (("voxtet", v), (src, m)):
            lines.append("| %s | %s | %d | %.1f%% | %.3f | %.2f | %s | %.2f | %s | %s |" % (
                case, name, r["nt"], 100 * r["in_band"], r["q_min"], r["nc_mean"],
                "%.2f" % r["nc_median"] if "nc_median" in r else "-", r["seconds"],
                "%.2f" % ratio if r is v else "1",
                marks if r is v else "-"))
    lines.append("")
    lines.append("%d passes from shared/data/ugawg/cube-linear-00.mesh, voxtet on %d "
                 "threads; Mmg: mmg3d -hgrad -1%s; time / Mmg's: the median of the "
                 "ratios of runs made in turn." % (
                     passes, threads, "" if mmg_given else
                     " (figures recorded on this machine class; pass --mmg to measure)"))
    return "\n".join(lines)


def main(argv):
    if len(argv) >= 4 and argv[0] == "metric":
        metric_file(argv[1], argv[2], argv[3])
        return 0
    if len(argv) >= 3 and argv[0] == "eval":
        pts, tets = read_medit(argv[2])
        print(json.dumps(evaluate(argv[1], pts, tets), indent=1))
        return 0
    if len(argv) >= 3 and argv[0] == "run":
        build, out = argv[1], argv[2]
        opts = {"--mmg": None, "--passes": "5", "--runs": "3", "--threads": "2",
                "--cases": ",".join(CASES),
                "--data": os.path.join(os.path.dirname(os.path.abspath(__file__)), "..",
                                       "..", "..", "shared", "data", "ugawg")}
        rest = argv[3:]
        while rest:
            if rest[0] in opts and len(rest) > 1:
                opts[rest[0]] = rest[1]
                rest = rest[2:]
            else:
                print("ugawg.py: unknown option %s" % rest[0], file=sys.stderr)
                return 2
        cases = opts["--cases"].split(",")
        unknown = [c for c in cases if c not in CASES]
        if unknown:
            print("ugawg.py: unknown case %s (cases: %s)" % (unknown[0], ", ".join(CASES)),
                  file=sys.stderr)
            return 2
        rows = run_all(build, out, opts["--mmg"], int(opts["--passes"]),
                       int(opts["--runs"]), int(opts["--threads"]), opts["--data"], cases)
        text = report(rows, opts["--mmg"] is not None, int(opts["--threads"]),
                      int(opts["--passes"]))
        with open(os.path.join(out, "ugawg.md"), "w") as f:
            f.write(text + "\n")
        print(text)
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
