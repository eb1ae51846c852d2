# activetouch -- `make demo` runs the main job on the CPU; `make test` runs the tests.
# Both create .venv with a Python 3.12 interpreter found on this machine (see find_python.sh).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export PYTHONUNBUFFERED := 1

.PHONY: demo test test-fast test-slow bench sweep venv clean

$(STAMP): pyproject.toml constraints.txt
	@set -e; if [ ! -x $(PY) ]; then \
	  base=$$(bash experiments/find_python.sh); \
	  echo "creating $(VENV) with $$base"; \
	  "$$base" -m venv $(VENV); \
	fi
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m activetouch demo

# Tests run on TEST_WORKERS processes (pytest-xdist); each test module stays on one worker, so
# its module-scoped fixtures are built once.
TEST_WORKERS ?= 2
XDIST = -n $(TEST_WORKERS) --dist loadscope

test: $(STAMP)
	$(PY) -m pytest -q $(XDIST) --durations=20

# A subset of `make test` to run on every edit (tests marked `fast`; under 3 minutes on 2 cores).
test-fast: $(STAMP)
	$(PY) -m pytest -q $(XDIST) -m "fast and not slow"

test-slow: $(STAMP)
	$(PY) -m pytest -q $(XDIST) -m slow

# The CPU sweep (activetouch/sweep.py): every task x method x seed, resumable; results (small
# files) under experiments/results/cpu, checkpoints under runs/sweep.
TASKS ?= height mass toppling
METHODS ?= mpc hand random
SEEDS ?= 0 1 2
JOBS ?= 1
sweep: $(STAMP)
	$(PY) -m activetouch.sweep --tasks $(TASKS) --methods $(METHODS) --seeds $(SEEDS) --jobs $(JOBS)

bench: $(STAMP)
	@mkdir -p bench_results
	$(PY) -m activetouch bench all --json | tee bench_results/bench.jsonl

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .cache
