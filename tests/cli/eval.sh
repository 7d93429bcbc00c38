#!/bin/sh
# `voxtet eval` and `voxtet preview` end to end on a 30^3 sphere phantom:
# the dual mesh (`voxtet metric`, .mesh + .sol) and an adapted mesh
# (`voxtet mesh`, .vtu) are evaluated against the analytic sphere and
# against the phantom used as a mask.  The inside volume is recomputed in
# Python from the mesh file itself (meshio, numpy: tets with four vertices
# in the ball, or in non-zero voxels of the mask read from its NIfTI bytes,
# |det|/6), independently of the C code; the JSON is checked
# for its keys and for sane Hausdorff ratios; the PNG of the preview for
# its signature, IHDR size and length.  Prints PASS/FAIL per check.
B=${VOXTET_BUILD:-build/debug}
VOXTET="$B/voxtet"
PY=/usr/bin/python3
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }

if [ ! -x "$VOXTET" ]; then
    fail eval_binary "$VOXTET not built"
    exit 1
fi
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT INT TERM

if "$VOXTET" phantom sphere -o "$T/s.nii.gz" --n 30 >"$T/out" 2>&1 &&
    "$VOXTET" metric "$T/s.nii.gz" -o "$T/dual.mesh" >>"$T/out" 2>&1 &&
    "$VOXTET" mesh "$T/s.nii.gz" -o "$T/m.vtu" --target-tets 5500 --quiet >>"$T/out" 2>&1; then
    pass eval_inputs
else
    fail eval_inputs "$(cat "$T/out")"
    exit 1
fi

cat >"$T/check.py" <<'EOF'
import gzip, json, math, struct, sys
import numpy as np
import meshio

kind, mesh_path, json_path = sys.argv[1:4]
mask_path = sys.argv[4] if len(sys.argv) > 4 else None
d = json.load(open(json_path))
errs = []
def need(cond, what):
    if not cond:
        errs.append(what)

def side_ok(h, name, small=True):
    for s in ("ref_to_mesh", "mesh_to_ref", "symmetric"):
        need(s in h, "%s.%s missing" % (name, s))
        if s not in h:
            continue
        for k in ("mean", "max", "mean_ratio", "max_ratio", "samples"):
            need(k in h[s], "%s.%s.%s missing" % (name, s, k))
        if all(k in h[s] for k in ("mean", "max", "mean_ratio", "max_ratio")):
            need(0 <= h[s]["mean"] <= h[s]["max"], "%s.%s mean > max" % (name, s))
            need(math.isfinite(h[s]["max_ratio"]) and (not small or h[s]["max_ratio"] < 0.1),
                 "%s.%s max_ratio %r not small" % (name, s, h[s]["max_ratio"]))
            need(abs(h[s]["max_ratio"] * h["diagonal"] - h[s]["max"]) < 1e-9,
                 "%s.%s ratio is not max / diagonal" % (name, s))
    if all(s in h for s in ("ref_to_mesh", "mesh_to_ref", "symmetric")):
        need(abs(h["symmetric"]["max"] - max(h["ref_to_mesh"]["max"],
                                              h["mesh_to_ref"]["max"])) < 1e-12,
             "%s symmetric max is not the max of both" % name)
    need(h.get("mesh_triangles", 0) > 0, "%s no mesh triangles" % name)

for k in ("vertices", "tets", "threshold", "inside", "hausdorff"):
    need(k in d, "key %s missing" % k)
if errs:
    print("; ".join(errs)); sys.exit(1)
side_ok(d["hausdorff"], "hausdorff")
# a Medit file stores no intensity: the threshold keeps the whole box there
medit = mesh_path.endswith(".mesh")
side_ok(d["threshold"]["hausdorff"], "threshold.hausdorff", small=not medit)
if medit:
    need(d["threshold"]["tets"] == d["tets"], "threshold of a Medit file keeps all")
h = d["hausdorff"]
if kind == "sphere":
    need(abs(h["diagonal"] - 2 * math.sqrt(3)) < 1e-9, "diagonal %r" % h["diagonal"])
    need(h["ref_to_mesh"]["samples"] == (4000 if medit else 20000), "samples")
    need(h["ref_triangles"] == 0, "sphere has no reference triangles")
else:
    need(h["ref_triangles"] > 0, "mask surface has triangles")
    need(abs(h["diagonal"] - 2 * math.sqrt(3)) < 0.25, "mask diagonal %r" % h["diagonal"])

# independent inside volume: tets whose 4 vertices are in the ball
m = meshio.read(mesh_path)
p = m.points
tets = np.concatenate([c.data for c in m.cells if c.type == "tetra"])
inb = (np.sum((p - 1.5) ** 2, axis=1) <= 1.0)
sel = tets[np.all(inb[tets], axis=1)]
a, b, c, e = (p[sel[:, i]] for i in range(4))
vol = np.abs(np.einsum("ij,ij->i", np.cross(b - a, c - a), e - a)).sum() / 6
ins = d["inside"]
ref = 4 / 3 * math.pi
if kind == "sphere":
    need(abs(ins["reference_volume"] - ref) < 1e-9, "reference volume")
    need(ins["tets"] == len(sel), "inside tets %d, python %d" % (ins["tets"], len(sel)))
    need(abs(ins["volume"] - vol) < 1e-9 * max(1, vol), "inside volume %r, python %r" % (ins["volume"], vol))
