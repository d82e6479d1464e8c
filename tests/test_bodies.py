"""Rigid-body properties against closed forms and the handout's composite figures."""

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.robot.bodies import MIRROR_Y, RigidBody, composite, part_bodies, shape_moments
from balbot_cli.robot.params import Box, Cylinder, Moments, Part


def test_box_moments_closed_form():
    m, d, w, h = 2.0, 0.3, 0.5, 0.7  # x, y, z extents
    got = shape_moments(Box(type="box", depth=d, width=w, height=h), m)
    assert_close(got, [m * (w**2 + h**2) / 12, m * (d**2 + h**2) / 12, m * (w**2 + d**2) / 12],
                 rtol=1e-14)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_cylinder_moments_closed_form(axis):
    m, r, h = 0.05, 0.034, 0.026
    got = shape_moments(Cylinder(type="cylinder", axis=axis, radius=r, height=h), m)
    k = "xyz".index(axis)
    expected = np.full(3, m * (3 * r**2 + h**2) / 12)
    expected[k] = m * r**2 / 2
    assert_close(got, expected, rtol=1e-14)


def test_composite_of_two_half_boxes_is_the_whole_box():
    # oracle: a box cut in two along z is the same rigid body as the whole box
    m, d, w, h = 1.2, 0.08, 0.16, 0.12
    halves = [
        RigidBody("lower", m / 2, np.array([0, 0, -h / 4]),
                  np.diag(shape_moments(Box(type="box", depth=d, width=w, height=h / 2), m / 2))),
        RigidBody("upper", m / 2, np.array([0, 0, h / 4]),
                  np.diag(shape_moments(Box(type="box", depth=d, width=w, height=h / 2), m / 2))),
    ]
    whole = composite(halves)
    assert_close(whole.mass, m, rtol=1e-15)
    assert_close(whole.com, [0, 0, 0], rtol=0, atol=1e-16)
    assert_close(whole.inertia, np.diag(shape_moments(
        Box(type="box", depth=d, width=w, height=h), m)), rtol=1e-12, atol=1e-18)


def test_composite_off_axis_point_masses_products_of_inertia():
    # two point masses: closed-form tensor with products of inertia about the composite CoM
    a = RigidBody("a", 1.0, np.array([1.0, 2.0, 0.0]), np.zeros((3, 3)))
    b = RigidBody("b", 3.0, np.array([-1.0, 0.0, 2.0]), np.zeros((3, 3)))
    c = composite([a, b])
    assert_close(c.com, [-0.5, 0.5, 1.5], rtol=1e-15)
    # I = sum m (|d|^2 E - d d^T) with d_a = (1.5, 1.5, -1.5), d_b = (-0.5, -0.5, 0.5)
    expected = np.zeros((3, 3))
    for m, d in ((1.0, np.array([1.5, 1.5, -1.5])), (3.0, np.array([-0.5, -0.5, 0.5]))):
        expected += m * (d @ d * np.eye(3) - np.outer(d, d))
    assert_close(c.inertia, expected, rtol=1e-14)
    assert c.inertia[0, 1] == pytest.approx(-3.0)  # -sum m dx dy = -(2.25 + 0.75)


def test_mirror_adds_the_right_twin_with_reflected_tensor():
    part = Part(name="p", mass=0.2, com=[0.01, 0.05, -0.02],
                shape=Moments(type="moments", moments=[1e-4, 2e-4, 2.5e-4]), mirror=True)
    left, right = part_bodies(part)
    assert_close(right.com, [0.01, -0.05, -0.02], rtol=1e-15)
    assert_close(right.inertia, MIRROR_Y @ left.inertia @ MIRROR_Y, rtol=1e-15)
    pair = composite([left, right])
    assert_close(pair.com, [0.01, 0.0, -0.02], rtol=1e-15, atol=1e-17)
    # two masses at y = +-0.05 add 2 m y^2 about x and z, nothing about y
    assert_close(np.diag(pair.inertia), [2e-4 + 2 * 0.2 * 0.05**2, 4e-4,
                                         5e-4 + 2 * 0.2 * 0.05**2], rtol=1e-13)


def test_lab_body_reproduces_the_handout_figures(lab_model):
    body = lab_model.bodies.body
    # handout: 1.06 kg, z = 46.05 mm, principal moments (4.22, 2.20, 2.65) g m^2 (as rounded)
    assert_close(body.mass, 1.06, rtol=0, atol=0.005)
    assert_close(body.com * 1e3, [0, 0, 46.05], rtol=0, atol=0.005)
    assert_close(np.diag(body.inertia) * 1e3, [4.22, 2.20, 2.65], rtol=0, atol=0.005)
    off_diagonal = body.inertia - np.diag(np.diag(body.inertia))
    assert_close(off_diagonal, np.zeros((3, 3)), rtol=0, atol=1e-15)


def test_lab_wheel_and_rotor_match_the_handout(lab_model):
    p = lab_model.plant
    assert_close(p.I_w * 1e3, 0.029, rtol=0, atol=0.0005)
    assert_close(p.m_rot * 1e3, 75.25, rtol=1e-12)
    assert_close(p.I_rot * 1e3, 0.009, rtol=0, atol=0.0005)
    assert_close(p.w, 0.200, rtol=1e-12)
    assert_close(p.r, 0.034, rtol=1e-12)
