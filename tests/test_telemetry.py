"""Telemetry (issue 25): the C encoder ``balbot_telemetry.h``, the Python decoder
``balbot_cli.firmware.telemetry`` and ``balbot log``.

Oracles, independent of the code under test: an encoder written here with
``struct.pack('<...')`` from the frame layout in the header's comment, and
:func:`binascii.crc_hqx` (CRC-16/CCITT-FALSE with init 0xFFFF) for the CRC; the C header is
compiled with the host gcc (as C99 and as C++17) and cross-compiled for the ATmega32U4, and
its cycles are measured in simavr.
"""

from __future__ import annotations

import binascii
import csv
import io
import math
import os
import pty
import random
import struct
import subprocess
import termios
import threading
import time
from pathlib import Path

import pytest
from fwtests import need

from balbot_cli.cli.app import main
from balbot_cli.firmware import telemetry as tm
from balbot_cli.firmware.c_source import apply_prefix, template_placeholders

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / "balbot_cli" / "firmware" / "templates" / "balbot_telemetry.h"

WARN = ["-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wshadow", "-pedantic"]


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --------------------------------------------------------------------------- the oracle
# Written from the header's comment, not from telemetry.py's table.
def crc(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def frame(kind: int, payload: bytes) -> bytes:
    body = bytes([kind, len(payload)]) + payload
    return b"\xa5\x5a" + body + struct.pack("<H", crc(body))


def sample_bytes(s: dict) -> bytes:
    return frame(1, struct.pack(
        "<HBBBii3h3hhhHHH", s["seq"], s["life"], s["mode"], s["fault"], s["enc_left"],
        s["enc_right"], *s["acc_raw"], *s["gyro_raw"], s["duty_l"], s["duty_r"],
        s["v_bus_mv"], s["overruns"], s["cycles"]))


def info_bytes(i: dict) -> bytes:
    return frame(2, struct.pack("<IHfff8s", i["ts_us"], i["pwm_max"], i["acc_lsb"],
                                i["gyro_lsb"], i["rad_per_count"], i["design_id"]))


def sample(seq: int, **kw) -> dict:
    m = seq % 400
    s = {"seq": seq, "life": 3, "mode": 2, "fault": 0, "enc_left": 10 * seq,
         "enc_right": -7 * seq, "acc_raw": (m, -m, 8192), "gyro_raw": (-3, 4, seq % 100),
         "duty_l": 200 - m, "duty_r": -150 + m, "v_bus_mv": 7200, "overruns": 0,
         "cycles": 7000 + m}
    s.update(kw)
    return s


LAB_INFO = {"ts_us": 5000, "pwm_max": 400, "acc_lsb": f32(0.122e-3 * 9.80665),
            "gyro_lsb": f32(35.0e-3 * 0.01745329), "rad_per_count": f32(2 * math.pi / 1322.0),
            "design_id": bytes.fromhex("0123456789abcdef")}

SAMPLES = [
    sample(0),
    {"seq": 65535, "life": 6, "mode": 255, "fault": 0xFF, "enc_left": -2**31,
     "enc_right": 2**31 - 1, "acc_raw": (-32768, 32767, -1), "gyro_raw": (32767, -32768, 0),
     "duty_l": -32768, "duty_r": 32767, "v_bus_mv": 65535, "overruns": 65535,
     "cycles": 65535},
    {"seq": 0, "life": 0, "mode": 0, "fault": 0, "enc_left": -1, "enc_right": 0,
     "acc_raw": (0, 0, 0), "gyro_raw": (-1, -1, -1), "duty_l": -400, "duty_r": 400,
     "v_bus_mv": 0, "overruns": 1, "cycles": 0},
    sample(1234, enc_left=-123456789, enc_right=987654321, life=4, fault=0x14),
]
INFOS = [
    LAB_INFO,
    {"ts_us": 2**32 - 1, "pwm_max": 65535, "acc_lsb": -0.0, "gyro_lsb": f32(-3.4e38),
     "rad_per_count": f32(1e-38), "design_id": bytes(range(0xF8, 0x100))},
]


# --------------------------------------------------------------------------- host build
def _c_float(x: float) -> str:
    return f"{x.hex()}f" if x != 0 or math.copysign(1, x) > 0 else "-0.0f"


def _runner_c(extra_crc: bytes) -> str:
    lines = ['#include <stdio.h>', '#include "balbot_telemetry.h"', "",
             "static void dump(const uint8_t *b, uint8_t n)", "{", "    uint8_t k;",
             '    printf("%u ", (unsigned)n);', "    for (k = 0; k < n; ++k) {",
             '        printf("%02x", (unsigned)b[k]);', "    }", '    printf("\\n");', "}", "",
             f"static const uint8_t data[{len(extra_crc)}] = {{"
             + ", ".join(str(b) for b in extra_crc) + "};", "",
             "int main(void)", "{", "    uint8_t buf[BALBOT_TELEMETRY_MAX + 1];",
             "    uint16_t n;", "    balbot_telemetry_t t;", "    balbot_telemetry_info_t i;",
             '    printf("%u %u %u %u\\n", (unsigned)BALBOT_TELEMETRY_SAMPLE_LEN,'
             " (unsigned)BALBOT_TELEMETRY_INFO_LEN, (unsigned)BALBOT_TELEMETRY_MAX,"
             " (unsigned)BALBOT_LIFE_IMU_FAULT);"]
    for s in SAMPLES:
        lines += ["    memset(&t, 0x55, sizeof t);",  # padding garbage must not leak
                  f"    t.seq = {s['seq']}u; t.life = {s['life']}u; t.mode = {s['mode']}u;"
                  f" t.fault = {s['fault']}u;",
                  f"    t.enc_left = (int32_t){s['enc_left']}LL;"
                  f" t.enc_right = (int32_t){s['enc_right']}LL;"]
        for name in ("acc_raw", "gyro_raw"):
            for k, v in enumerate(s[name]):
                lines.append(f"    t.{name}[{k}] = (int16_t){v};")
        lines += [f"    t.duty_l = (int16_t){s['duty_l']}; t.duty_r = (int16_t){s['duty_r']};",
                  f"    t.v_bus_mv = {s['v_bus_mv']}u; t.overruns = {s['overruns']}u;"
                  f" t.cycles = {s['cycles']}u;",
                  "    dump(buf, balbot_telemetry_sample(buf, &t));"]
    for info in INFOS:
        lines += ["    memset(&i, 0x55, sizeof i);",
                  f"    i.ts_us = {info['ts_us']}UL; i.pwm_max = {info['pwm_max']}u;",
                  f"    i.acc_lsb = {_c_float(info['acc_lsb'])};"
                  f" i.gyro_lsb = {_c_float(info['gyro_lsb'])};"
                  f" i.rad_per_count = {_c_float(info['rad_per_count'])};",
                  f"    (void)balbot_telemetry_design_id(i.design_id,"
                  f' "{info["design_id"].hex().upper()}00ffee");',
                  "    dump(buf, balbot_telemetry_info(buf, &i));"]
    for text in ("0123456789abcdef0123", "0123456789abcdeX", "01", ""):
        lines += [f'    n = balbot_telemetry_design_id(i.design_id, "{text}");',
                  "    dump(i.design_id, 8);", '    printf("id %u\\n", (unsigned)n);']
    lines += ['    printf("check %04x\\n", (unsigned)balbot_telemetry_crc('
              '(const uint8_t *)"123456789", 9));',
              f"    for (n = 0; n <= {len(extra_crc)}; ++n) {{",
              '        printf("crc %04x\\n", (unsigned)balbot_telemetry_crc(data,'
              " (uint8_t)n));", "    }", "    return 0;", "}", ""]
    return "\n".join(lines)


CRC_DATA = bytes(random.Random(25).randrange(256) for _ in range(255))


@pytest.fixture(scope="module")
def host_output(tmp_path_factory) -> list[str]:
    """The runner's output, built as C99 and as C++17: the two must agree."""
    need("gcc", "g++")
    folder = tmp_path_factory.mktemp("telemetry_host")
    (folder / "balbot_telemetry.h").write_text(HEADER.read_text())
    (folder / "runner.c").write_text(_runner_c(CRC_DATA))
    (folder / "runner.cpp").write_text(_runner_c(CRC_DATA))
    outs = []
    for cc, std, src in (("gcc", "-std=c99", "runner.c"), ("g++", "-std=c++17", "runner.cpp")):
        subprocess.run([cc, std, *WARN, "-O2", "-o", f"{src}.exe", src], cwd=folder, check=True,
                       capture_output=True, text=True)
        outs.append(subprocess.run([str(folder / f"{src}.exe")], check=True,
                                   capture_output=True, text=True).stdout)
    assert outs[0] == outs[1], "the C and C++ builds encode differently"
    return outs[0].splitlines()


def _frames(lines: list[str]) -> list[bytes]:
    out = []
    for line in lines:
        n, hexes = line.split(" ")
        assert int(n) == len(hexes) // 2
        out.append(bytes.fromhex(hexes))
    return out


def test_the_header_sizes_are_the_decoders(host_output):
    assert host_output[0].split() == ["41", "32", "41", "6"]
    assert (tm.SAMPLE_PAYLOAD + 6, tm.INFO_PAYLOAD + 6, tm.MAX_FRAME) == (41, 32, 41)


def test_c_frames_equal_the_independent_encoder(host_output):
    c = _frames(host_output[1:1 + len(SAMPLES) + len(INFOS)])
    expected = [sample_bytes(s) for s in SAMPLES] + [info_bytes(i) for i in INFOS]
    assert [f.hex() for f in c] == [f.hex() for f in expected]
    for f in c:  # the CRC, little-endian, is binascii's over type..payload
        assert struct.unpack("<H", f[-2:])[0] == binascii.crc_hqx(f[2:-2], 0xFFFF)
        assert f[:2] == b"\xa5\x5a" and f[3] == len(f) - 6


def test_the_decoder_returns_the_c_structs_exactly(host_output):
    c = b"".join(_frames(host_output[1:1 + len(SAMPLES) + len(INFOS)]))
    frames, stats = tm.decode_stream(c)
    assert (stats.samples, stats.infos, stats.crc_errors, stats.dropped_bytes) == (4, 2, 0, 0)
    got = [f for f in frames if isinstance(f, tm.SampleFrame)]
    for f, s in zip(got, SAMPLES, strict=True):
        assert {k: getattr(f, k) for k in s} == {k: tuple(v) if isinstance(v, tuple) else v
                                                 for k, v in s.items()}
    infos = [f for f in frames if isinstance(f, tm.InfoFrame)]
    for f, i in zip(infos, INFOS, strict=True):
        assert (f.ts_us, f.pwm_max, f.design_id) == (i["ts_us"], i["pwm_max"], i["design_id"])
        for k in ("acc_lsb", "gyro_lsb", "rad_per_count"):  # float32 bits exactly
            assert struct.pack("<f", getattr(f, k)) == struct.pack("<f", i[k]), k
    assert infos[0].ts == pytest.approx(0.005, rel=1e-12)


def test_the_design_id_parser(host_output):
    rest = host_output[1 + len(SAMPLES) + len(INFOS):]
    ids = [(bytes.fromhex(rest[k].split()[1]), rest[k + 1]) for k in range(0, 8, 2)]
    assert ids == [(bytes.fromhex("0123456789abcdef"), "id 1"), (bytes(8), "id 0"),
                   (bytes(8), "id 0"), (bytes(8), "id 0")]


def test_the_c_crc_is_crc16_ccitt_false(host_output):
    lines = [line for line in host_output if line.startswith(("check", "crc"))]
    assert lines[0] == "check 29b1"  # the catalogue's check value of CRC-16/CCITT-FALSE
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    got = [int(line.split()[1], 16) for line in lines[1:]]
    assert got == [binascii.crc_hqx(CRC_DATA[:n], 0xFFFF) for n in range(len(CRC_DATA) + 1)]
    assert tm.crc16(CRC_DATA) == got[-1]


def test_the_header_is_a_plain_template_that_the_prefix_renames(tmp_path):
    text = HEADER.read_text()
    assert text.isascii() and text.endswith("\n") and "\t" not in text and "\r" not in text
    assert template_placeholders(text) == frozenset()  # no ${...}, no stray '$'
    renamed = apply_prefix(text, "robo")
    assert "balbot_" not in renamed.replace("balbot_cli", "") and "BALBOT_" not in renamed
    assert "robo_telemetry_sample" in renamed and "ROBO_TELEMETRY_MAX" in renamed
    need("gcc")
    (tmp_path / "robo_telemetry.h").write_text(renamed)
    (tmp_path / "t.c").write_text('#include "robo_telemetry.h"\nint main(void)\n{\n'
                                  "    uint8_t b[ROBO_TELEMETRY_MAX];\n"
                                  "    robo_telemetry_t t;\n    memset(&t, 0, sizeof t);\n"
                                  "    return robo_telemetry_sample(b, &t) == 41 ? 0 : 1;\n}\n")
    subprocess.run(["gcc", "-std=c99", *WARN, "-o", "t", "t.c"], cwd=tmp_path, check=True,
                   capture_output=True)
    subprocess.run([str(tmp_path / "t")], check=True)


# --------------------------------------------------------------------------- AVR
AVR_BENCH = r"""
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include "balbot_telemetry.h"

static void putch(char c)
{
    while (!(UCSR1A & (1 << UDRE1))) {
    }
    UDR1 = (uint8_t)c;
}

static void putdec(uint16_t v)
{
    char b[6];
    uint8_t n = 0;
    do {
        b[n++] = (char)('0' + v % 10u);
        v = (uint16_t)(v / 10u);
    } while (v);
    while (n) {
        putch(b[--n]);
    }
}

static volatile uint8_t sink;
static balbot_telemetry_t t;
static balbot_telemetry_info_t info;
static uint8_t buf[BALBOT_TELEMETRY_MAX];

int main(void)
{
    uint16_t t0, ds, di;
    uint8_t ns, ni, k;
    UCSR1B = (1 << TXEN1);
    TCCR1A = 0;
    TCCR1B = 1; /* Timer1 at F_CPU: cycle counter */
    t.seq = 1234u;
    t.enc_left = -100000L;
    t.duty_l = -400;
    info.ts_us = 5000u;
    t0 = TCNT1;
    ns = balbot_telemetry_sample(buf, &t);
    ds = (uint16_t)(TCNT1 - t0);
    for (k = 0; k < ns; ++k) {
        sink = buf[k];
    }
    t0 = TCNT1;
    ni = balbot_telemetry_info(buf, &info);
    di = (uint16_t)(TCNT1 - t0);
    for (k = 0; k < ni; ++k) {
        sink = buf[k];
    }
    putch('T'); putch(' '); putdec(ds); putch(' '); putdec(ns); putch(' ');
    putdec(di); putch(' '); putdec(ni); putch('\n');
    cli();
    sleep_enable();
    sleep_cpu();
    return 0;
}
"""

AVR = ["-mmcu=atmega32u4", "-Os", "-DF_CPU=16000000UL"]


def test_the_header_compiles_for_the_atmega32u4_as_c_and_cpp(tmp_path):
    need("avr-gcc", "avr-g++")
    (tmp_path / "balbot_telemetry.h").write_text(HEADER.read_text())
    src = ('#include "balbot_telemetry.h"\n'
           "uint8_t buf[BALBOT_TELEMETRY_MAX];\nbalbot_telemetry_t t;\n"
           "balbot_telemetry_info_t info;\n"
           "uint8_t encode(void)\n{\n"
           '    (void)balbot_telemetry_design_id(info.design_id, "0123456789abcdef");\n'
           "    return (uint8_t)(balbot_telemetry_sample(buf, &t)"
           " + balbot_telemetry_info(buf, &info));\n}\n")
    (tmp_path / "a.c").write_text(src)
    (tmp_path / "a.cpp").write_text(src)
    for cmd in (["avr-gcc", "-std=c99", *AVR, *WARN, "-Wdouble-promotion", "-c", "a.c"],
                ["avr-g++", *AVR, *WARN, "-c", "a.cpp"],
                ["avr-gcc", *AVR, "-Wall", "-Wextra", "-Werror", "-c", "a.c", "-o", "b.o"]):
        done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
        assert done.returncode == 0, f"{' '.join(cmd)}:\n{done.stderr}"


def test_encoding_a_frame_is_cheap_on_the_atmega32u4(tmp_path):
    """Cycles measured in simavr (16 MHz, Timer1 around each call): a sample frame is about
    1,140 cycles (71 us), an info frame about 900, against a control step of ~7,500; the
    oracle for the frames' bytes is the host test above, this holds the cost."""
    need("avr-gcc", "simavr")
    (tmp_path / "balbot_telemetry.h").write_text(HEADER.read_text())
    (tmp_path / "bench.c").write_text(AVR_BENCH)
    subprocess.run(["avr-gcc", "-std=gnu99", *AVR, "-Wall", "-Wextra", "-Werror", "-o",
                    "bench.elf", "bench.c"], cwd=tmp_path, check=True, capture_output=True)
    done = subprocess.run(["simavr", "-m", "atmega32u4", "-f", "16000000", "bench.elf"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", done.stdout + done.stderr)
    m = re.search(r"T (\d+) (\d+) (\d+) (\d+)", text)
    assert m, text
    sample_cycles, n_sample, info_cycles, n_info = (int(g) for g in m.groups())
    assert (n_sample, n_info) == (41, 32)
    # 37 CRC bytes at ~27 cycles and 35 stores: well under the bitwise CRC's ~3,000
    assert 400 < sample_cycles < 1500, sample_cycles
    assert 300 < info_cycles < 1200, info_cycles


# --------------------------------------------------------------------------- resync
def _stream() -> tuple[bytes, list[dict], list[int]]:
    """garbage, good frames, a truncated frame, a flipped bit, a tail; the good samples and
    the seqs lost"""
    rng = random.Random(7)
    garbage = bytes(rng.randrange(256) for _ in range(50))
    fake = b"\xa5\x5a\x01\x23" + bytes(rng.randrange(256) for _ in range(10))  # false sync
    good = [sample(k) for k in range(12)]
    parts = [garbage, fake, info_bytes(LAB_INFO)]
    kept = []
    for k, s in enumerate(good):
        b = sample_bytes(s)
        if k == 4:
            b = b[:20]                         # truncated: the next frame follows
        elif k == 8:
            b = bytearray(b)
            b[17] ^= 0x08                      # one flipped bit in the payload
            b = bytes(b)
        else:
            kept.append(s)
        parts.append(b)
    parts.append(sample_bytes(sample(12))[:30])  # the capture ends inside a frame
    return b"".join(parts), kept, [4, 8]


def test_resync_after_garbage_truncation_and_a_flipped_bit():
    data, kept, _ = _stream()
    frames, stats = tm.decode_stream(data)
    samples = [f for f in frames if isinstance(f, tm.SampleFrame)]
    assert [f.seq for f in samples] == [s["seq"] for s in kept]
    assert [f.enc_left for f in samples] == [s["enc_left"] for s in kept]
    assert stats.infos == 1 and stats.samples == len(kept)
    # the false sync, the truncated frame (its CRC spans the next frame) and the flipped bit
    assert stats.crc_errors == 3
    good = len(info_bytes(LAB_INFO)) + 41 * len(kept)
    assert stats.dropped_bytes == len(data) - good
    assert stats.truncated_bytes == 30
    assert (stats.seq_gaps, stats.lost_samples) == (2, 2)
    assert stats.bytes == len(data)


@pytest.mark.parametrize("chunking", ["bytes", "random"])
def test_feeding_in_pieces_gives_the_same_frames(chunking):
    data, _, _ = _stream()
    whole = tm.decode_stream(data)
    decoder = tm.TelemetryDecoder()
    rng = random.Random(3)
    got, i = [], 0
    while i < len(data):
        n = 1 if chunking == "bytes" else rng.randrange(1, 90)
        got += decoder.feed(data[i:i + n])
        i += n
    log = decoder.finish()
    assert got == whole[0] == list(log.frames)
    assert log.stats == whole[1]


def test_sequence_wraps_without_a_gap_and_time_unwraps():
    seqs = [65533, 65534, 65535, 0, 1, 5]
    data = info_bytes(LAB_INFO) + b"".join(sample_bytes(sample(s)) for s in seqs)
    frames, stats = tm.decode_stream(data)
    assert (stats.seq_gaps, stats.lost_samples) == (1, 3)
    rows = list(csv.DictReader(io.StringIO(tm.to_csv(frames))))
    times = [float(r["time [s]"]) for r in rows]
    assert times == pytest.approx([0, 0.005, 0.010, 0.015, 0.020, 0.040], abs=1e-9)
    assert [int(r["seq"]) for r in rows] == seqs


def test_without_an_info_frame_the_si_columns_are_empty():
    frames, _ = tm.decode_stream(sample_bytes(sample(1)))
    row = next(csv.DictReader(io.StringIO(tm.to_csv(frames))))
    assert row["time [s]"] == row["acc_x [m/s^2]"] == row["voltage_left [V]"] == ""
    assert (row["counts_left"], row["v_bus [V]"], row["duty_left"]) == ("10", "7.200", "199")


# --------------------------------------------------------------------------- balbot log
COLUMNS = ["time [s]", "voltage_left [V]", "voltage_right [V]", "counts_left", "counts_right",
           "wheel_left [rad]", "wheel_right [rad]", "acc_x [m/s^2]", "acc_y [m/s^2]",
           "acc_z [m/s^2]", "gyro_x [rad/s]", "gyro_y [rad/s]", "gyro_z [rad/s]", "v_bus [V]",
           "duty_left", "duty_right", "life", "mode", "fault", "overruns", "cycles", "seq"]


def _capture(n: int = 30) -> tuple[bytes, list[dict]]:
    samples = [sample(k, v_bus_mv=0 if k % 7 == 3 else 7000 + 13 * k) for k in range(n)]
    parts = [b"\x00junk", sample_bytes(samples[0]), info_bytes(LAB_INFO)]  # before the info
    parts += [sample_bytes(s) for s in samples[1:]]
    return b"".join(parts), samples


def _check_csv(text: str, samples: list[dict], info: dict) -> None:
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == COLUMNS
    assert len(rows) == len(samples) + 1
    rel = 1e-6  # 7 significant digits printed
    for k, (row, s) in enumerate(zip(rows[1:], samples, strict=True)):
        r = dict(zip(COLUMNS, row, strict=True))
        assert float(r["time [s]"]) == pytest.approx(k * info["ts_us"] * 1e-6, abs=1e-9)
        for axis, a, g in zip("xyz", s["acc_raw"], s["gyro_raw"], strict=True):
            assert float(r[f"acc_{axis} [m/s^2]"]) == pytest.approx(a * info["acc_lsb"],
                                                                    rel=rel, abs=1e-12)
            assert float(r[f"gyro_{axis} [rad/s]"]) == pytest.approx(g * info["gyro_lsb"],
                                                                     rel=rel, abs=1e-12)
        assert float(r["wheel_left [rad]"]) == pytest.approx(
            s["enc_left"] * info["rad_per_count"], rel=rel, abs=1e-12)
        if s["v_bus_mv"]:
            v = s["v_bus_mv"] / 1000
            assert float(r["v_bus [V]"]) == pytest.approx(v, abs=5e-4)
            assert float(r["voltage_left [V]"]) == pytest.approx(
                s["duty_l"] / info["pwm_max"] * v, rel=rel, abs=1e-12)
            assert float(r["voltage_right [V]"]) == pytest.approx(
                s["duty_r"] / info["pwm_max"] * v, rel=rel, abs=1e-12)
        else:
            assert r["v_bus [V]"] == r["voltage_left [V]"] == r["voltage_right [V]"] == ""
        ints = {"counts_left": "enc_left", "counts_right": "enc_right", "duty_left": "duty_l",
                "duty_right": "duty_r", "life": "life", "mode": "mode", "fault": "fault",
                "overruns": "overruns", "cycles": "cycles", "seq": "seq"}
        assert {c: int(r[c]) for c in ints} == {c: s[f] for c, f in ints.items()}


def test_log_replay_end_to_end(tmp_path, capsys):
    data, samples = _capture()
    (tmp_path / "run.bin").write_bytes(data)
    code = main(["log", "--replay", str(tmp_path / "run.bin"), "-o", str(tmp_path / "run.csv")])
    _, err = capsys.readouterr()
    assert code == 0, err
    _check_csv((tmp_path / "run.csv").read_text(), samples, LAB_INFO)
    assert f"{len(samples)} samples, 1 info frames" in err and "0 CRC errors" in err
    assert "5 bytes dropped" in err                        # the leading junk
    assert "samples without a bus voltage" in err          # said, and the columns empty
    # deterministic: the same text again, and the same as the library's
    assert main(["log", "--replay", str(tmp_path / "run.bin")]) == 0
    assert capsys.readouterr().out == (tmp_path / "run.csv").read_text()
    assert (tmp_path / "run.csv").read_text() == tm.decode_log(data).csv()


# --------------------------------------------------------------------------- a live port
def _writer(master: int, slave: int, data: bytes, errors: list, unplug: bool) -> None:
    """Wait until pyserial has put the pty in raw mode, then send ``data`` (``unplug``: then
    close the pty's master, as a robot unplugged)."""
    try:
        deadline = time.monotonic() + 30
        while termios.tcgetattr(slave)[3] & termios.ICANON:
            if time.monotonic() > deadline:
                raise TimeoutError("the port was never opened")
            time.sleep(0.01)
        time.sleep(0.3)  # pyserial flushes the input after configuring the port
        for k in range(0, len(data), 64):
            os.write(master, data[k:k + 64])
            time.sleep(0.002)
        if unplug:
            time.sleep(0.5)
            os.close(master)
    except Exception as exc:  # pragma: no cover - reported by the test
        errors.append(exc)


@pytest.mark.parametrize("stop", ["duration", "ctrl-c", "unplug"])
def test_log_records_a_pseudo_terminal(tmp_path, capsys, monkeypatch, stop):
    serial = pytest.importorskip("serial")  # a dependency of balbot: installed with it
    data, samples = _capture(40)
    if stop == "ctrl-c":  # Ctrl-C once every byte has arrived (or after 30 s: then it fails)
        real, seen, give_up = serial.Serial.read, [0], time.monotonic() + 30

        def read(self, size=1):
            if seen[0] >= len(data) or time.monotonic() > give_up:
                raise KeyboardInterrupt
            chunk = real(self, size)
            seen[0] += len(chunk)
            return chunk

        monkeypatch.setattr(serial.Serial, "read", read)
    master, slave = pty.openpty()
    errors: list = []
    thread = threading.Thread(target=_writer, args=(master, slave, data, errors,
                                                    stop == "unplug"), daemon=True)
    try:
        thread.start()
        args = ["log", os.ttyname(slave), "-o", str(tmp_path / "run.csv"),
                "--raw", str(tmp_path / "run.bin"), "--baud", "230400"]
        args += ["--duration", "2.5"] if stop == "duration" else []
        code = main(args)
        thread.join(10)
    finally:
        if stop != "unplug":
            os.close(master)
        os.close(slave)
    _, err = capsys.readouterr()
    assert not errors, errors
    assert code == 0, err
    # unplugged: one warning, and what arrived is written
    assert ("stopped recording" in err) == (stop == "unplug"), err
    assert (tmp_path / "run.bin").read_bytes() == data
    _check_csv((tmp_path / "run.csv").read_text(), samples, LAB_INFO)
    assert f"{len(samples)} samples" in err and "0 CRC errors" in err


# --------------------------------------------------------------------------- bad input
@pytest.fixture
def files(tmp_path):
    cap = tmp_path / "cap.bin"
    cap.write_bytes(_capture(3)[0])
    (tmp_path / "text.txt").write_text("time,seq\n0,1\n")
    (tmp_path / "folder").mkdir()
    return tmp_path


BAD = [
    ([], "PORT/--replay"),
    (["/dev/null", "--replay", "{d}/cap.bin"], "PORT/--replay"),
    (["--replay", "{d}/text.txt"], "--replay"),
    (["--replay", "{d}/missing.bin"], "--replay"),
    (["--replay", "{d}/folder"], "--replay"),
    (["--replay", "/dev/zero"], "--replay"),
    (["--replay", "{d}/cap.bin", "--duration", "1"], "--duration"),
    (["--replay", "{d}/cap.bin", "--raw", "{d}/x.bin"], "--raw"),
    (["--replay", "{d}/cap.bin", "--baud", "9600"], "--baud"),
    (["--replay", "{d}/cap.bin", "-o", "{d}/cap.bin"], "-o"),
    (["--replay", "{d}/cap.bin", "-o", "{d}/folder"], "-o"),
    (["--replay", "{d}/cap.bin", "-o", "{d}/nowhere/x.csv"], "-o"),
    (["{d}/nope", "--duration", "0"], "--duration"),
    (["{d}/nope", "--duration", "-1"], "--duration"),
    (["{d}/nope", "--duration", "nan"], "--duration"),
    (["{d}/nope", "--duration", "inf"], "--duration"),
    (["{d}/nope", "--duration", "soon"], "--duration"),
    (["{d}/nope", "--baud", "0"], "--baud"),
    (["{d}/nope", "-o", "{d}/x.csv", "--raw", "{d}/x.csv"], "--raw"),
    (["{d}/nope", "--duration", "1"], "PORT"),          # no such port
    (["{d}/text.txt", "--duration", "1"], "PORT"),      # a file, not a serial port
]


@pytest.mark.parametrize(("args", "option"), BAD, ids=[" ".join(a) or "none" for a, _ in BAD])
def test_bad_input_is_one_line_exit_2_nothing_written(files, capsys, args, option):
    before = sorted(p.name for p in files.iterdir())
    code = main(["log", *(a.format(d=files) for a in args)])
    out, err = capsys.readouterr()
    assert code == 2, err
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("balbot: error: ") and option in err, err
    assert sorted(p.name for p in files.iterdir()) == before
