# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create the project virtual environment on first use.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.soac-installed
DEMO   ?= demo-output
# The CPU build of torch that lies on this disk; a bare `torch` would pull a CUDA build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup demo test lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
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
	$(BIN)/soac preview $(DEMO)/log-perturbed $(DEMO)/preview_cam_front_left.png --before prior --calibration ground-truth --sensor cam_front_left
	$(BIN)/soac preview $(DEMO)/log-perturbed $(DEMO)/preview_cam_front_right.png --before prior --calibration ground-truth --sensor cam_front_right
	$(BIN)/soac preview $(DEMO)/log-perturbed $(DEMO)/preview_cam_front.png --before prior --calibration ground-truth --sensor cam_front
	@echo "Demo output in $(DEMO)/: log/, log-perturbed/, preview_*.png (prior vs ground truth)"

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .ruff_cache
