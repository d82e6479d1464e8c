"""The Arduino example (``--layout arduino``: examples/Balance/Balance.ino) on the ATmega32U4.

Built as the Arduino IDE builds it for a Leonardo (the core as an archive, core.a, so that
only the core's objects the sketch needs are linked), then checked where a firmware engineer
would look: the symbols and the tick ISR's assembly, the timers' registers as the running
firmware writes them and the tick period, both measured in simavr, and the sketch's
preprocessor checks.

The oracles are the ATmega32U4 datasheet's closed forms (CTC period (OCR3A + 1) N / F_CPU;
phase- and frequency-correct PWM period 2 N TOP / F_CPU), the gains header's BALBOT_RATE_HZ
and BALBOT_PWM_MAX, and Pololu's published 20 kHz for its Balboa32U4Motors (TOP 400 at
16 MHz).  The bug this guards against: the tick on Timer1 with the motors' analogWrite() on
pins 9/10 (OC1A/OC1B) rewriting OCR1A, so that the tick ran at 2 MHz / (duty + 1).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

from balbot_cli.cli.app import main  # noqa: E402
from balbot_cli.robot.params import load_params  # noqa: E402
from balbot_cli.robot.sensors import to_sensor  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BALBOA = ROOT / "params" / "balboa_32u4.toml"
PRESETS = pytest.mark.parametrize("params", [None, BALBOA], ids=["lab", "balboa"])
F_CPU = int(next(f for f in fw.LEONARDO if f.startswith("-DF_CPU="))[8:].rstrip("UL"))
#: ATmega32U4 I/O addresses (data space), datasheet register summary / avr/iom32u4.h
REG = {"TCCR1A": 0x80, "TCCR1B": 0x81, "ICR1L": 0x86, "ICR1H": 0x87, "OCR1AL": 0x88,
       "OCR1AH": 0x89, "OCR1BL": 0x8A, "OCR1BH": 0x8B, "TCCR3A": 0x90, "TCCR3B": 0x91,
       "OCR3AL": 0x98, "OCR3AH": 0x99}
TIMER3_COMPA = 32  # vector number (__vector_32); Timer1's COMPA is 17
#: clock select bits CS2:0 -> prescaler (timers 1 and 3)
PRESCALER = {1: 1, 2: 8, 3: 64, 4: 256, 5: 1024}


def _need() -> None:
    missing = [t for t in ("avr-gcc", "avr-g++", "avr-gcc-ar", "avr-objdump", "simavr")
               if not fw.have(t)]
    assert not missing, f"{', '.join(missing)} not installed: run `make test`"
    assert (fw.ARDUINO_AVR / "cores" / "arduino" / "Arduino.h").is_file(), (
        "the Arduino AVR core is not installed: run `make test` (it installs arduino-core-avr)")


def _export(folder: Path, params: Path | None) -> Path:
    args = [str(params)] if params else []
    assert main(["export-controller", *args, "-o", str(folder), "--layout", "arduino"]) == 0
    return folder


def _header_int(lib: Path, name: str) -> int:
    text = (lib / "src" / "balbot_gains.h").read_text()
    m = re.search(rf"#define BALBOT_{name} (\d+)[uUL]*\b", text)
    assert m, name
    return int(m.group(1))


@pytest.fixture(scope="module")
def core_a(tmp_path_factory) -> Path:
    """The Arduino AVR core 1.8.7 and Wire for the Leonardo as the IDE links them: core.a."""
    _need()
    build = tmp_path_factory.mktemp("core")
    objs = fw.build_core(build)
    fw.run(["avr-gcc-ar", "rcs", "core.a", *map(str, objs)], build)
    return build / "core.a"


@pytest.fixture(scope="module", params=[None, BALBOA], ids=["lab", "balboa"])
def built(request, tmp_path_factory, core_a) -> dict:
    tmp = tmp_path_factory.mktemp("ino")
    lib = _export(tmp / "lib", request.param)
    size = fw.build_arduino_sketch(lib, tmp / "build", [core_a])
    return {**size, "lib": lib, "build": tmp / "build"}


def test_library_layout_and_sketch_text(built):
    lib = built["lib"]
    props = (lib / "library.properties").read_text()
    assert "name=balbot_controller" in props and "architectures=*" in props
    ino = (lib / "examples" / "Balance" / "Balance.ino").read_text()
    assert "TIMER1_COMPA_vect" not in ino
    assert "Wire.setWireTimeout(3000UL, true)" in ino and "Wire.setClock(400000UL)" in ino
    assert "#define WATCHDOG_TIMEOUT WDTO_60MS" in ino and "wdt_reset()" in ino
    assert "ATOMIC_BLOCK" in ino and "Sign checklist" in ino
    # on the 32U4 the duties go to OCR1A/OCR1B; analogWrite() only for other boards
    u4 = ino[ino.index("#if defined(__AVR_ATmega32U4__)\nISR"):]
    u4 = u4[:u4.index("#else")]
    assert "analogWrite(" not in u4 and "OCR1A = duty_code(" in u4 and "ICR1 =" in u4


def test_sketch_builds_and_fits_the_32u4(built):
    """Linked against the real core: the controller, setup/loop, the Timer3 ISR, no
    analogWrite and no Timer1 interrupt; flash behind the Caterina bootloader, RAM with
    more than half left to the stack."""
    syms = fw.run(["avr-nm", str(built["elf"])], built["build"]).stdout
    assert re.search(r" T balbot_step\b", syms) and re.search(r" T main\b", syms)
    assert re.search(r" T setup\b", syms) and re.search(r" T __vector_32\b", syms)
    assert not re.search(r" T __vector_17\b", syms)  # TIMER1_COMPA: only the default
    assert "analogWrite" not in syms
    assert 4096 < built["flash"] <= fw.FLASH_32U4, built
    assert built["ram"] <= fw.RAM_32U4 // 2, built


def test_tick_isr_assembly_only_stores_the_flag(built):
    """__vector_32 (TIMER3_COMPA) as linked: no call; stores only to the two tick counters
    (``tick``, ``since_step``) and, for the stall cut-off, OCR1A/OCR1B."""
    syms = fw.run(["avr-nm", str(built["elf"])], built["build"]).stdout
    addrs = set()
    for name in ("tick", "since_step"):
        m = re.search(rf"^([0-9a-f]+) [bBdD] (?:_ZL\d+)?{name}$", syms, re.M)  # C++: static
        assert m, f"no `{name}` variable in the ELF"
        addrs.add(int(m.group(1), 16) & 0xFFFF)  # avr-nm adds 0x800000 to data addresses
    dis = fw.run(["avr-objdump", "-d", str(built["elf"])], built["build"]).stdout
    body = dis[dis.index("<__vector_32>:"):]
    body = body[:body.index("reti")]
    assert not re.search(r"\b(r?call|icall|eicall|ijmp|eijmp)\b", body), body
    start = int(re.search(r"^([0-9a-f]+) <__vector_32>:", dis, re.M).group(1), 16)
    ends = [int(a, 16) for a in re.findall(r"^\s*([0-9a-f]+):.*\breti\b", dis[dis.index(
        "<__vector_32>:"):], re.M)]
    for target in re.findall(r"\br?jmp\s+\.?[+-]?\d*\s*;\s*0x([0-9a-f]+)", body):
        assert start <= int(target, 16) <= ends[0], body  # a branch inside the ISR
    stores = re.findall(r"\bsts\s+0x([0-9A-Fa-f]+)", body)
    ocr1 = {REG["OCR1AL"], REG["OCR1AH"], REG["OCR1BL"], REG["OCR1BH"]}
    assert {int(s, 16) for s in stores} == addrs | ocr1, body


# ----------------------------------------------------------------------------- simavr
#: a test double of the Wire library: an LSM6DS33 reading upright, tilted slightly forward
#: (body x = -SIM_TILT_LSB), with one LSB of alternating noise (the controller rejects a
#: stuck sensor); after SIM_SAMPLES reads, cli + sleep ends the simulation
FAKE_WIRE_H = r"""
#pragma once
#include <stdint.h>
class FakeWire {
public:
    void begin(void);
    void setClock(uint32_t) {}
    void setWireTimeout(uint32_t, bool) {}
    void beginTransmission(uint8_t addr);
    uint8_t write(uint8_t b);
    uint8_t endTransmission(uint8_t stop = 1);
    uint8_t requestFrom(uint8_t addr, uint8_t n);
    int read(void);
};
extern FakeWire Wire;
"""
FAKE_WIRE_CPP = r"""
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include "Wire.h"
#include "balbot_gains.h"
FakeWire Wire;
static int16_t raw[6];
static uint8_t pos, reg, nwritten, whoami;
static uint16_t reads;
extern uint8_t reset_flags;
static void halt(void) { cli(); sleep_enable(); sleep_cpu(); }
static uint8_t booted __attribute__((section(".noinit"))); /* kept over a reset */
void FakeWire::begin(void)
{
    if (booted == 0xB7) {
        GPIOR1 = 0xA5; /* traced: the second boot */
        halt();
    }
}
void FakeWire::beginTransmission(uint8_t) { nwritten = 0; }
uint8_t FakeWire::write(uint8_t b)
{
    if (nwritten++ == 0) {
        reg = b;
    }
    return 1;
}
uint8_t FakeWire::endTransmission(uint8_t) { return 0; }
static int16_t sgn(float s, int16_t v) { return s > 0.0f ? v : (int16_t)-v; }
uint8_t FakeWire::requestFrom(uint8_t, uint8_t n)
{
    static uint16_t asked;
    if (n == 1 && reg == 0x0F) {
        if (++asked > SIM_SAMPLES) {
            halt(); /* the IMU never came up */
        }
        whoami = 1;
        return 1;
    }
    whoami = 0;
    ++reads;
    if (reads > SIM_SAMPLES) {
#if SIM_STALL
        booted = 0xB7;
        GPIOR1 = 0x5A; /* traced: the stall starts */
        for (;;) {
        }
#endif
        halt();
    }
    const int16_t e = (int16_t)(reads & 1u);
#ifdef SIM_RAW
    {
        /* a known reading in raw LSB (sensor axes), +1 LSB on odd reads; GPIOR2 marks
           each read; from read SIM_TURN_AT on, the right wheel count ramps (a turn) */
        extern volatile int32_t enc_right_count;
        raw[0] = (int16_t)(SIM_RAW0 + e);
        raw[1] = (int16_t)(SIM_RAW1 + e);
        raw[2] = (int16_t)(SIM_RAW2 + e);
        raw[3] = (int16_t)(SIM_RAW3 + e);
        raw[4] = (int16_t)(SIM_RAW4 + e);
        raw[5] = (int16_t)(SIM_RAW5 + e);
        GPIOR2 = (uint8_t)reads;
        if (reads >= SIM_TURN_AT) {
            enc_right_count = (int32_t)(reads - SIM_TURN_AT + 1) * SIM_TURN_STEP;
        }
        pos = 0;
        return n;
    }
#endif
    raw[BALBOT_IMU_BODY_X_AXIS] = sgn(BALBOT_IMU_BODY_X_SIGN, e);        /* gyro */
    raw[BALBOT_IMU_BODY_Y_AXIS] = sgn(BALBOT_IMU_BODY_Y_SIGN, (int16_t)-e);
    raw[BALBOT_IMU_BODY_Z_AXIS] = sgn(BALBOT_IMU_BODY_Z_SIGN, e);
    raw[3 + BALBOT_IMU_BODY_X_AXIS] = sgn(BALBOT_IMU_BODY_X_SIGN, (int16_t)(e - SIM_TILT_LSB));
    raw[3 + BALBOT_IMU_BODY_Y_AXIS] = sgn(BALBOT_IMU_BODY_Y_SIGN, e);
    raw[3 + BALBOT_IMU_BODY_Z_AXIS] = sgn(BALBOT_IMU_BODY_Z_SIGN, (int16_t)(8197 - e));
    pos = 0;
    return n;
}
int FakeWire::read(void)
{
    if (whoami) {
        whoami = 0;
        return SIM_WHOAMI;
    }
    if (pos >= 12) {
        return -1;
    }
    const uint16_t v = (uint16_t)raw[pos / 2];
    return (pos++ & 1u) ? (uint8_t)(v >> 8) : (uint8_t)v;
}
"""
#: simavr's .mmcu ELF section (simavr/sim/avr/avr_mcu_section.h, as read by sim_elf.c of
#: simavr 1.6): a VCD file with the TIMER3_COMPA interrupt's pending line (raised at the
#: compare match) and the values written to the timer registers
SIM_TRACE_C = r"""
#include <avr/io.h>
#include <stdint.h>
struct mmcu_string { uint8_t tag, len; char s[64]; } __attribute__((packed));
struct mmcu_trace { uint8_t tag, len, mask; void *what; char name[32]; } __attribute__((packed));
struct mmcu { struct mmcu_string file; struct mmcu_trace t[@N@]; } __attribute__((packed));
#define VCD_FILENAME 12
#define VCD_TRACE 14
#define VCD_IRQ 16
#define TR(tag, mask, what, name) { tag, sizeof(struct mmcu_trace) - 2, mask, (void *)(what), name }
const struct mmcu simavr_trace __attribute__((section(".mmcu"), used)) = {
    { VCD_FILENAME, sizeof(struct mmcu_string) - 2, "sim.vcd" },
    { TR(VCD_IRQ, @VECTOR@, 0, "tick_pending"),
@TRACES@ }
};
"""


def _sim_trace_c() -> str:
    regs = {**REG, "GPIOR1": 0x4A, "GPIOR2": 0x4B, "PORTB": 0x25}
    traces = ",\n".join(f'      TR(VCD_TRACE, 0xff, 0x{a:02x}, "{n}")' for n, a in regs.items())
    return (SIM_TRACE_C.replace("@N@", str(1 + len(regs))).replace("@VECTOR@", str(TIMER3_COMPA))
            .replace("@TRACES@", traces))


def _read_vcd(path: Path) -> tuple[list[int], dict[str, list[tuple[int, int]]]]:
    """Times [10 ns] of the tick's pending rises; per register, (time, value written)."""
    ids, rises, writes, now = {}, [], {n: [] for n in [*REG, "GPIOR1", "GPIOR2", "PORTB"]}, 0
    for line in path.read_text().splitlines():
        if m := re.match(r"\$var wire \d+ (\S+) (\S+) \$end", line):
            ids[m.group(1)] = m.group(2)
        elif line.startswith("#"):
            now = int(line[1:])
        elif m := re.fullmatch(r"([01x])(\S+)", line):
            if ids.get(m.group(2)) == "tick_pending" and m.group(1) == "1":
                rises.append(now)
        elif m := re.fullmatch(r"b([01]+) (\S+)", line):
            writes[ids[m.group(2)]].append((now, int(m.group(1), 2)))
    return rises, writes


