#!/usr/bin/env python3
"""A pymavlink vehicle for tests/vehicles_mavlink.rs: plays a PX4 autopilot (system 1,
component 1) listening on udpin:127.0.0.1:PORT, the way PX4 SITL listens for an offboard
or mocap link, for SECONDS after the first datagram from Ocellus.

It sends HEARTBEATs at 1 Hz and a TIMESYNC request every 0.5 s to whoever talks to it
(Ocellus's udpout link), and decodes everything Ocellus sends: ODOMETRY and
VISION_POSITION_ESTIMATE (every field), Ocellus's HEARTBEATs, TIMESYNC replies (with
this process's CLOCK_MONOTONIC at reception, to check the reply's clock).

Meanwhile an intruder -- a second UDP socket of this process, a different port --
sends the same kind of frames to Ocellus's port, impersonating system 1: HEARTBEATs and
TIMESYNC requests. A link that reads only its peer drops them; the intruder counts what
comes back to it (it should be nothing).

Prints one JSON object at the end. NaN floats are printed as the string "NaN".
"""

import argparse
import json
import math
import os
import socket
import time

os.environ["MAVLINK20"] = "1"  # before importing mavutil: the v2.0 dialects
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


def plain(value):
    if isinstance(value, float):
        return "NaN" if math.isnan(value) else value
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def fields(msg):
    return {k: plain(getattr(msg, k)) for k in msg.get_fieldnames()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()

    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{args.port}", source_system=1, source_component=1, dialect="common"
    )
    mav = conn.mav
    # The intruder encodes as system 1 too, from its own socket.
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.setblocking(False)

    class Sink:
        def write(self, b):
            return len(b)

    forger = mavlink2.MAVLink(Sink(), srcSystem=1, srcComponent=1)

    out = {"odometry": [], "vpe": [], "heartbeats": [], "heartbeats_sent": 0, "timesync_sent": 0,
           "timesync_replies": [], "intruder_sent": 0, "intruder_received": 0,
           "ocellus_address": None, "other": {}}
    start = time.monotonic()
    first = None
    next_hb = 0.0
    next_ts = 0.0
    next_intrusion = 0.0
    while True:
        now = time.monotonic()
        if first is None and now - start > args.timeout:
            out["error"] = "nothing from Ocellus"
            break
        if first is not None and now - first > args.seconds:
            break
        if first is not None:
            if now >= next_hb:
                mav.heartbeat_send(
                    mavutil.mavlink.MAV_TYPE_QUADROTOR,
                    mavutil.mavlink.MAV_AUTOPILOT_PX4,
                    mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    0,
                    mavutil.mavlink.MAV_STATE_STANDBY,
                )
                out["heartbeats_sent"] += 1
                next_hb = now + 1.0
            if now >= next_ts:
                mav.timesync_send(0, time.monotonic_ns())
                out["timesync_sent"] += 1
                next_ts = now + 0.5
            if now >= next_intrusion:
                target = tuple(out["ocellus_address"])
                for m in (
                    forger.heartbeat_encode(
                        mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4,
                        mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0,
                        mavutil.mavlink.MAV_STATE_ACTIVE),
                    forger.timesync_encode(0, 123456789),
                ):
                    intruder.sendto(m.pack(forger), target)
                    out["intruder_sent"] += 1
                next_intrusion = now + 0.25
            try:
                while True:
                    intruder.recvfrom(65536)
                    out["intruder_received"] += 1
            except BlockingIOError:
                pass
        msg = conn.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        if first is None:
            first = time.monotonic()
            out["ocellus_address"] = list(next(iter(conn.clients)))
        kind = msg.get_type()
        if kind == "ODOMETRY":
            out["odometry"].append(fields(msg))
        elif kind == "VISION_POSITION_ESTIMATE":
            out["vpe"].append(fields(msg))
        elif kind == "HEARTBEAT":
            out["heartbeats"].append({"src_system": msg.get_srcSystem(),
                                      "src_component": msg.get_srcComponent(),
                                      "type": msg.type, "autopilot": msg.autopilot})
        elif kind == "TIMESYNC":
            out["timesync_replies"].append({"tc1": msg.tc1, "ts1": msg.ts1,
                                            "received_ns": time.monotonic_ns()})
        else:
            out["other"][kind] = out["other"].get(kind, 0) + 1
    print(json.dumps(out))


if __name__ == "__main__":
    main()
