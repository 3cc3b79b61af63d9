/*
 * softgrip_protocol.h: the softgrip wire protocol (docs/PROTOCOL.md), version 1, for the rig's
 * boards.
 *
 * Plain C with no Arduino header, so that the same source builds for the ATmega328P and, as a
 * shared library, for the host, where test/firmware/test_protocol_library.py checks it byte for
 * byte against the worked examples of docs/PROTOCOL.md.
 *
 * - sg_crc16: CRC-16/CCITT-FALSE.
 * - sg_frame and the payload writers: one frame into a caller's buffer.
 * - sg_parser: an incremental parser fed one byte at a time, holding at most one partial frame
 *   (77 bytes), resynchronising as the Python parser does.
 * - sg_decode_motor_command: the one message a board receives, checked field by field.
 */
#ifndef SOFTGRIP_PROTOCOL_H
#define SOFTGRIP_PROTOCOL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* The firmware version every board sends in its HEARTBEAT. */
#define SOFTGRIP_FIRMWARE_VERSION 1

#define SG_SYNC0 0xA5
#define SG_SYNC1 0x5A
#define SG_PROTOCOL_VERSION 1
#define SG_HEADER_SIZE 11
#define SG_CRC_SIZE 2
#define SG_MAX_PAYLOAD 64
#define SG_MAX_FRAME (SG_HEADER_SIZE + SG_MAX_PAYLOAD + SG_CRC_SIZE)

/* Message types. */
#define SG_IMU_RAW 0x01
#define SG_LOAD_CELL 0x02
#define SG_MOTOR_COMMAND 0x10
#define SG_MOTOR_ACK 0x11
#define SG_HEARTBEAT 0x20
#define SG_ERROR 0x7E

/* HEARTBEAT states. */
#define SG_STATE_BOOT 0
#define SG_STATE_RUNNING 1
#define SG_STATE_FAULT 2

/* ERROR codes. */
#define SG_ERROR_I2C 1
#define SG_ERROR_HX711_NOT_READY 2
#define SG_ERROR_UNKNOWN_MOTOR 3
#define SG_ERROR_BAD_FRAME 4
#define SG_ERROR_WATCHDOG_RESET 5

/* MOTOR_ACK statuses. */
#define SG_ACK_OK 0
#define SG_ACK_TIMEOUT_ZEROED 1
#define SG_ACK_FAULT 2
#define SG_ACK_LIMITED 3

#define SG_IMU_PAYLOAD 14
#define SG_MAX_CHANNELS 8
#define SG_MOTOR_COMMAND_PAYLOAD 8
#define SG_MOTOR_ACK_PAYLOAD 8
#define SG_HEARTBEAT_PAYLOAD 7
#define SG_ERROR_PAYLOAD 3

/* Return crc updated over length bytes (start from 0xFFFF). */
uint16_t sg_crc16(uint16_t crc, const uint8_t *data, uint8_t length);

/* Write one frame into out (at least 13 + length bytes); return its size, 0 if length > 64. */
uint8_t sg_frame(uint8_t *out, uint8_t type, uint16_t seq, uint32_t time_us,
                 const uint8_t *payload, uint8_t length);

/* Payload writers: each fills p and returns the payload's size (0 when the values are not a
 * valid payload). */
uint8_t sg_load_cell_payload(uint8_t *p, const int32_t *counts, uint8_t channels);
uint8_t sg_motor_ack_payload(uint8_t *p, uint8_t motor, uint16_t acked, uint8_t status,
                             float applied);
uint8_t sg_heartbeat_payload(uint8_t *p, uint8_t state, uint16_t firmware_version,
                             uint32_t dropped);
uint8_t sg_error_payload(uint8_t *p, uint8_t code, uint16_t detail);

/* A MOTOR_COMMAND's fields. */
typedef struct {
    uint8_t motor;
    uint8_t armed;
    float drive;
    uint16_t timeout_ms;
} sg_motor_command;

/* Fill command from a MOTOR_COMMAND payload; return 1 when it is one (8 bytes, no unknown
 * flag, a finite drive in [-1, 1]), else 0. The motor id is filled in either way when the
 * payload has one, so a board can zero that motor. */
uint8_t sg_decode_motor_command(const uint8_t *payload, uint8_t length,
                                sg_motor_command *command);

/* A good frame, as the parser hands it over; payload points into the parser's buffer and is
 * valid only during the callback. */
typedef struct {
    uint8_t type;
    uint16_t seq;
    uint32_t time_us;
    uint8_t length;
    const uint8_t *payload;
} sg_frame_view;

typedef void (*sg_frame_handler)(const sg_frame_view *frame, void *context);

/* What sg_parser_feed returns: which kinds of rejection the byte caused (0: none). */
#define SG_REJECT_GARBAGE 0x01
#define SG_REJECT_BAD_LENGTH 0x02
#define SG_REJECT_BAD_CRC 0x04
#define SG_REJECT_BAD_VERSION 0x08

typedef struct {
    uint8_t buffer[SG_MAX_FRAME];
    uint8_t length;
    uint16_t frames;
    uint16_t garbage_bytes;
    uint16_t bad_length;
    uint16_t bad_crc;
    uint16_t bad_version;
} sg_parser;

void sg_parser_init(sg_parser *parser);

/* Feed one byte; call handler for each good frame it completes (a resynchronisation can
 * complete more than one). Return the SG_REJECT_* bits of what it dropped. */
uint8_t sg_parser_feed(sg_parser *parser, uint8_t byte, sg_frame_handler handler,
                       void *context);

#ifdef __cplusplus
}
#endif

#endif
