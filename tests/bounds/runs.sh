#!/usr/bin/env bash
# Runs the tests whose accuracy bounds are set from measured distributions N times each
# (the debug test binaries, as CI runs them; run it while the machine is as busy as CI),
# keeping every run's output in OUT; then `python3 tests/bounds/summarise.py OUT` prints
# each figure's distribution and 3x its worst. Build first: cargo test --workspace --no-run
set -u
N=${N:-20}
OUT=${OUT:-/tmp/ocellus-bounds}
mkdir -p "$OUT"
cd "$(dirname "$0")/../.."
bin() { ls -t target/debug/deps/"$1"-* | grep -v '\.d$' | head -1; }
tests=(
  "servo_quadrotor hovers_through_the_pipeline"
  "servo_quadrotor two_vehicles_fly_the_waypoint_tour"
  "servo_cartesian closed_loop_follows_a_moving_target"
  "calibrate_inputs wand_calibration_live_from_the_capture_processes"
  "calibrate_inputs wand_calibration_from_a_session"
  "calibrate_inputs world_frame_from_a_directory"
  "calibrate_cli intrinsics_from_chessboard_and_circle_grid_images"
  "calibrate_cli wand_recovers_the_rig"
  "calibrate_cli world_"
  "run_servo the_sim_gantry_closed_loop"
  "demo demo_runs_with"
)
for i in $(seq 1 "$N"); do
  for t in "${tests[@]}"; do
    set -- $t
    s=$(date +%s)
    "$(bin "$1")" "$2" --nocapture --test-threads=1 > "$OUT/$1.$2.$i.log" 2>&1
    echo "$i $1 $2 rc=$? $(( $(date +%s) - s ))s" >> "$OUT/runs.txt"
  done
done
