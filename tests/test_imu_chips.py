"""The IMU chips of the exported sketch: ``[imu] chip`` and its settings, the chip table
(balbot_cli/firmware/imu_chips.py) and the driver ``balbot_imu.h``.

The oracles: the datasheet numbers written out below (ST LSM6DS33 DocID027170, ST LSM6DSO
DS12140, InvenSense RM-MPU-6000A-00 rev 4.2), not imported from the module; a fake I2C
slave in C++ with the chip's register file, against which the generated driver runs on
the host (WHO_AM_I, the configuration writes in order, the data block of ``encode()``
decoded back to the same raw codes, raw x LSB within half an LSB of the SI input); and the
Arduino AVR core, against which the driver must compile for the ATmega32U4.
"""

from __future__ import annotations

import math
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402
from conftest import need  # noqa: E402

from balbot_cli.cli.app import main  # noqa: E402
from balbot_cli.errors import ParameterError  # noqa: E402
from balbot_cli.firmware.c_source import generate_header, generate_imu_header  # noqa: E402
from balbot_cli.firmware.imu_chips import chip_config, decode, encode  # noqa: E402
from balbot_cli.firmware.layout import layout_files  # noqa: E402
from balbot_cli.robot.params import Imu, default_params_text, load_params, parse_params  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BALBOA = ROOT / "params" / "balboa_32u4.toml"
G0 = 9.80665          # standard gravity, the datasheets' g [m/s^2]
DEG = math.pi / 180   # rad per degree

# ----------------------------------------------------------------- the datasheets, by hand
#: LSM6DS33 DocID027170: WHO_AM_I 0Fh = 69h; SA0 low 6Ah, high 6Bh; OUTX_L_G 22h .. OUTZ_H_XL
#: 2Dh (gyro x, y, z, accelerometer x, y, z, low byte first); Table 3 sensitivities.
#: LSM6DSO DS12140: WHO_AM_I 0Fh = 6Ch, otherwise the same map; gyro +-250 instead of 245.
#: MPU-6050 RM-MPU-6000A-00: WHO_AM_I 75h = 68h; AD0 low 68h, high 69h; ACCEL_XOUT_H 3Bh ..
#: GYRO_ZOUT_L 48h (accelerometer, temperature, gyro, high byte first).
DATASHEET = {
    "lsm6ds33": dict(who=(0x0F, 0x69), addresses=(0x6A, 0x6B), default=0x6B, data=(0x22, 12),
                     big_endian=False, acc=(6, "mg"), gyro=(0, "mdps"),
                     acc_sens={2: 0.061, 4: 0.122, 8: 0.244, 16: 0.488},
                     gyro_sens={125: 4.375, 245: 8.75, 500: 17.50, 1000: 35.0, 2000: 70.0},
                     rates=[12.5, 26, 52, 104, 208, 416, 833, 1660]),
    "lsm6dso": dict(who=(0x0F, 0x6C), addresses=(0x6A, 0x6B), default=0x6B, data=(0x22, 12),
                    big_endian=False, acc=(6, "mg"), gyro=(0, "mdps"),
                    acc_sens={2: 0.061, 4: 0.122, 8: 0.244, 16: 0.488},
                    gyro_sens={125: 4.375, 250: 8.75, 500: 17.50, 1000: 35.0, 2000: 70.0},
                    rates=[12.5, 26, 52, 104, 208, 416, 833, 1660, 3330, 6660]),
    "mpu6050": dict(who=(0x75, 0x68), addresses=(0x68, 0x69), default=0x68, data=(0x3B, 14),
                    big_endian=True, acc=(0, "LSB/g"), gyro=(8, "LSB/dps"),
                    acc_sens={2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0},
                    gyro_sens={250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4},
                    rates=[1000.0 / (1 + d) for d in range(256)]),
}
#: LSM6 FS_XL (CTRL1_XL[3:2]) and FS_G (CTRL2_G[3:2]); +-125 dps is FS_125 (CTRL2_G bit 1)
FS_XL = {2: 0b00, 16: 0b01, 4: 0b10, 8: 0b11}
FS_G = {245: 0b00, 250: 0b00, 500: 0b01, 1000: 0b10, 2000: 0b11}
#: MPU-6050 CONFIG table: accelerometer bandwidth [Hz] -> (DLPF_CFG, gyro bandwidth [Hz])
DLPF = {184: (1, 188), 94: (2, 98), 44: (3, 42), 21: (4, 20), 10: (5, 10), 5: (6, 5)}


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def lsb(chip: str, acc_g: float, gyro_dps: float) -> tuple[float, float]:
    """(m/s^2, rad/s) per LSB from the datasheet tables above, as float32."""
    d = DATASHEET[chip]
    if chip == "mpu6050":
        return f32(G0 / d["acc_sens"][acc_g]), f32(DEG / d["gyro_sens"][gyro_dps])
    return f32(d["acc_sens"][acc_g] * 1e-3 * G0), f32(d["gyro_sens"][gyro_dps] * 1e-3 * DEG)


