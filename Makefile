# Two commands on a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUNTIME := $(VENV)/.runtime-installed
TOOLS := $(VENV)/.test-installed
# pytest-xdist workers: one per core this process may use (nproc; PYTEST_JOBS=0: one process, no workers), each
# taking whole files, so a module's fixtures (an engine run, a served app) are built once
PYTEST_JOBS ?= $(shell nproc)

.PHONY: demo test check venv services clean

# the runtime: what `make demo` and the images install (scripts/lock.sh writes both locks)
$(RUNTIME): pyproject.toml requirements/runtime.txt scripts/system-deps.sh
	bash scripts/system-deps.sh --runtime
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# the CPU build that lies on disk; an unpinned torch would pull a multi-GB CUDA build
	$(BIN)/pip install --quiet torch==2.13.0
	# every other package at the lock's version and hash (scripts/lock.sh), then this package without resolving again
	$(BIN)/pip install --quiet --require-hashes -r requirements/runtime.txt
	$(BIN)/pip install --quiet --no-deps -e .
	$(BIN)/pip check
	touch $(RUNTIME)

# the test toolchain on top (pytest, playwright, evo, ruff, mypy, ...): `make check` and `make test` only
$(TOOLS): $(RUNTIME) requirements/test.txt
	$(BIN)/pip install --quiet --require-hashes -r requirements/test.txt
	$(BIN)/pip check
	touch $(TOOLS)

venv: $(TOOLS)

demo: $(RUNTIME)
	$(BIN)/nerfslam demo --workdir .demo

services:
	bash scripts/ensure-services.sh

# lint, format and types (settings in pyproject.toml), before any test runs
check: $(TOOLS)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: check
	bash scripts/system-deps.sh chromium
	bash scripts/ensure-services.sh
	$(BIN)/python -m pytest -n $(PYTEST_JOBS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .demo .pytest_cache test-artifacts
