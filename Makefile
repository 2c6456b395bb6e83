PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CHECK := viewers/check
CHECK_STAMP := $(CHECK)/node_modules/.installed

.PHONY: venv foxglove-check chromium demo test test-fast bench figures lint docs clean

venv: $(STAMP)

# Foxglove Studio's own channel parser, run by tests on recordings, and its web app for
# viewers/studio (node and npm needed)
foxglove-check: $(CHECK_STAMP)

$(CHECK_STAMP): $(CHECK)/package.json $(CHECK)/package-lock.json
	@echo "make: installing beyond the venv: the locked npm packages of $(CHECK) (Foxglove's own MCAP parser and Studio, for the recording and viewer tests)" >&2
	cd $(CHECK) && npm ci --no-audit --no-fund --loglevel=error
	touch $(CHECK_STAMP)

# the browser the Foxglove Studio test drives headless: Debian's chromium package, installed with
# apt-get when missing and this is root; else that one test is skipped, and this says so
FOXGLOVE_TEST := tests/test_viewers_cut_trip.py::test_foxglove_studio_plots_every_sample_with_the_layout
SKIP_NOTE := the Foxglove Studio test ($(FOXGLOVE_TEST)) will be skipped
chromium:
	@if command -v chromium >/dev/null; then :; \
	elif [ "$$(id -u)" != 0 ]; then \
		echo "make: chromium is not installed and installing it needs root: $(SKIP_NOTE) (apt-get install chromium to run it)" >&2; \
	elif ! command -v apt-get >/dev/null; then \
		echo "make: chromium is not installed and there is no apt-get here: $(SKIP_NOTE)" >&2; \
	else \
		echo "make: installing beyond the venv, as root with apt-get: Debian's chromium package, the headless browser of the Foxglove Studio test" >&2; \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
		echo "make: chromium could not be installed: $(SKIP_NOTE)" >&2; \
	fi

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,grids]'
	touch $(STAMP)

demo: venv
	$(BIN)/gridswarm run scenarios/ring5_pin3.toml

test: venv foxglove-check chromium
	$(BIN)/python -m pytest tests selector agents bus plant gridswarm

test-fast: venv
	$(BIN)/python -m pytest tests selector agents bus plant gridswarm -m "not processes"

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
	$(BIN)/lint-imports

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev,docs]'
	touch $(DOCS_STAMP)

# the site: the pages of docs/, the API reference from the docstrings, the CLI reference from the
# parsers; warnings (a broken link, an unresolved reference) fail the build
docs: $(DOCS_STAMP)
	DISABLE_MKDOCS_2_WARNING=true NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) build site *.egg-info $(CHECK)/node_modules
	find recordings -mindepth 1 -maxdepth 1 ! -name .gitkeep -exec rm -rf {} +
