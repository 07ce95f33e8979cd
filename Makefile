# `make train` sets up .venv on first use and runs a short BAE-PPO training; `make test` runs the tests.
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python

.PHONY: setup train test test-fast bench clean

$(VENV)/.installed: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $@

setup: $(VENV)/.installed

# BAE-PPO on DeepMind Control Cartpole Three Poles, 200K steps (a few minutes on 2 CPU cores).
train: setup
	$(PY) ppo_continuous_bae.py --env-id dm_control/cartpole-three_poles-v0 --method bae --total-timesteps 200000

test: setup
	$(PY) -m pytest -q tests

# The tests without the end-to-end runs (marked slow: training, the sweep tool, the committed tables).
test-fast: setup
	$(PY) -m pytest -q -m "not slow" tests

bench: setup
	$(PY) scripts/bench_advantage.py
	$(PY) scripts/bench_continuous.py

clean:
	rm -rf $(VENV) runs
