"""The numbers the README states about stability are the ones balbot computes."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from balbot_cli.design.stages import build_design, build_verdict
from balbot_cli.estimate.stage import FilterOptions, build_filter

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text("utf-8")


def _db(k: float) -> float:
    return 20 * math.log10(k)


def test_stability_table_is_up_to_date():
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "stability_table.py"),
                           "--check"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr


def test_margin_figures_of_the_numbers_section(lab):
    dr = build_design(lab)
    ideal = dr.design.margins
    real = build_verdict(dr, build_filter(lab, ts=dr.design.Ts)).margins
    text = (f"gain margin from +{_db(ideal.gain_max):.1f} dB to +{_db(real.gain_max):.1f} dB"
            f" and the disk margin from {ideal.disk_alpha:.3f} to {real.disk_alpha:.3f}")
    assert text in " ".join(README.split()), text
    text = f"phase margin from {ideal.phase_deg:.1f} to {real.phase_deg:.1f} deg"
    assert text in " ".join(README.split()), text


def test_the_seed_default_figure(lab):
    dr = build_design(lab)
    v = build_verdict(dr, build_filter(lab, FilterOptions(order=2, fc=0.35), ts=dr.design.Ts))
    assert f"`|z| = {v.spectral_radius:.5f}`" in README


@pytest.mark.parametrize("ts", [0.002, 0.005, 0.01, 0.02])
def test_the_shipped_default_keeps_the_stated_margins(lab, ts):
    """README: at least 3.6 dB downward gain margin and 60.9 deg phase margin, 2-20 ms (with
    the file's latency)."""
    from balbot_cli.design.stages import DesignOptions

    dr = build_design(lab, DesignOptions(ts=ts))
    m = build_verdict(dr, build_filter(lab, ts=ts)).margins
    assert -_db(m.gain_min) >= 3.6 and m.phase_deg >= 60.9


def test_latency_table_is_up_to_date():
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "latency_table.py"), "--check"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
