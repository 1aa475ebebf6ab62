#!/usr/bin/env python3
"""Independent MAVLink decoder for tests/mavlink_pymavlink.rs.

Plays the vehicle with pymavlink: connects `udpout:127.0.0.1:PORT` to the Rust link
(which listens, udpin), sends HEARTBEATs as system 1 / component 1 until the link
answers, then decodes everything it receives and prints one JSON object per message:
type, header ids, sequence, whether the frame was MAVLink 2, and every field. NaN
floats are printed as the string "NaN" (JSON has no NaN). Frames that fail pymavlink's
checks (CRC with CRC_EXTRA, length) arrive as BAD_DATA and are printed as such.

Exits 0 after --count messages other than HEARTBEAT and at least one HEARTBEAT from
the link; exits 1 on --timeout.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # before importing mavutil: use the v2.0 dialects
from pymavlink import mavutil  # noqa: E402


def plain(value):
    if isinstance(value, float):
        return "NaN" if math.isnan(value) else value
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    return value


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()

    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{args.port}",
        source_system=1,
        source_component=1,
        dialect="common",
    )
    mav = conn.mav
    deadline = time.monotonic() + args.timeout
    next_heartbeat = 0.0
    heard = False
    heartbeats = 0
    others = 0
    while time.monotonic() < deadline:
        now = time.monotonic()
        if not heard and now >= next_heartbeat:
            mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR,
                mavutil.mavlink.MAV_AUTOPILOT_PX4,
                mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                0,
                mavutil.mavlink.MAV_STATE_STANDBY,
            )
            next_heartbeat = now + 0.2
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        heard = True
        kind = msg.get_type()
        buf = msg.get_msgbuf()
        record = {
            "type": kind,
            "src_system": msg.get_srcSystem(),
            "src_component": msg.get_srcComponent(),
            "seq": msg.get_seq(),
            "mavlink2": len(buf) > 0 and buf[0] == 0xFD,
            "msg_id": msg.get_msgId(),
        }
        if kind != "BAD_DATA":
            record["fields"] = {k: plain(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
            record["crc"] = msg.get_crc()
        print(json.dumps(record), flush=True)
        if kind == "HEARTBEAT":
            heartbeats += 1
        else:
            others += 1
        if heartbeats >= 1 and others >= args.count:
            return 0
    print(
        f"timeout after {args.timeout} s: {heartbeats} heartbeats, {others} other messages",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
