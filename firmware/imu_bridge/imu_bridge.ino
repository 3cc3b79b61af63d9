/*
 * imu_bridge: the MPU6050 over I2C at 400 kHz, its FIFO at 1 kHz, forwarded as IMU_RAW frames.
 *
 * - The chip is set up as the driver's defaults and the fake rig's board: the gyro's PLL as its
 *   clock, DLPF_CFG 3 (44 Hz accel, 42 Hz gyro), 1 kHz (SMPLRT_DIV 0), +-250 deg/s, +-2 g.
 * - Samples go through the chip's FIFO (accel, temperature, gyro: 14 bytes, the order of
 *   registers 0x3B..0x48, which is IMU_RAW's payload as it is), so a loop pass that runs late
 *   loses nothing.
 * - Stamps: the chip's INT line, wired to D2, pulses at every sample (DATA_RDY), and its
 *   interrupt takes micros() then; the newest sample in the FIFO is stamped with that time,
 *   and each older one a millisecond before the next. Without the INT wire, the newest sample
 *   is stamped when the FIFO count showed it, which is up to a loop pass late.
 * - A FIFO that overflowed (or holds a partial sample) is reset and the samples lost are
 *   counted as dropped in the heartbeat.
 * - An I2C failure (no acknowledge, a short read, or the bus held past the Wire library's
 *   timeout), or a chip that answers but gives no sample for 10 ms (it has reset itself),
 *   sends ERROR 1 with the running count of failures, turns the heartbeat state to fault, and
 *   the chip is set up again every 50 ms until it answers. The samples an outage cost are
 *   counted as dropped.
 *
 * Pins: SDA on A4, SCL on A5 (the Uno's and Nano's I2C pins), INT on D2, the MPU6050's AD0
 * low (0x68).
 */
#include <Wire.h>
#include <avr/wdt.h>

#include <SoftgripBoard.h>
#include <softgrip_protocol.h>

#define MPU_ADDRESS 0x68
#define REG_SMPLRT_DIV 0x19
#define REG_CONFIG 0x1A
#define REG_GYRO_CONFIG 0x1B
#define REG_ACCEL_CONFIG 0x1C
#define REG_FIFO_EN 0x23
#define REG_INT_ENABLE 0x38
#define REG_USER_CTRL 0x6A
#define REG_PWR_MGMT_1 0x6B
#define REG_FIFO_COUNT_H 0x72
#define REG_FIFO_R_W 0x74
#define REG_WHO_AM_I 0x75
#define WHO_AM_I_MPU6050 0x68
#define FIFO_SIZE 1024
#define SAMPLE_PERIOD_US 1000UL
#define INT_PIN 2
#define RETRY_US 50000UL
/* No sample for this long from a chip that answers: it has reset itself (a brown-out wakes it
 * asleep, with its FIFO off), so it is set up again. */
#define SILENT_US 10000UL
/* The Wire library's buffer is 32 bytes: two samples per read. */
#define SAMPLES_PER_READ 2

static SoftgripBoard board;
static bool chip_ready = false;
static uint16_t i2c_failures = 0;
static uint32_t next_retry_us = 0;
static uint32_t last_sample_us = 0;
/* Set by the DATA_RDY interrupt: how many samples the chip has taken, and when the last. */
static volatile uint16_t samples_taken = 0;
static volatile uint32_t last_sample_taken_us = 0;
static bool in_outage = false;   /* the chip was streaming when it failed */
static uint32_t outage_start_us = 0;

static bool write_register(uint8_t reg, uint8_t value)
{
    Wire.beginTransmission(MPU_ADDRESS);
    Wire.write(reg);
    Wire.write(value);
    return Wire.endTransmission() == 0;
}

static bool read_registers(uint8_t reg, uint8_t *data, uint8_t count)
{
    Wire.beginTransmission(MPU_ADDRESS);
    Wire.write(reg);
    if (Wire.endTransmission(false) != 0)
        return false;
    if (Wire.requestFrom((uint8_t)MPU_ADDRESS, count) != count)
        return false;
    for (uint8_t i = 0; i < count; i++)
        data[i] = Wire.read();
    return true;
}

static bool set_up_chip()
{
    uint8_t who = 0;
    return read_registers(REG_WHO_AM_I, &who, 1) && who == WHO_AM_I_MPU6050
           && write_register(REG_PWR_MGMT_1, 0x01)    /* awake, gyro X PLL clock */
           && write_register(REG_CONFIG, 3)           /* DLPF_CFG 3 */
           && write_register(REG_SMPLRT_DIV, 0)       /* 1 kHz */
           && write_register(REG_GYRO_CONFIG, 0)      /* +-250 deg/s */
           && write_register(REG_ACCEL_CONFIG, 0)     /* +-2 g */
           && write_register(REG_FIFO_EN, 0)
           && write_register(REG_USER_CTRL, 0x04)     /* FIFO reset */
           && write_register(REG_FIFO_EN, 0xF8)       /* temperature, gyro x y z, accel */
           && write_register(REG_INT_ENABLE, 0x01)    /* DATA_RDY on the INT line */
           && write_register(REG_USER_CTRL, 0x40);    /* FIFO on */
}

