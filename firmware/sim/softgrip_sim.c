/*
 * softgrip_sim: the simulated hardware for softgrip_ros's firmware tests.
 *
 * It runs one firmware ELF, as arduino-mk builds it for an Arduino Uno (ATmega328P, 16 MHz),
 * on simavr, paced so that simulated time follows the wall clock, and plays the parts of the
 * board the firmware talks to: the USB serial link (UART0 on a pty, through simavr's
 * uart_pty), HX711 load-cell amplifiers on GPIO pins, an MPU6050 on the TWI bus, and the PWM
 * and digital pins the tests watch. The pytest tests start it as a subprocess, open the pty
 * with pyserial as the ROS driver nodes would open the board, read events from stdout and
 * write commands to stdin.
 *
 *   softgrip_sim [--mcu NAME] [--freq HZ] [--fast] [--hx711 DOUT,SCK[,RATE]]...
 *                [--mpu6050 ADDR [--mpu-int PIN]] [--log-mpu] [--watch PIN]... [--loop-pin PIN]
 *                [--stop-after S] FIRMWARE.elf
 *
 * stdout carries only the protocol: one event per line, whitespace-separated, line-buffered.
 * The first line is "pty /dev/pts/N"; every later one has the simulated time (ns) and the
 * CLOCK_REALTIME wall time (ns) at which the harness handled it as its 2nd and 3rd fields:
 *   ready SIM WALL
 *   pin SIM WALL PIN LEVEL            a watched digital pin changed (an input counts as 0)
 *   pwm SIM WALL PIN DUTY             a watched Timer1 pin's output changed (0..1, 5 decimals)
 *   hx711 SIM WALL I COUNTS           cell I made a conversion ready, holding COUNTS
 *   mpu SIM WALL INDEX                the MPU6050 put sample INDEX into its FIFO (--log-mpu)
 *   reset SIM WALL watchdog|other     the MCU reset, or jumped to address 0
 *   i2c SIM WALL nack|ack             the MPU6050 applied an "mpu nack" command
 *   stats SIM WALL cycles=.. wall_s=.. worst_lag_ms=.. loop_worst_cycles=.. loop_worst_us=..
 *         loop_passes=.. mpu_samples=.. mpu_overflows=.. uart_lost=.. last_rx_ns=..
 *         [hx711_gain0=G [hx711_gain1=G]]
 *   error MESSAGE
 * Everything else anything prints (simavr's own messages, uart_pty's "uart_pty_init bridge
 * on port ..." banner) goes to stderr: file descriptor 1 is pointed at stderr at start-up,
 * and the protocol is written to a duplicate of the original stdout.
 *
 * Commands, one per line on stdin: "hx711 I COUNTS", "hx711_stall I 0|1",
 * "mpu AX AY AZ TEMP GX GY GZ", "mpu_counter 0|1", "mpu nack 0|1", "stats", "quit". A thread
 * reads them and queues them; the simulation thread applies them from a cycle timer every
 * 100 us of simulated time, because simavr must only ever be touched from one thread. EOF on
 * stdin, SIGTERM and SIGINT act as "quit": print the stats, stop uart_pty, exit 0.
 */
#define _GNU_SOURCE

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <time.h>
#include <unistd.h>

#include "sim.h"
#include "sim_elf.h"
#include "sim_time.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_timer.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "avr_watchdog.h"
#include "uart_pty.h"

#define MAX_HX711 2
#define MAX_WATCH 20
#define TICK_HZ 10000            /* commands and pacing: every 100 us of simulated time */
#define PACE_AHEAD_NS 200000     /* sleep once simulated time leads the wall clock by this */
#define UART_RING 8192          /* AVR-to-host bytes waiting for room in uart_pty's FIFO */
#define UART_STUCK_NS 200000000 /* no progress for this long: nobody reads the pty */
#define LOG_LINES_MAX 100

/* ---- options ---- */

struct hx711_spec {
    int dout, sck, rate;
};

static struct {
    const char *mcu;
    uint32_t freq;
    int fast;
    struct hx711_spec hx[MAX_HX711];
    int hx_count;
    int mpu_addr;                /* -1: no MPU6050 */
    int log_mpu;
    int mpu_int;                 /* -1: the INT line is not wired */
    int watch[MAX_WATCH];
    int watch_count;
    int loop_pin;                /* -1: none */
    double stop_after;           /* 0: run until told to quit */
    const char *elf;
} opt = {
    .mcu = "atmega328p",
    .freq = 16000000,
    .mpu_addr = -1,
    .mpu_int = -1,
    .loop_pin = -1,
};

/* ---- run-time state (the simulation thread's, unless marked) ---- */

static avr_t *avr;
static FILE *out;                /* the protocol stream: the original stdout */
static uint64_t mono0;           /* CLOCK_MONOTONIC at "ready", for pacing and wall_s */
static int stop;                 /* leave the run loop */
static volatile sig_atomic_t signalled;
static avr_cycle_count_t stop_cycle;
static avr_cycle_count_t tick_cycles;
static uint64_t worst_lag_ns;

static uart_pty_t pty;
static avr_irq_t *uart_out;
static uint8_t uart_ring[UART_RING];
static unsigned uart_ring_head, uart_ring_count;
static uint16_t uart_read_seen;  /* uart_pty's FIFO read cursor, as last seen */
static uint64_t uart_progress_ns;
static int uart_stuck;
static uint64_t uart_lost;

static avr_twi_t *twi;
static avr_watchdog_t *watchdog;
static avr_timer_t *timer1;
static avr_run_t raw_run;
static void (*core_reset)(avr_t *);
static int reset_seen, reset_by_watchdog;

static struct hx711 cells[MAX_HX711];
static struct mpu6050 mpu;
static int have_mpu;

static struct level_watch digital_watch[MAX_WATCH];
static int digital_count;

