# Two commands on a fresh machine: `make demo` and `make test` (each creates .venv when needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo

.PHONY: demo paper test test-fast lint typecheck bench clean install

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,learn,ray,onnx,openvino,server]'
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
## label loops, train DarkSLAM and the baselines that train in minutes (300 steps), run and score them on one test
## trajectory and one depth sequence beside the constant-velocity floor; a progress line per stage, then its own
## table and what it says (about 10 minutes on 2 idle cores; a rerun reuses every finished stage in demo/stages)
demo: $(STAMP)
	$(BIN)/thermalbench reproduce --benchmark synthetic-ltd --preset demo --out $(DEMO) --jobs 2

## paper: the cpu-small reproduction (every method, the four tables and the report in paper/; see docs/reproduce.md)
paper: $(STAMP)
	$(BIN)/thermalbench reproduce --benchmark synthetic-ltd --preset cpu-small --out paper --jobs 2

## test: lint, types, then the whole test suite (pytest's "no tests collected" counts as a failure)
test: lint typecheck
	@$(BIN)/python -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: no tests were collected"; exit 1; fi; exit $$rc

## test-fast: the tests not marked slow (about a third of the suite's time)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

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
	rm -rf $(VENV) $(DEMO) paper .pytest_cache
