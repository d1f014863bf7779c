# fourierpc: the two commands of README.md, plus helpers.
#   make demo   install into .venv and train + roll out on the built-in precision task
#   make test   install into .venv (with the simulators) and run ruff, the whole pytest suite (with the
#               notebooks) and the strict docs build
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DEMO_EXTRAS := text,fast
TEST_EXTRAS := dev,docs,tutorials,text,clip,maniskill,robosuite,import
HASH := $(shell cat pyproject.toml .ci/constraints.txt | cksum | cut -d' ' -f1)
SIMENV := $(VENV)/sim-env.sh
PIP := $(BIN)/python -m pip install -q -c .ci/constraints.txt "torch==2.14.1" "torchvision==0.29.1"

.PHONY: install install-test sim-setup demo test lint pytest docs docs-serve clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.demo-$(HASH): pyproject.toml .ci/constraints.txt | $(BIN)/python
	$(PIP) -e ".[$(DEMO_EXTRAS)]"
	touch $@

$(VENV)/.test-$(HASH): pyproject.toml .ci/constraints.txt | $(BIN)/python
	$(PIP) -e ".[$(TEST_EXTRAS)]"
	touch $@

install: $(VENV)/.demo-$(HASH)

install-test: $(VENV)/.test-$(HASH)

# CPU rendering for ManiSkill3 (Vulkan lavapipe) and MuJoCo (EGL); see .ci/setup-sim.sh.
sim-setup:
	bash .ci/setup-sim.sh | grep -v OMP_NUM_THREADS > $(SIMENV)

demo: install
	$(BIN)/fourierpc fit

lint: install-test
	$(BIN)/ruff check fourierpc tests benchmarks studies tutorials docs/hooks.py
	$(BIN)/ruff format --check fourierpc tests benchmarks studies

pytest: install-test sim-setup
	. ./$(SIMENV); FOURIERPC_FAST=1 HF_HUB_OFFLINE=1 $(BIN)/python -m pytest tests --nbmake tutorials

docs: install-test
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

test: lint pytest docs

docs-serve: install-test
	$(BIN)/mkdocs serve

clean:
	rm -rf $(VENV) site .pytest_cache .ruff_cache
