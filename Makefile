# BeyondSight: `make demo` runs the main job, `make test` runs ruff and the tests.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
WORK ?= work
STAMP := $(VENV)/.installed
# the torch to install first: the CPU build by default (pip takes it from the local disk where it
# lies there); a CUDA build e.g. TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"
TORCH ?= torch==2.13.0

.PHONY: venv demo demo-small demo-quick test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned (TORCH): otherwise a dependency could pull a multi-GB CUDA build
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e '.[model,tracking,dev]'
	touch $(STAMP)

venv: $(STAMP)

# the large preset (160 scenes, 36-56 min on 2 cores from the committed rows under checkpoints/large/)
demo: $(STAMP)
	$(BIN)/beyondsight demo --work-dir $(WORK)

# the 40-scene preset (about 10 min, rows under checkpoints/)
demo-small: $(STAMP)
	$(BIN)/beyondsight demo --preset small --work-dir $(WORK)-small

demo-quick: $(STAMP)
	$(BIN)/beyondsight demo --quick --work-dir $(WORK)-quick

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	# one worker per core; worksteal balances the few long end-to-end tests
	$(BIN)/pytest -n 2 --dist worksteal

# the same without the `slow` end-to-end tests (demo, persistence, overfit, kill -9, torchrun)
test-fast: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/pytest -n 2 --dist worksteal -m "not slow"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py
	$(BIN)/python benchmarks/bench_sensors.py
	$(BIN)/python benchmarks/bench_detection.py
	$(BIN)/python benchmarks/bench_extend.py
	$(BIN)/python benchmarks/bench_tolerance.py
	$(BIN)/python benchmarks/bench_eval.py
	$(BIN)/python benchmarks/bench_model.py
	$(BIN)/python benchmarks/bench_train.py

clean:
	rm -rf $(WORK) .pytest_cache
