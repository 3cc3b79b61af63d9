/*
 * mpu6050.c: an MPU6050 IMU as a slave on simavr's TWI bus, as much of it as the firmware's
 * FIFO-based reading uses.
 *
 * - A 128-byte register file with the chip's reset values (PWR_MGMT_1 = 0x40: asleep;
 *   WHO_AM_I = 0x68). A write transfer's first byte is the register address, and the bytes
 *   after it go to consecutive registers; a read transfer reads consecutive registers from
 *   that address, except FIFO_R_W, where every byte read pops the FIFO and the address stays.
 * - Awake (PWR_MGMT_1 bit 6 clear), the chip samples every (1 + SMPLRT_DIV) ms when CONFIG's
 *   DLPF_CFG is 1..6, or at 8 kHz / (1 + SMPLRT_DIV) when it is 0 or 7. A sample updates the
 *   data registers 0x3B..0x48, sets INT_STATUS.DATA_RDY, and with USER_CTRL.FIFO_EN pushes the
 *   bytes FIFO_EN selects, in register order, into the 1024-byte FIFO. A full FIFO drops its
 *   oldest bytes and sets INT_STATUS.FIFO_OFLOW, as the chip does.
 * - Reading INT_STATUS clears it. Reading FIFO_COUNT_H latches the low byte, so a two-byte
 *   count read is consistent even if a sample lands between the two bytes.
 *
 * simavr's TWI master sends one message per bus event and expects a slave to answer in the
 * same call: an ACK message to acknowledge the address or a written byte, a READ message with
 * the byte asked for. An address left unanswered is a NACK.
 */
#include <string.h>

#include "sim.h"
#include "sim_time.h"
#include "avr_twi.h"

#define REG_SMPLRT_DIV 0x19
#define REG_CONFIG 0x1A
#define REG_FIFO_EN 0x23
#define REG_INT_ENABLE 0x38
#define REG_INT_STATUS 0x3A
#define REG_DATA_FIRST 0x3B
#define REG_DATA_LAST 0x48
#define REG_USER_CTRL 0x6A
#define REG_PWR_MGMT_1 0x6B
#define REG_FIFO_COUNT_H 0x72
#define REG_FIFO_COUNT_L 0x73
#define REG_FIFO_R_W 0x74
#define REG_WHO_AM_I 0x75

#define PWR_DEVICE_RESET 0x80
#define PWR_SLEEP 0x40
#define USER_FIFO_EN 0x40
#define USER_RESET_BITS 0x07  /* FIFO_RESET, I2C_MST_RESET, SIG_COND_RESET: self-clearing */
#define USER_FIFO_RESET 0x04
#define INT_DATA_RDY 0x01
#define INT_FIFO_OFLOW 0x10

static void mpu_schedule(struct mpu6050 *m);

static void mpu_fifo_clear(struct mpu6050 *m)
{
    m->fifo_head = 0;
    m->fifo_count = 0;
    m->count_latched = 0;
}

static void mpu_device_reset(struct mpu6050 *m)
{
    memset(m->regs, 0, sizeof(m->regs));
    m->regs[REG_PWR_MGMT_1] = PWR_SLEEP;
    m->regs[REG_WHO_AM_I] = 0x68;
    mpu_fifo_clear(m);
}

static void mpu_fifo_push(struct mpu6050 *m, const uint8_t *bytes, unsigned n)
{
    if (m->fifo_count + n > MPU_FIFO_SIZE) {
        unsigned drop = m->fifo_count + n - MPU_FIFO_SIZE;
        m->fifo_head = (uint16_t)((m->fifo_head + drop) % MPU_FIFO_SIZE);
        m->fifo_count = (uint16_t)(m->fifo_count - drop);
        m->regs[REG_INT_STATUS] |= INT_FIFO_OFLOW;
        m->overflows++;
    }
    for (unsigned i = 0; i < n; i++) {
        m->fifo[(m->fifo_head + m->fifo_count) % MPU_FIFO_SIZE] = bytes[i];
        m->fifo_count++;
    }
}

