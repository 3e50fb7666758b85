PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-fast lint format bench clean

# One virtual environment for everything; re-installed when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found; install Python 3.11 or run 'make PY=python3 ...'" >&2; exit 2; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $@

$(VENV): $(VENV)/.installed

demo: $(VENV)
	$(BIN)/python -m stackrl.experiments.demo --out runs/demo

lint: $(VENV)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(VENV)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

# The suite on one pytest-xdist worker per logical CPU, at most TEST_MAXPROCS (TEST_WORKERS=0:
# one process, as plain `pytest` does). STACKRL_TEST_CPU_LOG=FILE make test appends each test's
# CPU seconds, start, end and worker to FILE (tests/conftest.py), to see where the time goes.
TEST_WORKERS ?= logical
TEST_MAXPROCS ?= 4

test: $(VENV) lint
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --maxprocesses $(TEST_MAXPROCS)

# The fast tier, for the edit-test loop: everything but the slow tests (marked by hand or listed
# in tests/slow_tests.txt by measurement) and the golden-data ones; CI runs `make test`.
test-fast: $(VENV) lint
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --maxprocesses $(TEST_MAXPROCS) -m "not slow and not golden"

bench: $(VENV)
	$(BIN)/python benchmarks/sps.py

clean:
	rm -rf $(VENV) runs build *.egg-info src/*.egg-info
