# The two commands of the README. Both set everything up first (tools/setup-venv is a no-op
# when .venv is current).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
# FFCx JIT cache inside the checkout (ignored), so forms compile once per checkout.
export XDG_CACHE_HOME := $(CURDIR)/.cache
export MPLBACKEND := Agg

# pytest arguments for test-latest (default: the whole suite, as `make test`)
PYTEST_ARGS ?=
# a separate venv with the newest versions pyproject.toml allows (no constraints.txt)
LATEST := .venv-latest

.PHONY: setup demo test test-slow test-latest latest-venv lock docs lab bench clean

setup:
	@tools/setup-venv

demo: setup
	$(PY) -m nonlocal_fem.app.cli demo --out results/demo

test: setup
	$(PY) -m pytest

test-slow: setup
	$(PY) -m pytest -m slow

# The newest versions on purpose: $(LATEST) made afresh without constraints.txt, then pytest
# (`make test-latest PYTEST_ARGS=tests/fem/test_solver.py` for a part of the suite).
test-latest: latest-venv
	$(LATEST)/bin/python -m pytest $(PYTEST_ARGS)

latest-venv:
	rm -rf $(LATEST)
	VENV=$(LATEST) CONSTRAINTS= tools/setup-venv

# Refresh constraints.txt from a fresh resolve of the newest versions:
#   rm -rf .venv-latest && VENV=.venv-latest CONSTRAINTS= tools/setup-venv
#   .venv-latest/bin/python -m pip freeze --exclude-editable   (header comment kept)
# then `make test` (tools/setup-venv re-installs .venv: constraints.txt is newer than its stamp)
# and commit constraints.txt with the test results.
lock: latest-venv
	{ grep '^#' constraints.txt; $(LATEST)/bin/python -m pip freeze --exclude-editable; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	@echo "lock: constraints.txt refreshed from $(LATEST); run make test, then commit it"

# The documentation site into docs/_build/html (warnings are errors; the demos execute once,
# then come from docs/_build/.demo-cache).
docs: setup
	docs/build.sh

# The demos in JupyterLab (jupytext: the .py files open as notebooks and stay the source).
lab: setup
	$(PY) -m pip install -q -c constraints.txt -e '.[lab]'
	JUPYTER_CONFIG_DIR=$(CURDIR)/.jupyter $(VENV)/bin/jupytext-config set-default-viewer python
	JUPYTER_CONFIG_DIR=$(CURDIR)/.jupyter $(VENV)/bin/jupyter lab demos $(if $(filter 0,$(shell id -u)),--allow-root)

bench: setup
	$(PY) benchmarks/bench_solver.py

clean:
	rm -rf results .pytest_cache $(LATEST)
