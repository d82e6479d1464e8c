/*
 * balbot firmware-in-the-loop harness: the flashed image of the sketch runs on simavr's
 * ATmega32U4 (cycle-accurate core, timers, TWI, ADC, pin-change and external interrupts)
 * while balbot's Python side (balbot_cli/sim/fil/) integrates the robot.  This program is
 * the board around the chip; it owns no physics:
 *
 *   - an I2C slave at the IMU's address on the TWI bus: a 128-byte register file, the
 *     register pointer set by the first byte of a write and incremented by every data
 *     byte (IF_INC / the MPU-6050's auto-increment), every write logged for the Python
 *     side's chip model; a data-register update arriving during a read transaction is
 *     applied at its STOP (block data update);
 *   - the quadrature encoders of the Balboa 32U4 (left XOR on PB4 / PCINT4 and B on PE2,
 *     right XOR on PE6 / INT6 and B on PF0): the Python side gives the count each wheel
 *     must reach by the end of the next run, the edges are spread evenly over the run;
 *     the phase sequence is the table `QUAD` below (index up = the wheel turning forward,
 *     which is what Pololu's Balboa32U4Encoders counts up: see the Python side);
 *   - the motor driver inputs: once per PWM period (2 ICR1 cycles of Timer1 in mode 8,
 *     when OCR1A/B are taken from their double buffer) the compare values, ICR1, the
 *     Timer1 set-up and the direction pins are sampled and the signed duty fraction of
 *     each channel is averaged over the run;
 *   - the battery divider's ADC input (millivolts on an ADC channel);
 *   - USART1's transmitted bytes (telemetry), the TIMER3_COMPA interrupt instants (the
 *     sketch's tick), and RAM bytes the Python side asks to watch.
 *
 * Protocol: binary, little-endian, on two file descriptors given on the command line
 * (commands in, replies out; stdout and stderr stay free for simavr's own messages).
 *   'R' u8 reg, u8 n, n bytes       IMU registers (deferred to STOP during a read)
 *   'A' u8 channel, u16 mV          ADC input
 *   'U' u16 n, n bytes              bytes into USART1's receiver (simavr paces them)
 *   'N' u8 present                  0: the IMU stops answering its address, 1: it answers
 *   'I' u8 port, u8 bit, u8 level   drive an input pin (port 'B', 'E' or 'F'; a button)
 *   'E' i32 left, i32 right         encoder counts to reach by the end of the next run
 *   'P' u8 n, n x u16 address       RAM bytes reported after every run
 *   'G' u64 cycle                   run until that cycle; reply:
 *       u64 cycle, u8 cpu state, u32 resets, f64 duty right (OC1A), f64 duty left (OC1B),
 *       u16 OCR1A, u16 OCR1B, u16 ICR1, u8 PORTB, u8 DDRB,
 *       u32 ticks, u64 last tick cycle, u32 n + n bytes (UART), u32 n + n x (u8 reg,
 *       u8 value, u64 cycle) (IMU writes), u32 n + n x u8 (watched RAM), u32 TWI transfers,
 *       u64 cycles the bus was busy with the IMU (START to STOP) since start
 *   'Q'                             quit
 * Build: cc -O2 harness.c -lsimavr -o harness (Debian: libsimavr-dev).
 */
#include <simavr/sim_avr.h>
#include <simavr/sim_core.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_io.h>
#include <simavr/sim_irq.h>
#include <simavr/sim_interrupts.h>
#include <simavr/avr_adc.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_twi.h>
#include <simavr/avr_uart.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* ATmega32U4 data-space addresses (datasheet register summary) */
#define R_PORTB 0x25
#define R_DDRB 0x24
#define R_TCCR1A 0x80
#define R_TCCR1B 0x81
#define R_ICR1L 0x86
#define R_OCR1AL 0x88
#define R_OCR1BL 0x8A
#define TIMER3_COMPA_VECTOR 32

static avr_t *avr;
static int fd_in, fd_out;

/* ------------------------------------------------------------------ protocol I/O */
static void die(const char *what)
{
    fprintf(stderr, "balbot-fil-harness: %s\n", what);
    exit(3);
}

