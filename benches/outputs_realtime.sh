#!/bin/bash
# The A/B of docs/LATENCY.md, "The output threads": `ocellus run` on the demo's rig with a
# NatNet and a VRPN output read by libmotioncapture's clients, under four [realtime]
# sections, interleaved ROUNDS times; prints each run's tracks → sent figures.
#
#   cargo build --release && pip install -r tests/python/requirements.txt
#   sudo benches/outputs_realtime.sh [SECONDS=90] [ROUNDS=2]   # root: SCHED_FIFO, mlockall
set -euo pipefail
secs=${1:-90}; rounds=${2:-2}
root=$(cd "$(dirname "$0")/.." && pwd)
exe=$root/target/release/ocellus
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
"$exe" demo --seconds 1 --no-servo --rig-dir "$work/gen" > /dev/null 2>&1
run() { # LABEL PYTHON-DICT-OF-REALTIME-OVERRIDES
  local d=$work/$1; mkdir -p "$d"; cp "$work/gen/calibration.toml" "$d/"
  python3 - "$work/gen/rig.toml" "$d/rig.toml" "$2" <<'P'
import sys, toml
r = toml.load(sys.argv[1])
for k, v in eval(sys.argv[3] or "{}").items():
    if isinstance(v, dict): r["realtime"].setdefault(k, {}).update(v)
    else: r["realtime"][k] = v
r["outputs"] = [{"kind": "natnet", "command_port": 25510, "data_port": 25511},
                {"kind": "vrpn", "port": 23883}]
toml.dump(r, open(sys.argv[2], "w"))
P
  "$exe" run --rig "$d/rig.toml" --seconds "$secs" --summary "$d/summary.json" > "$d/run.out" 2> "$d/run.err" &
  local pid=$!; sleep 3
  python3 "$root/tests/python/outputs_client.py" optitrack 127.0.0.1 25510 $((secs - 6)) > "$d/c1.out" 2>&1 &
  python3 "$root/tests/python/outputs_client.py" vrpn 127.0.0.1:23883 $((secs - 6)) > "$d/c2.out" 2>&1 &
  wait $pid; wait
  python3 - "$1" "$d/summary.json" <<'P'
import json, sys
l = json.load(open(sys.argv[2]))["latency_us"]
f = lambda k: "/".join(str(int(l[k][x])) for x in ("p50", "p99", "p999", "max"))
print(f"{sys.argv[1]:<14} natnet {f('tracks_to_natnet'):<22} vrpn {f('tracks_to_vrpn'):<22} "
      f"received→tracks {f('received_to_tracks')}")
P
}
RT='"lock_memory": True, "capture": {"priority": 80}, "fusion": {"priority": 70}'
for i in $(seq "$rounds"); do
  run "defaults$i" ""
  run "rt$i" "{$RT}"
  run "rt+outputs$i" "{$RT, \"outputs\": {\"priority\": 60}}"
  run "rt+out+idle$i" "{$RT, \"outputs\": {\"priority\": 60}, \"cpu_latency_us\": 0}"
done
