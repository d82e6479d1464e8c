"""The Arduino example (``--layout arduino``: examples/Balance/Balance.ino) on the ATmega32U4.

Built as the Arduino IDE builds it for a Leonardo (:mod:`balbot_cli.firmware.build`: LTO,
the core as an archive, core.a, so that only the core's objects the sketch needs are
linked), then checked where a firmware engineer would look: the symbols and the tick ISR's
assembly, the timers' registers as the running firmware writes them and the tick period,
both measured in simavr (a Wire test double: a register-file I2C device holding a reading of
the preset's chip; the battery at the preset's voltage on the divider's ADC input), the
stall cut-off and the watchdog, the encoder ISRs on the host against Pololu's rule, the
refusal of other boards and the sketch's preprocessor checks.

The oracles are the ATmega32U4 datasheet's closed forms (CTC period (OCR3A + 1) N / F_CPU;
phase- and frequency-correct PWM period 2 N TOP / F_CPU), the gains header's BALBOT_RATE_HZ
and BALBOT_PWM_MAX, Pololu's published 20 kHz for its Balboa32U4Motors (TOP 400 at 16 MHz)
and Pololu's quadrature rule of Balboa32U4Encoders.cpp, applied in Python.  The bug this
guards against: the tick on Timer1 with the motors' analogWrite() on pins 9/10 (OC1A/OC1B)
rewriting OCR1A, so that the tick ran at 2 MHz / (duty + 1).

The sketch's wiring and scale factors end to end (duties and direction pins against the
controller, each wiring/scale mutation caught) are checked in closed loop with the real I2C
chip emulation: tests/test_fil_lifecycle.py.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import FIL_TOOLS, assert_close, need

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

from balbot_cli.cli.app import main  # noqa: E402
from balbot_cli.firmware import build as ide  # noqa: E402
from balbot_cli.firmware.imu_chips import chip_config, encode  # noqa: E402
from balbot_cli.robot.params import load_params  # noqa: E402
from balbot_cli.robot.sensors import to_sensor  # noqa: E402
from balbot_cli.sim.fil.loop import ADC_CHANNEL  # noqa: E402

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
G0 = 9.80665  # standard gravity [m/s^2]


def _need() -> None:
    """The AVR toolchain, the Arduino core, cc and libsimavr's headers, or a skip naming what
    to install (in CI: a failure)."""
    need(*ide.TOOLS, *FIL_TOOLS)


def _export(folder: Path, params: Path | None) -> Path:
    args = [str(params)] if params else []
    assert main(["export-controller", *args, "-o", str(folder), "--layout", "arduino"]) == 0
    return folder


def _header_int(lib: Path, name: str) -> int:
    text = (lib / "src" / "balbot_gains.h").read_text()
    m = re.search(rf"#define BALBOT_{name} (\d+)[uUL]*\b", text)
    assert m, name
    return int(m.group(1))


def _code(text: str) -> str:
    """C text without its comments (the sketch's comments name what it must not call)."""
    return re.sub(r"//[^\n]*", "", re.sub(r"/\*.*?\*/", "", text, flags=re.S))


def _symbol(name: str) -> str:
    """A regex for an avr-nm line of the sketch's data symbol ``name``: C++ mangles a static
    as _ZL<len><name>, LTO may add .lto_priv.<n>."""
    return rf"^([0-9a-f]+) [bBdD] (?:_ZL\d+)?{name}(?:\.lto_priv\.\d+)?$"


@pytest.fixture(scope="module")
def core_a(tmp_path_factory) -> Path:
    """The Arduino AVR core 1.8.7 and Wire for the Leonardo as the IDE builds them: core.a."""
    _need()
    return fw.build_core(tmp_path_factory.mktemp("core"))


@pytest.fixture(scope="module", params=[None, BALBOA], ids=["lab", "balboa"])
def built(request, tmp_path_factory, core_a) -> dict:
    tmp = tmp_path_factory.mktemp("ino")
    lib = _export(tmp / "lib", request.param)
    firmware = fw.build_arduino_sketch(lib, tmp / "build", core_a)
    return {"elf": firmware.elf, "flash": firmware.flash, "ram": firmware.ram, "lib": lib,
            "build": tmp / "build"}


def test_library_layout_and_sketch_text(built):
    lib = built["lib"]
    props = (lib / "library.properties").read_text()
    assert "name=balbot_controller" in props and "architectures=*" in props
    ino = (lib / "examples" / "Balance" / "Balance.ino").read_text()
    code = _code(ino)
    assert "TIMER1_COMPA_vect" not in code
    assert "Wire.setWireTimeout(3000UL, true)" in code and "Wire.setClock(400000UL)" in code
    assert "#define WATCHDOG_TIMEOUT WDTO_60MS" in code and "wdt_reset()" in code
    assert "ATOMIC_BLOCK" in code and "Sign checklist" in ino
    # the duties go to OCR1A/OCR1B, TOP to ICR1; analogWrite() nowhere (only in comments
    # that warn against it)
    assert "analogWrite(" not in code
    assert re.search(r"\bOCR1A = duty_code\(", code) and re.search(r"\bOCR1B = duty_code\(",
                                                                   code)
    assert "ICR1 =" in code
    # other boards are refused at compile time
    assert re.search(r'#if !defined\(__AVR_ATmega32U4__\)\n#error "Balance\.ino is for an'
                     r' ATmega32U4 board', code)
    # Pololu's encoder rule, documented and in both ISRs: (last A ^ new B) - (new A ^ last B)
    assert "(last A ^ new B) - (new A ^ last B)" in ino
    for w in ("left", "right"):
        assert re.search(rf"enc_{w}_count \+= ENC_{w.upper()}_SIGN \* \(\(int8_t\)\({w}_a \^ b\)"
                         rf" - \(int8_t\)\(a \^ {w}_b\)\);", code), w


def test_sketch_builds_and_fits_the_32u4(built):
    """Linked against the real core (the IDE's build, LTO): main with setup/loop and the
    controller, the Timer3 ISR, no analogWrite and no Timer1 interrupt; flash behind the
    Caterina bootloader, RAM with more than half left to the stack.  LTO inlines setup(),
    loop() and balbot_step() into main: their state (the controller's ``ctl``, its input
    ``in`` and output ``out``, the tick counters) stands for them in the symbol table."""
    syms = fw.run(["avr-nm", str(built["elf"])], built["build"]).stdout
    assert re.search(r" T main$", syms, re.M) and re.search(r" T __vector_32$", syms, re.M)
    for name in ("ctl", "in", "out", "tick", "since_step", "balbot_life", "enc_left_count",
                 "enc_right_count"):
        assert re.search(_symbol(name), syms, re.M), f"no `{name}` in the ELF"
    assert re.search(r" T balbot_\w+", syms)  # the controller's own functions
    assert not re.search(r" T __vector_17$", syms, re.M)  # TIMER1_COMPA: only the default
    assert "analogWrite" not in syms
    assert 4096 < built["flash"] <= fw.FLASH_32U4, built
    assert built["ram"] <= fw.RAM_32U4 // 2, built


def test_tick_isr_assembly_only_stores_the_flag(built):
    """__vector_32 (TIMER3_COMPA) as linked: no call; stores only to the two tick counters
    (``tick``, ``since_step``) and, for the stall cut-off, OCR1A/OCR1B."""
    syms = fw.run(["avr-nm", str(built["elf"])], built["build"]).stdout
    addrs = set()
    for name in ("tick", "since_step"):
        m = re.search(_symbol(name), syms, re.M)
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
#: a test double of the Wire library: the IMU as the bus carries it, a register-file I2C
#: device (sim_device.h: the chip's address, WHO_AM_I and data block, from the preset).  A
#: write's first byte sets the register pointer, each further byte lands there and the
#: pointer increments (the LSM6's IF_INC, the MPU-6050's auto-increment), as it does for
#: each byte read; another address is NACKed.  Each read of the data block first toggles
#: bit 0 of every value's low byte (1 LSB of noise: the controller rejects a reading that
#: repeats); after SIM_SAMPLES data reads, cli + sleep ends the simulation or, with
#: SIM_STALL, the read never returns (interrupts on); after SIM_SAMPLES WHO_AM_I reads (an
#: IMU that never came up) cli + sleep too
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
    int available(void);
    int read(void);
};
extern FakeWire Wire;
"""
FAKE_WIRE_CPP = r"""
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include "Wire.h"
#include "sim_device.h"
FakeWire Wire;
static uint8_t regs[128] = SIM_REGS;
static const uint8_t noise[] = SIM_NOISE;
static uint8_t tx[32], tx_n, tx_addr, rx[32], rx_n, rx_pos, ptr;
static uint16_t data_reads, whoami_reads;
static uint8_t booted __attribute__((section(".noinit"))); /* kept over a reset */
static void halt(void) { cli(); sleep_enable(); sleep_cpu(); }
void FakeWire::begin(void)
{
    if (booted == 0xB7) {
        GPIOR1 = 0xA5; /* traced: the second boot */
        halt();
    }
}
void FakeWire::beginTransmission(uint8_t addr)
{
    tx_addr = addr;
    tx_n = 0;
}
uint8_t FakeWire::write(uint8_t b)
{
    if (tx_n >= sizeof tx) {
        return 0;
    }
    tx[tx_n++] = b;
    return 1;
}
uint8_t FakeWire::endTransmission(uint8_t)
{
    uint8_t i;
    if (tx_addr != SIM_ADDR) {
        return 2; /* address NACKed */
    }
    if (tx_n > 0) {
        ptr = (uint8_t)(tx[0] & 0x7Fu);
        for (i = 1; i < tx_n; ++i) {
            regs[ptr] = tx[i];
            ptr = (uint8_t)((ptr + 1u) & 0x7Fu);
        }
    }
    return 0;
}
uint8_t FakeWire::requestFrom(uint8_t addr, uint8_t n)
{
    uint8_t i;
    rx_n = 0;
    rx_pos = 0;
    if (addr != SIM_ADDR || n == 0 || n > sizeof rx) {
        return 0;
    }
    if (ptr == SIM_WHOAMI_REG && ++whoami_reads > SIM_SAMPLES) {
        halt(); /* the IMU never came up */
    }
    if (ptr == SIM_DATA_REG) {
        if (++data_reads > SIM_SAMPLES) {
#if SIM_STALL
            booted = 0xB7;
            GPIOR1 = 0x5A; /* traced: the stall starts */
            for (;;) {
            }
#endif
            halt();
        }
        for (i = 0; i < sizeof noise; ++i) {
            regs[noise[i]] ^= 1u;
        }
    }
    for (i = 0; i < n; ++i) {
        rx[i] = regs[ptr];
        ptr = (uint8_t)((ptr + 1u) & 0x7Fu);
    }
    rx_n = n;
    return n;
}
int FakeWire::available(void) { return rx_n - rx_pos; }
int FakeWire::read(void) { return rx_pos < rx_n ? rx[rx_pos++] : -1; }
"""
#: the chips of the presets as their datasheets give them: 7-bit address, WHO_AM_I register
#: and value, first data register, block length, high byte first (ST LSM6DS33 DocID027170
#: 8.3 and 8.12-8.23; InvenSense RM-MPU-6000A-00 4.17-4.19 and 4.32)
DATASHEET = {"lsm6ds33": (0x6B, 0x0F, 0x69, 0x22, 12, False),
             "mpu6050": (0x68, 0x75, 0x68, 0x3B, 14, True)}
TILT = 0.05  # [rad] forward: upright (inside the arming cone) but off the set-point


def _device_h(params: Path | None, whoami: int | None = None) -> str:
    """sim_device.h: the register file of the preset's IMU, a robot at rest tilted TILT
    forward: specific force (-g sin TILT, 0, g cos TILT) in {b}, zero rate, in the preset's
    sensor axes (its mounting), encoded as the chip's data block; WHO_AM_I the datasheet's
    (or ``whoami``)."""
    imu = load_params(params).robot.imu
    cfg = chip_config(imu)
    assert (cfg.address, cfg.whoami_reg, cfg.whoami, cfg.data_reg, cfg.data_len,
            cfg.big_endian) == DATASHEET[cfg.name], cfg
    acc = to_sensor(imu.mounting, (-G0 * math.sin(TILT), 0.0, G0 * math.cos(TILT)))
    regs = [0] * 128
    for reg, byte in encode(cfg, acc, (0.0, 0.0, 0.0)).items():
        regs[reg] = byte
    regs[cfg.whoami_reg] = cfg.whoami if whoami is None else whoami
    low = 1 if cfg.big_endian else 0  # the low byte of each 16-bit value
    noise = [cfg.data_reg + off + 2 * i + low for off in (cfg.acc_offset, cfg.gyro_offset)
             for i in range(3)]
    return (f"#define SIM_ADDR 0x{cfg.address:02X}\n#define SIM_WHOAMI_REG 0x{cfg.whoami_reg:02X}\n"
            f"#define SIM_DATA_REG 0x{cfg.data_reg:02X}\n"
            f"#define SIM_REGS {{{', '.join(f'0x{b:02X}' for b in regs)}}}\n"
            f"#define SIM_NOISE {{{', '.join(f'0x{r:02X}' for r in noise)}}}\n")


#: simavr 1.6 running an ELF as its command line does (run_avr.c: the .mmcu section's VCD
#: traces included), with what the command line cannot set: VCC = AVCC = AREF = 5 V and
#: millivolts on one ADC input (the battery divider's).  (The command line's --input VCD
#: cannot name the ADC's inputs: their ioctl is "adc ", with a space.)  At 0 V the sketch
#: would go to LOW_BATTERY after 1 s, just when the controller arms.
SIM_RUN_C = r"""
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_io.h>
#include <simavr/avr_adc.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int main(int argc, char **argv)
{
    static elf_firmware_t f;
    avr_t *avr;
    int state;
    if (argc != 5) {
        fprintf(stderr, "usage: %s ELF F_CPU ADC_CHANNEL MILLIVOLTS\n", argv[0]);
        return 2;
    }
    if (elf_read_firmware(argv[1], &f) == -1) {
        fprintf(stderr, "cannot load %s\n", argv[1]);
        return 2;
    }
    strcpy(f.mmcu, "atmega32u4");
    f.frequency = (uint32_t)strtoul(argv[2], NULL, 0);
    avr = avr_make_mcu_by_name(f.mmcu);
    if (!avr) {
        return 2;
    }
    avr_init(avr);
    avr_load_firmware(avr, &f);
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + atoi(argv[3])),
                  (uint32_t)atoi(argv[4]));
    do {
        state = avr_run(avr);
    } while (state != cpu_Done && state != cpu_Crashed);
    avr_terminate(avr);
    return state == cpu_Done ? 0 : 1;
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
TRACED = {**REG, "GPIOR1": 0x4A}


