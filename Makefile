# raytold_jax — every entry point. `make test` builds the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

PRESET ?= cpu
RUN_DIR ?= runs/$(PRESET)
METHOD ?= raytold
ALPHA ?=
SUITE ?= paper
PERCEPTION ?= simulator
SEEDS ?=
CKPT ?=
FORCE ?=
BENCH_OUT ?= runs/bench_gpu

.PHONY: setup test test-slow test-all lint format train eval reproduce bench bench-env \
	bench-plan bench-train bench-raytold bench-roofline bench-gpu bench-distributed clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# `make test` leaves out the checks marked slow (full-size planners, long runs; see
# docs/testing.md); `make test-slow` runs only those (pytest's exit code 5, "no tests collected",
# counts as a pass there: nothing may be marked slow), `make test-all` everything.
# Two pytest workers (pytest-xdist), one test file each at a time: XLA compiles a program on
# one thread, so the second core halves the wall time, and a file's shared fixtures compile once.
PYTEST := $(PY) -m pytest tests -n 2 --dist loadfile --no-loadscope-reorder

# The unit tests compile with XLA's optimisations off (--xla-fast-compile, tests/conftest.py):
# compiling is most of their time. `make test-slow` compiles optimised: the long runs and the
# bit-for-bit fixture check (which also runs in a fresh process) are there.
test: $(STAMP)
	$(PYTEST) -m "not slow" --xla-fast-compile

test-slow: $(STAMP)
	$(PYTEST) -m slow || [ $$? -eq 5 ]

test-all: $(STAMP)
	$(PYTEST)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests experiments benchmarks
	$(VENV)/bin/ruff format --check src tests experiments benchmarks

format: $(STAMP)
	$(VENV)/bin/ruff format src tests experiments benchmarks
	$(VENV)/bin/ruff check --fix src tests experiments benchmarks

train: $(STAMP)
	$(PY) -m raytold_jax.train --preset $(PRESET) --run-dir $(RUN_DIR)

eval: $(STAMP)
	$(PY) -m raytold_jax.evaluate --method $(METHOD) $(if $(ALPHA),--alpha $(ALPHA)) --suite $(SUITE) \
		--perception $(PERCEPTION) $(if $(SEEDS),--seeds $(SEEDS)) $(if $(CKPT),--ckpt $(CKPT))

reproduce: $(STAMP)
	$(PY) experiments/reproduce.py $(if $(CKPT),--ckpt $(CKPT)) $(if $(FORCE),--force)

bench: bench-env bench-plan bench-train bench-raytold bench-roofline

bench-env: $(STAMP)
	$(PY) benchmarks/bench_env.py

bench-plan: $(STAMP)
	$(PY) benchmarks/bench_plan.py

bench-train: $(STAMP)
	$(PY) benchmarks/bench_train.py

bench-raytold: $(STAMP)
	$(PY) benchmarks/bench_raytold.py

bench-distributed: $(STAMP)
	$(PY) benchmarks/bench_distributed.py

# On a GPU machine whose Python already has a CUDA jax and the dependencies: no venv, no network.
bench-gpu:
	PYTHONPATH=src $(PYTHON) benchmarks/bench_gpu.py --out $(BENCH_OUT)

bench-roofline: $(STAMP)
	$(PY) benchmarks/bench_roofline.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
