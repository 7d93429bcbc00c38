#!/bin/sh
# Mesh files checked by independent readers.  The meshio cmocka test writes
# its fixture (mesh.vtu, mesh.msh, mesh.mesh + .sol, mesh_xf.vtu/.msh in
# scanner coordinates) and expected.json into a temporary directory
# (VOXTET_MESHIO_OUT); formats_check.py reads them with meshio and compares
# counts, coordinates, tets, intensity, metric tensors and cell data; Gmsh
# itself loads the .msh files, checks them, counts nodes, elements and views,
# and measures the Jacobians (positive even after a reflecting transform).
# Prints PASS/FAIL lines; exits non-zero on failure.
B=${VOXTET_BUILD:-build/debug}
T="$B/tests/core/meshio_test"
PY=/usr/bin/python3
here=$(dirname "$0")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT INT TERM
fails=0

pass() { echo "PASS $1"; }
fail() {
    echo "FAIL $1"
    fails=$((fails + 1))
}

if [ ! -x "$T" ]; then
    fail "formats-export ($T not built)"
    exit 1
fi
if VOXTET_MESHIO_OUT="$tmp" "$T" >"$tmp/test.log" 2>&1 && [ -f "$tmp/expected.json" ]; then
    pass formats-export
else
    fail formats-export
    cat "$tmp/test.log"
    exit 1
fi

"$PY" "$here/formats_check.py" "$tmp" || fails=$((fails + 1))

if ! command -v gmsh >/dev/null 2>&1; then
    fail "gmsh (not installed)"
    exit 1
fi
for f in mesh.msh mesh_xf.msh; do
    if timeout 60 gmsh -check "$tmp/$f" >"$tmp/gmsh.log" 2>&1 &&
        grep -q "Info    : 27 nodes" "$tmp/gmsh.log" &&
        grep -q "Info    : 48 elements" "$tmp/gmsh.log" &&
        grep -q "Done checking mesh coherence" "$tmp/gmsh.log" &&
        ! grep -q "^Error" "$tmp/gmsh.log"; then
        pass "gmsh-check-$f"
    else
        fail "gmsh-check-$f"
        cat "$tmp/gmsh.log"
    fi
done

# Views (intensity, metric, quality, nonconformity) and the smallest
# Jacobian determinant of the tets, through a Gmsh script.
cat >"$tmp/check.geo" <<EOF
Merge "$tmp/mesh_xf.msh";
Printf("voxtet-views %g", PostProcessing.NbViews);
Plugin(AnalyseMeshQuality).JacobianDeterminant = 1;
Plugin(AnalyseMeshQuality).IGEMeasure = 0;
Plugin(AnalyseMeshQuality).ICNMeasure = 0;
Plugin(AnalyseMeshQuality).CreateView = 0;
Plugin(AnalyseMeshQuality).DimensionOfElements = 3;
Plugin(AnalyseMeshQuality).Run;
EOF
if timeout 60 gmsh "$tmp/check.geo" -0 >"$tmp/geo.log" 2>&1; then
    pass gmsh-script
else
    fail gmsh-script
    cat "$tmp/geo.log"
fi
if grep -q "^voxtet-views 4$" "$tmp/geo.log"; then
    pass gmsh-views
else
    fail gmsh-views
    grep voxtet-views "$tmp/geo.log"
fi
minj=$(sed -n 's/.*minJ *= *\([-0-9.e+]*\),.*/\1/p' "$tmp/geo.log" | head -n 1)
if [ -n "$minj" ] && awk -v j="$minj" 'BEGIN { exit !(j > 0) }'; then
    pass "gmsh-jacobian-positive (min $minj)"
else
    fail "gmsh-jacobian-positive (min '$minj')"
    cat "$tmp/geo.log"
fi

[ "$fails" -eq 0 ]
