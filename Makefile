# Two commands do all the set-up on a fresh machine (see README.md):
#   make demo   -- install into .venv/ (idempotent) and run the main job on the embedded default
#   make test   -- install into .venv/ (idempotent) and run the test suite
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: setup demo test bench clean-cache

$(STAMP): requirements.txt requirements-nodeps.txt pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -r requirements.txt
	$(VPY) -m pip install -q --no-deps -r requirements-nodeps.txt
	$(VPY) -m pip install -q --no-deps -e .
	touch $(STAMP)

setup: $(STAMP)
	$(VPY) -m prox_drake.assets

demo: setup
	$(VPY) programs/demo.py

test: setup
	$(VPY) -m pytest -q tests

bench: setup
	for b in benchmarks/bench_*.py; do $(VPY) $$b || exit 1; done

clean-cache:
	rm -rf .cache
