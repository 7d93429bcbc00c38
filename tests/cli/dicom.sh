#!/bin/sh
# DICOM directories in the offline tool: series written here from the
# sphere phantom with known geometry (tests/cli/dicom_make.py, pydicom) are
# read by `voxtet convert` and compared with their reference NIfTI (dims,
# spacing, affine within 1e-5 mm, every voxel equal): axial, oblique,
# reversed file order, enhanced multi-frame, 8/12/16-bit signed and
# unsigned, and the compressed transfer syntaxes DCMTK's tools write (JPEG
# lossless, JPEG-LS lossless, RLE).  `voxtet mesh DIR/` gives the same mesh
# as `voxtet mesh ref.nii` (points within 1e-6 mm, same cells), and so does
# `voxtet metric`.  Broken series (gap, duplicate, tilted gantry, mixed
# sizes, two orientations, two series without --series) are refused with
# the reason and the slice numbers.  Every DICOM file Debian ships with
# pydicom is read or refused with a reason, never a crash or a hang.
B=${VOXTET_BUILD:-build/debug}
VOXTET="$B/voxtet"
PY=/usr/bin/python3
HERE=$(dirname "$0")
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1${2:+: $2}"; fails=$((fails + 1)); }
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT INT TERM

"$VOXTET" phantom sphere -o "$T/s.nii.gz" --n 12 >/dev/null 2>&1 || fail phantom

# make CASE [ARGS...]: writes $T/CASE (ref.nii and dcm/)
make_case() {
    _c=$1
    shift
    $PY "$HERE/dicom_make.py" "$T/s.nii.gz" "$T/$_c" "$@" 2>"$T/make.err" ||
        fail "make_$_c" "$(tail -n 3 "$T/make.err")"
}

# same_volume NAME DIR REF: convert DIR, compare with REF
same_volume() {
    if "$VOXTET" convert "$2" -o "$T/$1.out.nii" >/dev/null 2>"$T/err" &&
        $PY "$HERE/dicom_check.py" nifti "$3" "$T/$1.out.nii" >"$T/cmp" 2>&1; then
        pass "dicom_$1 ($(cat "$T/cmp"))"
    else
        fail "dicom_$1" "$(cat "$T/err" "$T/cmp" 2>/dev/null | tail -n 3)"
    fi
}

# refused NAME DIR PATTERN: convert fails with exit 1 and a message matching PATTERN
refused() {
    "$VOXTET" convert "$2" -o "$T/$1.out.nii" >/dev/null 2>"$T/err"
    _rc=$?
    if [ "$_rc" -eq 1 ] && grep -q -E "$3" "$T/err" && [ ! -e "$T/$1.out.nii" ]; then
        pass "dicom_refuses_$1 ($(head -n 1 "$T/err" | sed 's/^.*dcm: //'))"
    else
        fail "dicom_refuses_$1" "exit $_rc: $(head -n 2 "$T/err")"
    fi
}

for c in axial oblique reversed enhanced; do
    make_case $c $c
    same_volume $c "$T/$c/dcm" "$T/$c/ref.nii"
done
for bits in 8u 12u 12s 16u; do
    make_case "axial$bits" axial --bits $bits
    same_volume "axial_$bits" "$T/axial$bits/dcm" "$T/axial$bits/ref.nii"
done

