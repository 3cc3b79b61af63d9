# make: build for an Uno (BOARD=nano for a Nano); make upload PORT=/dev/ttyACM0 flashes it.
ARDUINO_LIBS = SoftgripProtocol
include ../sketch.mk
