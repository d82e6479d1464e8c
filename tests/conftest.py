"""Shared fixtures and the one tolerance helper for numeric comparisons."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

from balbot_cli.robot.params import ParamsFile, load_params

# In CI (the CI variable set) property tests draw the same examples on every run, so CI
# cannot go red by chance; locally they are random, and `pytest --hypothesis-seed=N`
# replays or explores a seed (derandomize would silently ignore it).  Fix what they find.
settings.register_profile("balbot", derandomize=bool(os.environ.get("CI")), database=None,
                          deadline=None)
settings.load_profile("balbot")

# the CLI caches validated parameter files in ~/.cache/balbot; the tests must neither read a
# developer's cache nor write one (tests/test_params_cache.py turns it on in a tmp folder)
os.environ["BALBOT_NO_CACHE"] = "1"


def assert_close(actual, expected, *, rtol: float, atol: float = 0.0, what: str = "") -> None:
    """numpy's assert_allclose with explicit tolerances (always pass both on purpose)."""
    np.testing.assert_allclose(np.asarray(actual, dtype=complex if np.iscomplexobj(actual)
                                          else float),
                               expected, rtol=rtol, atol=atol, err_msg=what)


def example_plant() -> tuple[np.ndarray, np.ndarray]:
    """A representative balancing-robot plant, state [gamma, theta, gamma_dot, theta_dot], u [V].

    Column 0 of A is zero: gamma is a pure integrator of gamma_dot, no gamma stiffness.
    Independent of the parameter file, so design tests do not depend on the lab robot.
    """
    A = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [0.0, -30.0, -40.0, 40.0], [0.0, 90.0, 35.0, -35.0]])
    B = np.array([[0.0], [0.0], [12.0], [-10.0]])
    return A, B


#: test files marked slow as a whole (`make test-fast` leaves them out): the firmware built
#: and run in simavr, MuJoCo, the report, the hostile-input corpus
SLOW_FILES = {"test_firmware.py", "test_firmware_hardening.py", "test_firmware_review2.py",
              "test_arduino_example.py", "test_mujoco.py", "test_verify.py",
              "test_verify_latency.py", "test_report.py", "test_fuzz_cli.py", "test_fil.py",
              "test_fil_lifecycle.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true", default=False,
                     help="rewrite golden files from the current output")


@pytest.fixture
def update_golden(request) -> bool:
    return bool(request.config.getoption("--update-golden"))


@pytest.fixture(scope="session")
def lab() -> ParamsFile:
    return load_params()


@pytest.fixture(scope="session")
def lab_model(lab):
    from balbot_cli.robot.model import build_model

    return build_model(lab)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import sys

    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


# --------------------------------------------------------------------------- firmware
@pytest.fixture(scope="module")
def lab_fw(lab):
    """The Python controller configuration the exported C implements (lab robot), and its
    export bundle."""
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.vectors import firmware_controller_config

    design, filt = resolve_controller(lab)
    bundle = export_bundle(design, filt)
    return firmware_controller_config(design, filt, bundle), bundle


def _host_build(tmp_path_factory, *params: str):
    from fwtests import fw, need

    from balbot_cli.cli.app import main

    need("gcc")
    folder = tmp_path_factory.mktemp("fw_host")
    assert main(["export-controller", *params, "-o", str(folder)]) == 0
    return fw.build_host(folder)


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory):
    """The lab robot's exported controller built for the host (tools/firmware.py)."""
    return _host_build(tmp_path_factory)


@pytest.fixture(scope="module")
def host_exe_balboa(tmp_path_factory):
    """The Balboa preset's exported controller built for the host."""
    from fwtests import BALBOA

    return _host_build(tmp_path_factory, str(BALBOA))
