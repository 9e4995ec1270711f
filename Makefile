# Two entry points that do all set-up themselves (see scripts/setup.sh).
PY := .venv/bin/python
OUT ?= out/demo

.PHONY: setup demo test test-fast bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m diffenv demo -o $(OUT)

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

bench: setup
	$(PY) -m experiments.bench_lookup

clean:
	rm -rf .venv out outputs .pytest_cache
