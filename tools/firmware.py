"""Build and run the exported firmware controller on the host, in simavr, and cross-compiled.

Used by tests/test_firmware.py and by `make firmware-bench` (``python tools/firmware.py
bench DIR``, DIR written by ``balbot export-controller``).  Nothing here is part of the
balbot package, except the Arduino sketch's build (``ARDUINO_AVR``, ``LEONARDO``,
``build_core``, ``build_arduino_sketch``): thin names for :mod:`balbot_cli.firmware.build`.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

from balbot_cli.firmware import build as ide

WARN = ["-std=c99", "-Werror", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion",
        "-Wshadow", "-pedantic"]
AVR = ["avr-gcc", "-mmcu=atmega32u4", "-Os", "-DF_CPU=16000000UL"]
ARM = ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard",
       "-mfpu=fpv4-sp-d16", "-O2"]
OUT_FIELDS = ("u_l", "u_r", "duty_l", "duty_r", "e_gamma", "theta", "gamma_dot", "theta_dot",
              "e_psi", "u_sum", "u_unsat", "u_delta", "x_I", "x_yaw", "v_lim", "saturated",
              "mode", "fault")
_INT = {"duty_l", "duty_r", "saturated", "mode", "fault"}

# one line in: el er a0 a1 a2 g0 g1 g2 v_bus x_cmd v_cmd psi_cmd yaw_rate_cmd arm
# one line out: the OUT_FIELDS; flushed per line, so a driver can close the loop
HOST_RUNNER = r"""
#include <stdio.h>
#include "balbot_controller.h"