def _sim_trace_c() -> str:
    traces = ",\n".join(f'      TR(VCD_TRACE, 0xff, 0x{a:02x}, "{n}")' for n, a in TRACED.items())
    return (SIM_TRACE_C.replace("@N@", str(1 + len(TRACED)))
            .replace("@VECTOR@", str(TIMER3_COMPA)).replace("@TRACES@", traces))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> Path:
    """The simavr runner (SIM_RUN_C) built against Debian's libsimavr."""
    _need()
    folder = tmp_path_factory.mktemp("simrun")
    (folder / "sim_run.c").write_text(SIM_RUN_C)
    fw.run(["cc", "-O2", "-std=gnu99", "sim_run.c", "-o", "sim_run", "-lsimavr"], folder)
    return folder / "sim_run"


def _read_vcd(path: Path) -> tuple[list[int], dict[str, list[tuple[int, int]]]]:
    """Times [10 ns] of the tick's pending rises; per register, (time, value written)."""
    ids, rises, writes, now = {}, [], {n: [] for n in TRACED}, 0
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


def _simulate(lib: Path, build: Path, core_a: Path, sim_run: Path, params: Path | None,
              samples: int, stall: bool = False, sketch_flags: tuple = (),
              whoami: int | None = None) -> tuple[Path, str]:
    """The sketch, the library and the core (built as the IDE does, LTO), with the Wire test
    double for the preset's IMU and the trace section, run in simavr at 16 MHz with the
    preset's battery voltage on its divider's ADC input: the VCD file and simavr's
    output."""
    build.mkdir(parents=True, exist_ok=True)
    fake = build / "fake"
    fake.mkdir(exist_ok=True)
    (fake / "Wire.h").write_text(FAKE_WIRE_H)
    (build / "fake_wire.cpp").write_text(FAKE_WIRE_CPP)
    (build / "sim_device.h").write_text(_device_h(params, whoami))
    (build / "sim_trace.c").write_text(_sim_trace_c())
    core = fw.ARDUINO_AVR
    inc = [f"-I{fake}", f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
           f"-I{lib / 'src'}", f"-I{lib / 'examples' / 'Balance'}"]
    ino = lib / "examples" / "Balance" / "Balance.ino"
    (build / "Balance.ino.cpp").write_text('#include <Arduino.h>\n#line 1 "Balance.ino"\n'
                                           + ino.read_text())
    cxx = ["avr-g++", *ide.IDE_CXX, *fw.LEONARDO, "-Wall", "-Wextra", "-Werror"]
    fw.run([*cxx, *sketch_flags, *inc, "Balance.ino.cpp", "-o", "sketch.o"], build)
    fw.run([*cxx, *inc, f"-DSIM_SAMPLES={samples}", f"-DSIM_STALL={int(stall)}",
            "fake_wire.cpp", "-o", "fake_wire.o"], build)
    fw.run(["avr-gcc", "-c", "-Os", "-mmcu=atmega32u4", "sim_trace.c", "-o", "sim_trace.o"],
           build)
    objs = ["sketch.o", "fake_wire.o", "sim_trace.o"]
    for src in sorted((lib / "src").glob("*.c")):
        fw.run(["avr-gcc", *ide.IDE_C, *fw.LEONARDO, *inc, str(src), "-o", f"lib_{src.stem}.o"],
               build)
        objs.append(f"lib_{src.stem}.o")
    # .mmcu out of the flash image: left after .text, it pushed .data's load address past
    # where simavr 1.6 loads .data (straight after .text), so every initialised variable (the
    # core's intFunc[], _initEndpoints, Serial_'s vtable, any static const table) read 0
    fw.run(["avr-gcc", *ide.IDE_LINK, "-Wl,--undefined=simavr_trace",
            "-Wl,--section-start=.mmcu=0x910000", "-mmcu=atmega32u4", "-o", "sim.elf", *objs,
            str(core_a), "-lm"], build)
    battery = load_params(params).robot.battery
    channel = ADC_CHANNEL[str(battery.sense)]
    assert channel < 8, channel  # simavr 1.6 takes input voltages on ADC0..ADC7
    millivolts = round(1000.0 * battery.voltage / battery.divider)
    done = fw.run([str(sim_run), "sim.elf", str(F_CPU), str(channel), str(millivolts)], build,
                  timeout=600)
    return build / "sim.vcd", done.stdout + done.stderr


