# density_planner_ros: the two commands are `make demo` and `make test`.
# Both create .venv from requirements.lock (exact pins), build the interface package
# msg_defs/ (and vendor/tf2_msgs/) into it and install this package; a second run
# reinstalls nothing.

PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
# DDS discovery stays on this machine; the demo runs on ROS_DOMAIN_ID, the tests on domains
# of their own (test/ros_domains.py), never on this one.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 37
# Compiled bytecode goes to .venv/pycache, never next to the sources: every node process and
# command of a run reads it instead of compiling the package again (about 1 s of CPU each).
export PYTHONPYCACHEPREFIX := $(CURDIR)/$(VENV)/pycache
unexport PYTHONDONTWRITEBYTECODE

.PHONY: setup demo test benchmarks colcon-check clean

# --no-compile: pip would byte-compile all ~10,000 modules of the locked packages (torch's
# mostly), about 40 s of one core; a run compiles the few it imports, once, into .venv/pycache.
$(VENV)/.deps-stamp: requirements.lock
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q --no-compile -r requirements.lock
	@touch $@

$(VENV)/.msgs-stamp: $(VENV)/.deps-stamp $(shell find msg_defs vendor -type f 2>/dev/null)
	tools/build_msgs.sh $(VENV)
	@touch $@

$(VENV)/.pkg-stamp: $(VENV)/.deps-stamp setup.py setup.cfg package.xml
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
	@touch $@

setup: $(VENV)/.deps-stamp $(VENV)/.msgs-stamp $(VENV)/.pkg-stamp

demo: setup
	$(VENV)/bin/density-planner demo

# Two worker processes (pytest-xdist), each test file on one of them (a file's module-scoped
# node processes start once), the closed-loop files one after another on one worker, the
# longest files first (test/conftest.py: FileGroupScheduling); every ROS domain comes from
# the run's pool (test/ros_domains.py).
TEST_WORKERS ?= 2
test: setup
	$(PY) -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist loadgroup test

benchmarks: setup
	$(PY) benchmarks/prob_vs_samples.py

# Both packages in a temporary colcon workspace (as a user's clone in ws/src/), built
# against the wheels in .venv; checks the install tree and runs every node from it.
colcon-check: setup
	$(PY) tools/colcon_check.py

clean:
	rm -rf $(VENV) build *.egg-info