def expected_writes(chip: str, acc_g: float, gyro_dps: float, rate: float,
                    acc_bw: float = 94) -> list[tuple[int, int]]:
    """The configuration writes, from the datasheets' register descriptions."""
    if chip == "mpu6050":
        div = round(1000.0 / rate) - 1
        afs = [2, 4, 8, 16].index(acc_g)
        fs = [250, 500, 1000, 2000].index(gyro_dps)
        return [(0x6B, 0x01), (0x19, div), (0x1A, DLPF[acc_bw][0]), (0x1B, fs << 3),
                (0x1C, afs << 3)]
    odr = DATASHEET[chip]["rates"].index(rate) + 1  # 0001: 12.5 Hz ... 1010: 6.66 kHz
    g = (0b10 if gyro_dps == 125 else FS_G[gyro_dps] << 2)
    return [(0x12, 0x44), (0x10, odr << 4 | FS_XL[acc_g] << 2), (0x11, odr << 4 | g)]


def imu(chip: str, acc_g: float = 8, gyro_dps: float = 1000, rate: float | None = None,
        **extra) -> Imu:
    bw_a, bw_g = (94, 98) if chip == "mpu6050" else (104, 104)
    bw_a = extra.pop("acc_bw", bw_a)
    bw_g = extra.pop("gyro_bw", DLPF[bw_a][1] if chip == "mpu6050" else bw_g)
    data = {"position": [0, 0, 0.02], "chip": chip,
            "accelerometer": {"bits": 16, "full_scale": f"{acc_g} g0", "bandwidth": bw_a,
                              "noise_density": 1e-3},
            "gyroscope": {"bits": 16, "full_scale": f"{gyro_dps} deg/s", "bandwidth": bw_g,
                          "noise_density": 1e-4}, **extra}
    if rate is not None:
        data["output_rate"] = rate
    return Imu.model_validate(data)


ALL_SCALES = [(c, a, g) for c, d in DATASHEET.items() for a in d["acc_sens"]
              for g in d["gyro_sens"]]


# ----------------------------------------------------------------- (a) the chip table
@pytest.mark.parametrize(("chip", "acc_g", "gyro_dps"), ALL_SCALES)
def test_every_full_scale_has_the_datasheet_sensitivity_and_register_bits(chip, acc_g,
                                                                          gyro_dps):
    rate = 208 if chip != "mpu6050" else 500
    cfg = chip_config(imu(chip, acc_g, gyro_dps, rate))
    d = DATASHEET[chip]
    a, g = lsb(chip, acc_g, gyro_dps)
    assert (cfg.acc_lsb, cfg.gyro_lsb) == (a, g)  # the same float32, bit for bit
    assert (cfg.whoami_reg, cfg.whoami) == d["who"]
    assert (cfg.data_reg, cfg.data_len) == d["data"] and cfg.big_endian == d["big_endian"]
    assert cfg.address == d["default"]
    assert list(cfg.writes) == expected_writes(chip, acc_g, gyro_dps, rate)
    assert cfg.odr_hz == pytest.approx(rate, rel=1e-12)


