#!/usr/bin/env bash
# Lint and type check of the workspace (`make lint`; `make test` runs it first):
#   ruff check: pycodestyle, pyflakes, import order, bugbear, pyupgrade, comprehensions (ruff.toml);
#   mypy: the pure modules, the ones without rclpy (mypy.ini).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck disable=SC1091
source env.sh
echo "[lint] ruff check"
ruff check .
echo "[lint] mypy"
mypy
