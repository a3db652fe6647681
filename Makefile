# Two entry points; each builds its own virtual environment in .venv (Python 3.11).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: study demo test install install-test system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

install: $(BIN)/python
	$(BIN)/pip install --quiet -e .

install-test: $(BIN)/python
	$(BIN)/pip install --quiet -e ".[test]"

# The main job: the quick study (14 populations of 3 seeds: 3 tasks x 4 variants + 2 target variants;
# 5-9 minutes on an idle 2-core machine; 8 min 32 s on an AVX2-only CPU) on
# the default kinematic simulator, ending in out/study-quick/report/ (report.md, index.html, figures).
study: install
	$(BIN)/conseq study --preset quick --out out/study-quick

# Random-policy rollouts of the three tasks as pictures (seconds).
demo: install
	$(BIN)/conseq demo --out out/demo

# System libraries beyond PyPI: OSMesa for headless MuJoCo rendering. Installed with apt-get when
# run as root, otherwise named in one line (the rendering tests then skip; everything else runs).
system-deps: install-test
	tools/system-deps $(BIN)/python

# The suite on every core (pytest-xdist; the tests that start Ray share one worker).
test: install-test system-deps
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -n auto --dist loadgroup

clean:
	rm -rf $(VENV) out
