# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test lint bench sample clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

# aniposelib itself, for the round-trip test of our calibration.toml (issue 13). It needs
# opencv-contrib-python, which would replace the headless OpenCV of .venv, plus numba and jax,
# so it lives in a venv of its own that tests/test_aniposelib_library.py runs as a subprocess.
ANIPOSE_VENV := .venv-aniposelib
ANIPOSE_STAMP := $(ANIPOSE_VENV)/.installed

$(ANIPOSE_STAMP):
	test -x $(ANIPOSE_VENV)/bin/python || $(PYTHON) -m venv $(ANIPOSE_VENV)
	$(ANIPOSE_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(ANIPOSE_VENV)/bin/python -m pip install --quiet "aniposelib==0.8.0"
	touch $(ANIPOSE_STAMP)

demo: $(STAMP)
	$(BIN)/batbench demo --out demo_output

lint: $(STAMP)
	$(BIN)/ruff check batbench tests benchmarks notebooks
	$(BIN)/lint-imports

# One BLAS thread: the filter's ~100x100 matrices gain nothing from threads, and on a shared
# 2-core machine threads spinning against each other made tests several times slower.
test: $(STAMP) $(ANIPOSE_STAMP)
	$(BIN)/ruff check batbench tests benchmarks notebooks
	$(BIN)/lint-imports
	OPENBLAS_NUM_THREADS=1 BATBENCH_ANIPOSELIB_PYTHON=$(ANIPOSE_VENV)/bin/python \
		$(BIN)/python -m pytest -q tests batbench
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q --nbmake notebooks

bench: $(STAMP)
	$(BIN)/python benchmarks/filter_speed.py

# Regenerate the bundled sample (deterministic: same seed, same files).
sample: $(STAMP)
	rm -rf data_samples/sample_flight
	$(BIN)/batbench simulate --out data_samples/sample_flight --frames 240 --cameras 4 --seed 7

clean:
	rm -rf $(VENV) $(ANIPOSE_VENV) demo_output .pytest_cache
