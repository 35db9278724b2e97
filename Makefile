# Two commands set everything up: `make demo` and `make test` (each runs `make setup` first).
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
export HF_HUB_OFFLINE := 1
export HF_DATASETS_OFFLINE := 1
export WANDB_MODE := disabled
export TOKENIZERS_PARALLELISM := false
export HF_HOME ?= $(HOME)/.cache/ilgate/hf

.PHONY: setup test demo bench clean-demo

setup:
	@bash tools/setup_venv.sh

test: setup
	$(BIN)/python -m pytest -q tests

demo: setup
	$(BIN)/python -m ilgate.demo

bench: setup
	$(BIN)/python -m benchmarks.run_all

clean-demo:
	rm -rf .ilgate demo-data manifests/*/ manifests/ledger.jsonl reports/*/
