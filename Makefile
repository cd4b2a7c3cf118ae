# Set-up and everyday commands. Only Python 3.11+ and make are assumed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: demo test test-slow lint docs bench bench-study figures check-install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Re-install only when the package metadata changes; the install is editable.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[reference,dask,dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/scp-dzone demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The documentation site into out/docs (git-ignored), strict: any warning or unresolved
# cross-reference fails, and every tutorial is executed (a failing cell fails the build).
$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[reference,dask,dev,docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	rm -rf docs/reference/generated out/docs
	$(BIN)/sphinx-build -E -W --keep-going -n -q -b html docs out/docs
	@echo "site: out/docs/index.html"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_disk_probability.py
	$(BIN)/python benchmarks/bench_planner.py
	$(BIN)/python benchmarks/bench_iteration.py

bench-study: $(STAMP)
	$(BIN)/python benchmarks/bench_study.py

# Every figure into out/figures (PNG + PDF), compact copies of the README's into docs/figures.
figures: $(STAMP)
	$(BIN)/python -m scp_dzone.paper_figures.docs --out out/figures --docs docs/figures

# A normal `pip install .` into a fresh venv (no editable finder, no source tree on the
# path), then the demo from another folder: what a user who installs the package gets.
check-install:
	rm -rf build/check-venv build/check-run
	$(PYTHON) -m venv build/check-venv
	build/check-venv/bin/python -m pip install --quiet .
	mkdir -p build/check-run
	cd build/check-run && ../check-venv/bin/scp-dzone demo --out out/demo

clean:
	rm -rf $(VENV) out build .pytest_cache .hypothesis docs/reference/generated
