#!/usr/bin/python3
"""Writes a DICOM series of known geometry from a NIfTI phantom, and the
reference NIfTI of the same voxels and geometry (its correct conversion).

    dicom_make.py PHANTOM.nii[.gz] OUTDIR CASE [--bits 16s|16u|12s|12u|8u]
                  [--series-number N]

OUTDIR/ref.nii    NIfTI-1 float32, sform = the series' affine (RAS)
OUTDIR/dcm/       the slices (Explicit VR Little Endian)

CASE: axial, oblique (rotated 25 degrees about (1,2,3)), reversed (files and
InstanceNumbers in the opposite order), gap (slice 5 left out), dup (slice 5
twice), tilt (positions drift across the normal), mixed (one slice smaller),
orient (one slice rotated), enhanced (one enhanced MR multi-frame file).
Voxel values: stored = 1000*phantom + i + 2j + 3k (+ offsets per bit depth),
value = stored * 0.5 - 3, so any flip or shift of the grid shows in the
voxels.  Every file carries a test patient name and id (PATIENT_NAME,
PATIENT_ID below) that the server must never keep.
"""
import gzip
import math
import os
import struct
import sys

import numpy as np
from pydicom.dataset import Dataset, FileDataset, FileMetaDataset
from pydicom.sequence import Sequence
from pydicom.uid import ExplicitVRLittleEndian, generate_uid

PATIENT_NAME = "Zyxwvut^Quimbly"
PATIENT_ID = "PID-88412-QX"
MR = "1.2.840.10008.5.1.4.1.1.4"
ENH_MR = "1.2.840.10008.5.1.4.1.1.4.1"
SLOPE, INTER = 0.5, -3.0


def read_nifti(path):
    raw = open(path, "rb").read()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    dim = struct.unpack("<8h", raw[40:56])
    dt = struct.unpack("<h", raw[70:72])[0]
    off = int(struct.unpack("<f", raw[108:112])[0])
    nx, ny, nz = dim[1:4]
    assert dt == 16, "phantom must be float32"
    a = np.frombuffer(raw[off:off + 4 * nx * ny * nz], dtype="<f4")
    return a.reshape((nz, ny, nx))


def write_nifti(path, vol, aff, spacing):
    nz, ny, nx = vol.shape
    h = bytearray(352)
    struct.pack_into("<i", h, 0, 348)
    struct.pack_into("<8h", h, 40, 3, nx, ny, nz, 1, 1, 1, 1)
    struct.pack_into("<hh", h, 70, 16, 32)
    struct.pack_into("<8f", h, 76, 1.0, *spacing, 0, 0, 0, 0)
    struct.pack_into("<f", h, 108, 352.0)
    struct.pack_into("<ff", h, 112, 1.0, 0.0)
    struct.pack_into("<B", h, 123, 2)  # mm
    struct.pack_into("<hh", h, 252, 0, 1)  # qform 0, sform 1
    for r in range(3):
        struct.pack_into("<4f", h, 280 + 16 * r, *[float(x) for x in aff[r]])
    h[344:348] = b"n+1\0"
    with open(path, "wb") as f:
        f.write(bytes(h))
        f.write(vol.astype("<f4").tobytes())


def f32(x):
    return float(np.float32(x))


def rot(axis, deg):
    a = np.array(axis, float)
    a /= np.linalg.norm(a)
    t = math.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def ds_str(x):
    for p in (12, 11, 10, 9):
        s = "%.*g" % (p, x)
        if len(s) <= 16:
            return s
    raise ValueError(x)


def stored_values(ph, bits):
    nz, ny, nx = ph.shape
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    base = np.rint(ph * 1000).astype(np.int64) + i + 2 * j + 3 * k
    if bits == "8u":
        base = np.rint(ph * 100).astype(np.int64) + (i + 2 * j + 3 * k) % 100
    elif bits == "12s":
        base = base - 1500
    elif bits == "16s":
        base = base - 20000
    elif bits == "16u":
        base = base + 40000
    return base