static void get(void *p, size_t n)
{
    uint8_t *b = p;
    while (n) {
        ssize_t r = read(fd_in, b, n);
        if (r <= 0) {
            exit(0); /* the Python side went away */
        }
        b += r;
        n -= (size_t)r;
    }
}

static uint8_t outbuf[1 << 16];
static size_t outlen;

static void put(const void *p, size_t n)
{
    if (outlen + n > sizeof outbuf) {
        die("reply too long");
    }
    memcpy(outbuf + outlen, p, n);
    outlen += n;
}

static void flush_out(void)
{
    size_t off = 0;
    while (off < outlen) {
        ssize_t w = write(fd_out, outbuf + off, outlen - off);
        if (w <= 0) {
            exit(0);
        }
        off += (size_t)w;
    }
    outlen = 0;
}

static void put_u8(uint8_t v) { put(&v, 1); }
static void put_u16(uint16_t v) { put(&v, 2); }
static void put_u32(uint32_t v) { put(&v, 4); }
static void put_u64(uint64_t v) { put(&v, 8); }
static void put_f64(double v) { put(&v, 8); }

/* simavr's messages to stderr (its default logger writes some to stdout) */
static void logger(avr_t *a, const int level, const char *format, va_list ap)
{
    (void)a;
    if (level <= LOG_ERROR) {
        vfprintf(stderr, format, ap);
    }
}

/* ------------------------------------------------------------------ IMU on the TWI bus */
static avr_irq_t *twi_in;
static uint8_t imu_addr = 0x6B;
static uint8_t regs[128];
static uint8_t pending[128], pending_mask[128];
static int pending_any;
static uint8_t selected, reading, first_byte, ptr;
static uint8_t imu_present = 1; /* 0: the chip does not answer its address (unplugged) */
static uint32_t twi_transfers;
static uint64_t twi_busy, twi_since; /* cycles from a START for the IMU to its STOP */
static uint8_t twi_open;
#define MAX_WRITES 256
static struct { uint8_t reg, value; uint64_t cycle; } writes[MAX_WRITES];
static uint32_t n_writes;

static void apply_pending(void)
{
    int i;
    if (!pending_any) {
        return;
    }
    for (i = 0; i < 128; ++i) {
        if (pending_mask[i]) {
            regs[i] = pending[i];
            pending_mask[i] = 0;
        }
    }
    pending_any = 0;
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    avr_twi_msg_irq_t m;
    (void)irq;
    (void)param;
    m.u.v = value;
    if (m.u.twi.msg & TWI_COND_STOP) {
        if (selected) {
            twi_transfers++;
        }
        if (twi_open) {
            twi_busy += avr->cycle - twi_since;
            twi_open = 0;
        }
        selected = 0;
        reading = 0;
        apply_pending();
    }
    if (m.u.twi.msg & TWI_COND_START) {
        /* the address byte: 7-bit address and R/W */
        selected = (uint8_t)(imu_present && (m.u.twi.addr >> 1) == imu_addr);
        reading = (uint8_t)(m.u.twi.addr & 1u);
        first_byte = 1;
        if (selected && !twi_open) { /* a repeated START continues the transaction */
            twi_open = 1;
            twi_since = avr->cycle;
        }
        if (selected) {
            avr_raise_irq(twi_in, avr_twi_irq_msg(TWI_COND_ACK, m.u.twi.addr, 1));
        }
        return;
    }
    if (!selected) {
        return;
    }
    if (m.u.twi.msg & TWI_COND_WRITE) {
        avr_raise_irq(twi_in, avr_twi_irq_msg(TWI_COND_ACK, m.u.twi.addr, 1));
        if (first_byte) {
            ptr = (uint8_t)(m.u.twi.data & 0x7Fu);
            first_byte = 0;
        } else {
            regs[ptr] = m.u.twi.data;
            if (n_writes < MAX_WRITES) {
                writes[n_writes].reg = ptr;
                writes[n_writes].value = m.u.twi.data;
                writes[n_writes].cycle = avr->cycle;
                n_writes++;
            }
            ptr = (uint8_t)((ptr + 1u) & 0x7Fu);
        }
    }
    if (m.u.twi.msg & TWI_COND_READ) {
        const uint8_t v = regs[ptr];
        ptr = (uint8_t)((ptr + 1u) & 0x7Fu);
        avr_raise_irq(twi_in, avr_twi_irq_msg(TWI_COND_READ, m.u.twi.addr, v));
    }
}

