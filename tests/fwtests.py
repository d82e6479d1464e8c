"""What the firmware test modules share: float32 rounding, the toolchain check (conftest's
``need``, re-exported), a still upright robot's readings.  Their fixtures (the lab's firmware
configuration, host builds of the exported controller) are in conftest.py."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import firmware as fw  # noqa: E402,F401  (re-exported: the firmware tests use fwtests.fw)
from conftest import need  # noqa: E402,F401  (the toolchain check: skip, or fail in CI)

BALBOA = ROOT / "params" / "balboa_32u4.toml"


def f32(x: float) -> float:
    """``x`` rounded to float32, as the C stores it."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]




G = 9.81


def upright(k: int) -> tuple[list[float], list[float]]:
    """A still robot upright (aligned IMU): +g on body z, a little noise so it is not stuck."""
    return [0.0, 0.01 if k & 1 else -0.01, G], [0.0, 0.0, 0.0]