struct pwm_watch {
    int arduino;
    int comp;                    /* 0: OC1A, 1: OC1B */
    struct pinref pin;
    long duty_e5;                /* last reported duty, in steps of 1e-5 */
};
static struct pwm_watch pwm_watch[2];
static int pwm_count;

static avr_uart_t *uart0;
static avr_io_read_t udr_read;   /* the UART's own UDR0 read handler, which ours wraps */
static void *udr_read_param;
static avr_cycle_count_t last_rx_cycle;
static int have_rx;

static struct level_watch loop_watch;
static int loop_have_last;
static avr_cycle_count_t loop_last, loop_worst;
static uint64_t loop_passes;

/* ---- time and output ---- */

static uint64_t clock_ns(clockid_t id)
{
    struct timespec ts;
    clock_gettime(id, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

uint64_t sim_cycles_to_ns(avr_cycle_count_t cycles)
{
    uint64_t f = avr->frequency;
    /* Split so that cycles * 1e9 cannot overflow, however long the run. */
    return (cycles / f) * 1000000000u + (cycles % f) * 1000000000u / f;
}

void sim_emit(avr_cycle_count_t cycle, const char *kind, const char *fmt, ...)
{
    fprintf(out, "%s %llu %llu", kind, (unsigned long long)sim_cycles_to_ns(cycle),
            (unsigned long long)clock_ns(CLOCK_REALTIME));
    if (fmt) {
        va_list ap;
        fputc(' ', out);
        va_start(ap, fmt);
        vfprintf(out, fmt, ap);
        va_end(ap);
    }
    fputc('\n', out);
}

void sim_error(const char *fmt, ...)
{
    va_list ap;
    fputs("error ", out);
    va_start(ap, fmt);
    vfprintf(out, fmt, ap);
    va_end(ap);
    fputc('\n', out);
}

/* A bad command line: one "error" line on the protocol stream, one line on stderr, exit 2. */
static void usage_error(const char *fmt, ...) __attribute__((format(printf, 1, 2), noreturn));
static void usage_error(const char *fmt, ...)
{
    char msg[256];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof(msg), fmt, ap);
    va_end(ap);
    fprintf(out, "error %s\n", msg);
    fflush(out);
    fprintf(stderr, "softgrip_sim: %s\n", msg);
    exit(2);
}

static int log_quiet;             /* while a failure gets our own one-line message */

/* simavr's messages: errors only, to stderr, and not without end. */
static void sim_logger(avr_t *a, const int level, const char *format, va_list ap)
{
    static int lines;
    (void)a;
    if (level > LOG_ERROR || lines >= LOG_LINES_MAX || log_quiet)
        return;
    vfprintf(stderr, format, ap);
    if (++lines == LOG_LINES_MAX)
        fputs("softgrip_sim: no more simavr messages\n", stderr);
}

/* ---- simavr modules and pins ---- */

static avr_io_t *find_io(const char *kind, char name)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next) {
        if (strcmp(io->kind, kind) != 0)
            continue;
        /* The port and timer modules begin with avr_io_t, then their one-letter name. */
        if (!name || (!strcmp(kind, "port") && ((avr_ioport_t *)io)->name == name)
            || (!strcmp(kind, "timer") && ((avr_timer_t *)io)->name == name))
            return io;
    }
    return NULL;
}

int pin_resolve(avr_t *a, int arduino, struct pinref *p)
{
    /* The Uno's numbering: D0-D7 on port D, D8-D13 on port B, D14-D19 (A0-A5) on port C. */
    if (arduino < 0 || arduino > 19)
        return -1;
    p->arduino = arduino;
    if (arduino < 8) {
        p->port = 'D';
        p->bit = (uint8_t)arduino;
    } else if (arduino < 14) {
        p->port = 'B';
        p->bit = (uint8_t)(arduino - 8);
    } else {
        p->port = 'C';
        p->bit = (uint8_t)(arduino - 14);
    }
    p->io = (avr_ioport_t *)find_io("port", p->port);
    if (!p->io)
        return -1;
    p->irq = avr_io_getirq(a, AVR_IOCTL_IOPORT_GETIRQ(p->port), p->bit);
    return p->irq ? 0 : -1;
}

/*
 * A part's push-pull output (the HX711's DOUT, the MPU6050's INT) is stronger than the AVR's
 * pull-up. simavr's port re-asserts the pull-up of every input pin on each write to its PORT
 * register, which would overwrite a level raised on the pin's IRQ alone; declaring the level
 * as the port's external state makes the port re-assert the part's level instead.
 */
void pin_drive_external(avr_t *a, const struct pinref *p, int level)
{
    avr_ioport_t *io = p->io;
    uint8_t mask = (uint8_t)(1u << p->bit);
    avr_ioport_external_t e = {
        .name = (unsigned)io->name,
        .mask = io->external.pull_mask | mask,
        .value = (uint8_t)((io->external.pull_value & ~mask) | (level ? mask : 0)),
    };

    avr_ioctl(a, AVR_IOCTL_IOPORT_SET_EXTERNAL(io->name), &e);
    avr_raise_irq(p->irq, (uint32_t)level);
}

int pin_driven_level(avr_t *a, const struct pinref *p)
{
    uint8_t ddr = a->data[p->io->r_ddr], port = a->data[p->io->r_port];
    return (ddr & port) >> p->bit & 1;
}

static void level_watch_update(struct level_watch *w, uint8_t ddr, uint8_t port)
{
    int level = (ddr & port) >> w->pin.bit & 1;
    if (level != w->level) {
        w->level = level;
        w->changed(w, level);
    }
}

/* The port IRQ is raised after a PORT write lands in the register (a PINx write that
 * toggles bits included), so the register already holds the new value. */
static void level_watch_port(avr_irq_t *irq, uint32_t value, void *param)
{
    struct level_watch *w = param;
    (void)irq;
    level_watch_update(w, avr->data[w->pin.io->r_ddr], (uint8_t)value);
}

