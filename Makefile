# `make demo` and `make test` bootstrap .venv (torch 2.13.0 CPU first), then run.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: demo test bench lint clean

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/python scripts/rollout.py --env manip_env/PandaPickAndPlace-v0 --episodes 4 --seed 1000 \
		--policy planner --video demo/pick_and_place.mp4 --video-episodes 4 --summary demo/summary.json --plot demo/summary.png

test: $(BIN)/.installed
	$(BIN)/python -m pytest -n 2 -q tests

bench: $(BIN)/.installed
	$(BIN)/python scripts/bench_env.py

lint: $(BIN)/.installed
	$(BIN)/ruff check manip_env planners scripts tests

clean:
	rm -rf $(VENV) demo