# compressed: the axial series re-encoded by DCMTK's own tools (lossless)
for codec in dcmcjpeg dcmcjpls dcmcrle; do
    mkdir -p "$T/$codec"
    ok=1
    for f in "$T/oblique/dcm"/*.dcm; do
        "$codec" "$f" "$T/$codec/$(basename "$f")" 2>>"$T/codec.err" || ok=0
    done
    if [ $ok = 1 ] && dcmdump "$T/$codec/IM0000.dcm" | grep -q -E '^\(0002,0010\).*(JPEG|RLE)'; then
        same_volume "compressed_$codec" "$T/$codec" "$T/oblique/ref.nii"
    else
        fail "dicom_compressed_$codec" "$codec failed: $(tail -n 2 "$T/codec.err")"
    fi
done

# the same mesh from the series and from its correct NIfTI conversion
"$VOXTET" mesh "$T/oblique/dcm/" -o "$T/dcm.vtu" --telm 4 --quiet 2>"$T/err" &&
    "$VOXTET" mesh "$T/oblique/ref.nii" -o "$T/ref.vtu" --telm 4 --quiet 2>>"$T/err" &&
    $PY "$HERE/dicom_check.py" mesh "$T/ref.vtu" "$T/dcm.vtu" >"$T/cmp" 2>&1 &&
    pass "dicom_mesh_dir_equals_nifti ($(cat "$T/cmp"))" ||
    fail dicom_mesh_dir_equals_nifti "$(cat "$T/err" "$T/cmp" | tail -n 3)"
"$VOXTET" metric "$T/axial/dcm/" -o "$T/dcm.mesh" 2>"$T/err" &&
    "$VOXTET" metric "$T/axial/ref.nii" -o "$T/ref.mesh" 2>>"$T/err" &&
    cmp -s "$T/dcm.mesh" "$T/ref.mesh" && cmp -s "$T/dcm.sol" "$T/ref.sol" &&
    pass dicom_metric_dir_equals_nifti ||
    fail dicom_metric_dir_equals_nifti "$(cat "$T/err")"

make_case gap gap
refused gap "$T/gap/dcm" 'uneven slice spacing: slices 4 \(InstanceNumber 5\) and 5 \(InstanceNumber 6\) are 1\.0000 mm apart where the median step is 0\.5000 mm'
make_case dup dup
refused duplicate "$T/dup/dcm" 'duplicate slices: 5 \(InstanceNumber 6\) and 6 \(InstanceNumber 7\)'
make_case tilt tilt
refused tilt "$T/tilt/dcm" 'tilted gantry: slice 1 \(InstanceNumber 2\) lies 0\.050 mm off the normal'
make_case mixed mixed
refused mixed_sizes "$T/mixed/dcm" 'mixed sizes: slice 3 \(InstanceNumber 4\) is 11x12'
make_case orient orient
refused two_orientations "$T/orient/dcm" 'two orientations: slice 4 \(InstanceNumber 5\)'

# two series in one directory: refused with the list, then picked by UID
make_case second oblique --series-number 2
mkdir -p "$T/two"
cp "$T/axial/dcm"/*.dcm "$T/two/"
for f in "$T/second/dcm"/*.dcm; do cp "$f" "$T/two/b_$(basename "$f")"; done
refused two_series "$T/two" '2 series found; choose one by its SeriesInstanceUID'
uid=$($PY -c 'import pydicom,sys; print(pydicom.dcmread(sys.argv[1]).SeriesInstanceUID)' \
    "$T/second/dcm/IM0000.dcm")
if grep -q "$uid  MR  12 slices  12x12x12  'phantom oblique 16s'" "$T/err"; then
    pass dicom_two_series_listed
else
    fail dicom_two_series_listed "$(cat "$T/err")"
fi
"$VOXTET" convert "$T/two" --series "$uid" -o "$T/two.nii" >/dev/null 2>"$T/err" &&
    $PY "$HERE/dicom_check.py" nifti "$T/second/ref.nii" "$T/two.nii" >"$T/cmp" &&
    pass "dicom_series_picked_by_uid" || fail dicom_series_picked_by_uid "$(cat "$T/err")"

# real-world files: each file Debian's pydicom ships, alone in a directory,
# and the DICOMDIR test tree; read or refused with a message, within 60 s
RW=/usr/lib/python3/dist-packages/pydicom/data/test_files
n=0
bad=""
for f in "$RW"/*.dcm "$RW"/zipMR.gz; do
    [ -f "$f" ] || continue
    d="$T/rw/$(basename "$f")"
    mkdir -p "$d"
    cp "$f" "$d/"
    timeout 60 "$VOXTET" convert "$d" -o "$d.nii" >/dev/null 2>"$T/err"
    rc=$?
    n=$((n + 1))
    if [ $rc -eq 0 ] && [ -s "$d.nii" ]; then
        continue
    fi
    if [ $rc -ne 1 ] || ! grep -q "^voxtet convert: $d: ." "$T/err" ||
        grep -q -E 'runtime error|Sanitizer' "$T/err"; then
        bad="$bad $(basename "$f")(exit $rc)"
    fi
done
if [ "$n" -gt 50 ] && [ -z "$bad" ]; then
    pass "dicom_real_world_files ($n files, each read or refused with a reason)"
else
    fail dicom_real_world_files "$n files;$bad"
fi
refused rw_mr_small "$T/rw/MR_small.dcm" 'the series has 1 slice; a volume needs at least 2'
refused rw_jpeg2000 "$T/rw/JPEG2000.dcm" 'JPEG 2000.*has no decoder in this build'
refused rw_rgb "$T/rw/SC_rgb_rle.dcm" 'SamplesPerPixel = 3 \(colour\)'
refused rw_truncated "$T/rw/MR_truncated.dcm" 'not readable as DICOM \(first: MR_truncated.dcm'
refused rw_rtdose "$T/rw/rtdose.dcm" '15 frames without PerFrameFunctionalGroupsSequence'
refused rw_1bit "$T/rw/liver_1frame.dcm" 'BitsAllocated = 1'
refused rw_dicomdir_tree "$RW/dicomdirtests" '13 series found'
CT=1.3.6.1.4.1.5962.1.1.0.0.0.1194734704.16302.0.6
if timeout 60 "$VOXTET" convert "$RW/dicomdirtests" --series $CT -o "$T/ct.nii" \
    >"$T/out" 2>"$T/err" && grep -q '16x16x5 voxels, spacing 0.488281 x 0.488281 x 2.5 mm' "$T/out"; then
    pass "dicom_real_world_ct_series ($(cat "$T/out"))"
else
    fail dicom_real_world_ct_series "$(cat "$T/err" "$T/out")"
fi

[ "$fails" -eq 0 ]
