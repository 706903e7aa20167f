# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo sitl test test-quick test-full test-scenarios mutate lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The main job: the sea state 6 dive over CAN and MAVLink, lockstep, embedded defaults.
demo: $(STAMP)
	$(PY) -m hil run scenarios/ss6_dive.toml --out out/ss6_dive

# Fly the vehicle from a ground station (QGroundControl, MAVProxy on udp 127.0.0.1:14550) in
# real time until Ctrl-C; e.g. make sitl SITL_ARGS="scenarios/ss6_bow_jam.toml --gcs tcpin:127.0.0.1:5760"
SITL_ARGS ?=
sitl: $(STAMP)
	$(PY) -m hil sitl $(SITL_ARGS)

# The CI entry (.ci/run): ruff, then the suite under coverage.py on TEST_WORKERS
# pytest-xdist workers, one test file per worker at a time (a file's module fixtures, e.g.
# a HIL run, are made once), the processes it starts included (pyproject.toml
# [tool.coverage.run]); the report, also when a test failed, and the floor on the modules
# docs/testing.md names. Short tracebacks: a failure's assertion stays in view of CI's
# excerpt of the output.
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile
COVERAGE_FLOOR := hil/runner.py,tools/reproduce/chapter5.py
test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m coverage erase
	$(PY) -m coverage run -m pytest -q --tb=short $(XDIST); status=$$?; \
	  $(PY) -m coverage combine -q && $(PY) -m coverage report; exit $$status
	$(PY) -m coverage report --include=$(COVERAGE_FLOOR) --fail-under=85

# The same suite without coverage, for the edit-test loop (docs/testing.md has both times).
test-quick: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q $(XDIST)

# Everything, the slow tests too (the full chapter-5 table, every shipped scenario in full).
test-full: $(STAMP)
	$(PY) -m pytest -q -m ""

# Mutation testing (docs/testing.md): mutmut over MUTATE (mutant-name globs; default the
# module pyproject.toml's [tool.mutmut] only_mutate names), each mutant against the tests
# of the selection that reach it, at most MUTATE_TIMEOUT s of wall time; then the survivors.
MUTATE ?=
MUTATE_TIMEOUT ?= 1800
mutate: $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,mutation]'
	timeout $(MUTATE_TIMEOUT) $(PY) -m mutmut run --max-children 2 $(MUTATE); \
	  $(PY) -m mutmut results

# Every shipped scenario in full against its [expect] bounds.
test-scenarios: $(STAMP)
	$(PY) -m pytest -q -m slow tests/test_scenarios.py

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .coverage .coverage.* mutants
