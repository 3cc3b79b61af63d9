/*
 * sim.h: what the parts of softgrip_sim share (see softgrip_sim.c for what the harness is).
 *
 * softgrip_sim.c owns the simulation loop, the output stream and the pin helpers; hx711.c
 * and mpu6050.c are the two peripheral models. Everything here runs in the simulation
 * thread only: simavr is not thread-safe, so the stdin thread never calls into these.
 */
#ifndef SOFTGRIP_SIM_H
#define SOFTGRIP_SIM_H

#include <stdint.h>

#include "sim_avr.h"
#include "avr_ioport.h"

/* ---- output (softgrip_sim.c) ---- */

/* Simulated time of a cycle count, in ns, exact for any run length. */
uint64_t sim_cycles_to_ns(avr_cycle_count_t cycles);

/* One event line: "KIND SIM_NS WALL_NS" then the formatted rest, if any. */
void sim_emit(avr_cycle_count_t cycle, const char *kind, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* One "error MESSAGE" line. */
void sim_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

/* ---- pins (softgrip_sim.c) ---- */

/* An Arduino Uno pin number resolved to the simavr port that carries it. */
struct pinref {
    int arduino;          /* D0..D19 as the sketches number them */
    char port;            /* 'B', 'C' or 'D' */
    uint8_t bit;
    avr_ioport_t *io;     /* simavr's port module, for its register addresses */
    avr_irq_t *irq;       /* the pin's IRQ: raising it drives the pin from outside */
};

/* Fills *p for Arduino pin `arduino`; returns 0, or -1 if the MCU has no such pin. */
int pin_resolve(avr_t *avr, int arduino, struct pinref *p);

/* Drive an input pin from a part outside the MCU, as its push-pull output would. */
void pin_drive_external(avr_t *avr, const struct pinref *p, int level);

/* What the MCU itself drives on the pin: the PORT bit if DDR makes it an output, else 0. */
int pin_driven_level(avr_t *avr, const struct pinref *p);

/*
 * Follows the level the MCU drives on one pin (pin_driven_level), from the port's PORT and
 * DDR write IRQs, and calls changed() on each change. The HX711's SCK and RATE lines, the
 * --watch'ed digital pins and the --loop-pin all use it.
 */
struct level_watch {
    struct pinref pin;
    int level;
    void (*changed)(struct level_watch *w, int level);
    void *ctx;
};

void level_watch_attach(avr_t *avr, struct level_watch *w);
/* After an MCU reset, which cleared the registers without the IRQs hearing of it. */
void level_watch_refresh(avr_t *avr, struct level_watch *w);

/* ---- HX711 (hx711.c) ---- */

enum hx711_state { HX_CONVERTING, HX_READY, HX_SHIFTING };

struct hx711 {
    int index;
    avr_t *avr;
    struct pinref dout;
    struct level_watch sck;
    struct level_watch rate;
    int has_rate;
    int32_t counts;            /* what the next conversions hold */
    int stalled;               /* hx711_stall 1: no conversions, DOUT stays high */
    int powered_down;          /* SCK held high > 60 us */
    int state;
    int pulses;                /* SCK pulses since the conversion became ready */
    int skipped;               /* a conversion came during a read and was not taken */
    uint32_t word;             /* the sample being shifted out, 24 bits */
    int gain;                  /* 128, 32 or 64, as the last read's pulse count chose */
    int dout_level;
    avr_cycle_count_t next_ready;
    avr_cycle_count_t sck_rise;
};

int hx711_attach(avr_t *avr, struct hx711 *h, int index, int dout, int sck, int rate);
void hx711_start_timers(struct hx711 *h);
void hx711_after_reset(struct hx711 *h);
void hx711_set_counts(struct hx711 *h, long counts);
void hx711_set_stall(struct hx711 *h, int stall);

/* ---- MPU6050 (mpu6050.c) ---- */

#define MPU_FIFO_SIZE 1024

struct mpu6050 {
    avr_t *avr;
    uint8_t addr;              /* 7-bit */
    int log_samples;           /* --log-mpu: an "mpu" line per FIFO sample */
    int nack;                  /* mpu nack 1: the address goes unanswered */
    int counter;               /* mpu_counter 1: gyro x carries the sample index */
    int16_t values[7];         /* ax ay az temp gx gy gz for the next samples */
    uint8_t regs[128];
    uint8_t fifo[MPU_FIFO_SIZE];
    uint16_t fifo_head, fifo_count;
    uint8_t fifo_last;         /* an empty FIFO reads as the last byte it gave */
    int count_latched;
    uint8_t count_low;         /* FIFO_COUNT_L as latched by reading FIFO_COUNT_H */
    int selected;              /* our address was acknowledged in this transfer */
    int expect_reg;            /* the next written byte is the register address */
    uint8_t ptr;               /* register address for the next read or write */
    int sampling;
    avr_cycle_count_t period;
    avr_cycle_count_t next_sample;
    uint64_t samples;          /* samples put into the FIFO: the next one's index */
    uint64_t overflows;
    avr_irq_t *twi_in;
    int has_int;               /* --mpu-int PIN: the chip's INT line drives this pin */
    struct pinref int_pin;
};

void mpu6050_init(avr_t *avr, struct mpu6050 *m, uint8_t addr);
/* Wire the chip's INT line (active high, a 50 us pulse per sample when INT_ENABLE bit 0,
 * DATA_RDY_EN, is set) to Arduino pin `arduino`; returns 0, or -1 if there is no such pin. */
int mpu6050_attach_int(struct mpu6050 *m, int arduino);
/* The TWI bus calls this with each master message (softgrip_sim.c's bus hook). */
void mpu6050_twi_message(struct mpu6050 *m, uint32_t value);
/* After an MCU reset, which cleared every cycle timer. */
void mpu6050_after_reset(struct mpu6050 *m);

#endif
