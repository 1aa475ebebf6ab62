#!/usr/bin/env python3
"""Peer for tests/aniposelib_calibration.rs: aniposelib reads a calibration.toml,
projects 3-D points with it and writes it back.

usage: calib_roundtrip.py CALIBRATION_IN POINTS_CSV PROJECTIONS_CSV CALIBRATION_OUT

POINTS_CSV: one point per line, "x,y,z" (no header).
PROJECTIONS_CSV (written): header "camera,point,u,v", one row per camera and point, from
CameraGroup.project (cv2.projectPoints), floats as repr (exact).
CALIBRATION_OUT (written): CameraGroup.dump of the loaded group.
"""
import csv
import sys

import numpy as np
from aniposelib.cameras import CameraGroup


def main():
    calib_in, points_csv, projections_csv, calib_out = sys.argv[1:5]
    group = CameraGroup.load(calib_in)
    with open(points_csv, newline="") as f:
        points = np.array([[float(v) for v in row] for row in csv.reader(f) if row],
                          dtype=np.float64).reshape(-1, 3)
    projected = group.project(points)  # cameras × points × 2
    with open(projections_csv, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["camera", "point", "u", "v"])
        for camera, uv in zip(group.cameras, projected):
            for i, (u, v) in enumerate(uv):
                out.writerow([camera.get_name(), i, repr(float(u)), repr(float(v))])
    group.dump(calib_out)


if __name__ == "__main__":
    main()
