#!/usr/bin/env bash
# Runs the benchmarks in bench/ one after the other (they share 2 cores, so
# never in parallel). Each writes bench/results/<name>.json and prints a
# short table; docs/performance.md is then regenerated from all the results.
# `make bench BENCH_ARGS=bench/bench_map.py` runs one.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck disable=SC1091
source env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((201 + $$ % 30))}
# The benchmarks use the tests' helpers (tests/support, as pytest.ini's pythonpath does).
export PYTHONPATH="$root/tests${PYTHONPATH:+:$PYTHONPATH}"
mkdir -p bench/results
if [ "$#" -gt 0 ]; then benches=("$@"); else benches=(bench/bench_*.py); fi
for bench in "${benches[@]}"; do
  echo "== $bench"
  python "$bench"
done
python scripts/generate_performance_docs.py
