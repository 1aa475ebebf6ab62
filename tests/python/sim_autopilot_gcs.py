"""pymavlink as a ground station against the sim autopilot of `ocellus sim`.

Flies one sim quadrotor through its MAVLink endpoint the way a PX4 user would, and
prints, as JSON, what the vehicle answered at each step (tests/sim_autopilot.rs asserts
on it):

1. its HEARTBEAT (type, autopilot, mode, armed);
2. ARM without a position estimate (expected: DENIED);
3. ODOMETRY of the vehicle's start pose at 50 Hz for 1 s, NED, stamped with
   CLOCK_MONOTONIC, then its LOCAL_POSITION_NED estimate;
4. ARM (expected: ACCEPTED) and the armed HEARTBEAT;
5. OFFBOARD with no set-points yet (expected: TEMPORARILY_REJECTED);
6. SET_ATTITUDE_TARGET at 50 Hz (level, hover thrust), then OFFBOARD (expected:
   ACCEPTED), 1.2 s at 15 % above hover and the climb seen in LOCAL_POSITION_NED (vision stopped: the estimate
   dead-reckons on the vehicle's own motion), and a roll set-point seen in ATTITUDE;
7. an intruder on another port sends a forced DISARM: the vehicle stays armed;
8. set-points stop: the offboard-loss failsafe (MAV_STATE_CRITICAL, AUTO.LAND), the
   landing and the disarm at touchdown.
"""

import argparse
import json
import math
import sys
import time

from pymavlink import mavutil

MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}


def mono_us():
    return int(time.clock_gettime(time.CLOCK_MONOTONIC) * 1e6)


def quat_from_euler(roll, pitch, yaw):
    """ZYX Euler (NED/FRD) to [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class Gcs:
    def __init__(self, port, sysid):
        self.m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.sysid = sysid
        self.heartbeat = None
        self.attitude = None
        self.position = None
        self.acks = []
        self.next_hb = 0.0

    def pump(self, seconds):
        """Receives for `seconds`, keeping the latest of each message; sends our 1 Hz
        HEARTBEAT."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= self.next_hb:
                self.m.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, INVALID autopilot, active
                self.next_hb = now + 1.0
            if now >= end:
                return
            msg = self.m.recv_match(blocking=True, timeout=min(0.02, end - now))
            if msg is None:
                continue
            if msg.get_srcSystem() != self.sysid:
                continue
            t = msg.get_type()
            if t == "HEARTBEAT":
                self.heartbeat = msg
            elif t == "ATTITUDE":
                self.attitude = msg
            elif t == "LOCAL_POSITION_NED":
                self.position = msg
            elif t == "COMMAND_ACK":
                self.acks.append(msg)

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.clear()
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            self.pump(0.05)
            for a in self.acks:
                if a.command == cmd:
                    return {
                        "result": MAV_RESULT.get(a.result, a.result),
                        "target_system": a.target_system,
                        "target_component": a.target_component,
                    }
        return {"result": "NO_ACK"}

    def hb(self):
        h = self.heartbeat
        return {
            "type": h.type,
            "autopilot": h.autopilot,
            "armed": bool(h.base_mode & 128),
            "base_mode": h.base_mode,
            "main_mode": (h.custom_mode >> 16) & 0xFF,
            "sub_mode": (h.custom_mode >> 24) & 0xFF,
            "system_status": h.system_status,
        }

    def pos(self):
        p = self.position
        return [p.x, p.y, p.z]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--start", type=float, nargs=3, required=True, help="ENU, m")
    ap.add_argument("--hover", type=float, required=True, help="hover thrust fraction")
    a = ap.parse_args()
    out = {}
    g = Gcs(a.port, a.sysid)
    # 1. The vehicle's heartbeat (it learns our address from ours).
    end = time.monotonic() + 10.0
    while g.heartbeat is None and time.monotonic() < end:
        g.pump(0.2)
    if g.heartbeat is None:
        print(json.dumps({"error": "no HEARTBEAT from the sim autopilot"}))
        return 1
    g.pump(0.3)
    out["heartbeat"] = g.hb()
    # 2. Arming without a position estimate.
    out["arm_without_vision"] = g.command(400, 1.0)
    # 3. ODOMETRY of the start pose, 50 Hz, 1 s.
    x, y, z = a.start
    ned = [y, x, -z]
    q_level_north = [1.0, 0.0, 0.0, 0.0]
    cov = [float("nan")] * 21
    cov[0] = cov[6] = cov[11] = 1e-6
    for _ in range(50):
        g.m.mav.odometry_send(
            mono_us(), 20, 12, ned[0], ned[1], ned[2], q_level_north,
            float("nan"), float("nan"), float("nan"),
            float("nan"), float("nan"), float("nan"), cov, [float("nan")] * 21, 0, 2, 100,
        )
        g.pump(0.02)
    out["estimate_ned"] = g.pos()
    out["start_ned"] = ned
    # 4. Arm (vision still fresh).
    out["arm"] = g.command(400, 1.0)
    g.pump(1.1)
    out["heartbeat_armed"] = g.hb()
    # 5. OFFBOARD with no set-point stream.
    out["offboard_without_setpoints"] = g.command(176, 1.0, 6.0)
    # 6. Set-points (vision stops: the estimate dead-reckons on the vehicle's motion).
    yaw = g.attitude.yaw if g.attitude else 0.0

    def setpoint(roll, thrust):
        g.m.mav.set_attitude_target_send(
            int(time.monotonic() * 1000) & 0xFFFFFFFF, a.sysid, 1, 0b011,
            quat_from_euler(roll, 0.0, yaw), 0.0, 0.0, 0.0, thrust,
        )

    for _ in range(10):
        setpoint(0.0, a.hover)
        g.pump(0.02)
    out["offboard"] = g.command(176, 1.0, 6.0)
    z0 = g.pos()[2]
    for _ in range(60):
        setpoint(0.0, 1.15 * a.hover)
        g.pump(0.02)
    out["heartbeat_offboard"] = g.hb()
    out["climb_m"] = z0 - g.pos()[2]
    for _ in range(15):
        setpoint(0.12, a.hover)
        g.pump(0.02)
    out["attitude_roll"] = g.attitude.roll
    # 7. An intruder on another port (the sim locked onto us) forces a disarm.
    intruder = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{a.port}", source_system=255, source_component=190
    )
    for _ in range(5):
        intruder.mav.command_long_send(a.sysid, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0)
        setpoint(0.0, a.hover)
        g.pump(0.02)
    g.pump(0.1)
    out["armed_after_intruder"] = g.hb()["armed"]
    # 8. Set-points stop.
    g.pump(1.5)
    out["heartbeat_lost"] = g.hb()
    end = time.monotonic() + 20.0
    while time.monotonic() < end and g.hb()["armed"]:
        g.pump(0.2)
    out["heartbeat_landed"] = g.hb()
    out["landed_ned"] = g.pos()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
