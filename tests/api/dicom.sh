#!/bin/sh
# DICOM series uploads (POST /v1/volumes with application/zip or
# application/x-tar) against the real daemon: series written from the sphere
# phantom with known geometry (tests/cli/dicom_make.py) come back as volumes
# whose stored NIfTI equals the reference (affine within 1e-5 mm, voxels
# equal) with source "dicom", modality and slice count; the mesh of a job on
# the DICOM upload equals the mesh of the same job on the NIfTI upload
# (points within 1e-6 mm, same cells).  Two series: 422 listing them, then
# ?series=UID.  Compressed (JPEG-LS in a gzipped tar), reversed order, a
# gap, a duplicate, damaged and oversized archives.  Privacy: the test
# patient's name, id, birth date, accession number and institution appear
# nowhere in the data directory (volumes decompressed, database included)
# nor in the log, though the uploaded files carry them.
. "$(dirname "$0")/common.inc"
HERE=$(dirname "$0")/../cli

mkdir -p "$TMP/var"
TA=$(new_token alice)
start_daemon --workers 2 --max-upload-mb 1 || exit 1
AA="Authorization: Bearer $TA"
JS="Content-Type: application/json"
ZIP="Content-Type: application/zip"
TAR="Content-Type: application/x-tar"

"$VT" phantom sphere -o "$TMP/s.nii.gz" --n 12 >/dev/null 2>&1 || fail phantom
for c in oblique reversed gap dup; do
    $PY "$HERE/dicom_make.py" "$TMP/s.nii.gz" "$TMP/$c" $c || fail "make_$c"
done
$PY "$HERE/dicom_make.py" "$TMP/s.nii.gz" "$TMP/second" axial --series-number 2 --bits 12u ||
    fail make_second
