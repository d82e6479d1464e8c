/*
 * balbot_telemetry.h: the telemetry frames of the balbot firmware (`balbot log` decodes them).
 *
 * Part of the balbot firmware export; do not edit (the decoder, balbot_cli/firmware/
 * telemetry.py, reads exactly this layout).  C99 and C++, no Arduino dependency, no I/O:
 * a pure encoder that fills a byte buffer; the sketch sends it (Serial.write).
 *
 * Frame (every multi-byte field little-endian, packed byte by byte: the same bytes on any
 * compiler, endianness or struct padding):
 *   offset 0  BALBOT_TELEMETRY_SYNC0 (0xA5), BALBOT_TELEMETRY_SYNC1 (0x5A)
 *          2  type: BALBOT_TELEMETRY_SAMPLE (0x01) or BALBOT_TELEMETRY_INFO (0x02)
 *          3  payload length n [bytes]: 35 (sample) or 26 (info)
 *          4  payload, n bytes (below)
 *      4 + n  CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final xor;
 *             check value 0x29B1 for "123456789") over type, length and payload (bytes
 *             2 .. 3 + n), low byte first
 * A new layout gets a new type code, so an old decoder skips it instead of misreading it.
 *
 * Sample payload (35 bytes; frame BALBOT_TELEMETRY_SAMPLE_LEN = 41 bytes):
 *    0 u16 seq          sample counter, +1 per control step, wraps at 65536 (a gap in the
 *                       log is a frame the sketch did not send or the host lost)
 *    2 u8  life         the sketch's life-cycle state, BALBOT_LIFE_*
 *    3 u8  mode         the controller's BALBOT_MODE_*
 *    4 u8  fault        the controller's BALBOT_FAULT_* bits
 *    5 i32 enc_left     encoder counts as given to balbot_step (+ = forward)
 *    9 i32 enc_right
 *   13 i16 acc_raw[3]   raw accelerometer codes, SENSOR axes x, y, z
 *   19 i16 gyro_raw[3]  raw gyroscope codes, SENSOR axes x, y, z
 *   25 i16 duty_l       signed PWM codes applied, -PWM_MAX..PWM_MAX
 *   27 i16 duty_r
 *   29 u16 v_bus_mv     measured bus voltage [mV]; 0: not measured
 *   31 u16 overruns     late steps since reset (the sketch's counter)
 *   33 u16 cycles       CPU cycles of the step, saturated at 65535
 * Info payload (26 bytes; frame BALBOT_TELEMETRY_INFO_LEN = 32 bytes), sent at start and
 * then once a second, so that a log decodes to SI units without the design file:
 *    0 u32 ts_us        sample period [us] (BALBOT_TS_US)
 *    4 u16 pwm_max      full-scale duty code (BALBOT_PWM_MAX): u = duty / pwm_max v_bus
 *    6 f32 acc_lsb      accelerometer scale [m/s^2 per LSB] (IEEE-754 single)
 *   10 f32 gyro_lsb     gyroscope scale [rad/s per LSB]
 *   14 f32 rad_per_count  wheel angle per encoder count [rad]
 *                       (BALBOT_RAD_PER_COUNT_WHEEL = 2 pi / (CPR N), the gear ratio N
 *                       included; a float because N need not be an integer)
 *   18 u8  design_id[8] first 8 bytes of the design SHA-256 (balbot_telemetry_design_id)
 *
 * Bandwidth: 41 bytes a sample + 32 bytes a second = 8,232 bytes/s at 200 Hz (4,132 at
 * 100 Hz).  USB CDC (full speed, 64-byte bulk packets) carries far more; even a real
 * 115200-baud UART (11,520 bytes/s of 8N1) carries 200 Hz with 29 % to spare.
 *
 * Cost on the ATmega32U4 (avr-gcc -Os, simavr at 16 MHz): a sample frame about 1,140
 * cycles (71 us), an info frame about 900; the CRC is the byte-wise shift formulation
 * (8-bit operations only, no table), 27 cycles a byte.  Encode and send after the duties
 * are written: it adds to the CPU load, not to the sample-to-duty latency.
 */
#ifndef BALBOT_TELEMETRY_H
#define BALBOT_TELEMETRY_H

#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

#define BALBOT_TELEMETRY_SYNC0 0xA5u
#define BALBOT_TELEMETRY_SYNC1 0x5Au
#define BALBOT_TELEMETRY_SAMPLE 0x01u
#define BALBOT_TELEMETRY_INFO 0x02u
#define BALBOT_TELEMETRY_SAMPLE_PAYLOAD 35u
#define BALBOT_TELEMETRY_INFO_PAYLOAD 26u
#define BALBOT_TELEMETRY_OVERHEAD 6u /* sync 2, type 1, length 1, CRC 2 */
#define BALBOT_TELEMETRY_SAMPLE_LEN (BALBOT_TELEMETRY_SAMPLE_PAYLOAD + BALBOT_TELEMETRY_OVERHEAD)
#define BALBOT_TELEMETRY_INFO_LEN (BALBOT_TELEMETRY_INFO_PAYLOAD + BALBOT_TELEMETRY_OVERHEAD)
/* the largest frame [bytes]: the size of the sketch's buffer */
#define BALBOT_TELEMETRY_MAX BALBOT_TELEMETRY_SAMPLE_LEN