static void on_data_ready()
{
    last_sample_taken_us = micros();
    samples_taken++;
}

/* Read how many samples the chip has taken, and when it took the last, as one pair. */
static void samples_so_far(uint16_t *count, uint32_t *last_us)
{
    noInterrupts();
    *count = samples_taken;
    *last_us = last_sample_taken_us;
    interrupts();
}

static void i2c_failed(uint32_t now)
{
    if (chip_ready) {
        in_outage = true;   /* from here, its samples are lost: counted when it is back */
        outage_start_us = now;
    }
    i2c_failures++;
    chip_ready = false;
    board.state = SG_STATE_FAULT;
    board.send_error(SG_ERROR_I2C, i2c_failures);
    next_retry_us = now + RETRY_US;
}

static void reset_fifo(uint16_t bytes_lost)
{
    board.dropped += (bytes_lost + SG_IMU_PAYLOAD - 1) / SG_IMU_PAYLOAD;
    if (!write_register(REG_USER_CTRL, 0x44))
        i2c_failed(micros());
}

void setup()
{
    board.begin(WDTO_60MS);
    Wire.begin();
    Wire.setClock(400000UL);
    /* A bus held low by motor noise must not hang the loop: give up after 3 ms and reset
     * the TWI hardware; the watchdog (60 ms) is the last resort. */
    Wire.setWireTimeout(3000, true);
    pinMode(INT_PIN, INPUT);
    attachInterrupt(digitalPinToInterrupt(INT_PIN), on_data_ready, RISING);
    next_retry_us = micros();
}

void loop()
{
    uint32_t now = micros();
    board.poll(now);
    if (!chip_ready) {
        if ((int32_t)(now - next_retry_us) >= 0) {
            if (set_up_chip()) {
                /* The samples the outage cost, one a millisecond. */
                if (in_outage)
                    board.dropped += (now - outage_start_us) / SAMPLE_PERIOD_US;
                in_outage = false;
                chip_ready = true;
                last_sample_us = now;
                board.state = SG_STATE_RUNNING;
            } else {
                i2c_failed(now);
            }
        }
        return;
    }
    uint8_t count_bytes[2];
    uint16_t taken_before, taken_after;
    uint32_t newest_us, unused_us;   /* only the count matters after the read */
    samples_so_far(&taken_before, &newest_us);
    uint32_t seen_us = micros();
    if (!read_registers(REG_FIFO_COUNT_H, count_bytes, 2)) {
        i2c_failed(seen_us);
        return;
    }
    samples_so_far(&taken_after, &unused_us);
    if (taken_after != taken_before)
        return;   /* a sample came while the count was read: it may or may not be in it */
    /* The INT line's time for the newest sample, unless the line is not wired (never pulsed)
     * or has stopped (its last pulse is older than a sample in the FIFO can be). */
    if (newest_us == 0 || seen_us - newest_us > 2 * SAMPLE_PERIOD_US)
        newest_us = seen_us;
    uint16_t count = ((uint16_t)count_bytes[0] << 8) | count_bytes[1];
    if (count >= FIFO_SIZE) {
        /* An overflow: the chip dropped its oldest bytes, so the stream is no longer aligned
         * to samples. */
        reset_fifo(count);
        return;
    }
    /* A count read while the chip writes a sample may show part of it: take whole ones. */
    uint16_t waiting = count / SG_IMU_PAYLOAD;
    if (waiting == 0) {
        if (seen_us - last_sample_us > SILENT_US)
            i2c_failed(seen_us);
        return;
    }
    last_sample_us = seen_us;
    uint8_t take = waiting < SAMPLES_PER_READ ? waiting : SAMPLES_PER_READ;
    uint8_t data[SG_IMU_PAYLOAD * SAMPLES_PER_READ];
    if (!read_registers(REG_FIFO_R_W, data, SG_IMU_PAYLOAD * take)) {
        i2c_failed(seen_us);
        return;
    }
    for (uint8_t i = 0; i < take; i++) {
        /* The oldest sample comes first, a period before the next. */
        uint32_t stamp = newest_us - (uint32_t)(waiting - 1 - i) * SAMPLE_PERIOD_US;
        board.send(SG_IMU_RAW, data + SG_IMU_PAYLOAD * i, SG_IMU_PAYLOAD, stamp);
    }
}
