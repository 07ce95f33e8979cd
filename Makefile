# `make train` sets up .venv on first use and runs a short BAE-PPO training; `make test` runs the linter and
# the tests; `make test-slurm` runs the Slurm tests on a one-node cluster it starts and stops (needs root).
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python

.PHONY: setup train train-procgen figures watch test test-fast test-random test-slurm lint bench clean

$(VENV)/.installed: requirements.txt
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { echo "make: the project needs \
	Python 3.11 (the README's); $(PYTHON) is $$($(PYTHON) --version 2>&1). Name one: make PYTHON=python3.11"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $@

setup: $(VENV)/.installed

# BAE-PPO on DeepMind Control Cartpole Three Poles: --total-timesteps 200000 runs 97 whole rollouts of 2048,
# 198,656 steps (a few minutes on 2 CPU cores).
train: setup
	$(PY) ppo_continuous_bae.py --env-id dm_control/cartpole-three_poles-v0 --method bae --total-timesteps 200000

# BAE-PPO on Procgen Starpilot in a few minutes on a CPU: 16 envs x 256 steps, 5 updates of 4,096 steps, in the
# machine's fastest precision (the script's first line says which).
train-procgen: setup
	$(PY) ppo_procgen_bae.py --env-id starpilot --method bae --num-envs 16 --num-steps 256 --num-minibatches 4 \
	  --total-timesteps 20480 --num-eval-envs 16 --eval-every 5 --eval-steps 64

# The figures and tables of the committed 2M-step runs (docs/RESULTS.md's), into figures/.
figures: setup
	$(PY) scripts/plot.py docs/results/2M --out figures

# A committed agent at work: HalfCheetah, BAE in the authors' configuration, seed 1, 2M steps; its return over
# 3 episodes and a video of the first, videos/halfcheetah_bae-authors_1.mp4.
watch: setup
	$(PY) scripts/evaluate.py docs/results/2M/HalfCheetahBulletEnv-v0__bae-authors__1/model.pt --episodes 3 \
	  --video videos/halfcheetah_bae-authors_1.mp4

# The tests run in parallel, one worker per CPU (pytest-xdist), each with one torch thread (tests/conftest.py);
# PYTEST_WORKERS=0 runs them in one process.
PYTEST_WORKERS ?= auto

test: setup lint
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) tests

# The tests without the end-to-end runs (marked slow: training, the sweep tool, the committed tables).
test-fast: setup lint
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) -m "not slow" tests

# The fast tests shuffled across all files (pytest-random-order), so that none passes only after the tests that ran before it; the
# seed is printed, and RANDOM_ORDER_SEED=<it> repeats the order.
RANDOM_ORDER_SEED ?= $(shell date +%s)
test-random: setup
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) -m "not slow" -p random_order \
	  --random-order-bucket=global --random-order-seed=$(RANDOM_ORDER_SEED) tests

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

LOCAL_SLURM_DIR ?= /tmp/bae-local-slurm
test-slurm: setup
	scripts/local_slurm.sh start || { scripts/local_slurm.sh stop; exit 1; }
	SLURM_CONF=$(LOCAL_SLURM_DIR)/slurm.conf $(PY) -m pytest -q -m slurm tests; \
	  status=$$?; scripts/local_slurm.sh stop; exit $$status

bench: setup
	$(PY) scripts/bench_advantage.py
	$(PY) scripts/bench_continuous.py

clean:
	rm -rf $(VENV) runs figures videos