def test_literal_register_values():
    """A few settings worked out by hand from the register tables (the old sketch wrote
    CTRL1_XL = CTRL2_G = 0x58 for 208 Hz, +-4 g, +-1000 dps)."""
    assert chip_config(imu("lsm6ds33", 4, 1000, 208)).writes == (
        (0x12, 0x44), (0x10, 0x58), (0x11, 0x58))
    assert chip_config(imu("lsm6ds33", 8, 1000, 208)).writes[1:] == ((0x10, 0x5C), (0x11, 0x58))
    assert chip_config(imu("lsm6ds33", 2, 125, 104)).writes[1:] == ((0x10, 0x40), (0x11, 0x42))
    assert chip_config(imu("lsm6dso", 16, 2000, 6660)).writes[1:] == ((0x10, 0xA4), (0x11, 0xAC))
    assert chip_config(imu("mpu6050", 16, 250, 1000)).writes == (
        (0x6B, 0x01), (0x19, 0x00), (0x1A, 0x02), (0x1B, 0x00), (0x1C, 0x18))
    assert chip_config(imu("mpu6050", 2, 2000, 200, acc_bw=44)).writes == (
        (0x6B, 0x01), (0x19, 0x04), (0x1A, 0x03), (0x1B, 0x18), (0x1C, 0x00))


def test_lsm6ds33_at_1000_dps_is_35_mdps_not_2_full_scale_over_2_to_the_16():
    cfg = chip_config(imu("lsm6ds33", 8, 1000, 208))
    assert cfg.gyro_lsb == pytest.approx(35e-3 * DEG, rel=1e-7)
    assert cfg.gyro_lsb / (2 * 1000 * DEG / 65536) == pytest.approx(35 / 30.517578125, rel=1e-7)


def test_presets_carry_their_chips(lab):
    lab_cfg = chip_config(lab.robot.imu)
    assert (lab_cfg.name, lab_cfg.address, lab_cfg.odr_hz) == ("mpu6050", 0x68, 1000.0)
    assert dict(lab_cfg.writes)[0x1A] == 2  # DLPF_CFG 2: 94 Hz / 98 Hz, as the file says
    b = chip_config(load_params(BALBOA).robot.imu)
    assert (b.name, b.address, b.odr_hz) == ("lsm6ds33", 0x6B, 208.0)
    assert (b.acc_lsb, b.gyro_lsb) == lsb("lsm6ds33", 8, 1000)


@pytest.mark.parametrize("chip", DATASHEET)
def test_encode_decode_round_trip_and_byte_order(chip):
    cfg = chip_config(imu(chip, 8, 1000))
    acc, gyro = (1.0, -2.0, 9.80665), (0.1, -0.2, 0.0)
    block = encode(cfg, acc, gyro)
    reg0, n = DATASHEET[chip]["data"]
    assert sorted(block) == list(range(reg0, reg0 + n))
    data = bytes(block[reg0 + i] for i in range(n))
    a_raw, g_raw = decode(cfg, data)
    a_lsb, g_lsb = lsb(chip, 8, 1000)
    assert a_raw == [math.floor(v / a_lsb + 0.5) for v in acc]
    assert g_raw == [math.floor(v / g_lsb + 0.5) for v in gyro]
    # the byte order by hand: accelerometer z (a positive code) at its datasheet address
    z = a_raw[2]
    if chip == "mpu6050":  # ACCEL_ZOUT_H 3Fh, ACCEL_ZOUT_L 40h; TEMP_OUT 41h/42h: 25 deg C
        assert (block[0x3F], block[0x40]) == (z >> 8, z & 0xFF)
        temp = struct.unpack(">h", bytes([block[0x41], block[0x42]]))[0]
        assert temp / 340 + 36.53 == pytest.approx(25.0, abs=0.5 / 340)
    else:  # OUTZ_L_XL 2Ch, OUTZ_H_XL 2Dh
        assert (block[0x2C], block[0x2D]) == (z & 0xFF, z >> 8)
    # beyond the range: clipped to int16
    big = encode(cfg, (1e6, -1e6, 0.0), (0.0, 0.0, 0.0))
    assert decode(cfg, bytes(big[reg0 + i] for i in range(n)))[0][:2] == [32767, -32768]


# ----------------------------------------------------------------- [imu] in the file
LAB_TEXT = default_params_text()