def _last(writes: dict, lo: str, hi: str | None = None) -> int:
    v = writes[lo][-1][1]
    return v | (writes[hi][-1][1] << 8) if hi else v


def _armed_after(lib: Path) -> int:
    """Samples before the controller can arm: the gyro calibration (0.5 s, BALBOT_RATE_HZ /
    2 samples) and BALBOT_ARM_SAMPLES settled samples."""
    return _header_int(lib, "RATE_HZ") // 2 + _header_int(lib, "ARM_SAMPLES")


@PRESETS
def test_timers_and_tick_period_in_simavr(tmp_path, core_a, sim_run, params):
    """The linked sketch running in simavr (the core's USB start-up, init(), setup(), loop()
    with the test double for the IMU): Timer3 in CTC with (OCR3A + 1) N = F_CPU / RATE_HZ,
    Timer1 in phase- and frequency-correct PWM with TOP = ICR1 = BALBOT_PWM_MAX, and the
    tick interrupt measured every F_CPU / RATE_HZ cycles while the controller, armed after
    the calibration and BALBOT_ARM_SAMPLES settled samples, writes non-zero duties to
    OCR1A/OCR1B for at least 0.5 s."""
    lib = _export(tmp_path / "lib", params)
    rate, top = _header_int(lib, "RATE_HZ"), _header_int(lib, "PWM_MAX")
    samples = _armed_after(lib) + rate // 2 + rate // 5  # 0.7 s after arming is possible
    rises, w = _read_vcd(_simulate(lib, tmp_path / "sim", core_a, sim_run, params, samples)[0])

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
    assert len(on) >= rate // 2, (len(on), rate)  # >= 0.5 s of ticks with the motors driven
    # not before the calibration and the arming (the life cycle): >= that many ticks before
    assert np.sum(cyc < t_on * 10e-9 * F_CPU) >= _armed_after(lib), t_on
    assert_close(np.mean(period), F_CPU / rate, rtol=0, atol=1.0,
                 what="mean tick period [cycles]")
    # each one within an AVR instruction (simavr runs its timers between instructions)
    assert_close(on, F_CPU / rate, rtol=0, atol=4.0, what="tick periods, motors on [cycles]")
    nonzero = [v for t, v in ocr if t > t_on]
    assert sum(v > 0 for v in nonzero) >= len(nonzero) // 2, nonzero[:20]


