"""Checks the mesh files written by tests/core/meshio_test against the values
the test used (expected.json beside them), reading them with meshio, an
implementation independent of ours.  Run by tests/cli/formats.sh with
/usr/bin/python3 (the Debian interpreter that has meshio 5).

Exact comparisons where the format stores our values bit for bit (binary
.vtu, %.17g ASCII); 1e-12 relative where a transform was applied.
Prints one PASS/FAIL line per check; exits 1 if any failed.
"""
import json
import os
import sys

import meshio
import numpy as np

failed = 0


def check(name, ok, detail=""):
    global failed
    if ok:
        print(f"PASS {name}")
    else:
        failed += 1
        print(f"FAIL {name} {detail}")


def full_tensor(m6):
    """(n, 6) in our order xx xy xz yy yz zz -> (n, 3, 3)."""
    xx, xy, xz, yy, yz, zz = (m6[:, k] for k in range(6))
    return np.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], axis=1).reshape(-1, 3, 3)


def signed_volumes(points, tets):
    a, b, c, d = (points[tets[:, k]] for k in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def close(a, b, rel=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and np.all(np.abs(a - b) <= rel * max(1.0, np.abs(b).max()))


def cell_array(mesh, name):
    """meshio keeps cell data per block; we write one block of tets."""
    blocks = mesh.cell_data.get(name)
    if blocks is None:
        return None
    kinds = [c.type for c in mesh.cells]
    return np.asarray(blocks[kinds.index("tetra")]).ravel()


def check_common(tag, mesh, exp, points, tensor, exact):
    nv, nt = exp["nv"], exp["nt"]
    tets = mesh.cells_dict.get("tetra")
    check(f"{tag}-counts", len(mesh.points) == nv and tets is not None and len(tets) == nt,
          f"points {len(mesh.points)} tets {None if tets is None else len(tets)}")
    if tets is None or len(mesh.points) != nv:
        return None
    same = np.array_equal if exact else close
    check(f"{tag}-points", same(mesh.points, points),
          f"first {mesh.points[0]} want {points[0]}")
    vol = signed_volumes(mesh.points, tets)
    check(f"{tag}-positive-tets", np.all(vol > 0), f"min volume {vol.min()}")
    if tensor is not None:
        got = mesh.point_data.get("metric")
        ok = got is not None and np.asarray(got).shape == (nv, 9)
        check(f"{tag}-metric-shape", ok, "" if got is None else str(np.asarray(got).shape))
        if ok:
            check(f"{tag}-metric", same(np.asarray(got).reshape(-1, 3, 3), tensor),
                  f"vertex 0 {np.asarray(got)[0]} want {tensor[0].ravel()}")
    val = mesh.point_data.get("intensity")
    want = np.asarray(exp["intensity"], np.float32)
    check(f"{tag}-intensity", val is not None and
          np.array_equal(np.asarray(val, np.float32).ravel(), want),
          "" if val is None else f"first {np.asarray(val).ravel()[:3]} want {want[:3]}")
    for name in ("quality", "nonconformity"):
        got = cell_array(mesh, name)
        check(f"{tag}-{name}", got is not None and
              np.array_equal(got, np.asarray(exp[name])), "" if got is None else f"{got[:3]}")
    return tets


def read_sol(path):
    """Values of a Medit .sol (SolAtVertices, one field), as written by us."""
    words = []
    with open(path) as f:
        for line in f:
            words += line.split("#")[0].split()
    i = [w.lower() for w in words].index("solatvertices")
    n, nsol, typ = int(words[i + 1]), int(words[i + 2]), int(words[i + 3])
    width = {1: 1, 3: 6}[typ]
    vals = np.array([float(w) for w in words[i + 4:i + 4 + n * width]])
    return nsol, typ, vals.reshape(n, width)


def main(d):
    with open(os.path.join(d, "expected.json")) as f:
        exp = json.load(f)
    nv, nt = exp["nv"], exp["nt"]
    pts = np.asarray(exp["points"]).reshape(nv, 3)
    tets_exp = np.asarray(exp["tets"], int).reshape(nt, 4)
    met6 = np.asarray(exp["metric"]).reshape(nv, 6)
    tensor = full_tensor(met6)
    xf = np.asarray(exp["xf"]).reshape(3, 4)
    a, b = xf[:, :3], xf[:, 3]
    ainv = np.linalg.inv(a)
    pts_xf = pts @ a.T + b
    tensor_xf = np.einsum("ki,vkl,lj->vij", ainv, tensor, ainv)
    check("fixture-metric-nondiagonal", np.all(met6[:, [1, 2, 4]] != 0) and
          len(set(met6[0])) == 6)

    for ext in ("vtu", "msh"):
        mesh = meshio.read(os.path.join(d, f"mesh.{ext}"))
        tets = check_common(ext, mesh, exp, pts, tensor, exact=True)
        if tets is not None:
            check(f"{ext}-tets", np.array_equal(tets, tets_exp), f"first {tets[0]}")
        mesh = meshio.read(os.path.join(d, f"mesh_xf.{ext}"))
        tets = check_common(f"{ext}-xf", mesh, exp, pts_xf, tensor_xf, exact=False)
        if tets is not None:
            # det A < 0: the writer swaps the last two vertices
            sw = tets_exp[:, [0, 1, 3, 2]] if np.linalg.det(a) < 0 else tets_exp
            check(f"{ext}-xf-tets", np.array_equal(tets, sw), f"first {tets[0]}")
            # edge lengths in the metric are the same in both frames
            e = pts[tets_exp[:, 1]] - pts[tets_exp[:, 0]]
            l0 = np.einsum("ti,tij,tj->t", e, tensor[tets_exp[:, 0]], e)
            e2 = mesh.points[tets[:, 1]] - mesh.points[tets[:, 0]]
            l1 = np.einsum("ti,tij,tj->t", e2, np.asarray(
                mesh.point_data["metric"]).reshape(-1, 3, 3)[tets[:, 0]], e2)
            check(f"{ext}-xf-metric-lengths", close(l1, l0))

    # sizes at which meshio's raw reader mistook one array for another when
    # the data followed the header's order (core/vtu.c)
    mesh = meshio.read(os.path.join(d, "collide.vtu"))
    tets = mesh.cells_dict.get("tetra")
    check("vtu-offsets-unambiguous", len(mesh.points) == 132 and tets is not None and
          len(tets) == 628 and np.array_equal(tets[:nt], tets_exp) and
          np.array_equal(mesh.points[:nv], pts),
          "%d points" % len(mesh.points))

    mesh = meshio.read(os.path.join(d, "mesh.mesh"))
    tets = mesh.cells_dict.get("tetra")
    check("medit-counts", len(mesh.points) == nv and tets is not None and len(tets) == nt)
    check("medit-points", np.array_equal(mesh.points, pts))
    check("medit-tets", tets is not None and np.array_equal(tets, tets_exp))
    tri = mesh.cells_dict.get("triangle")
    check("medit-boundary-count", tri is not None and len(tri) == exp["boundary_triangles"],
          "" if tri is None else str(len(tri)))
    if tri is not None:
        kinds = [c.type for c in mesh.cells]
        refs = np.asarray(mesh.cell_data["medit:ref"][kinds.index("triangle")])
        check("medit-boundary-refs", sorted(set(refs.tolist())) == [1, 2, 3, 4, 5, 6] and
              all(np.sum(refs == r) == 8 for r in range(1, 7)), str(refs))
        # reference r = plane bit + 1: axis (r-1)//2 at 0 (even) or hi (odd);
        # the triangle lies on it and its normal points out of the box
        hi = pts.max(axis=0)
        ok = True
        for t, r in zip(tri, refs):
            axis, side = (r - 1) // 2, (r - 1) % 2
            p = mesh.points[t]
            n = np.cross(p[1] - p[0], p[2] - p[0])
            on = np.all(p[:, axis] == (hi[axis] if side else 0.0))
            out = n[axis] > 0 if side else n[axis] < 0
            ok = ok and on and out
        check("medit-boundary-outward", ok)
    vref = mesh.point_data.get("medit:ref")
    corner = np.all((pts == 0) | (pts == pts.max(axis=0)), axis=1)
    check("medit-vertex-refs", vref is not None and
          np.all((np.asarray(vref)[corner] > 0)) and np.asarray(vref)[13] == 0)
    nsol, typ, sol = read_sol(os.path.join(d, "mesh.sol"))
    check("medit-sol-header", nsol == 1 and typ == 3 and sol.shape == (nv, 6))
    # Medit order m11 m12 m22 m13 m23 m33 = our xx xy yy xz yz zz
    check("medit-sol-order", np.array_equal(sol, met6[:, [0, 1, 3, 2, 4, 5]]),
          f"vertex 0 {sol[0]} want {met6[0, [0, 1, 3, 2, 4, 5]]}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
