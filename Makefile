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

# Regenerates the dataset and the default checkpoints from scratch (see README for timings).
# The committed checkpoint was trained on viewpoints drawn before the camera kept its
# standoff (--min-standoff 0); retrained on standoff data it measured no better (session 13).
models: $(STAMP)
	$(BIN)/dimsam collect --out data --split train --trajectories 5000 --seed 0 --min-standoff 0
	$(BIN)/dimsam collect --out data --split heldout --trajectories 200 --seed 0 --min-standoff 0
	rm -rf runs/train_work  # resume state of earlier runs would otherwise be picked up
	$(BIN)/dimsam train all --data data --out checkpoints/microwave
	# a copy of the encoder fine-tuned on the door angle (target readings, closed loops)
	$(BIN)/dimsam train angle --data data --out checkpoints/microwave
	# the push-outcome model learns from the trained DiffPush's own executed samples
	rm -rf data/rollouts data/rollouts_heldout
	$(BIN)/dimsam rollouts --checkpoint checkpoints/microwave --out data/rollouts --episodes 2400
	$(BIN)/dimsam rollouts --checkpoint checkpoints/microwave --out data/rollouts_heldout --split heldout --episodes 150 --seed 1
	$(BIN)/dimsam train outcome --data data --out checkpoints/microwave

clean-venv:
	rm -rf $(VENV)
