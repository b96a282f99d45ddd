# balance-harness: one-command set-up. `make demo` and `make test` create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint typecheck pytest reproduce bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	@echo "compiling the numba kernels once (cached in controllers/__pycache__, about 30 s)"
	for args in "--controller classic" "--controller robust" "--controller robust_plus" \
	            "--controller robust --set controllers.robust.bound=paper"; do \
	    $(BIN)/balance-harness run reach_far $$args --set duration=0.05 >/dev/null || exit 1; \
	done
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/balance-harness batch scenarios/reach_far.toml --demo --cells m10_c20 --trials 5 --workers 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# mypy finds packages by folder name, not through setuptools' package-dir: it checks balance_harness in a
# tree of links that lays the root's folders out as the installed package
TYPECHECK := build/typecheck
typecheck: $(STAMP)
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)/balance_harness
	for f in harness/* models controllers scenarios; do ln -s "$$PWD/$$f" $(TYPECHECK)/balance_harness/; done
	MYPYPATH=$(TYPECHECK) $(BIN)/mypy -p balance_harness

# Foxglove's JS reader stack for tests/test_foxglove.py (from the npm registry; skipped without npm)
tests/js/node_modules: tests/js/package.json
	if command -v npm >/dev/null; then npm install --prefix tests/js --no-audit --no-fund --loglevel=error; fi

pytest: $(STAMP) tests/js/node_modules
	$(BIN)/python -m pytest -q

test: lint typecheck pytest

reproduce: $(STAMP)
	$(BIN)/balance-harness reproduce --out logs/reproduce

bench: $(STAMP)
	$(BIN)/balance-harness bench --json logs/bench.json

clean:
	rm -rf $(VENV) build *.egg-info
