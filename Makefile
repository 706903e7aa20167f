# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo sitl test test-scenarios lint clean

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

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q

# Every shipped scenario in full against its [expect] bounds.
test-scenarios: $(STAMP)
	$(PY) -m pytest -q -m slow tests/test_scenarios.py

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
