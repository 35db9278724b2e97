# Two commands set everything up: `make demo` and `make test` (each runs `make setup` first).
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
export HF_HUB_OFFLINE := 1
export HF_DATASETS_OFFLINE := 1
export WANDB_MODE := disabled
export TOKENIZERS_PARALLELISM := false
export HF_HOME ?= $(HOME)/.cache/ilgate/hf

.PHONY: setup lock lint test demo bench clean-demo

# This clone's own .venv from the hash-locked requirements/*.txt; a no-op when it is current.
setup:
	@bash tools/setup_venv.sh

# Re-resolve the lock files after a dependency change in pyproject.toml or requirements/*.in.
lock:
	@bash tools/lock.sh

# ruff (pyflakes, pycodestyle, import order, bugbear) and mypy over the packages pyproject.toml lists.
lint: setup
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/mypy

# Two pytest processes over disjoint halves of tests/ (tools/run_tests.py): the suite is
# single-threaded and the machine has two cores. `pytest tests` runs it in one process.
test: setup
	$(BIN)/python tools/run_tests.py

demo: setup
	$(BIN)/python -m ilgate.demo

# Each benchmark measures a ratio against a peer or a limit in the same run (README, "Benchmarks").
bench: setup
	$(BIN)/python benchmarks/bench_collect.py --task lift --episodes 12
	$(BIN)/python benchmarks/bench_collect.py --task square --episodes 4
	$(BIN)/python benchmarks/bench_cameras.py
	$(BIN)/python benchmarks/bench_freeze.py
	$(BIN)/python benchmarks/bench_train.py
	$(BIN)/python benchmarks/bench_diffusion.py
	$(BIN)/python benchmarks/bench_adopt.py
	$(BIN)/python benchmarks/bench_gates.py
	$(BIN)/python benchmarks/bench_workers.py --ray
	$(BIN)/python benchmarks/bench_latent_forecast.py
	$(BIN)/python benchmarks/bench_executor.py
	$(BIN)/python benchmarks/soak_invariant.py --n 10000
	$(BIN)/python benchmarks/bench_signing.py
	$(BIN)/python benchmarks/bench_decisions.py
	$(BIN)/python benchmarks/bench_gain_rule.py
	$(BIN)/python benchmarks/bench_startup.py --repeats 7

clean-demo:
	rm -rf .ilgate demo-data manifests/*/ manifests/ledger.jsonl reports/*/