def _simulate(lib: Path, build: Path, core_a: Path, samples: int = 200, stall: bool = False,
              sketch_flags: tuple = (), whoami: int = 0x69,
              wire_flags: tuple = ()) -> tuple[Path, str]:
    """The sketch, the library and the core (as in the IDE build), with the Wire test double
    and the trace section, run in simavr at 16 MHz: the VCD file and simavr's output."""
    build.mkdir(parents=True, exist_ok=True)
    fake = build / "fake"
    fake.mkdir(exist_ok=True)
    (fake / "Wire.h").write_text(FAKE_WIRE_H)
    (build / "fake_wire.cpp").write_text(FAKE_WIRE_CPP)
    (build / "sim_trace.c").write_text(_sim_trace_c())
    core = fw.ARDUINO_AVR
    inc = [f"-I{fake}", f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
           f"-I{lib / 'src'}"]
    ino = lib / "examples" / "Balance" / "Balance.ino"
    (build / "Balance.ino.cpp").write_text('#include <Arduino.h>\n#line 1 "Balance.ino"\n'
                                           + ino.read_text())
    fw.run([*fw._ARD_CXX, *fw.LEONARDO, "-Wall", "-Wextra", "-Werror", *sketch_flags, *inc,
            "Balance.ino.cpp", "-o", "sketch.o"], build)
    fw.run([*fw._ARD_CXX, *fw.LEONARDO, *inc, f"-DSIM_SAMPLES={samples}", "-DSIM_TILT_LSB=400",
            f"-DSIM_STALL={int(stall)}", f"-DSIM_WHOAMI={whoami}", *wire_flags,
            "fake_wire.cpp", "-o", "fake_wire.o"], build)
    fw.run(["avr-gcc", "-c", "-Os", "-mmcu=atmega32u4", "sim_trace.c", "-o", "sim_trace.o"],
           build)
    objs = ["sketch.o", "fake_wire.o", "sim_trace.o"]
    for src in sorted((lib / "src").glob("*.c")):
        fw.run([*fw._ARD_C, *fw.LEONARDO, *inc, str(src), "-o", f"lib_{src.stem}.o"], build)
        objs.append(f"lib_{src.stem}.o")
    # .mmcu out of the flash image: left after .text, it pushed .data's load address past
    # where simavr 1.6 loads .data (straight after .text), so every initialised variable (the
    # core's intFunc[], _initEndpoints, Serial_'s vtable, any static const table) read 0
    fw.run(["avr-gcc", "-Os", "-Wl,--gc-sections", "-Wl,--undefined=simavr_trace",
            "-Wl,--section-start=.mmcu=0x910000",
            "-mmcu=atmega32u4", "-o", "sim.elf", *objs,
            str(core_a), "-lm"], build)
    done = fw.run(["simavr", "-m", "atmega32u4", "-f", str(F_CPU), "sim.elf"], build,
                  timeout=300)
    return build / "sim.vcd", done.stdout + done.stderr


