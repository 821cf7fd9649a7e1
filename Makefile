PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ENV ?= hopper
STEPS ?=
ARGS ?=
# Install extras beside dev: `make install EXTRA=cuda` for NVIDIA GPUs (pyproject.toml).
EXTRA ?=
comma := ,
EXTRAS := dev$(if $(EXTRA),$(comma)$(EXTRA),)
BENCH_OUT ?= runs/bench.json
TRAIN_OVERRIDES := env=$(ENV) $(if $(STEPS),total_steps=$(STEPS),) $(ARGS)

.PHONY: FORCE install test test-all train evaluate render plot quickstart smoke bench compare timings lint clean

# Re-running is a no-op unless pyproject.toml changed (or EXTRA is given).
install: $(STAMP)

$(STAMP): pyproject.toml $(if $(EXTRA),FORCE,)
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (set PYTHON=...)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

test: install
	$(PY) -m pytest -q -n auto --dist loadfile --durations=15 tests

# Also the tests marked slow: the MJX rollouts of ant, walker2d and halfcheetah, the bench's
# smoke run, and the end-to-end runs that repeat a path the default suite trains.
test-all: install
	$(PY) -m pytest -q -n auto --dist loadfile --durations=15 -m "" tests

train: install
	$(PY) -m soc_jax.train $(TRAIN_OVERRIDES)

# `make evaluate RUN=runs/hopper/<stamp>`, `make render RUN=... ARGS="html=1"`: no activation needed.
RUN ?=
need-run = @test -n "$(RUN)" || { echo "give the run directory: make $@ RUN=runs/<env>/<stamp>"; exit 2; }

evaluate: install
	$(need-run)
	$(PY) -m soc_jax.evaluate run_dir=$(RUN) $(ARGS)

render: install
	$(need-run)
	$(PY) -m soc_jax.render run_dir=$(RUN) $(ARGS)

# `make plot RUNS="runs/hopper/A runs/hopper/B"`.
RUNS ?= $(RUN)
plot: install
	@test -n "$(RUNS)" || { echo "give the run directories: make plot RUNS=\"DIR ...\""; exit 2; }
	$(PY) -m soc_jax.plot $(RUNS) $(ARGS)

# Train briefly on hopper's cheap spring physics, then draw the option timeline and render an
# mp4 of one episode into the run directory.
QUICK_STAMP := $(shell date +%Y%m%d-%H%M%S)
QUICK_DIR ?= runs/quickstart/$(QUICK_STAMP)
quickstart: install
	$(PY) -m soc_jax.train env=hopper backend=spring total_steps=30000 eval_every=10000 run_dir=$(QUICK_DIR)
	$(PY) -m soc_jax.evaluate run_dir=$(QUICK_DIR)
	$(PY) -m soc_jax.render run_dir=$(QUICK_DIR)

smoke: install
	$(PY) -m soc_jax.train env=bandit total_steps=2000

bench: install
	BENCH_OUT=$(BENCH_OUT) $(PY) experiments/bench.py $(ARGS)

compare: install
	$(PY) experiments/compare.py $(ARGS)

# A fresh clone's install, quickstart, first progress line and make test, timed (docs/timings.md).
timings:
	$(PYTHON) experiments/timings.py $(ARGS)

lint: install
	$(PY) -m ruff check soc_jax envs tests experiments
	$(PY) -m ruff format --check soc_jax envs tests experiments

clean:
	rm -rf $(VENV) .jax_cache .pytest_cache
