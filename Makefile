# The two commands of the README: `make run` and `make test`. Both create .venv when it is missing
# (or older than pyproject.toml / constraints.txt) with the exact versions CI tested.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
RUN_ARGS ?= --duration 20

.PHONY: run test lint proto bench-all clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/smallsize match $(RUN_ARGS)

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .

proto: $(STAMP)
	$(VENV)/bin/python -c 'from core.proto import compile_protos; compile_protos(".")'

bench-all: $(STAMP)
	for b in control sim planner radio; do $(VENV)/bin/smallsize bench $$b --json; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