# archive KIND OUT DIR...: zip or tar (tgz: gzipped tar) of the files of DIRs
archive() {
    $PY - "$@" <<'PYEOF'
import os, sys, tarfile, zipfile
kind, out, dirs = sys.argv[1], sys.argv[2], sys.argv[3:]
files = [os.path.join(d, f) for d in dirs for f in sorted(os.listdir(d))]
if kind == "zip":
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for n, f in enumerate(files):
            z.write(f, "Zyxwvut_Quimbly/series%d/%s" % (n // 1000, os.path.basename(f) + str(n)))
else:
    with tarfile.open(out, "w:gz" if kind == "tgz" else "w") as t:
        for n, f in enumerate(files):
            t.add(f, "Zyxwvut_Quimbly/%d_%s" % (n, os.path.basename(f)))
PYEOF
}

# The reference NIfTI and the same series as a zip.
req POST /v1/volumes -H "$AA" -H "Content-Type: application/octet-stream" \
    --data-binary @"$TMP/oblique/ref.nii"
VREF=$(jget id)
archive zip "$TMP/oblique.zip" "$TMP/oblique/dcm"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/oblique.zip"
VDCM=$(jget id)
if [ "$CODE" = 201 ] && [ "$(jget source)" = dicom ] && [ "$(jget modality)" = MR ] &&
    [ "$(jget slices)" = 12 ] && [ "$(jget dims)" = "[12, 12, 12]" ] &&
    [ "$(jget series_description)" = null ] &&
    [ "$(header Location)" = "/v1/volumes/$VDCM" ]; then
    pass dicom_upload_zip_201
else
    fail dicom_upload_zip_201 "$CODE $(cat "$TMP/body")"
fi
stored() { echo "$TMP/var/volumes/$1.nii.gz"; }
check dicom_stored_volume_equals_reference \
    $PY "$HERE/dicom_check.py" nifti "$TMP/oblique/ref.nii" "$(stored "$VDCM")"
req GET "/v1/volumes/$VDCM" -H "$AA"
check dicom_volume_get [ "$CODE" = 200 ] && [ "$(jget dims)" = "[12, 12, 12]" ]

# The same job on both: the same mesh.
job() {
    req POST /v1/jobs -H "$AA" -H "$JS" \
        -d "{\"volume_id\":\"$1\",\"params\":{\"telm\":4},\"outputs\":[\"vtu\"]}"
    jget id
}
JREF=$(job "$VREF")
JDCM=$(job "$VDCM")
if wait_status "$JREF" succeeded 300 "$TA" && wait_status "$JDCM" succeeded 300 "$TA"; then
    curl -s -H "$AA" -o "$TMP/ref.vtu" "$URL/v1/jobs/$JREF/outputs/mesh.vtu"
    curl -s -H "$AA" -o "$TMP/dcm.vtu" "$URL/v1/jobs/$JDCM/outputs/mesh.vtu"
    if $PY "$HERE/dicom_check.py" mesh "$TMP/ref.vtu" "$TMP/dcm.vtu" >"$TMP/cmp" 2>&1; then
        pass "dicom_upload_mesh_equals_nifti_mesh ($(cat "$TMP/cmp"))"
    else
        fail dicom_upload_mesh_equals_nifti_mesh "$(cat "$TMP/cmp")"
    fi
else
    fail dicom_upload_mesh_equals_nifti_mesh "jobs did not succeed: $(cat "$TMP/body")"
fi

# Two series in one tar: 422 with the list, then ?series=UID picks one.
archive tar "$TMP/two.tar" "$TMP/oblique/dcm" "$TMP/second/dcm"
req POST /v1/volumes -H "$AA" -H "$TAR" --data-binary @"$TMP/two.tar"
UID2=$($PY -c 'import pydicom,sys; print(pydicom.dcmread(sys.argv[1]).SeriesInstanceUID)' \
    "$TMP/second/dcm/IM0000.dcm")
if [ "$CODE" = 422 ] && is_problem && detail_has "holds 2 series; choose one with ?series=UID" &&
    $PY - "$TMP/body" "$UID2" <<'PYEOF'; then
import json, sys
d = json.load(open(sys.argv[1]))
s = {x["uid"]: x for x in d["series"]}
assert len(s) == 2, s
x = s[sys.argv[2]]
assert x == {"uid": sys.argv[2], "modality": "MR", "slices": 12, "dims": [12, 12, 12]}, x
PYEOF
    pass dicom_two_series_422_lists_them
else
    fail dicom_two_series_422_lists_them "$CODE $(cat "$TMP/body")"
fi
req POST "/v1/volumes?series=$UID2" -H "$AA" -H "$TAR" --data-binary @"$TMP/two.tar"
V2=$(jget id)
if [ "$CODE" = 201 ] && [ "$(jget slices)" = 12 ] &&
    $PY "$HERE/dicom_check.py" nifti "$TMP/second/ref.nii" "$(stored "$V2")" >/dev/null; then
    pass dicom_series_query_picks_one
else
    fail dicom_series_query_picks_one "$CODE $(cat "$TMP/body")"
fi
req POST "/v1/volumes?series=1.2.3.4" -H "$AA" -H "$TAR" --data-binary @"$TMP/two.tar"
if [ "$CODE" = 422 ] && is_problem && detail_has "no series with SeriesInstanceUID 1.2.3.4" &&
    [ "$(jget series.1.slices)" = 12 ]; then
    pass dicom_unknown_series_422
else
    fail dicom_unknown_series_422 "$CODE $(cat "$TMP/body")"
fi

# Compressed (JPEG-LS lossless) in a gzipped tar; reversed file order.
mkdir -p "$TMP/jls"
for f in "$TMP/oblique/dcm"/*.dcm; do dcmcjpls "$f" "$TMP/jls/$(basename "$f")" || fail jls; done
archive tgz "$TMP/jls.tgz" "$TMP/jls"
req POST /v1/volumes -H "$AA" -H "$TAR" --data-binary @"$TMP/jls.tgz"
if [ "$CODE" = 201 ] &&
    $PY "$HERE/dicom_check.py" nifti "$TMP/oblique/ref.nii" "$(stored "$(jget id)")" >/dev/null; then
    pass dicom_upload_jpegls_tgz
else
    fail dicom_upload_jpegls_tgz "$CODE $(cat "$TMP/body")"
fi
archive zip "$TMP/rev.zip" "$TMP/reversed/dcm"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/rev.zip"
if [ "$CODE" = 201 ] &&
    $PY "$HERE/dicom_check.py" nifti "$TMP/reversed/ref.nii" "$(stored "$(jget id)")" >/dev/null; then
    pass dicom_upload_reversed_order
else
    fail dicom_upload_reversed_order "$CODE $(cat "$TMP/body")"
fi

# Refusals: each a problem+json with the reason.
archive zip "$TMP/gap.zip" "$TMP/gap/dcm"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/gap.zip"
if [ "$CODE" = 422 ] && is_problem && [ "$(jget type | sed 's|.*:||')" = invalid-dicom-series ] &&
    detail_has "uneven slice spacing: slices 4 (InstanceNumber 5) and 5 (InstanceNumber 6)"; then
    pass dicom_gap_422
else
    fail dicom_gap_422 "$CODE $(cat "$TMP/body")"
fi
archive zip "$TMP/dup.zip" "$TMP/dup/dcm"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/dup.zip"
if [ "$CODE" = 422 ] && is_problem && detail_has "duplicate slices: 5 (InstanceNumber 6) and 6"; then
    pass dicom_duplicate_422
else
    fail dicom_duplicate_422 "$CODE $(cat "$TMP/body")"
fi
head -c 3000 /dev/urandom >"$TMP/junk"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/junk"
if [ "$CODE" = 422 ] && is_problem && detail_has "zip archive"; then
    pass dicom_junk_zip_422
else
    fail dicom_junk_zip_422 "$CODE $(cat "$TMP/body")"
fi
head -c 2000 "$TMP/oblique.zip" >"$TMP/trunc.zip"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/trunc.zip"
check dicom_truncated_zip_422 [ "$CODE" = 422 ] && is_problem
req POST /v1/volumes -H "$AA" -H "$TAR" --data-binary @"$TMP/s.nii.gz"
if [ "$CODE" = 422 ] && is_problem; then pass dicom_nifti_as_tar_422; else fail dicom_nifti_as_tar_422 "$CODE"; fi
# a zip that unpacks to more than 8 times the upload limit (1 MiB here)
$PY -c "
import zipfile, sys
with zipfile.ZipFile(sys.argv[1], 'w', zipfile.ZIP_DEFLATED) as z:
    z.writestr('a.dcm', b'\0' * (20 << 20))" "$TMP/bomb.zip"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/bomb.zip"
if [ "$CODE" = 422 ] && is_problem && detail_has "unpacks to more than 8 MiB"; then
    pass dicom_zip_bomb_422
else
    fail dicom_zip_bomb_422 "$CODE $(cat "$TMP/body")"
fi
# a zip of files that are not DICOM
printf 'hello' >"$TMP/readme.txt"
$PY -c "
import zipfile, sys
with zipfile.ZipFile(sys.argv[1], 'w') as z:
    z.write(sys.argv[2], 'readme.txt')" "$TMP/txt.zip" "$TMP/readme.txt"
req POST /v1/volumes -H "$AA" -H "$ZIP" --data-binary @"$TMP/txt.zip"
if [ "$CODE" = 422 ] && is_problem && detail_has "no DICOM image among the 1 files"; then
    pass dicom_no_image_422
else
    fail dicom_no_image_422 "$CODE $(cat "$TMP/body")"
fi

# Nothing left in tmp/, and nothing of the patient anywhere.
left=$(find "$TMP/var/tmp" -mindepth 1 | wc -l)
check dicom_tmp_empty [ "$left" -eq 0 ]
stop_daemon
check dicom_clean_exit [ "$DRC" = 0 ]
check sanitizer_clean_dicom sanitizer_clean
patient_hits() {
    _h=0
    for s in Zyxwvut Quimbly PID-88412-QX 19610213 ACC7731; do
        grep -r -a -l -F "$s" "$@" 2>/dev/null | grep -q . && _h=$((_h + 1))
        for f in $(find "$@" -name '*.gz' 2>/dev/null); do
            zcat "$f" | grep -a -q -F "$s" && _h=$((_h + 1))
        done
    done
    echo $_h
}
# the uploads do carry the patient (else the check below proves nothing)
[ "$(patient_hits "$TMP/oblique/dcm")" -ge 5 ] || fail dicom_test_series_carry_patient
h=$(patient_hits "$TMP/var" "$TMP/daemon.log")
if [ "$h" -eq 0 ]; then
    pass "dicom_no_patient_data_kept ($(find "$TMP/var" -type f | wc -l) files and the log searched)"
else
    fail dicom_no_patient_data_kept "$h hits"
    grep -r -a -l -E 'Zyxwvut|Quimbly|PID-88412|19610213|ACC7731' "$TMP/var" "$TMP/daemon.log"
fi
finish
