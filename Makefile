PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CHECK := viewers/check
CHECK_STAMP := $(CHECK)/node_modules/.installed

.PHONY: venv foxglove-check chromium demo test test-fast bench figures lint clean

venv: $(STAMP)

# Foxglove Studio's own channel parser, run by tests on recordings, and its web app for
# viewers/studio (node and npm needed)
foxglove-check: $(CHECK_STAMP)

$(CHECK_STAMP): $(CHECK)/package.json $(CHECK)/package-lock.json
	cd $(CHECK) && npm ci --no-audit --no-fund --loglevel=error
	touch $(CHECK_STAMP)

# the browser the Foxglove Studio test drives headless (Debian's package; installed when missing
# and this is root, else that one test is skipped)
chromium:
	@command -v chromium >/dev/null || [ "$$(id -u)" != 0 ] || \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
		echo "chromium could not be installed: the Foxglove Studio test will be skipped" >&2

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: venv
	$(BIN)/gridswarm run scenarios/ring5_pin3.toml

test: venv foxglove-check chromium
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
	rm -rf $(VENV) build *.egg-info $(CHECK)/node_modules
