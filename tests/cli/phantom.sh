#!/bin/sh
# `voxtet phantom` end to end: writes a small sphere and a small trunk with
# the real binary, then reads the files back with an independent NIfTI-1
# parser in Python (gzip + struct + numpy) and checks the header fields, the
# sphere's voxel count against a separate computation, the trunk's labels
# and intensities, determinism of the noise, and the exit codes of usage
# and write errors.  Prints PASS/FAIL per check; exits non-zero on failure.
B=${VOXTET_BUILD:-build/debug}
VOXTET="$B/voxtet"
PY=/usr/bin/python3
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }
check() { # name, command...
    name=$1
    shift
    if out=$("$@" 2>&1); then pass "$name"; else fail "$name" "$out"; fi
}

if [ ! -x "$VOXTET" ]; then
    fail phantom_binary "$VOXTET not built"
    exit 1
fi
if ! "$PY" -c 'import numpy' 2>/dev/null; then
    fail phantom_python_numpy "python3-numpy missing (deploy/deps.sh installs it)"
    exit 1
fi
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT INT TERM

# ---------------------------------------------------------------- sphere
"$VOXTET" phantom sphere -o "$T/sphere.nii.gz" --n 20 --edge 3 --radius 1 >"$T/out" 2>&1
rc=$?
if [ $rc -eq 0 ] && [ -s "$T/sphere.nii.gz" ]; then pass phantom_sphere_written
else fail phantom_sphere_written "exit $rc: $(cat "$T/out")"; fi

cat >"$T/nii.py" <<'EOF'
import gzip, struct, sys
import numpy as np

def read(path):
    raw = open(path, "rb").read()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    (size,) = struct.unpack("<i", raw[:4])
    assert size == 348, "sizeof_hdr %d" % size
    assert raw[344:348] == b"n+1\0", "magic %r" % raw[344:348]
    h = {
        "dim": struct.unpack("<8h", raw[40:56]),
        "datatype": struct.unpack("<h", raw[70:72])[0],
        "bitpix": struct.unpack("<h", raw[72:74])[0],
        "pixdim": struct.unpack("<8f", raw[76:108]),
        "vox_offset": struct.unpack("<f", raw[108:112])[0],
        "sform_code": struct.unpack("<h", raw[254:256])[0],
        "srow": np.array(struct.unpack("<12f", raw[280:328])).reshape(3, 4),
    }
    nx, ny, nz = h["dim"][1:4]
    off = int(h["vox_offset"])
    assert h["datatype"] == 16 and h["bitpix"] == 32, "datatype %d" % h["datatype"]
    n = nx * ny * nz
    assert len(raw) >= off + 4 * n, "file too short"
    data = np.frombuffer(raw[off:off + 4 * n], dtype="<f4").reshape(nz, ny, nx)
    return h, data

def close(a, b, tol=1e-6):
    return abs(a - b) <= tol * max(1.0, abs(b))
EOF

cat >"$T/sphere.py" <<'EOF'
import sys
sys.path.insert(0, sys.argv[2])
from nii import read, close
import numpy as np
h, d = read(sys.argv[1])
what = sys.argv[3]
n, edge, r = 20, 3.0, 1.0
sp = edge / (n - 1)
if what == "header":
    assert h["dim"][:4] == (3, n, n, n), h["dim"]
    assert all(close(h["pixdim"][i], sp) for i in (1, 2, 3)), h["pixdim"]
    assert h["vox_offset"] >= 352
    assert h["sform_code"] > 0
    assert np.allclose(h["srow"][:, :3], np.diag([sp] * 3), atol=1e-6), h["srow"]
elif what == "count":
    assert set(np.unique(d).tolist()) <= {0.0, 1.0}, np.unique(d)
    # Independent count: distance of each voxel centre from the cube centre
    # in mm (centres at i*sp), d <= r inside.
    x = np.arange(n) * sp - edge / 2
    zz, yy, xx = np.meshgrid(x, x, x, indexing="ij")
    expect = int(np.count_nonzero(xx**2 + yy**2 + zz**2 <= r * r))
    got = int(np.count_nonzero(d == 1.0))
    assert got == expect, "%d voxels equal to 1, expected %d" % (got, expect)
    # Symmetric about the centre along each axis.
    assert np.array_equal(d, d[::-1, :, :]) and np.array_equal(d, d[:, :, ::-1])
    print(got)
EOF
check phantom_sphere_header "$PY" "$T/sphere.py" "$T/sphere.nii.gz" "$T" header
check phantom_sphere_count "$PY" "$T/sphere.py" "$T/sphere.nii.gz" "$T" count
if grep -q "1064 voxels inside" "$T/out"; then pass phantom_sphere_summary
else fail phantom_sphere_summary "$(cat "$T/out")"; fi

# ----------------------------------------------------------------- trunk
"$VOXTET" phantom trunk -o "$T/trunk.nii.gz" --dims 64,56,8 --spacing 1,1,3 \
    --noise 5 --seed 7 --labels "$T/labels.nii" >"$T/out" 2>&1
rc=$?
if [ $rc -eq 0 ] && [ -s "$T/trunk.nii.gz" ] && [ -s "$T/labels.nii" ]; then
    pass phantom_trunk_written
else fail phantom_trunk_written "exit $rc: $(cat "$T/out")"; fi

