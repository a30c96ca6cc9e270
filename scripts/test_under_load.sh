#!/usr/bin/env bash
# The whole test suite beside N busy-loop processes (default 2), to show that no test
# depends on how busy the machine is (issue 21: 3 runs of 3 must pass beside 2 busy loops on
# 2 cores). Not part of CI. Usage:
#   bash scripts/test_under_load.sh [N] [RUNS] [pytest arguments...]
# Each run is `make test` (lint and every test); the busy loops run at normal priority for
# the whole time and are stopped at the end, also on Ctrl-C. Prints one line per run and a
# summary; exits 0 only when every run passed.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
busy=${1:-2}
runs=${2:-1}
shift $(( $# > 2 ? 2 : $# ))

loops=()
stop_loops() {
  for pid in "${loops[@]}"; do kill "$pid" 2>/dev/null || true; done
  wait "${loops[@]}" 2>/dev/null || true
}
trap stop_loops EXIT
for _ in $(seq 1 "$busy"); do
  bash -c 'while :; do :; done' &
  loops+=($!)
done
echo "[load] $busy busy loop(s): ${loops[*]}; load average $(cut -d' ' -f1-3 /proc/loadavg)"

failed=0
for run in $(seq 1 "$runs"); do
  start=$(date +%s)
  log=$(mktemp "${TMPDIR:-/tmp}/capsubot-test-under-load.XXXXXX")
  if make test PYTEST_ARGS="$*" > "$log" 2>&1; then result=passed; else result=FAILED; failed=$((failed + 1)); fi
  echo "[load] run $run of $runs: $result in $(( $(date +%s) - start )) s," \
       "load average $(cut -d' ' -f1-3 /proc/loadavg); $(grep -E '^=+ .*(passed|failed|error)' "$log" | tail -1)"
  echo "[load]   log: $log"
done
echo "[load] $((runs - failed)) of $runs run(s) passed beside $busy busy loop(s)"
[ "$failed" -eq 0 ]
