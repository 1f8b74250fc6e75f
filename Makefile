# The two commands of the README. Both set everything up first (tools/setup-venv is a no-op
# when .venv is current).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
# FFCx JIT cache inside the checkout (ignored), so forms compile once per checkout.
export XDG_CACHE_HOME := $(CURDIR)/.cache
export MPLBACKEND := Agg

.PHONY: setup demo test test-slow bench clean

setup:
	@tools/setup-venv

demo: setup
	$(PY) -m nonlocal_fem.cli demo --out results/demo

test: setup
	$(PY) -m pytest

test-slow: setup
	$(PY) -m pytest -m slow

bench: setup
	$(PY) benchmarks/bench_solver.py

clean:
	rm -rf results .pytest_cache
