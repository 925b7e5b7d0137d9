# Fresh machine: `make run` (train on a CPU-sized default) and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test test-render lint clean viewer-assets

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

# BTD3 on MJX hopper, 2 seeds x 10k steps: a few minutes on a CPU.
run: $(STAMP)
	$(PY) -m jbtd3.run env=hopper seeds=2 total_steps=10000

# The suite in parallel worker processes, one per core up to 4 (each holds its own
# jax): 21 min instead of 32 on a 2-core CPU. Serially: make test PYTEST_ARGS=-n0.
test: $(STAMP)
	$(PY) -m pytest -q -n auto --maxprocesses=4 --durations=25 tests $(PYTEST_ARGS)

# Contributors: the render and browser tests with their optional system packages
# (libosmesa6, chromium, npm's viewer scripts; installed best effort, as root).
test-render: $(STAMP)
	bash .ci/optional-packages.sh
	$(PY) -m pytest -q -rs tests/test_render.py

lint: $(STAMP)
	$(VENV)/bin/ruff check jbtd3 tests experiments

# Optional: local copies of the scripts Brax's viewer page loads (three.js, lil-gui,
# pako, the versions Brax asks for), so `python -m jbtd3.render` writes a page that
# works offline. Needs npm and the npm registry.
VIEWER_ASSETS := .viewer-assets
viewer-assets: $(VIEWER_ASSETS)/.installed

$(VIEWER_ASSETS)/.installed:
	npm install --prefix $(VIEWER_ASSETS) --no-save --no-audit --no-fund --loglevel=error \
		three@0.150.1 lil-gui@0.18.0 pako@2.1.0
	touch $@

clean:
	rm -rf $(VENV) .pytest_cache
