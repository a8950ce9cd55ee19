# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create the project virtual environment on first use.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.soac-installed
DEMO   ?= demo-output
# The CPU build of torch that lies on this disk; a bare `torch` would pull a CUDA build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup demo test lint clean redis-server

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v redis-server >/dev/null || $(MAKE) redis-server
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest

demo: setup
	rm -rf $(DEMO)
	$(BIN)/soac synth $(DEMO)/log --cameras 3 --lidar --frames 40 --size 320x192 --motion curve --seed 0
	$(BIN)/soac validate $(DEMO)/log
	$(BIN)/soac perturb $(DEMO)/log --rotation-deg 5 --translation-m 0.5 --time-ms 100 --seed 0 --out $(DEMO)/log-perturbed
	$(BIN)/soac evaluate prior $(DEMO)/log-perturbed
	$(BIN)/python -m service.demo $(DEMO)/log-perturbed --out $(DEMO)
	@echo "Demo output in $(DEMO)/: log/, log-perturbed/, result.json, preview_*.png, serve.log"

# The tests and `soac serve` start their own redis-server; install it where it is missing.
redis-server:
	@if command -v apt-get >/dev/null; then \
	  $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get install -y --no-install-recommends redis-server; \
	else echo "install redis-server (Redis 6 or newer) and run make again" >&2; exit 1; fi

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .ruff_cache
