# Two set-up commands, both on a fresh machine with only Python:
#   make demo   creates .venv if absent, installs Cadence, runs the main job on the bundled data
#   make test   same environment, lint + type-check + the whole test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.cadence-installed

.PHONY: demo test install lint typecheck pytest bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/cadence demo --out demo-output

lint: $(STAMP)
	$(VENV)/bin/ruff check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy core

pytest: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest

test: lint typecheck pytest

bench: $(STAMP)
	$(VENV)/bin/cadence bench profile

clean:
	rm -rf demo-output bench-report .pytest_cache .mypy_cache .ruff_cache
