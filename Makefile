# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: this exact pin is a CPU wheel on this machine's disk; anything looser
	# would download a multi-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/qrkit eval random scripted --preset small --episodes 20 --seed 0
	$(BIN)/qrkit eval random scripted --preset paper --episodes 10 --seed 0
	$(BIN)/qrkit record --out runs/demo-dataset --preset small --policy scripted --episodes 8 --seed 0 --overwrite
	$(BIN)/qrkit info runs/demo-dataset
	$(BIN)/qrkit verify runs/demo-dataset
	rm -rf runs/demo-train
	$(BIN)/qrkit train --out runs/demo-train --preset fast --steps 15000 --dataset runs/demo-dataset
	$(BIN)/qrkit eval runs/demo-train random scripted --preset small --episodes 20 --seed 0

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev,bench]'
	$(BIN)/python bench/bench_env.py
	$(BIN)/python bench/bench_log.py
	$(BIN)/python bench/bench_agent.py
	$(BIN)/python bench/bench_replay_memory.py
	$(BIN)/python bench/bench_learning.py

clean:
	rm -rf $(VENV) build dist *.egg-info runs