/* The DDR IRQ is raised before the write lands: the new value is only in the IRQ. */
static void level_watch_ddr(avr_irq_t *irq, uint32_t value, void *param)
{
    struct level_watch *w = param;
    (void)irq;
    level_watch_update(w, (uint8_t)value, avr->data[w->pin.io->r_port]);
}

void level_watch_attach(avr_t *a, struct level_watch *w)
{
    avr_irq_t *irqs = w->pin.io->io.irq;
    w->level = pin_driven_level(a, &w->pin);
    avr_irq_register_notify(irqs + IOPORT_IRQ_REG_PORT, level_watch_port, w);
    avr_irq_register_notify(irqs + IOPORT_IRQ_DIRECTION_ALL, level_watch_ddr, w);
}

void level_watch_refresh(avr_t *a, struct level_watch *w)
{
    level_watch_update(w, a->data[w->pin.io->r_ddr], a->data[w->pin.io->r_port]);
}

/* ---- watched pins ---- */

static void digital_changed(struct level_watch *w, int level)
{
    sim_emit(avr->cycle, "pin", "%d %d", w->pin.arduino, level);
}

static void loop_changed(struct level_watch *w, int level)
{
    (void)w;
    (void)level;
    if (loop_have_last && avr->cycle - loop_last > loop_worst)
        loop_worst = avr->cycle - loop_last;
    loop_last = avr->cycle;
    loop_have_last = 1;
    loop_passes++;
}

/*
 * What a Timer1 output pin really gives, read from the registers (ATmega328P datasheet,
 * 16.9 and table 16-4). Not an output: 0. Compare output disconnected: the PORT bit. Fast PWM
 * (modes 5-7, 14, 15), non-inverting: high for OCR1x + 1 of every TOP + 1 timer counts, so
 * (OCR1x + 1) / (TOP + 1), 1 when OCR1x >= TOP; inverting: 1 minus that. Phase correct (modes
 * 1-3, 8-11): OCR1x / TOP. A toggling output: 0.5. The non-PWM modes' set and clear on
 * match: 1 and 0, where the first match leaves the pin. The timer stopped: the output latch,
 * which simavr's timer drives into the pin's PIN bit.
 */
static long pwm_duty_e5(const struct pwm_watch *w)
{
    const uint8_t *d = avr->data;
    const avr_timer_comp_t *c = &timer1->comp[w->comp];
    int port_bit = d[w->pin.io->r_port] >> w->pin.bit & 1;
    int latch = d[w->pin.io->r_pin] >> w->pin.bit & 1;
    double duty;

    if (!(d[w->pin.io->r_ddr] >> w->pin.bit & 1))
        return 0;
    int com = avr_regbit_get(avr, c->com);
    if (com == 0)
        return port_bit ? 100000 : 0;
    int mode = avr_regbit_get_array(avr, timer1->wgm, 4);
    uint32_t ocr = d[c->r_ocr] | (uint32_t)d[c->r_ocrh] << 8;
    uint32_t ocra = d[timer1->comp[0].r_ocr] | (uint32_t)d[timer1->comp[0].r_ocrh] << 8;
    uint32_t icr = d[timer1->r_icr] | (uint32_t)d[timer1->r_icrh] << 8;
    uint32_t top;

    switch (mode) {
    case 1: case 5: top = 0xFF; break;
    case 2: case 6: top = 0x1FF; break;
    case 3: case 7: top = 0x3FF; break;
    case 8: case 10: case 12: case 14: top = icr; break;
    case 9: case 11: case 15: top = ocra; break;
    default: top = 0xFFFF; break;
    }
    int fast = mode == 5 || mode == 6 || mode == 7 || mode == 14 || mode == 15;
    int phase = (mode >= 1 && mode <= 3) || (mode >= 8 && mode <= 11);
    if (avr_regbit_get_array(avr, timer1->cs, 3) == 0)
        return latch ? 100000 : 0;
    if (!fast && !phase)
        return com == 1 ? 50000 : com == 3 ? 100000 : 0;
    if (com == 1) {
        /* COM1A = 1 toggles OC1A on each match when OCR1A is TOP: a square wave; on OC1B
         * (and in the other modes) it leaves the pin to PORT. */
        int toggles = w->comp == 0 && (mode == 9 || mode == 11 || mode == 14 || mode == 15);
        return toggles ? 50000 : (port_bit ? 100000 : 0);
    }
    if (fast)
        duty = ocr >= top ? 1.0 : (ocr + 1.0) / (top + 1.0);
    else
        duty = top == 0 || ocr >= top ? 1.0 : (double)ocr / top;
    if (com == 3)
        duty = 1.0 - duty;
    return lround(duty * 100000.0);
}

/* Reports the watched PWM pins whose output differs from what was last reported. */
static void pwm_update(void)
{
    for (int i = 0; i < pwm_count; i++) {
        long duty = pwm_duty_e5(&pwm_watch[i]);
        if (duty != pwm_watch[i].duty_e5) {
            pwm_watch[i].duty_e5 = duty;
            sim_emit(avr->cycle, "pwm", "%d %.5f", pwm_watch[i].arduino, duty / 100000.0);
        }
    }
}

static void pwm_register_written(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    pwm_update();
}

/*
 * The output can change only when the firmware writes one of the registers it depends on,
 * so the pins are re-read at each such write, at its exact cycle: Timer1's TCCR1A, TCCR1B,
 * OCR1AL, OCR1BL and ICR1L (a 16-bit register takes effect with its low byte, written last,
 * as the hardware's TEMP register has it), and the pins' port, whose I/O-memory IRQ simavr
 * raises after PORT, DDR and PIN-toggle writes alike. The IRQs come after the write is done.
 */
