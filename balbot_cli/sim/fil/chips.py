"""The IMU chips as the harness emulates them: register semantics from the datasheets.

This is the chip's side of the bus, written from the datasheets, not from the exported
driver (:mod:`balbot_cli.firmware.imu_chips` writes the configuration; this reads it back as
the silicon would): the firmware's configuration writes decide the full scales and the
output data rate the emulated chip uses, so a driver that configures one full scale and
scales by another reads wrong values here, as it would on the robot.

* **ST LSM6DS33** (DocID027170 rev 5) and **LSM6DSO** (DS12140 rev 5): WHO_AM_I (0Fh) =
  69h / 6Ch; CTRL1_XL (10h) ODR_XL[7:4], FS_XL[3:2] (00 +-2 g, 01 +-16 g, 10 +-4 g,
  11 +-8 g; 0.061, 0.488, 0.122, 0.244 mg/LSB); CTRL2_G (11h) ODR_G[7:4], FS_G[3:2] (DS33:
  245/500/1000/2000 dps; DSO: 250/500/1000/2000 dps), FS_125 bit 1; 4.375, 8.75, 17.5, 35,
  70 mdps/LSB; ODR codes 1..10: 12.5, 26, 52, 104, 208, 416, 833, 1660, 3330, 6660 Hz
  (0: power-down, the outputs stay 0); CTRL3_C (12h) reset 04h: IF_INC bit 2 (register
  auto-increment; the harness always increments, so a cleared IF_INC is reported as a
  set-up fault), BDU bit 6.  Outputs from 22h: gyro x, y, z then accelerometer x, y, z,
  two's complement, low byte first.
* **InvenSense MPU-6050** (RM-MPU-6000A-00 rev 4.2): WHO_AM_I (75h) = 68h; PWR_MGMT_1
  (6Bh) resets to 40h (SLEEP: the outputs do not update until it is cleared); SMPLRT_DIV
  (19h), CONFIG (1Ah) DLPF_CFG[2:0] (gyro output rate 8 kHz for 0 and 7, else 1 kHz;
  sample rate = gyro rate / (1 + SMPLRT_DIV)); GYRO_CONFIG (1Bh) FS_SEL[4:3] (131, 65.5,
  32.8, 16.4 LSB per deg/s); ACCEL_CONFIG (1Ch) AFS_SEL[4:3] (16384, 8192, 4096, 2048 LSB/g).
  Outputs from 3Bh: accelerometer x, y, z, temperature, gyro x, y, z, high byte first;
  temperature = raw / 340 + 36.53 deg C (a fixed 25 deg C here).

Codes are ``floor(v / LSB + 1/2)`` clipped to int16 (the chip's rounding is not
documented; the simulator's :func:`~balbot_cli.sim.simulate.quantize` rounds the same way).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

__all__ = ["G0", "ChipModel", "chip_model", "CHIPS"]

G0 = 9.80665
DEG = math.pi / 180.0
CHIPS = ("lsm6ds33", "lsm6dso", "mpu6050")
_LSM_ODR = {1: 12.5, 2: 26.0, 3: 52.0, 4: 104.0, 5: 208.0, 6: 416.0, 7: 833.0, 8: 1660.0,
            9: 3330.0, 10: 6660.0}
_LSM_ACC = {0: 0.061e-3, 1: 0.488e-3, 2: 0.122e-3, 3: 0.244e-3}  # g per LSB by FS_XL
_LSM_GYRO = {0: 8.75e-3, 1: 17.5e-3, 2: 35e-3, 3: 70e-3}  # dps per LSB by FS_G
_MPU_ACC = {0: 16384.0, 1: 8192.0, 2: 4096.0, 3: 2048.0}  # LSB per g by AFS_SEL
_MPU_GYRO = {0: 131.0, 1: 65.5, 2: 32.8, 3: 16.4}  # LSB per deg/s by FS_SEL
_MPU_TEMP_25C = round((25.0 - 36.53) * 340.0)


def _code(v: float, lsb: float) -> int:
    c = math.floor(v / lsb + 0.5) if math.isfinite(v) else 0
    return min(max(c, -32768), 32767)


@dataclass
class ChipModel:
    """One emulated chip: its register file as configured so far.

    :meth:`write` takes the firmware's writes; :attr:`ready` says whether the outputs
    update (configured and awake); :attr:`rate` [Hz], :attr:`acc_lsb` [m/s² per LSB],
    :attr:`gyro_lsb` [rad/s per LSB] follow the configuration; :meth:`block` gives the
    output registers for a reading in the sensor's axes; :attr:`faults` lists set-up
    mistakes the datasheet forbids (e.g. auto-increment off with a burst read)."""

    name: str
    regs: dict[int, int] = field(default_factory=dict)

    @property
    def whoami(self) -> tuple[int, int]:
        return {"lsm6ds33": (0x0F, 0x69), "lsm6dso": (0x0F, 0x6C),
                "mpu6050": (0x75, 0x68)}[self.name]

    @property
    def data_reg(self) -> int:
        return 0x3B if self.name == "mpu6050" else 0x22

    def reset_registers(self) -> dict[int, int]:
        """The power-on register values the firmware can read (WHO_AM_I, control resets)."""
        reg, val = self.whoami
        out = {reg: val}
        if self.name == "mpu6050":
            out |= {0x6B: 0x40, 0x19: 0, 0x1A: 0, 0x1B: 0, 0x1C: 0}
        else:
            out |= {0x10: 0, 0x11: 0, 0x12: 0x04}
        self.regs = dict(out)
        return out

    def write(self, reg: int, value: int) -> None:
        self.regs[reg] = value & 0xFF

    @property
    def faults(self) -> list[str]:
        if self.name != "mpu6050" and not self.regs.get(0x12, 0x04) & 0x04:
            return ["CTRL3_C.IF_INC cleared: a burst read returns one register"]
        return []

    @property
    def ready(self) -> bool:
        if self.faults:
            return False
        if self.name == "mpu6050":
            return not self.regs.get(0x6B, 0x40) & 0x40
        return ((self.regs.get(0x10, 0) >> 4) in _LSM_ODR
                and (self.regs.get(0x11, 0) >> 4) in _LSM_ODR)

    @property
    def rate(self) -> float:
        """The output data rate [Hz] (LSM6: the slower of accelerometer and gyro)."""
        if self.name == "mpu6050":
            cfg = self.regs.get(0x1A, 0) & 7
            base = 8000.0 if cfg in (0, 7) else 1000.0
            return base / (1 + self.regs.get(0x19, 0))
        a = _LSM_ODR.get(self.regs.get(0x10, 0) >> 4, 0.0)
        g = _LSM_ODR.get(self.regs.get(0x11, 0) >> 4, 0.0)
        return min(a, g)

    @property
    def acc_lsb(self) -> float:
        if self.name == "mpu6050":
            return G0 / _MPU_ACC[(self.regs.get(0x1C, 0) >> 3) & 3]
        return _LSM_ACC[(self.regs.get(0x10, 0) >> 2) & 3] * G0

    @property
    def gyro_lsb(self) -> float:
        if self.name == "mpu6050":
            return DEG / _MPU_GYRO[(self.regs.get(0x1B, 0) >> 3) & 3]
        ctrl2 = self.regs.get(0x11, 0)
        if ctrl2 & 0x02:  # FS_125
            return 4.375e-3 * DEG
        return _LSM_GYRO[(ctrl2 >> 2) & 3] * DEG

    def block(self, acc: tuple[float, float, float], gyro: tuple[float, float, float]
              ) -> bytes:
        """The output registers from :attr:`data_reg` on for a reading [m/s², rad/s]."""
        a = [_code(v, self.acc_lsb) for v in acc]
        g = [_code(v, self.gyro_lsb) for v in gyro]
        if self.name == "mpu6050":
            return struct.pack(">7h", *a, _MPU_TEMP_25C, *g)
        return struct.pack("<6h", *g, *a)

    def zeros(self) -> bytes:
        return bytes(14 if self.name == "mpu6050" else 12)


def chip_model(name: str) -> ChipModel:
    if name not in CHIPS:
        raise ValueError(f"no emulated IMU chip {name!r}; I know: {', '.join(CHIPS)}")
    m = ChipModel(name)
    m.reset_registers()
    return m