/* ------------------------------------------------------------------ encoders */
/* (A, B) for phase index 0..3; XOR = A ^ B is what the board wires to PB4 / PE6 */
static const uint8_t QUAD[4][2] = {{0, 0}, {0, 1}, {1, 1}, {1, 0}};
/* an encoder output drives its pin: simavr's "external" level of the port, which its
   ioport uses instead of the internal pull-up when the firmware writes PORTx (else every
   PORTB write, e.g. a direction pin, would pull the channel back to 1) */
static uint8_t ext_mask[3], ext_value[3]; /* ports B, E, F */
static void drive(avr_irq_t *irq, int port, uint8_t bit, uint8_t level)
{
    static const char names[3] = {'B', 'E', 'F'};
    avr_ioport_external_t e;
    ext_mask[port] = (uint8_t)(ext_mask[port] | (1u << bit));
    ext_value[port] = (uint8_t)((ext_value[port] & ~(1u << bit)) | ((level & 1u) << bit));
    e.name = (unsigned long)names[port];
    e.mask = ext_mask[port];
    e.value = ext_value[port];
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(names[port]), &e);
    avr_raise_irq(irq, level);
}

typedef struct {
    avr_irq_t *xor_pin, *b_pin;
    int xor_port, b_port;
    uint8_t xor_bit, b_bit;
    int32_t count, target;
    uint8_t phase;
    avr_cycle_count_t spacing;
} wheel_t;
static wheel_t wheels[2]; /* 0 left, 1 right */

static void drive_pins(wheel_t *w)
{
    const uint8_t a = QUAD[w->phase][0], b = QUAD[w->phase][1];
    drive(w->b_pin, w->b_port, w->b_bit, b);
    drive(w->xor_pin, w->xor_port, w->xor_bit, (uint8_t)(a ^ b));
}

static avr_cycle_count_t edge_timer(avr_t *a, avr_cycle_count_t when, void *param)
{
    wheel_t *w = param;
    (void)a;
    if (w->count == w->target) {
        return 0;
    }
    if (w->target > w->count) {
        w->phase = (uint8_t)((w->phase + 1u) & 3u);
        w->count++;
    } else {
        w->phase = (uint8_t)((w->phase + 3u) & 3u);
        w->count--;
    }
    drive_pins(w);
    return w->count == w->target ? 0 : when + w->spacing;
}

/* ------------------------------------------------------------------ PWM sampling */
static double duty_sum[2];
static avr_cycle_count_t duty_cycles;

static uint16_t reg16(uint16_t lo)
{
    return (uint16_t)(avr->data[lo] | (avr->data[lo + 1] << 8));
}

static double channel_duty(uint16_t ocr, uint16_t top, int com_on, int driven, int reverse)
{
    double d;
    if (!com_on || !driven || top == 0) {
        return 0.0;
    }
    d = ocr >= top ? 1.0 : (double)ocr / (double)top;
    return reverse ? -d : d;
}

static avr_cycle_count_t pwm_timer(avr_t *a, avr_cycle_count_t when, void *param)
{
    const uint16_t top = reg16(R_ICR1L);
    const uint8_t tccr1a = a->data[R_TCCR1A], tccr1b = a->data[R_TCCR1B];
    const uint8_t portb = a->data[R_PORTB], ddrb = a->data[R_DDRB];
    const int running = (tccr1b & 7u) != 0;
    const avr_cycle_count_t period = top ? 2u * (avr_cycle_count_t)top : 512u;
    (void)param;
    /* right: OC1A on PB5 (pin 9), direction PB1 (pin 15); left: OC1B on PB6 (pin 10),
       direction PB2 (pin 16); direction HIGH = reverse (Pololu's Balboa32U4Motors) */
    duty_sum[0] += (double)period * channel_duty(
        reg16(R_OCR1AL), top, running && (tccr1a & 0x80u), (ddrb >> 5) & 1u,
        ((ddrb >> 1) & 1u) && ((portb >> 1) & 1u));
    duty_sum[1] += (double)period * channel_duty(
        reg16(R_OCR1BL), top, running && (tccr1a & 0x20u), (ddrb >> 6) & 1u,
        ((ddrb >> 2) & 1u) && ((portb >> 2) & 1u));
    duty_cycles += period;
    return when + period;
}

