# Fresh-machine entry points. `make demo` and `make test` set everything up themselves.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
RUN_STAMP  := $(VENV)/.installed-run
STAMP  := $(VENV)/.installed

.PHONY: setup setup-run system-deps demo test test-fast test-slow lint smoke bench lock clean
LOCK   := requirements.lock

# what running needs (make demo); the test extras on top (make test, smoke, CI)
setup-run: $(RUN_STAMP)
setup: system-deps $(STAMP)

# open3d (a test extra: the cross-checks) needs Debian's libusb-1.0-0; installed when missing (root, or sudo).
system-deps:
	@ldconfig -p | grep -q libusb-1.0 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -q && $$SUDO apt-get install -y -q libusb-1.0-0; }

# Exact versions from requirements.lock (what CI tested); pyproject keeps the ranges. `make lock`
# regenerates the lock.
$(RUN_STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c $(LOCK) -e .
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install -q -c $(LOCK) -e '.[test]'
	touch $(STAMP)

demo: setup-run  ## the main job on the embedded demo, then its pictures (the last: pretraining learning)
	$(BIN)/pipeline run
	$(BIN)/pipeline inspect voxelize --png out/demo-voxels.png
	$(BIN)/pipeline inspect train_navigator --png out/demo-navigator.png
	$(BIN)/pipeline export trajectories --split val_seen --out out/demo-val_seen.json --draw best --png out/demo-episode.png
	$(BIN)/pipeline inspect pretrain --png out/demo-pretrain.png
	@echo "Pictures: out/demo-voxels.png (a viewpoint's 3D semantic grid), out/demo-navigator.png (navigator training:"
	@echo "losses, SR/SPL), out/demo-episode.png (its best val_seen episode on the floor plan) and, last,"
	@echo "out/demo-pretrain.png: pretraining on held-out viewpoints, its balanced accuracy against chance (caption)."
	@echo "Metrics: pipeline inspect 'pretrain@*' and pipeline inspect 'train_navigator@*' (NE/SR/SPL per split)"

test: setup  ## lint + the test suite but for the slow training loops (make test-slow; CI runs both)
	@# spconv's CPU build checks the spconv backend's forward; an installed spconv (a GPU build, even
	@# one that fails to import) is kept: the check looks for the package without importing it
	@$(BIN)/python -c "import importlib.util as u, sys; sys.exit(u.find_spec('spconv') is None)" \
	  || $(BIN)/python -m pip install -q -c $(LOCK) -e '.[spconv-cpu]'
	$(BIN)/ruff check src tests benchmarks studies docs/examples
	$(BIN)/python -m pytest -q -m "not slow"

test-slow: setup  ## the slow training loops and end-to-end runs (CI runs them after make test)
	$(BIN)/python -m pytest -q -m slow

test-fast: setup  ## the edit loop: lint + the tests marked fast (unit, the engine on its helper stages), no slow ones
	$(BIN)/ruff check src tests benchmarks studies docs/examples
	$(BIN)/python -m pytest -q -m "fast and not slow"

smoke: setup  ## one scan end to end, nothing stale after, manifests unchanged
	bash tests/smoke/run.sh

bench: setup  ## the benchmarks (about 2 hours: dvc's populate, 4 scans at 640 x 512); figures -> docs/benchmarks.md
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python benchmarks/noop_overhead.py
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/voxelize.py
	$(BIN)/python benchmarks/encoder.py
	$(BIN)/python benchmarks/features.py
	$(BIN)/python benchmarks/navigator.py
	$(BIN)/python benchmarks/navigator.py --paper  # about 30 minutes: paper.yaml's sizes, against ac248c6's code
	$(BIN)/python benchmarks/instructions.py
	$(BIN)/python benchmarks/bit_identity.py  # about 4 minutes: CPU outputs against ac248c6's code
	NUMBA_NUM_THREADS=1 $(BIN)/python benchmarks/scaling.py  # about 40 minutes: 4 scans at 640 x 512
	$(BIN)/python benchmarks/segment.py
	$(BIN)/python benchmarks/face.py --run
	$(BIN)/python benchmarks/remote.py  # about 10 minutes: the demo once, push / pull to a folder and to moto's S3
	@echo "benchmarks/full_resolution.py (one scan at 1280 x 1024, about 25 minutes) is run on its own"
	$(BIN)/python benchmarks/raycast.py
	$(BIN)/python benchmarks/image_io.py

lock:  ## regenerate requirements.lock: a fresh venv with torch 2.13.0 (CPU) + vln3d[test,spconv-cpu], frozen
	rm -rf .lock-venv && $(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install -q --upgrade pip
	.lock-venv/bin/python -m pip install -q torch==2.13.0
	.lock-venv/bin/python -m pip install -q -e '.[test,spconv-cpu]'
	{ echo "# Exact versions CI tested: 'make lock' writes this file (pip freeze of a fresh venv with torch 2.13.0 and"; \
	  echo "# vln3d[test,spconv-cpu]); make installs with pip's -c. torch is pinned without its local tag (+cpu)."; \
	  .lock-venv/bin/python -m pip freeze --exclude-editable | sed -E 's/^(torch==[^+]+)[+].*/\1/'; } > $(LOCK)
	rm -rf .lock-venv

clean:
	rm -rf store .pytest_cache .ruff_cache
