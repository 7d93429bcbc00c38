#!/usr/bin/python3
"""Compares what voxtet made of a DICOM series with its reference.

    dicom_check.py nifti A.nii[.gz] B.nii[.gz]   dims, spacing, affine within
                                                 1e-5 mm, voxels equal
    dicom_check.py mesh A.vtu B.vtu              same points within 1e-6 mm,
                                                 same cells
Prints the largest differences; exits 1 on a mismatch.
"""
import gzip
import struct
import sys

import numpy as np


def nifti(path):
    raw = open(path, "rb").read()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    dim = struct.unpack("<8h", raw[40:56])
    dt = struct.unpack("<h", raw[70:72])[0]
    pix = struct.unpack("<8f", raw[76:108])
    off = int(struct.unpack("<f", raw[108:112])[0])
    slope, inter = struct.unpack("<ff", raw[112:120])
    sform = struct.unpack("<h", raw[254:256])[0]
    aff = np.array(struct.unpack("<12f", raw[280:328]), float).reshape(3, 4)
    n = dim[1] * dim[2] * dim[3]
    assert dt == 16, "float32 expected, datatype %d" % dt
    assert sform > 0, "no sform"
    v = np.frombuffer(raw[off:off + 4 * n], dtype="<f4").astype(float)
    if slope not in (0.0, 1.0) or inter != 0.0:
        v = v * slope + inter
    return dim[1:4], pix[1:4], aff, v


def main():
    kind, a, b = sys.argv[1:4]
    if kind == "nifti":
        da, pa, aa, va = nifti(a)
        db, pb, ab, vb = nifti(b)
        if da != db:
            print("dims differ: %s vs %s" % (da, db))
            return 1
        ds = max(abs(x - y) for x, y in zip(pa, pb))
        daff = float(np.max(np.abs(aa - ab)))
        dv = float(np.max(np.abs(va - vb)))
        print("dims %s, spacing diff %.3g mm, affine diff %.3g mm, max voxel diff %.3g"
              % (da, ds, daff, dv))
        return 0 if ds <= 1e-5 and daff <= 1e-5 and dv == 0 else 1
    import meshio
    ma, mb = meshio.read(a), meshio.read(b)
    if ma.points.shape != mb.points.shape:
        print("point counts differ: %d vs %d" % (len(ma.points), len(mb.points)))
        return 1
    dp = float(np.max(np.abs(ma.points - mb.points)))
    ca = np.concatenate([c.data for c in ma.cells])
    cb = np.concatenate([c.data for c in mb.cells])
    same = ca.shape == cb.shape and bool(np.all(ca == cb))
    print("%d points, max distance %.3g mm, cells %s" % (len(ma.points), dp,
                                                          "equal" if same else "DIFFER"))
    return 0 if dp <= 1e-6 and same else 1


if __name__ == "__main__":
    sys.exit(main())
