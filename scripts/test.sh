#!/usr/bin/env bash
# Runs the lint and type check (scripts/lint.sh), then every test of the
# workspace with pytest: package unit tests (src/*/test) and cross-package
# tests (tests/). Extra arguments go to pytest.
# Each run gets its own ROS_DOMAIN_ID (see conftest.py); DDS stays on loopback.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck disable=SC1091
source env.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
bash scripts/lint.sh
exec python -m pytest "$@"