def _last(writes: dict, lo: str, hi: str | None = None) -> int:
    v = writes[lo][-1][1]
    return v | (writes[hi][-1][1] << 8) if hi else v


@PRESETS
def test_timers_and_tick_period_in_simavr(tmp_path, core_a, params):
    """The linked sketch running in simavr (the core's USB start-up, init(), setup(), loop()
    with a test double for the IMU): Timer3 in CTC with (OCR3A + 1) N = F_CPU / RATE_HZ,
    Timer1 in phase- and frequency-correct PWM with TOP = ICR1 = BALBOT_PWM_MAX, and the
    tick interrupt measured every F_CPU / RATE_HZ cycles while the controller, armed, writes
    non-zero duties to OCR1A/OCR1B."""
    lib = _export(tmp_path / "lib", params)
    rate, top = _header_int(lib, "RATE_HZ"), _header_int(lib, "PWM_MAX")
    rises, w = _read_vcd(_simulate(lib, tmp_path / "sim", core_a)[0])

    # Timer3: mode 4 (CTC, TOP = OCR3A): WGM33:32 = 01, WGM31:30 = 00; no output compare pin
    tccr3a, tccr3b = _last(w, "TCCR3A"), _last(w, "TCCR3B")
    assert tccr3a == 0 and (tccr3b >> 3) & 3 == 0b01, (tccr3a, tccr3b)
    n3, ocr3a = PRESCALER[tccr3b & 7], _last(w, "OCR3AL", "OCR3AH")
    assert (ocr3a + 1) * n3 == F_CPU // rate and F_CPU % rate == 0, (n3, ocr3a)

    # Timer1: WGM13:10 = 1000 (mode 8: phase and frequency correct, TOP = ICR1), COM1A/B = 10
    # (non-inverting), clk/1, TOP = the header's full-scale duty
    tccr1a, tccr1b = _last(w, "TCCR1A"), _last(w, "TCCR1B")
    wgm = ((tccr1b >> 3) & 3) << 2 | (tccr1a & 3)
    assert wgm == 8 and tccr1a >> 4 == 0b1010, (tccr1a, tccr1b)
    n1, icr1 = PRESCALER[tccr1b & 7], _last(w, "ICR1L", "ICR1H")
    assert n1 == 1 and icr1 == top
    f_pwm = F_CPU / (2 * n1 * icr1)  # datasheet: f = f_clk / (2 N TOP)
    if params == BALBOA:
        assert top == 400
        assert_close(f_pwm, 20e3, rtol=0, atol=1e-9, what="Balboa PWM [Hz] (Pololu: 20 kHz)")
    assert f_pwm >= 20e3

    # the duties the firmware wrote: within TOP, and non-zero once armed
    def duties(lo: str, hi: str) -> list[tuple[int, int]]:
        # avr-gcc writes a 16-bit register high byte first, then the low byte
        events = sorted([(t, 0, v) for t, v in w[hi]] + [(t, 1, v) for t, v in w[lo]])
        out, h = [], 0
        for t, is_low, v in events:
            if is_low:
                out.append((t, v | h << 8))
            else:
                h = v
        return out

    ocr = duties("OCR1AL", "OCR1AH") + duties("OCR1BL", "OCR1BH")
    assert max(v for _, v in ocr) <= top
    t_on = min(t for t, v in ocr if v > 0)  # the first non-zero duty

    # the tick: pending rises [10 ns] after the timer was set up, in CPU cycles
    t_setup = w["TCCR3B"][-1][0]
    cyc = np.array([t for t in rises if t > t_setup]) * 10e-9 * F_CPU
    period = np.diff(cyc)
    on = period[cyc[1:] > t_on * 10e-9 * F_CPU]
    assert len(on) >= 50, len(on)  # >= 0.5 s of ticks with the motors driven
    assert_close(np.mean(period), F_CPU / rate, rtol=0, atol=1.0,
                 what="mean tick period [cycles]")
    # each one within an AVR instruction (simavr runs its timers between instructions)
    assert_close(on, F_CPU / rate, rtol=0, atol=4.0, what="tick periods, motors on [cycles]")
    nonzero = [v for t, v in ocr if t > t_on]
    assert sum(v > 0 for v in nonzero) >= len(nonzero) // 2, nonzero[:20]