# ------------------------------------------------------------- stall, watchdog (simavr)
#: the datasheet's watchdog time-outs: 2^(11 + WDP) cycles of the 128 kHz oscillator (typical,
#: 5 V): WDTO_60MS 8K cycles, WDTO_2S 256K cycles
WATCHDOG_S = {"WDTO_60MS": 8192 / 128e3, "WDTO_2S": 262144 / 128e3}


@pytest.mark.parametrize("wdto", list(WATCHDOG_S))
def test_stall_cutoff_and_watchdog_in_simavr(tmp_path, core_a, sim_run, wdto):
    """loop() stalls in an IMU read (interrupts on) 0.1 s after the controller could arm,
    with the motors driven: the watchdog must reset the MCU (the test double sees a second
    boot) one time-out after the last completed step (the step in which the stall began
    started at most one tick before it; 10 ms of tolerance).  Meanwhile the tick ISR's
    cut-off: OCR1A and OCR1B zeroed in the ISR of the 3rd tick after the stall began
    (STALL_TICKS), and nothing but 0 written until the reset (2 s of it with WDTO_2S)."""
    lib = _export(tmp_path / "lib", BALBOA)
    rate = _header_int(lib, "RATE_HZ")
    samples = _armed_after(lib) + rate // 10
    vcd, log = _simulate(lib, tmp_path / "sim", core_a, sim_run, BALBOA, samples, stall=True,
                         sketch_flags=(f"-DWATCHDOG_TIMEOUT={wdto}",))
    rises, w = _read_vcd(vcd)
    marks = dict((v, t) for t, v in w["GPIOR1"])
    assert 0x5A in marks and 0xA5 in marks, (w["GPIOR1"], log)  # the stall; the 2nd boot
    t_stall, t_boot2 = marks[0x5A], marks[0xA5]
    timeout = WATCHDOG_S[wdto]
    dt = (t_boot2 - t_stall) * 10e-9
    assert timeout - 1.0 / rate - 0.010 < dt < timeout + 0.010, (wdto, dt)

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


