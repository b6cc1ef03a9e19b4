# Every target creates .venv if it is missing; a fresh machine needs only python3, pip and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test,dask,parquet]"
	# cedar-solve (the tetra3 module) is an oracle of one export test only.  Without its
	# dependencies: it pins numpy < 2 and Pillow < 9, yet the two functions the test calls run
	# with today's; where it cannot be had, that one test skips.
	$(BIN)/python -m pip install --quiet --no-deps "cedar-solve>=0.5" \
		|| echo "make: cedar-solve not installed; the tetra3 cross-check will be skipped"
	# Compile the numba kernels now, not in the first calibration (about 9 s of it).
	$(BIN)/python -m starcal.warmup
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/starcal demo --out demo-output

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) demo-output .pytest_cache
