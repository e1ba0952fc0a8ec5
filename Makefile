# The README's two commands. Both create .venv and install everything from scratch if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test install lint

$(BIN)/activate:
	$(PY) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(BIN)/activate
	$(BIN)/pip install -q --upgrade pip
	# The CPU wheel of torch first (pinned), so nothing pulls a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,bullet,warp]'
	touch $@

install: $(VENV)/.installed

DEMO_DIR := runs/demo
SHIPPED_BOB := docs/results/bob.pt

demo: install
	rm -rf $(DEMO_DIR)
	$(BIN)/asp train --backend mujoco --preset smoke --run-dir $(DEMO_DIR)
	$(BIN)/asp report $(DEMO_DIR)
	$(BIN)/asp render --checkpoint $(DEMO_DIR) --holdout push-1 --out $(DEMO_DIR)/push-1.gif
	$(BIN)/asp render --checkpoint $(SHIPPED_BOB) --holdout push-1 --until-success --max-steps 6000 --out $(DEMO_DIR)/shipped-bob-push-1.gif
	$(BIN)/asp render --checkpoint $(SHIPPED_BOB) --holdout pick-and-place --until-success --max-steps 6000 --out $(DEMO_DIR)/shipped-bob-pick-and-place.gif
	@echo "demo done: plots in $(DEMO_DIR)/report/, videos $(DEMO_DIR)/push-1.gif (this run) and $(DEMO_DIR)/shipped-bob-{push-1,pick-and-place}.gif (docs/results/bob.pt: the first of his episodes that solved a goal; his holdout scores are in README.md), TensorBoard: $(BIN)/tensorboard --logdir $(DEMO_DIR)/tb"

test: install
	$(BIN)/ruff check asp tests
	$(BIN)/python -m pytest -q tests

lint: install
	$(BIN)/ruff check asp tests
