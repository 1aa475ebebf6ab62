#!/usr/bin/env python3
"""Peer for tests/calibrate_vs_aniposelib.rs: aniposelib's bundle adjustment on the same
labelled 2-D wand points and starting calibration as Ocellus's.

usage: anipose_bundle.py CALIBRATION_IN OBSERVATIONS_CSV CALIBRATION_OUT [METHOD]

CALIBRATION_IN: calibration.toml with the starting cameras (intrinsics are kept fixed:
only_extrinsics=True, as in Ocellus's default).
OBSERVATIONS_CSV: header "camera,point,u,v"; camera is the index into CALIBRATION_IN's
cameras (cam_0, cam_1, ... in file order), point an integer id; unobserved pairs are
simply absent (NaN for aniposelib).
CALIBRATION_OUT (written): CameraGroup.dump of the adjusted group.
METHOD: "iter" (bundle_adjust_iter, default) or "plain" (bundle_adjust, Huber loss).

Prints one line "seconds=<wall time of the bundle adjustment alone> error=<its error>".
"""
import csv
import sys
import time

import numpy as np
import toml
from aniposelib.cameras import CameraGroup


def main():
    calib_in, obs_csv, calib_out = sys.argv[1:4]
    method = sys.argv[4] if len(sys.argv) > 4 else "iter"
    # Load in the file's section order (cam_0, cam_1, ...): CameraGroup.load sorts names
    # lexicographically, which is the same for fewer than 11 cameras; check it anyway.
    group = CameraGroup.load(calib_in)
    names = [v["name"] for k, v in sorted(toml.load(calib_in).items(), key=lambda kv: kv[0])
             if k.startswith("cam_")]
    assert [c.get_name() for c in group.cameras] == names, "camera order differs"
    rows = []
    with open(obs_csv, newline="") as f:
        for row in csv.DictReader(f):
            rows.append((int(row["camera"]), int(row["point"]), float(row["u"]), float(row["v"])))
    n_points = 1 + max(r[1] for r in rows)
    p2ds = np.full((len(group.cameras), n_points, 2), np.nan)
    for cam, pt, u, v in rows:
        p2ds[cam, pt] = (u, v)
    np.random.seed(0)  # bundle_adjust_iter subsamples points
    t0 = time.perf_counter()
    if method == "plain":
        error = group.bundle_adjust(p2ds, loss="huber", threshold=1.0, only_extrinsics=True,
                                    verbose=False)
    else:
        error = group.bundle_adjust_iter(p2ds, only_extrinsics=True, verbose=False)
    seconds = time.perf_counter() - t0
    group.dump(calib_out)
    print(f"seconds={seconds} error={error}")


if __name__ == "__main__":
    main()