static void pwm_watch_writes(void)
{
    avr_io_addr_t regs[] = {
        timer1->wgm[0].reg, timer1->wgm[2].reg, timer1->comp[0].r_ocr, timer1->comp[1].r_ocr,
        timer1->r_icr, pwm_watch[0].pin.io->r_port,
    };
    for (unsigned i = 0; i < sizeof(regs) / sizeof(regs[0]); i++) {
        int seen = 0;
        for (unsigned j = 0; j < i; j++)
            seen |= regs[j] == regs[i];
        if (regs[i] && !seen)
            avr_irq_register_notify(avr_iomem_getirq(avr, regs[i], NULL, AVR_IOMEM_IRQ_ALL),
                                    pwm_register_written, NULL);
    }
}

/* ---- UART ---- */

static unsigned uart_fifo_used(void)
{
    /* The uart_pty thread moves only the read cursor; this thread only the write one. */
    uint16_t r = __atomic_load_n(&pty.pty.in.read, __ATOMIC_ACQUIRE);
    uint16_t w = pty.pty.in.write;
    return (unsigned)(w - r) & (uart_pty_fifo_fifo_size - 1);
}

/*
 * Is anybody reading the pty? uart_pty's thread empties its FIFO into the pty as long as
 * the pty's buffer has room, which it has only while a reader takes the bytes. A FIFO that
 * holds bytes and has not moved for 200 ms has no reader.
 */
static void uart_check_reader(void)
{
    uint16_t r = __atomic_load_n(&pty.pty.in.read, __ATOMIC_ACQUIRE);
    uint64_t now = clock_ns(CLOCK_MONOTONIC);

    if (r != uart_read_seen || uart_fifo_used() == 0) {
        uart_read_seen = r;
        uart_progress_ns = now;
        uart_stuck = 0;
    } else if (now - uart_progress_ns > UART_STUCK_NS && !uart_stuck) {
        uart_stuck = 1;
        /* What waits is stale by now, as it would be on a USB link nobody listens to. */
        uart_lost += uart_ring_count;
        uart_ring_count = 0;
    }
}

/* Hands uart_pty as many waiting bytes as its FIFO has room for. */
static void uart_flush_ring(void)
{
    while (uart_ring_count && uart_fifo_used() < uart_pty_fifo_fifo_size - 1) {
        avr_raise_irq(pty.irq + IRQ_UART_PTY_BYTE_IN, uart_ring[uart_ring_head]);
        uart_ring_head = (uart_ring_head + 1) % UART_RING;
        uart_ring_count--;
    }
}

/*
 * Each byte the firmware sends. uart_pty's FIFO toward its thread holds 512 bytes, 17 ms at
 * 30 kB/s, and drops what does not fit; on this kind of host its thread is now and then off
 * the CPU for longer than that. So the bytes go through a larger ring here first, and from
 * it into the FIFO as it has room (here and every tick): late, like a busy host's, but none
 * lost while somebody reads.
 */
static void uart_out_hook(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uart_check_reader();
    uart_flush_ring();
    if (uart_stuck || uart_ring_count == UART_RING) {
        uart_lost++;
        return;
    }
    uart_ring[(uart_ring_head + uart_ring_count) % UART_RING] = (uint8_t)value;
    uart_ring_count++;
    uart_flush_ring();
}

/*
 * UDR0 reads, for last_rx_ns: when the firmware last took a byte the host sent. simavr has
 * no IRQ for a register read, so its UART's read handler is wrapped; a read counts when the
 * UART had a received byte (RXC0 set) for it.
 */
static uint8_t udr_read_hook(avr_t *a, avr_io_addr_t addr, void *param)
{
    int received = avr_regbit_get(a, uart0->rxc.raised);
    uint8_t v = udr_read(a, addr, param);
    if (received) {
        last_rx_cycle = a->cycle;
        have_rx = 1;
    }
    return v;
}

static void uart_start(void)
{
    uint32_t flags = 0;

    /* No xterm, no second "tap" pty: the environment could ask uart_pty for either. */
    unsetenv("SIMAVR_UART_TAP");
    unsetenv("SIMAVR_UART_XTERM");
    uart_pty_init(avr, &pty);
    uart_pty_connect(&pty, '0');
    /* simavr 1.6's UART sleeps 1 us whenever the firmware polls UCSR0A with nothing
     * pending, which the Arduino core does for every byte it writes: far too slow here. */
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    /* The firmware's bytes reach uart_pty through the ring above, not straight. */
    uart_out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    avr_unconnect_irq(uart_out, pty.irq + IRQ_UART_PTY_BYTE_IN);
    avr_irq_register_notify(uart_out, uart_out_hook, NULL);
    uart0 = (avr_uart_t *)find_io("uart", 0);
    if (uart0 && uart0->name == '0' && avr->io[AVR_DATA_TO_IO(uart0->r_udr)].r.c) {
        avr_io_addr_t io = AVR_DATA_TO_IO(uart0->r_udr);
        udr_read = avr->io[io].r.c;
        udr_read_param = avr->io[io].r.param;
        avr->io[io].r.c = udr_read_hook;
        avr->io[io].r.param = udr_read_param;
    }
    fflush(stdout);  /* uart_pty's banner, on stderr */
}

static void *uart_stopper(void *arg)
{
    (void)arg;
    uart_pty_stop(&pty);
    return NULL;
}

/*
 * uart_pty_stop() signals uart_pty's thread out of its select(), then closes the pty and
 * joins the thread. But closing the pty makes the select() return "readable" before the
 * signal is handled, the thread's read() then fails, and simavr 1.6 keeps going with the -1
 * as a buffer length, never to leave its loop: the join hangs. So signal the thread first
 * and give it time to leave on its own; and in case it still misses the signal, run the
 * stop in a thread of its own, allowed one second.
 */
static void stop_uart(void)
{
    pthread_t stopper;
    struct timespec limit, nap = {0, 5000000};

    pthread_kill(pty.thread, SIGINT);
    nanosleep(&nap, NULL);
    if (pthread_create(&stopper, NULL, uart_stopper, NULL) != 0)
        return;
    clock_gettime(CLOCK_REALTIME, &limit);
    limit.tv_sec += 1;
    if (pthread_timedjoin_np(stopper, NULL, &limit) != 0)
        fprintf(stderr, "softgrip_sim: uart_pty did not stop within 1 s\n");
}

