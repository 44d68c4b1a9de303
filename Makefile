# Quick start:  make run   (daemon against the simulated robot)
#               make test  (the whole test suite)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test lint firmware bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/robotd --sim $(ARGS)

# Most tests wait on real processes and the wall clock, not the CPU: four workers share two
# cores well. tests/hil runs apart, alone: simavr emulates the AVR against the wall clock, and
# a starved emulator would stretch the firmware's own timings. Both runs always run; the
# target fails if either does (pytest's exit 5, no tests collected, included). PYTEST_ARGS
# are options for both runs; to run some tests, call .venv/bin/python -m pytest on them.
TEST_WORKERS ?= 4

test: $(STAMP)
	$(BIN)/ruff check .
	rc=0; \
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist worksteal --ignore=tests/hil \
	    $(PYTEST_ARGS) || rc=$$?; \
	$(BIN)/python -m pytest tests/hil $(PYTEST_ARGS) || rc=$$?; \
	exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check .

firmware:
	$(MAKE) -C firmware

bench: $(STAMP)
	$(BIN)/python -m bench $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
	$(MAKE) -C firmware clean
