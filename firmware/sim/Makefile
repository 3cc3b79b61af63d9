# softgrip_sim: the simavr harness the firmware tests run the sketches on (softgrip_sim.c).
# Needs the Debian packages simavr libsimavr-dev libelf-dev pkg-config.
#
#   make -C firmware/sim          build firmware/sim/softgrip_sim
#   make -C firmware/sim clean

CC ?= cc
CFLAGS ?= -O2
CFLAGS += -std=c99 -Wall -Wextra
PACKAGES := simavr simavrparts
HAVE_SIMAVR := $(shell pkg-config --exists $(PACKAGES) 2>/dev/null && echo yes)
SIMAVR_CFLAGS := $(shell pkg-config --cflags $(PACKAGES) 2>/dev/null)
SIMAVR_LIBS := $(shell pkg-config --libs $(PACKAGES) 2>/dev/null)
LIBS := $(SIMAVR_LIBS) -lelf -lpthread -lutil -lm

SOURCES := softgrip_sim.c hx711.c mpu6050.c
HEADERS := sim.h

.PHONY: all clean check-packages

all: softgrip_sim

# One line naming what to install, instead of a page of missing-header errors.
check-packages:
	@[ "$(HAVE_SIMAVR)" = yes ] || { echo "softgrip_sim: pkg-config cannot find simavr" \
	    "(apt install simavr libsimavr-dev libelf-dev pkg-config)"; exit 1; }

softgrip_sim: $(SOURCES) $(HEADERS) Makefile | check-packages
	$(CC) $(CFLAGS) $(SIMAVR_CFLAGS) -o $@ $(SOURCES) $(LDFLAGS) $(LIBS)

clean:
	rm -f softgrip_sim
