# Everyday commands. `make demo` and `make test` are all the set-up a fresh machine needs:
# both build .venv first (once; later runs reuse it until requirements.txt or setup.py change).

PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.softgrip-installed
BIN := $(VENV)/bin

.PHONY: all venv demo test lint pytest unit system bench soak fuzz build firmware flash clean
MINUTES ?= 30
STREAMS ?= 100000
EXAMPLES ?= 2000

all: test

$(STAMP): requirements.txt setup.py setup.cfg package.xml tools/make-venv
	@PYTHON=$(PYTHON) VENV=$(VENV) ./tools/make-venv

venv: $(STAMP)

demo: $(STAMP)
	@$(BIN)/softgrip demo

lint: $(STAMP)
	$(BIN)/ruff check softgrip_ros test bench tools firmware launch setup.py

pytest: $(STAMP)
	$(BIN)/python -m pytest

test: lint pytest

# A developer's loop, `make test` split in two by the `system` marker (rules in test/conftest.py).
# unit: no ROS graph, no child process, no browser, under a minute; a unit test that starts one
# fails. system: the node and whole-suite tests (the same as `pytest -m system`).
unit: $(STAMP)
	$(BIN)/python -m pytest -m "not system"

system: $(STAMP)
	$(BIN)/python -m pytest -m system

bench: $(STAMP)
	$(BIN)/python bench/run.py

# Not part of `make test`: trials in a loop with random faults, then what grew (MINUTES=30).
soak: $(STAMP)
	$(BIN)/python bench/soak/soak.py --minutes $(MINUTES)

# Not part of `make test`, which runs fewer: the clock mapper over STREAMS random device
# streams, and EXAMPLES broken files, bags and argument lists per command-line property test.
fuzz: $(STAMP)
	SOFTGRIP_CLOCK_STREAMS=$(STREAMS) $(BIN)/python -m pytest -q test/devices/test_clock_streams.py
	SOFTGRIP_FUZZ_EXAMPLES=$(EXAMPLES) $(BIN)/python -m pytest -q test/test_cli_inputs.py

# A colcon build into build/, install/ and log/, as on a machine with ROS 2 installed.
build: $(STAMP)
	$(BIN)/colcon build --base-paths .

# The rig's boards (docs/FIRMWARE.md): the three sketches with their flash and RAM use, and
# one flashed with avrdude (SKETCH=load_cell_board|motor_driver_board|imu_bridge, PORT=...,
# BOARD=uno or nano). Debian packages only: arduino-mk arduino-core-avr gcc-avr avr-libc avrdude.
firmware:
	@$(MAKE) --no-print-directory -C firmware

flash:
	@$(MAKE) --no-print-directory -C firmware flash SKETCH=$(SKETCH) PORT=$(PORT)

clean:
	rm -rf $(VENV) build install log .pytest_cache .ruff_cache .hypothesis firmware/build
