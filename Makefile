# The two commands: `make demo` (play the paper's scenario as a multi-process game)
# and `make test` (the whole suite). Both build .venv first if it is missing or stale.
# .venv is installed from the lock (requirements-lock.txt: every package, pinned, with hashes);
# `make lock` recompiles the lock after pyproject.toml changed, `make test-latest` runs the suite
# on the newest versions pyproject.toml's ranges allow, in .venv-latest.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
LOCK   := requirements-lock.txt
SEED   ?= 1
PYTEST_ARGS ?=

.PHONY: demo test test-fast test-latest suite lint check-lock lock play live fleet-paper batch bench venv clean \
	field-rehearsal

# one line and a non-zero exit when pyproject.toml and the lock disagree (CI runs it first)
check-lock:
	@$(PYTHON) tools/lock.py check

$(STAMP): pyproject.toml $(LOCK) requirements-build.in
	@$(PYTHON) tools/lock.py check
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	@echo "compiling the coverage kernels (numba, once per install; later processes load them from the cache)"
	$(PY) -c 'from protocol import scenario; from sim.game import play_in_process; play_in_process(scenario.load("deploy/scenarios/small.toml"), 1)'
	@touch $(STAMP)

# recompile the lock from pyproject.toml and requirements-build.in with pip-tools (in .venv-lock):
# pins already in the lock are kept where they still fit; `make lock LOCK_ARGS=--upgrade` takes the
# newest versions the ranges allow. pip-compile reads pip's own configuration (index URLs).
LOCKVENV  ?= .venv-lock
LOCK_ARGS ?=
lock:
	@test -x $(LOCKVENV)/bin/pip-compile || { $(PYTHON) -m venv $(LOCKVENV) && $(LOCKVENV)/bin/pip install --quiet 'pip-tools==7.7.0'; }
	$(LOCKVENV)/bin/pip-compile --quiet --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url \
		--no-emit-find-links --extra test --extra bench $(LOCK_ARGS) -o $(LOCK) pyproject.toml requirements-build.in
	$(PYTHON) tools/lock.py stamp

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/paper.toml --seed $(SEED) --out runs/paper-$(SEED)

# the whole suite, after the lint (ruff and mypy are part of the test: CI runs them). In two
# parts: all but the `serial` tests on two workers (pytest-xdist), then the `serial` ones (wall-
# clock asserts, real-time games: tests/conftest.py says which and why) alone, one at a time.
# `pytest` by itself runs the same tests one at a time. (Exit 5 is pytest's "no test selected":
# PYTEST_ARGS=tests/deploy has no serial test.) `suite` runs it in $(VENV) as it is, installing nothing.
# --dist loadgroup: the tests of one xdist_group run on one worker, one after the other (the paper fleet
# games: never two 27-process games at once)
XDIST ?= -n 2 --dist loadgroup
test: check-lock $(STAMP)
	@$(MAKE) --no-print-directory suite

suite:
	$(VENV)/bin/ruff check .
	$(PY) -m mypy
	$(PY) -m pytest $(XDIST) -m "not serial" $(PYTEST_ARGS) || test $$? -eq 5
	$(PY) -m pytest -m serial $(PYTEST_ARGS) || test $$? -eq 5

# tomorrow's breakage, today: the newest versions pyproject.toml's ranges allow, in a fresh
# .venv-latest, then the whole suite there. Not part of CI. $(LATEST)/versions.txt says what ran.
LATEST ?= .venv-latest
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip setuptools wheel
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[test,bench]'
	$(LATEST)/bin/python -m pip freeze --exclude-editable > $(LATEST)/versions.txt
	@echo "newest allowed versions, differences from the lock:"; $(PYTHON) tools/lock.py diff $(LATEST)/versions.txt
	@$(MAKE) --no-print-directory suite VENV=$(LATEST)

# everything except the slow tests (whole games, real processes, > ~2 s; `make test` and CI
# run them), in the same two parts: under a minute on 2 cores. The doctests of the packages run in both.
test-fast: $(STAMP)
	$(PY) -m pytest $(XDIST) -m "not slow and not serial" $(PYTEST_ARGS) || test $$? -eq 5
	$(PY) -m pytest -m "serial and not slow" $(PYTEST_ARGS) || test $$? -eq 5

# ruff (rules in pyproject.toml) and mypy (strict on protocol/, agents/, fusion/)
lint: check-lock $(STAMP)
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
# PX4 (docs/fleet-games.md), at real time x $(FLEET_SPEED); then its two slow tests (UAVs on ArduCopter, on
# PX4; part of make test too), which assert on the outcome
FLEET_SPEED ?= 3
fleet-paper: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/paper.toml --seed $(SEED) --out runs/fleet-paper-$(SEED) \
		--ugv-link mavlink --uav-link mavlink --autopilot px4 --speed $(FLEET_SPEED) --no-gif
	$(PY) -m pytest tests/integration/test_fleet_games.py -k paper -p no:cacheprovider

batch: $(STAMP)
	$(PY) -m sim batch deploy/scenarios/paper.toml --seeds 20 --strategy memory-greedy-rate,memory-greedy,paper-memory,paper,random \
		--out runs/batch-paper --resume

# a game with no sim world (docs/external-world.md): every vehicle on a simulated autopilot (UGVs
# ArduRover, UAVs ArduCopter), the emulated detector (its own process) as every sensor's camera,
# the clock at real time x SPEED;
# captures declared by the UGVs, metrics.json from the detector's truth log
# (FIELD_ARGS: more deploy.launch flags, e.g. --router tcp/127.0.0.1:7450 --mavlink-base-port 5860 beside another game)
SPEED ?= 4
FIELD_ARGS ?=
field-rehearsal: $(STAMP)
	$(PY) -m deploy.launch deploy/scenarios/small.toml --seed $(SEED) --out runs/field-rehearsal-$(SEED) \
		--world external --emulate-detectors --ugv-link mavlink --uav-link mavlink --speed $(SPEED) $(FIELD_ARGS)

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(LATEST) $(LOCKVENV) runs .pytest_cache build *.egg-info
