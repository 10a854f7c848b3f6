# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: this exact pin is a CPU wheel on this machine's disk; anything looser
	# would download a multi-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

# reward check -> record -> export (Minari) and import (a ROS bag) -> train (offline from the import; live,
# prefilled from the recording) -> eval against the baselines -> view -> dataset merge, filter, split and
# offline training from the successes; CQL from 100 scripted episodes against the scripted driver;
# then the committed paper-lidar agent on the paper's own task; then a smoke sweep across seeds.
demo: $(STAMP)
	mkdir -p runs
	$(BIN)/qrkit reward-audit --preset paper --episodes 5 --out runs/demo-reward-audit.json
	$(BIN)/qrkit record --out runs/demo-dataset --preset small --policy scripted --episodes 8 --seed 0 --overwrite
	$(BIN)/qrkit info runs/demo-dataset
	$(BIN)/qrkit verify runs/demo-dataset
	MINARI_DATASETS_PATH=runs/minari $(BIN)/qrkit export runs/demo-dataset --format minari --out qrkit/demo-small-v0 \
		--overwrite
	# a ROS 2 bag recorded elsewhere stands in for a robot's: one of the sample's episodes, with its world's goal
	$(BIN)/qrkit import datasets/sample-small/data/episode_000001.mcap --out runs/demo-imported --preset small \
		--goal=-3.6571,-2.3429 --overwrite
	rm -rf runs/demo-offline
	$(BIN)/qrkit train --out runs/demo-offline --preset fast --dataset runs/demo-imported --offline --steps 300
	rm -rf runs/demo-train
	$(BIN)/qrkit train --out runs/demo-train --preset fast --steps 15000 --dataset runs/demo-dataset
	$(BIN)/qrkit eval scripted runs/demo-train random --preset small --episodes 20 --seed 0 --step-budget 2000 \
		--workers 2 --out runs/demo-eval.json --plot runs/demo-paths.png --record runs/demo-eval --overwrite
	$(BIN)/qrkit view runs/demo-eval.json runs/demo-eval/demo-train runs/demo-train --save runs/demo.rrd --no-spawn --overwrite
	# the scripted driver's episodes, recorded and evaluated, as an offline training set: its successes, 25 % held out
	$(BIN)/qrkit dataset merge runs/demo-dataset runs/demo-eval/scripted --out runs/demo-scripted --overwrite
	$(BIN)/qrkit dataset filter runs/demo-scripted --outcome success --out runs/demo-successes --overwrite
	$(BIN)/qrkit dataset split runs/demo-successes --fraction 0.75 --seed 0 --out runs/demo-split --overwrite
	$(BIN)/qrkit info runs/demo-split/train
	rm -rf runs/demo-offline-successes
	$(BIN)/qrkit train --out runs/demo-offline-successes --preset fast --dataset runs/demo-split/train --offline \
		--steps 300
	# learning from logs: CQL from 100 scripted episodes, evaluated while it trains, then against its behaviour
	$(BIN)/qrkit record --out runs/demo-logs --preset small --policy scripted --episodes 100 --seed 1 --workers 2 \
		--overwrite
	rm -rf runs/demo-offline-cql
	$(BIN)/qrkit train --out runs/demo-offline-cql --preset fast --dataset runs/demo-logs --offline --objective cql \
		--steps 5000 --eval-episodes 20 --eval-every 2500
	$(BIN)/qrkit eval runs/demo-offline-cql scripted --preset small --episodes 20 --seed 1000 \
		--out runs/demo-offline-eval.json --overwrite
	$(BIN)/qrkit eval results/paper-camera/weights-seed1-step435000.pt results/paper-lidar/weights-seed0.pt scripted \
		--preset paper --episodes 10 --seed 1000 --epsilon 0.05 --workers 2 --out runs/demo-paper-eval.json --overwrite
	rm -rf runs/demo-sweep
	$(BIN)/qrkit sweep run examples/sweeps/smoke.yaml --out runs/demo-sweep --workers 2
	$(BIN)/qrkit sweep report runs/demo-sweep --plot runs/demo-sweep-curves.png
	@echo
	@echo "artifacts:"
	@echo "  runs/demo-reward-audit.json  what the paper task's reward pays still, scripted and oracle drivers"
	@echo "  runs/demo-dataset     recorded scripted episodes (ROS 2 MCAP dataset)"
	@echo "  runs/minari/qrkit/demo-small-v0  the recording as a Minari dataset (MINARI_DATASETS_PATH=runs/minari)"
	@echo "  runs/demo-imported    a ROS bag imported as a dataset, with its card README.md; runs/demo-offline trained from it"
	@echo "  runs/demo-train       the trained agent: config, metrics.jsonl, checkpoints"
	@echo "  runs/demo-eval.json   eval report: per episode, aggregate, paired comparison"
	@echo "  runs/demo-paths.png   every policy's path on the first 4 worlds"
	@echo "  runs/demo-eval/       the evaluation episodes, one dataset per policy (agent with quantiles)"
	@echo "  runs/demo.rrd         the Rerun recording: open with  .venv/bin/rerun runs/demo.rrd"
	@echo "  runs/demo-split/      the scripted successes (merged, filtered) as train and val datasets;"
	@echo "                        runs/demo-offline-successes trained offline from train"
	@echo "  runs/demo-offline-cql  CQL trained offline from 100 scripted episodes (runs/demo-logs), its held-out"
	@echo "                        success in metrics.jsonl; runs/demo-offline-eval.json against the scripted driver"
	@echo "  runs/demo-paper-eval.json  the committed paper (camera + lidar) and paper-lidar agents against scripted"
	@echo "                        on 10 paper worlds, 0.05-greedy"
	@echo "  runs/demo-sweep       a 2 algorithms x 2 seeds smoke sweep; its report: qrkit sweep report runs/demo-sweep"
	@echo "  runs/demo-sweep-curves.png  its learning curves (IQM over seeds, 95% bands)"

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

# The rule sets are in pyproject.toml ([tool.ruff], [tool.mypy]); mypy reads the venv's packages.
lint: $(STAMP)
	$(BIN)/ruff check qrkit cli tests bench docs
	$(BIN)/mypy --python-executable $(BIN)/python

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev,bench]'
	$(BIN)/python bench/bench_env.py
	$(BIN)/python bench/bench_log.py
	$(BIN)/python bench/bench_agent.py
	$(BIN)/python bench/bench_target_cache.py
	$(BIN)/python bench/bench_learning.py
	$(BIN)/python bench/bench_eval.py

clean:
	rm -rf $(VENV) build dist *.egg-info runs
