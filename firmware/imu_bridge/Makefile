# make: build for an Uno (BOARD=nano for a Nano); make upload PORT=/dev/ttyUSB0 flashes it.
ARDUINO_LIBS = SoftgripProtocol Wire
# Room for four IMU frames: a pass that sends two never waits for the UART.
override SKETCH_FLAGS += -DSERIAL_TX_BUFFER_SIZE=128
include ../sketch.mk
