"""OpenCV reference for `ocellus calibrate rig` on a real stereo pair.

usage: stereo_opencv.py LEFT_DIR RIGHT_DIR ROWS COLS SPACING WIN OURS_LEFT.json
                        OURS_RIGHT.json OURS_RIG.toml OUT.json

OpenCV: per camera `findChessboardCorners` + `cornerSubPix` (half window WIN) +
`calibrateCamera`, then `stereoCalibrate` with the intrinsics fixed (CALIB_FIX_INTRINSIC,
the usual practice: each camera calibrated on its own first), then every shot's corners
`undistortPoints` + `triangulatePoints`. Ocellus: the corners of `--corners-out` and the
cameras of OURS_RIG.toml (anipose format: Rodrigues `rotation`, `translation`, world =
left camera), triangulated the same way. For each, the RMS over all shots of the
deviation of adjacent-corner distances (along rows and columns) from SPACING. Shots are
paired by file name digits (left07.jpg, right07.jpg). Writes OUT.json.
"""

import json
import os
import re
import sys

import cv2
import numpy as np
import toml


def frame(name):
    return int(re.findall(r"\d+", os.path.splitext(name)[0])[-1])


def opencv_corners(d, rows, cols, win):
    out = {}
    for f in sorted(os.listdir(d)):
        g = cv2.imread(os.path.join(d, f), cv2.IMREAD_GRAYSCALE)
        if g is None:
            continue
        ok, c = cv2.findChessboardCorners(
            g, (cols, rows), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            c = cv2.cornerSubPix(g, c, (win, win), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
            out[frame(f)] = c.reshape(-1, 2).astype(np.float64)
    return out, g.shape[::-1]


def spacing_errors(k1, d1, k2, d2, r, t, left, right, rows, cols, spacing):
    p1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    p2 = np.hstack([r, t.reshape(3, 1)])
    errs = []
    for f in sorted(set(left) & set(right)):
        a = cv2.undistortPoints(left[f].reshape(-1, 1, 2), k1, d1).reshape(-1, 2).T
        b = cv2.undistortPoints(right[f].reshape(-1, 1, 2), k2, d2).reshape(-1, 2).T
        x = cv2.triangulatePoints(p1, p2, a, b)
        x = (x[:3] / x[3]).T.reshape(rows, cols, 3)
        errs += list((np.linalg.norm(x[:, 1:] - x[:, :-1], axis=2) - spacing).ravel())
        errs += list((np.linalg.norm(x[1:, :] - x[:-1, :], axis=2) - spacing).ravel())
    e = np.array(errs)
    return {"spacing_rms": float(np.sqrt((e ** 2).mean())), "spacing_max": float(np.abs(e).max()),
            "pairs": int(e.size)}


def main():
    ldir, rdir, rows, cols, spacing, win, ours_l, ours_r, rig, out = sys.argv[1:11]
    rows, cols, spacing, win = int(rows), int(cols), float(spacing), int(win)
    board = np.zeros((rows * cols, 3), np.float32)
    board[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * spacing
    left, size = opencv_corners(ldir, rows, cols, win)
    right, _ = opencv_corners(rdir, rows, cols, win)
    common = sorted(set(left) & set(right))
    obj = [board] * len(common)
    il = [left[f].astype(np.float32).reshape(-1, 1, 2) for f in common]
    ir = [right[f].astype(np.float32).reshape(-1, 1, 2) for f in common]
    _, k1, d1, _, _ = cv2.calibrateCamera([board] * len(left), [v.astype(np.float32).reshape(-1, 1, 2) for v in left.values()], size, None, None)
    _, k2, d2, _, _ = cv2.calibrateCamera([board] * len(right), [v.astype(np.float32).reshape(-1, 1, 2) for v in right.values()], size, None, None)
    rms, k1, d1, k2, d2, r, t, _, _ = cv2.stereoCalibrate(
        obj, il, ir, k1, d1, k2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6))
    result = {"opencv": spacing_errors(k1, d1, k2, d2, r, t, left, right, rows, cols, spacing)}
    result["opencv"].update({"stereo_rms": rms, "baseline": float(np.linalg.norm(t)), "shots": len(common)})

    def ours_points(path):
        doc = json.load(open(path))
        return {frame(i["file"]): np.array(i["points"], np.float64)
                for i in doc["images"] if i["points"] is not None}
    cal = toml.load(rig)
    cams = {c["name"]: c for k, c in cal.items() if k.startswith("cam_")}
    cl, cr = cams["left"], cams["right"]
    assert np.allclose(cl["rotation"], 0) and np.allclose(cl["translation"], 0), "left is the world"
    rr, _ = cv2.Rodrigues(np.array(cr["rotation"], np.float64))
    ours = spacing_errors(np.array(cl["matrix"]), np.array(cl["distortions"]),
                          np.array(cr["matrix"]), np.array(cr["distortions"]),
                          rr, np.array(cr["translation"], np.float64),
                          ours_points(ours_l), ours_points(ours_r), rows, cols, spacing)
    ours["baseline"] = float(np.linalg.norm(cr["translation"]))
    result["ours"] = ours
    json.dump(result, open(out, "w"), indent=1)


if __name__ == "__main__":
    main()
