"""The IMU chips the exported sketch drives: registers, codes and sensitivities.

One :class:`ImuChipConfig` per robot (:func:`chip_config`, from its ``[imu]`` table): the
I2C address, the WHO_AM_I check, the configuration writes in order, the data block and the
scale of a raw code in SI units.  The template ``templates/balbot_imu.h`` turns it into the
sketch's driver (:func:`balbot_cli.firmware.c_source.generate_imu_header`);
:func:`encode` and :func:`decode` are the chip's data block as the bus carries it, for the
tests' fake I2C slave and for anyone checking a logic-analyser capture.

Sources (the accepted full scales and rates are in
:data:`balbot_cli.robot.params.IMU_CHIPS`, the parameter file's side of the same tables):

* **ST LSM6DS33**, datasheet DocID027170 rev 5: WHO_AM_I (0Fh) = 69h (section 8.3); CTRL1_XL
  (10h) = ODR_XL[3:0] FS_XL[1:0] BW_XL[1:0] (Table 46-48), CTRL2_G (11h) = ODR_G[3:0]
  FS_G[1:0] FS_125 0 (Table 49-51), CTRL3_C (12h) bit 6 BDU, bit 2 IF_INC (Table 52);
  outputs OUTX_L_G (22h) .. OUTZ_H_XL (2Dh), gyro x, y, z then accelerometer x, y, z, each
  16-bit two's complement, low byte first; sensitivities (Table 3): linear acceleration
  0.061 / 0.122 / 0.244 / 0.488 mg/LSB at +-2 / 4 / 8 / 16 g, angular rate 4.375 / 8.75 /
  17.50 / 35 / 70 mdps/LSB at +-125 / 245 / 500 / 1000 / 2000 dps.
* **ST LSM6DSO**, datasheet DS12140 rev 2: WHO_AM_I (0Fh) = 6Ch; the same CTRL1_XL, CTRL2_G,
  CTRL3_C bits (CTRL1_XL bit 1 is LPF2_XL_EN, written 0), the same output block from
  OUTX_L_G (22h) and the same sensitivities (Table 2) at +-125 / 250 / 500 / 1000 / 2000
  dps.
* **InvenSense MPU-6050**, register map RM-MPU-6000A-00 rev 4.2: WHO_AM_I (75h) = 68h
  (section 4.32); PWR_MGMT_1 (6Bh) = 01h: awake, clock from the PLL with the X gyro
  (4.28); SMPLRT_DIV (19h): sample rate = 1 kHz / (1 + SMPLRT_DIV) with the DLPF on (4.2);
  CONFIG (1Ah) = DLPF_CFG (4.3); GYRO_CONFIG (1Bh) = FS_SEL << 3 (4.4); ACCEL_CONFIG (1Ch)
  = AFS_SEL << 3 (4.5); outputs ACCEL_XOUT_H (3Bh) .. GYRO_ZOUT_L (48h): accelerometer x,
  y, z, temperature, gyro x, y, z, each 16-bit two's complement, high byte first
  (4.17-4.19); sensitivities 16384 / 8192 / 4096 / 2048 LSB/g (AFS_SEL 0..3) and 131 / 65.5
  / 32.8 / 16.4 LSB/(deg/s) (FS_SEL 0..3); temperature in deg C = TEMP_OUT / 340 + 36.53.

SI: g0 = 9.80665 m/s^2 per g, pi / 180 rad per degree; the LSBs are kept as the float32
values the C multiplies by.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import ParameterError
from ..robot.params import G0, IMU_CHIP_NAMES, IMU_CHIPS, MPU6050_DLPF, Imu, matching

__all__ = ["ImuChipConfig", "chip_config", "encode", "decode", "TEMP_25C_CODE", "SENSITIVITY"]

#: datasheet sensitivities: chip -> (accelerometer {full scale [g]: mg/LSB or LSB/g},
#: gyroscope {full scale [deg/s]: mdps/LSB or LSB/(deg/s)}, "per LSB" or "LSB per")
_LSM6_ACC = {2.0: 0.061, 4.0: 0.122, 8.0: 0.244, 16.0: 0.488}  # mg/LSB
SENSITIVITY: dict[str, tuple[dict[float, float], dict[float, float], str]] = {
    "lsm6ds33": (_LSM6_ACC, {125.0: 4.375, 245.0: 8.75, 500.0: 17.50, 1000.0: 35.0,
                             2000.0: 70.0}, "mg/LSB, mdps/LSB"),
    "lsm6dso": (_LSM6_ACC, {125.0: 4.375, 250.0: 8.75, 500.0: 17.50, 1000.0: 35.0,
                            2000.0: 70.0}, "mg/LSB, mdps/LSB"),
    "mpu6050": ({2.0: 16384.0, 4.0: 8192.0, 8.0: 4096.0, 16.0: 2048.0},
                {250.0: 131.0, 500.0: 65.5, 1000.0: 32.8, 2000.0: 16.4},
                "LSB/g, LSB/(deg/s)"),
}

#: LSM6 FS_XL[1:0] (CTRL1_XL bits 3:2) by full scale [g]: 00 +-2 g, 01 +-16 g, 10 +-4 g,
#: 11 +-8 g (LSM6DS33 Table 48; LSM6DSO with XL_FS_MODE = 0, the reset value)
_LSM6_FS_XL = {2.0: 0b00, 16.0: 0b01, 4.0: 0b10, 8.0: 0b11}
#: LSM6 FS_G[1:0] (CTRL2_G bits 3:2): 00 +-245 (DS33) / 250 (DSO), 01 +-500, 10 +-1000,
#: 11 +-2000 dps; +-125 dps is FS_125 (CTRL2_G bit 1) = 1 with FS_G = 00
_LSM6_FS_G = {245.0: 0b00, 250.0: 0b00, 500.0: 0b01, 1000.0: 0b10, 2000.0: 0b11}
#: LSM6 ODR_XL / ODR_G [3:0] by rate [Hz] (0000: power-down)
_LSM6_ODR = {12.5: 0b0001, 26.0: 0b0010, 52.0: 0b0011, 104.0: 0b0100, 208.0: 0b0101,
             416.0: 0b0110, 833.0: 0b0111, 1660.0: 0b1000, 3330.0: 0b1001, 6660.0: 0b1010}
#: MPU-6050 AFS_SEL / FS_SEL (bits 4:3 of ACCEL_CONFIG / GYRO_CONFIG)
_MPU_AFS = {2.0: 0, 4.0: 1, 8.0: 2, 16.0: 3}
_MPU_FS = {250.0: 0, 500.0: 1, 1000.0: 2, 2000.0: 3}

#: the MPU-6050's TEMP_OUT for 25 deg C: (25 - 36.53) x 340 = -3920.2, rounded (0xF0B0)
TEMP_25C_CODE = -3920


@dataclass(frozen=True)
class ImuChipConfig:
    """One chip as the robot uses it (registers, the data block, the scale of a code).

    ``writes``: ``(register, value)`` in the order they are written (each read back);
    ``write_notes``: what each one sets, for the C comments.  ``data_reg``, ``data_len``:
    the block read at every sample; ``acc_offset``, ``gyro_offset``: the byte of x in it
    (then y, z); ``big_endian``: high byte first.  ``acc_lsb`` [m/s^2], ``gyro_lsb``
    [rad/s]: one code, as float32.  ``odr_hz``: the output data rate set up.
    """

    name: str
    title: str
    datasheet: str
    address: int
    whoami_reg: int
    whoami: int
    writes: tuple[tuple[int, int], ...]
    write_notes: tuple[str, ...]
    data_reg: int
    data_len: int
    acc_offset: int
    gyro_offset: int
    big_endian: bool
    acc_full_scale_g: float
    gyro_full_scale_dps: float
    acc_sensitivity: float          #: as the datasheet gives it (units: ``sensitivity_units``)
    gyro_sensitivity: float
    sensitivity_units: str
    acc_lsb: float
    gyro_lsb: float
    odr_hz: float
    temp_offset: int | None = None  #: byte of TEMP_OUT_H in the block (MPU-6050)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _index(value: float, accepted: tuple[float, ...], rtol: float = 1e-6) -> int:
    """The index of ``value`` in ``accepted`` (the schema accepted only these)."""
    i = matching(value, accepted, rtol)
    assert i is not None, (value, accepted)
    return i


def _pick(table: dict[float, int], value: float) -> int:
    keys = tuple(table)
    return table[keys[_index(value, keys)]]


def chip_config(imu: Imu) -> ImuChipConfig:
    """The chip configuration of ``[imu]`` (validated by the schema: the full scales and
    the rate are settings the chip has).

    Raises
    ------
    ParameterError
        ``imu.chip`` is not given (the sketch's driver needs it).
    """
    if imu.chip is None:
        raise ParameterError("imu.chip: missing: the exported sketch reads the IMU through"
                             " balbot_imu.h, written for the chip: give [imu] chip = one of "
                             + ", ".join(f'"{c}"' for c in IMU_CHIP_NAMES), key="imu.chip")
    spec = IMU_CHIPS[imu.chip]
    # a sensor the file does not have is still set up (the chip has both), at its widest
    # range; the controller never reads it
    acc_g = (spec.accel_g[_index(imu.accelerometer.full_scale / G0, spec.accel_g)]
             if imu.accelerometer is not None else max(spec.accel_g))
    gyro_dps = (spec.gyro_dps[_index(math.degrees(imu.gyroscope.full_scale), spec.gyro_dps)]
                if imu.gyroscope is not None else max(spec.gyro_dps))
    rate = spec.default_rate_hz if imu.output_rate is None else \
        spec.rates_hz[_index(imu.output_rate, spec.rates_hz, 1e-4)]
    acc_table, gyro_table, units = SENSITIVITY[imu.chip]
    acc_s, gyro_s = acc_table[acc_g], gyro_table[gyro_dps]
    address = imu.i2c_address
    assert address is not None
    if imu.chip == "mpu6050":
        div = _index(rate, spec.rates_hz, 1e-4)
        cfg = imu.dlpf_cfg
        afs, fs = _MPU_AFS[acc_g], _MPU_FS[gyro_dps]
        acc_bw, _, gyro_bw, _ = MPU6050_DLPF[cfg]  # the file's own values where it has them
        acc_bw = imu.accelerometer.bandwidth if imu.accelerometer is not None else acc_bw
        gyro_bw = imu.gyroscope.bandwidth if imu.gyroscope is not None else gyro_bw
        writes: tuple[tuple[int, int], ...] = (
            (0x6B, 0x01), (0x19, div), (0x1A, cfg), (0x1B, fs << 3), (0x1C, afs << 3))
        notes: tuple[str, ...] = (
            "PWR_MGMT_1: awake, clock PLL with X gyro (CLKSEL 1)",
            f"SMPLRT_DIV: {div}, sample rate 1 kHz / (1 + {div}) = {rate:.6g} Hz",
            f"CONFIG: DLPF_CFG {cfg}, accelerometer {acc_bw:g} Hz,"
            f" gyro {gyro_bw:g} Hz",
            f"GYRO_CONFIG: FS_SEL {fs}, +-{gyro_dps:g} deg/s"
            + ("" if imu.gyroscope is not None else " (not used: no [imu.gyroscope])"),
            f"ACCEL_CONFIG: AFS_SEL {afs}, +-{acc_g:g} g"
            + ("" if imu.accelerometer is not None else
               " (not used: no [imu.accelerometer])"))
        return ImuChipConfig(
            name=imu.chip, title=spec.title, datasheet=spec.datasheet, address=address,
            whoami_reg=0x75, whoami=0x68, writes=writes, write_notes=notes,
            data_reg=0x3B, data_len=14, acc_offset=0, gyro_offset=8, big_endian=True,
            acc_full_scale_g=acc_g, gyro_full_scale_dps=gyro_dps, acc_sensitivity=acc_s,
            gyro_sensitivity=gyro_s, sensitivity_units=units,
            acc_lsb=_f32(G0 / acc_s), gyro_lsb=_f32(math.radians(1.0) / gyro_s),
            odr_hz=rate, temp_offset=6)
    odr = _pick(_LSM6_ODR, rate)
    fs_xl = _LSM6_FS_XL[acc_g]
    fs_125 = 1 if gyro_dps == 125.0 else 0
    fs_g = 0 if fs_125 else _LSM6_FS_G[gyro_dps]
    writes = ((0x12, 0x44), (0x10, odr << 4 | fs_xl << 2), (0x11, odr << 4 | fs_g << 2
                                                               | fs_125 << 1))
    notes = ("CTRL3_C: BDU | IF_INC (block data update, register auto-increment)",
             f"CTRL1_XL: ODR_XL {odr:04b} ({rate:g} Hz), FS_XL {fs_xl:02b} (+-{acc_g:g} g)"
             + ("" if imu.accelerometer is not None else
                " (not used: no [imu.accelerometer])"),
             f"CTRL2_G: ODR_G {odr:04b} ({rate:g} Hz), "
             + ("FS_125 (+-125 deg/s)" if fs_125 else f"FS_G {fs_g:02b} (+-{gyro_dps:g}"
                " deg/s)")
             + ("" if imu.gyroscope is not None else " (not used: no [imu.gyroscope])"))
    return ImuChipConfig(
        name=imu.chip, title=spec.title, datasheet=spec.datasheet, address=address,
        whoami_reg=0x0F, whoami=0x69 if imu.chip == "lsm6ds33" else 0x6C, writes=writes,
        write_notes=notes, data_reg=0x22, data_len=12, acc_offset=6, gyro_offset=0,
        big_endian=False, acc_full_scale_g=acc_g, gyro_full_scale_dps=gyro_dps,
        acc_sensitivity=acc_s, gyro_sensitivity=gyro_s, sensitivity_units=units,
        acc_lsb=_f32(acc_s * 1e-3 * G0), gyro_lsb=_f32(math.radians(gyro_s * 1e-3)),
        odr_hz=rate)


def _code(value: float, lsb: float) -> int:
    """``floor(v / lsb + 1/2)`` clipped to int16."""
    return min(max(math.floor(value / lsb + 0.5), -32768), 32767)


def _put(block: dict[int, int], cfg: ImuChipConfig, offset: int, code: int) -> None:
    hi, lo = (code & 0xFFFF) >> 8, code & 0xFF
    first, second = (hi, lo) if cfg.big_endian else (lo, hi)
    block[cfg.data_reg + offset] = first
    block[cfg.data_reg + offset + 1] = second


def encode(cfg: ImuChipConfig, acc: Sequence[float], gyro: Sequence[float]) -> dict[int, int]:
    """The data block for an accelerometer reading ``acc`` [m/s^2] and a gyro reading
    ``gyro`` [rad/s] in the SENSOR's axes: ``{register: byte}`` over ``data_reg ..
    data_reg + data_len - 1``.  Codes ``floor(v / lsb + 1/2)`` clipped to int16, two's
    complement, in the chip's byte order; the MPU-6050's temperature reads 25 deg C
    (:data:`TEMP_25C_CODE`)."""
    if len(acc) != 3 or len(gyro) != 3:
        raise ValueError("acc and gyro: three values each (sensor x, y, z)")
    block: dict[int, int] = {}
    for i in range(3):
        _put(block, cfg, cfg.acc_offset + 2 * i, _code(float(acc[i]), cfg.acc_lsb))
        _put(block, cfg, cfg.gyro_offset + 2 * i, _code(float(gyro[i]), cfg.gyro_lsb))
    if cfg.temp_offset is not None:
        _put(block, cfg, cfg.temp_offset, TEMP_25C_CODE)
    assert sorted(block) == list(range(cfg.data_reg, cfg.data_reg + cfg.data_len))
    return block


def decode(cfg: ImuChipConfig, block: bytes) -> tuple[list[int], list[int]]:
    """``(acc_raw[3], gyro_raw[3])``: the raw codes (sensor axes) of a data block."""
    if len(block) != cfg.data_len:
        raise ValueError(f"the {cfg.title}'s data block has {cfg.data_len} bytes, got"
                         f" {len(block)}")
    fmt = ">h" if cfg.big_endian else "<h"

    def at(offset: int) -> int:
        return struct.unpack(fmt, bytes(block[offset:offset + 2]))[0]

    return ([at(cfg.acc_offset + 2 * i) for i in range(3)],
            [at(cfg.gyro_offset + 2 * i) for i in range(3)])

