#!/usr/bin/env bash
# Re-resolves requirements.txt in a throw-away venv and writes the exact
# versions to constraints.txt. Run when a dependency is added on purpose.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3.11 -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install --quiet -r "$root/requirements.txt"
# What ../shared/ros2cli/install.sh installs for the tests' ROS tools, pinned here too.
"$tmp/venv/bin/pip" install --quiet osrf-pycommon psutil importlib-metadata wheel
"$tmp/venv/bin/pip" freeze --all > "$root/constraints.txt"
echo "wrote $root/constraints.txt"
