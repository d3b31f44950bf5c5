# The two commands: `make demo` and `make test`. Both create and reuse .venv at the repository root.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.robot_phm-installed

.PHONY: setup demo test bench clean

setup: $(STAMP)

# Re-runs only when the pinned requirements or the package metadata change.
$(STAMP): requirements.txt pyproject.toml setup.py setup.cfg package.xml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/robot-phm demo --loops 3

# Two workers: the live tests (ROS nodes, node processes) on one, one after the other, the
# pure ones on the other (test/conftest.py groups them); the ten slowest are listed at the end.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --durations=10 test

bench: $(STAMP)
	$(BIN)/robot-phm bench kinematics

clean:
	rm -rf $(VENV) out .pytest_cache
