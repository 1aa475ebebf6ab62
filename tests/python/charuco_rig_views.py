"""Two cameras' views of a ChArUco board drawn by OpenCV, for `ocellus calibrate rig
--target charuco` with a known rig.

usage: charuco_rig_views.py OUTDIR SQUARES_X SQUARES_Y SQUARE MARKER DICT SHOTS SEED

OpenCV draws the board (`CharucoBoard.generateImage`, 20 px per mm, an independent
renderer). Camera `a` is the world frame; camera `b` sits 150 mm to its right, turned
12 degrees towards it about the vertical. Both are 1280x960 pinholes without distortion
(a: fx 1000, fy 1002, cx 641.3, cy 478.6; b: fx 980, fy 981, cx 633.0, cy 485.2). The
board is held 400 to 800 mm away, tilted up to 45 degrees, sometimes partly out of one
camera's view; a Gaussian blur (sigma 0.7 px) and grey noise (sigma 2) follow. Board
units are millimetres. Writes OUTDIR/a/shotNN.png, OUTDIR/b/shotNN.png (a camera's
image is left out when fewer than 8 inner corners are in its view) and OUTDIR/truth.json
(camera b's world-to-camera rotation vector and translation, and the shots both see).
"""

import json
import os
import sys

import cv2
import numpy as np

W, H = 1280, 960
K = {
    "a": np.array([[1000.0, 0, 641.3], [0, 1002.0, 478.6], [0, 0, 1]]),
    "b": np.array([[980.0, 0, 633.0], [0, 981.0, 485.2], [0, 0, 1]]),
}
# World (camera a) to camera: x_cam = R x_world + t.
R_B, _ = cv2.Rodrigues(np.array([0.0, np.radians(-12.0), 0.0]))
POSE = {"a": (np.eye(3), np.zeros(3)), "b": (R_B, -R_B @ np.array([150.0, 0.0, 0.0]))}


def main():
    out, sx, sy, square, marker, name, shots, seed = sys.argv[1:9]
    sx, sy, square, marker, shots = int(sx), int(sy), float(square), float(marker), int(shots)
    rng = np.random.default_rng(int(seed))
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    board = cv2.aruco.CharucoBoard((sx, sy), square, marker, dictionary)
    ppm = 20.0
    art = board.generateImage((int(sx * square * ppm), int(sy * square * ppm)), marginSize=0, borderBits=1)
    size = np.array([sx * square, sy * square])
    inner = np.array([[(c + 1) * square, (r + 1) * square]
                      for r in range(sy - 1) for c in range(sx - 1)], np.float64)
    art_to_mm = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
    for cam in POSE:
        os.makedirs(os.path.join(out, cam), exist_ok=True)
    both = 0
    made = 0
    while made < shots:
        rb, _ = cv2.Rodrigues(np.array([*rng.uniform(-0.8, 0.8, 2), rng.uniform(-0.5, 0.5)]))
        z = rng.uniform(400, 800)
        centre = np.array([75.0 + rng.uniform(-0.45, 0.45) * z, rng.uniform(-0.3, 0.3) * z, z])
        tb = centre - rb @ np.array([size[0] / 2, size[1] / 2, 0])
        images = {}
        for cam, (rc, tc) in POSE.items():
            r, t = rc @ rb, rc @ tb + tc
            h_mm = K[cam] @ np.column_stack([r[:, 0], r[:, 1], t])
            px = cv2.perspectiveTransform(inner[None], h_mm)[0]
            seen = sum(8 <= x < W - 8 and 8 <= y < H - 8 for x, y in px)
            if seen < 8 or (rc @ (rb @ np.array([0, 0, 1.0])))[2] < 0.3:
                continue
            img = cv2.warpPerspective(art, h_mm @ art_to_mm, (W, H), flags=cv2.INTER_AREA,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=110)
            img = cv2.GaussianBlur(img.astype(np.float64), (0, 0), 0.7)
            images[cam] = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        if not images:
            continue
        for cam, img in images.items():
            cv2.imwrite(os.path.join(out, cam, f"shot{made:02d}.png"), img)
        both += len(images) == 2
        made += 1
    rvec, _ = cv2.Rodrigues(R_B)
    json.dump({"b_rvec": rvec.ravel().tolist(), "b_t": POSE["b"][1].tolist(), "both": both},
              open(os.path.join(out, "truth.json"), "w"))


if __name__ == "__main__":
    main()
