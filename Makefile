# Two commands for a fresh machine (see README.md):
#   make train   installs into .venv and runs a short real TG-PPO training run (CSV logs)
#   make test    installs into .venv and runs the test suite (what .ci/run calls)
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# torch==2.13.0 first: on these machines it is a CPU build on local disk; a bare `torch`
# requirement could otherwise pull a multi-GB CUDA build.
TORCH ?= torch==2.13.0
# pytest-xdist workers for `make test` (CI has 2 cores); e.g. `make test TEST_WORKERS=8`
TEST_WORKERS ?= 2

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[test]"
	touch $@

install: $(VENV)/.installed

train: $(VENV)/.installed
	$(PY) train.py algo=tg_ppo env=inverted_pendulum collector.total_frames=102400 \
		eval.interval=20480 eval.episodes=5 checkpoint_interval=51200

test: $(VENV)/.installed
	$(PY) -m ruff check torchrl_tg tests train.py benchmarks examples
	$(PY) -m pytest -q -m "not slow" -n $(TEST_WORKERS) --dist worksteal --doctest-modules torchrl_tg tests

# The mutation check of the maths modules ([tool.mutmut] in pyproject.toml; report and triage list in
# docs/results/mutation/). A development tool, not part of CI: about two hours on 2 cores with one
# worker (later runs re-test only what changed). Exits non-zero while a surviving mutant is neither
# killed nor listed in docs/results/mutation/equivalent.csv.
MUTATION_WORKERS ?= 1
mutation: $(VENV)/.installed
	$(PY) -m pip install -q -e ".[dev]"
	OMP_NUM_THREADS=1 $(VENV)/bin/mutmut run --max-children $(MUTATION_WORKERS)
	$(PY) docs/results/mutation/summarize.py

lint: $(VENV)/.installed
	$(PY) -m ruff check torchrl_tg tests train.py benchmarks examples

.PHONY: install train test lint mutation
