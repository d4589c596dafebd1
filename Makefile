# Kanatani Camera Calibration: developer commands. See README.md.
PYTHON ?= python3.11
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
ZIP    := dist/kanatani_calibration-0.1.0.zip
# A real Blender binary for `make test-real-blender`, e.g. BLENDER="../shared/tools/real-blender run"
BLENDER ?= blender
# The solves are many tiny matrices: a multi-threaded BLAS only adds contention on small machines.
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: all setup build validate demo readme-images samples test test-fast test-core test-blender test-real-blender bench lint clean

all: demo

$(STAMP): requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -r requirements-dev.txt
	touch $(STAMP)

setup: $(STAMP)

build: $(STAMP)
	$(VPY) scripts/build_extension.py --output-dir dist

validate: build
	$(VPY) scripts/build_extension.py --output-dir dist --validate-only

demo: build
	$(VPY) scripts/demo.py --zip $(ZIP) --out out

# The README pictures come from the demo's output
readme-images: demo
	$(VPY) scripts/readme_images.py --out out

# Re-create everything in samples/ (renders the boards in headless Blender, converts the OpenCV photos)
samples: $(STAMP)
	$(VPY) scripts/make_samples.py

test: build
	$(VPY) -m ruff check .
	$(VPY) -m pytest

# The suite without the tests marked slow (Monte Carlo, rendering); the Blender tests build the zip themselves
test-fast: $(STAMP)
	$(VPY) -m pytest -m "not slow"

test-core: $(STAMP)
	$(VPY) -m pytest tests/nvector

test-blender: build
	$(VPY) -m pytest tests/blender

test-real-blender: build
	$(VPY) scripts/run_real_blender_tests.py --blender "$(BLENDER)" --zip $(ZIP)

bench: build
	$(VPY) bench/run.py

# ruff only: no build, no bpy import
lint: $(STAMP)
	$(VPY) -m ruff check .
	$(VPY) -m ruff format --check .

clean:
	rm -rf dist out .cache .pytest_cache
