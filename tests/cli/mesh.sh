#!/bin/sh
# `voxtet mesh`, `voxtet metric`, `voxtet stats` and `voxtet adapt` end to
# end with the real binary, and the files they write read back by real
# consumers: meshio (all three formats; every tet's signed volume checked
# positive with numpy) and gmsh (-check on the .msh).  Prints PASS/FAIL per
# check; exits non-zero on failure.
B=${VOXTET_BUILD:-build/debug}
VOXTET="$B/voxtet"
PY=/usr/bin/python3
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT INT TERM

"$VOXTET" phantom sphere -o "$T/s.nii.gz" --n 24 >/dev/null 2>&1 || fail phantom
for ext in vtu msh mesh; do
    if "$VOXTET" mesh "$T/s.nii.gz" -o "$T/m.$ext" --json --quiet >"$T/stats.$ext.json" \
        2>"$T/err"; then
        pass "mesh_writes_$ext"
    else
        fail "mesh_writes_$ext" "$(cat "$T/err")"
    fi
done

cat >"$T/check.py" <<'PYEOF'
import json, sys
import numpy as np
import meshio

d, ext = sys.argv[1], sys.argv[2]
st = json.load(open(f"{d}/stats.{ext}.json"))
m = meshio.read(f"{d}/m.{ext}")
tets = None
for blk in m.cells:
    if blk.type == "tetra":
        tets = blk.data if tets is None else np.vstack([tets, blk.data])
p = m.points
assert len(p) == st["vertices"], (len(p), st["vertices"])
assert len(tets) == st["tets"], (len(tets), st["tets"])
a, b, c, e = (p[tets[:, i]] for i in range(4))
vol = np.einsum("ij,ij->i", b - a, np.cross(c - a, e - a)) / 6.0
assert vol.min() > 0, f"inverted or degenerate tet: min volume {vol.min()}"
# the mesh fills the box of voxel centres exactly (3 mm up to the float32
# precision of the NIfTI header's spacing)
box = np.prod(p.max(0) - p.min(0))
assert abs(vol.sum() - box) < 1e-9 * box, (vol.sum(), box)
assert abs(box - 27.0) < 1e-5 and p.min() >= -1e-6 and p.max() <= 3 + 1e-6
if ext == "vtu":
    inten = m.point_data["intensity"]
    assert inten.min() >= 0 and inten.max() <= 1
    met = m.point_data["metric"].reshape(-1, 3, 3)
    assert np.allclose(met, met.transpose(0, 2, 1))
    assert np.linalg.eigvalsh(met).min() > 0
    q = m.cell_data["quality"][0]
    assert abs(q.min() - st["quality"]["min"]) < 1e-9, (q.min(), st["quality"]["min"])
print("ok")
PYEOF
for ext in vtu msh mesh; do
    if out=$("$PY" "$T/check.py" "$T" "$ext" 2>&1); then pass "meshio_reads_$ext"
    else fail "meshio_reads_$ext" "$out"; fi
done
if gmsh -check "$T/m.msh" >"$T/gmsh.out" 2>&1 && ! grep -qi error "$T/gmsh.out"; then
    pass gmsh_check_msh
else
    fail gmsh_check_msh "$(tail -5 "$T/gmsh.out")"
fi

# stats of the written mesh against the image metric match the run's own,
# for a run whose last stage took the image's metric (by default an
# anisotropic run's second stage takes a metric fitted on the first's mesh)
"$VOXTET" mesh "$T/s.nii.gz" -o "$T/mi.vtu" --metric-source image --json --quiet \
    >"$T/stats.image.json" 2>"$T/err" || fail mesh_image_source "$(cat "$T/err")"
"$VOXTET" stats "$T/mi.vtu" --volume "$T/s.nii.gz" >"$T/re.json" 2>"$T/err" ||
    fail stats_runs "$(cat "$T/err")"
if "$PY" - "$T" <<'PYEOF'
import json, sys
d = sys.argv[1]
a = json.load(open(f"{d}/stats.image.json"))
b = json.load(open(f"{d}/re.json"))
assert a["vertices"] == b["vertices"] and a["tets"] == b["tets"]
for k in ("mean", "in_band", "max"):
    assert abs(a["edge_length"][k] - b["edge_length"][k]) < 1e-6, k
PYEOF
then pass stats_matches_run; else fail stats_matches_run; fi

# bad input: precise messages, usage exit 2, failures exit 1
"$VOXTET" mesh "$T/s.nii.gz" -o "$T/x.vtu" --telm -1 2>"$T/err"
[ $? -eq 2 ] && grep -q "telm" "$T/err" && pass mesh_bad_telm || fail mesh_bad_telm "$(cat "$T/err")"
"$VOXTET" mesh "$T/s.nii.gz" -o "$T/x.vtu" --coarsen-len 1.5 2>"$T/err"
[ $? -eq 2 ] && grep -q "coarsen_len" "$T/err" && pass mesh_bad_threshold ||
    fail mesh_bad_threshold "$(cat "$T/err")"
printf 'not a nifti file at all, just text padding to be long enough .........' >"$T/bad.nii"
"$VOXTET" mesh "$T/bad.nii" -o "$T/x.vtu" 2>"$T/err"
[ $? -eq 1 ] && [ -s "$T/err" ] && pass mesh_bad_volume || fail mesh_bad_volume
"$VOXTET" mesh "$T/s.nii.gz" -o "$T/x.stl" --quiet 2>"$T/err"
[ $? -eq 1 ] && pass mesh_bad_extension || fail mesh_bad_extension "$(cat "$T/err")"

