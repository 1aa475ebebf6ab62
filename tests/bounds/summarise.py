#!/usr/bin/env python3
"""Summarises the runs of tests/bounds/runs.sh: for each figure a test bounds, the
distribution over the runs (n, min, median, max) and 3x the worst, the rule the bounds in
the tests are set by (see the comment next to each bound)."""
import glob
import json
import os
import re
import statistics
import sys

OUT = sys.argv[1] if len(sys.argv) > 1 else "/tmp/ocellus-bounds"
figures = {}


def add(name, value):
    figures.setdefault(name, []).append(value)


def logs(prefix):
    return sorted(glob.glob(os.path.join(OUT, prefix + ".*.log")))


def pretty_json(path):
    """The first pretty-printed JSON object in a log (a test's printed summary), or None."""
    text = open(path).read()
    start = text.find("{\n")
    if start < 0:
        return None
    try:
        return json.JSONDecoder().raw_decode(text[start:])[0]
    except ValueError:
        return None


def json_after(line, tag):
    return json.loads(line[line.index(tag) + len(tag):])


for f in logs("servo_quadrotor.hovers_through_the_pipeline"):
    s = pretty_json(f)
    if s is None:
        continue
    v = s["vehicles"][0]
    add("quadrotor hover_rms_mm (4 cams, 11 s, kill at 7.5 s)", v["hover_rms_mm"])
    add("quadrotor kill max_after_mm", v["kill_camera"]["max_after_mm"])

for f in logs("calibrate_inputs.wand_calibration_live_from_the_capture_processes"):
    for m in re.finditer(r"live wand: worst centre error ([0-9.]+) mm, rotation ([0-9.]+)°", open(f).read()):
        add("live wand centre mm", float(m[1]))
        add("live wand rotation deg", float(m[2]))

for f in logs("calibrate_inputs.wand_calibration_from_a_session"):
    for m in re.finditer(r"session recording: worst centre error ([0-9.]+) mm, rotation ([0-9.]+)°", open(f).read()):
        add("session wand centre mm", float(m[1]))
        add("session wand rotation deg", float(m[2]))

for f in logs("calibrate_inputs.world_frame_from_a_directory"):
    for m in re.finditer(r"world from frame recordings: worst centre error ([0-9.]+) mm, rotation ([0-9.]+)°", open(f).read()):
        add("world from frame recordings centre mm", float(m[1]))
        add("world from frame recordings rotation deg", float(m[2]))

for f in logs("calibrate_cli.intrinsics_from_chessboard_and_circle_grid_images"):
    for m in re.finditer(r"(cam[01]): .*worst relative error ([0-9.]+) %", open(f).read()):
        add(("chessboard" if m[1] == "cam0" else "circle grid") + " intrinsics worst %", float(m[2]))

for f in logs("calibrate_cli.wand_recovers_the_rig") + logs("calibrate_cli.world_"):
    for m in re.finditer(r"(wand CLI|world floor CLI|world CLI): worst centre error ([0-9.]+) mm, rotation ([0-9.]+)°", open(f).read()):
        add(m[1] + " centre mm", float(m[2]))
        add(m[1] + " rotation deg", float(m[3]))

for f in logs("run_servo.the_sim_gantry_closed_loop"):
    for line in open(f):
        for tag, name in (("closed: ", "run closed"), ("open: ", "run open (1°/5 mm file)"), ("register: ", "run open (measured registration)")):
            if tag + "{" in line:
                s = json_after(line, tag)
                add(name + " true RMS mm", s["tracking_error_mm"]["rms_mm"])
                add(name + " true mean mm", s["tracking_error_mm"]["mean_mm"])
                add(name + " vision RMS mm", s["vision_error_mm"]["rms_mm"])

for f in logs("demo.demo_runs_with"):
    for line in open(f):
        m = re.search(r"(\d) cameras: (\{.*\})\s*$", line)
        if not m:
            continue
        s = json.loads(m[2])
        n = s["cameras"]
        a = s["accuracy"]
        servo = "servo" if s.get("servo") else "no servo"
        add(f"demo {n} cams ({servo}) rms_error_mm", s["rms_error_mm"])
        if a.get("free_samples"):
            add(f"demo {n} cams ({servo}) missed share %", 100.0 * a["missed"] / a["free_samples"])
        if s.get("servo_rms_mm") is not None:
            add(f"demo {n} cams servo_rms_mm", s["servo_rms_mm"])
        if n == 4 and s.get("rigid_body_rms_mm") is not None:
            add("demo 4 cams rigid_body_rms_mm", s["rigid_body_rms_mm"])
            add("demo 4 cams rigid_body_rms_deg", s["rigid_body_rms_deg"])

for f in logs("servo_quadrotor.two_vehicles_fly_the_waypoint_tour"):
    s = pretty_json(f)
    if s is None:
        continue
    for v in s["vehicles"]:
        g = v["gains"]
        add(f"tour {g} tour_rms_mm", v["tour_rms_mm"])
        add(f"tour {g} gust_peak_mm", v["gust_peak_mm"])
        if v["gust_recovery_s"] is not None:
            add(f"tour {g} gust_recovery_s", v["gust_recovery_s"])
        add(f"tour {g} hover_rms_mm", v["hover_rms_mm"])

for f in logs("servo_cartesian.closed_loop_follows_a_moving_target"):
    for line in open(f):
        m = re.search(r"(open|closed) circle: (\{.*\})\s*$", line)
        if m:
            s = json.loads(m[2])
            add(f"circle {m[1]} steady_state_error_mm", s["steady_state_error_mm"])
            add(f"circle {m[1]} rms_tracking_error_mm", s["rms_tracking_error_mm"])
            add(f"circle {m[1]} target_travel_mm", s["target_travel_mm"])

print(f"| figure | runs | min | median | max | 3× max |")
print(f"|---|---|---|---|---|---|")
for name, v in figures.items():
    print(f"| {name} | {len(v)} | {min(v):.4g} | {statistics.median(v):.4g} | {max(v):.4g} | {3 * max(v):.4g} |")
