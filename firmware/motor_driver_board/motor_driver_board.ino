/*
 * motor_driver_board: MOTOR_COMMAND frames in, a PWM drive and a direction pin out, for the
 * rig's linear motors through a common H-bridge or linear-actuator driver (PWM + DIR inputs).
 *
 * Safety, in the order the code keeps it:
 * - The drive is zero at boot, and the PWM pins are plain low outputs until a command arms one.
 * - A motor is driven only by a MOTOR_COMMAND with a good CRC, for a motor this board has,
 *   armed, with a finite drive in [-1, 1]. Anything else the parser rejects (garbage, a bad
 *   length or CRC, another protocol version, another message type, a bad value) zeroes every
 *   motor on this board, before any command behind it in the stream is applied.
 * - A motor with no command for its timeout (the command's own timeout_ms, at most
 *   MAX_COMMAND_TIMEOUT_MS, which also applies when the command gives 0) is zeroed by the board
 *   itself, and the board says so with a MOTOR_ACK of status 1. The timeout is counted in
 *   50 us ticks (one PWM period) by Timer2's interrupt, which zeroes the pin itself: it is
 *   kept to a tick however long a pass of the main loop takes.
 * - The watchdog resets the board (every pin back to an input: no drive) if the main loop stops
 *   for 30 ms.
 *
 * Pins: motor 0 PWM on D9 (Timer1 OC1A), DIR on D8; motor 1 (MOTOR_COUNT 2) PWM on D10
 * (OC1B), DIR on D7. The PWM runs at 20 kHz (800 steps), above hearing.
 *
 * Build flags: -DMOTOR_COUNT=2 for a board with two motors; -DSOFTGRIP_TEST_HANG_MS=N (tests
 * only) makes the loop hang N ms after the first armed command, to show the watchdog reset.
 */
#include <avr/wdt.h>
#include <util/atomic.h>

#include <SoftgripBoard.h>
#include <softgrip_protocol.h>

#ifndef MOTOR_COUNT
#define MOTOR_COUNT 1
#endif
#define MAX_COMMAND_TIMEOUT_MS 1000
#define PWM_TOP 799  /* 16 MHz / (799 + 1) = 20 kHz */
#define TICKS_PER_MS 20  /* Timer2 at 20 kHz: one PWM period */
/* The tick count is 16 bits: the longest timeout must fit. */
static_assert(MAX_COMMAND_TIMEOUT_MS * TICKS_PER_MS <= 65535L, "timeout ticks overflow");

struct Motor {
    uint8_t pwm_pin;
    uint8_t dir_pin;
    bool driving;
    uint16_t last_seq;
};

static Motor motors[MOTOR_COUNT] = {
    {9, 8, false, 0},
#if MOTOR_COUNT > 1
    {10, 7, false, 0},
#endif
};

/* Ticks left before each motor's command timeout (0: not counting), and which motors the tick
 * interrupt zeroed; both shared with the interrupt. */
static volatile uint16_t ticks_left[MOTOR_COUNT];
static volatile uint8_t timed_out = 0;

static SoftgripBoard board;
static sg_parser parser;
static uint16_t bad_frames = 0;
static uint16_t bad_frames_reported = 0;
static uint32_t next_bad_frame_report_us = 0;
#ifdef SOFTGRIP_TEST_HANG_MS
static uint32_t hang_at_us = 0;
#endif

/* Set one motor's output, and its timeout in ticks (0 for a zero drive). The compare
 * output is connected only for a drive that is not zero, so zero is a steady low pin, not a
 * 1-cycle pulse each period. Returns the drive applied, as the PWM steps make it. */
static float apply(uint8_t index, float drive, uint16_t timeout_ms)
{
    uint16_t steps = (uint16_t)(fabs(drive) * (PWM_TOP + 1) + 0.5f);
    if (steps > PWM_TOP + 1)
        steps = PWM_TOP + 1;
    uint8_t com = index == 0 ? _BV(COM1A1) : _BV(COM1B1);
    uint8_t pwm_bit = index == 0 ? _BV(PORTB1) : _BV(PORTB2);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (steps == 0) {
            ticks_left[index] = 0;
            TCCR1A &= (uint8_t)~com;
            PORTB &= (uint8_t)~pwm_bit;
        } else {
            digitalWrite(motors[index].dir_pin, drive < 0 ? HIGH : LOW);
            /* Non-inverting fast PWM is high for OCR + 1 counts of PWM_TOP + 1. */
            if (index == 0)
                OCR1A = steps - 1;
            else
                OCR1B = steps - 1;
            ticks_left[index] = timeout_ms * TICKS_PER_MS;
            TCCR1A |= com;
        }
        timed_out &= (uint8_t)~_BV(index);
    }
    motors[index].driving = steps != 0;
    if (steps == 0)
        return 0.0f;
    return (drive < 0 ? -1.0f : 1.0f) * steps / (float)(PWM_TOP + 1);
}

/* Every tick (50 us): count each driven motor's timeout down, and zero the pin of one whose
 * time is up. Timer2 rather than Timer1's own overflow: simavr 1.6 did not raise that one in
 * this PWM mode, and the tests must see this very code keep the timeout. */
