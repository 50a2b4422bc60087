# pneumatic_cascade: two commands for a fresh machine.
#   make demo   set everything up, run the main job
#   make test   set everything up, run the whole test suite
# (make lint: ruff (ruff.toml), run by CI before the tests; make test-fast: the ROS-free tier;
#  make bench: benchmarks; make bench-compensation: tracking through ROS with and without the
#  identified model (about 20 min); make soak: 30 min of the ROS system, SOAK_ARGS="--minutes N --no-composed";
#  make bench-hardware: modbus loop stalls, trips, e-stop latency, BENCH_ARGS="--runs N --estop-calls 50";
#  make bench-ident: identification on 5 x 20 seeded random plants offline (about 25 min), IDENT_ARGS="--seeds 1,2 --plants N";
#  make venv: only the set-up)
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= $(shell command -v python3.11 || command -v python3)
STAMP := $(VENV)/.installed-$(shell cat requirements.txt setup.py | md5sum | cut -c1-12)
# DDS discovery stays on this machine; every test run picks its own ROS_DOMAIN_ID (test/conftest.py).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MPLBACKEND := Agg

.PHONY: venv demo test test-fast bench bench-compensation bench-hardware bench-ident soak clean lint

$(STAMP): requirements.txt setup.py
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else "ROS 2 Jazzy wheels need CPython 3.11, found " + sys.version)'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

venv: $(STAMP)

demo: venv
	$(VENV)/bin/pneumatic-cascade demo

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: venv
	$(PY) -m pytest -q test

# the tier without ROS: no ROS node started, no rclpy imported (markers: setup.cfg, test/conftest.py)
test-fast: venv
	$(PY) -m pytest -q -m "not ros and not acceptance" test

bench: venv
	$(PY) scripts/bench.py

bench-compensation: venv
	$(PY) scripts/bench_compensation.py --identify-payload --true-model --extra

bench-hardware: venv
	$(PY) scripts/bench_hardware_loop.py $(BENCH_ARGS)

bench-ident: venv
	$(PY) scripts/bench_ident_family.py $(IDENT_ARGS)

soak: venv
	$(PY) scripts/soak.py $(SOAK_ARGS)

clean:
	rm -rf build install log out runs .pytest_cache