def _refused(text: str) -> str:
    with pytest.raises(ParameterError) as info:
        parse_params(text.encode(), source="t.toml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(("old", "new", "expected"), [
    ('chip = "mpu6050"', 'chip = "bmi160"', "t.toml: imu.chip: must be one of 'lsm6ds33',"
                                            " 'lsm6dso' or 'mpu6050' (got 'bmi160')"),
    ("address = 0x68", "address = 0x6B", "t.toml: imu.address: the InvenSense MPU-6050"
                                         " answers at 0x68 or 0x69, got 0x6b"),
    ('full_scale = "16 g0"', 'full_scale = "10 g0"',
     "t.toml: imu.accelerometer.full_scale: the InvenSense MPU-6050 measures +-2, 4, 8 or 16"
     " g0"),
    ('full_scale = "250 deg/s"', 'full_scale = "245 deg/s"',
     "t.toml: imu.gyroscope.full_scale: the InvenSense MPU-6050 measures +-250, 500, 1000 or"
     " 2000 deg/s"),
    ("bits = 16\nfull_scale = \"16 g0\"", "bits = 12\nfull_scale = \"16 g0\"",
     "t.toml: imu.accelerometer.bits: the InvenSense MPU-6050 outputs 16-bit codes"),
    ('output_rate = "1 kHz"', 'output_rate = "300 Hz"',
     "t.toml: imu.output_rate: the InvenSense MPU-6050 outputs at 1 kHz / (1 + SMPLRT_DIV)"),
    ('bandwidth = "94 Hz"', 'bandwidth = "100 Hz"', "t.toml: imu.accelerometer.bandwidth: the"
                                                    " MPU-6050's low-pass (DLPF_CFG 1..6) has"
                                                    " 184, 94, 44, 21, 10 or 5 Hz"),
    ('bandwidth = "94 Hz"', 'bandwidth = "260 Hz"', "8 kHz: not supported"),
    ('bandwidth = "98 Hz"', 'bandwidth = "94 Hz"', "t.toml: imu.gyroscope.bandwidth: the"
                                                   " MPU-6050's DLPF_CFG 2 (accelerometer 94"
                                                   " Hz) gives the gyro 98 Hz"),
])
def test_chip_settings_are_refused_naming_the_key_and_the_accepted_values(old, new, expected):
    assert old in LAB_TEXT
    msg = _refused(LAB_TEXT.replace(old, new, 1))
    assert expected in msg, msg


def test_lsm6_rates_and_addresses():
    text = BALBOA.read_text()
    for rate in ("12.5 Hz", "1.66 kHz", "104 Hz"):
        parse_params(text.replace('output_rate = "208 Hz"', f'output_rate = "{rate}"')
                     .encode())
    msg = _refused(text.replace('output_rate = "208 Hz"', 'output_rate = "3330 Hz"'))
    assert "imu.output_rate: the ST LSM6DS33 outputs at 12.5, 26, 52, 104, 208, 416, 833 or" \
           " 1660 Hz" in msg
    parse_params(text.replace('output_rate = "208 Hz"', 'output_rate = "3330 Hz"')
                 .replace('chip = "lsm6ds33"', 'chip = "lsm6dso"').encode())
    assert chip_config(imu("lsm6dso", address=0x6A)).address == 0x6A
    msg = _refused(text.replace("address = 0x6B", "address = 0x68"))
    assert "imu.address: the ST LSM6DS33 answers at 0x6A or 0x6B, got 0x68" in msg
    msg = _refused(text.replace('chip = "lsm6ds33"', ""))
    assert "imu.address: needs imu.chip" in msg