/* the sketch's life-cycle state (balbot_telemetry_t.life) */
#define BALBOT_LIFE_DISARMED 0u
#define BALBOT_LIFE_CALIBRATING 1u
#define BALBOT_LIFE_WAITING 2u      /* waiting to be held upright (controller arming) */
#define BALBOT_LIFE_BALANCING 3u
#define BALBOT_LIFE_FALLEN 4u
#define BALBOT_LIFE_LOW_BATTERY 5u
#define BALBOT_LIFE_IMU_FAULT 6u

/* One sample frame: what the robot measured and did at one control step. */
typedef struct {
    uint16_t seq;         /* sample counter, wraps */
    uint8_t life;         /* BALBOT_LIFE_* */
    uint8_t mode;         /* BALBOT_MODE_* of the controller output */
    uint8_t fault;        /* BALBOT_FAULT_* bits of the controller output */
    int32_t enc_left;     /* encoder counts, + = forward */
    int32_t enc_right;
    int16_t acc_raw[3];   /* raw IMU codes, SENSOR axes */
    int16_t gyro_raw[3];
    int16_t duty_l;       /* signed PWM codes */
    int16_t duty_r;
    uint16_t v_bus_mv;    /* [mV]; 0: not measured */
    uint16_t overruns;    /* late steps since reset */
    uint16_t cycles;      /* CPU cycles of the step, saturated at 65535 */
} balbot_telemetry_t;

/* One info frame: the scales that turn the sample frames into SI units. */
typedef struct {
    uint32_t ts_us;        /* sample period [us] */
    uint16_t pwm_max;      /* full-scale duty code */
    float acc_lsb;         /* [m/s^2 per LSB] */
    float gyro_lsb;        /* [rad/s per LSB] */
    float rad_per_count;   /* wheel angle per encoder count [rad], gear ratio included */
    uint8_t design_id[8];  /* first 8 bytes of the design SHA-256 */
} balbot_telemetry_info_t;

/* a float is 4 bytes of IEEE-754 single on every target balbot supports */
typedef char balbot_telemetry_float_is_32_bits[sizeof(float) == 4u ? 1 : -1];

/* CRC-16/CCITT-FALSE of one more byte: the byte-wise shift formulation of poly 0x1021
   (not reflected), 8-bit operations only.  crc = 0xFFFF before the first byte. */
static inline uint16_t balbot_telemetry_crc_update(uint16_t crc, uint8_t byte)
{
    uint8_t x = (uint8_t)((uint8_t)(crc >> 8) ^ byte);
    uint8_t hi, lo;
    x = (uint8_t)(x ^ (uint8_t)(x >> 4));
    /* (crc << 8) ^ (x << 12) ^ (x << 5) ^ x, byte by byte */
    hi = (uint8_t)((uint8_t)crc ^ (uint8_t)(x << 4) ^ (uint8_t)(x >> 3));
    lo = (uint8_t)((uint8_t)(x << 5) ^ x);
    return (uint16_t)(((uint16_t)hi << 8) | lo);
}

/* CRC-16/CCITT-FALSE of n bytes (init 0xFFFF): balbot_telemetry_crc_update on the two
   bytes of the CRC kept apart (27 cycles a byte on an AVR) */
static inline uint16_t balbot_telemetry_crc(const uint8_t *p, uint8_t n)
{
    uint8_t hi = 0xFFu, lo = 0xFFu;
    while (n--) {
        uint8_t x = (uint8_t)(hi ^ *p++);
        x = (uint8_t)(x ^ (uint8_t)(x >> 4));
        hi = (uint8_t)(lo ^ (uint8_t)(x << 4) ^ (uint8_t)(x >> 3));
        lo = (uint8_t)((uint8_t)(x << 5) ^ x);
    }
    return (uint16_t)(((uint16_t)hi << 8) | lo);
}

static inline uint8_t *balbot_telemetry_put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}

static inline uint8_t *balbot_telemetry_put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
    return p + 4;
}

static inline uint8_t *balbot_telemetry_putf(uint8_t *p, float v)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits); /* the float's bits, not a struct copy */
    return balbot_telemetry_put32(p, bits);
}

