#!/usr/bin/env bash
# Runs the lint and type check (scripts/lint.sh), then every test of the
# workspace with pytest: package unit tests (src/*/test) and cross-package
# tests (tests/). Extra arguments go to pytest (`-n 0` runs in one process).
# The test files run on two workers (pytest-xdist, a file per worker at a time):
# most of the suite waits on DDS and on other processes rather than computing,
# and the end-to-end tests run in lockstep, so sharing the machine changes
# their duration, not their result.
# Each run and each worker gets its own ROS_DOMAIN_ID (see conftest.py); DDS
# stays on loopback. The 15 slowest tests are listed at the end (the suite aims at 10 min).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck disable=SC1091
source env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
bash scripts/lint.sh
exec python -m pytest -n 2 --dist loadfile --durations=15 "$@"
