# Two commands on a fresh machine: `make run` (a recorded closed-loop engagement and its
# report) and `make test` (the whole suite). Both create the environment when it is missing.
PYTHON ?= python3
VENV ?= .venv
PACKAGES := clutch_msgs_config clutch_plant clutch_controller clutch_bag clutch_analysis clutch_sim clutch_foxglove clutch_can launch_scripts
BIN := $(VENV)/lib/launch_scripts
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: env browser run test lint bench bench-details clean

$(VENV)/.installed: requirements.txt $(foreach p,$(PACKAGES),$(p)/setup.py)
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q -r requirements.txt
	for p in $(PACKAGES); do $(VENV)/bin/pip install -q --no-deps --no-build-isolation -e $$p || exit 1; done
	touch $@

env: $(VENV)/.installed

# Debian's chromium + chromedriver for the browser tests of the HTML pages, installed when
# missing (nothing to do when present); where that is impossible those tests are skipped.
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
	    chromium chromium-driver; } >/dev/null \
	  || echo "make: chromium could not be installed: the browser tests will be skipped"; \
	elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then \
	  { sudo apt-get update -q && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
	    chromium chromium-driver; } >/dev/null \
	  || echo "make: chromium could not be installed: the browser tests will be skipped"; \
	else echo "make: no chromium/chromedriver and no root apt-get: the browser tests will be skipped"; fi

# the rig's nodes and its recorder in one process (the same bag as three processes, with
# one start-up instead of three; docs/ros2.md), then the report and the offline comparison
run: env
	$(BIN)/clutch-rig --scenario standard_launch --one-process $(RUN_ARGS)

test: env browser
	$(VENV)/bin/python -m pytest -q

lint: env
	$(VENV)/bin/ruff check .

# ONE table of the rig's speed (~6 min of full CPU: run it on an idle machine), each row against
# its baseline in the same run; writes docs/benchmarks.md with the machine it ran on
bench: env
	$(VENV)/bin/python benchmarks/bench.py --page docs/benchmarks.md

# every bench script's own detailed figures (~10 min)
bench-details: env
	$(VENV)/bin/python benchmarks/bench_bag.py
	$(VENV)/bin/python benchmarks/bench_closed_loop.py
	$(VENV)/bin/python benchmarks/bench_controller.py
	$(VENV)/bin/python benchmarks/bench_foxglove.py
	$(VENV)/bin/python benchmarks/bench_kernel.py
	$(VENV)/bin/python benchmarks/bench_realtime.py

clean:
	rm -rf $(VENV) build install log runs