# ----------------------------------------------------------------------------- #error
def _syntax(lib: Path, tmp: Path, **header: str) -> subprocess.CompletedProcess:
    """Compile the sketch (syntax only) for the Leonardo against a gains header with the
    macros in ``header`` redefined; -Werror, so a #warning fails too."""
    src = tmp / "src"
    src.mkdir(parents=True, exist_ok=True)
    for f in (lib / "src").iterdir():
        text = f.read_text()
        for name, value in header.items():
            text, n = re.subn(rf"(#define BALBOT_{name}) \S+", rf"\1 {value}", text)
            assert n or f.name != "balbot_gains.h", name
        (src / f.name).write_text(text)
    core = fw.ARDUINO_AVR
    (tmp / "s.cpp").write_text("#include <Arduino.h>\n"
                               + (lib / "examples" / "Balance" / "Balance.ino").read_text())
    return subprocess.run(
        ["avr-g++", "-fsyntax-only", "-Os", "-std=gnu++11", *fw.LEONARDO, "-Wall", "-Werror",
         f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
         f"-I{core / 'libraries' / 'Wire' / 'src'}", f"-I{src}", "s.cpp"],
        cwd=tmp, capture_output=True, text=True)


def test_preprocessor_checks_of_the_sketch(tmp_path):
    _need()
    lib = _export(tmp_path / "lib", BALBOA)
    assert _syntax(lib, tmp_path / "ok").returncode == 0
    cases = [({"PWM_MAX": "70000"}, "BALBOT_PWM_MAX must be 1..65535"),
             ({"PWM_MAX": "0"}, "BALBOT_PWM_MAX must be 1..65535"),
             ({"PWM_MAX": "1023"}, "motor PWM below 10 kHz"),  # 7.8 kHz at 16 MHz
             ({"RATE_HZ": "0"}, "BALBOT_RATE_HZ must be a positive integer"),
             ({"RATE_HZ": "3"}, "not exactly BALBOT_RATE_HZ")]  # 16 MHz / 256 / 3
    for i, (macros, message) in enumerate(cases):
        done = _syntax(lib, tmp_path / f"c{i}", **macros)
        assert done.returncode != 0 and message in done.stderr, (macros, done.stderr[-800:])
    # a low rate takes a larger prescaler and still fits: 1 Hz at clk/256 (OCR3A 62499)
    assert _syntax(lib, tmp_path / "slow", RATE_HZ="1").returncode == 0


