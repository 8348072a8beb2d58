# effgrasp developer entry points. Every target creates what it needs itself.
SHELL := /bin/bash
PYTHON_BOOT ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.effgrasp-installed
PYTEST_ARGS ?=

.DEFAULT_GOAL := help
.PHONY: help setup quickstart test test-full test-gpu bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

# constraints.txt: the versions the release was tested with (a fresh install that took the
# newest of every range once broke the embedded dataset: manifold3d 4).
$(STAMP): pyproject.toml constraints.txt
	@test -n "$(PYTHON_BOOT)" || { echo "error: python3.11 not found (pybullet ships wheels for 3.11 only)"; exit 1; }
	@test -x $(PY) || $(PYTHON_BOOT) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)  ## create .venv and install effgrasp editable with its dev extra (fast when done)

quickstart: setup  ## fine-tune on the embedded synthetic dataset, sample vanilla + guided, simulate, print the table
	$(VENV)/bin/effgrasp-train experiment=quickstart

test: setup  ## fast test suite (no `slow` tests), under 10 minutes on 2 cores
	$(PY) -m pytest -m "not slow and not gpu" -q $(PYTEST_ARGS)

test-full: setup  ## every CPU test, slow simulation tests included
	$(PY) -m pytest -m "not gpu" -q $(PYTEST_ARGS)

test-gpu: setup  ## the CUDA tests (needs a GPU)
	$(PY) -m pytest -m gpu -q $(PYTEST_ARGS)

bench: setup  ## benchmarks as JSON (effgrasp-bench)
	$(VENV)/bin/effgrasp-bench

clean:  ## remove caches (keeps .venv and logs/)
	rm -rf .pytest_cache build *.egg-info src/*.egg-info .cache
