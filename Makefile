# The two commands: `make demo` (play the paper's scenario as a multi-process game)
# and `make test` (the whole suite). Both build .venv first if it is missing or stale.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
SEED   ?= 1
PYTEST_ARGS ?=

.PHONY: demo test test-fast lint play live fleet-paper batch bench venv clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench]'
	@echo "compiling the coverage kernels (numba, once per install; later processes load them from the cache)"
	$(PY) -c 'from protocol import scenario; from sim.game import play_in_process; play_in_process(scenario.load("deploy/scenarios/small.toml"), 1)'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/paper.toml --seed $(SEED) --out runs/paper-$(SEED)

# the whole suite, after the lint (ruff and mypy are part of the test: CI runs them). In two
# parts: all but the `serial` tests on two workers (pytest-xdist), then the `serial` ones (wall-
# clock asserts, real-time games: tests/conftest.py says which and why) alone, one at a time.
# `pytest` by itself runs the same tests one at a time. (Exit 5 is pytest's "no test selected":
# PYTEST_ARGS=tests/deploy has no serial test.)
XDIST ?= -n 2
test: lint
	$(PY) -m pytest $(XDIST) -m "not serial" $(PYTEST_ARGS) || test $$? -eq 5
	$(PY) -m pytest -m serial $(PYTEST_ARGS) || test $$? -eq 5

# everything except the slow tests (whole games, real processes, > ~2 s; `make test` and CI
# run them), in the same two parts: under a minute on 2 cores. The doctests of the packages run in both.
test-fast: $(STAMP)
	$(PY) -m pytest $(XDIST) -m "not slow and not serial" $(PYTEST_ARGS) || test $$? -eq 5
	$(PY) -m pytest -m "serial and not slow" $(PYTEST_ARGS) || test $$? -eq 5

# ruff (rules in pyproject.toml) and mypy (strict on protocol/, agents/, fusion/)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m mypy

play: $(STAMP)
	$(PY) -m sim play deploy/scenarios/paper.toml --seed $(SEED) --out runs/play-$(SEED)

# the paper game at real time x 2 with a live Foxglove view: open Foxglove, connect to ws://$(FOXGLOVE),
# import deploy/foxglove/layout.json
FOXGLOVE ?= 127.0.0.1:8765
live: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/paper.toml --seed $(SEED) --out runs/live-$(SEED) --realtime --speed 2 \
		--foxglove $(FOXGLOVE) --foxglove-linger 120

# the paper game with the whole fleet on MAVLink: six UGVs on simulated ArduRover, two UAVs on simulated
# PX4 (docs/fleet-games.md), at real time x $(FLEET_SPEED); then its slow test, which asserts on the outcome
FLEET_SPEED ?= 3
fleet-paper: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/paper.toml --seed $(SEED) --out runs/fleet-paper-$(SEED) \
		--ugv-link mavlink --uav-link mavlink --autopilot px4 --speed $(FLEET_SPEED) --no-gif
	MTT_FLEET_PAPER=1 $(PY) -m pytest tests/integration/test_fleet_games.py -k paper -p no:cacheprovider

batch: $(STAMP)
	$(PY) -m sim batch deploy/scenarios/paper.toml --seeds 20 --strategy paper,static,lawnmower,random \
		--out runs/batch-paper --resume

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache build *.egg-info
