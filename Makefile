# Two commands for a fresh machine: `make demo` (the main job, on the digital twin) and
# `make test`. Both create .venv and install msplab into it on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-heavy bench mutate clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# DAQP's C sources for the float MPC build (msplab.codegen.daqp_source): its PyPI sdist, fetched once
DAQP_SRC := $(VENV)/.daqp-src
$(DAQP_SRC): $(STAMP) src/msplab/codegen/daqp_source.py
	$(BIN)/python -m msplab.codegen.daqp_source
	touch $(DAQP_SRC)

demo: $(STAMP)
	$(BIN)/msplab demo --out out/demo

test: $(STAMP) $(DAQP_SRC)
	$(BIN)/python -m pytest -n 2 -q -m "not heavy and not realtime"
	$(BIN)/python -m pytest -q -m "realtime and not heavy"

test-heavy: $(STAMP) $(DAQP_SRC)
	$(BIN)/python -m pytest -n 2 -q -m heavy

bench: $(STAMP) $(DAQP_SRC)
	$(BIN)/pip install --quiet -e '.[dev,bench]'
	for f in benchmarks/*.py; do $(BIN)/python $$f || exit 1; done

# Mutation testing (slow, not in CI): `make mutate MODULES="hardware/firmware.py models/valve.py"`;
# no MODULES: every target of tools/mutate.py. Summary: out/mutate/summary.json.
mutate: $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,mutate]'
	$(BIN)/python tools/mutate.py $(MODULES)

clean:
	rm -rf $(VENV) out .pytest_cache