int main(void)
{
    float theta0, a0, a1, a2, g0, g1, g2, vb, xc, vc, pc, yc;
    long el, er;
    int arm;
    balbot_state_t s;
    balbot_input_t in;
    balbot_output_t o;
    if (scanf("%f", &theta0) != 1) {
        return 2;
    }
    balbot_init(&s, theta0);
    while (scanf("%ld %ld %f %f %f %f %f %f %f %f %f %f %f %d", &el, &er, &a0, &a1, &a2,
                 &g0, &g1, &g2, &vb, &xc, &vc, &pc, &yc, &arm) == 14) {
        in.enc_left = (int32_t)el;
        in.enc_right = (int32_t)er;
        in.acc[0] = a0; in.acc[1] = a1; in.acc[2] = a2;
        in.gyro[0] = g0; in.gyro[1] = g1; in.gyro[2] = g2;
        in.v_bus = vb; in.x_cmd = xc; in.v_cmd = vc; in.psi_cmd = pc; in.yaw_rate_cmd = yc;
        in.arm = (uint8_t)arm;
        balbot_step(&s, &in, &o);
        printf("%.9g %.9g %ld %ld %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g"
               " %d %d %d\n", (double)o.u_l, (double)o.u_r, (long)o.duty_l, (long)o.duty_r,
               (double)o.e_gamma, (double)o.theta, (double)o.gamma_dot, (double)o.theta_dot,
               (double)o.e_psi, (double)o.u_sum, (double)o.u_unsat, (double)o.u_delta,
               (double)o.x_I, (double)o.x_yaw, (double)o.v_lim, (int)o.saturated,
               (int)o.mode, (int)o.fault);
        fflush(stdout);
    }
    return 0;
}
"""

#: UART output on the 32U4's USART1 (simavr prints it): shared by the AVR runners
_PUTCH = r"""
static void putch(char c)
{
    while (!(UCSR1A & (1 << UDRE1))) {
    }
    UDR1 = (uint8_t)c;
}
"""
_PUTDEC = r"""
static void putdec(uint32_t v)
{
    char b[12];
    uint8_t n = 0;
    do {
        b[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (n) {
        putch(b[--n]);
    }
}
"""

AVR_RUNNER = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <string.h>
#include "balbot_controller.h"
#include "vectors_avr.h"

@PUTCH@

static void puthex(uint32_t v)
{
    int8_t i;
    for (i = 28; i >= 0; i -= 4) {
        putch("0123456789abcdef"[(v >> i) & 15u]);
    }
    putch(' ');
}

static uint32_t fbits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

@PUTDEC@

static balbot_state_t s;
static balbot_input_t in;
static balbot_output_t o;

int main(void)
{
    uint16_t k, t0, dt, worst = 0;
    uint32_t sum = 0, armed = 0;
    UCSR1B = (1 << TXEN1);
    TCCR1A = 0;
    TCCR1B = 1; /* Timer1 at F_CPU: cycle counter */
    balbot_init(&s, VEC_THETA0);
    for (k = 0; k < VEC_N; ++k) {
        vec_sample_t smp;
        vec_cmd_t cmd;
        memcpy_P(&smp, &VEC_IN[k], sizeof smp);
        memcpy_P(&cmd, &VEC_CMD[smp.cmd], sizeof cmd);
        in.enc_left = smp.enc_left;
        in.enc_right = smp.enc_right;
        memcpy(in.acc, smp.acc, sizeof in.acc);
        memcpy(in.gyro, smp.gyro, sizeof in.gyro);
        in.v_bus = cmd.v_bus;
        in.x_cmd = cmd.x_cmd;
        in.v_cmd = cmd.v_cmd;
        in.psi_cmd = cmd.psi_cmd;
        in.yaw_rate_cmd = cmd.yaw_rate_cmd;
        in.arm = cmd.arm;
        t0 = TCNT1;
        balbot_step(&s, &in, &o);
        dt = (uint16_t)(TCNT1 - t0);
        if (o.mode == BALBOT_MODE_ARMED) {
            sum += dt;
            armed++;
            if (dt > worst) {
                worst = dt;
            }
        }
        puthex(fbits(o.u_l)); puthex(fbits(o.u_r)); puthex((uint32_t)o.duty_l);
        puthex((uint32_t)o.duty_r); puthex(fbits(o.e_gamma)); puthex(fbits(o.theta));
        puthex(fbits(o.gamma_dot)); puthex(fbits(o.theta_dot)); puthex(fbits(o.e_psi));
        puthex(fbits(o.u_sum)); puthex(fbits(o.u_unsat)); puthex(fbits(o.u_delta));
        puthex(fbits(o.x_I)); puthex(fbits(o.x_yaw)); puthex(fbits(o.v_lim));
        puthex(o.saturated); puthex(o.mode); puthex(o.fault);
        putch('\n');
    }
    putch('C'); putch(' '); putdec(armed ? sum / armed : 0); putch(' '); putdec(worst);
    putch(' '); putdec(armed); putch('\n');
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
""".replace("@PUTCH@\n", _PUTCH).replace("@PUTDEC@\n", _PUTDEC)


def have(*tools: str) -> bool:
    return all(shutil.which(t) for t in tools)


def run(cmd: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, **kw)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return done


def cross_compile(src: Path, tmp_path: Path, target: str, *, avr_flags: tuple = ()) -> None:
    """Compile an export's controller (the three files of ``src``, copied to ``tmp_path``)
    for ``target``: ``"avr"`` (warnings as errors, ``avr_flags`` added; and no mutable
    global: an empty bss), ``"arm"`` (Cortex-M4F), or ``"c++"`` (the header included from
    C++ by g++)."""
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((src / f).read_text())
    if target == "avr":
        run([*AVR, *WARN, *avr_flags, "-c", "balbot_controller.c", "-o", "c.o"], tmp_path)
        size = run(["avr-size", "c.o"], tmp_path).stdout
        assert int(size.splitlines()[1].split()[2]) == 0  # no mutable globals (bss)
    elif target == "arm":
        run([*ARM, *WARN, "-c", "balbot_controller.c", "-o", "c.o"], tmp_path)
    else:
        (tmp_path / "inc.cpp").write_text('#include "balbot_controller.h"\nint main() {'
                                          ' balbot_state_t s; balbot_init(&s, 0.0f); }\n')
        run(["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-c", "inc.cpp"], tmp_path)


def load_vectors(folder: Path) -> dict:
    return json.loads((folder / "test_vectors.json").read_text())


def _num(v) -> float:
    return float(v)  # "nan", "inf" parse as well


def input_line(smp: dict) -> str:
    i = smp["in"]
    vals = [str(i["enc_left"]), str(i["enc_right"]),
            *(format(_num(v), ".9g") for v in (*i["acc"], *i["gyro"])),
            *(format(_num(i[k]), ".9g") for k in ("v_bus", "x_cmd", "v_cmd", "psi_cmd",
                                                   "yaw_rate_cmd")),
            str(int(i["arm"]))]
    return " ".join(vals)


def parse_outputs(lines: list[str]) -> list[dict]:
    rows = []
    for line in lines:
        vals = line.split()
        rows.append({f: (int(v) if f in _INT else float(v))
                     for f, v in zip(OUT_FIELDS, vals, strict=True)})
    return rows


def build_host(folder: Path, extra: list[str] | None = None) -> Path:
    """Compile the controller (strict warnings) and the stdin/stdout runner with gcc."""
    (folder / "runner.c").write_text(HOST_RUNNER)
    run(["gcc", *WARN, "-O2", *(extra or []), "-c", "balbot_controller.c", "-o", "ctl.o"],
        folder)
    run(["gcc", "-std=c99", "-O2", "runner.c", "ctl.o", "-lm", "-o", "runner"], folder)
    return folder / "runner"


def replay_host(folder: Path, vectors: dict) -> list[dict]:
    exe = build_host(folder)
    text = format(vectors["theta0"], ".9g") + "\n" + "\n".join(
        input_line(s) for s in vectors["samples"]) + "\n"
    done = run([str(exe)], folder, input=text)
    return parse_outputs(done.stdout.splitlines())


class Driver:
    """The host runner as a process: one sample in, one output line out."""

    def __init__(self, exe: Path, theta0: float):
        self.p = subprocess.Popen([str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, bufsize=1)
        self.p.stdin.write(format(theta0, ".9g") + "\n")

    def step(self, el: int, er: int, acc, gyro, v_bus=0.0, x_cmd=0.0, v_cmd=0.0,
             psi_cmd=0.0, yaw_rate_cmd=0.0, arm=1) -> dict:
        vals = [str(int(el)), str(int(er)), *(format(float(v), ".9g") for v in (*acc, *gyro)),
                *(format(float(v), ".9g") for v in (v_bus, x_cmd, v_cmd, psi_cmd,
                                                     yaw_rate_cmd)), str(int(arm))]
        self.p.stdin.write(" ".join(vals) + "\n")
        self.p.stdin.flush()
        return parse_outputs([self.p.stdout.readline()])[0]

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait(timeout=30)


def _f32_literal(x: float) -> str:
    if x != x:
        return "__builtin_nanf(\"\")"
    if x in (float("inf"), float("-inf")):
        return "__builtin_inff()" if x > 0 else "-__builtin_inff()"
    return float(x).hex() + "f"  # a C99 hex literal: exact


def vectors_header(vectors: dict, n: int | None = None) -> str:
    """A C header with the inputs in flash (PROGMEM) for the AVR runner: per sample the
    encoders, accelerometer and gyro, and an index into a table of the distinct command
    tuples (commands change rarely: 33 bytes a sample instead of 57, so that more samples
    fit the 32U4's 32 KiB)."""
    samples = vectors["samples"][:n]
    rows, table, index = [], [], {}
    for smp in samples:
        i = smp["in"]
        fl = [_f32_literal(_num(v)) for v in (*i["acc"], *i["gyro"])]
        cmd = tuple([_f32_literal(_num(i[k])) for k in ("v_bus", "x_cmd", "v_cmd", "psi_cmd",
                                                         "yaw_rate_cmd")] + [f"{int(i['arm'])}u"])
        if cmd not in index:
            index[cmd] = len(table)
            table.append(cmd)
        rows.append(f"    {{{i['enc_left']}L, {i['enc_right']}L, {{{', '.join(fl[:3])}}},"
                    f" {{{', '.join(fl[3:])}}}, {index[cmd]}u}}")
    if len(table) > 255:
        raise ValueError(f"{len(table)} distinct command tuples: at most 255")
    return "\n".join([
        "#include <math.h>",
        f"#define VEC_N {len(samples)}u",
        f"#define VEC_THETA0 {_f32_literal(vectors['theta0'])}",
        "typedef struct { int32_t enc_left, enc_right; float acc[3], gyro[3]; uint8_t cmd; }"
        " vec_sample_t;",
        "typedef struct { float v_bus, x_cmd, v_cmd, psi_cmd, yaw_rate_cmd; uint8_t arm; }"
        " vec_cmd_t;",
        f"static const vec_cmd_t VEC_CMD[{len(table)}] PROGMEM = {{",
        ",\n".join(f"    {{{', '.join(c)}}}" for c in table),
        "};",
        "static const vec_sample_t VEC_IN[VEC_N] PROGMEM = {",
        ",\n".join(rows),
        "};",
        "",
    ])


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def replay_simavr(folder: Path, vectors: dict) -> tuple[list[dict], dict]:
    """Cross-compile for the ATmega32U4, replay the vectors in simavr; outputs and cycles."""
    (folder / "avr_runner.c").write_text(AVR_RUNNER)
    (folder / "vectors_avr.h").write_text(vectors_header(vectors))
    run([*AVR, "-std=gnu99", "-o", "avr_runner.elf", "avr_runner.c", "balbot_controller.c",
         "-lm"], folder)
    done = run(["simavr", "-m", "atmega32u4", "-f", "16000000", "avr_runner.elf"], folder,
               timeout=600)
    rows, cycles = [], {}
    for raw in (done.stdout + done.stderr).splitlines():
        line = _ANSI.sub("", raw).strip().rstrip(".").strip()
        if line.startswith("C "):
            avg, worst, armed = (int(v) for v in line.split()[1:4])
            cycles = {"mean": avg, "worst": worst, "armed_samples": armed}
            continue
        vals = line.split()
        if len(vals) != len(OUT_FIELDS) or not all(re.fullmatch(r"[0-9a-f]{8}", v)
                                                  for v in vals):
            continue
        row = {}
        for f, v in zip(OUT_FIELDS, vals, strict=True):
            u = int(v, 16)
            if f in _INT:
                row[f] = u - (1 << 32) if u >= 1 << 31 else u
            else:
                row[f] = struct.unpack("<f", struct.pack("<I", u))[0]
        rows.append(row)
    return rows, cycles


BENCH = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include "balbot_controller.h"

@SERIAL@

static balbot_state_t s;
static balbot_input_t in;
static balbot_output_t o;

int main(void)
{
    uint16_t k, t0, dt, worst = 0;
    uint32_t sum = 0, n = 0;
    UCSR1B = (1 << TXEN1);
    TCCR1A = 0;
    TCCR1B = 1;
    balbot_init(&s, 0.0f);
    in.arm = 1;
    for (k = 0; k < 400; ++k) {
        /* a robot balancing near upright with sensor noise and a measured bus voltage near
           its nominal (the Newton step runs); BENCH_STILL: in place, no command; else from
           k = 151 driving and turning with all four set-point ramps live at once (speed,
           yaw rate, position and heading commands stepped); BENCH_JOYSTICK: and every
           command changing at every sample (each is converted anew) */
#ifdef BENCH_JOYSTICK
        const float jitter = (float)((k >> 2) & 3u) * 0.001f; /* a new value at every look */
#else
        const float jitter = 0.0f;
#endif
        in.acc[BALBOT_IMU_BODY_X_AXIS] = BALBOT_IMU_BODY_X_SIGN * ((k & 1) ? -0.3f : 0.25f);
        in.acc[BALBOT_IMU_BODY_Y_AXIS] = 0.01f;
        in.acc[BALBOT_IMU_BODY_Z_AXIS] = BALBOT_IMU_BODY_Z_SIGN * (9.80f + (float)(k & 3) * 0.01f);
        in.gyro[BALBOT_IMU_BODY_X_AXIS] = 0.001f;
        in.gyro[BALBOT_IMU_BODY_Y_AXIS] = BALBOT_IMU_BODY_Y_SIGN * ((k & 1) ? 0.01f : -0.012f);
        in.gyro[BALBOT_IMU_BODY_Z_AXIS] = 0.002f;
        in.v_bus = BENCH_V_BUS * (1.0f + (float)(k & 3u) * 0.001f); /* ADC noise */
#ifdef BENCH_STILL
        in.enc_left = (int32_t)(k & 7u);
        in.enc_right = (int32_t)((k >> 1) & 7u);
#else
        in.enc_left = (int32_t)(k * 3u + (k & 7u));
        in.enc_right = (int32_t)(k * 3u + ((k >> 1) & 7u));
        in.v_cmd = k > 150 ? 0.2f + jitter : 0.0f;          /* ramp: 40 samples (within
                                                               the speed limits) */
        in.yaw_rate_cmd = k > 150 ? 1.0f + jitter : 0.0f;   /* 25 samples */
        in.x_cmd = k > 150 ? 0.5f + jitter : 0.0f;          /* 167 samples */
        in.psi_cmd = k > 150 ? 1.0f + jitter : 0.0f;        /* 50 samples */
#endif
        t0 = TCNT1;
        balbot_step(&s, &in, &o);
        dt = (uint16_t)(TCNT1 - t0);
        if (k >= 100 && o.mode == BALBOT_MODE_ARMED) {
            sum += dt;
            n++;
            if (dt > worst) {
                worst = dt;
            }
        }
    }
    putch('B'); putch(' '); putdec(n ? sum / n : 0); putch(' '); putdec(worst); putch(' ');
    putdec(n); putch('\n');
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
""".replace("@SERIAL@\n", _PUTCH + "\n" + _PUTDEC)


def nominal_v_bus(folder: Path) -> float:
    """The bus voltage a full duty applies, from the gains header: PWM_MAX / DUTY_PER_VOLT."""
    text = next(folder.glob("*_gains.h")).read_text()
    pwm = int(re.search(r"#define \w+_PWM_MAX (\d+)", text).group(1))
    dpv = float(re.search(r"static const float \w+_DUTY_PER_VOLT = ([-0-9.e+]+)f;",
                          text).group(1))
    return pwm / dpv


def bench(folder: Path, still: bool = False, joystick: bool = False) -> dict:
    """Cycles of balbot_step on an ATmega32U4 (avr-gcc -Os, simavr at 16 MHz), armed;
    ``still``: balancing in place (no commands), else driving and turning with every
    set-point ramp live; ``joystick``: and every command changing at every sample."""
    (folder / "bench.c").write_text(BENCH)
    v_bus = nominal_v_bus(folder)
    flags = ["-DBENCH_STILL"] if still else (["-DBENCH_JOYSTICK"] if joystick else [])
    run([*AVR, *flags, f"-DBENCH_V_BUS={v_bus!r}f",
         "-std=gnu99", "-o", "bench.elf", "bench.c", "balbot_controller.c", "-lm"], folder)
    done = run(["simavr", "-m", "atmega32u4", "-f", "16000000", "bench.elf"], folder,
               timeout=600)
    for raw in (done.stdout + done.stderr).splitlines():
        line = _ANSI.sub("", raw).strip().rstrip(".").strip()
        if line.startswith("B "):
            mean, worst, n = (int(v) for v in line.split()[1:4])
            return {"mean": mean, "worst": worst, "samples": n}
    raise RuntimeError(f"no result from simavr:\n{done.stdout}\n{done.stderr}")


# ----------------------------------------------------------------------- random campaign
#: the cycle budget of one armed step at 16 MHz (issue 25): the worst over the scripted
#: benches and the random campaign, each preset
BUDGET_CYCLES = 7500
#: the random campaign's seed (numpy default_rng): the same inputs on every run
CAMPAIGN_SEED = 25
#: samples per simavr run (the inputs live in the 32U4's 32 KiB of flash, 27 bytes each)
CAMPAIGN_SEGMENT = 640
#: the inputs' fixed-point scales (powers of two: every value is an exact float32):
#: acc 2^-10 m/s^2 (+-32 m/s^2), gyro 2^-12 rad/s (+-8 rad/s), v_bus 2^-10 V, v_cmd
#: 2^-12 m/s, x_cmd 2^-10 m, psi_cmd and yaw_rate_cmd 2^-11 rad, rad/s
_LSB = {"acc": 10, "gyro": 12, "v_bus": 10, "v_cmd": 12, "x_cmd": 10, "psi_cmd": 11,
        "yaw_rate_cmd": 11}


def _header_value(text: str, name: str) -> float:
    m = re.search(rf"static const float \w+_{name} = ([-0-9.e+]+)f;", text)
    if m:
        return float(m.group(1))
    m = re.search(rf"#define \w+_{name} (0x[0-9A-F]{{8}})UL", text)
    if m:
        return struct.unpack("<f", struct.pack("<I", int(m.group(1), 16)))[0]
    m = re.search(rf"#define \w+_{name} (-?[0-9.]+)[fuL]*\b", text)
    if not m:
        raise ValueError(f"no {name} in the gains header")
    return float(m.group(1))


def _quantize(x: float, bits: int, lo: int = -32767, hi: int = 32767) -> int:
    return int(min(max(round(x * (1 << bits)), lo), hi))


def random_campaign(folder: Path, n_armed: int, seed: int = CAMPAIGN_SEED) -> list[dict]:
    """Random plausible inputs of an armed robot for the robot exported in ``folder``, in
    segments (one simavr run each: ``{"theta0", "samples": [{"in": ...}], "raw": [...]}``,
    the same ``in`` dicts as the test vectors, ``raw`` their fixed-point record).

    Each segment arms (upright, still, noisy, for ``BALBOT_ARM_SAMPLES`` + 5 samples) and
    then moves: the tilt a random process (std 0.12 rad, within +-0.45 rad: below the fall
    limit, past the voltage limit on pushes: saturation, the anti-windup and the yaw
    headroom clip), the gyro its rate with bias and noise, the accelerometer gravity plus
    the forward acceleration, noise and rare bumps, the wheels driving and turning
    (encoder counts moving both ways), the bus voltage over the battery range (nominal
    +-1/6: the Balboa's [tolerance] battery 6.0-8.4 V, a 3-cell LiPo 9.9-12.6 V) with
    ADC noise, rare readings outside the window and rare 0 (not measured), and the four
    commands held, stepped or moved at every sample like a joystick, beyond their limits
    at times (clamped).  ``numpy.random.default_rng(seed)``: reproducible."""
    import numpy as np

    text = next(folder.glob("*_gains.h")).read_text()
    ts = _header_value(text, "TS")
    g = _header_value(text, "G")
    arm = int(_header_value(text, "ARM_SAMPLES"))
    k_enc = 0.5 / _header_value(text, "HALF_RAD_PER_COUNT")  # counts per rad
    r_w = _header_value(text, "WHEEL_RADIUS")
    half_track = _header_value(text, "WHEEL_DISTANCE") / (2.0 * r_w)
    v_nom = nominal_v_bus(folder)
    lim = {k: _header_value(text, f"{k.upper()}_CMD_MAX_BITS") for k in ("x", "v", "psi", "w")}
    axes = [(int(_header_value(text, f"IMU_BODY_{a}_AXIS")),
             _header_value(text, f"IMU_BODY_{a}_SIGN")) for a in "XYZ"]
    rng = np.random.default_rng(seed)
    warm = arm + 5
    per = CAMPAIGN_SEGMENT - warm
    if per < 1:
        raise ValueError(f"{arm} arming samples do not fit a segment of {CAMPAIGN_SEGMENT}")
    segments = []
    count = -(-n_armed // per)  # segments of equal length
    for si in range(count):
        n = n_armed // count + (1 if si < n_armed % count else 0)
        theta = theta_dot = 0.0
        gamma = float(rng.uniform(-50.0, 50.0))  # wheel angle [rad]: anywhere
        psi = float(rng.uniform(-3.0, 3.0))
        speed = yaw_rate = 0.0                    # wheel [rad/s], yaw [rad/s]
        battery = float(rng.uniform(5.0, 7.0)) / 6.0 * v_nom
        cmd = {"x_cmd": 0.0, "v_cmd": 0.0, "psi_cmd": 0.0, "yaw_rate_cmd": 0.0}
        style = dict.fromkeys(cmd, "hold")
        scale = {"x_cmd": lim["x"], "v_cmd": lim["v"], "psi_cmd": lim["psi"],
                 "yaw_rate_cmd": lim["w"]}
        samples, raw = [], []
        theta0 = 0.01
        for k in range(warm + n):
            moving = k >= warm
            if moving:
                # tilt: a damped random oscillation (0.3 s), pushes now and then
                acc_th = -theta / 0.03 - theta_dot / 0.15 + 40.0 * rng.standard_normal()
                if rng.random() < 0.01:
                    theta_dot += float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0))
                theta_dot += acc_th * ts
                theta += theta_dot * ts
                if abs(theta) > 0.45:
                    theta = math.copysign(0.45, theta)
                    theta_dot = -0.5 * theta_dot
                a_fwd = -speed * 0.5 * r_w + 0.5 * rng.standard_normal()
                speed += (a_fwd / r_w - 0.2 * speed) * ts + 0.3 * rng.standard_normal()
                yaw_rate += -0.5 * yaw_rate * ts + 0.2 * rng.standard_normal()
                yaw_rate = min(max(yaw_rate, -4.0), 4.0)
                gamma += speed * ts
                psi += yaw_rate * ts
            else:
                theta = theta0 + 0.002 * float(rng.standard_normal())
                theta_dot = 0.0
                a_fwd = 0.0
            bump = 2.0 if moving and rng.random() < 0.02 else 0.15
            f_b = (-g * math.sin(theta) + a_fwd * math.cos(theta) + bump * rng.standard_normal(),
                   bump * rng.standard_normal(),
                   g * math.cos(theta) + a_fwd * math.sin(theta) + bump * rng.standard_normal())
            w_b = (0.02 * rng.standard_normal(),
                   theta_dot + 0.01 + 0.005 * rng.standard_normal(),
                   yaw_rate + 0.02 * rng.standard_normal())
            acc, gyro = [0] * 3, [0] * 3
            for j, (i, s) in enumerate(axes):
                acc[i] = _quantize(s * f_b[j], _LSB["acc"])
                gyro[i] = _quantize(s * w_b[j], _LSB["gyro"])
            enc_l = math.floor(k_enc * (gamma - half_track * psi - theta))
            enc_r = math.floor(k_enc * (gamma + half_track * psi - theta))
            # the bus: the battery drifts, the ADC is noisy, rare glitches
            battery = min(max(battery + 0.002 * v_nom * rng.standard_normal(),
                              5.0 / 6.0 * v_nom), 7.0 / 6.0 * v_nom)
            vb = battery * (1.0 + 0.005 * rng.standard_normal())
            u = rng.random()
            if moving and u < 0.004:
                vb = 0.0                        # not measured
            elif moving and u < 0.01:
                vb = v_nom * float(rng.choice([0.4, 1.8]))  # outside the window
            if moving:
                for key in cmd:
                    if rng.random() < 0.01:
                        style[key] = str(rng.choice(["hold", "step", "joystick"]))
                    if style[key] == "step" and rng.random() < 0.05:
                        cmd[key] = float(rng.uniform(-1.2, 1.2)) * scale[key]
                    elif style[key] == "joystick":
                        cmd[key] = min(max(cmd[key] + 0.05 * scale[key] * rng.standard_normal(),
                                           -1.2 * scale[key]), 1.2 * scale[key])
            rec = {"enc_left": enc_l, "enc_right": enc_r, "acc": acc, "gyro": gyro,
                   "v_bus": _quantize(vb, _LSB["v_bus"], 0, 65535),
                   **{key: _quantize(v, _LSB[key]) for key, v in cmd.items()}, "arm": 1}
            raw.append(rec)
            samples.append({"in": {
                "enc_left": enc_l, "enc_right": enc_r,
                "acc": [a / (1 << _LSB["acc"]) for a in acc],
                "gyro": [w / (1 << _LSB["gyro"]) for w in gyro],
                **{key: rec[key] / (1 << _LSB[key]) for key in ("v_bus", *cmd)}, "arm": 1}})
        segments.append({"theta0": theta0, "samples": samples, "raw": raw})
    return segments


def campaign_header(segment: dict) -> str:
    """The C header of one segment for :data:`CAMPAIGN_RUNNER`: the fixed-point records in
    flash, the encoders as steps from the first counts."""
    raw = segment["raw"]
    rows, prev = [], (raw[0]["enc_left"], raw[0]["enc_right"])
    for r in raw:
        dl, dr = r["enc_left"] - prev[0], r["enc_right"] - prev[1]
        prev = (r["enc_left"], r["enc_right"])
        if max(abs(dl), abs(dr)) > 32767:
            raise ValueError("an encoder step does not fit int16")
        rows.append(f"    {{{dl}, {dr}, {{{', '.join(map(str, r['acc']))}}},"
                    f" {{{', '.join(map(str, r['gyro']))}}}, {r['v_bus']}u, {r['x_cmd']},"
                    f" {r['v_cmd']}, {r['psi_cmd']}, {r['yaw_rate_cmd']}, {r['arm']}u}}")
    return "\n".join([
        f"#define RND_N {len(raw)}u",
        f"#define RND_THETA0 {_f32_literal(segment['theta0'])}",
        f"#define RND_ENC_L0 {raw[0]['enc_left']}L",
        f"#define RND_ENC_R0 {raw[0]['enc_right']}L",
        *(f"#define RND_LSB_{k.upper()} {_f32_literal(2.0 ** -b)}" for k, b in _LSB.items()),
        "typedef struct { int16_t dl, dr, acc[3], gyro[3]; uint16_t v_bus;"
        " int16_t x_cmd, v_cmd, psi_cmd, yaw_rate_cmd; uint8_t arm; } rnd_t;",
        "static const rnd_t RND[RND_N] PROGMEM = {",
        ",\n".join(rows),
        "};",
        "",
    ])


CAMPAIGN_RUNNER = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <string.h>
#include "balbot_controller.h"
#include "campaign_avr.h"

@PUTCH@

static void puthex(uint32_t v)
{
    int8_t i;
    for (i = 28; i >= 0; i -= 4) {
        putch("0123456789abcdef"[(v >> i) & 15u]);
    }
    putch(' ');
}

static uint32_t fbits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

static balbot_state_t s;
static balbot_input_t in;
static balbot_output_t o;

int main(void)
{
    uint16_t k, t0, dt;
    uint8_t i;
    UCSR1B = (1 << TXEN1);
    TCCR1A = 0;
    TCCR1B = 1; /* Timer1 at F_CPU: cycle counter */
    balbot_init(&s, RND_THETA0);
    in.enc_left = RND_ENC_L0;
    in.enc_right = RND_ENC_R0;
    for (k = 0; k < RND_N; ++k) {
        rnd_t r;
        memcpy_P(&r, &RND[k], sizeof r);
        in.enc_left += r.dl;
        in.enc_right += r.dr;
        for (i = 0; i < 3; ++i) {
            in.acc[i] = (float)r.acc[i] * RND_LSB_ACC;
            in.gyro[i] = (float)r.gyro[i] * RND_LSB_GYRO;
        }
        in.v_bus = (float)r.v_bus * RND_LSB_V_BUS;
        in.x_cmd = (float)r.x_cmd * RND_LSB_X_CMD;
        in.v_cmd = (float)r.v_cmd * RND_LSB_V_CMD;
        in.psi_cmd = (float)r.psi_cmd * RND_LSB_PSI_CMD;
        in.yaw_rate_cmd = (float)r.yaw_rate_cmd * RND_LSB_YAW_RATE_CMD;
        in.arm = r.arm;
        t0 = TCNT1;
        balbot_step(&s, &in, &o);
        dt = (uint16_t)(TCNT1 - t0);
        puthex(dt);
#ifdef RND_OUTPUTS
        puthex(fbits(o.u_l)); puthex(fbits(o.u_r)); puthex((uint32_t)o.duty_l);
        puthex((uint32_t)o.duty_r); puthex(fbits(o.e_gamma)); puthex(fbits(o.theta));
        puthex(fbits(o.gamma_dot)); puthex(fbits(o.theta_dot)); puthex(fbits(o.e_psi));
        puthex(fbits(o.u_sum)); puthex(fbits(o.u_unsat)); puthex(fbits(o.u_delta));
        puthex(fbits(o.x_I)); puthex(fbits(o.x_yaw)); puthex(fbits(o.v_lim));
        puthex(o.saturated);
#endif
        puthex(o.mode); puthex(o.fault);
        putch('\n');
    }
    putch('E'); putch('\n');
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
""".replace("@PUTCH@\n", _PUTCH)


def run_campaign_segment(folder: Path, segment: dict, outputs: bool = False) -> list[dict]:
    """One segment in simavr: per sample ``{"cycles", "mode", "fault"}`` and, with
    ``outputs``, every output field (as :func:`replay_simavr`)."""
    (folder / "campaign.c").write_text(CAMPAIGN_RUNNER)
    (folder / "campaign_avr.h").write_text(campaign_header(segment))
    run([*AVR, *(["-DRND_OUTPUTS"] if outputs else []), "-std=gnu99", "-o", "campaign.elf",
         "campaign.c", "balbot_controller.c", "-lm"], folder)
    done = run(["simavr", "-m", "atmega32u4", "-f", "16000000", "campaign.elf"], folder,
               timeout=600)
    fields = ("cycles", *(OUT_FIELDS[:-2] if outputs else ()), "mode", "fault")
    rows, ended = [], False
    for raw in (done.stdout + done.stderr).splitlines():
        line = _ANSI.sub("", raw).strip().rstrip(".").strip()
        if line == "E":
            ended = True
            continue
        vals = line.split()
        if len(vals) != len(fields) or not all(re.fullmatch(r"[0-9a-f]{8}", v) for v in vals):
            continue
        row = {}
        for f, v in zip(fields, vals, strict=True):
            u = int(v, 16)
            if f == "cycles" or f in _INT:
                row[f] = u - (1 << 32) if u >= 1 << 31 else u
            else:
                row[f] = struct.unpack("<f", struct.pack("<I", u))[0]
        rows.append(row)
    if not ended or len(rows) != len(segment["samples"]):
        raise RuntimeError(f"simavr gave {len(rows)} of {len(segment['samples'])} samples:\n"
                           f"{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return rows


def campaign_cycles(folder: Path, n_armed: int = 1200, seed: int = CAMPAIGN_SEED) -> dict:
    """Cycles of the armed steps of :func:`random_campaign`: ``{"worst", "mean",
    "samples", "worst_at"}`` (``worst_at``: segment and sample of the worst step)."""
    armed, worst_at = [], (0, 0)
    for si, seg in enumerate(random_campaign(folder, n_armed, seed)):
        for k, row in enumerate(run_campaign_segment(folder, seg)):
            if row["mode"] == 2:  # BALBOT_MODE_ARMED
                if not armed or row["cycles"] > max(armed):
                    worst_at = (si, k)
                armed.append(row["cycles"])
    if not armed:
        raise RuntimeError("the random campaign never armed")
    return {"worst": max(armed), "mean": round(sum(armed) / len(armed)),
            "samples": len(armed), "worst_at": worst_at}


#: the Arduino build is the package's (balbot_cli.firmware.build, the IDE's recipe, LTO
#: included): the core's folder, the Leonardo's flags (a list), the 32U4's flash and RAM
ARDUINO_AVR = ide.ARDUINO_AVR
LEONARDO = list(ide.LEONARDO)
FLASH_32U4 = ide.FLASH_32U4
RAM_32U4 = ide.RAM_32U4


def build_core(build: Path, core: Path = ARDUINO_AVR) -> Path:
    """The Arduino core and Wire for the Leonardo as the IDE builds them: the archive
    ``core.a`` (:func:`balbot_cli.firmware.build.build_core`)."""
    return ide.build_core(build, core)


def build_arduino_sketch(lib: Path, build: Path, core_archive: Path,
                         core: Path = ARDUINO_AVR,
                         defines: tuple[str, ...] = ()) -> ide.Firmware:
    """``lib`` (an ``--layout arduino`` export) built as the Arduino IDE builds it for a
    Leonardo against ``core_archive`` (:func:`build_core`):
    :func:`balbot_cli.firmware.build.build_sketch` (ELF, HEX, image, flash and RAM bytes)."""
    return ide.build_sketch(lib, build, core_archive, core=core, defines=defines)


#: the share of the sample period one step may take at 16 MHz (the rest: the IMU read, the
#: encoder interrupts, USB); 1/8: 20,000 cycles at 10 ms, 10,000 at 5 ms
TARGET_FRACTION = 1 / 8
F_CPU = 16_000_000


def period_us(folder: Path) -> int:
    text = next(folder.glob("*_gains.h")).read_text()
    m = re.search(r"^#define \w+_TS_US (\d+)", text, flags=re.M)
    if not m:
        raise ValueError(f"{folder}: no *_TS_US in the gains header")
    return int(m.group(1))


def target_cycles(folder: Path) -> int:
    """Cycles one step may take for the robot exported in ``folder``: TARGET_FRACTION of its
    sample period at 16 MHz."""
    return int(period_us(folder) * (F_CPU // 1_000_000) * TARGET_FRACTION)


def robot_name(folder: Path) -> str:
    text = next(folder.glob("*_gains.h")).read_text()
    m = re.search(r"^ \* Robot: (.*)$", text, flags=re.M)
    return m.group(1) if m else folder.name


def main(argv: list[str]) -> int:
    """``bench DIR [DIR ...] [--random N] [--seed S]``: per exported robot the worst armed step
    of the scripted benches (:func:`bench`) and of the random campaign
    (:func:`campaign_cycles`, N armed steps, default 1,200), against :data:`BUDGET_CYCLES`
    (and 1/8 of the sample period); exit 1 when a step is above."""
    args = list(argv[2:])
    n_random, seed = 1200, CAMPAIGN_SEED
    for opt in ("--random", "--seed"):
        if opt in args:
            i = args.index(opt)
            value = int(args[i + 1])
            del args[i:i + 2]
            if opt == "--random":
                n_random = value
            else:
                seed = value
    if len(argv) < 3 or argv[1] != "bench" or not args or n_random < 1:
        print("usage: firmware.py bench DIR [DIR ...] [--random N] [--seed S]", file=sys.stderr)
        return 2
    over = False
    worst_all = 0
    lines = []
    for arg in args:
        folder = Path(arg)
        budget = min(BUDGET_CYCLES, target_cycles(folder))
        scripted = [("balancing in place", bench(folder, still=True)),
                    ("all four set-point ramps live", bench(folder)),
                    ("and every command changing at every sample",
                     bench(folder, joystick=True))]
        rnd = campaign_cycles(folder, n_random, seed)
        s_worst = max(r["worst"] for _, r in scripted)
        worst = max(s_worst, rnd["worst"])
        worst_all = max(worst_all, worst)
        verdict = "ok" if worst <= budget else "OVER"
        over = over or worst > budget
        lines.append(f"  {robot_name(folder)}: worst armed step {worst} <= {budget}: {verdict}"
                     f" ({worst / 16000:.3f} ms at 16 MHz)")
        lines.append(f"    scripted: worst {s_worst}")
        for mode, r in scripted:
            lines.append(f"      {mode}: worst {r['worst']}, mean {r['mean']} over"
                         f" {r['samples']} armed samples")
        lines.append(f"    random plausible inputs (seed {seed}): worst {rnd['worst']}, mean"
                     f" {rnd['mean']} over {rnd['samples']} armed samples (worst at segment"
                     f" {rnd['worst_at'][0]}, sample {rnd['worst_at'][1]})")
    print(f"cycles per armed step: {worst_all} (worst of every robot, scripted and random;"
          f" budget {BUDGET_CYCLES} cycles at 16 MHz; balbot_step alone: [timing]"
          " controller_cycles states the sketch's whole step, `balbot verify --engine simavr`"
          " measures it)")
    print("\n".join(lines))
    print("  (ATmega32U4, avr-gcc -Os, simavr at 16 MHz; Timer1 at F_CPU around balbot_step)")
    return 1 if over else 0

if __name__ == "__main__":
    sys.exit(main(sys.argv))
