# Two commands from a fresh clone: `make run` (the main job) and `make test` (the whole suite).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test setup clean

# One line per step. pip runs at -qq: errors still print (and fail the step); warnings do not,
# among them the machine's pip config naming package folders that do not exist.
PIP := $(BIN)/python -m pip install -qq --disable-pip-version-check

$(BIN)/python:
	@echo "setup: creating $(VENV) ($$($(PY) --version))"
	@$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	@echo "setup: updating pip"
	@$(PIP) --upgrade pip
	@echo "setup: installing micron-laser and its dependencies (a minute or two the first time)"
	@$(PIP) -e '.[test]'
	@touch $(STAMP)
	@echo "setup: ready: $(BIN)/micron"

setup: $(STAMP)

run: setup
	@echo "run: micron session --scenario handheld --threshold-um 100"
	@$(BIN)/micron session --scenario handheld --threshold-um 100

test: setup
	@echo "test: system packages the tests use (docker-compose, chromium)"
	@bash tests/setup_system.sh
	@echo "test: $(BIN)/python -m pytest -q -n 2 --dist loadfile"
	@$(BIN)/python -m pytest -q -n 2 --dist loadfile

clean:
	rm -rf $(VENV) runs .pytest_cache
