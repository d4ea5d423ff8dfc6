# Quick start: `make paper` (set up, fly the paper's task, write its figures) and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: setup paper test bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ is required"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

# The main job: the paper's task flown by the full stack (plant and autopilot processes, the
# MAVSDK mission script), then the paper's own experiment in-process with its printed gains.
paper: setup
	$(BIN)/amv-sitl --lockstep-max --out $(OUT)/paper_reach --run "$(BIN)/python missions/paper_reach.py"
	$(BIN)/amv-sim paper --gains paper --inertia paper --state truth --duration 120 --out $(OUT)/paper
	$(BIN)/amv-sim paper --gains tuned --inertia realistic --state estimated --duration 40 --out $(OUT)/tuned

test: setup
	$(BIN)/python -m pytest

bench: setup
	$(BIN)/python bench/bench_inprocess.py
	$(BIN)/python bench/bench_sitl.py
	$(BIN)/python bench/bench_signing.py
	$(BIN)/python bench/bench_sweep.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
