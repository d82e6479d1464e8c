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
import numpy as np  # noqa: E402
from conftest import assert_close, need  # noqa: E402,F401  (need: the toolchain check)

BALBOA = ROOT / "params" / "balboa_32u4.toml"


def f32(x: float) -> float:
    """``x`` rounded to float32, as the C stores it."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]




G = 9.81


def upright(k: int) -> tuple[list[float], list[float]]:
    """A still robot upright (aligned IMU): +g on body z, a little noise so it is not stuck."""
    return [0.0, 0.01 if k & 1 else -0.01, G], [0.0, 0.0, 0.0]


def compare_outputs(rows: list[dict], vectors: dict, v_max: float,
                    fields=fw.OUT_FIELDS) -> None:
    """The complementary controller's C outputs against the Python specification, field
    by field (``fields``, default all), every sample."""
    exp = vectors["samples"]
    assert len(rows) == len(exp)
    for f in fields:
        c = np.array([float(r[f]) for r in rows])
        p = np.array([float(s["out"][f]) for s in exp])
        if f in ("mode", "fault", "saturated"):
            assert (c == p).all(), (f, np.nonzero(c != p)[0][:10])
        elif f in ("duty_l", "duty_r"):
            assert np.abs(c - p).max() <= 1, f  # a rounding boundary between float32 and 64
        elif f in ("u_l", "u_r", "u_sum", "u_unsat", "u_delta"):
            assert_close(c, p, rtol=0, atol=1e-4 * v_max, what=f)
        elif f in ("e_psi", "x_yaw", "x_I"):
            assert_close(c, p, rtol=1e-4, atol=1e-2, what=f)  # count units, sums
        elif f in ("gamma_dot", "theta_dot"):
            assert_close(c, p, rtol=0, atol=1e-3, what=f)
        elif f in ("theta", "e_gamma"):
            # the vectors' stated angle tolerance: float32 rounding accumulates in the
            # tilt filter after the upside-down samples (readings jumping by 10/3 rad)
            assert_close(c, p, rtol=0, atol=vectors["tolerance"]["angle_rad"], what=f)
        else:
            assert_close(c, p, rtol=1e-5, atol=1e-5, what=f)
