#!/usr/bin/env python3
"""OpenCV baseline for the `detect` criterion bench, on the bench's own frames.

    OCELLUS_DUMP_FRAMES=/tmp/detect_frames cargo bench --bench detect -- --warm-up-time 1 --measurement-time 3
    pip install opencv-python-headless numpy
    python3 benches/python/opencv_detect_baseline.py /tmp/detect_frames [--threads N]

Times, per frame, what OpenCV needs to get the same answer as `ocellus_capture::detect`:
  * gray full frame: `threshold` + `connectedComponentsWithStats` (8-connected);
  * gray ROI: the same on each 25x25 window around the predictions the bench uses
    (crop views, no copies; includes Python call overhead per window);
  * RGB colour: `cvtColor` to HSV + `inRange` (two ranges for red, which wraps at hue 0)
    + `connectedComponentsWithStats`.
Note OpenCV's centroids are whole-pixel (unweighted) means, so it does less than Ocellus.
Prints the median in microseconds (and p10/p90) for each.
"""

import argparse
import pathlib
import statistics
import time

import cv2
import numpy as np


def timeit(fn, min_time_s=2.0, min_iters=200):
    """Median, p10 and p90 in microseconds of `fn()` over at least min_time_s."""
    for _ in range(20):
        fn()
    samples = []
    t_end = time.perf_counter() + min_time_s
    while time.perf_counter() < t_end or len(samples) < min_iters:
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / 1e3)
    samples.sort()
    n = len(samples)
    return statistics.median(samples), samples[n // 10], samples[9 * n // 10], n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("frames", type=pathlib.Path, help="directory from OCELLUS_DUMP_FRAMES")
    ap.add_argument("--threads", type=int, default=1,
                    help="cv2.setNumThreads (default 1: Ocellus detects on one core)")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)

    params = dict(line.strip().split("=") for line in
                  (args.frames / "params.txt").read_text().splitlines() if line.strip())
    threshold = int(params["threshold"])
    half = int(params["roi_half"])

    gray = cv2.imread(str(args.frames / "gray_640x480.pgm"), cv2.IMREAD_UNCHANGED)
    bgr = cv2.imread(str(args.frames / "rgb_1280x720.ppm"), cv2.IMREAD_COLOR)  # PPM → BGR
    assert gray is not None and gray.shape == (480, 640), gray
    assert bgr is not None and bgr.shape == (720, 1280, 3)
    centres = np.loadtxt(args.frames / "gray_640x480_centres.csv", delimiter=",", skiprows=1)
    preds = centres + np.array([1.5, -1.0])  # the bench's predictions

    def full():
        # OpenCV's THRESH_BINARY is `> thresh`, like Ocellus.
        _, binary = cv2.threshold(gray, threshold, 255, cv2.THRESH_BINARY)
        return cv2.connectedComponentsWithStats(binary, connectivity=8)

    n, _, stats, cents = full()
    found = [(c, s) for c, s in zip(cents[1:], stats[1:]) if 4 <= s[cv2.CC_STAT_AREA] <= 20000]
    assert len(found) == 10, f"OpenCV found {len(found)} blobs"

    windows = []
    for x, y in preds:
        cx, cy = int(round(x)), int(round(y))
        windows.append(gray[max(cy - half, 0):cy + half + 1, max(cx - half, 0):cx + half + 1])

    def roi():
        for w in windows:
            _, binary = cv2.threshold(w, threshold, 255, cv2.THRESH_BINARY)
            cv2.connectedComponentsWithStats(binary, connectivity=8)

    # OpenCV 8-bit HSV: H in 0..179 (degrees / 2), S and V in 0..255. Ocellus red preset:
    # hue 330..=30 deg, S >= 100, V >= 60; white: S <= 60, V >= 180.
    def red():
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        m = cv2.inRange(hsv, (0, 100, 60), (15, 255, 255))
        m |= cv2.inRange(hsv, (165, 100, 60), (179, 255, 255))
        return cv2.connectedComponentsWithStats(m, connectivity=8)

    def white():
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        m = cv2.inRange(hsv, (0, 0, 180), (179, 60, 255))
        return cv2.connectedComponentsWithStats(m, connectivity=8)

    for name, fn in [("red", red), ("white", white)]:
        n, _, stats, _ = fn()
        k = sum(1 for s in stats[1:] if 4 <= s[cv2.CC_STAT_AREA] <= 20000)
        assert k == 5, f"OpenCV {name}: {k} blobs"

    print(f"OpenCV {cv2.__version__}, numpy {np.__version__}, threads {cv2.getNumThreads()}")
    for name, fn in [
        ("gray8 640x480 full frame: threshold + connectedComponentsWithStats", full),
        (f"gray8 640x480 ROI: 10 windows {2 * half + 1}x{2 * half + 1}, same per window", roi),
        ("rgb24 1280x720 red: cvtColor HSV + 2x inRange + CCWithStats", red),
        ("rgb24 1280x720 white: cvtColor HSV + inRange + CCWithStats", white),
    ]:
        med, p10, p90, n = timeit(fn)
        print(f"{name}: median {med:.1f} us (p10 {p10:.1f}, p90 {p90:.1f}, n={n})")


if __name__ == "__main__":
    main()