/* ---- TWI bus ---- */

/*
 * Every master message on the bus. One fix to simavr 1.6 first: its master still has the
 * "data written" latch set from the firmware loading SLA+W into TWDR when it sends the
 * address, and so reports the address as a data byte (status 0x28/0x30, at once, instead of
 * 0x18/0x20 after 9 bit times). Clearing the latch here, where the master asks the slaves
 * for their ACK, gives the right status, so a missing device is Wire's error 2, not 3.
 */
static void twi_bus_hook(avr_irq_t *irq, uint32_t value, void *param)
{
    avr_twi_msg_irq_t msg;
    (void)irq;
    (void)param;

    msg.u.v = value;
    if ((msg.u.twi.msg & TWI_COND_START) && !(msg.u.twi.addr & 1) && twi)
        twi->state &= (uint8_t)~TWI_COND_WRITE;
    if (have_mpu)
        mpu6050_twi_message(&mpu, value);
}

/* ---- commands ---- */

#define QUEUE_LEN 256
#define LINE_MAX_LEN 256

static char queue[QUEUE_LEN][LINE_MAX_LEN];
static unsigned queue_head, queue_tail;  /* head: the stdin thread's; tail: ours */

static void queue_push(const char *line)
{
    unsigned head = queue_head;
    struct timespec nap = {0, 1000000};
    while ((head + 1) % QUEUE_LEN == __atomic_load_n(&queue_tail, __ATOMIC_ACQUIRE))
        nanosleep(&nap, NULL);
    snprintf(queue[head], LINE_MAX_LEN, "%s", line);
    __atomic_store_n(&queue_head, (head + 1) % QUEUE_LEN, __ATOMIC_RELEASE);
}

static void *stdin_thread(void *arg)
{
    char *line = NULL;
    size_t cap = 0;
    (void)arg;
    for (;;) {
        if (getline(&line, &cap, stdin) < 0) {
            if (errno == EINTR && !feof(stdin)) {
                clearerr(stdin);
                continue;
            }
            queue_push("quit");
            break;
        }
        queue_push(line);
    }
    free(line);
    return NULL;
}

/* A whole decimal number (base 0 for addresses, where 0x68 is the usual spelling). */
static int parse_number(const char *s, int base, long *v)
{
    char *end;
    if (!s || !*s)
        return -1;
    errno = 0;
    *v = strtol(s, &end, base);
    return (*end || errno) ? -1 : 0;
}

static int parse_long(const char *s, long *v)
{
    return parse_number(s, 10, v);
}

static int parse_flag(const char *s, int *v)
{
    long l;
    if (parse_long(s, &l) || (l != 0 && l != 1))
        return -1;
    *v = (int)l;
    return 0;
}

static void print_stats(void)
{
    char gains[64] = "";
    size_t n = 0;
    for (int i = 0; i < opt.hx_count; i++)
        n += (size_t)snprintf(gains + n, sizeof(gains) - n, " hx711_gain%d=%d", i,
                              cells[i].gain);
    sim_emit(avr->cycle, "stats",
             "cycles=%llu wall_s=%.3f worst_lag_ms=%.3f loop_worst_cycles=%llu "
             "loop_worst_us=%.1f loop_passes=%llu mpu_samples=%llu mpu_overflows=%llu "
             "uart_lost=%llu last_rx_ns=%llu%s",
             (unsigned long long)avr->cycle, (clock_ns(CLOCK_MONOTONIC) - mono0) / 1e9,
             worst_lag_ns / 1e6, (unsigned long long)loop_worst,
             loop_worst * 1e6 / avr->frequency, (unsigned long long)loop_passes,
             (unsigned long long)mpu.samples, (unsigned long long)mpu.overflows,
             (unsigned long long)uart_lost,
             (unsigned long long)(have_rx ? sim_cycles_to_ns(last_rx_cycle) : 0), gains);
}

static struct hx711 *command_cell(const char *s)
{
    long i;
    if (parse_long(s, &i) || i < 0 || i >= opt.hx_count)
        return NULL;
    return &cells[i];
}

static void apply_command(char *line)
{
    char *argv[10], *save = NULL;
    int argc = 0;
    for (char *t = strtok_r(line, " \t\r\n", &save); t && argc < 10;
         t = strtok_r(NULL, " \t\r\n", &save))
        argv[argc++] = t;
    if (argc == 0)
        return;
    const char *cmd = argv[0];
    struct hx711 *cell;
    long v;
    int flag;

    if (!strcmp(cmd, "hx711") && argc == 3) {
        if (!(cell = command_cell(argv[1])) || parse_long(argv[2], &v))
            sim_error("usage: hx711 CELL COUNTS, CELL 0..%d", opt.hx_count - 1);
        else
            hx711_set_counts(cell, v);
    } else if (!strcmp(cmd, "hx711_stall") && argc == 3) {
        if (!(cell = command_cell(argv[1])) || parse_flag(argv[2], &flag))
            sim_error("usage: hx711_stall CELL 0|1, CELL 0..%d", opt.hx_count - 1);
        else
            hx711_set_stall(cell, flag);
    } else if (!strcmp(cmd, "mpu") && argc == 3 && !strcmp(argv[1], "nack")) {
        if (!have_mpu || parse_flag(argv[2], &flag)) {
            sim_error(have_mpu ? "usage: mpu nack 0|1" : "no --mpu6050 attached");
        } else {
            mpu.nack = flag;
            sim_emit(avr->cycle, "i2c", "%s", flag ? "nack" : "ack");
        }
    } else if (!strcmp(cmd, "mpu") && argc != 8) {
        sim_error("usage: mpu AX AY AZ TEMP GX GY GZ, or mpu nack 0|1");
    } else if (!strcmp(cmd, "mpu")) {
        int16_t values[7];
        int i;
        for (i = 0; i < 7; i++) {
            if (parse_long(argv[1 + i], &v))
                break;
            values[i] = (int16_t)(v > 32767 ? 32767 : v < -32768 ? -32768 : v);
        }
        if (!have_mpu || i < 7)
            sim_error(have_mpu ? "usage: mpu AX AY AZ TEMP GX GY GZ" : "no --mpu6050 attached");
        else
            memcpy(mpu.values, values, sizeof(values));
    } else if (!strcmp(cmd, "mpu_counter") && argc == 2) {
        if (!have_mpu || parse_flag(argv[1], &flag))
            sim_error(have_mpu ? "usage: mpu_counter 0|1" : "no --mpu6050 attached");
        else
            mpu.counter = flag;
    } else if (!strcmp(cmd, "stats") && argc == 1) {
        print_stats();
    } else if (!strcmp(cmd, "quit") && argc == 1) {
        stop = 1;
    } else {
        sim_error("unknown command: %s (argument count %d)", cmd, argc - 1);
    }
}