def test_other_boards_branch_compiles_for_an_uno(tmp_path):
    """Off the 32U4 (here an ATmega328P, Arduino Uno variant) the sketch falls back to a
    micros() poll and analogWrite() scaled to 8 bits: it compiles there with -Werror."""
    _need()
    lib = _export(tmp_path / "lib", BALBOA)
    core = fw.ARDUINO_AVR
    (tmp_path / "s.cpp").write_text("#include <Arduino.h>\n"
                                    + (lib / "examples" / "Balance" / "Balance.ino").read_text())
    fw.run(["avr-g++", "-fsyntax-only", "-Os", "-std=gnu++11", "-mmcu=atmega328p",
            "-DF_CPU=16000000L", "-DARDUINO=10807", "-DARDUINO_AVR_UNO", "-DARDUINO_ARCH_AVR",
            "-Wall", "-Wextra", "-Werror", f"-I{core / 'cores' / 'arduino'}",
            f"-I{core / 'variants' / 'standard'}", f"-I{core / 'libraries' / 'Wire' / 'src'}",
            f"-I{lib / 'src'}", "s.cpp"], tmp_path)


# ------------------------------------------------------------------ encoders (host)
#: the sketch's encoder code (from "Pololu's quadrature update" to the end of
#: start_encoders()) compiled for the host, the 32U4's pin registers as variables and the
#: ISRs called after each pin change, as the pin-change / INT6 interrupts do.  (simavr 1.6
#: does not drive PE2/PE6 from a test's PORTE writes: PINE reads 0xFC, so this runs on the
#: host.)
ENC_HARNESS = r"""
#include <stdint.h>
#include <stdio.h>
static volatile uint8_t PINB, PINE, PINF, DDRB, DDRE, DDRF, PORTB, PORTE, PORTF;
static volatile uint8_t PCICR, PCMSK0, PCIFR;
#define PB4 4
#define PE2 2
#define PE6 6
#define PF0 0
#define PCIE0 0
#define PCINT4 4
#define PCIF0 0
#define ISR(vector) static void vector(void)
#define ATOMIC_BLOCK(type)
#define ENC_LEFT_SIGN 1
#define ENC_RIGHT_SIGN 1
#define CHANGE 1
#define digitalPinToInterrupt(p) ((p) == 7 ? 4 : -1)
static void (*int6)(void);
static void attachInterrupt(int n, void (*f)(void), int mode)
{
    if (n == 4 && mode == CHANGE) {
        int6 = f;
    }
}
volatile int32_t enc_left_count, enc_right_count;
@CODE@
/* (A, B) = 00 10 11 01 (index 0..3): A leading B.  The pins carry B and XOR = A ^ B */
static unsigned il, ir;
static unsigned qa(unsigned i) { return ((i + 1u) >> 1) & 1u; }
static unsigned qb(unsigned i) { return (i >> 1) & 1u; }
static void edge_left(int d)
{
    il = (il + (unsigned)d) & 3u;
    PINE = (uint8_t)((PINE & ~(1u << PE2)) | (qb(il) << PE2));
    PINB = (uint8_t)((PINB & ~(1u << PB4)) | ((qa(il) ^ qb(il)) << PB4));
    PCINT0_vect();
}
static void edge_right(int d)
{
    ir = (ir + (unsigned)d) & 3u;
    PINF = (uint8_t)((PINF & ~(1u << PF0)) | (qb(ir) << PF0));
    PINE = (uint8_t)((PINE & ~(1u << PE6)) | ((qa(ir) ^ qb(ir)) << PE6));
    int6();
}
int main(void)
{
    unsigned i;
    start_encoders();
    printf("%ld %ld\n", (long)enc_left_count, (long)enc_right_count);
    for (i = 0; i < 40000u; ++i) { edge_left(1); }
    for (i = 0; i < 100u; ++i) { edge_right(-1); }
    printf("%ld %ld\n", (long)enc_left_count, (long)enc_right_count);
    for (i = 0; i < 50u; ++i) { edge_left(-1); edge_right(1); }
    printf("%ld %ld %u %u %u\n", (long)enc_left_count, (long)enc_right_count,
           (unsigned)PCICR, (unsigned)PCMSK0, (unsigned)((PORTB >> PB4) & 1u));
    return 0;
}
"""


