/*
 * SoftgripBoard.h: what the three sketches share besides the protocol: the serial link with its
 * sequence number and dropped-frame count, the 10 Hz HEARTBEAT, the status LED, the loop-timing
 * pin and the watchdog.
 *
 * Pins (Arduino Uno and Nano numbering) used by every board:
 * - D13, the on-board LED: the state (docs/FIRMWARE.md lists the blink patterns).
 * - D12, the timing pin: toggled once per main-loop pass, so a scope (or the simulated-AVR
 *   harness) sees how long a pass takes.
 */
#ifndef SOFTGRIP_BOARD_H
#define SOFTGRIP_BOARD_H

#include <Arduino.h>

#include "softgrip_protocol.h"

/* Every board talks at 500000 baud: exact from a 16 MHz crystal (U2X, UBRR 3), and carried by
 * the Uno's ATmega16U2, the FT232R, the CH340 and the CP2102. 460800, the usual "fast" rate,
 * is 8.5 % off on a 16 MHz AVR and is not used. */
#ifndef SOFTGRIP_BAUD
#define SOFTGRIP_BAUD 500000UL
#endif

#define SOFTGRIP_LED_PIN 13
#define SOFTGRIP_TIMING_PIN 12
#define SOFTGRIP_HEARTBEAT_US 100000UL

class SoftgripBoard {
public:
    /* Start the serial link, the LED, the timing pin and the watchdog (wdto: a WDTO_* value),
     * and send the BOOT heartbeat, then an ERROR 5 if the watchdog caused this boot. */
    void begin(uint8_t wdto);

    /* Once per main-loop pass: feed the watchdog, toggle the timing pin, blink the LED and
     * send the heartbeat when one is due. */
    void poll(uint32_t now_us);

    /* Send one frame now if the serial buffer has room; otherwise count it dropped (its
     * sequence number is used all the same, so the host sees the gap). Never blocks. */
    bool send(uint8_t type, const uint8_t *payload, uint8_t length, uint32_t time_us);

    /* Send an ERROR frame stamped now. */
    bool send_error(uint8_t code, uint16_t detail);

    /* The state the heartbeats report: SG_STATE_RUNNING or SG_STATE_FAULT. */
    uint8_t state = SG_STATE_RUNNING;

    /* LED solid on (the motor board: a motor is being driven) instead of the state's blink. */
    bool led_solid = false;

    /* Frames this board had to drop, as the heartbeat reports them. */
    uint32_t dropped = 0;

private:
    uint16_t seq_ = 0;
    uint32_t next_heartbeat_us_ = 0;
    uint32_t next_blink_us_ = 0;
    bool blink_on_ = false;
    bool led_on_ = true;
};

/* MCUSR as it was at reset (the early-init code saves and clears it, then stops the watchdog,
 * which a watchdog reset leaves running at its shortest period). */
extern uint8_t softgrip_reset_flags;

#endif
