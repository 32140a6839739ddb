# Fresh-machine entry points. `make demo` and `make test` set everything up themselves.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint smoke bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: setup  ## the main job on the embedded demo
	$(BIN)/pipeline run

test: setup  ## lint + the whole test suite
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -q

smoke: setup  ## one scan end to end, nothing stale after, manifests unchanged
	bash tests/smoke/run.sh

bench: setup
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python benchmarks/noop_overhead.py

clean:
	rm -rf store .pytest_cache .ruff_cache