def test_encoder_isrs_count_quadrature(tmp_path):
    """The sketch's encoder ISRs (left PCINT4 on PB4 with B on PE2, right INT6 on PE6 with
    B on PF0, A = XOR ^ B) fed the quadrature sequence.  Oracle: the number of edges with
    their direction (each edge of each channel counts one; A leading B counts up, Pololu's
    sense): 40,000 left edges, past int16's 32,767 (an int16 counter, as Pololu's
    getCountsLeft(), would read -25,536), 100 right edges backwards, then 50 back on each;
    and the set-up enables PCINT4 only, with the pull-up on PB4."""
    lib = _export(tmp_path / "lib", BALBOA)
    ino = (lib / "examples" / "Balance" / "Balance.ino").read_text()
    a = ino.index("/* Pololu's quadrature update")
    b = ino.index("\n}\n", ino.index("static void start_encoders(void)")) + 3
    (tmp_path / "enc.c").write_text(ENC_HARNESS.replace("@CODE@", ino[a:b]))
    fw.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function",
            "enc.c", "-o", "enc"], tmp_path)
    out = fw.run([str(tmp_path / "enc")], tmp_path).stdout.split()
    assert [int(v) for v in out] == [0, 0, 40000, -100, 39950, -50, 1, 16, 1], out