/* the CRC after a frame's header and payload (buf + 4, payload bytes); the frame length */
static inline uint8_t balbot_telemetry_frame(uint8_t *buf, uint8_t payload)
{
    const uint16_t crc = balbot_telemetry_crc(buf + 2, (uint8_t)(payload + 2u));
    (void)balbot_telemetry_put16(buf + 4 + payload, crc);
    return (uint8_t)(payload + BALBOT_TELEMETRY_OVERHEAD);
}

static inline uint8_t *balbot_telemetry_header(uint8_t *buf, uint8_t type, uint8_t payload)
{
    buf[0] = (uint8_t)BALBOT_TELEMETRY_SYNC0;
    buf[1] = (uint8_t)BALBOT_TELEMETRY_SYNC1;
    buf[2] = type;
    buf[3] = payload;
    return buf + 4;
}

/* Encode a sample frame into buf (at least BALBOT_TELEMETRY_SAMPLE_LEN bytes); returns
   its length, BALBOT_TELEMETRY_SAMPLE_LEN. */
static inline uint8_t balbot_telemetry_sample(uint8_t *buf, const balbot_telemetry_t *t)
{
    uint8_t *p = balbot_telemetry_header(buf, (uint8_t)BALBOT_TELEMETRY_SAMPLE,
                                         (uint8_t)BALBOT_TELEMETRY_SAMPLE_PAYLOAD);
    uint8_t i;
    p = balbot_telemetry_put16(p, t->seq);
    *p++ = t->life;
    *p++ = t->mode;
    *p++ = t->fault;
    p = balbot_telemetry_put32(p, (uint32_t)t->enc_left);
    p = balbot_telemetry_put32(p, (uint32_t)t->enc_right);
    for (i = 0; i < 3u; ++i) {
        p = balbot_telemetry_put16(p, (uint16_t)t->acc_raw[i]);
    }
    for (i = 0; i < 3u; ++i) {
        p = balbot_telemetry_put16(p, (uint16_t)t->gyro_raw[i]);
    }
    p = balbot_telemetry_put16(p, (uint16_t)t->duty_l);
    p = balbot_telemetry_put16(p, (uint16_t)t->duty_r);
    p = balbot_telemetry_put16(p, t->v_bus_mv);
    p = balbot_telemetry_put16(p, t->overruns);
    (void)balbot_telemetry_put16(p, t->cycles);
    return balbot_telemetry_frame(buf, (uint8_t)BALBOT_TELEMETRY_SAMPLE_PAYLOAD);
}

/* Encode an info frame into buf (at least BALBOT_TELEMETRY_INFO_LEN bytes); returns its
   length, BALBOT_TELEMETRY_INFO_LEN. */
static inline uint8_t balbot_telemetry_info(uint8_t *buf, const balbot_telemetry_info_t *info)
{
    uint8_t *p = balbot_telemetry_header(buf, (uint8_t)BALBOT_TELEMETRY_INFO,
                                         (uint8_t)BALBOT_TELEMETRY_INFO_PAYLOAD);
    uint8_t i;
    p = balbot_telemetry_put32(p, info->ts_us);
    p = balbot_telemetry_put16(p, info->pwm_max);
    p = balbot_telemetry_putf(p, info->acc_lsb);
    p = balbot_telemetry_putf(p, info->gyro_lsb);
    p = balbot_telemetry_putf(p, info->rad_per_count);
    for (i = 0; i < 8u; ++i) {
        *p++ = info->design_id[i];
    }
    return balbot_telemetry_frame(buf, (uint8_t)BALBOT_TELEMETRY_INFO_PAYLOAD);
}

static inline int8_t balbot_telemetry_hex(char c)
{
    if (c >= '0' && c <= '9') {
        return (int8_t)(c - '0');
    }
    if (c >= 'a' && c <= 'f') {
        return (int8_t)(c - 'a' + 10);
    }
    if (c >= 'A' && c <= 'F') {
        return (int8_t)(c - 'A' + 10);
    }
    return -1;
}

/* id = the first 8 bytes of a SHA-256 in hex (BALBOT_DESIGN_SHA256); returns 1, or 0 (id
   all zero) when sha256_hex does not start with 16 hex digits.  Once, at start-up. */
static inline uint8_t balbot_telemetry_design_id(uint8_t id[8], const char *sha256_hex)
{
    uint8_t i;
    for (i = 0; i < 8u; ++i) {
        const int8_t h = balbot_telemetry_hex(sha256_hex[0]);
        const int8_t l = h < 0 ? (int8_t)-1 : balbot_telemetry_hex(sha256_hex[1]);
        if (l < 0) {
            memset(id, 0, 8u);
            return 0;
        }
        id[i] = (uint8_t)(((uint8_t)h << 4) | (uint8_t)l);
        sha256_hex += 2;
    }
    return 1;
}

#ifdef __cplusplus
}
#endif

#endif /* BALBOT_TELEMETRY_H */
