#!/bin/bash
# #17's "fusion does not pay for its outputs": `ocellus run` on the demo's rig with no
# output, then with NatNet, VRPN and ROS 2 outputs each read by a real client
# (libmotioncapture's OptiTrack and VRPN clients, rclpy), the rig's default [realtime],
# (or REALTIME's), interleaved ROUNDS times, in a network namespace of its own (DDS multicasts); prints
# received → tracks per run.
#
#   cargo build --release --features ros2 && pip install -r tests/python/requirements.txt
#   sudo OCELLUS_ROS2_PYTHON=V/bin/python benches/outputs_fusion_ab.sh [SECONDS=60] [ROUNDS=2]
#   REALTIME='{"cpu_latency_us": 0, "fusion": {"priority": 70}}' sudo … # [realtime] overrides
set -euo pipefail
secs=${1:-60}; rounds=${2:-2}
root=$(cd "$(dirname "$0")/.." && pwd)
exe=$root/target/release/ocellus
py=${OCELLUS_ROS2_PYTHON:?the interpreter with rclpy (tests/python/requirements-ros2.txt)}
work=$(mktemp -d); ns=ocellus-bench-$$
trap 'ip netns del "$ns" 2>/dev/null || true; rm -rf "$work"' EXIT
ip netns add "$ns"; ip netns exec "$ns" ip link set lo up
inns() { ip netns exec "$ns" "$@"; }
"$exe" demo --seconds 1 --no-servo --rig-dir "$work/gen" > /dev/null 2>&1
bodies=$(python3 -c "import toml,sys; print(' '.join(b['name'] for b in toml.load(sys.argv[1]).get('rigid_bodies', [])))" "$work/gen/rig.toml")
run() { # LABEL OUTPUTS(none|all)
  local d=$work/$1; mkdir -p "$d"; cp "$work/gen/calibration.toml" "$d/"
  python3 - "$work/gen/rig.toml" "$d/rig.toml" "$2" "${REALTIME:-}" <<'P'
import sys, toml
r = toml.load(sys.argv[1])
for k, v in eval(sys.argv[4] or "{}").items():
    if isinstance(v, dict): r["realtime"].setdefault(k, {}).update(v)
    else: r["realtime"][k] = v
r["outputs"] = [] if sys.argv[3] == "none" else [
    {"kind": "natnet", "command_port": 25510, "data_port": 25511},
    {"kind": "vrpn", "port": 23883},
    {"kind": "ros2", "domain_id": 42}]
toml.dump(r, open(sys.argv[2], "w"))
P
  inns "$exe" run --rig "$d/rig.toml" --seconds "$secs" --summary "$d/summary.json" > "$d/run.out" 2> "$d/run.err" &
  local pid=$!; sleep 3
  if [ "$2" = all ]; then
    inns python3 "$root/tests/python/outputs_client.py" optitrack 127.0.0.1 25510 $((secs - 6)) > "$d/c1.out" 2>&1 &
    inns python3 "$root/tests/python/outputs_client.py" vrpn 127.0.0.1:23883 $((secs - 6)) > "$d/c2.out" 2>&1 &
    # shellcheck disable=SC2086
    inns env ROS_DOMAIN_ID=42 "$py" "$root/tests/python/ros2_client.py" $((secs - 6)) $bodies > "$d/c3.out" 2>&1 &
  fi
  wait $pid; wait
  python3 - "$1" "$d/summary.json" <<'P'
import json, sys
l = json.load(open(sys.argv[2]))["latency_us"]
f = lambda k: "/".join(str(int(l[k][x])) for x in ("p50", "p99", "p999", "max"))
extra = "  ".join(f"{k} {f(k)}" for k in sorted(l) if k.startswith("tracks_to_"))
print(f"{sys.argv[1]:<8} received→tracks {f('received_to_tracks'):<22} {extra}")
P
}
for i in $(seq "$rounds"); do
  run "none$i" none
  run "all$i" all
done