def test_wrong_imu_keeps_the_motors_off_in_simavr(tmp_path, core_a, sim_run):
    """An IMU answering WHO_AM_I with 0x6A instead of the LSM6DS33's 0x69 (datasheet): the
    set-up is retried every tick and every duty written is 0 (the Timer1 set-up's OCR1x =
    0 included), for as many ticks as the right chip (the control run, same samples) needs
    to drive the motors."""
    lib = _export(tmp_path / "lib", BALBOA)
    samples = _armed_after(lib) + _header_int(lib, "RATE_HZ") // 10
    vcd, _ = _simulate(lib, tmp_path / "sim", core_a, sim_run, BALBOA, samples, whoami=0x6A)
    rises, w = _read_vcd(vcd)
    assert len(rises) >= samples - 5, (len(rises), samples)  # a WHO_AM_I retry each tick
    for reg in ("OCR1AL", "OCR1AH", "OCR1BL", "OCR1BH"):
        assert w[reg] and all(v == 0 for _, v in w[reg]), (reg, w[reg][:10])
    vcd, _ = _simulate(lib, tmp_path / "control", core_a, sim_run, BALBOA, samples)
    _, w = _read_vcd(vcd)
    assert any(v for _, v in w["OCR1AL"]) and any(v for _, v in w["OCR1BL"])  # 0x69: driven


