"""OpenCV reference for `ocellus calibrate intrinsics --target chessboard` on real photos.

usage: calibrate_opencv.py IMAGE_DIR ROWS COLS SPACING WIN OURS.json OUT.json

Detects the `ROWS x COLS` inner corners of every image in IMAGE_DIR the way OpenCV's
calibration tutorial and stereo sample do: `findChessboardCorners` (ADAPTIVE_THRESH |
NORMALIZE_IMAGE), then `cornerSubPix` with half window WIN (`winSize=(WIN, WIN)`, a
`2*WIN+1` square window), then `calibrateCameraExtended` (k1 k2 p1 p2 k3, as ocellus).
Also runs `calibrateCamera` on OURS.json's points (ocellus's `--corners-out`), so the
two optimisers can be compared on identical input. Board points are `(c, r) * SPACING`,
corner `r * COLS + c`, like ocellus's. Writes OUT.json.
"""

import json
import os
import sys
import time

import cv2
import numpy as np


def calibrate(obj, img, size):
    rms, k, dist, _, _, sd, _, per_view = cv2.calibrateCameraExtended(obj, img, size, None, None)
    sd = sd.ravel()
    return {
        "rms": rms,
        "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
        "sd": [sd[0], sd[1], sd[2], sd[3]],
        "dist": dist.ravel()[:5].tolist(),
        "per_view_rms": per_view.ravel().tolist(),
    }


def main():
    image_dir, rows, cols, spacing, win, ours_path, out = sys.argv[1:8]
    rows, cols, spacing, win = int(rows), int(cols), float(spacing), int(win)
    board = np.zeros((rows * cols, 3), np.float32)
    board[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * spacing
    files = sorted(f for f in os.listdir(image_dir) if f.lower().endswith((".jpg", ".jpeg", ".png")))
    corners, obj, img, size = {}, [], [], None
    t0 = time.monotonic()
    for f in files:
        g = cv2.imread(os.path.join(image_dir, f), cv2.IMREAD_GRAYSCALE)
        if g is None:
            sys.exit(f"{f}: cannot read")
        size = g.shape[::-1]
        ok, c = cv2.findChessboardCorners(
            g, (cols, rows), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            corners[f] = None
            continue
        c = cv2.cornerSubPix(g, c, (win, win), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
        corners[f] = c.reshape(-1, 2).tolist()
        obj.append(board)
        img.append(c)
    result = calibrate(obj, img, size)
    result["seconds"] = time.monotonic() - t0
    result["found"] = len(img)
    result["images"] = len(files)
    result["corners"] = corners
    ours = json.load(open(ours_path))
    ours_img = [np.array(i["points"], np.float32).reshape(-1, 1, 2)
                for i in ours["images"] if i["points"] is not None]
    result["on_ours"] = calibrate([board] * len(ours_img), ours_img, size)
    json.dump(result, open(out, "w"), indent=1)


if __name__ == "__main__":
    main()
