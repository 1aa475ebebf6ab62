#!/usr/bin/env python3
"""Peer for tests/aniposelib_triangulation.rs: aniposelib triangulates the same
observations that `ocellus triangulate` gets.

usage: anipose_triangulate.py CALIBRATION OBSERVATIONS_CSV OUT_CSV

OBSERVATIONS_CSV: header "frame,camera,x,y", at most one row per camera and frame (one
marker, so the correspondence is known). OUT_CSV (written): header "frame,x,y,z", one row
per frame seen by at least two cameras, from CameraGroup.triangulate(undistort=True)
(cv2.undistortPoints + SVD DLT), floats as repr.
"""
import csv
import sys

import numpy as np
from aniposelib.cameras import CameraGroup


def main():
    calib, observations, out_csv = sys.argv[1:4]
    group = CameraGroup.load(calib)
    names = [c.get_name() for c in group.cameras]
    rows = list(csv.DictReader(open(observations, newline="")))
    frames = sorted({int(r["frame"]) for r in rows})
    index = {f: i for i, f in enumerate(frames)}
    points = np.full((len(names), len(frames), 2), np.nan)
    for r in rows:
        points[names.index(r["camera"]), index[int(r["frame"])]] = (float(r["x"]), float(r["y"]))
    xyz = group.triangulate(points, undistort=True, progress=False)
    seen = np.sum(~np.isnan(points[:, :, 0]), axis=0)
    with open(out_csv, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["frame", "x", "y", "z"])
        for f_, p, n in zip(frames, xyz, seen):
            if n >= 2:
                out.writerow([f_] + [repr(float(v)) for v in p])


if __name__ == "__main__":
    main()