def test_a_file_without_a_chip_loads_but_the_sketch_layouts_refuse_it(tmp_path, capsys):
    text = LAB_TEXT.replace('chip = "mpu6050"', "").replace("address = 0x68", "")
    path = tmp_path / "nochip.toml"
    path.write_text(text)
    assert load_params(path).robot.imu.chip is None
    assert main(["export-controller", str(path), "-o", str(tmp_path / "plain")]) == 0
    capsys.readouterr()
    for layout in ("arduino", "platformio"):
        out = tmp_path / layout
        assert main(["export-controller", str(path), "-o", str(out), "--layout", layout]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "imu.chip: missing" in err, err
        assert '"lsm6ds33", "lsm6dso", "mpu6050"' in err and not out.exists()


def test_layouts_place_the_driver_next_to_the_sketch_with_the_prefix(lab_fw):
    bundle = lab_fw[1]
    arduino = layout_files(bundle, "{}", "arduino", "robo")
    pio = layout_files(bundle, "{}", "platformio", "robo")
    assert "examples/Balance/robo_imu.h" in arduino and "src/robo_imu.h" in pio
    assert "balbot_imu.h" not in " ".join(layout_files(bundle, "{}", "plain"))
    text = arduino["examples/Balance/robo_imu.h"]
    assert text == pio["src/robo_imu.h"]
    assert "robo_imu_init(void)" in text and "ROBO_IMU_ACC_LSB" in text
    assert not re.search(r"\bBALBOT_|\bbalbot_(?!cli)", text)


# ----------------------------------------------------------------- battery sense macros
def _macro(text: str, name: str) -> str | None:
    m = re.search(rf"^#define {name} (\S+)", text, re.M)
    return None if m is None else m.group(1)


def test_gains_header_carries_the_battery_sense(lab, lab_fw):
    text = generate_header(lab_fw[1])
    assert _macro(text, "BALBOT_VBUS_PIN") == "A1"
    assert float(_macro(text, "BALBOT_VBUS_DIVIDER").rstrip("f")) == 3.0
    assert float(_macro(text, "BALBOT_VBUS_CUTOFF").rstrip("f")) == pytest.approx(9.9, rel=1e-7)
    assert "[battery] sense" in text and "[battery] divider" in text
    nosense = parse_params(LAB_TEXT.replace('sense = "A1"\n', "").replace("divider = 3\n", "")
                           .replace('cutoff = "9.9 V"', "").encode()).robot
    text = generate_header(lab_fw[1], robot=nosense)
    assert _macro(text, "BALBOT_VBUS_PIN") is None and "BALBOT_VBUS_PIN: not defined" in text
    assert _macro(text, "BALBOT_VBUS_DIVIDER") == "0.0f"
    assert _macro(text, "BALBOT_VBUS_CUTOFF") == "0.0f"


# ----------------------------------------------------------------- the simulator
def test_simulator_quantizes_with_the_chips_sensitivity(lab):
    from balbot_cli.robot.model import build_model
    from balbot_cli.sim.simulate import sensor_model

    plant = build_model(lab).plant
    sm = sensor_model(lab.robot, plant)
    assert (sm.acc_lsb, sm.gyro_lsb) == lsb("mpu6050", 16, 250)
    b = load_params(BALBOA)
    sm = sensor_model(b.robot, build_model(b).plant)
    assert (sm.acc_lsb, sm.gyro_lsb) == lsb("lsm6ds33", 8, 1000)
    nochip = parse_params(LAB_TEXT.replace('chip = "mpu6050"', "")
                          .replace("address = 0x68", "").encode())
    sm = sensor_model(nochip.robot, plant)
    assert sm.gyro_lsb == pytest.approx(2 * 250 * DEG / 2 ** 16, rel=1e-15)


# ----------------------------------------------------------------- (b), (c) the C driver
FAKE_WIRE = r"""
#ifndef FAKE_WIRE_H
#define FAKE_WIRE_H
#include <stdint.h>
#include <stddef.h>
/* A register-file I2C slave behind Arduino's TwoWire interface: a write transaction sets
   the register pointer with its first byte and writes the rest from there; a read returns
   registers from the pointer on, auto-incrementing (on the LSM6 only with CTRL3_C IF_INC). */
class TwoWire {
public:
    uint8_t regs[256];
    uint8_t slave;          /* the chip's address */
    uint8_t ptr;
    int lsm6;               /* 1: auto-increment needs CTRL3_C (0x12) bit 2 */
    int readonly_reg;       /* writes to it are ACKed but ignored (WHO_AM_I, a stuck reg) */
    int nack_reg;           /* a data byte for it is NACKed */
    int short_read;         /* requestFrom delivers one byte less */
    uint8_t addr, tx[32], rx[32];
    int tx_n, rx_n, rx_i;
    int log_reg[64], log_val[64], log_n;
    TwoWire() : slave(0), ptr(0), lsm6(0), readonly_reg(-1), nack_reg(-1), short_read(0),
                addr(0), tx_n(0), rx_n(0), rx_i(0), log_n(0) {
        for (int i = 0; i < 256; ++i) regs[i] = 0;
    }
    void beginTransmission(uint8_t a) { addr = a; tx_n = 0; }
    size_t write(uint8_t b) { if (tx_n < 32) tx[tx_n++] = b; return 1; }
    uint8_t endTransmission(uint8_t stop = 1) {
        (void)stop;
        if (addr != slave) return 2;                 /* address NACK */
        if (tx_n == 0) return 0;
        ptr = tx[0];
        for (int i = 1; i < tx_n; ++i) {
            if (ptr == nack_reg) return 3;           /* data NACK */
            if (log_n < 64) { log_reg[log_n] = ptr; log_val[log_n] = tx[i]; ++log_n; }
            if (ptr != readonly_reg) regs[ptr] = tx[i];
            ptr = (uint8_t)(ptr + 1);
        }
        return 0;
    }
    uint8_t requestFrom(uint8_t a, uint8_t n) {
        rx_n = rx_i = 0;
        if (a != slave) return 0;
        const int inc = !lsm6 || (regs[0x12] & 0x04);
        for (int i = 0; i < n && i < 32; ++i) {
            rx[rx_n++] = regs[ptr];
            if (inc) ptr = (uint8_t)(ptr + 1);
        }
        if (short_read && rx_n > 0) --rx_n;
        return (uint8_t)rx_n;
    }
    int available(void) { return rx_n - rx_i; }
    int read(void) { return rx_i < rx_n ? rx[rx_i++] : -1; }
};
extern TwoWire Wire;
#endif
"""

HOST_MAIN = r"""
#include <stdio.h>
#include <string.h>
#include <stdlib.h>
#include "Wire.h"
#include "balbot_imu.h"
TwoWire Wire;
/* argv: scenario (ok, badwho, nack, stuck, absent, short), register for nack/stuck.
   stdin: one data block a line (hex bytes).  Prints the init result and the writes, then
   per block the read result, the raw codes and raw x LSB. */
int main(int argc, char **argv)
{
    const char *sc = argc > 1 ? argv[1] : "ok";
    const int reg = argc > 2 ? (int)strtol(argv[2], 0, 0) : -1;
    Wire.slave = SLAVE_ADDR;
    Wire.lsm6 = IS_LSM6;
    Wire.regs[0x12] = 0x04;                 /* LSM6 CTRL3_C reset value: IF_INC */
    Wire.regs[WHO_REG] = WHO_VAL;
    Wire.readonly_reg = WHO_REG;
    if (!strcmp(sc, "badwho")) Wire.regs[WHO_REG] = (uint8_t)(WHO_VAL ^ 0x01);
    if (!strcmp(sc, "nack")) Wire.nack_reg = reg;
    if (!strcmp(sc, "stuck")) Wire.readonly_reg = reg;
    if (!strcmp(sc, "absent")) Wire.slave = (uint8_t)(SLAVE_ADDR + 1);
    printf("INIT %d", (int)balbot_imu_init());
    for (int i = 0; i < Wire.log_n; ++i) printf(" %02X=%02X", Wire.log_reg[i], Wire.log_val[i]);
    printf("\n");
    if (!strcmp(sc, "short")) Wire.short_read = 1;
    char line[256];
    while (fgets(line, sizeof line, stdin)) {
        char *p = line;
        for (int i = 0; i < DATA_LEN; ++i) Wire.regs[DATA_REG + i] = (uint8_t)strtol(p, &p, 16);
        int16_t a[3] = {0x5555, 0x5555, 0x5555}, g[3] = {0x5555, 0x5555, 0x5555};
        const int ok = balbot_imu_read(a, g);
        printf("READ %d %d %d %d %d %d %d", ok, a[0], a[1], a[2], g[0], g[1], g[2]);
        for (int i = 0; i < 3; ++i) printf(" %.9g", (double)((float)a[i] * BALBOT_IMU_ACC_LSB));
        for (int i = 0; i < 3; ++i) printf(" %.9g", (double)((float)g[i] * BALBOT_IMU_GYRO_LSB));
        printf("\n");
    }
    return 0;
}
"""

#: chip, accelerometer [g], gyro [deg/s], rate [Hz]: the presets' settings and others
HOST_CASES = [("lsm6ds33", 8, 1000, 208), ("lsm6ds33", 2, 125, 104), ("lsm6dso", 16, 2000, 6660),
              ("lsm6dso", 4, 250, 52), ("mpu6050", 16, 250, 1000), ("mpu6050", 2, 2000, 200)]


def _host(tmp_path: Path, cfg, bundle) -> Path:
    need("g++")
    (tmp_path / "Wire.h").write_text(FAKE_WIRE)
    (tmp_path / "balbot_imu.h").write_text(generate_imu_header(cfg, bundle))
    (tmp_path / "main.cpp").write_text(HOST_MAIN)
    d = DATASHEET[cfg.name]
    defs = [f"-DSLAVE_ADDR=0x{d['default']:02X}", f"-DIS_LSM6={int(cfg.name != 'mpu6050')}",
            f"-DWHO_REG=0x{d['who'][0]:02X}", f"-DWHO_VAL=0x{d['who'][1]:02X}",
            f"-DDATA_REG=0x{d['data'][0]:02X}", f"-DDATA_LEN={d['data'][1]}"]
    subprocess.run(["g++", "-std=gnu++11", "-Wall", "-Wextra", "-Werror", "-O1", f"-I{tmp_path}",
                    *defs, "main.cpp", "-o", "imu_host"], cwd=tmp_path, check=True,
                   capture_output=True, text=True)
    return tmp_path / "imu_host"


def _run(exe: Path, *args: str, blocks: list[bytes] = ()) -> tuple[list[str], list[list[str]]]:
    stdin = "".join(" ".join(f"{b:02X}" for b in blk) + "\n" for blk in blocks)
    out = subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True,
                         check=True, timeout=30).stdout.splitlines()
    assert out[0].startswith("INIT ")
    return out[0].split()[1:], [ln.split()[1:] for ln in out[1:]]