# ----------------------------------------------------------------------------- #error
def _syntax(lib: Path, tmp: Path, **header: str) -> subprocess.CompletedProcess:
    """Compile the sketch (syntax only) for the Leonardo against a gains header with the
    macros in ``header`` redefined; -Werror, so a #warning fails too.  examples/Balance on
    the include path: the sketch includes balbot_imu.h and balbot_telemetry.h next to it."""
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
         f"-I{core / 'libraries' / 'Wire' / 'src'}", f"-I{src}",
         f"-I{lib / 'examples' / 'Balance'}", "s.cpp"],
        cwd=tmp, capture_output=True, text=True)


def test_preprocessor_checks_of_the_sketch(tmp_path):
    _need()
    lib = _export(tmp_path / "lib", BALBOA)
    assert _syntax(lib, tmp_path / "ok").returncode == 0
    cases = [({"PWM_MAX": "70000"}, "BALBOT_PWM_MAX must be 1..65535"),
             ({"PWM_MAX": "0"}, "BALBOT_PWM_MAX must be 1..65535"),
             ({"PWM_MAX": "1023"}, "motor PWM below 10 kHz"),  # 7.8 kHz at 16 MHz
             ({"RATE_HZ": "0"}, "BALBOT_RATE_HZ must be an integer of at least 2"),
             ({"RATE_HZ": "1"}, "BALBOT_RATE_HZ must be an integer of at least 2"),
             ({"RATE_HZ": "3"}, "not exactly BALBOT_RATE_HZ")]  # 16 MHz / 256 / 3
    for i, (macros, message) in enumerate(cases):
        done = _syntax(lib, tmp_path / f"c{i}", **macros)
        assert done.returncode != 0 and message in done.stderr, (macros, done.stderr[-800:])
    # a low rate takes a larger prescaler and still fits: 2 Hz at clk/256 (OCR3A 31249)
    assert _syntax(lib, tmp_path / "slow", RATE_HZ="2").returncode == 0