# ------------------------------------------------------------- stall, watchdog (simavr)
@pytest.mark.parametrize("wdto", ["WDTO_60MS", "WDTO_2S"])
def test_stall_cutoff_and_watchdog_in_simavr(tmp_path, core_a, wdto):
    """loop() stalls in an IMU read (interrupts on) after 100 steps: the watchdog must reset
    the MCU (the test double sees a second boot).  simavr 1.6 runs the watchdog faster than
    the datasheet's 64 ms for WDTO_60MS (it resets before the 3rd tick), so the tick ISR's
    cut-off is checked with WATCHDOG_TIMEOUT = WDTO_2S: OCR1A and OCR1B zeroed in the ISR
    of the 3rd tick after the stall began (STALL_TICKS), and nothing but 0 written until the
    reset."""
    lib = _export(tmp_path / "lib", BALBOA)
    vcd, log = _simulate(lib, tmp_path / "sim", core_a, samples=100, stall=True,
                         sketch_flags=(f"-DWATCHDOG_TIMEOUT={wdto}",))
    rises, w = _read_vcd(vcd)
    marks = dict((v, t) for t, v in w["GPIOR1"])
    assert 0x5A in marks and 0xA5 in marks, (w["GPIOR1"], log)  # the stall; the 2nd boot
    t_stall, t_boot2 = marks[0x5A], marks[0xA5]
    assert t_boot2 > t_stall
    if wdto == "WDTO_60MS":
        assert (t_boot2 - t_stall) * 10e-9 < 0.064 + 0.010, (t_stall, t_boot2)
        return

    def last_before(reg: str, t: int) -> int:
        return [v for tw, v in w[reg] if tw <= t][-1]

    # the motors were driven when the stall began (else the cut-off would prove nothing)
    assert last_before("OCR1AL", t_stall) or last_before("OCR1AH", t_stall)
    assert last_before("OCR1BL", t_stall) or last_before("OCR1BH", t_stall)
    ticks = [t for t in rises if t_stall < t < t_boot2]
    assert len(ticks) >= 3, ticks
    for reg in ("OCR1AL", "OCR1AH", "OCR1BL", "OCR1BH"):
        after = [(tw, v) for tw, v in w[reg] if t_stall < tw < t_boot2]
        assert after and all(v == 0 for _, v in after), (reg, after)
        # zeroed in the ISR of the third tick after the stall began, not before
        assert ticks[2] <= after[0][0] < ticks[2] + 2000, (reg, after[0], ticks[:4])  # 20 us


def test_wrong_imu_keeps_the_motors_off_in_simavr(tmp_path, core_a):
    """An IMU answering WHO_AM_I with 0x6A instead of the LSM6DS33's 0x69 (datasheet): the
    set-up is retried every tick and every duty written is 0 (the Timer1 set-up's OCR1x =
    0 included); with 0x69 the same build drives the motors (test above)."""
    lib = _export(tmp_path / "lib", BALBOA)
    vcd, _ = _simulate(lib, tmp_path / "sim", core_a, samples=50, whoami=0x6A)
    rises, w = _read_vcd(vcd)
    assert len(rises) >= 45, len(rises)  # it ran ~50 ticks of retries
    for reg in ("OCR1AL", "OCR1AH", "OCR1BL", "OCR1BH"):
        assert w[reg] and all(v == 0 for _, v in w[reg]), (reg, w[reg][:10])


# ------------------------------------------------ wiring and scale factors (simavr vs host)
#: the LSM6DS33 scale factors as the sketch documents them (datasheet table 3): 0.122 mg/LSB
#: at +-4 g, 35 mdps/LSB at +-1000 dps; the sketch computes them in float
ACC_LSB = np.float32(np.float32(0.122e-3) * np.float32(9.80665))  # m/s^2 per LSB
GYRO_LSB = np.float32(np.float32(35.0e-3) * np.float32(0.01745329))  # rad/s per LSB
G0 = 9.80665
WIRING_SAMPLES = 160  # arming takes 0.5 s: 50 samples at 10 ms, 100 at the Balboa's 5 ms
#: from read TURN_AT on (both presets armed by then) the right wheel count ramps by 3 a step
TURN_AT, TURN_STEP = 110, 3
#: one wiring or scale mistake each: (what the sketch says, the mistake); each must fail
MUTATIONS = {
    "left_direction_flipped": ("digitalWrite(16, duty_l < 0 ? HIGH : LOW);",
                               "digitalWrite(16, duty_l < 0 ? LOW : HIGH);"),
    "pwm_outputs_swapped": ("OCR1B = duty_code(duty_l); /* pin 10, left; no ISR uses the"
                            " 16-bit TEMP register */\n    OCR1A = duty_code(duty_r);",
                            "OCR1B = duty_code(duty_r);\n    OCR1A = duty_code(duty_l);"),
    "acc_lsb_doubled": ("const float acc_lsb = 0.122e-3f",
                        "const float acc_lsb = 2.0f * 0.122e-3f"),
    "gyro_lsb_doubled": ("const float gyro_lsb = 35.0e-3f",
                         "const float gyro_lsb = 2.0f * 35.0e-3f"),
}


def _raw_reading(params: Path | None) -> tuple[list[int], list[int]]:
    """A robot tilted 0.03 rad forward and pitching forward at 0.05 rad/s, at rest otherwise:
    specific force (-g sin theta, 0, g cos theta) and rate (0, theta_dot, 0) in {b}, in the
    preset's sensor axes (its mounting), in LSB: (acc, gyro)."""
    r_sb = load_params(params).robot.imu.mounting
    th, th_dot = 0.03, 0.05
    acc = to_sensor(r_sb, (-G0 * np.sin(th), 0.0, G0 * np.cos(th)))
    gyro = to_sensor(r_sb, (0.0, th_dot, 0.0))
    return ([int(round(v / float(ACC_LSB))) for v in acc],
            [int(round(v / float(GYRO_LSB))) for v in gyro])


