"""Build and run the exported firmware controller on the host, in simavr, and cross-compiled.

Used by tests/test_firmware.py and by `make firmware-bench` (``python tools/firmware.py
bench DIR``, DIR written by ``balbot export-controller``).  Nothing here is part of the
balbot package.
"""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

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


#: Debian's arduino-core-avr (Arduino AVR core 1.8.7) and the Leonardo (ATmega32U4) build
ARDUINO_AVR = Path("/usr/share/arduino/hardware/arduino/avr")
LEONARDO = ["-mmcu=atmega32u4", "-DF_CPU=16000000L", "-DARDUINO=10807",
            "-DARDUINO_AVR_LEONARDO", "-DARDUINO_ARCH_AVR", "-DUSB_VID=0x2341",
            "-DUSB_PID=0x8036", '-DUSB_MANUFACTURER="Unknown"',
            '-DUSB_PRODUCT="Arduino Leonardo"']
#: the Arduino builder's flags (platform.txt of core 1.8.7), without LTO
_ARD_C = ["avr-gcc", "-c", "-Os", "-std=gnu11", "-ffunction-sections", "-fdata-sections"]
_ARD_CXX = ["avr-g++", "-c", "-Os", "-std=gnu++11", "-fpermissive", "-fno-exceptions",
            "-ffunction-sections", "-fdata-sections", "-fno-threadsafe-statics",
            "-Wno-error=narrowing"]
#: flash left by the Caterina bootloader (4 KiB of 32 KiB), RAM of the ATmega32U4
FLASH_32U4 = 28672
RAM_32U4 = 2560


def build_core(build: Path, core: Path = ARDUINO_AVR) -> list[Path]:
    """Compile the Arduino core and the Wire library for the Leonardo: object files."""
    inc = [f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
           f"-I{core / 'libraries' / 'Wire' / 'src'}"]
    sources = sorted((core / "cores" / "arduino").glob("*.c*")) + sorted(
        (core / "cores" / "arduino").glob("*.S")) + [
        core / "libraries" / "Wire" / "src" / "Wire.cpp",
        core / "libraries" / "Wire" / "src" / "utility" / "twi.c"]
    build.mkdir(parents=True, exist_ok=True)
    objs = []
    for i, src in enumerate(sources):
        obj = build / f"core{i}_{src.stem}.o"
        if src.suffix == ".c":
            cmd = [*_ARD_C, *LEONARDO, *inc]
        elif src.suffix == ".S":
            cmd = ["avr-gcc", "-c", "-x", "assembler-with-cpp", *LEONARDO, *inc]
        else:  # Debian's avr-gcc 5.4 gives C++ no DECIMAL_DIG (core 1.8.7 wants gcc 7)
            cmd = [*_ARD_CXX, *LEONARDO, "-DDECIMAL_DIG=__DECIMAL_DIG__", *inc]
        run([*cmd, str(src), "-o", str(obj)], build)
        objs.append(obj)
    return objs


def build_arduino_sketch(lib: Path, build: Path, core_objs: list[Path],
                         core: Path = ARDUINO_AVR) -> dict:
    """Build ``lib`` (an ``--layout arduino`` export) as the Arduino IDE does for a Leonardo:
    examples/Balance/Balance.ino turned into a .cpp with ``#include <Arduino.h>`` first, the
    library's src/ and the core, linked with --gc-sections.  ``{"flash": bytes, "ram": bytes}``
    from avr-size (flash = .text + .data, RAM = .data + .bss)."""
    inc = [f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
           f"-I{core / 'libraries' / 'Wire' / 'src'}", f"-I{lib / 'src'}"]
    build.mkdir(parents=True, exist_ok=True)
    ino = lib / "examples" / "Balance" / "Balance.ino"
    (build / "Balance.ino.cpp").write_text('#include <Arduino.h>\n#line 1 "Balance.ino"\n'
                                           + ino.read_text())
    objs = [build / "sketch.o"]
    run([*_ARD_CXX, *LEONARDO, "-Wall", "-Wextra", "-Werror", *inc, "Balance.ino.cpp", "-o",
         "sketch.o"], build)
    for src in sorted((lib / "src").glob("*.c")):
        obj = build / f"lib_{src.stem}.o"
        run([*_ARD_C, *LEONARDO, *WARN[1:], *inc, str(src), "-o", str(obj)], build)
        objs.append(obj)
    run(["avr-gcc", "-Os", "-Wl,--gc-sections", "-mmcu=atmega32u4", "-o", "Balance.elf",
         *map(str, objs), *map(str, core_objs), "-lm"], build)
    text, data, bss = (int(v) for v in run(["avr-size", "Balance.elf"], build)
                       .stdout.splitlines()[1].split()[:3])
    return {"flash": text + data, "ram": data + bss, "elf": build / "Balance.elf"}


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
    if len(argv) < 3 or argv[1] != "bench":
        print("usage: firmware.py bench DIR [DIR ...]", file=sys.stderr)
        return 2
    rows = []
    for arg in argv[2:]:
        folder = Path(arg)
        target = target_cycles(folder)
        rows.append((robot_name(folder), "balancing in place", bench(folder, still=True),
                     target))
        rows.append((robot_name(folder), "all four set-point ramps live", bench(folder),
                     target))
        rows.append((robot_name(folder), "and every command changing at every sample",
                     bench(folder, joystick=True), target))
    worst = max(r[2]["worst"] for r in rows)
    over = [r for r in rows if r[2]["worst"] > r[3]]
    print(f"cycles per step: {worst} (worst case of every robot and mode; target: 1/8 of each"
          " robot's sample period; put the worst into [timing] controller_cycles)")
    for name, mode, r, target in rows:
        verdict = "ok" if r["worst"] <= target else "OVER"
        print(f"  {name}, {mode}: worst {r['worst']}, mean {r['mean']} over {r['samples']}"
              f" armed samples ({r['worst'] / 16000:.3f} ms at 16 MHz) <= {target}:"
              f" {verdict}")
    print("  (ATmega32U4, avr-gcc -Os, simavr at 16 MHz; Timer1 at F_CPU around balbot_step;"
          " measured bus voltage near nominal)")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