def test_other_boards_are_refused_for_an_uno(tmp_path):
    """Off the 32U4 (here an ATmega328P, the Arduino Uno's standard variant) the sketch stops
    with its #error (the old fallback's encoders, watchdog and pins were not real); the
    same command for the Leonardo compiles (so the failure is the board, not the set-up)."""
    _need()
    lib = _export(tmp_path / "lib", BALBOA)
    core = fw.ARDUINO_AVR
    (tmp_path / "s.cpp").write_text("#include <Arduino.h>\n"
                                    + (lib / "examples" / "Balance" / "Balance.ino").read_text())

    def compile_for(mcu: str, board: str, variant: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["avr-g++", "-fsyntax-only", "-Os", "-std=gnu++11", f"-mmcu={mcu}",
             "-DF_CPU=16000000L", "-DARDUINO=10807", f"-DARDUINO_AVR_{board}",
             "-DARDUINO_ARCH_AVR", "-Wall", "-Wextra", f"-I{core / 'cores' / 'arduino'}",
             f"-I{core / 'variants' / variant}", f"-I{core / 'libraries' / 'Wire' / 'src'}",
             f"-I{lib / 'src'}", f"-I{lib / 'examples' / 'Balance'}", "s.cpp"],
            cwd=tmp_path, capture_output=True, text=True)

    uno = compile_for("atmega328p", "UNO", "standard")
    assert uno.returncode != 0, uno.stderr
    errors = [ln for ln in uno.stderr.splitlines() if "error" in ln]
    assert errors and "#error \"Balance.ino is for an ATmega32U4 board" in errors[0], \
        uno.stderr[-1500:]
    leonardo = compile_for("atmega32u4", "LEONARDO", "leonardo")
    assert leonardo.returncode == 0, leonardo.stderr[-1500:]