/* ------------------------------------------------------------------ UART, tick, resets */
static uint8_t uart[1 << 14];
static uint32_t n_uart;

static void uart_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (n_uart < sizeof uart) {
        uart[n_uart++] = (uint8_t)value;
    }
}

static uint32_t ticks;
static uint64_t last_tick;

static void tick_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (value) {
        ticks++;
        last_tick = avr->cycle;
    }
}

/* a reset (watchdog, or the core's own) clears simavr's cycle timers: count it and re-arm
   the board's timers from the core's reset hook */
static void (*core_reset)(struct avr_t *a);
static uint32_t resets;
static void arm_timers(uint64_t until);

static void reset_hook(struct avr_t *a)
{
    resets++;
    if (core_reset) {
        core_reset(a);
    }
    arm_timers(0);
}

static uint16_t watch[64];
static uint8_t n_watch;

/* the PWM sampler and the encoder edges of this run (until: its end; 0 after a reset: keep
   the spacing) */
static void arm_timers(uint64_t until)
{
    int i;
    avr_cycle_timer_cancel(avr, pwm_timer, NULL);
    avr_cycle_timer_register(avr, 1, pwm_timer, NULL);
    for (i = 0; i < 2; ++i) {
        wheel_t *w = &wheels[i];
        const int32_t n = w->target - w->count;
        const uint64_t edges = (uint64_t)(n < 0 ? -(int64_t)n : n);
        avr_cycle_timer_cancel(avr, edge_timer, w);
        if (edges) {
            if (until) {
                w->spacing = (until - avr->cycle) / edges;
                if (w->spacing < 1) {
                    w->spacing = 1;
                }
            }
            avr_cycle_timer_register(avr, w->spacing / 2 + 1, edge_timer, w);
        }
    }
}

/* ------------------------------------------------------------------ main */
static uint8_t *read_file(const char *path, uint32_t *size)
{
    FILE *f = fopen(path, "rb");
    uint8_t *buf;
    long n;
    if (!f) {
        die("cannot open the flash image");
    }
    fseek(f, 0, SEEK_END);
    n = ftell(f);
    fseek(f, 0, SEEK_SET);
    if (n <= 0 || n > 32768) {
        die("the flash image must be 1..32768 bytes");
    }
    buf = malloc((size_t)n);
    if (!buf || fread(buf, 1, (size_t)n, f) != (size_t)n) {
        die("cannot read the flash image");
    }
    fclose(f);
    *size = (uint32_t)n;
    return buf;
}

