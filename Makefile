# Two entry points; each builds its own virtual environment in .venv (Python 3.11).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test install install-test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install --quiet -e .

install-test: $(BIN)/python
	$(BIN)/pip install --quiet -e ".[test]"

# The main job: a short run on the default (kinematic) simulator that ends in a report with figures.
demo: install
	$(BIN)/conseq demo --out out/demo

test: install-test
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) out
