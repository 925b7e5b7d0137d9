# Fresh machine: `make run` (train on a CPU-sized default) and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

# BTD3 on MJX hopper, 2 seeds x 10k steps: a few minutes on a CPU.
run: $(STAMP)
	$(PY) -m jbtd3.run env=hopper seeds=2 total_steps=10000

test: $(STAMP)
	$(PY) -m pytest -q tests

lint: $(STAMP)
	$(VENV)/bin/ruff check jbtd3 tests experiments

clean:
	rm -rf $(VENV) .pytest_cache
