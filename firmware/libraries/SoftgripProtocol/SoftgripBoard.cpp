/*
 * SoftgripBoard.cpp: see SoftgripBoard.h.
 */
#include "SoftgripBoard.h"

#include <avr/wdt.h>

uint8_t softgrip_reset_flags __attribute__((section(".noinit")));

/* Runs before the C runtime initialises anything: after a watchdog reset the watchdog stays
 * enabled at 15 ms, shorter than the Arduino core's start-up, and would reset the board again
 * and again. Kept in this file because every sketch calls SoftgripBoard::begin, which makes
 * the linker take this object, and so this code, out of the core archive. */
extern "C" void softgrip_early_init(void) __attribute__((naked, used, section(".init3")));
extern "C" void softgrip_early_init(void)
{
    softgrip_reset_flags = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

void SoftgripBoard::begin(uint8_t wdto)
{
    pinMode(SOFTGRIP_LED_PIN, OUTPUT);
    digitalWrite(SOFTGRIP_LED_PIN, HIGH);
    pinMode(SOFTGRIP_TIMING_PIN, OUTPUT);
    Serial.begin(SOFTGRIP_BAUD);
    uint8_t payload[SG_HEARTBEAT_PAYLOAD];
    uint32_t now = micros();
    send(SG_HEARTBEAT, payload,
         sg_heartbeat_payload(payload, SG_STATE_BOOT, SOFTGRIP_FIRMWARE_VERSION, 0), now);
    if (softgrip_reset_flags & _BV(WDRF))
        send_error(SG_ERROR_WATCHDOG_RESET, softgrip_reset_flags);
    next_heartbeat_us_ = now + SOFTGRIP_HEARTBEAT_US;
    wdt_enable(wdto);
}

void SoftgripBoard::poll(uint32_t now_us)
{
    wdt_reset();
    /* Writing a 1 to a PINx bit toggles the pin in one cycle (D12 is PB4 on the ATmega328P). */
    PINB = _BV(PINB4);
    /* Running: 1 Hz blink; fault: 5 Hz; solid: driving a motor. Timed by comparison, not by
     * dividing the clock: a 32-bit division is 600 cycles, most of an idle pass. */
    if ((int32_t)(now_us - next_blink_us_) >= 0) {
        next_blink_us_ = now_us + (state == SG_STATE_FAULT ? 100000UL : 500000UL);
        blink_on_ = !blink_on_;
    }
    bool led = led_solid || blink_on_;
    if (led != led_on_) {
        digitalWrite(SOFTGRIP_LED_PIN, led ? HIGH : LOW);
        led_on_ = led;
    }
    if ((int32_t)(now_us - next_heartbeat_us_) >= 0) {
        next_heartbeat_us_ += SOFTGRIP_HEARTBEAT_US;
        /* After a long stall, do not send the missed heartbeats in a burst. */
        if ((int32_t)(now_us - next_heartbeat_us_) >= 0)
            next_heartbeat_us_ = now_us + SOFTGRIP_HEARTBEAT_US;
        uint8_t payload[SG_HEARTBEAT_PAYLOAD];
        send(SG_HEARTBEAT, payload,
             sg_heartbeat_payload(payload, state, SOFTGRIP_FIRMWARE_VERSION, dropped), now_us);
    }
}

bool SoftgripBoard::send(uint8_t type, const uint8_t *payload, uint8_t length,
                         uint32_t time_us)
{
    uint8_t frame[SG_MAX_FRAME];
    uint8_t size = sg_frame(frame, type, seq_++, time_us, payload, length);
    if (size == 0 || Serial.availableForWrite() < size) {
        dropped++;
        return false;
    }
    Serial.write(frame, size);
    return true;
}

bool SoftgripBoard::send_error(uint8_t code, uint16_t detail)
{
    uint8_t payload[SG_ERROR_PAYLOAD];
    return send(SG_ERROR, payload, sg_error_payload(payload, code, detail), micros());
}
