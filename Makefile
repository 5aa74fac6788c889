# vivla: the two commands of the README, plus helpers.
SHELL := /bin/bash
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.vivla-setup-stamp
export LIBERO_CONFIG_PATH ?= $(CURDIR)/.libero
export MUJOCO_GL ?= egl
export PREFECT_HOME ?= $(CURDIR)/.prefect
export PREFECT_SERVER_ANALYTICS_ENABLED ?= false
export PATH := $(CURDIR)/$(BIN):$(PATH)

.PHONY: setup test test-fast repro flow ui lint clean

$(STAMP): pyproject.toml constraints.txt scripts/setup.sh
	bash scripts/setup.sh

setup: ## install everything (idempotent; fast when up to date)
	bash scripts/setup.sh

TEST_WORKERS ?= 2
test: $(STAMP) ## run the whole test suite, TEST_WORKERS processes at once (one thread each)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal --durations=15

test-fast: $(STAMP) ## tests that need no simulator and take seconds
	$(BIN)/python -m pytest -q -m "not sim and not slow"

repro: $(STAMP) ## reproduce the pipeline at the params.yaml scale
	$(BIN)/dvc repro

flow: $(STAMP) ## the same through Prefect
	$(BIN)/python flows/reproduce.py

ui: $(STAMP) ## MLflow UI on http://127.0.0.1:5000
	$(BIN)/mlflow ui --host 127.0.0.1 --port 5000 --backend-store-uri sqlite:///$(CURDIR)/mlruns.db

lint: $(STAMP)
	$(BIN)/ruff check src tests flows bench

clean:
	rm -rf .pytest_cache .ruff_cache
