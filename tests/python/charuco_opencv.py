"""OpenCV reference for ChArUco detection (`ocellus calibrate intrinsics --target charuco`)
and for the boards `ocellus calibrate board --print` draws.

usage: charuco_opencv.py charuco IMAGE|DIR SQUARES_X SQUARES_Y SQUARE MARKER DICT OUT.json
       charuco_opencv.py chessboard IMAGE ROWS COLS OUT.json
       charuco_opencv.py anipose OUT.png SQUARES_X SQUARES_Y SQUARE MARKER BITS DICT_SIZE OUT.json

charuco: `cv2.aruco.CharucoDetector` (OpenCV's default parameters; its corners are
refined by cornerSubPix) on IMAGE for a `SQUARES_X x SQUARES_Y` board, writing the
corner IDs and pixels and the marker IDs (for a DIR, of each of its .png/.jpg files:
`{"images": {FILE: {...}}}`). chessboard: `findChessboardCorners` +
`cornerSubPix` (half window 5) for `ROWS x COLS` inner corners, writing the corners in
OpenCV's order. anipose: aniposelib's `CharucoBoard` (what anipose users print) draws
the board into OUT.png (100 px per square, a one-square white margin) and OUT.json has
its corner object points by ID (`get_object_points`). Pixel (0, 0)'s centre is at (0, 0)
in all.
"""

import json
import os
import sys

import cv2


def charuco(img, board):
    corners, ids, _, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(img)
    return {
        "ids": [] if ids is None else [int(i) for i in ids.ravel()],
        "corners": [] if corners is None else corners.reshape(-1, 2).tolist(),
        "markers": [] if marker_ids is None else sorted(int(i) for i in marker_ids.ravel()),
    }


def read(path):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        sys.exit(f"{path}: cannot read")
    return img


def anipose(argv):
    from aniposelib.boards import CharucoBoard

    png, sx, sy, square, marker, bits, size, out = argv
    sx, sy = int(sx), int(sy)
    board = CharucoBoard(sx, sy, square_length=float(square), marker_length=float(marker),
                         marker_bits=int(bits), dict_size=int(size))
    art = board.draw((sx * 100, sy * 100))
    img = cv2.copyMakeBorder(art, 100, 100, 100, 100, cv2.BORDER_CONSTANT, value=255)
    cv2.imwrite(png, img)
    json.dump({"object_points": board.get_object_points().reshape(-1, 3).tolist()}, open(out, "w"))


def main():
    kind = sys.argv[1]
    if kind == "anipose":
        anipose(sys.argv[2:10])
        return
    if kind == "charuco":
        sx, sy, square, marker, name, out = sys.argv[3:9]
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        board = cv2.aruco.CharucoBoard((int(sx), int(sy)), float(square), float(marker), dictionary)
        if os.path.isdir(sys.argv[2]):
            files = sorted(f for f in os.listdir(sys.argv[2]) if f.endswith((".png", ".jpg")))
            result = {"images": {f: charuco(read(os.path.join(sys.argv[2], f)), board) for f in files}}
        else:
            result = charuco(read(sys.argv[2]), board)
    else:
        img = read(sys.argv[2])
        rows, cols, out = int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
        ok, c = cv2.findChessboardCorners(
            img, (cols, rows), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
        result = {"found": bool(ok), "corners": c.reshape(-1, 2).tolist() if ok else []}
    json.dump(result, open(out, "w"))


if __name__ == "__main__":
    main()
