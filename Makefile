# raytold_jax — every entry point. `make test` builds the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

PRESET ?= cpu
RUN_DIR ?= runs/$(PRESET)
METHOD ?= raytold
ALPHA ?= 0.1
SUITE ?= paper
PERCEPTION ?= simulator
SEEDS ?=
CKPT ?=

.PHONY: setup test lint format train eval reproduce table bench bench-env bench-plan bench-train \
	bench-raytold bench-roofline clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest tests

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests experiments benchmarks
	$(VENV)/bin/ruff format --check src tests experiments benchmarks

format: $(STAMP)
	$(VENV)/bin/ruff format src tests experiments benchmarks
	$(VENV)/bin/ruff check --fix src tests experiments benchmarks

train: $(STAMP)
	$(PY) -m raytold_jax.train --preset $(PRESET) --run-dir $(RUN_DIR)

eval: $(STAMP)
	$(PY) -m raytold_jax.evaluate --method $(METHOD) --alpha $(ALPHA) --suite $(SUITE) \
		--perception $(PERCEPTION) $(if $(SEEDS),--seeds $(SEEDS)) $(if $(CKPT),--ckpt $(CKPT))

reproduce table: $(STAMP)
	$(PY) experiments/reproduce.py

bench: bench-env bench-plan bench-train bench-raytold bench-roofline

bench-env: $(STAMP)
	$(PY) benchmarks/bench_env.py

bench-plan: $(STAMP)
	$(PY) benchmarks/bench_plan.py

bench-train: $(STAMP)
	$(PY) benchmarks/bench_train.py

bench-raytold: $(STAMP)
	$(PY) benchmarks/bench_raytold.py

bench-roofline: $(STAMP)
	$(PY) benchmarks/bench_roofline.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
