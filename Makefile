PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-fast bench figures lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: venv
	$(BIN)/gridswarm run scenarios/ring5_pin3.toml

test: venv
	$(BIN)/python -m pytest tests selector agents bus plant swarm

test-fast: venv
	$(BIN)/python -m pytest tests selector agents bus plant swarm -m "not processes"

bench: venv
	$(BIN)/python bench/selector.py
	$(BIN)/python bench/plant.py
	$(BIN)/python bench/bus.py
	$(BIN)/python bench/record.py
	$(BIN)/python bench/modes.py
	$(BIN)/python bench/sweep.py

figures: venv
	$(BIN)/python studies/figures.py

lint: venv
	$(BIN)/ruff check .
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build *.egg-info
