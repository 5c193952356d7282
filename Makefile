# Entry points (see README): `make reproduce`, `make test`, `make docs`.
# Each creates .venv with what it needs; only Python 3.11+ and make are assumed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: reproduce test bench docs docs-serve clean

$(BIN)/python:
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ is needed, found " + sys.version'
	$(PYTHON) -m venv $(VENV)

# the project's modules compiled to bytecode once here: under PYTHONDONTWRITEBYTECODE every process a run
# starts (ffsr all's studies, their workers) would compile them again (0.3 s of CPU each); Python reads these
# while they are current and compiles in memory the modules edited since
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e .
	$(BIN)/python -m compileall -q framework controllers
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,docs]'
	$(BIN)/python -m compileall -q framework controllers
	touch $@ $(VENV)/.installed

reproduce: $(VENV)/.installed
	$(BIN)/ffsr all

test: $(VENV)/.installed-test
	$(BIN)/lint-imports --no-logo    # the layers of ARCHITECTURE.md (contract in pyproject.toml)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet    # the docs site: a warning (broken link, bad docstring) fails
	$(BIN)/python -m pytest -q -n auto --dist worksteal    # one test process per core (pytest-xdist); an idle one takes queued tests from the others

docs: $(VENV)/.installed-test
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict    # into site/

docs-serve: $(VENV)/.installed-test
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs serve

bench: $(VENV)/.installed-test
	$(BIN)/python benchmarks/bench_dynamics.py
	$(BIN)/python benchmarks/bench_scale.py
	$(BIN)/python benchmarks/bench_identification.py
	$(BIN)/python benchmarks/bench_studies.py
	$(BIN)/python benchmarks/bench_loop.py
	$(BIN)/python benchmarks/bench_figures.py
	$(BIN)/python benchmarks/bench_tests.py

clean:
	rm -rf $(VENV) build site *.egg-info