def _samples(chip: str, acc_g: float, gyro_dps: float) -> tuple[np.ndarray, np.ndarray]:
    """SI readings within the full scales (random, seeded), zeros, and the edges.  The
    range is what int16 codes reach: 32767 x 1/16.4 = 1998 deg/s on the MPU-6050 at
    +-2000 dps (and 999 at +-1000), a little below the nominal full scale."""
    rng = np.random.default_rng(25)
    a_lsb, g_lsb = lsb(chip, acc_g, gyro_dps)
    a_fs, g_fs = min(acc_g * G0, 32767 * a_lsb), min(gyro_dps * DEG, 32767 * g_lsb)
    acc = rng.uniform(-a_fs, a_fs, (40, 3))
    gyro = rng.uniform(-g_fs, g_fs, (40, 3))
    acc[0], gyro[0] = 0.0, 0.0
    acc[1], gyro[1] = (a_fs * 0.999, -a_fs * 0.999, 1e-4), (g_fs * 0.999, -g_fs * 0.999, -1e-5)
    return acc, gyro


@pytest.mark.parametrize(("chip", "acc_g", "gyro_dps", "rate"), HOST_CASES,
                         ids=[f"{c}-{a}g-{g}dps" for c, a, g, _ in HOST_CASES])
def test_driver_against_a_fake_chip(tmp_path, lab_fw, chip, acc_g, gyro_dps, rate):
    acc_bw = 44 if (chip, rate) == ("mpu6050", 200) else 94
    cfg = chip_config(imu(chip, acc_g, gyro_dps, rate, acc_bw=acc_bw))
    exe = _host(tmp_path, cfg, lab_fw[1])
    acc, gyro = _samples(chip, acc_g, gyro_dps)
    reg0, n = DATASHEET[chip]["data"]
    blocks = []
    for a, g in zip(acc, gyro, strict=True):
        blk = encode(cfg, a, g)
        blocks.append(bytes(blk[reg0 + i] for i in range(n)))
    init, reads = _run(exe, "ok", blocks=blocks)
    # the WHO_AM_I check passed and the writes went out in the datasheet's order and values
    want = expected_writes(chip, acc_g, gyro_dps, rate, acc_bw)
    assert init == ["1", *(f"{r:02X}={v:02X}" for r, v in want)]
    a_lsb, g_lsb = lsb(chip, acc_g, gyro_dps)
    for blk, a, g, row in zip(blocks, acc, gyro, reads, strict=True):
        ok, *vals = row
        raw = [int(v) for v in vals[:6]]
        si = [float(v) for v in vals[6:]]
        a_raw, g_raw = decode(cfg, blk)
        assert ok == "1" and raw == a_raw + g_raw  # C decodes what encode() put on the bus
        # raw x LSB (float32, as the C computes it) within half an LSB of the SI input
        assert np.all(np.abs(np.array(si[:3]) - a) <= 0.5 * a_lsb * (1 + 1e-6)), (si, a)
        assert np.all(np.abs(np.array(si[3:]) - g) <= 0.5 * g_lsb * (1 + 1e-6)), (si, g)