# ------------------------------------------------------------------ encoders (host)
#: the sketch's encoder code (its counters' declarations, and from "Pololu's quadrature
#: update" to the end of start_encoders()) compiled for the host, the 32U4's pin registers
#: as variables.  Each line of stdin sets one wheel's pins (w = 0 left: XOR on PB4, B on
#: PE2; w = 1 right: XOR on PE6, B on PF0) and calls its ISR, as the pin-change / INT6
#: interrupts do; a line "p" prints both counts.  (simavr 1.6 does not drive PE2/PE6 from
#: a test's PORTE writes: PINE reads 0xFC, so this runs on the host.)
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
#define ENC_LEFT_SIGN @LEFT_SIGN@
#define ENC_RIGHT_SIGN @RIGHT_SIGN@
#define CHANGE 1
#define digitalPinToInterrupt(p) ((p) == 7 ? 4 : -1)
static void (*int6)(void);
static void attachInterrupt(int n, void (*f)(void), int mode)
{
    if (n == 4 && mode == CHANGE) {
        int6 = f;
    }
}
@COUNTERS@
@CODE@
static uint8_t put(uint8_t reg, unsigned bit, unsigned level)
{
    return (uint8_t)((reg & ~(1u << bit)) | ((level & 1u) << bit));
}
int main(void)
{
    char line[32];
    unsigned w, x, b;
    start_encoders();
    printf("%ld %ld %u %u %u\n", (long)enc_left_count, (long)enc_right_count,
           (unsigned)PCICR, (unsigned)PCMSK0, (unsigned)((PORTB >> PB4) & 1u));
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'p') {
            printf("%ld %ld\n", (long)enc_left_count, (long)enc_right_count);
        } else if (sscanf(line, "%u %u %u", &w, &x, &b) == 3) {
            if (w == 0) {
                PINE = put(PINE, PE2, b);
                PINB = put(PINB, PB4, x);
                PCINT0_vect();
            } else {
                PINF = put(PINF, PF0, b);
                PINE = put(PINE, PE6, x);
                int6();
            }
        }
    }
    return 0;
}
"""
#: one quadrature cycle, (A, B); the sequence below walks it up or down
QUAD = ((0, 0), (1, 0), (1, 1), (0, 1))


def _pololu(states: list[tuple[int, int]], a0: int = 0, b0: int = 0) -> int:
    """The oracle: Pololu's Balboa32U4Encoders.cpp rule for each new (A, B), from (a0, b0):
    count += (last A ^ new B) - (new A ^ last B) (positive counts forward)."""
    count, la, lb = 0, a0, b0
    for a, b in states:
        count += (la ^ b) - (a ^ lb)
        la, lb = a, b
    return count


def test_encoder_isrs_count_quadrature(tmp_path):
    """The sketch's encoder ISRs (left PCINT4 on PB4 with B on PE2, right INT6 on PE6 with
    B on PF0, A = XOR ^ B) fed a quadrature sequence: 40,000 left edges one way, past
    int16's 32,767 (an int16 counter, as Pololu's getCountsLeft(), would wrap), 100 right
    edges the other way, then 50 back on each.  Oracle: Pololu's documented rule applied in
    Python to the same pin levels (:func:`_pololu`), times the sketch's ENC_*_SIGN as
    exported (+1); and the set-up enables PCINT4 only, with the pull-up on PB4."""
    need("cc")
    lib = _export(tmp_path / "lib", BALBOA)
    ino = (lib / "examples" / "Balance" / "Balance.ino").read_text()
    signs = {w: int(re.search(rf"^#define ENC_{w}_SIGN ([-+]?\d+)\b", ino, re.M).group(1))
             for w in ("LEFT", "RIGHT")}
    assert signs == {"LEFT": 1, "RIGHT": 1}, signs  # as exported
    a = ino.index("/* Pololu's quadrature update")
    b = ino.index("\n}\n", ino.index("static void start_encoders(void)")) + 3
    counters = re.findall(r"^volatile \w+ enc_(?:left|right)_count\b[^\n]*$", ino, re.M)
    assert len(counters) == 2, counters
    (tmp_path / "enc.c").write_text(
        ENC_HARNESS.replace("@COUNTERS@", "\n".join(counters)).replace("@CODE@", ino[a:b])
        .replace("@LEFT_SIGN@", str(signs["LEFT"])).replace("@RIGHT_SIGN@", str(signs["RIGHT"])))
    fw.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function",
            "enc.c", "-o", "enc"], tmp_path)

    index = [0, 0]  # each wheel's place in QUAD; the pins start low: (A, B) = (0, 0)
    states: list[list[tuple[int, int]]] = [[], []]
    lines: list[str] = []
    checkpoints: list[tuple[int, int]] = []

    def edge(wheel: int, d: int) -> None:
        index[wheel] = (index[wheel] + d) % 4
        qa, qb = QUAD[index[wheel]]
        states[wheel].append((qa, qb))
        lines.append(f"{wheel} {qa ^ qb} {qb}")  # the pins carry XOR = A ^ B and B

    def checkpoint() -> None:
        lines.append("p")
        checkpoints.append((signs["LEFT"] * _pololu(states[0]),
                            signs["RIGHT"] * _pololu(states[1])))

    for _ in range(40000):
        edge(0, 1)
    for _ in range(100):
        edge(1, -1)
    checkpoint()
    for _ in range(50):
        edge(0, -1)
        edge(1, 1)
    checkpoint()
    done = subprocess.run([str(tmp_path / "enc")], cwd=tmp_path, input="\n".join(lines) + "\n",
                          capture_output=True, text=True, check=True, timeout=60)
    out = done.stdout.splitlines()
    assert [int(v) for v in out[0].split()] == [0, 0, 1, 16, 1], out[0]
    got = [tuple(int(v) for v in row.split()) for row in out[1:]]
    assert got == checkpoints, (got, checkpoints)
    # the oracle's own figures: every edge counts one, 40,000 past int16's range
    assert [abs(c) for c in checkpoints[0]] == [40000, 100]
    assert [abs(c) for c in checkpoints[1]] == [39950, 50]
