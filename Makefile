# madrc-offboard — the README's commands. `make test` is what CI runs (.ci/run).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test lint demo study bench sitl-test clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	# MAVProxy as a router between emulator and clients (tests): without its GUI
	# dependencies (vtk, opencv: ~1 GB), which a headless router does not use.
	$(BIN)/python -m pip install --quiet --no-deps 'MAVProxy>=1.8' 'pyserial>=3.5'
	touch $(STAMP)

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest

# The emulator plus `fly` of the unit ramp: figures printed, plots written.
demo: install
	$(BIN)/madrc-offboard demo --out demo-out

# The paper's simulation study (Figs. 3-9) without MAVLink.
study: install
	$(BIN)/madrc-offboard study --out study-out

# Opt-in, not part of `make test`: flies the SITLs the user built (PX4_SITL, ARDUPILOT_SITL;
# README "Flying real firmware"). Needs root (a network namespace per run).
# SITL_ARGS passes options on, e.g. SITL_ARGS="--config config/autopilot-thrust.yaml".
sitl-test: install
	$(BIN)/python tools/sitl/sitl_test.py $(SITL_ARGS)

bench: install
	$(BIN)/python benchmarks/bench_tick.py
	$(BIN)/python benchmarks/bench_wake.py
	$(BIN)/python benchmarks/bench_lockstep.py
	$(BIN)/python benchmarks/bench_emulator_fleet.py
	$(BIN)/python benchmarks/bench_fleet_cpu.py
	$(BIN)/python benchmarks/bench_link.py
	$(BIN)/python benchmarks/bench_identify_flight.py

clean:
	rm -rf $(VENV) demo-out study-out sitl-out build dist *.egg-info .pytest_cache .ruff_cache