/* ---- the 100 us tick: commands, stopping, pacing ---- */

static void pace(void)
{
    uint64_t target = mono0 + sim_cycles_to_ns(avr->cycle);
    uint64_t now = clock_ns(CLOCK_MONOTONIC);

    if (target > now + PACE_AHEAD_NS) {
        struct timespec ts = {(time_t)(target / 1000000000u), (long)(target % 1000000000u)};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR
               && !signalled)
            ;
    } else if (now > target && now - target > worst_lag_ns) {
        /* Behind: the host stalled. Run flat out (no sleep) until simulated time catches
         * up, and remember the worst of it. */
        worst_lag_ns = now - target;
    }
}

static avr_cycle_count_t tick(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    while (queue_tail != __atomic_load_n(&queue_head, __ATOMIC_ACQUIRE) && !stop) {
        apply_command(queue[queue_tail]);
        __atomic_store_n(&queue_tail, (queue_tail + 1) % QUEUE_LEN, __ATOMIC_RELEASE);
    }
    if (uart_ring_count) {
        uart_check_reader();
        uart_flush_ring();
    }
    if (signalled || (stop_cycle && a->cycle >= stop_cycle))
        stop = 1;
    if (!opt.fast && !stop)
        pace();
    return when + tick_cycles;
}

static void start_timers(void)
{
    avr_cycle_timer_register(avr, tick_cycles, tick, NULL);
    for (int i = 0; i < opt.hx_count; i++)
        hx711_start_timers(&cells[i]);
}

/*
 * simavr 1.6 models INT0/INT1's low-level trigger (the mode EICRA has after reset) by polling
 * the pin every cycle while it is low, interrupt enabled or not: on an Uno that is D2 and D3,
 * where the load-cell board has DOUT and SCK, and it makes the simulation 3 times slower.
 * Without the poll a low level triggers once, as a falling edge would; the firmware uses no
 * external interrupts. The MCU's reset turns the poll on again.
 */
static void no_level_poll(void)
{
    for (uint8_t i = 0; i < 2; i++)
        if (avr_extint_is_strict_lvl_trig(avr, i) > 0)
            avr_extint_set_strict_lvl_trig(avr, i, 0);
}

/* ---- resets ---- */

/*
 * simavr 1.6 resets the core in one place, avr_reset(), which calls the core's reset hook
 * (wrapped here) before the modules' own. Its watchdog, timing out with WDE set and WDIE
 * clear, swaps the core's run function for one that calls avr_reset(), and puts it back in
 * its own reset; so a reset that finds the run function swapped is the watchdog's. (The
 * watchdog's reset also sets MCUSR.WDRF, checked as well.)
 */
static void reset_hook(avr_t *a)
{
    reset_seen = 1;
    reset_by_watchdog = a->run != raw_run;
    if (core_reset)
        core_reset(a);
}

/* avr_reset() zeroed every I/O register and dropped every cycle timer. */
static void after_reset(void)
{
    static const char ports[] = "BCD";
    for (const char *c = ports; *c; c++) {
        avr_ioport_t *p = (avr_ioport_t *)find_io("port", *c);
        if (!p)
            continue;
        /* The IRQs still hold the old register values and would filter out a write of the
         * same value as before the reset. */
        p->io.irq[IOPORT_IRQ_REG_PORT].value = 0;
        p->io.irq[IOPORT_IRQ_DIRECTION_ALL].value = 0;
    }
    no_level_poll();
    start_timers();
    for (int i = 0; i < opt.hx_count; i++)
        hx711_after_reset(&cells[i]);
    if (have_mpu)
        mpu6050_after_reset(&mpu);
    for (int i = 0; i < digital_count; i++)
        level_watch_refresh(avr, &digital_watch[i]);
    pwm_update();
    if (opt.loop_pin >= 0) {
        /* The loop-time measure covers the firmware's main loop, not its boot. */
        loop_watch.level = pin_driven_level(avr, &loop_watch.pin);
        loop_have_last = 0;
    }
}

/* The PC is 0 after a reset, or after a jump to 0 (an interrupt with no handler does one). */
static void pc_at_zero(void)
{
    int was_reset = reset_seen;
    int by_watchdog = reset_seen
                      && (reset_by_watchdog || (watchdog && avr_regbit_get(avr, watchdog->wdrf)));

    /* The reset line first, then what it did to the watched pins. */
    sim_emit(avr->cycle, "reset", "%s", by_watchdog ? "watchdog" : "other");
    reset_seen = 0;
    if (was_reset)
        after_reset();
}

/* ---- start-up ---- */

static void on_signal(int sig)
{
    (void)sig;
    signalled = 1;
}

