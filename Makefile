# Two commands on a fresh machine: `make demo` and `make test` (each creates .venv when needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo

.PHONY: demo test test-fast lint typecheck bench clean install

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,learn]'
	@# Debian's chromium renders the leaderboard page in a test (which skips, saying so, without it)
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
		{ apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1 || \
		  { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; }; }; } || \
		echo "chromium not installed: the leaderboard rendering test will skip"
	touch $(STAMP)

install: $(STAMP)

## demo: synthesise a 30 s drive (ROS1 bag, calib, truth), ingest it, make depth and loop ground truth, verify;
## train DarkSLAM's cpu-small presets on it (DarkSLAM's first 300 steps: minutes), run the SLAM system,
## score it, and print its row beside the paper's reported rows
demo: $(STAMP)
	$(BIN)/thermalbench synth $(DEMO)/drive --format ros1 --duration 30 --seed 0 --overwrite
	rm -rf $(DEMO)/dataset
	$(BIN)/thermalbench ingest $(DEMO)/drive/recording.bag --calib $(DEMO)/drive/calib.yaml \
		--out $(DEMO)/dataset --sequence synth_day_01 --jobs 2
	$(BIN)/thermalbench loops $(DEMO)/dataset/synth_day_01
	$(BIN)/thermalbench verify $(DEMO)/dataset
	rm -rf $(DEMO)/darkslam $(DEMO)/loopnet $(DEMO)/submission $(DEMO)/results.db
	$(BIN)/thermalbench train darkslam --dataset $(DEMO)/dataset --preset cpu-small --out $(DEMO)/darkslam \
		--max-steps 300
	$(BIN)/thermalbench train loopnet --dataset $(DEMO)/dataset --preset cpu-small --out $(DEMO)/loopnet
	$(BIN)/thermalbench run darkslam --dataset $(DEMO)/dataset --sequence synth_day_01 \
		--weights $(DEMO)/darkslam --set loop_weights=$(DEMO)/loopnet --set depth_every=10 \
		--out $(DEMO)/submission
	$(BIN)/thermalbench score $(DEMO)/submission --dataset $(DEMO)/dataset --db $(DEMO)/results.db
	$(BIN)/thermalbench leaderboard --db $(DEMO)/results.db --reported leaderboard/reported --format md \
		--out $(DEMO)/leaderboard.md
	@awk '/^## /{p=/^## Trajectory/} p' $(DEMO)/leaderboard.md
	$(BIN)/thermalbench leaderboard --db $(DEMO)/results.db --reported leaderboard/reported --format html \
		--out $(DEMO)/leaderboard.html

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
	rm -rf $(VENV) $(DEMO) .pytest_cache
