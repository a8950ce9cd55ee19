# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create the project virtual environment on first use.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.soac-installed
DEMO   ?= demo-output
# What CI and the images install: every package pinned (see `make lock`). Its torch line
# matches the CPU wheel on a development machine's disk, so no CUDA build is pulled here.
LOCK   := requirements-dev.lock

.PHONY: setup demo test lint lock clean redis-server chromium mutation

setup: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	@command -v redis-server >/dev/null || $(MAKE) redis-server
	@command -v chromium >/dev/null || $(MAKE) chromium
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# Rewrites the lock files from pyproject.toml's ranges: the runtime set (the images) in a
# fresh virtual environment, the development set from this one. Commit both.
lock: setup
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install --quiet --upgrade pip
	.lock-venv/bin/python -m pip install --quiet "$$(grep '^torch==' $(LOCK))"
	.lock-venv/bin/python -m pip install --quiet .
	{ echo "# make lock: the runtime packages of soac-service (the Docker images)."; \
	  .lock-venv/bin/python -m pip freeze | grep -v '^soac-service' | sed 's/^torch==\([^+]*\)+.*/torch==\1/'; } > requirements.lock
	rm -rf .lock-venv
	{ echo "# make lock: soac-service's runtime and development packages (make setup, CI)."; \
	  $(BIN)/python -m pip freeze --exclude-editable | grep -v '^soac-service' | sed 's/^torch==\([^+]*\)+.*/torch==\1/'; } > $(LOCK)

test: lint
	$(BIN)/python -m pytest

demo: setup
	rm -rf $(DEMO)
	$(BIN)/soac synth $(DEMO)/log --cameras 3 --lidar --frames 40 --size 320x192 --motion curve --seed 0
	$(BIN)/soac validate $(DEMO)/log
	$(BIN)/soac perturb $(DEMO)/log --rotation-deg 5 --translation-m 0.5 --time-ms 100 --seed 0 --out $(DEMO)/log-perturbed
	$(BIN)/soac evaluate prior $(DEMO)/log-perturbed
	$(BIN)/python -m soac.cli.demo $(DEMO)/log-perturbed --out $(DEMO)
	@echo "Demo output in $(DEMO)/: log/, log-perturbed/, result.json, preview_*.png, serve.log"

# Mutation testing of the modules listed under [tool.mutmut] in pyproject.toml, in a virtual
# environment of its own so the test environment stays as CI has it. Not part of `make test`.
MUTATION_VENV := .venv-mutation
MUTATION_JOBS ?= $(shell nproc)

$(MUTATION_VENV)/.soac-installed: pyproject.toml $(LOCK) requirements-mutation.lock
	@command -v redis-server >/dev/null || $(MAKE) redis-server
	$(PYTHON) -m venv $(MUTATION_VENV)
	$(MUTATION_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(MUTATION_VENV)/bin/python -m pip install --quiet -r $(LOCK) -r requirements-mutation.lock
	$(MUTATION_VENV)/bin/python -m pip install --quiet --no-deps -e .
	touch $@

mutation: $(MUTATION_VENV)/.soac-installed
	rm -rf mutants
	$(MUTATION_VENV)/bin/mutmut run --max-children $(MUTATION_JOBS)
	$(MUTATION_VENV)/bin/python benchmarks/mutation_scores.py --survivors

# The tests and `soac serve` start their own redis-server; install it where it is missing.
redis-server:
	@if command -v apt-get >/dev/null; then \
	  $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get install -y --no-install-recommends redis-server; \
	else echo "install redis-server (Redis 6 or newer) and run make again" >&2; exit 1; fi

# The console's browser test drives Debian's Chromium through Playwright (no browser download).
chromium:
	@if command -v apt-get >/dev/null; then \
	  $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get install -y --no-install-recommends chromium; \
	else echo "install Chromium (or set SOAC_CHROMIUM to a Chromium binary) and run make again" >&2; exit 1; fi

clean:
	rm -rf $(VENV) $(MUTATION_VENV) $(DEMO) .pytest_cache .ruff_cache test-artifacts mutants
