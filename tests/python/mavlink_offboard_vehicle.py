#!/usr/bin/env python3
"""A pymavlink PX4 for tests/offboard_pymavlink.rs: the far side of an `ocellus run`
vehicle in `offboard` mode, decoded and judged by pymavlink, not by Ocellus' own code.

Two autopilots (system 1, component 1, MAV_AUTOPILOT_PX4), each listening on
udpin:127.0.0.1:PORT as PX4 SITL does:

- the *flyer* (--port) plays PX4's offboard rules: the first ARM is DENIED (a preflight
  check), a later one ACCEPTED if an ODOMETRY arrived in the last 0.5 s; DO_SET_MODE to
  OFFBOARD (custom main mode 6) is ACCEPTED only when armed and set-points have been
  streaming (5 or more in the last 0.5 s), else TEMPORARILY_REJECTED. --takeover-after-s
  seconds into OFFBOARD a pilot "switches to POSCTL": the HEARTBEAT says so at once.
- the *ghost* (--ghost-port) belongs to a body that is never seen: it only heartbeats and
  records what it gets (it must get no ODOMETRY, no set-point, no command).

An intruder (a third socket, another port) impersonates the flyer towards Ocellus' port
every 0.1 s: COMMAND_ACKs that accept ARM and OFFBOARD and armed OFFBOARD HEARTBEATs.
Ocellus must not believe any of it.

Runs for --seconds after the first datagram from Ocellus; prints one JSON object: what
each autopilot received (with receive times, time.monotonic()), the commands with the
results given, when OFFBOARD began and when the pilot took over.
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

M = mavutil.mavlink
PX4_POSCTL, PX4_OFFBOARD = 3, 6


def custom_mode(main):
    return main << 16


class Sink:
    def write(self, b):
        return len(b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--ghost-port", type=int, required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--takeover-after-s", type=float, required=True)
    ap.add_argument("--timeout", type=float, default=90.0)
    args = ap.parse_args()

    flyer = mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.port}", source_system=1,
                                       source_component=1, dialect="common")
    ghost = mavutil.mavlink_connection(f"udpin:127.0.0.1:{args.ghost_port}", source_system=1,
                                       source_component=1, dialect="common")
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.setblocking(False)
    forger = mavlink2.MAVLink(Sink(), srcSystem=1, srcComponent=1)

    out = {"odometry": [], "setpoints": [], "commands": [], "heartbeats": 0,
           "offboard_t": None, "takeover_t": None, "ghost": {}, "intruder_sent": 0,
           "intruder_received": 0}
    state = {"armed": False, "main": PX4_POSCTL, "arm_asks": 0, "last_odometry": None}
    start = time.monotonic()
    first = None
    next_hb = 0.0
    next_intrusion = 0.0

    def heartbeat(conn, armed, main):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        conn.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                custom_mode(main),
                                M.MAV_STATE_ACTIVE if armed else M.MAV_STATE_STANDBY)

    def answer(msg, now):
        c = msg.command
        result = M.MAV_RESULT_UNSUPPORTED
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0:
            state["arm_asks"] += 1
            fresh = state["last_odometry"] is not None and now - state["last_odometry"] < 0.5
            if state["arm_asks"] == 1 or not fresh:
                result = M.MAV_RESULT_DENIED
            else:
                state["armed"] = True
                result = M.MAV_RESULT_ACCEPTED
        elif c == M.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0.0:
            state["armed"] = False
            state["main"] = PX4_POSCTL
            result = M.MAV_RESULT_ACCEPTED
        elif c == M.MAV_CMD_DO_SET_MODE:
            recent = [s for s in out["setpoints"] if now - s["t"] <= 0.5]
            custom = int(msg.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if not custom or int(msg.param2) != PX4_OFFBOARD:
                result = M.MAV_RESULT_UNSUPPORTED
            elif not state["armed"] or len(recent) < 5:
                result = M.MAV_RESULT_TEMPORARILY_REJECTED
            else:
                state["main"] = PX4_OFFBOARD
                out["offboard_t"] = now
                result = M.MAV_RESULT_ACCEPTED
        elif c == M.MAV_CMD_NAV_LAND:
            result = M.MAV_RESULT_ACCEPTED
        out["commands"].append({"t": now, "command": c, "params": [msg.param1, msg.param2,
                                msg.param3], "confirmation": msg.confirmation,
                                "target": [msg.target_system, msg.target_component],
                                "result": result})
        flyer.mav.command_ack_send(c, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if result == M.MAV_RESULT_ACCEPTED:
            heartbeat(flyer, state["armed"], state["main"])

    while True:
        now = time.monotonic()
        if first is None and now - start > args.timeout:
            out["error"] = "nothing from Ocellus"
            break
        if first is not None and now - first > args.seconds:
            break
        if (out["offboard_t"] is not None and out["takeover_t"] is None
                and now - out["offboard_t"] >= args.takeover_after_s):
            state["main"] = PX4_POSCTL
            out["takeover_t"] = now
            heartbeat(flyer, state["armed"], state["main"])
        if first is not None and now >= next_hb:
            heartbeat(flyer, state["armed"], state["main"])
            out["heartbeats"] += 1
            if ghost.clients:
                heartbeat(ghost, False, PX4_POSCTL)
            next_hb = now + 1.0
        if first is not None and now >= next_intrusion:
            target = tuple(next(iter(flyer.clients)))
            for m in (
                forger.command_ack_encode(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED,
                                          0, 0, 255, 190),
                forger.command_ack_encode(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED,
                                          0, 0, 255, 190),
                forger.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                        M.MAV_MODE_FLAG_SAFETY_ARMED
                                        | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                        custom_mode(PX4_OFFBOARD), M.MAV_STATE_ACTIVE),
            ):
                intruder.sendto(m.pack(forger), target)
                out["intruder_sent"] += 1
            next_intrusion = now + 0.1
        try:
            while True:
                intruder.recvfrom(65536)
                out["intruder_received"] += 1
        except BlockingIOError:
            pass
        got = False
        while True:
            msg = ghost.recv_match(blocking=False)
            if msg is None:
                break
            kind = msg.get_type()
            out["ghost"][kind] = out["ghost"].get(kind, 0) + 1
        while True:
            msg = flyer.recv_match(blocking=False)
            if msg is None:
                break
            got = True
            t = time.monotonic()
            if first is None:
                first = t
            kind = msg.get_type()
            if kind == "ODOMETRY":
                state["last_odometry"] = t
                out["odometry"].append({"t": t, "time_usec": msg.time_usec, "q": list(msg.q),
                                        "xyz": [msg.x, msg.y, msg.z], "frame_id": msg.frame_id})
            elif kind == "SET_ATTITUDE_TARGET":
                out["setpoints"].append({"t": t, "q": list(msg.q), "thrust": msg.thrust,
                                         "body_yaw_rate": msg.body_yaw_rate,
                                         "type_mask": msg.type_mask,
                                         "target": [msg.target_system, msg.target_component],
                                         "main": state["main"]})
            elif kind == "COMMAND_LONG":
                answer(msg, t)
        if not got:
            time.sleep(0.002)
    for s in out["setpoints"]:
        s["q"] = ["NaN" if math.isnan(v) else v for v in s["q"]]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
