# Two commands on a fresh machine: `make demo` and `make test` (each creates .venv when needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo
# every dependency, direct and transitive, exact and hashed (make lock remakes it from pyproject.toml)
LOCK   := requirements.lock
# the installer and the lock's maker are pinned too: an unpinned tool moves under a tree that did not change
PIP_VERSION       := 26.3.1
PIP_TOOLS_VERSION := 7.7.0
UV_VERSION        := 0.13.15
# uv installs the lock (downloads and bytecode in parallel: about half of pip's time). It reads none of pip's
# configuration, so the folder of local wheels pip is set up with (where the CPU build of torch lies) is handed on;
# the hashes in the lock let nothing else in.
FIND_LINKS ?= $(or $(PIP_FIND_LINKS),$(shell $(PYTHON) -m pip config get global.find-links 2>/dev/null))
LOCKVENV          := .venv-lock

.PHONY: demo paper test test-slow test-all lint typecheck lockcheck lock bench clean install

## install: .venv from requirements.lock alone (hash-checked, no resolution), then the package itself without deps
$(STAMP): pyproject.toml $(LOCK)
	@$(PYTHON) tools/lock.py check
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet pip==$(PIP_VERSION) uv==$(UV_VERSION)
	$(BIN)/uv pip install --quiet --python $(BIN)/python --no-deps --require-hashes --compile-bytecode \
		$(foreach d,$(FIND_LINKS),--find-links $(d)) -r $(LOCK)
	$(BIN)/uv pip install --quiet --python $(BIN)/python --no-deps --no-build-isolation --compile-bytecode -e .
	$(BIN)/uv pip check --python $(BIN)/python
	@# Debian's chromium renders the leaderboard page in a test (which skips, saying so, without it);
	@# NO_APT=1 leaves the system alone
	@command -v chromium >/dev/null 2>&1 || [ -n "$(NO_APT)" ] || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
		{ apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1 || \
		  { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; }; }; } || \
		echo "chromium not installed: the leaderboard rendering test will skip"
	@# and Debian's postgresql, whose initdb and pg_ctl the server's PostgreSQL tests start a throwaway cluster with
	@# (its own service is not started)
	@ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || [ -n "$(NO_APT)" ] || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
		{ apt-get install -y -qq --no-install-recommends postgresql >/dev/null 2>&1 || \
		  { apt-get update -qq && apt-get install -y -qq --no-install-recommends postgresql >/dev/null; }; }; } || \
		echo "postgresql not installed: the server's PostgreSQL tests will skip"
	touch $(STAMP)

install: $(STAMP)

## demo: a small reproduction (thermalbench reproduce --preset demo): synthesise the drives (ROS1 bags), ingest them,
## label loops, train DarkSLAM and the baselines that train in minutes (100 steps), run and score them on one test
## trajectory and one depth sequence beside the constant-velocity floor; a progress line per stage, then its own
## table and what it says (under 10 minutes on 2 idle cores: 348 s on 2026-12-22's host; a line at least every 25 s;
## a rerun reuses every finished stage in demo/stages)
demo: $(STAMP)
	$(BIN)/thermalbench reproduce --benchmark synthetic-ltd --preset demo --out $(DEMO) --jobs 2

## paper: the cpu-small reproduction (every method, the four tables and the report in paper/; see docs/reproduce.md)
paper: $(STAMP)
	$(BIN)/thermalbench reproduce --benchmark synthetic-ltd --preset cpu-small --out paper --jobs 2

## test: the lock check, lint, types, then the fast tier: every test not marked slow (pytest's "no tests collected"
## counts as a failure)
test: lockcheck lint typecheck
	@$(BIN)/python -m pytest -q -m "not slow" --durations=20; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: no tests were collected"; exit 1; fi; exit $$rc

## test-slow: the slow tier: training, the LiDAR-GNSS fusion, multi-drive ingests, the reproduction, the fuzz
test-slow: $(STAMP)
	@$(BIN)/python -m pytest -q -m slow --durations=20; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-slow: no tests were collected"; exit 1; fi; exit $$rc

## test-all: both tiers, as CI runs them
test-all: test test-slow

## lockcheck: requirements.lock was made from pyproject.toml as it is (the standard library alone: runs before an install)
lockcheck:
	@$(PYTHON) tools/lock.py check

## lock: remake requirements.lock after a change to pyproject.toml's dependencies; the pins that still fit are kept
## (UPGRADE=1: the newest versions pyproject.toml allows). Commit the lock with the change.
lock:
	$(PYTHON) -m venv $(LOCKVENV)
	$(LOCKVENV)/bin/python -m pip install --quiet pip==$(PIP_VERSION) pip-tools==$(PIP_TOOLS_VERSION)
	$(PYTHON) tools/lock.py compile --pip-compile $(LOCKVENV)/bin/pip-compile $(if $(UPGRADE),--upgrade)

lint: $(STAMP)
	$(BIN)/ruff check thermalbench baselines tests tools benchmarks

## typecheck: strict mypy on the toolkit, the default level on the methods
typecheck: $(STAMP)
	$(BIN)/mypy --strict thermalbench
	$(BIN)/mypy baselines

## bench: speed benchmarks (scripts, not timed tests); see benchmarks/README.md
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_synth.py
	$(BIN)/python benchmarks/bench_score.py

clean:
	rm -rf $(VENV) $(LOCKVENV) $(DEMO) paper .pytest_cache
