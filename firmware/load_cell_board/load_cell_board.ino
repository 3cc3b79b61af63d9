/*
 * load_cell_board: HX711 load-cell amplifiers (gain 128, channel A) read as LOAD_CELL frames,
 * one frame per conversion, stamped with micros() when the conversion was seen ready.
 *
 * - One HX711 by default; with -DCELL_COUNT=2, two read in lockstep on a shared clock line and
 *   sent in one frame (the lockstep keeps the two forces of a frame from the same moment).
 * - The HX711's RATE pin chooses 10 or 80 samples/s. Wire it to D5, which this board drives
 *   (HX711_RATE_HZ, 80 by default); a breakout with RATE hard-wired needs HX711_RATE_HZ to say
 *   the same, since the "not ready" check below uses the period.
 * - An HX711 that stops answering (no conversion for 3 periods) sends ERROR 2, with the count of
 *   such episodes, and turns the heartbeat state to fault until conversions come back.
 * - A frame the serial buffer has no room for is dropped and counted in the heartbeat, never
 *   waited for: the next conversion matters more.
 *
 * Pins: DOUT of the first HX711 on D2, of the second on D4, the shared SCK on D3, RATE on D5
 * (DOUT0_PIN, DOUT1_PIN, SCK_PIN and RATE_PIN to change them).
 */
#include <avr/wdt.h>

#include <SoftgripBoard.h>
#include <softgrip_protocol.h>

#ifndef CELL_COUNT
#define CELL_COUNT 1
#endif
#ifndef HX711_RATE_HZ
#define HX711_RATE_HZ 80
#endif
/* The pins, each a -D flag away from another wiring. */
#ifndef DOUT0_PIN
#define DOUT0_PIN 2
#endif
#ifndef DOUT1_PIN
#define DOUT1_PIN 4
#endif
#ifndef SCK_PIN
#define SCK_PIN 3
#endif
#ifndef RATE_PIN
#define RATE_PIN 5
#endif
#define NOT_READY_PERIODS 3

static const uint8_t dout_pins[2] = {DOUT0_PIN, DOUT1_PIN};
static const uint32_t period_us = 1000000UL / HX711_RATE_HZ;

static SoftgripBoard board;
static uint32_t last_ready_us;
static uint16_t not_ready_episodes = 0;
static bool not_ready = false;

static bool all_ready()
{
    for (uint8_t i = 0; i < CELL_COUNT; i++)
        if (digitalRead(dout_pins[i]) != LOW)
            return false;
    return true;
}

/* Clock out one 24-bit conversion from every HX711 at once, then the 25th pulse that keeps
 * channel A at gain 128. Interrupts are held off only while SCK is high: an HX711 whose clock
 * stays high for 60 us powers down, and a serial interrupt there could take that long. */
static void read_counts(int32_t *counts)
{
    uint32_t raw[CELL_COUNT] = {0};
    for (uint8_t bit = 0; bit < 25; bit++) {
        noInterrupts();
        digitalWrite(SCK_PIN, HIGH);
        delayMicroseconds(1);
        digitalWrite(SCK_PIN, LOW);
        interrupts();
        if (bit < 24)
            for (uint8_t i = 0; i < CELL_COUNT; i++)
                raw[i] = (raw[i] << 1) | (digitalRead(dout_pins[i]) == HIGH);
    }
    for (uint8_t i = 0; i < CELL_COUNT; i++)
        /* Sign-extend the 24-bit two's complement count. */
        counts[i] = (int32_t)(raw[i] << 8) >> 8;
}

void setup()
{
    for (uint8_t i = 0; i < CELL_COUNT; i++)
        pinMode(dout_pins[i], INPUT_PULLUP);
    digitalWrite(SCK_PIN, LOW);
    pinMode(SCK_PIN, OUTPUT);
    digitalWrite(RATE_PIN, HX711_RATE_HZ == 80 ? HIGH : LOW);
    pinMode(RATE_PIN, OUTPUT);
    board.begin(WDTO_60MS);
    last_ready_us = micros();
}

void loop()
{
    uint32_t now = micros();
    board.poll(now);
    if (all_ready()) {
        int32_t counts[CELL_COUNT];
        read_counts(counts);
        uint8_t payload[1 + 4 * CELL_COUNT];
        board.send(SG_LOAD_CELL, payload, sg_load_cell_payload(payload, counts, CELL_COUNT),
                   now);
        last_ready_us = now;
        if (not_ready) {
            not_ready = false;
            board.state = SG_STATE_RUNNING;
        }
    } else if (!not_ready && now - last_ready_us > NOT_READY_PERIODS * period_us) {
        not_ready = true;
        not_ready_episodes++;
        board.state = SG_STATE_FAULT;
        board.send_error(SG_ERROR_HX711_NOT_READY, not_ready_episodes);
    }
}
