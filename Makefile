# Two commands for a fresh machine: `make demo` and `make test`.
# Both (re)create .venv when it is missing or older than pyproject.toml, then run.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.dimsam-installed
PYTEST_ARGS ?=

.PHONY: demo test lint format typecheck test-fast test-slow models clean-venv venv

venv: $(STAMP)

# The stamp records the sha256 of pyproject.toml; a changed pyproject means a reinstall.
$(STAMP): pyproject.toml
	@if [ ! -x $(BIN)/python ]; then $(PY) -m venv $(VENV); fi
	$(BIN)/python -m pip install --quiet --upgrade "pip>=24"
	$(BIN)/python -m pip install --quiet -e '.[all]'
	@sha256sum pyproject.toml > $(STAMP)

demo: $(STAMP)
	$(BIN)/dimsam demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

typecheck: $(STAMP)
	$(BIN)/mypy shared_schemas

# pytest exit code 5 means "no tests collected": that is a failure here, never hidden.
test: $(STAMP) lint typecheck
	@$(BIN)/python -m pytest -m "not slow" $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests (exit 5): failing"; exit 1; fi; exit $$rc

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow $(PYTEST_ARGS)

# Regenerates the data and the default checkpoint from scratch, in the order the committed
# checkpoint was made (checkpoints/microwave/README.md, "Provenance"; wall times in
# docs/RESULTS.md). "committed:" notes say where a committed component was made otherwise.
models: $(STAMP)
	# the viewpoints the committed checkpoint was trained on, from before the camera kept its
	# 0.3 m standoff (docs/decisions/0009-camera-standoff.md)
	$(BIN)/dimsam collect --out data --split train --trajectories 5000 --seed 0 --min-standoff 0
	$(BIN)/dimsam collect --out data --split heldout --trajectories 200 --seed 0 --min-standoff 0
	rm -rf runs/train_work  # dimsam train's resume state: an earlier run's would be picked up
	# encoder, decoder, DiffPush, door classifiers, collision model, regression and EBM.
	# committed: the encoder, decoder, door classifiers and collision model were trained on an
	# earlier collection of the same command, made by the scripted pusher before it kept
	# approach margins and had the handle primitive (this code no longer makes that data), the
	# collision model then retrained by `dimsam train frames`; DiffPush and the regression were
	# retrained on this collection by `dimsam train diffpush` and `dimsam train baselines`, the
	# EBM by `dimsam train ebm`, all with the options `all` uses here
	$(BIN)/dimsam train all --data data --out checkpoints/microwave
	# the push-outcome model learns from the trained DiffPush's own executed samples.
	# committed: its rollouts were observed before the camera standoff; `dimsam rollouts`
	# observes with it
	rm -rf data/rollouts data/rollouts_heldout
	$(BIN)/dimsam rollouts --checkpoint checkpoints/microwave --out data/rollouts --episodes 2400
	$(BIN)/dimsam rollouts --checkpoint checkpoints/microwave --out data/rollouts_heldout --split heldout --episodes 150 --seed 1
	$(BIN)/dimsam train outcome --data data --out checkpoints/microwave
	# a copy of the encoder fine-tuned on the door angle (target readings, closed loops); it
	# fits its read-out calibration. committed: the calibration was refitted by `dimsam train
	# calibrate` as the estimator's reading options changed, last with today's (8 point
	# subsets of the cloud and 8 of its mirror reflection)
	$(BIN)/dimsam train angle --data data --out checkpoints/microwave
	# the collision model: labels of four obstacle kinds (door_sweep, around, cavity, reach;
	# sim/dataset/FORMAT.md), collected alone (no pushes), with today's camera standoff; the
	# reach labels (arm links reaching into the cavity) in a root of their own, both roots'
	# shards linked into one; retrains the collision component `all` trained above
	$(BIN)/dimsam collect --out data/collision --split train --trajectories 3600 --seed 0 --collision-only --collision-per-traj 10 --collision-mix door_sweep=1,around=1,cavity=1
	$(BIN)/dimsam collect --out data/collision --split heldout --trajectories 900 --seed 0 --collision-only --collision-per-traj 10 --collision-mix door_sweep=1,around=1,cavity=1
	$(BIN)/dimsam collect --out data/collision_reach --split train --trajectories 1200 --seed 7 --collision-only --collision-per-traj 10 --collision-mix reach=1
	$(BIN)/dimsam collect --out data/collision_reach --split heldout --trajectories 300 --seed 7 --collision-only --collision-per-traj 10 --collision-mix reach=1
	# labels at the states of scripted pushes, which the collision stage also shows at
	# DiffPush's renderings of those states (docs/decisions/0027-collision-on-rendered-states.md)
	$(BIN)/dimsam collect --out data/collision_states --split train --trajectories 2000 --seed 11 --collision-at-states --collision-per-traj 10 --collision-mix door_sweep=1,around=1,cavity=2,reach=1
	$(BIN)/dimsam collect --out data/collision_states --split heldout --trajectories 300 --seed 11 --collision-at-states --collision-per-traj 10 --collision-mix door_sweep=1,around=1,cavity=2,reach=1
	for s in train heldout; do mkdir -p data/collision_all/$$s; \
	  for f in data/collision/$$s/*.npz; do ln -sf ../../collision/$$s/$${f##*/} data/collision_all/$$s/; done; \
	  for f in data/collision_reach/$$s/collision_*.npz; do ln -sf ../../collision_reach/$$s/$${f##*/} data/collision_all/$$s/collision_reach_$${f##*/collision_}; done; \
	  for f in data/collision_states/$$s/collision_*.npz; do ln -sf ../../collision_states/$$s/$${f##*/} data/collision_all/$$s/collision_states_$${f##*/collision_}; done; \
	  for f in data/collision_states/$$s/shard_*.npz; do ln -sf ../../collision_states/$$s/$${f##*/} data/collision_all/$$s/shard_states_$${f##*/shard_}; done; done
	$(BIN)/dimsam train collision --data data/collision_all --out checkpoints/microwave --stage-steps collision=12000

clean-venv:
	rm -rf $(VENV)