# voxtet metric: the dual grid with its metric, readable by meshio
if "$VOXTET" metric "$T/s.nii.gz" -o "$T/dual.mesh" 2>"$T/err" &&
    "$PY" -c "
import meshio; m = meshio.read('$T/dual.mesh')
assert len(m.points) == 24 ** 3, len(m.points)
assert sum(len(b.data) for b in m.cells if b.type == 'tetra') == 6 * 23 ** 3
" 2>"$T/err"; then pass metric_dual_mesh; else fail metric_dual_mesh "$(cat "$T/err")"; fi

# voxtet adapt: a box mesh with an analytic planar-shock metric in its .sol
"$PY" - "$T" <<'PYEOF'
import sys
d = sys.argv[1]
n = 21
pts = [(i / (n - 1), j / (n - 1), k / (n - 1)) for k in range(n) for j in range(n) for i in range(n)]
vid = lambda i, j, k: 1 + i + n * (j + n * k)
tets = []
for k in range(n - 1):
    for j in range(n - 1):
        for i in range(n - 1):
            c = [vid(i + (q & 1), j + (q >> 1 & 1), k + (q >> 2)) for q in range(8)]
            # five-tet split with alternating parity, all positively oriented
            if (i + j + k) % 2 == 0:
                t5 = [(0, 1, 2, 4), (1, 3, 2, 7), (1, 4, 5, 7), (2, 4, 7, 6), (1, 2, 4, 7)]
            else:
                t5 = [(0, 1, 3, 5), (0, 3, 2, 6), (0, 5, 4, 6), (3, 5, 6, 7), (0, 3, 5, 6)]
            tets += [[c[a] for a in t] for t in t5]
with open(f"{d}/box.mesh", "w") as f:
    f.write("MeshVersionFormatted 2\nDimension 3\nVertices\n%d\n" % len(pts))
    for p in pts:
        f.write("%.17g %.17g %.17g 0\n" % p)
    f.write("Tetrahedra\n%d\n" % len(tets))
    for t in tets:
        f.write("%d %d %d %d 1\n" % tuple(t))
    f.write("End\n")
with open(f"{d}/box.sol", "w") as f:
    f.write("MeshVersionFormatted 2\nDimension 3\nSolAtVertices\n%d\n1 3\n" % len(pts))
    for x, y, z in pts:
        hz = 0.04 + 2 * (0.1 - 0.04) * abs(z - 0.5)
        # Medit order m11 m12 m22 m13 m23 m33
        f.write("%.17g 0 %.17g 0 0 %.17g\n" % (100.0, 100.0, 1 / hz ** 2))
    f.write("End\n")
PYEOF
if "$VOXTET" adapt "$T/box.mesh" --sol "$T/box.sol" -o "$T/out.mesh" --json --quiet \
    --refine-len 1.41421356 --coarsen-len 0.70710678 >"$T/adapt.json" 2>"$T/err"; then
    pass adapt_runs
else
    fail adapt_runs "$(cat "$T/err")"
fi
if "$PY" - "$T" <<'PYEOF'
import json, sys
import numpy as np
import meshio
d = sys.argv[1]
st = json.load(open(f"{d}/adapt.json"))
assert st["edge_length"]["in_band"] >= 0.9, st["edge_length"]
m = meshio.read(f"{d}/out.mesh")
t = np.vstack([b.data for b in m.cells if b.type == "tetra"])
p = m.points
a, b, c, e = (p[t[:, i]] for i in range(4))
vol = np.einsum("ij,ij->i", b - a, np.cross(c - a, e - a)) / 6.0
assert vol.min() > 0 and abs(vol.sum() - 1.0) < 1e-9, (vol.min(), vol.sum())
assert len(t) == st["tets"]
sol = open(f"{d}/out.sol").read().split()
assert "SolAtVertices" in sol
PYEOF
then pass adapt_output_valid; else fail adapt_output_valid; fi

# the TELM a target_tets run reports reproduces its mesh, bit for bit (the
# JSON carries it in full; the run's last stage starts afresh at it)
if "$VOXTET" mesh "$T/s.nii.gz" -o "$T/tt.vtu" --target-tets 1500 --iso --json --quiet \
    >"$T/tt.json" 2>"$T/err" &&
    TT=$("$PY" -c "import json,sys; print(repr(json.load(open(sys.argv[1]))['telm']))" \
        "$T/tt.json") &&
    "$VOXTET" mesh "$T/s.nii.gz" -o "$T/tl.vtu" --telm "$TT" --iso --quiet 2>>"$T/err" &&
    cmp -s "$T/tt.vtu" "$T/tl.vtu"; then
    pass target_telm_reproduces_mesh
else
    fail target_telm_reproduces_mesh "$(cat "$T/err")"
fi

# the shared UGAWG cube-linear start, when the shared data is beside the checkout
U=../shared/data/ugawg/cube-linear-00.mesh
if [ -f "$U" ]; then
    if "$VOXTET" adapt "$U" --sol "${U%.mesh}.sol" -o "$T/ugawg.mesh" --quiet 2>"$T/err" &&
        "$PY" -c "import meshio; meshio.read('$T/ugawg.mesh')" 2>>"$T/err"; then
        pass adapt_ugawg_cube
    else
        fail adapt_ugawg_cube "$(cat "$T/err")"
    fi
fi
[ $fails -eq 0 ]
