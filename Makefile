# `make demo` and `make test` bootstrap .venv (torch 2.13.0 CPU first), then run. `make test` also
# builds .venv-rllib for the RLlib example (ray[rllib] pins gymnasium 1.2.2; .venv has 1.4).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
RLLIB_BIN := .venv-rllib/bin
export MUJOCO_GL ?= egl

.PHONY: demo test docs bench lint clean

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

$(RLLIB_BIN)/.installed: pyproject.toml
	$(PY) -m venv .venv-rllib
	$(RLLIB_BIN)/pip install --quiet --upgrade pip
	$(RLLIB_BIN)/pip install --quiet torch==2.13.0
	$(RLLIB_BIN)/pip install --quiet -e '.[rllib]' pytest
	touch $@

demo: $(BIN)/.installed
	$(BIN)/python scripts/rollout.py --env manip_env/PandaPickAndPlace-v0 --episodes 4 --seed 1000 \
		--policy planner --option robot_look=mesh --video demo/pick_and_place.mp4 --video-episodes 4 --summary demo/summary.json --plot demo/summary.png

test: $(BIN)/.installed $(RLLIB_BIN)/.installed
	$(BIN)/python -m pytest -n 2 -q tests --ignore=tests/test_rllib.py
	$(RLLIB_BIN)/python -m pytest -q tests/test_rllib.py
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -q -d $$(mktemp -d)  # a broken reference fails

docs: $(BIN)/.installed
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -d site

bench: $(BIN)/.installed
	$(BIN)/python scripts/bench_env.py

lint: $(BIN)/.installed
	$(BIN)/ruff check manip_env planners scripts tests

clean:
	rm -rf $(VENV) .venv-rllib demo site
