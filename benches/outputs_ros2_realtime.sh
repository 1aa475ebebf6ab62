#!/bin/bash
# The ROS 2 row of docs/LATENCY.md, "The output threads": `ocellus run` on the demo's rig
# with a ROS 2 output read by rclpy (tests/python/ros2_client.py), inside a network
# namespace of its own (DDS multicasts), under the [realtime] sections of
# benches/outputs_realtime.sh that matter for it, interleaved ROUNDS times.
#
#   cargo build --release --features ros2
#   python3 -m venv V && V/bin/pip install -r tests/python/requirements-ros2.txt
#   sudo OCELLUS_ROS2_PYTHON=V/bin/python benches/outputs_ros2_realtime.sh [SECONDS=60] [ROUNDS=2]
set -euo pipefail
secs=${1:-60}; rounds=${2:-2}
root=$(cd "$(dirname "$0")/.." && pwd)
exe=$root/target/release/ocellus
py=${OCELLUS_ROS2_PYTHON:?the interpreter with rclpy (tests/python/requirements-ros2.txt)}
work=$(mktemp -d); ns=ocellus-bench-$$
trap 'ip netns del "$ns" 2>/dev/null || true; rm -rf "$work"' EXIT
ip netns add "$ns"; ip netns exec "$ns" ip link set lo up
"$exe" demo --seconds 1 --no-servo --rig-dir "$work/gen" > /dev/null 2>&1
bodies=$(python3 -c "import toml,sys; print(' '.join(b['name'] for b in toml.load(sys.argv[1]).get('rigid_bodies', [])))" "$work/gen/rig.toml")
run() { # LABEL PYTHON-DICT-OF-REALTIME-OVERRIDES
  local d=$work/$1; mkdir -p "$d"; cp "$work/gen/calibration.toml" "$d/"
  python3 - "$work/gen/rig.toml" "$d/rig.toml" "$2" <<'P'
import sys, toml
r = toml.load(sys.argv[1])
for k, v in eval(sys.argv[3] or "{}").items():
    if isinstance(v, dict): r["realtime"].setdefault(k, {}).update(v)
    else: r["realtime"][k] = v
r["outputs"] = [{"kind": "ros2", "domain_id": 42}]
toml.dump(r, open(sys.argv[2], "w"))
P
  ip netns exec "$ns" "$exe" run --rig "$d/rig.toml" --seconds "$secs" --summary "$d/summary.json" > "$d/run.out" 2> "$d/run.err" &
  local pid=$!; sleep 3
  # shellcheck disable=SC2086
  ip netns exec "$ns" env ROS_DOMAIN_ID=42 "$py" "$root/tests/python/ros2_client.py" $((secs - 6)) $bodies > "$d/c.out" 2> "$d/c.err" &
  wait $pid; wait
  python3 - "$1" "$d/summary.json" <<'P'
import json, sys
l = json.load(open(sys.argv[2]))["latency_us"]
f = lambda k: "/".join(str(int(l[k][x])) for x in ("p50", "p99", "p999", "max"))
print(f"{sys.argv[1]:<14} ros2 {f('tracks_to_ros2'):<22} received→tracks {f('received_to_tracks')}")
P
}
RT='"lock_memory": True, "capture": {"priority": 80}, "fusion": {"priority": 70}, "outputs": {"priority": 60}'
for i in $(seq "$rounds"); do
  run "rt+outputs$i" "{$RT}"
  run "rt+out+idle$i" "{$RT, \"cpu_latency_us\": 0}"
done
