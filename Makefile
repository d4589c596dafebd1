# Kanatani Camera Calibration: developer commands. See README.md.
PYTHON ?= python3.11
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Blender 4.2 LTS, the oldest version the manifest accepts, as a module: a second venv for `make test-blender-4.2`
VENV42  := .venv-4.2
VPY42   := $(VENV42)/bin/python
STAMP42 := $(VENV42)/.installed
BPY42   ?= 4.2.23
ZIP    := dist/kanatani_calibration-0.1.0.zip
# A real Blender binary for `make test-real-blender`, e.g. BLENDER="../shared/tools/real-blender run"
BLENDER ?= blender
# The solves are many tiny matrices: a multi-threaded BLAS only adds contention on small machines.
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: all setup build validate demo readme-images samples test test-fast test-core test-blender test-blender-4.2 test-real-blender bench lint clean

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

# The same Blender suite on 4.2 LTS (bpy 4.2.x for Python 3.11 pins numpy<2), in a second venv of about
# 1 GB, made the first time (1.5 minutes here); later runs reuse it. The real-GUI test is left out: it
# starts the real Blender binary, whatever the bpy module, and `make test` runs it already.
$(STAMP42):
	$(PYTHON) -m venv $(VENV42)
	$(VPY42) -m pip install --quiet --upgrade pip
	$(VPY42) -m pip install --quiet "bpy==$(BPY42)" "numpy<2" pytest hypothesis
	touch $(STAMP42)

test-blender-4.2: build $(STAMP42)
	$(VPY42) -m pytest tests/blender -p no:cacheprovider --ignore=tests/blender/test_gui_marking.py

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