else:
    # the mask is the phantom itself: its voxel count (3840 at n = 30)
    need(abs(ins["reference_volume"] - 3840 * (3 / 29) ** 3) < 1e-4, "mask volume %r" % ins["reference_volume"])
    # independent mask test: the file's sform inverted, each vertex in the
    # voxel nearest to it, tets with four vertices in non-zero voxels
    raw = gzip.open(mask_path).read()
    dim = struct.unpack_from("<8h", raw, 40)
    off = int(struct.unpack_from("<f", raw, 108)[0])
    nx, ny, nz = dim[1:4]
    data = np.frombuffer(raw, "<f4", nx * ny * nz, off).reshape(nz, ny, nx)
    need(struct.unpack_from("<h", raw, 254)[0] > 0, "phantom has an sform")
    aff = np.vstack([np.array(struct.unpack_from("<4f", raw, 280 + 16 * r)) for r in range(3)] +
                    [np.array([0, 0, 0, 1.0])])
    vox = np.linalg.solve(aff, np.hstack([p, np.ones((len(p), 1))]).T).T[:, :3]
    ijk = np.floor(vox + 0.5).astype(int)
    ok = np.all((ijk >= 0) & (ijk < [nx, ny, nz]), axis=1)
    inm = np.zeros(len(p), bool)
    inm[ok] = data[ijk[ok, 2], ijk[ok, 1], ijk[ok, 0]] != 0
    msel = tets[np.all(inm[tets], axis=1)]
    a, b, c, e = (p[msel[:, i]] for i in range(4))
    mvol = np.abs(np.einsum("ij,ij->i", np.cross(b - a, c - a), e - a)).sum() / 6
    need(ins["tets"] == len(msel), "mask inside tets %d, python %d" % (ins["tets"], len(msel)))
    need(abs(ins["volume"] - mvol) < 1e-9 * max(1, mvol), "mask inside %r, python %r" % (ins["volume"], mvol))
    # and the mask agrees with the ball to within the voxels along the sphere
    need(abs(ins["volume"] - vol) < 0.05 * vol, "mask inside %r vs ball %r" % (ins["volume"], vol))
need(0.6 < ins["ratio"] < 1.05, "inside ratio %r" % ins["ratio"])
need(abs(ins["ratio"] * ins["reference_volume"] - ins["volume"]) < 1e-9, "ratio")
need(d["threshold"]["tets"] > 0 and d["threshold"]["volume"] > 0, "threshold region empty")
if errs:
    print("; ".join(errs)); sys.exit(1)
print("ok %s inside %.4f ratio %.4f hausdorff sym max %.4f" % (kind, ins["volume"], ins["ratio"], h["symmetric"]["max_ratio"]))
EOF

run_eval() { # name, mesh, kind, eval args...
    name=$1 mesh=$2 kind=$3
    shift 3
    if "$VOXTET" eval "$mesh" "$@" --json >"$T/e.json" 2>"$T/err" &&
        out=$("$PY" "$T/check.py" "$kind" "$mesh" "$T/e.json" "$T/s.nii.gz" 2>&1); then
        pass "$name"
    else
        fail "$name" "${out:-$(cat "$T/err")}"
    fi
}
# fewer samples on the dual mesh, whose threshold region (the whole box) is
# far from the sphere: slow queries under the sanitizers
run_eval eval_dual_sphere "$T/dual.mesh" sphere --sphere 1.5,1.5,1.5,1 --samples 4000
run_eval eval_adapted_sphere "$T/m.vtu" sphere --sphere 1.5,1.5,1.5,1
run_eval eval_dual_mask "$T/dual.mesh" mask --mask "$T/s.nii.gz" --label 1 --samples 4000
run_eval eval_adapted_mask "$T/m.vtu" mask --mask "$T/s.nii.gz"

# --samples reaches the sample counts
if "$VOXTET" eval "$T/m.vtu" --sphere 1.5,1.5,1.5,1 --samples 500 --json >"$T/e.json" 2>&1 &&
    "$PY" -c 'import json,sys; h=json.load(open(sys.argv[1]))["hausdorff"]; sys.exit(not (h["ref_to_mesh"]["samples"] == 500 and h["symmetric"]["samples"] == 1000))' "$T/e.json"; then
    pass eval_samples
else
    fail eval_samples "$(cat "$T/e.json")"
fi

# usage errors exit 2
for args in "--sphere 1,2,3" "--sphere 1,1,1,0" "--sphere 1,1,1,1 --mask $T/s.nii.gz" \
    "--samples 0" "--threshold 2"; do
    # shellcheck disable=SC2086
    "$VOXTET" eval "$T/m.vtu" $args >/dev/null 2>&1
    rc=$?
    if [ $rc -eq 2 ]; then pass "eval_usage ($args)"; else fail "eval_usage ($args)" "exit $rc"; fi
done
"$VOXTET" eval "$T/missing.vtu" --sphere 1,1,1,1 >/dev/null 2>&1
rc=$?
if [ $rc -eq 1 ]; then pass eval_missing_file; else fail eval_missing_file "exit $rc"; fi

# preview: a PNG of the requested width
if "$VOXTET" preview "$T/m.vtu" --volume "$T/s.nii.gz" --axis z --at 0.5 --width 300 \
    -o "$T/p.png" >"$T/out" 2>&1 &&
    out=$("$PY" - "$T/p.png" <<'EOF'
import struct, sys
b = open(sys.argv[1], "rb").read()
assert b[:8] == b"\x89PNG\r\n\x1a\n", "signature"
assert b[12:16] == b"IHDR", "IHDR"
w, h = struct.unpack(">II", b[16:24])
assert w == 300 and 0 < h <= 4 * w, "size %dx%d" % (w, h)
assert len(b) > 1000, "only %d bytes" % len(b)
assert b[-8:-4] == b"IEND", "IEND"
EOF
    ); then
    pass preview_png
else
    fail preview_png "${out:-$(cat "$T/out")}"
fi

[ "$fails" -eq 0 ]
