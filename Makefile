# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench fault-sweep lint venv clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/swarm run fire-fault

test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadscope --no-loadscope-reorder --durations=30

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[bench]' || echo "make bench: the bench extra (RotorPy) did not install: its figure is quoted, not measured"
	$(PY) scripts/bench.py

fault-sweep: $(STAMP)
	$(PY) scripts/fault_sweep.py --mission diamond --onsets 20 30 --after 20
	$(PY) scripts/fault_sweep.py --mission fire --onsets 50 100 --after 25

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests scripts
	$(VENV)/bin/ruff format --check src tests scripts

clean:
	rm -rf runs .pytest_cache
