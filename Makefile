# Two entry points (see README): `make run` and `make test`. Each creates .venv, installs the
# project with its dependencies, and installs the system build tools (cmake, C and C++
# compilers, Eigen 3 for the compiled MPC step) when they are missing.
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: run test bench fuzz tools install clean wheel-check lint

run: install
	$(VENV)/bin/orchestrator export
	$(VENV)/bin/orchestrator run siso_paper
	$(VENV)/bin/orchestrator inspect runs/siso_paper.rrd

# Two pytest workers, one test file each at a time (a file's module fixtures are built once), in the
# order tests/conftest.py collects them (the slow files first, so that no long file is left to one
# worker at the end); the 15 slowest tests are listed at the end (what to trim). The studies' tests
# (`-m study`: `reproduce --quick`'s report) run in the wheel check, on the report the wheel writes.
test: install
	$(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --durations=15 -m "not study"

lint: install
	$(VENV)/bin/ruff check .

bench: install
	$(PY) -m pip install --quiet -c constraints.txt -e ".[test,bench]"
	$(PY) -m benchmarks

# The long random fuzz run of the scenario, plant-spec, events-file and FMU loaders and the typed commands (the suite
# runs a short fixed one)
FUZZ_EXAMPLES ?= 3000
fuzz: install
	FUZZ_PROFILE=long FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest -q -p no:cacheprovider \
	  --hypothesis-show-statistics tests/test_fuzz_loaders.py

install: $(STAMP)

# The install builds the compiled MPC step (CMakeLists.txt, scikit-build-core: about a minute the
# first time); constraints.txt pins the tested versions of every dependency.
$(STAMP): pyproject.toml constraints.txt CMakeLists.txt solvers/mpc/cpp/CMakeLists.txt \
          solvers/mpc/cpp/fast_step.cpp solvers/mpc/cpp/fetch_sources.py | tools
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[test]"
	touch $(STAMP)

# A wheel of the checkout, installed into a fresh virtual environment outside it, runs the MIMO case
# and the quick reproduction there (no checkout on its path; the FMUs and caches in its own folder);
# the studies' tests then check that report.
wheel-check: install
	bash .ci/wheel-check

tools:
	@command -v cmake >/dev/null 2>&1 && command -v cc >/dev/null 2>&1 && command -v c++ >/dev/null 2>&1 \
	  && [ -f /usr/include/eigen3/Eigen/Dense ] || { \
	  echo "installing cmake, C and C++ compilers and Eigen 3"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq cmake gcc g++ libc6-dev libeigen3-dev >/dev/null; }

clean:
	rm -rf build runs
