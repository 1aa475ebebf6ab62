#!/usr/bin/env python3
"""Print Ocellus's live tracks from Python, zero-copy.

    pip install "iceoryx2==0.10.*"
    cargo run --release -- demo --seconds 30 &
    python3 examples/python/print_tracks.py --rig demo --prefix ocellus_demo_<PID>_ --messages 10

(`ocellus demo` runs under the iceoryx2 prefix `ocellus_demo_<its pid>_`; a rig with no
`transport.prefix` uses iceoryx2's default and needs no `--prefix`.)

Opens `ocellus/<rig>/tracks` (a fixed-size `TracksMessage`, docs/WIRE.md) and its event
service, waits on the event listener, and prints one line per frame set plus one per point
and rigid body:

    tracks frame=412 points=7 bodies=1 exposure_to_sent_us=2890
      point id=3 flags=0 cameras=0b1111 xyz=(0.1234, -0.0567, 1.0021) err_px=0.08
      body id=1 method=1 markers=4 xyz=(...) q_wxyz=(...) residual_mm=0.41
"""

import argparse
import ctypes
import sys
import time

import iceoryx2 as iox2

MAX_POINTS = 64
MAX_BODIES = 8


class StageStamps(ctypes.Structure):
    _fields_ = [(n, ctypes.c_uint64) for n in (
        "exposure_ns", "published_ns", "received_ns", "detected_ns",
        "triangulated_ns", "tracked_ns", "sent_ns")]


class TrackedPoint(ctypes.Structure):
    _fields_ = [
        ("id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("camera_mask", ctypes.c_uint32),
        ("body_id", ctypes.c_uint32),
        ("position", ctypes.c_double * 3),
        ("error_px", ctypes.c_double),
        ("speed", ctypes.c_double),
        ("reserved", ctypes.c_uint64),
    ]


class RigidBodyPose(ctypes.Structure):
    _fields_ = [
        ("id", ctypes.c_uint32),
        ("method", ctypes.c_uint32),
        ("markers", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("position", ctypes.c_double * 3),
        ("quaternion", ctypes.c_double * 4),
        ("residual", ctypes.c_double),
    ]


class TracksMessage(ctypes.Structure):
    """Mirror of the Rust `ocellus_engine::wire::TracksMessage` (4824 bytes, docs/WIRE.md)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("frame_index", ctypes.c_uint64),
        ("stamps", StageStamps),
        ("cameras_present", ctypes.c_uint32),
        ("n_points", ctypes.c_uint32),
        ("n_bodies", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("points", TrackedPoint * MAX_POINTS),
        ("bodies", RigidBodyPose * MAX_BODIES),
    ]

    @staticmethod
    def type_name() -> str:
        # Must equal the Rust `#[type_name]`, or iceoryx2 refuses to open the service.
        return "ocellus::Tracks"


assert ctypes.sizeof(TracksMessage) == 4824 and ctypes.alignment(TracksMessage) == 8
MAGIC = int.from_bytes(b"OCTK", "little")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rig", required=True, help="rig name (the rig file's `name`; `demo` for the demo)")
    p.add_argument("--prefix", help="iceoryx2 global.prefix")
    p.add_argument("--messages", type=int, default=10, help="messages to print, then exit")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for the service and each message")
    args = p.parse_args()

    config = iox2.config.default()
    if args.prefix:
        config.global_cfg.prefix = iox2.FileName.new(args.prefix)
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new(f"ocellus/{args.rig}/tracks")
    deadline = time.monotonic() + args.timeout
    while True:  # the fusion stage may not have created the services yet
        try:
            tracks = node.service_builder(name).publish_subscribe(TracksMessage).open()
            events = node.service_builder(name).event().open()
            break
        except Exception as e:
            if time.monotonic() > deadline:
                print(f"cannot open {name}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.05)
    subscriber = tracks.subscriber_builder().create()
    listener = events.listener_builder().create()
    printed = 0
    while printed < args.messages:
        listener.timed_wait(iox2.Duration.from_secs_f64(args.timeout))
        while printed < args.messages:
            sample = subscriber.receive()
            if sample is None:
                break
            m = sample.payload().contents
            if m.magic != MAGIC:
                print(f"bad magic {m.magic:#x}", file=sys.stderr)
                return 1
            s = m.stamps
            print(f"tracks frame={m.frame_index} points={m.n_points} bodies={m.n_bodies} "
                  f"exposure_to_sent_us={(s.sent_ns - s.exposure_ns) / 1e3:.0f}", flush=True)
            for pt in m.points[:m.n_points]:
                x, y, z = pt.position
                print(f"  point id={pt.id} flags={pt.flags} cameras={pt.camera_mask:#b} "
                      f"xyz=({x:.4f}, {y:.4f}, {z:.4f}) err_px={pt.error_px:.2f}")
            for b in m.bodies[:m.n_bodies]:
                x, y, z = b.position
                q = tuple(round(v, 4) for v in b.quaternion)
                print(f"  body id={b.id} method={b.method} markers={b.markers} "
                      f"xyz=({x:.4f}, {y:.4f}, {z:.4f}) q_wxyz={q} residual_mm={b.residual * 1e3:.2f}")
            printed += 1
            del m, sample
    return 0


if __name__ == "__main__":
    sys.exit(main())