def main():
    args = sys.argv[1:]
    phantom, out, case = args[0], args[1], args[2]
    bits = "16s"
    series_number = 1
    if "--bits" in args:
        bits = args[args.index("--bits") + 1]
    if "--series-number" in args:
        series_number = int(args[args.index("--series-number") + 1])
    ph = read_nifti(phantom)
    nz, ny, nx = ph.shape
    spacing = [f32(0.3), f32(0.35), f32(0.5)]
    R = rot((1, 2, 3), 25) if case == "oblique" else np.eye(3)
    origin_lps = np.array([-10.25, 20.5, 30.75])
    lps = np.zeros((3, 4))
    for c in range(3):
        lps[:, c] = R[:, c] * spacing[c]
    lps[:, 3] = origin_lps
    ras = lps.copy()
    ras[0:2, :] *= -1
    ras = np.vectorize(f32)(ras)  # what a NIfTI sform can hold
    lps = ras.copy()
    lps[0:2, :] *= -1
    stored = stored_values(ph, bits)
    vals = (stored * SLOPE + INTER).astype(np.float32)
    os.makedirs(os.path.join(out, "dcm"), exist_ok=True)
    write_nifti(os.path.join(out, "ref.nii"), vals, ras, spacing)

    X = lps[:, 0] / spacing[0]
    Y = lps[:, 1] / spacing[1]
    seed = [phantom, case, bits, str(series_number)]
    study = generate_uid(entropy_srcs=seed + ["study"])
    series = generate_uid(entropy_srcs=seed + ["series"])
    frame_uid = generate_uid(entropy_srcs=seed + ["for"])
    nbits = {"8u": 8, "12s": 12, "12u": 12, "16s": 16, "16u": 16}[bits]
    signed = bits.endswith("s")
    dtype = {8: np.uint8, 12: np.int16 if signed else np.uint16,
             16: np.int16 if signed else np.uint16}[nbits]

    def common(ds, sop_class, sop_uid):
        ds.SOPClassUID = sop_class
        ds.SOPInstanceUID = sop_uid
        ds.PatientName = PATIENT_NAME
        ds.PatientID = PATIENT_ID
        ds.PatientBirthDate = "19610213"
        ds.AccessionNumber = "ACC7731"
        ds.InstitutionName = "Quimbly General Hospital"
        ds.StudyDate = "20260101"
        ds.Modality = "MR"
        ds.StudyInstanceUID = study
        ds.SeriesInstanceUID = series
        ds.SeriesNumber = series_number
        ds.SeriesDescription = "phantom %s %s" % (case, bits)
        ds.FrameOfReferenceUID = frame_uid
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.Rows = ny
        ds.Columns = nx
        ds.BitsAllocated = 8 if nbits == 8 else 16
        ds.BitsStored = nbits
        ds.HighBit = nbits - 1
        ds.PixelRepresentation = 1 if signed else 0

    def new_file(path, sop_class, sop_uid):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = sop_class
        meta.MediaStorageSOPInstanceUID = sop_uid
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(path, {}, file_meta=meta, preamble=b"\0" * 128)
        ds.is_little_endian = True
        ds.is_implicit_VR = False
        return ds

    def frame_bytes(k):
        a = stored[k].astype(np.int64)
        if nbits < 16 and nbits != 8 and signed:
            a = a & ((1 << nbits) - 1)  # two's complement in BitsStored bits
        return a.astype(dtype if nbits != 12 or not signed else np.uint16).tobytes()

    def position(k):
        p = lps[:, 3] + k * lps[:, 2]
        if case == "tilt":
            p = p + k * 0.05 * Y
        return p

    if case == "enhanced":
        uid = generate_uid(entropy_srcs=seed + ["enh"])
        path = os.path.join(out, "dcm", "enhanced.dcm")
        ds = new_file(path, ENH_MR, uid)
        common(ds, ENH_MR, uid)
        ds.NumberOfFrames = nz
        sh = Dataset()
        po = Dataset()
        po.ImageOrientationPatient = [ds_str(x) for x in list(X) + list(Y)]
        pm = Dataset()
        pm.PixelSpacing = [ds_str(spacing[1]), ds_str(spacing[0])]
        pm.SliceThickness = ds_str(spacing[2])
        pv = Dataset()
        pv.RescaleSlope = ds_str(SLOPE)
        pv.RescaleIntercept = ds_str(INTER)
        pv.RescaleType = "US"
        sh.PlaneOrientationSequence = Sequence([po])
        sh.PixelMeasuresSequence = Sequence([pm])
        sh.PixelValueTransformationSequence = Sequence([pv])
        ds.SharedFunctionalGroupsSequence = Sequence([sh])
        per = []
        # frames stored in reverse order: the reader must sort them
        order = list(range(nz))[::-1]
        for k in order:
            it = Dataset()
            pp = Dataset()
            pp.ImagePositionPatient = [ds_str(x) for x in position(k)]
            it.PlanePositionSequence = Sequence([pp])
            per.append(it)
        ds.PerFrameFunctionalGroupsSequence = Sequence(per)
        ds.PixelData = b"".join(frame_bytes(k) for k in order)
        ds.save_as(path, write_like_original=False)
        return

    ks = list(range(nz))
    if case == "gap":
        ks.remove(5)
    if case == "dup":
        ks.insert(6, 5)
    files = list(enumerate(ks))
    if case == "reversed":
        files = [(len(ks) - 1 - n, k) for n, k in files]
    for n, k in files:
        uid = generate_uid(entropy_srcs=seed + ["sop", str(n)])
        path = os.path.join(out, "dcm", "IM%04d.dcm" % n)
        ds = new_file(path, MR, uid)
        common(ds, MR, uid)
        ds.InstanceNumber = n + 1
        x, y = X, Y
        if case == "orient" and k == 4:
            x, y = rot((0, 0, 1), 3) @ X, rot((0, 0, 1), 3) @ Y
        ds.ImageOrientationPatient = [ds_str(v) for v in list(x) + list(y)]
        ds.ImagePositionPatient = [ds_str(v) for v in position(k)]
        ds.PixelSpacing = [ds_str(spacing[1]), ds_str(spacing[0])]
        ds.SliceThickness = ds_str(spacing[2])
        ds.RescaleSlope = ds_str(SLOPE)
        ds.RescaleIntercept = ds_str(INTER)
        px = frame_bytes(k)
        if case == "mixed" and k == 3:
            ds.Rows = ny - 1
            px = px[: len(px) * (ny - 1) // ny]
        ds.PixelData = px
        ds.save_as(path, write_like_original=False)


if __name__ == "__main__":
    main()