cat >"$T/trunk.py" <<'EOF'
import sys
sys.path.insert(0, sys.argv[3])
from nii import read, close
import numpy as np
hi, img = read(sys.argv[1])
hl, lab = read(sys.argv[2])
what = sys.argv[4]
if what == "header":
    for h in (hi, hl):
        assert h["dim"][:4] == (3, 64, 56, 8), h["dim"]
        assert [close(h["pixdim"][i], v) for i, v in ((1, 1), (2, 1), (3, 3))] == [True] * 3
        assert h["sform_code"] > 0
elif what == "labels":
    vals = np.unique(lab)
    assert np.array_equal(vals, np.arange(7, dtype=vals.dtype)), vals
    # Background surrounds the trunk: the box corners and faces at x = 0.
    assert np.all(lab[:, :, 0] == 0) and np.all(lab[:, 0, :] == 0)
    # Left breast (5) has x below the centre, right (6) above.
    ks, js, is_ = np.nonzero(lab == 5)
    ke, je, ie = np.nonzero(lab == 6)
    assert is_.max() < 31.5 < ie.min(), (is_.max(), ie.min())
    # Same size by symmetry about x = 31.5.
    assert len(is_) == len(ie), (len(is_), len(ie))
elif what == "values":
    # Tissue intensities with sigma 5 noise.  Partial volume moves only
    # boundary voxels, so most voxels of each label (all but the 2-voxel
    # skin) lie within 4 sigma of their tissue value, and the large regions
    # have their median there.
    expect = {0: 0, 2: 800, 3: 350, 4: 150, 5: 550, 6: 550}
    for t, v in expect.items():
        frac = float(np.mean(np.abs(img[lab == t] - v) < 20))
        assert frac > 0.5, "label %d: %.2f of voxels within 20 of %g" % (t, frac, v)
    for t in (0, 3):
        m = float(np.median(img[lab == t]))
        assert abs(m - expect[t]) < 1.0, "label %d: median %g" % (t, m)
    assert -40 < img.min() and img.max() < 1000, (img.min(), img.max())
    assert 4.5 < float(np.std(img[:, :4, :])) < 5.5, np.std(img[:, :4, :])
EOF
check phantom_trunk_header "$PY" "$T/trunk.py" "$T/trunk.nii.gz" "$T/labels.nii" "$T" header
check phantom_trunk_labels "$PY" "$T/trunk.py" "$T/trunk.nii.gz" "$T/labels.nii" "$T" labels
check phantom_trunk_values "$PY" "$T/trunk.py" "$T/trunk.nii.gz" "$T/labels.nii" "$T" values

# Same seed, same bits; another seed, other bits.
"$VOXTET" phantom trunk -o "$T/a.nii" --dims 40,40,4 --noise 3 --seed 11 >/dev/null 2>&1
"$VOXTET" phantom trunk -o "$T/b.nii" --dims 40,40,4 --noise 3 --seed 11 >/dev/null 2>&1
"$VOXTET" phantom trunk -o "$T/c.nii" --dims 40,40,4 --noise 3 --seed 12 >/dev/null 2>&1
if [ -s "$T/a.nii" ] && cmp -s "$T/a.nii" "$T/b.nii" && ! cmp -s "$T/a.nii" "$T/c.nii"; then
    pass phantom_trunk_seed
else fail phantom_trunk_seed; fi

# ---------------------------------------------------------------- errors
expect_exit() { # name, code, stderr needle, args...
    name=$1 code=$2 needle=$3
    shift 3
    out=$("$VOXTET" phantom "$@" 2>&1 >/dev/null)
    rc=$?
    if [ $rc -eq "$code" ] && printf '%s' "$out" | grep -q -- "$needle"; then
        pass "$name"
    else
        fail "$name" "exit $rc (wanted $code), stderr: $out"
    fi
}
for h in "--help" "sphere --help" "trunk -h"; do
    # shellcheck disable=SC2086
    if "$VOXTET" phantom $h >"$T/help" 2>&1 && grep -q "usage: voxtet phantom sphere" "$T/help"
    then pass "phantom_help($h)"; else fail "phantom_help($h)"; fi
done
expect_exit phantom_bad_n 2 "\-\-n 1e2" sphere -o "$T/x.nii" --n 1e2
expect_exit phantom_n_range 2 "\-\-n 1:" sphere -o "$T/x.nii" --n 1
expect_exit phantom_bad_edge 2 "\-\-edge" sphere -o "$T/x.nii" --edge 3mm
expect_exit phantom_negative_radius 2 "radius" sphere -o "$T/x.nii" --radius -1
expect_exit phantom_bad_dims 2 "\-\-dims" trunk -o "$T/x.nii" --dims 10,10
expect_exit phantom_bad_spacing 2 "spacing\[2\]" trunk -o "$T/x.nii" --spacing 1,1,0
expect_exit phantom_bad_seed 2 "\-\-seed" trunk -o "$T/x.nii" --seed -3
expect_exit phantom_bad_noise 2 "\-\-noise" trunk -o "$T/x.nii" --noise inf
expect_exit phantom_missing_out 2 "missing -o" sphere --n 5
expect_exit phantom_bad_ext 2 ".nii" sphere -o "$T/x.img"
expect_exit phantom_unknown_kind 2 "unknown phantom" cube -o "$T/x.nii"
expect_exit phantom_unknown_option 2 "unknown option" sphere -o "$T/x.nii" --dims 1,2,3
expect_exit phantom_write_failure 1 "cannot write" sphere -o "$T/no/such/dir/x.nii" --n 4
[ ! -e "$T/x.nii" ] && pass phantom_no_output_on_error || fail phantom_no_output_on_error

[ $fails -eq 0 ]
