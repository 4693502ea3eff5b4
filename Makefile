# Two commands for a fresh machine: `make demo` (the main job, on the digital twin) and
# `make test`. Both create .venv and install msplab into it on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-heavy bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/msplab demo --out out/demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m "not heavy and not realtime"
	$(BIN)/python -m pytest -q -m "realtime and not heavy"

test-heavy: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m heavy

bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,bench]'
	for f in benchmarks/*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
