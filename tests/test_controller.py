"""The Python controller (the firmware's specification) against the handout's law."""

import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.design.stages import DesignOptions, build_design
from balbot_cli.estimate.filters import Measurements
from balbot_cli.estimate.stage import build_filter
from balbot_cli.firmware.config import controller_config
from balbot_cli.firmware.controller import Controller, duty_code

G = 9.81


@pytest.fixture(scope="module")
def setup(lab):
    design = build_design(lab)
    filt = build_filter(lab)
    return design, controller_config(design, filt)


def _at_rest(cfg, gamma, theta):
    """Raw measurements of the robot standing still at (gamma, theta)."""
    counts = cfg.estimator.gear_ratio * (gamma - theta) * cfg.estimator.counts_per_rev / (
        2 * math.pi)
    # a sensor aligned with {b} reads the specific force: -g sin(theta), +g cos(theta)
    return Measurements.aligned(counts, counts, -G * math.sin(theta), G * math.cos(theta), 0.0)


def test_static_law_is_the_handouts(setup):
    design, cfg = setup
    ctl = Controller(cfg)
    gamma, theta, x_ref = 0.3, 0.002, 0.05
    ctl.reset(theta0=theta)
    meas = _at_rest(cfg, gamma, theta)
    for _ in range(5):
        out = ctl.step(meas, x_ref=x_ref)
    r = x_ref / cfg.wheel_radius
    x = np.array([gamma, theta, 0.0, 0.0])
    # u = Nu r - K (x - Nx r) - Ki x_I with x_I the sum of (y - r) over the previous samples
    x_i = 4 * (gamma - r)
    expected = design.design.Nu * r - design.design.K @ (x - design.design.Nx * r) \
        - design.design.Ki * x_i
    assert_close(out.estimate.x, x, rtol=0, atol=1e-12)
    assert_close(out.u_unsat, expected, rtol=1e-12, atol=1e-12)
    assert out.u_l == out.u_r == out.u_sum  # no yaw error when both wheels agree


@pytest.mark.parametrize("theta_deg", [20.0, -20.0])
@pytest.mark.parametrize("x_ref", [-1.0, 0.0, 1.0])
def test_anti_windup_freezes_the_integrator_only_when_it_pushes_into_the_limit(
        setup, theta_deg, x_ref):
    _, cfg = setup
    ctl = Controller(cfg)
    theta = math.radians(theta_deg)  # far beyond what 11.1 V can hold: saturated
    ctl.reset(theta0=theta)
    out = ctl.step(_at_rest(cfg, 0.0, theta), x_ref=x_ref)
    assert out.saturated and abs(out.u_sum) == cfg.v_max
    err = 0.0 - x_ref / cfg.wheel_radius  # y - r
    pushes_further = (-cfg.Ki * err) * out.u_unsat > 0
    assert ctl.x_I == (0.0 if pushes_further else err)


def test_duty_codes_round_half_away_from_zero():
    assert duty_code(1.0, 255 / 11.1, 255) == round(255 / 11.1)
    assert duty_code(-11.1, 255 / 11.1, 255) == -255
    assert duty_code(50.0, 255 / 11.1, 255) == 255
    assert duty_code(0.5 / (255 / 11.1), 255 / 11.1, 255) == 1
    assert duty_code(-0.5 / (255 / 11.1), 255 / 11.1, 255) == -1


def test_nominal_design_has_no_integrator(lab):
    design = build_design(lab, DesignOptions(integral=False))
    cfg = controller_config(design, build_filter(lab))
    ctl = Controller(cfg)
    for _ in range(3):
        ctl.step(_at_rest(cfg, 0.5, 0.0))
    assert ctl.x_I == 0.0
