# make: build for an Uno (BOARD=nano for a Nano); make upload PORT=/dev/ttyUSB0 flashes it.
# CELL_COUNT=2 builds the two-cell board.
ARDUINO_LIBS = SoftgripProtocol
ifdef CELL_COUNT
override SKETCH_FLAGS += -DCELL_COUNT=$(CELL_COUNT)
endif
include ../sketch.mk
