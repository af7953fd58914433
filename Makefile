# Two entry points: `make demo` (the paper's fault studies) and `make test` (the suite).
# Each creates .venv if missing and installs the project into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test generate check clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ehafdd paper --out out/paper

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ehafdd generate --check
	$(BIN)/python -m pytest -n auto

generate: $(STAMP)
	$(BIN)/ehafdd generate

clean:
	rm -rf out build dist *.egg-info .pytest_cache .ruff_cache
