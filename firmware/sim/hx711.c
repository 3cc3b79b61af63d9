/*
 * hx711.c: an HX711 load-cell ADC as the firmware sees it on its DOUT, PD_SCK and RATE pins.
 *
 * The behaviour follows the datasheet's serial interface: DOUT is high while a conversion
 * runs and goes low when one is ready; each rising edge of PD_SCK then puts the next bit on
 * DOUT, MSB first, 24 bits of two's complement; the 25th pulse sends DOUT high again and keeps
 * channel A at gain 128 (26 pulses: channel B, gain 32; 27: channel A, gain 64). A conversion
 * is ready every period (12.5 ms with RATE high, 100 ms with RATE low), and a new one replaces
 * a ready sample the firmware has not started to read. PD_SCK held high for more than 60 us
 * powers the chip down; when PD_SCK goes low again it restarts and, as the datasheet's output
 * settling time says, gives its first conversion 4 periods later.
 *
 * The harness takes the chip as powered long before the MCU starts, so the first conversion
 * comes one period after the start, and an MCU reset does not disturb it.
 */
#include <stdio.h>

#include "sim.h"
#include "sim_time.h"

#define HX_POWER_DOWN_US 60
#define HX_SETTLE_PERIODS 4
#define HX_COUNTS_MAX 8388607L
#define HX_COUNTS_MIN (-8388608L)

static avr_cycle_count_t hx_period(const struct hx711 *h)
{
    /* Without a RATE pin the board is taken as wired for 80 samples/s. */
    uint32_t rate = (!h->has_rate || h->rate.level) ? 80 : 10;
    return h->avr->frequency / rate;
}

static void hx_drive(struct hx711 *h, int level)
{
    h->dout_level = level;
    pin_drive_external(h->avr, &h->dout, level);
}

static avr_cycle_count_t hx_conversion(avr_t *avr, avr_cycle_count_t when, void *param)
{
    struct hx711 *h = param;

    if (h->powered_down)
        return 0;
    if (!h->stalled) {
        if (h->state == HX_SHIFTING && !h->skipped) {
            /* A read is under way: let it finish rather than change the bits under it. A
             * read that never finishes (an MCU reset mid-read) is given up at the next. */
            h->skipped = 1;
        } else {
            h->word = (uint32_t)h->counts & 0xFFFFFFu;
            h->state = HX_READY;
            h->pulses = 0;
            h->skipped = 0;
            hx_drive(h, 0);
            sim_emit(avr->cycle, "hx711", "%d %ld", h->index, (long)h->counts);
        }
    }
    /* A fixed grid of ready times, so two cells on one clock stay in lockstep. */
    do
        h->next_ready += hx_period(h);
    while (h->next_ready <= when);
    return h->next_ready;
}

static avr_cycle_count_t hx_power_down(avr_t *avr, avr_cycle_count_t when, void *param)
{
    struct hx711 *h = param;

    (void)when;
    if (!h->sck.level || h->powered_down)
        return 0;
    h->powered_down = 1;
    h->state = HX_CONVERTING;
    h->pulses = 0;
    hx_drive(h, 1);
    avr_cycle_timer_cancel(avr, hx_conversion, h);
    return 0;
}

static void hx_schedule(struct hx711 *h, avr_cycle_count_t delay)
{
    h->next_ready = h->avr->cycle + delay;
    avr_cycle_timer_register(h->avr, delay, hx_conversion, h);
}

static void hx_power_up(struct hx711 *h)
{
    h->powered_down = 0;
    h->state = HX_CONVERTING;
    h->pulses = 0;
    h->skipped = 0;
    h->gain = 128;
    hx_schedule(h, HX_SETTLE_PERIODS * hx_period(h));
}

static void hx_sck_changed(struct level_watch *w, int level)
{
    struct hx711 *h = w->ctx;
    avr_t *avr = h->avr;

    if (!level) {
        avr_cycle_timer_cancel(avr, hx_power_down, h);
        if (h->powered_down)
            hx_power_up(h);
        return;
    }
    h->sck_rise = avr->cycle;
    avr_cycle_timer_register_usec(avr, HX_POWER_DOWN_US, hx_power_down, h);
    if (h->powered_down)
        return;
    if (h->state == HX_READY || h->state == HX_SHIFTING) {
        h->state = HX_SHIFTING;
        h->pulses++;
        if (h->pulses <= 24) {
            hx_drive(h, (int)((h->word >> (24 - h->pulses)) & 1u));
        } else {
            h->state = HX_CONVERTING;
            h->gain = 128;
            hx_drive(h, 1);
        }
    } else if (h->pulses >= 25 && h->pulses < 27) {
        /* Pulses 26 and 27 choose the input and gain of the next conversion. */
        h->pulses++;
        h->gain = h->pulses == 26 ? 32 : 64;
    }
}

static void hx_rate_changed(struct level_watch *w, int level)
{
    struct hx711 *h = w->ctx;

    (void)level;
    /* The conversion under way restarts at the new rate; cells sharing the RATE line see the
     * change in the same cycle and so stay in step. */
    if (!h->powered_down)
        hx_schedule(h, hx_period(h));
}

int hx711_attach(avr_t *avr, struct hx711 *h, int index, int dout, int sck, int rate)
{
    h->index = index;
    h->avr = avr;
    h->counts = 0;
    h->gain = 128;
    h->state = HX_CONVERTING;
    if (pin_resolve(avr, dout, &h->dout) || pin_resolve(avr, sck, &h->sck.pin))
        return -1;
    h->sck.changed = hx_sck_changed;
    h->sck.ctx = h;
    level_watch_attach(avr, &h->sck);
    h->has_rate = rate >= 0;
    if (h->has_rate) {
        if (pin_resolve(avr, rate, &h->rate.pin))
            return -1;
        h->rate.changed = hx_rate_changed;
        h->rate.ctx = h;
        level_watch_attach(avr, &h->rate);
    }
    hx_drive(h, 1);
    h->next_ready = avr->cycle + hx_period(h);
    return 0;
}

void hx711_start_timers(struct hx711 *h)
{
    avr_cycle_count_t now = h->avr->cycle;

    if (h->powered_down)
        return;
    avr_cycle_timer_register(h->avr, h->next_ready > now ? h->next_ready - now : 1,
                             hx_conversion, h);
}

void hx711_after_reset(struct hx711 *h)
{
    avr_t *avr = h->avr;
    uint8_t mask = (uint8_t)(1u << h->dout.bit);
    uint16_t r_pin = h->dout.io->r_pin;

    /* The reset zeroed the PIN register, but the chip still drives its DOUT. */
    avr->data[r_pin] = (uint8_t)((avr->data[r_pin] & ~mask) | (h->dout_level ? mask : 0));
    hx711_start_timers(h);
    /* The MCU's pins are inputs now: SCK and RATE read as low to the chip. */
    level_watch_refresh(avr, &h->sck);
    if (h->has_rate)
        level_watch_refresh(avr, &h->rate);
}

void hx711_set_counts(struct hx711 *h, long counts)
{
    if (counts > HX_COUNTS_MAX)
        counts = HX_COUNTS_MAX;
    if (counts < HX_COUNTS_MIN)
        counts = HX_COUNTS_MIN;
    h->counts = (int32_t)counts;
}

void hx711_set_stall(struct hx711 *h, int stall)
{
    h->stalled = stall;
    if (stall && h->state != HX_CONVERTING) {
        /* A dead chip: DOUT goes (and stays) high, even under a ready sample. */
        h->state = HX_CONVERTING;
        h->pulses = 0;
        hx_drive(h, 1);
    }
}
