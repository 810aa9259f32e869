# Two entry points (see README): `make app` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: app test setup lint bench

setup:
	VENV=$(VENV) bash .ci/setup.sh

app: setup
	$(VENV)/bin/instr-app

test:
	VENV=$(VENV) bash .ci/setup.sh --browser
	$(VENV)/bin/ruff check instr app annotator tests benchmarks
	$(PY) -m pytest -q -p no:cacheprovider tests

bench:
	$(PY) benchmarks/bench_inference.py