ISR(TIMER2_COMPA_vect)
{
    for (uint8_t i = 0; i < MOTOR_COUNT; i++) {
        if (ticks_left[i] && --ticks_left[i] == 0) {
            TCCR1A &= (uint8_t)~(i == 0 ? _BV(COM1A1) : _BV(COM1B1));
            PORTB &= (uint8_t)~(i == 0 ? _BV(PORTB1) : _BV(PORTB2));
            timed_out |= _BV(i);
        }
    }
}

static void zero_all()
{
    for (uint8_t i = 0; i < MOTOR_COUNT; i++)
        apply(i, 0.0f, 0);
}

static void acknowledge(uint8_t motor, uint16_t acked, uint8_t status, float applied)
{
    uint8_t payload[SG_MOTOR_ACK_PAYLOAD];
    board.send(SG_MOTOR_ACK, payload,
               sg_motor_ack_payload(payload, motor, acked, status, applied), micros());
}

/* The parser's rejections so far (garbage bytes, bad lengths, CRCs and versions). */
static uint32_t parser_rejections()
{
    return (uint32_t)parser.garbage_bytes + parser.bad_length + parser.bad_crc
           + parser.bad_version;
}

static uint32_t rejections_seen = 0;

/* Zero every motor for any rejection since the last look: called before each good frame is
 * applied, and after each byte, so a command behind a rejected one is applied after the zero,
 * and its acknowledgement tells the truth. */
static void zero_on_rejections()
{
    uint32_t now_rejected = parser_rejections();
    if (now_rejected != rejections_seen) {
        bad_frames += (uint16_t)(now_rejected - rejections_seen);
        rejections_seen = now_rejected;
        zero_all();
    }
}

static void reject_frame()
{
    bad_frames++;
    zero_all();
}

static void on_frame(const sg_frame_view *frame, void *context)
{
    (void)context;
    zero_on_rejections();
    sg_motor_command command;
    if (frame->type != SG_MOTOR_COMMAND) {
        reject_frame();
        return;
    }
    bool valid = sg_decode_motor_command(frame->payload, frame->length, &command);
    if (!valid) {
        /* A bad value zeroes every motor, whichever motor it names. */
        reject_frame();
        if (frame->length >= 1 && command.motor < MOTOR_COUNT)
            acknowledge(command.motor, frame->seq, SG_ACK_LIMITED, 0.0f);
        return;
    }
    if (command.motor >= MOTOR_COUNT) {
        board.send_error(SG_ERROR_UNKNOWN_MOTOR, command.motor);
        return;
    }
    uint16_t timeout_ms = command.timeout_ms;
    if (timeout_ms == 0 || timeout_ms > MAX_COMMAND_TIMEOUT_MS)
        timeout_ms = MAX_COMMAND_TIMEOUT_MS;
    motors[command.motor].last_seq = frame->seq;
    float applied = apply(command.motor, command.armed ? command.drive : 0.0f, timeout_ms);
    acknowledge(command.motor, frame->seq, SG_ACK_OK, applied);
#ifdef SOFTGRIP_TEST_HANG_MS
    if (command.armed && hang_at_us == 0)
        hang_at_us = micros() + SOFTGRIP_TEST_HANG_MS * 1000UL;
#endif
}

void setup()
{
    /* Outputs low before anything else: the driver sees no drive while the board boots. */
    for (uint8_t i = 0; i < MOTOR_COUNT; i++) {
        digitalWrite(motors[i].pwm_pin, LOW);
        pinMode(motors[i].pwm_pin, OUTPUT);
        digitalWrite(motors[i].dir_pin, LOW);
        pinMode(motors[i].dir_pin, OUTPUT);
    }
    /* Timer1: fast PWM, TOP = ICR1 (mode 14), no prescaler, outputs disconnected. */
    TCCR1A = _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
    ICR1 = PWM_TOP;
    /* Timer2: the 20 kHz tick of the command timeouts (CTC, 16 MHz / 8 / 100). */
    TCCR2A = _BV(WGM21);
    TCCR2B = _BV(CS21);
    OCR2A = 99;
    TIMSK2 = _BV(OCIE2A);
    sg_parser_init(&parser);
    board.begin(WDTO_30MS);
}

void loop()
{
    uint32_t now = micros();
    board.poll(now);
#ifdef SOFTGRIP_TEST_HANG_MS
    if (hang_at_us != 0 && (int32_t)(now - hang_at_us) >= 0)
        for (;;) {
        }
#endif
    /* A bounded batch per pass, so the timeout check and the watchdog are never starved. */
    for (uint8_t n = 0; n < 64 && Serial.available() > 0; n++) {
        sg_parser_feed(&parser, (uint8_t)Serial.read(), on_frame, NULL);
        zero_on_rejections();
    }
    if (bad_frames != bad_frames_reported && (int32_t)(now - next_bad_frame_report_us) >= 0) {
        /* At most 10 reports a second, whatever a noisy line sends; the detail is the running
         * count of rejections. */
        board.send_error(SG_ERROR_BAD_FRAME, bad_frames);
        bad_frames_reported = bad_frames;
        next_bad_frame_report_us = now + 100000UL;
    }
    uint8_t expired;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        expired = timed_out;
        timed_out = 0;
    }
    bool any_driving = false;
    for (uint8_t i = 0; i < MOTOR_COUNT; i++) {
        if (expired & _BV(i)) {
            motors[i].driving = false;
            acknowledge(i, motors[i].last_seq, SG_ACK_TIMEOUT_ZEROED, 0.0f);
        }
        any_driving |= motors[i].driving;
    }
    board.led_solid = any_driving;
}
