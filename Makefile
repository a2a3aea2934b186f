# The two commands of the README: `make run` and `make test`. Both create .venv when it is missing
# (or older than pyproject.toml / constraints.txt) with the exact versions CI tested.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
# a 20 s game: both teams' complete stacks against each other, the internal referee, the UI
RUN_ARGS ?= --both-teams --duration 20
# what the simulated cameras give the stack: frames (rendered images through our detector: vision
# in the loop, about half real time on 2 cores) or detections (the sim's noise model, faster than
# real time): make run CAMERA_PATH=detections
CAMERA_PATH ?= frames

CHROMIUM := /usr/bin/chromium

.PHONY: run test lint proto bench-all clean chromium

$(STAMP): pyproject.toml constraints.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	$(VENV)/bin/python -m planner.native.build
	$(VENV)/bin/python -m host.kernels
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/smallsize match $(RUN_ARGS) --camera-path $(CAMERA_PATH)

# The suite on every core (pytest-xdist): the 2-minute games overlap the rest, the wall-clock
# stacks (marked `alone`) run with nothing beside them (docs/testing.md). TEST_JOBS=0: one process.
TEST_JOBS ?= auto

test: $(STAMP) chromium
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -n $(TEST_JOBS) --dist loadfile --no-loadscope-reorder

# The browser tests drive Debian's Chromium (Playwright cannot download a browser of its own here).
chromium:
	@test -x $(CHROMIUM) || { \
	  if ! command -v apt-get >/dev/null; then \
	    echo "make: $(CHROMIUM) is missing and there is no apt-get: install Chromium there" \
	         "(the browser tests fail without it in CI)" >&2; \
	  elif [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	  else \
	    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	  fi; }

lint: $(STAMP)
	$(VENV)/bin/ruff check .

proto: $(STAMP)
	$(VENV)/bin/python -c 'from core.proto import compile_protos; compile_protos(".")'

bench-all: $(STAMP)
	for b in control sim planner radio ui; do $(VENV)/bin/smallsize bench $$b --json; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
