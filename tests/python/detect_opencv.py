"""OpenCV reference for `ocellus detect` (bright mode).

usage: detect_opencv.py IMAGE THRESHOLD MIN_AREA MAX_AREA OUT.csv

Marker pixels: cv2.threshold(THRESH_BINARY), i.e. intensity strictly above THRESHOLD.
Blobs: cv2.connectedComponentsWithStats, 8-connected, area filtered to
[MIN_AREA, MAX_AREA]. Centroid: cv2.moments of the weight image (intensity - THRESHOLD on the
blob's pixels, 0 elsewhere), m10/m00 and m01/m00 plus the bounding-box origin: the
intensity-weighted centroid with weights above the threshold, pixel (0,0)'s centre at 0.0.
Writes `x,y,area`, full double precision.
"""

import sys

import cv2
import numpy as np


def main():
    path, threshold, min_area, max_area, out = sys.argv[1:6]
    t, min_area, max_area = int(threshold), int(min_area), int(max_area)
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        sys.exit(f"{path}: cannot read")
    _, mask = cv2.threshold(img, t, 255, cv2.THRESH_BINARY)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    weight = np.where(mask > 0, img.astype(np.float64) - t, 0.0)
    rows = []
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i, :5])
        if area < min_area or area > max_area:
            continue
        sub = np.where(labels[y : y + h, x : x + w] == i, weight[y : y + h, x : x + w], 0.0)
        m = cv2.moments(sub)
        rows.append((x + m["m10"] / m["m00"], y + m["m01"] / m["m00"], area))
    rows.sort(key=lambda r: (r[1], r[0]))
    with open(out, "w") as f:
        f.write("x,y,area\n")
        for x, y, a in rows:
            f.write(f"{x!r},{y!r},{a}\n")


if __name__ == "__main__":
    main()
