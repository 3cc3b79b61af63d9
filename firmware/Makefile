# The rig's firmware (docs/FIRMWARE.md). Everything comes from Debian packages:
#   apt install arduino-mk arduino-core-avr gcc-avr avr-libc avrdude
# and, for the simulated-AVR tests, simavr libsimavr-dev libelf-dev pkg-config.
#
#   make                      the three sketches for an Uno (BOARD=nano for a Nano), with their
#                             flash and RAM use
#   make flash SKETCH=motor_driver_board PORT=/dev/ttyACM0    flash one with avrdude
#   make tests                what the tests run: the sketches, the test builds, the
#                             protocol library for the host, and the simavr harness

SKETCHES := load_cell_board motor_driver_board imu_bridge
BOARD ?= uno
BUILD := build
HOST_LIBRARY := $(BUILD)/host/libsoftgrip_protocol.so
PROTOCOL := libraries/SoftgripProtocol

.PHONY: all sketches test-builds host sim tests flash check-packages clean

all: sketches

# One line naming what is missing, instead of a page of make errors.
check-packages:
	@missing=""; \
	for f in /usr/share/arduino/Arduino.mk:arduino-mk \
	         /usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h:arduino-core-avr \
	         /usr/bin/avr-gcc:gcc-avr /usr/lib/avr/include/avr/io.h:avr-libc; do \
	    [ -e "$${f%%:*}" ] || missing="$$missing $${f##*:}"; \
	done; \
	if [ -n "$$missing" ]; then \
	    echo "firmware: missing Debian packages:$$missing (apt install$$missing)"; exit 1; fi

# arduino-mk prints every compiler call: keep them in a log and show the sizes.
define build_sketch
	@mkdir -p $(BUILD)
	@$(MAKE) --no-print-directory -C $(1) BOARD=$(BOARD) BUILD_NAME=$(2) $(3) \
	    > $(BUILD)/$(2)-$(BOARD).log 2>&1 \
	    || { tail -20 $(BUILD)/$(2)-$(BOARD).log; echo "firmware: $(2) failed to build" \
	         "(log: firmware/$(BUILD)/$(2)-$(BOARD).log)"; exit 1; }
	@printf '%-30s %s\n' "$(2) ($(BOARD)):" "$$(avr-size -C --mcu=atmega328p --format=avr \
	    $(BUILD)/$(2)-$(BOARD)/$(2).elf | grep -E '^(Program|Data):' | sed 's/  */ /g' \
	    | paste -sd ' ' -)"
endef

sketches: check-packages
	$(call build_sketch,load_cell_board,load_cell_board)
	$(call build_sketch,motor_driver_board,motor_driver_board)
	$(call build_sketch,imu_bridge,imu_bridge)

# Builds only the tests use: a two-cell load-cell board, a two-motor board (built, so that its
# code compiles), and a motor board that hangs on purpose 300 ms after its first armed command
# (the watchdog test).
test-builds: check-packages
	$(call build_sketch,load_cell_board,load_cell_board_2cells,CELL_COUNT=2)
	$(call build_sketch,motor_driver_board,motor_driver_board_2motors,\
	    SKETCH_FLAGS=-DMOTOR_COUNT=2)
	$(call build_sketch,motor_driver_board,motor_driver_board_hang,\
	    SKETCH_FLAGS=-DSOFTGRIP_TEST_HANG_MS=300)

host: $(HOST_LIBRARY)

$(HOST_LIBRARY): $(PROTOCOL)/softgrip_protocol.c $(PROTOCOL)/softgrip_protocol.h
	@mkdir -p $(dir $@)
	cc -std=c99 -O2 -Wall -Wextra -Werror -shared -fPIC -o $@ $<

sim:
	@$(MAKE) --no-print-directory -C sim

tests: sketches test-builds host sim

flash: check-packages
	@[ -n "$(SKETCH)" ] && [ -n "$(PORT)" ] \
	    || { echo "usage: make flash SKETCH=<$(subst $() ,|,$(SKETCHES))> PORT=/dev/..."; \
	         exit 2; }
	@[ -d "$(SKETCH)" ] || { echo "firmware: no sketch $(SKETCH) (one of: $(SKETCHES))"; \
	                         exit 2; }
	$(MAKE) -C $(SKETCH) BOARD=$(BOARD) upload PORT=$(PORT)

clean:
	rm -rf $(BUILD)
	@$(MAKE) --no-print-directory -C sim clean 2>/dev/null || true
