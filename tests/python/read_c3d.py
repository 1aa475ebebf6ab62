#!/usr/bin/env python3
"""Peer for tests/recording.rs: the `c3d` package (PyPI) reads a C3D file written by
`ocellus export --format c3d` and reports what it found.

usage: read_c3d.py FILE.c3d

Prints one JSON object: {"rate", "units", "labels", "first_frame", "last_frame",
"frames", "samples": [[frame, label, x, y, z, residual, camera_byte], ...]} with one
sample per valid (residual >= 0) point of every frame, as the reader returns them.
"""
import json
import sys
import warnings

import c3d


def main():
    path = sys.argv[1]
    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found in file." is expected
        reader = c3d.Reader(f)
        labels = [label.strip() for label in reader.point_labels]
        units = reader.get("POINT:UNITS").string_value.strip()
        samples = []
        frames = 0
        for frame_no, points, _analog in reader.read_frames():
            frames += 1
            for label, p in zip(labels, points):
                if p[3] >= 0:
                    samples.append([int(frame_no), label, float(p[0]), float(p[1]),
                                    float(p[2]), float(p[3]), int(p[4])])
        out = {
            "rate": float(reader.point_rate),
            "units": units,
            "labels": labels,
            "first_frame": int(reader.first_frame),
            "last_frame": int(reader.last_frame),
            "frames": frames,
            "samples": samples,
        }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
