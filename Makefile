# cddopt — every target creates the virtual environment if it is missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
STUDY  ?= configs/paper.yaml

.PHONY: run test test-all bench lint venv clean docs

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

## the main job: the paper's study on its default settings
run: $(STAMP)
	$(VENV)/bin/cddopt modes --radius 0.012 --length 0.53 --length 0.41 --length 0.36 --length 0.33
	$(VENV)/bin/cddopt run $(STUDY) --force
	@echo "results in results/paper/ (cddopt report results/paper)"

## the test suite CI runs (slow studies excluded)
test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q -n 2 --dist loadfile --durations=15

test-all: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

## regenerate the study-file reference from the schema (a test checks it is current)
docs: $(STAMP)
	$(VENV)/bin/cddopt schema > docs/study-file.md

lint: $(STAMP)
	$(PY) -m ruff check cddopt tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
