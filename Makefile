# Fresh machine: only python3 and make are needed. Every target creates .venv if missing.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
VCAN    := ../shared/tools/with-vcan
NETNS   := ../shared/tools/with-netns
# one BLAS thread (small matrices; threads only spin on a shared machine): see firmware_py/__init__
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: demo test check test-fast test-vcan lint format bench dbc clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)          ## the hand-guiding demo on the embedded virtual bus
	$(BIN)/firmware-py demo

# The vcan guest (one CPU, mostly waiting on its slow syscalls) runs beside the in-process suite
# instead of after it: CI's total stays under its 20 minutes. Its output is kept and printed
# after the in-process suite's, and either suite failing fails the target.
test: $(STAMP) lint     ## every test: the in-process suite and, beside it, the SocketCAN suite in the vcan guest
	$(BIN)/python -m firmware_py.tools.gen_dbc --check
	$(BIN)/fw-lint dbc/firmware_py.dbc
	@log=$$(mktemp); bash .ci/vcan-tests > "$$log" 2>&1 & vcan=$$!; \
	$(BIN)/python -m pytest -q -m "not vcan" -n 2 tests; rc=$$?; \
	wait $$vcan; vrc=$$?; echo "--- SocketCAN suite (vcan guest), exit $$vrc:"; cat "$$log"; \
	rm -f "$$log"; test $$rc -eq 0 && test $$vrc -eq 0

check: $(STAMP)         ## the edit-test loop (under a minute): lint and the tests not marked slow or vcan
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -m "not vcan and not slow" -n 2 -p no:cacheprovider tests

test-fast: check

test-vcan: $(STAMP)
	bash .ci/vcan-tests

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)         ## benchmarks; figures go to bench-results/bench.json
	$(BIN)/firmware-py bench --out bench-results/bench.json

dbc: $(STAMP)
	$(BIN)/python -m firmware_py.tools.gen_dbc

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache bench-results
