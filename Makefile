# Quick start:  make run   (the main job)   and   make test   (the test suite).
# Both create the virtual environment .venv on first use and install environment.txt into it.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lab clean-cache

# JupyterLab settings of the project's environment: a double-click on a notebook's .py opens it as a notebook
LAB_SETTINGS := $(VENV)/share/jupyter/lab/settings

$(STAMP): environment.txt pyproject.toml jupyter/overrides.json
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; set PYTHON=/path/to/python3.11"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -r environment.txt
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	mkdir -p $(LAB_SETTINGS) && cp jupyter/overrides.json $(LAB_SETTINGS)/overrides.json
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/python -m ablations run nuscenes_ablation --preset quick --seeds 0 --out results/quick

test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadgroup  # one process per core, at most 4 (each holds torch); grouped tests share a process

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

bench: $(STAMP)
	-$(BIN)/python benchmarks/world_hashes.py  # reports a changed world; another CPU may round differently, so go on
	$(BIN)/python benchmarks/world_speed.py
	$(BIN)/python benchmarks/model_speed.py --budgets
	$(BIN)/python benchmarks/navhard_speed.py

clean-cache:
	rm -rf .cache
