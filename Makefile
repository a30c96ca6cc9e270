# The capsubot workspace. `make demo` runs the main job, `make test` the lint
# and every test; both set the workspace up first (scripts/setup.sh, idempotent).
SHELL := /bin/bash
.DEFAULT_GOAL := help

.PHONY: help setup lint test test-fast demo bench lock clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-9s %s\n", $$1, $$2}'

setup:  ## venv with pinned wheels, CMake path rewrite, colcon build
	@bash scripts/setup.sh

lint: setup  ## ruff (lint, import order) and mypy (the pure modules)
	@bash scripts/lint.sh

test: setup  ## lint, then every test (unit, nodes over DDS, end to end)
	@bash scripts/test.sh $(PYTEST_ARGS)

test-fast: setup  ## lint, then the unit layer alone (src/*/test: no ROS graph)
	@bash scripts/test.sh src $(PYTEST_ARGS)

demo: setup  ## the suite in simulated time driven through a velocity profile, recorded and analysed
	@bash scripts/demo.sh $(DEMO_ARGS)

bench: setup  ## benchmarks; JSON and tables in bench/results/
	@bash scripts/bench.sh $(BENCH_ARGS)

lock:  ## re-resolve requirements.txt into constraints.txt (fresh venv)
	@bash scripts/lock.sh

clean:  ## remove build products (keeps .venv)
	rm -rf build install log
	rm -f .venv/.capsubot-stamps/build
