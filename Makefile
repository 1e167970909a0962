# The README's commands. Each target sets up what it needs first (scripts/setup.sh is
# idempotent and takes a few seconds when nothing changed).
SHELL := /bin/bash
ENV := source scripts/env.sh
OUT ?= runs/demo
PYTEST_ARGS ?=
# make test runs the test files on this many pytest-xdist workers (0: in this process, one
# test at a time); each worker has its own half of the test domain ids.
PYTEST_WORKERS ?= 2

.PHONY: setup demo test test-all lint bench-core bench bench-peer stress clean

setup:
	@bash scripts/setup.sh

demo: setup
	@echo "[make demo] running config/scenarios/s3_bimodal.yaml (20 robots, lockstep) into $(OUT)"
	@rm -rf $(OUT)
	@$(ENV) && coverage run config/scenarios/s3_bimodal.yaml --out $(OUT)
	@echo "[make demo] drawing the run's figures and its animation from the bag"
	@$(ENV) && coverage analyze $(OUT) --video > /dev/null
	@echo "[make demo] the swarm: $$(ls $(OUT)/figures/run.* | head -1) (animation)," \
	  "$(OUT)/figures/*.png (figures)"
	@echo "[make demo] numbers: $(OUT)/summary.json, $(OUT)/metrics.csv; the bag: $(OUT)/bag"

test: setup
	@echo "[make test] lint, then pytest on $(PYTEST_WORKERS) workers (the core without ROS, and real ROS 2 processes)"
	@$(ENV) && ruff check coverage_agents coverage_sim test && mypy && \
	  python -m pytest -q -p no:cacheprovider -m 'not slow' -n $(PYTEST_WORKERS) --dist loadfile \
	  --durations=15 $(PYTEST_ARGS) test

# Every test, the slow ones too (velocity robots at the paper's scale in both modes, 35
# processes on localhost, the bench's real-time table and peer, the reproduction report), one
# at a time: the slow ones run at the paper's scale and want the whole machine.
test-all: setup
	@$(ENV) && ruff check coverage_agents coverage_sim test && mypy && \
	  python -m pytest -q -p no:cacheprovider -n 0 $(PYTEST_ARGS) test

lint: setup
	@$(ENV) && ruff check coverage_agents coverage_sim test

bench-core: setup
	@$(ENV) && python -m coverage_agents.core.bench_core

bench: setup
	@$(ENV) && coverage bench --out runs/bench

# The peer of table 6 (CoverageControl's wheel, C++ core only: no torch); not part of the
# default install or the test suite.
PEER ?= coverage-control==1.3.1
bench-peer: setup
	@$(ENV) && pip install --no-deps '$(PEER)' && coverage bench --out runs/bench --only 6

# 30 back-to-back 20-robot runs while another goes on beside: every bag closed, counts exact.
stress: setup
	@$(ENV) && python -m coverage_sim.tools.stress --out runs/stress

clean:
	rm -rf build install log .venv runs
