/*
 * softgrip_protocol.c: frames, payloads and the incremental parser of softgrip_protocol.h.
 *
 * Multi-byte fields are written byte by byte, little-endian, so the code does not depend on the
 * target's byte order (the AVR and x86 are both little-endian, but the host build is a test).
 */
#include "softgrip_protocol.h"

#include <math.h>
#include <string.h>

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    put16(p, (uint16_t)v);
    put16(p + 2, (uint16_t)(v >> 16));
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static uint32_t get32(const uint8_t *p)
{
    return get16(p) | ((uint32_t)get16(p + 2) << 16);
}

uint16_t sg_crc16(uint16_t crc, const uint8_t *data, uint8_t length)
{
    /* Polynomial 0x1021 a byte at a time without a table: the byte's top nibble feeds back
     * into its bottom one, then the three taps of the polynomial are applied at once. About
     * 20 AVR cycles a byte, and no 512-byte table in flash. */
    while (length--) {
        uint8_t x = (uint8_t)((crc >> 8) ^ *data++);
        x ^= (uint8_t)(x >> 4);
        crc = (uint16_t)((crc << 8) ^ ((uint16_t)x << 12) ^ ((uint16_t)x << 5) ^ x);
    }
    return crc;
}

uint8_t sg_frame(uint8_t *out, uint8_t type, uint16_t seq, uint32_t time_us,
                 const uint8_t *payload, uint8_t length)
{
    if (length > SG_MAX_PAYLOAD)
        return 0;
    out[0] = SG_SYNC0;
    out[1] = SG_SYNC1;
    out[2] = SG_PROTOCOL_VERSION;
    out[3] = type;
    put16(out + 4, seq);
    put32(out + 6, time_us);
    out[10] = length;
    if (length)
        memcpy(out + SG_HEADER_SIZE, payload, length);
    put16(out + SG_HEADER_SIZE + length,
          sg_crc16(0xFFFF, out + 2, (uint8_t)(SG_HEADER_SIZE - 2 + length)));
    return (uint8_t)(SG_HEADER_SIZE + length + SG_CRC_SIZE);
}

uint8_t sg_load_cell_payload(uint8_t *p, const int32_t *counts, uint8_t channels)
{
    if (channels < 1 || channels > SG_MAX_CHANNELS)
        return 0;
    p[0] = channels;
    for (uint8_t i = 0; i < channels; i++) {
        if (counts[i] < -8388608L || counts[i] > 8388607L)
            return 0;
        put32(p + 1 + 4 * i, (uint32_t)counts[i]);
    }
    return (uint8_t)(1 + 4 * channels);
}

uint8_t sg_motor_ack_payload(uint8_t *p, uint8_t motor, uint16_t acked, uint8_t status,
                             float applied)
{
    uint32_t bits;
    if (status > SG_ACK_LIMITED || !isfinite(applied))
        return 0;
    p[0] = motor;
    put16(p + 1, acked);
    p[3] = status;
    memcpy(&bits, &applied, sizeof bits);
    put32(p + 4, bits);
    return SG_MOTOR_ACK_PAYLOAD;
}

uint8_t sg_heartbeat_payload(uint8_t *p, uint8_t state, uint16_t firmware_version,
                             uint32_t dropped)
{
    if (state > SG_STATE_FAULT)
        return 0;
    p[0] = state;
    put16(p + 1, firmware_version);
    put32(p + 3, dropped);
    return SG_HEARTBEAT_PAYLOAD;
}

uint8_t sg_error_payload(uint8_t *p, uint8_t code, uint16_t detail)
{
    p[0] = code;
    put16(p + 1, detail);
    return SG_ERROR_PAYLOAD;
}

uint8_t sg_decode_motor_command(const uint8_t *payload, uint8_t length,
                                sg_motor_command *command)
{
    uint32_t bits;
    memset(command, 0, sizeof *command);
    if (length >= 1)
        command->motor = payload[0];
    if (length != SG_MOTOR_COMMAND_PAYLOAD || payload[1] > 1)
        return 0;
    bits = get32(payload + 2);
    memcpy(&command->drive, &bits, sizeof bits);
    if (!isfinite(command->drive) || command->drive < -1.0f || command->drive > 1.0f) {
        command->drive = 0.0f;
        return 0;
    }
    command->armed = payload[1];
    command->timeout_ms = get16(payload + 6);
    return 1;
}

void sg_parser_init(sg_parser *parser)
{
    memset(parser, 0, sizeof *parser);
}

static void drop_front(sg_parser *parser, uint8_t count)
{
    parser->length = (uint8_t)(parser->length - count);
    memmove(parser->buffer, parser->buffer + count, parser->length);
}

uint8_t sg_parser_feed(sg_parser *parser, uint8_t byte, sg_frame_handler handler,
                       void *context)
{
    uint8_t rejected = 0;
    uint8_t *b = parser->buffer;
    /* The loop below leaves fewer bytes than a whole frame, so there is always room. */
    b[parser->length++] = byte;
    while (parser->length) {
        if (b[0] != SG_SYNC0 || (parser->length >= 2 && b[1] != SG_SYNC1)) {
            /* Not a frame start: skip to the next byte that could begin one. */
            uint8_t skip = 1;
            while (skip < parser->length && b[skip] != SG_SYNC0)
                skip++;
            parser->garbage_bytes = (uint16_t)(parser->garbage_bytes + skip);
            rejected |= SG_REJECT_GARBAGE;
            drop_front(parser, skip);
            continue;
        }
        if (parser->length < SG_HEADER_SIZE)
            break;
        uint8_t payload_length = b[10];
        if (payload_length > SG_MAX_PAYLOAD) {
            /* The sync may have been false: search again from the byte after it. */
            parser->bad_length++;
            rejected |= SG_REJECT_BAD_LENGTH;
            drop_front(parser, 1);
            continue;
        }
        uint8_t total = (uint8_t)(SG_HEADER_SIZE + payload_length + SG_CRC_SIZE);
        if (parser->length < total)
            break;
        uint16_t crc = sg_crc16(0xFFFF, b + 2, (uint8_t)(SG_HEADER_SIZE - 2 + payload_length));
        if (crc != get16(b + SG_HEADER_SIZE + payload_length)) {
            parser->bad_crc++;
            rejected |= SG_REJECT_BAD_CRC;
            drop_front(parser, 1);
            continue;
        }
        if (b[2] != SG_PROTOCOL_VERSION) {
            parser->bad_version++;
            rejected |= SG_REJECT_BAD_VERSION;
        } else {
            sg_frame_view frame;
            frame.type = b[3];
            frame.seq = get16(b + 4);
            frame.time_us = get32(b + 6);
            frame.length = payload_length;
            frame.payload = b + SG_HEADER_SIZE;
            parser->frames++;
            handler(&frame, context);
        }
        drop_front(parser, total);
    }
    return rejected;
}
