# What every sketch's Makefile includes: arduino-mk with Debian's toolchain and core.
# A sketch's Makefile sets SKETCH_FLAGS (extra -D flags) and, optionally, BUILD_NAME.
FIRMWARE_DIR := $(realpath $(dir $(lastword $(MAKEFILE_LIST))))
ARDUINO_DIR ?= /usr/share/arduino
BOARD ?= uno
BOARD_TAG = $(BOARD)
ifeq ($(BOARD),nano)
BOARD_SUB ?= atmega328
endif
# Debian's gcc-avr 5.4 needs both: the core's C++11 code, and a <float.h> without DECIMAL_DIG.
CXXFLAGS_STD = -std=gnu++11
CPPFLAGS += -DDECIMAL_DIG=17 $(SKETCH_FLAGS)
USER_LIB_PATH = $(FIRMWARE_DIR)/libraries
BUILD_NAME ?= $(notdir $(CURDIR))
TARGET = $(BUILD_NAME)
OBJDIR = $(FIRMWARE_DIR)/build/$(BUILD_NAME)-$(BOARD)
MONITOR_PORT ?= $(PORT)
include $(ARDUINO_DIR)/Arduino.mk