/* The harness paces itself from the tick; simavr's own sleep would pace it a second time. */
static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static int parse_pin(const char *s, const char *what)
{
    long v;
    if (parse_long(s, &v) || v < 0 || v > 19)
        usage_error("%s: bad pin '%s' (Arduino pin 0..19)", what, s);
    return (int)v;
}

static void parse_hx711(const char *arg)
{
    char buf[64], *save = NULL, *parts[4];
    int n = 0;
    if (opt.hx_count == MAX_HX711)
        usage_error("--hx711: at most %d cells", MAX_HX711);
    snprintf(buf, sizeof(buf), "%s", arg);
    for (char *t = strtok_r(buf, ",", &save); t && n < 4; t = strtok_r(NULL, ",", &save))
        parts[n++] = t;
    if (n < 2 || n > 3)
        usage_error("--hx711 DOUT,SCK[,RATE]: got '%s'", arg);
    struct hx711_spec *s = &opt.hx[opt.hx_count++];
    s->dout = parse_pin(parts[0], "--hx711 DOUT");
    s->sck = parse_pin(parts[1], "--hx711 SCK");
    s->rate = n == 3 ? parse_pin(parts[2], "--hx711 RATE") : -1;
    if (s->dout == s->sck || s->dout == s->rate || s->sck == s->rate)
        usage_error("--hx711 %s: DOUT, SCK and RATE must be different pins", arg);
}

static void parse_options(int argc, char **argv)
{
    enum { O_MCU = 1, O_FREQ, O_FAST, O_HX711, O_MPU, O_MPU_INT, O_LOG_MPU, O_WATCH, O_LOOP,
           O_STOP, O_HELP };
    static const struct option longopts[] = {
        {"mcu", required_argument, NULL, O_MCU},
        {"freq", required_argument, NULL, O_FREQ},
        {"fast", no_argument, NULL, O_FAST},
        {"hx711", required_argument, NULL, O_HX711},
        {"mpu6050", required_argument, NULL, O_MPU},
        {"log-mpu", no_argument, NULL, O_LOG_MPU},
        {"mpu-int", required_argument, NULL, O_MPU_INT},
        {"watch", required_argument, NULL, O_WATCH},
        {"loop-pin", required_argument, NULL, O_LOOP},
        {"stop-after", required_argument, NULL, O_STOP},
        {"help", no_argument, NULL, O_HELP},
        {NULL, 0, NULL, 0},
    };
    long v;
    char *end;
    int c;

    opterr = 0;  /* getopt's own messages would make more than the one stderr line */
    while ((c = getopt_long(argc, argv, "", longopts, NULL)) != -1) {
        switch (c) {
        case O_MCU:
            opt.mcu = optarg;
            break;
        case O_FREQ:
            if (parse_long(optarg, &v) || v < 1000 || v > 100000000)
                usage_error("--freq: bad frequency '%s'", optarg);
            opt.freq = (uint32_t)v;
            break;
        case O_FAST:
            opt.fast = 1;
            break;
        case O_HX711:
            parse_hx711(optarg);
            break;
        case O_MPU:
            if (opt.mpu_addr >= 0)
                usage_error("--mpu6050: only one MPU6050");
            if (parse_number(optarg, 0, &v) || v < 0x08 || v > 0x77)
                usage_error("--mpu6050: bad 7-bit address '%s'", optarg);
            opt.mpu_addr = (int)v;
            break;
        case O_LOG_MPU:
            opt.log_mpu = 1;
            break;
        case O_MPU_INT:
            opt.mpu_int = parse_pin(optarg, "--mpu-int");
            break;
        case O_WATCH:
            if (opt.watch_count == MAX_WATCH)
                usage_error("--watch: at most %d pins", MAX_WATCH);
            opt.watch[opt.watch_count++] = parse_pin(optarg, "--watch");
            break;
        case O_LOOP:
            opt.loop_pin = parse_pin(optarg, "--loop-pin");
            break;
        case O_STOP:
            errno = 0;
            opt.stop_after = strtod(optarg, &end);
            if (*end || errno || !(opt.stop_after > 0) || opt.stop_after > 1e6)
                usage_error("--stop-after: bad time '%s' (seconds)", optarg);
            break;
        case O_HELP:
            fprintf(stderr, "usage: softgrip_sim [--mcu NAME] [--freq HZ] [--fast] "
                            "[--hx711 DOUT,SCK[,RATE]]... [--mpu6050 ADDR] [--mpu-int PIN] "
                            "[--log-mpu] [--watch PIN]... [--loop-pin PIN] [--stop-after S] "
                            "FIRMWARE.elf\n");
            exit(0);
        default:
            /* getopt_long() leaves our option's value in optopt when its argument is
             * missing, and 0 or the unknown character otherwise. */
            if (optopt >= O_MCU && optopt <= O_HELP)
                usage_error("option '%s' needs an argument", argv[optind - 1]);
            usage_error("unknown option '%s'", argv[optind - 1]);
        }
    }
    if (optind != argc - 1)
        usage_error("expected one FIRMWARE.elf argument (got %d)", argc - optind);
    opt.elf = argv[optind];
}

static void load_firmware(void)
{
    static elf_firmware_t fw;
    unsigned char magic[4] = {0};
    FILE *f = fopen(opt.elf, "rb");

    /* Checked here for a one-line error: elf_read_firmware() says more, and less clearly. */
    if (!f)
        usage_error("cannot open firmware '%s': %s", opt.elf, strerror(errno));
    size_t got = fread(magic, 1, sizeof(magic), f);
    fclose(f);
    if (got != sizeof(magic) || memcmp(magic, "\177ELF", 4) != 0)
        usage_error("firmware '%s' is not an ELF file", opt.elf);
    if (elf_read_firmware(opt.elf, &fw) != 0)
        usage_error("cannot read firmware ELF '%s'", opt.elf);
    fw.frequency = opt.freq;
    avr_load_firmware(avr, &fw);
    avr->frequency = opt.freq;
}