int main(int argc, char **argv)
{
    uint32_t size;
    uint8_t *flash;
    int i;
    if (argc != 5) {
        fprintf(stderr, "usage: %s FLASH.bin IMU_ADDR IN_FD OUT_FD\n", argv[0]);
        return 2;
    }
    flash = read_file(argv[1], &size);
    imu_addr = (uint8_t)strtol(argv[2], NULL, 0);
    fd_in = atoi(argv[3]);
    fd_out = atoi(argv[4]);
    avr_global_logger_set(logger);
    avr = avr_make_mcu_by_name("atmega32u4");
    if (!avr) {
        die("simavr has no atmega32u4");
    }
    avr_init(avr);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr_loadcode(avr, flash, size, 0);
    core_reset = avr->reset;
    avr->reset = reset_hook;
    avr->codeend = size;
    {
        uint32_t flags = 0;
        avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('1'), &flags);
        flags &= ~(uint32_t)AVR_UART_FLAG_STDIO;
        avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('1'), &flags);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUTPUT),
                            uart_hook, NULL);
    twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                            twi_hook, NULL);
    avr_irq_register_notify(avr_get_interrupt_irq(avr, TIMER3_COMPA_VECTOR)
                                + AVR_INT_IRQ_PENDING, tick_hook, NULL);
    wheels[0].xor_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 4);
    wheels[0].xor_port = 0;
    wheels[0].xor_bit = 4;
    wheels[0].b_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 2);
    wheels[0].b_port = 1;
    wheels[0].b_bit = 2;
    wheels[1].xor_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 6);
    wheels[1].xor_port = 1;
    wheels[1].xor_bit = 6;
    wheels[1].b_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('F'), 0);
    wheels[1].b_port = 2;
    wheels[1].b_bit = 0;
    for (i = 0; i < 2; ++i) {
        drive_pins(&wheels[i]);
    }
    for (;;) {
        uint8_t cmd;
        get(&cmd, 1);
        if (cmd == 'Q') {
            return 0;
        } else if (cmd == 'R') {
            uint8_t reg, n, b[128];
            get(&reg, 1);
            get(&n, 1);
            get(b, n);
            for (i = 0; i < n; ++i) {
                const uint8_t r = (uint8_t)((reg + i) & 0x7F);
                if (selected && reading) {
                    pending[r] = b[i];
                    pending_mask[r] = 1;
                    pending_any = 1;
                } else {
                    regs[r] = b[i];
                }
            }
        } else if (cmd == 'U') {
            uint16_t n;
            uint8_t b;
            avr_irq_t *rx = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
            get(&n, 2);
            while (n--) {
                get(&b, 1);
                avr_raise_irq(rx, b);
            }
        } else if (cmd == 'N') {
            get(&imu_present, 1);
        } else if (cmd == 'I') {
            /* an input pin driven from outside (a button): port letter, bit, level */
            uint8_t port, bit, level;
            int k;
            get(&port, 1);
            get(&bit, 1);
            get(&level, 1);
            k = port == 'B' ? 0 : port == 'E' ? 1 : port == 'F' ? 2 : -1;
            if (k < 0 || bit > 7) {
                die("'I' takes port B, E or F and a bit 0..7");
            }
            drive(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit), k, bit, level);
        } else if (cmd == 'A') {
            uint8_t ch;
            uint16_t mv;
            get(&ch, 1);
            get(&mv, 2);
            avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ch), mv);
        } else if (cmd == 'E') {
            int32_t t[2];
            get(t, 8);
            wheels[0].target = t[0];
            wheels[1].target = t[1];
        } else if (cmd == 'P') {
            get(&n_watch, 1);
            if (n_watch > 64) {
                die("at most 64 watched bytes");
            }
            get(watch, 2u * n_watch);
        } else if (cmd == 'G') {
            uint64_t until;
            int state = cpu_Running;
            get(&until, 8);
            if (until <= avr->cycle) {
                die("'G' needs a cycle after the current one");
            }
            duty_sum[0] = duty_sum[1] = 0.0;
            duty_cycles = 0;
            n_uart = 0;
            n_writes = 0;
            arm_timers(until);
            while (avr->cycle < until) {
                state = avr_run(avr);
                if (state == cpu_Done || state == cpu_Crashed) {
                    break;
                }
            }
            put_u64(avr->cycle);
            put_u8((uint8_t)state);
            put_u32(resets);
            put_f64(duty_cycles ? duty_sum[0] / (double)duty_cycles : 0.0);
            put_f64(duty_cycles ? duty_sum[1] / (double)duty_cycles : 0.0);
            put_u16(reg16(R_OCR1AL));
            put_u16(reg16(R_OCR1BL));
            put_u16(reg16(R_ICR1L));
            put_u8(avr->data[R_PORTB]);
            put_u8(avr->data[R_DDRB]);
            put_u32(ticks);
            put_u64(last_tick);
            put_u32(n_uart);
            put(uart, n_uart);
            put_u32(n_writes);
            for (i = 0; i < (int)n_writes; ++i) {
                put_u8(writes[i].reg);
                put_u8(writes[i].value);
                put_u64(writes[i].cycle);
            }
            put_u32(n_watch);
            for (i = 0; i < n_watch; ++i) {
                put_u8(avr->data[watch[i]]);
            }
            put_u32(twi_transfers);
            put_u64(twi_busy);
            flush_out(); /* a done or crashed chip: the Python side reads its state and stops */
        } else {
            die("unknown command");
        }
    }
}
