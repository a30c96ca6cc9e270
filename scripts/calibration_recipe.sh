#!/usr/bin/env bash
# The calibration recipe of docs/calibration.md, end to end in simulated time, as one script:
# a "prototype" that differs from Table 1 is simulated (--sim-model), swept and recorded, the
# suite is stopped (the bag closed), the model is identified from the bag, its map built, the
# same prototype driven by the identified map (recorded) and the drive analysed. Every command
# is printed before it runs; OUT/summary.json has the figures (identified against the
# prototype's true parameters, commanded against achieved velocity), which docs/calibration.md
# quotes (scripts/generate_calibration_docs.py). tests/test_calibration_recipe.py runs it.
#
#   scripts/calibration_recipe.sh [OUT]     OUT: a new directory (default calibration_output)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
out=${1:-calibration_output}
if [ -e "$out" ]; then
  echo "calibration_recipe: $out exists: give a new directory (a recording is never overwritten)" >&2
  exit 2
fi
# shellcheck disable=SC1091
source "$root/env.sh" > /dev/null
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((101 + $$ % 50))}
mkdir -p "$out"
cd "$out"
: > steps.tsv
suite_pid=''

run() {  # print a step's command (to stderr), run it, note its wall time in steps.tsv
  echo "\$ $*" >&2
  local started=$SECONDS
  "$@"
  printf '%s\t%s\n' "$*" "$((SECONDS - started))" >> steps.tsv
}

start_suite() {  # `capsubot up ...` in the background (terminal 1); wait for "suite ready"
  local log=$1
  shift
  echo "\$ $*   (in the background; log: $out/$log)" >&2
  "$@" > "$log" 2>&1 &
  suite_pid=$!
  until grep -q 'suite ready' "$log"; do
    if ! kill -0 "$suite_pid" 2> /dev/null; then
      cat "$log" >&2
      echo "calibration_recipe: the suite did not come up" >&2
      exit 1
    fi
    sleep 0.2
  done
}

stop_suite() {  # Ctrl-C in terminal 1: output off, bag closed
  echo "\$ (Ctrl-C: capsubot up stops the suite and closes the bag)" >&2
  kill -INT "$suite_pid"
  wait "$suite_pid"
  suite_pid=''
}

trap '[ -n "$suite_pid" ] && kill -INT "$suite_pid" 2> /dev/null && wait "$suite_pid"' EXIT

# The prototype on the rail, here a model file the simulator plays: not Table 1.
cat > prototype.yaml << 'EOF'
description: a stand-in for the prototype, different from Table 1 (force, friction, coil)
model:
  F0: 1.38                  # N
  mu: 0.26
  coil_time_constant: 0.0025  # s
  force_gradient: 25.0      # 1/m
EOF

# 1. sweep the prototype and record it (terminal 1: the suite; terminal 2: the sweeps)
start_suite sweeps.log capsubot up --sim-time --real-time-factor max --sim-model prototype.yaml --record sweeps
run capsubot sweep --sim-time --period 0.06 --duties 0.1:0.9:0.2 --amplitude 12 --dwell 6
run capsubot sweep --sim-time --duty 0.3 --periods 0.03:0.15:0.03 --amplitude 12 --dwell 6
stop_suite
# 2. identify from the closed bag (a bag still being recorded is refused)
run capsubot identify sweeps --settle 3 --fit mu,F0,coil_time_constant,force_gradient --out robot.yaml
# 3. the map of the identified model, over the periods the sweeps measured
run capsubot map build --model robot.yaml --period-min 0.03 --period-max 0.15 --out robot_map.npz
# 4. drive the same prototype by the identified map, recorded (terminal 1, terminal 2)
start_suite drive.log capsubot up --sim-time --real-time-factor max --sim-model prototype.yaml --model robot.yaml \
  --map robot_map.npz --record drive
run capsubot drive --sim-time --profile +0.012:8,0:2,-0.012:8
stop_suite
# 5. commanded against achieved velocity of the drive (tables and plots in drive_analysis/)
run capsubot analyze drive --settle 3
python "$root/scripts/calibration_summary.py" . > summary.json
echo "calibration_recipe: the figures are in $out/summary.json; python scripts/generate_calibration_docs.py" \
  "--from $out/summary.json puts them into docs/calibration.md" >&2