@pytest.mark.parametrize("chip", DATASHEET)
def test_driver_refuses_a_wrong_chip_a_nack_a_stuck_register_and_a_short_read(tmp_path, lab_fw,
                                                                              chip):
    cfg = chip_config(imu(chip, 8, 1000))
    exe = _host(tmp_path, cfg, lab_fw[1])
    reg0, n = DATASHEET[chip]["data"]
    blk = encode(cfg, (1.0, 2.0, 9.8), (0.1, 0.2, 0.3))
    block = bytes(blk[reg0 + i] for i in range(n))
    init, _ = _run(exe, "badwho")
    assert init == ["0"]  # a wrong WHO_AM_I: 0, and nothing written
    last = cfg.writes[-1][0]
    init, _ = _run(exe, "nack", hex(last))
    assert init[0] == "0"
    init, _ = _run(exe, "stuck", hex(last))  # ACKed but reads back the reset value 0
    assert init[0] == "0" and len(init) == 1 + len(cfg.writes)
    init, reads = _run(exe, "absent", blocks=[block])
    assert init == ["0"] and reads == [["0", *["0"] * 12]]  # arrays zeroed
    init, reads = _run(exe, "short", blocks=[block])
    assert init[0] == "1" and reads[0][:7] == ["0", *["0"] * 6]