def _host_duties(lib: Path, tmp: Path, acc_raw: list[int], gyro_raw: list[int]) -> list[tuple]:
    """The oracle: the same exported controller built for the host, fed sample by sample
    what the sketch should compute from the raw reading (float32 LSB x scale) and the
    encoder counts the Wire double sets: (duty_l, duty_r, mode) per sample."""
    shutil.copytree(lib / "src", tmp)
    drv = fw.Driver(fw.build_host(tmp), 0.0)
    out = []
    try:
        for k in range(1, WIRING_SAMPLES + 1):
            e = k & 1
            acc = [np.float32(np.float32(r + e) * ACC_LSB) for r in acc_raw]
            gyro = [np.float32(np.float32(r + e) * GYRO_LSB) for r in gyro_raw]
            enc_r = max(0, k - TURN_AT) * TURN_STEP  # set at read k - 1, taken at step k
            o = drv.step(0, enc_r, acc, gyro)
            out.append((o["duty_l"], o["duty_r"], o["mode"]))
    finally:
        drv.close()
    return out


def _sketch_motors(lib: Path, build: Path, core_a: Path, acc_raw: list[int],
                   gyro_raw: list[int]) -> list[tuple]:
    """The sketch in simavr with the Wire double returning the raw reading: per step, the
    signed duties it drives, read from the registers just before the next IMU read (the
    GPIOR2 mark): left = OCR1B (pin 10) with pin 16 = PB2, right = OCR1A (pin 9) with
    pin 15 = PB1, a HIGH direction pin = reverse.  (magnitude, pin level) per wheel."""
    raw = [f"-DSIM_RAW{i}={v}" for i, v in enumerate((*gyro_raw, *acc_raw))]  # gyro first
    vcd, log = _simulate(lib, build, core_a, samples=WIRING_SAMPLES + 1,
                         wire_flags=("-DSIM_RAW", *raw, f"-DSIM_TURN_AT={TURN_AT}",
                                     f"-DSIM_TURN_STEP={TURN_STEP}"))
    _, w = _read_vcd(vcd)
    marks = [t for t, _ in w["GPIOR2"]]
    assert [v for _, v in w["GPIOR2"]] == list(range(1, WIRING_SAMPLES + 2)), log[-800:]

    def at(reg: str, t: int) -> int:
        before = [v for tw, v in w[reg] if tw < t]
        return before[-1] if before else 0  # the reset value: not traced unless written

    rows = []
    for t in marks[1:]:
        portb = at("PORTB", t)
        rows.append((at("OCR1BL", t) | at("OCR1BH", t) << 8, (portb >> 2) & 1,
                     at("OCR1AL", t) | at("OCR1AH", t) << 8, (portb >> 1) & 1))
    return rows


def _expected(host: list[tuple]) -> list[tuple]:
    return [(abs(dl), int(dl < 0), abs(dr), int(dr < 0)) for dl, dr, _ in host]


@pytest.fixture(scope="module", params=[None, BALBOA], ids=["lab", "balboa"])
def wiring(request, tmp_path_factory, core_a) -> dict:
    tmp = tmp_path_factory.mktemp("wiring")
    lib = _export(tmp / "lib", request.param)
    acc_raw, gyro_raw = _raw_reading(request.param)
    host = _host_duties(lib, tmp / "host", acc_raw, gyro_raw)
    return {"lib": lib, "acc": acc_raw, "gyro": gyro_raw, "host": host, "tmp": tmp,
            "params": request.param}


def test_sketch_drives_the_host_controllers_duties_in_simavr(wiring, core_a):
    """The sketch's wiring and scale factors end to end: the duties it writes to OCR1B/OCR1A
    and the direction pins 16/15 equal, sample by sample, the host build's duty_l/duty_r
    for the same reading in SI units (exact integers).  The oracle is armed for at least 40
    of the samples, the duties are non-zero, and left and right differ (the turn), so that
    a swap of the outputs, a flipped direction pin or a wrong LSB shows."""
    host = wiring["host"]
    armed = [i for i, (_, _, mode) in enumerate(host) if mode == 2]
    assert len(armed) >= 40, host
    assert all(dl > 0 and dr > 0 for dl, dr, _ in (host[i] for i in armed)), host
    assert sum(dl != dr for dl, dr, _ in host) >= 20, host
    # the reading is what the preset's mounting says: +g on the sensor axis along body z
    if wiring["params"] == BALBOA:
        assert wiring["acc"][0] > 8000 and wiring["acc"][2] > 0 and wiring["gyro"][1] > 0
    else:
        assert wiring["acc"][2] > 8000 and wiring["acc"][0] < 0 and wiring["gyro"][1] > 0
    got = _sketch_motors(wiring["lib"], wiring["tmp"] / "sim", core_a, wiring["acc"],
                         wiring["gyro"])
    assert got == _expected(host), [(i, g, e) for i, (g, e) in
                                    enumerate(zip(got, _expected(host), strict=True)) if g != e]


@pytest.mark.parametrize("mutation", list(MUTATIONS))
def test_wiring_check_catches_a_mutated_sketch(wiring, core_a, mutation, tmp_path):
    """Each of the wiring/scale mistakes in MUTATIONS, made to a copy of the generated
    sketch, makes the comparison above fail."""
    lib = tmp_path / "lib"
    shutil.copytree(wiring["lib"], lib)
    ino = lib / "examples" / "Balance" / "Balance.ino"
    old, new = MUTATIONS[mutation]
    text = ino.read_text()
    assert text.count(old) == 1, old
    ino.write_text(text.replace(old, new))
    got = _sketch_motors(lib, tmp_path / "sim", core_a, wiring["acc"], wiring["gyro"])
    assert got != _expected(wiring["host"])