static uint8_t mpu_fifo_pop(struct mpu6050 *m)
{
    if (m->fifo_count == 0)
        return m->fifo_last;
    m->fifo_last = m->fifo[m->fifo_head];
    m->fifo_head = (uint16_t)((m->fifo_head + 1) % MPU_FIFO_SIZE);
    m->fifo_count--;
    return m->fifo_last;
}

static void mpu_drive_int(struct mpu6050 *m, int level)
{
    pin_drive_external(m->avr, &m->int_pin, level);
}

static avr_cycle_count_t mpu_int_end(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)when;
    mpu_drive_int(param, 0);
    return 0;
}

int mpu6050_attach_int(struct mpu6050 *m, int arduino)
{
    if (pin_resolve(m->avr, arduino, &m->int_pin))
        return -1;
    m->has_int = 1;
    mpu_drive_int(m, 0);
    return 0;
}

static void mpu_take_sample(struct mpu6050 *m)
{
    uint8_t *r = m->regs;
    uint8_t bytes[14];
    unsigned n = 0;

    for (int i = 0; i < 7; i++) {
        uint16_t v = (uint16_t)m->values[i];
        /* Gyro x, not the temperature: a driver publishes every gyro sample, and a test
         * matches each message to the sample it came from. */
        if (i == 4 && m->counter)
            v = (uint16_t)(m->samples & 0x7FFFu);
        r[REG_DATA_FIRST + 2 * i] = (uint8_t)(v >> 8);
        r[REG_DATA_FIRST + 2 * i + 1] = (uint8_t)v;
    }
    r[REG_INT_STATUS] |= INT_DATA_RDY;
    if (m->has_int && (r[REG_INT_ENABLE] & INT_DATA_RDY)) {
        /* The datasheet's default: active high, a 50 us pulse. */
        mpu_drive_int(m, 1);
        avr_cycle_timer_register(m->avr, avr_usec_to_cycles(m->avr, 50), mpu_int_end, m);
    }
    if (!(r[REG_USER_CTRL] & USER_FIFO_EN))
        return;
    /* FIFO_EN bit 3: accel (6 bytes); bit 7: temperature; bits 6, 5, 4: gyro x, y, z. In
     * the FIFO they come in register order, which is the order of the list below. */
    static const struct { uint8_t bit, reg, len; } parts[] = {
        {0x08, 0x3B, 6}, {0x80, 0x41, 2}, {0x40, 0x43, 2}, {0x20, 0x45, 2}, {0x10, 0x47, 2},
    };
    for (unsigned p = 0; p < sizeof(parts) / sizeof(parts[0]); p++) {
        if (r[REG_FIFO_EN] & parts[p].bit) {
            memcpy(bytes + n, r + parts[p].reg, parts[p].len);
            n += parts[p].len;
        }
    }
    if (n == 0)
        return;
    mpu_fifo_push(m, bytes, n);
    if (m->log_samples)
        sim_emit(m->avr->cycle, "mpu", "%llu", (unsigned long long)m->samples);
    m->samples++;
}

static avr_cycle_count_t mpu_sample_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
    struct mpu6050 *m = param;

    (void)avr;
    if (!m->sampling)
        return 0;
    mpu_take_sample(m);
    do
        m->next_sample += m->period;
    while (m->next_sample <= when);
    return m->next_sample;
}

static avr_cycle_count_t mpu_period(const struct mpu6050 *m)
{
    uint8_t dlpf = m->regs[REG_CONFIG] & 0x07;
    uint64_t base_hz = (dlpf == 0 || dlpf == 7) ? 8000 : 1000;

    return (uint64_t)m->avr->frequency * (1u + m->regs[REG_SMPLRT_DIV]) / base_hz;
}

/* Starts, stops or re-times sampling after a register write that bears on it. */
static void mpu_schedule(struct mpu6050 *m)
{
    if (m->regs[REG_PWR_MGMT_1] & PWR_SLEEP) {
        if (m->sampling)
            avr_cycle_timer_cancel(m->avr, mpu_sample_timer, m);
        m->sampling = 0;
        return;
    }
    avr_cycle_count_t period = mpu_period(m);
    if (m->sampling && period == m->period)
        return;
    m->period = period;
    m->next_sample = m->avr->cycle + period;
    m->sampling = 1;
    avr_cycle_timer_register(m->avr, period, mpu_sample_timer, m);
}