# ----------------------------------------------------------------- (d) the ATmega32U4
def test_driver_compiles_for_the_32u4_against_the_arduino_core(tmp_path, lab_fw):
    if not shutil.which("avr-g++"):
        pytest.skip("avr-g++ not installed (apt-get install gcc-avr avr-libc)")
    core = fw.ARDUINO_AVR
    if not (core / "cores" / "arduino" / "Arduino.h").is_file():
        pytest.skip(f"the Arduino AVR core is not installed at {core} (arduino-core-avr)")
    inc = [f"-I{core / 'cores' / 'arduino'}", f"-I{core / 'variants' / 'leonardo'}",
           f"-I{core / 'libraries' / 'Wire' / 'src'}", f"-I{tmp_path}"]
    (tmp_path / "use.cpp").write_text(
        "#include <Arduino.h>\n#include \"balbot_imu.h\"\n"
        "void setup() { Wire.begin(); (void)balbot_imu_init(); }\n"
        "void loop() { int16_t a[3], g[3]; if (balbot_imu_read(a, g)) {"
        " volatile float x = a[0] * BALBOT_IMU_ACC_LSB + g[0] * BALBOT_IMU_GYRO_LSB;"
        " (void)x; } }\n")
    for chip in DATASHEET:
        cfg = chip_config(imu(chip, 8, 1000))
        (tmp_path / "balbot_imu.h").write_text(generate_imu_header(cfg, lab_fw[1]))
        subprocess.run(["avr-g++", "-fsyntax-only", "-std=gnu++11", "-Os", "-Wall", "-Wextra",
                        "-Werror", *fw.LEONARDO, *inc, "use.cpp"], cwd=tmp_path, check=True,
                       capture_output=True, text=True)
