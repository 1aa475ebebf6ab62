#!/usr/bin/env python3
"""Subscribe to one Ocellus camera's frames from Python, zero-copy.

    pip install "iceoryx2==0.10.*" numpy
    ocellus capture --rig examples/rigs/synthetic4/rig.toml --camera cam_a &
    python3 examples/python/subscribe_frames.py --rig synthetic4 --camera cam_a --frames 10

Opens the frame service `ocellus/<rig>/cam/<camera>/frames` (a `[u8]` payload with the
`FrameHeader` user header, docs/WIRE.md) and its event service, waits for each frame on the
event listener, views the pixels in shared memory as a numpy array without copying (valid
while the sample is held) and prints one line per frame:

    frame sequence=12 exposure_mid_ns=... publish_ns=... latency_us=... shape=(480, 640) ...
"""

import argparse
import ctypes
import sys
import time

import iceoryx2 as iox2
import numpy as np


class FrameHeader(ctypes.Structure):
    """Mirror of the Rust `ocellus_capture::wire::FrameHeader` (80 bytes, docs/WIRE.md)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("camera_index", ctypes.c_uint32),
        ("pixel_format", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("payload_len", ctypes.c_uint32),
        ("exposure_mid_ns", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("trigger_offset_ns", ctypes.c_int64),
        ("reserved", ctypes.c_uint64 * 2),
    ]

    @staticmethod
    def type_name() -> str:
        # Must equal the Rust `#[type_name]`, or iceoryx2 refuses to open the service.
        return "ocellus::FrameHeader"


assert ctypes.sizeof(FrameHeader) == 80 and ctypes.alignment(FrameHeader) == 8

MAGIC = int.from_bytes(b"OCFH", "little")
BYTES_PER_PIXEL = {1: 1, 2: 3, 3: 2}  # GRAY8, RGB24, YUYV
CHANNELS = {1: None, 2: 3, 3: None}


def pixels_view(sample, h: FrameHeader) -> np.ndarray:
    """The frame as a (height, width[, channels]) uint8 array over shared memory."""
    buf = sample.payload().as_memory_view()  # no copy
    rows = np.frombuffer(buf, dtype=np.uint8, count=h.payload_len).reshape(h.height, h.stride)
    row_bytes = h.width * BYTES_PER_PIXEL[h.pixel_format]
    img = rows[:, :row_bytes]
    if CHANNELS[h.pixel_format]:
        img = img.reshape(h.height, h.width, CHANNELS[h.pixel_format])
    return img


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rig", required=True, help="rig name (the rig file's `name`)")
    p.add_argument("--camera", required=True)
    p.add_argument("--prefix", help="iceoryx2 global.prefix (the rig's transport.prefix)")
    p.add_argument("--frames", type=int, default=10, help="frames to print, then exit")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the service and each frame")
    args = p.parse_args()

    config = iox2.config.default()
    if args.prefix:
        config.global_cfg.prefix = iox2.FileName.new(args.prefix)  # a view into `config`
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new(f"ocellus/{args.rig}/cam/{args.camera}/frames")

    deadline = time.monotonic() + args.timeout
    while True:  # the capture process may not have created the services yet
        try:
            frames = (
                node.service_builder(name)
                .publish_subscribe(iox2.Slice[ctypes.c_uint8])
                .user_header(FrameHeader)
                .open()
            )
            events = node.service_builder(name).event().open()
            break
        except Exception as e:  # iceoryx2 open errors: does not exist yet
            if time.monotonic() > deadline:
                print(f"cannot open {name}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.05)

    subscriber = frames.subscriber_builder().create()
    listener = events.listener_builder().create()
    printed = 0
    while printed < args.frames:
        # Sleep until the publisher's notification, then take everything new.
        listener.timed_wait(iox2.Duration.from_secs_f64(args.timeout))
        while printed < args.frames:
            sample = subscriber.receive()
            if sample is None:
                break
            h = sample.user_header().contents
            if h.magic != MAGIC:
                print(f"bad magic {h.magic:#x}", file=sys.stderr)
                return 1
            img = pixels_view(sample, h)
            now = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
            assert img.base is not None  # a view, not a copy
            print(
                f"frame sequence={h.sequence} camera_index={h.camera_index} "
                f"exposure_mid_ns={h.exposure_mid_ns} publish_ns={h.publish_ns} "
                f"trigger_offset_ns={h.trigger_offset_ns} latency_us={(now - h.exposure_mid_ns) / 1e3:.0f} "
                f"shape={tuple(img.shape)} mean={float(img.mean()):.2f}",
                flush=True,
            )
            printed += 1
            del img, sample  # release the shared-memory sample
    return 0


if __name__ == "__main__":
    sys.exit(main())
