# BeyondSight: `make demo` runs the main job, `make test` runs ruff and the tests.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
WORK ?= work
STAMP := $(VENV)/.installed

.PHONY: venv demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned: the CPU build on this machine's disk; nothing may pull a CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[model,tracking,dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/beyondsight simulate --out $(WORK)/data --overwrite
	$(BIN)/beyondsight plot-scene --dataroot $(WORK)/data --version v1.0-sim --scene scene-0000 --out $(WORK)/scene-0000.png

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py

clean:
	rm -rf $(WORK) .pytest_cache
