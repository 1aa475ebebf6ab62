"""Views of a ChArUco board drawn by OpenCV, for `ocellus calibrate intrinsics --target
charuco` with known truth.

usage: charuco_views.py OUTDIR SQUARES_X SQUARES_Y SQUARE MARKER DICT N SEED

OpenCV draws the board (`CharucoBoard.generateImage`, 20 px per mm of board, so an
independent renderer); each view is that image warped through a pinhole camera
(1280x960, fx 1000, fy 1002, cx 641.3, cy 478.6, no distortion) at a random pose 0.35 to
0.6 m away, tilted up to 40 degrees; every third view is cut by the image edge and
every fourth has a grey occluder over part of the board (partly seen boards, 8 or more
inner corners still in view); then a Gaussian blur (sigma 0.7 px) and grey noise
(sigma 2). Board units are millimetres. Writes OUTDIR/view00.png ... and
OUTDIR/truth.json (the camera, and per view how many inner corners are in view).
"""

import json
import os
import sys

import cv2
import numpy as np


def main():
    out, sx, sy, square, marker, name, n, seed = sys.argv[1:9]
    sx, sy, square, marker, n = int(sx), int(sy), float(square), float(marker), int(n)
    rng = np.random.default_rng(int(seed))
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    board = cv2.aruco.CharucoBoard((sx, sy), square, marker, dictionary)
    ppm = 20.0  # board image pixels per mm
    art = board.generateImage((int(sx * square * ppm), int(sy * square * ppm)), marginSize=0, borderBits=1)
    w, h = 1280, 960
    k = np.array([[1000.0, 0, 641.3], [0, 1002.0, 478.6], [0, 0, 1]])
    os.makedirs(out, exist_ok=True)
    width_mm, height_mm = sx * square, sy * square
    made = 0
    in_view = []
    while made < n:
        rx, ry = rng.uniform(-0.7, 0.7, 2)
        rz = rng.uniform(-0.4, 0.4)
        r, _ = cv2.Rodrigues(np.array([rx, ry, rz]))
        z = rng.uniform(350, 600)
        cut = made % 3 == 2
        if cut:
            # Half to two thirds of the board across the left or right image edge.
            cx_n = rng.choice([-1, 1]) * rng.uniform(0.55, 0.75)
        else:
            cx_n = rng.uniform(-0.35, 0.35)
        centre = np.array([cx_n * z, rng.uniform(-0.3, 0.3) * z, z])
        t = centre - r @ np.array([width_mm / 2, height_mm / 2, 0])
        # Board mm -> image: K [r1 r2 t]; board-art pixel -> mm: the centre of art pixel
        # (0, 0) is at (0.5, 0.5) / ppm mm.
        h_mm = k @ np.column_stack([r[:, 0], r[:, 1], t])
        s = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
        hmat = h_mm @ s
        img = cv2.warpPerspective(art, hmat, (w, h), flags=cv2.INTER_AREA,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=110)
        # Board corners in the image: skip views with less than a third of the board in view.
        quad = cv2.perspectiveTransform(
            np.array([[[0, 0], [width_mm, 0], [width_mm, height_mm], [0, height_mm]]], np.float64), h_mm)[0]
        inner = np.array([[(c + 1) * square, (r + 1) * square]
                          for r in range(sy - 1) for c in range(sx - 1)], np.float64)
        px = cv2.perspectiveTransform(inner[None], h_mm)[0]
        if made % 4 == 3:
            # A grey card over a third of the board's inner corners.
            order = np.argsort(px[:, 0] + 0.3 * px[:, 1])
            hidden = order[: len(order) // 3]
            x0, y0 = px[hidden].min(axis=0)
            x1, y1 = px[hidden].max(axis=0)
            pad = 0.6 * np.linalg.norm(px[1] - px[0])
            occluder = (int(x0 - pad), int(y0 - pad), int(x1 + pad), int(y1 + pad))
        else:
            occluder = None
        margin = 8
        seen = [(margin <= x < w - margin and margin <= y < h - margin) and not (
            occluder and occluder[0] <= x <= occluder[2] and occluder[1] <= y <= occluder[3])
            for x, y in px]
        width_px = quad[:, 0].max() - quad[:, 0].min()
        if sum(seen) < 8 or width_px < 250 or (cut and all(seen)):
            continue
        if occluder:
            cv2.rectangle(img, occluder[:2], occluder[2:], 110, thickness=-1)
        img = cv2.GaussianBlur(img.astype(np.float64), (0, 0), 0.7)
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(os.path.join(out, f"view{made:02d}.png"), img)
        in_view.append(int(sum(seen)))
        made += 1
    json.dump({"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2], "size": [w, h],
               "in_view": in_view},
              open(os.path.join(out, "truth.json"), "w"))


if __name__ == "__main__":
    main()