static void mpu_write_reg(struct mpu6050 *m, uint8_t reg, uint8_t v)
{
    switch (reg) {
    case REG_PWR_MGMT_1:
        if (v & PWR_DEVICE_RESET)
            mpu_device_reset(m);
        else
            m->regs[reg] = v;
        mpu_schedule(m);
        break;
    case REG_USER_CTRL:
        if (v & USER_FIFO_RESET)
            mpu_fifo_clear(m);
        m->regs[reg] = v & (uint8_t)~USER_RESET_BITS;
        break;
    case REG_SMPLRT_DIV:
    case REG_CONFIG:
        m->regs[reg] = v;
        mpu_schedule(m);
        break;
    case REG_INT_STATUS:
    case REG_FIFO_COUNT_H:
    case REG_FIFO_COUNT_L:
    case REG_FIFO_R_W:
    case REG_WHO_AM_I:
        break;  /* read-only here (the firmware never writes the FIFO) */
    default:
        if (reg < REG_DATA_FIRST || reg > REG_DATA_LAST)
            m->regs[reg] = v;
        break;
    }
}

static uint8_t mpu_read_reg(struct mpu6050 *m, uint8_t reg)
{
    uint8_t v;

    switch (reg) {
    case REG_INT_STATUS:
        v = m->regs[reg];
        m->regs[reg] = 0;
        return v;
    case REG_FIFO_COUNT_H:
        m->count_low = (uint8_t)m->fifo_count;
        m->count_latched = 1;
        return (uint8_t)(m->fifo_count >> 8);
    case REG_FIFO_COUNT_L:
        v = m->count_latched ? m->count_low : (uint8_t)m->fifo_count;
        m->count_latched = 0;
        return v;
    case REG_FIFO_R_W:
        return mpu_fifo_pop(m);
    default:
        return m->regs[reg];
    }
}

static void mpu_reply(struct mpu6050 *m, uint8_t msg, uint8_t addr, uint8_t data)
{
    avr_raise_irq(m->twi_in, avr_twi_irq_msg(msg, addr, data));
}

void mpu6050_twi_message(struct mpu6050 *m, uint32_t value)
{
    avr_twi_msg_irq_t msg;
    uint8_t addr;

    msg.u.v = value;
    addr = msg.u.twi.addr;
    if (msg.u.twi.msg & TWI_COND_STOP)
        m->selected = 0;
    if (msg.u.twi.msg & TWI_COND_START) {
        m->selected = 0;
        if ((addr >> 1) == m->addr && !m->nack) {
            m->selected = 1;
            /* A write transfer starts with the register address; a read goes on from the
             * address the last write left. */
            m->expect_reg = !(addr & 1);
            mpu_reply(m, TWI_COND_ACK, addr, 1);
        }
        return;
    }
    if (!m->selected)
        return;
    if (msg.u.twi.msg & TWI_COND_WRITE) {
        mpu_reply(m, TWI_COND_ACK, addr, 1);
        if (m->expect_reg) {
            m->ptr = msg.u.twi.data & 0x7F;
            m->expect_reg = 0;
        } else {
            mpu_write_reg(m, m->ptr, msg.u.twi.data);
            m->ptr = (m->ptr + 1) & 0x7F;
        }
    }
    if (msg.u.twi.msg & TWI_COND_READ) {
        uint8_t reg = m->ptr;
        uint8_t v = mpu_read_reg(m, reg);
        if (reg != REG_FIFO_R_W)
            m->ptr = (m->ptr + 1) & 0x7F;
        mpu_reply(m, TWI_COND_READ, addr, v);
    }
}

void mpu6050_init(avr_t *avr, struct mpu6050 *m, uint8_t addr)
{
    memset(m, 0, sizeof(*m));
    m->avr = avr;
    m->addr = addr;
    m->twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    mpu_device_reset(m);
}

void mpu6050_after_reset(struct mpu6050 *m)
{
    avr_cycle_count_t now = m->avr->cycle;

    /* The chip is not reset with the MCU: only the transfer under way is cut short. */
    m->selected = 0;
    if (m->sampling)
        avr_cycle_timer_register(m->avr, m->next_sample > now ? m->next_sample - now : 1,
                                 mpu_sample_timer, m);
}