static void attach_parts(void)
{
    twi = (avr_twi_t *)find_io("twi", 0);
    watchdog = (avr_watchdog_t *)find_io("watchdog", 0);
    timer1 = (avr_timer_t *)find_io("timer", '1');

    for (int i = 0; i < opt.hx_count; i++) {
        struct hx711_spec *s = &opt.hx[i];
        if (hx711_attach(avr, &cells[i], i, s->dout, s->sck, s->rate))
            usage_error("--hx711: a pin of %d,%d,%d is not on %s", s->dout, s->sck, s->rate,
                        opt.mcu);
    }
    if (opt.mpu_addr >= 0) {
        if (!twi)
            usage_error("--mpu6050: %s has no TWI", opt.mcu);
        mpu6050_init(avr, &mpu, (uint8_t)opt.mpu_addr);
        mpu.log_samples = opt.log_mpu;
        if (opt.mpu_int >= 0 && mpu6050_attach_int(&mpu, opt.mpu_int))
            usage_error("--mpu-int: pin %d is not on %s", opt.mpu_int, opt.mcu);
        have_mpu = 1;
    }
    if (twi)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                                twi_bus_hook, NULL);

    for (int i = 0; i < opt.watch_count; i++) {
        int pin = opt.watch[i];
        if (pin == 9 || pin == 10) {
            struct pwm_watch *w = &pwm_watch[pwm_count];
            int comp = pin == 9 ? 0 : 1;
            if (!timer1 || pin_resolve(avr, pin, &w->pin))
                usage_error("--watch %d: %s has no Timer1 on that pin", pin, opt.mcu);
            /* The Uno wiring must agree with where simavr puts the compare output. */
            avr_regbit_t cp = timer1->comp[comp].com_pin;
            if (cp.reg != w->pin.io->r_port || cp.bit != w->pin.bit)
                usage_error("--watch %d: OC1%c is not on that pin on %s", pin, 'A' + comp,
                            opt.mcu);
            for (int j = 0; j < pwm_count; j++)
                if (pwm_watch[j].arduino == pin)
                    usage_error("--watch %d: given twice", pin);
            w->arduino = pin;
            w->comp = comp;
            w->duty_e5 = 0;  /* every pin starts as an input: 0 */
            pwm_count++;
        } else {
            struct level_watch *w = &digital_watch[digital_count++];
            if (pin_resolve(avr, pin, &w->pin))
                usage_error("--watch %d: no such pin on %s", pin, opt.mcu);
            w->changed = digital_changed;
            level_watch_attach(avr, w);
        }
    }
    if (pwm_count)
        pwm_watch_writes();
    if (opt.loop_pin >= 0) {
        if (pin_resolve(avr, opt.loop_pin, &loop_watch.pin))
            usage_error("--loop-pin %d: no such pin on %s", opt.loop_pin, opt.mcu);
        loop_watch.changed = loop_changed;
        level_watch_attach(avr, &loop_watch);
    }
}

int main(int argc, char **argv)
{
    sigset_t quit_signals;
    struct sigaction sa;
    pthread_t reader;
    int status = 0;

    /* The protocol gets its own stream on the original stdout; descriptor 1 becomes
     * stderr, for whatever simavr and uart_pty print. */
    int fd = dup(STDOUT_FILENO);
    out = fd >= 0 ? fdopen(fd, "w") : NULL;
    if (!out || dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
        perror("softgrip_sim: stdout");
        return 2;
    }
    setvbuf(out, NULL, _IOLBF, 0);
    setvbuf(stdout, NULL, _IOLBF, 0);

    parse_options(argc, argv);

    /* SIGTERM is for this thread only: the threads started below inherit the mask. Not so
     * SIGINT, which uart_pty_stop() sends its thread to break it out of select(); the
     * handler is installed before that thread starts, since SIGINT's default is to exit. */
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigemptyset(&quit_signals);
    sigaddset(&quit_signals, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &quit_signals, NULL);

    avr_global_logger_set(sim_logger);
    log_quiet = 1;
    avr = avr_make_mcu_by_name(opt.mcu);
    log_quiet = 0;
    if (!avr)
        usage_error("--mcu: simavr does not know '%s'", opt.mcu);
    avr_init(avr);
    load_firmware();
    avr->sleep = no_sleep;
    no_level_poll();
    raw_run = avr->run;
    core_reset = avr->reset;
    avr->reset = reset_hook;
    tick_cycles = avr->frequency / TICK_HZ;
    if (opt.stop_after > 0)
        stop_cycle = (avr_cycle_count_t)(opt.stop_after * avr->frequency + 0.5);

    attach_parts();
    uart_start();
    fprintf(out, "pty %s\n", pty.pty.slavename);

    sigaddset(&quit_signals, SIGINT);
    pthread_sigmask(SIG_BLOCK, &quit_signals, NULL);
    if (pthread_create(&reader, NULL, stdin_thread, NULL) != 0) {
        sim_error("cannot start the stdin thread");
        return 1;
    }
    pthread_detach(reader);
    pthread_sigmask(SIG_UNBLOCK, &quit_signals, NULL);
    /* Sleeps of a few hundred microseconds want to end on time, not 50 us late. */
    prctl(PR_SET_TIMERSLACK, 1000UL, 0, 0, 0);

    mono0 = clock_ns(CLOCK_MONOTONIC);
    sim_emit(avr->cycle, "ready", NULL);
    start_timers();

    while (!stop) {
        int state = avr_run(avr);
        if (unlikely(avr->pc == 0))
            pc_at_zero();
        if (unlikely(state != cpu_Running && state != cpu_Sleeping)) {
            sim_error("firmware stopped: simavr state %d at pc 0x%04x%s", state,
                      (unsigned)avr->pc,
                      state == cpu_Done ? " (sleeping with interrupts off)" : "");
            status = 1;
            break;
        }
    }
    print_stats();
    fflush(out);
    stop_uart();
    fflush(stdout);
    return status;
}
