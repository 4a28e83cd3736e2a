# Quick start: `make demo` and `make test`. Both build .venv first (idempotent).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-fast lint bench docs mutate experiments clean

venv: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml requirements-ros.txt requirements-dev.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-ros.txt -r requirements-dev.txt
	$(PY) -m pip install --quiet -e ".[fast,live,sweep]"  # extras: "fast" numba compiles the plant, "live" foxglove-sdk, "sweep" dask distributed
	@touch $(STAMP)

demo: venv
	$(VENV)/bin/ptmpc demo $(DEMO_ARGS)   # e.g. make demo DEMO_ARGS=--baselines

test: venv
	$(PY) -m pytest -q test

# the core only (no rclpy/DDS, no full laps): a quick check while editing
test-fast: venv
	$(PY) -m pytest -q -m "not ros and not slow" test

lint: venv
	$(VENV)/bin/ruff check path_tracking_mpc sim_plant test

bench: venv
	$(VENV)/bin/ptmpc bench

# docs/ros_interface.md and docs/parameters.md from the code (test/lint/test_generated_docs.py checks them)
docs: venv
	$(PY) tools/generate_docs.py

# Mutation testing of mpc.py, tire.py and classifier.py (setup.cfg [mutmut]); survivors are listed.
mutate: venv
	$(PY) -m pip install --quiet mutmut
	$(VENV)/bin/mutmut run --max-children 2 || true
	$(VENV)/bin/mutmut results

clean:
	rm -rf $(VENV) build install log runs mutants
