"""Shared fixtures and the one tolerance helper for numeric comparisons."""

from __future__ import annotations

import os
from pathlib import Path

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


class lazy_import:
    """A module imported on first use of a public attribute, not when the test file is
    collected (python-control takes 2 s to import, sympy 1 s, and every xdist worker
    collects every file).  Private and dunder names (what pytest's collection probes) are
    not forwarded.  ``skip``: a test that uses a missing module skips (importorskip)."""

    def __init__(self, name: str, *, skip: bool = False):
        self._name = name
        self._skip = skip

    def __getattr__(self, attr: str):
        if attr.startswith("_"):
            raise AttributeError(attr)
        import importlib

        module = (pytest.importorskip(self._name) if self._skip
                  else importlib.import_module(self._name))
        return getattr(module, attr)


#: test files marked slow as a whole (`make test-fast` leaves them out): the firmware built
#: and run in simavr, MuJoCo, the report, the hostile-input corpus
SLOW_FILES = {"test_firmware.py", "test_firmware_hardening.py", "test_firmware_guards.py",
              "test_arduino_example.py", "test_mujoco.py", "test_verify.py",
              "test_verify_latency.py", "test_report.py", "test_fuzz_cli.py", "test_fil.py",
              "test_fil_lifecycle.py", "test_trim.py", "test_distributed.py",
              "test_tune_browser.py"}


#: the longest files, longest first (serial CPU seconds measured 2026-12-20, in brackets):
#: `make test` hands a worker a whole file (--dist loadfile) in collection order
#: (--no-loadscope-reorder; xdist's own order is by test count, which sends these
#: few-but-long files last and leaves one worker idle at the end), so they go first and the
#: short files fill in behind them.  A name here is only an order: a missing file is no error.
LONGEST_FIRST = (
    "test_report.py",            # [100]
    "test_fuzz_cli.py",          # [63]
    "test_fil_lifecycle.py",     # [52]
    "test_fil.py",               # [50]
    "test_hostile_numbers.py",   # [48]
    "test_api.py",               # [45]
    "test_presets.py",           # [42]
    "test_distributed.py",       # [37]
    "test_verdict.py",           # [37]
    "test_compare.py",           # [32]
    "test_output_policy.py",     # [30]
    "test_firmware.py",          # [29]
    "test_export.py",            # [25]
    "test_robust.py",            # [25]
    "test_arduino_example.py",   # [25]
    "test_tune_browser.py",      # [24]
    "test_verify.py",            # [23]
    "test_views.py",             # [22]
    "test_cli.py",               # [21]
    "test_firmware_guards.py",   # [19]
)


#: the tests of 0.1 s or more outside SLOW_FILES, measured (tools/slow_tests.py writes the
#: list, `make test-durations` measures it again): `make test-fast` leaves them out too
SLOW_TESTS_FILE = Path(__file__).with_name("slow_tests.txt")


def _slow_tests() -> frozenset[str]:
    if not SLOW_TESTS_FILE.is_file():
        return frozenset()
    return frozenset(s for line in SLOW_TESTS_FILE.read_text("utf-8").splitlines()
                     if (s := line.strip()) and not s.startswith("#"))


@pytest.hookimpl(tryfirst=True)  # before -m deselects: the marks must be there by then
def pytest_collection_modifyitems(items):
    slow_tests = _slow_tests()
    for item in items:
        if item.path.name in SLOW_FILES or item.nodeid in slow_tests:
            item.add_marker(pytest.mark.slow)


class _LongestFirst:
    """The worker's order of :data:`LONGEST_FIRST` (a plugin: one conftest holds one hook
    of a name, and this one must run last, the marks first)."""

    @pytest.hookimpl(trylast=True)  # after pytest's own reordering by fixture parameters
    def pytest_collection_modifyitems(self, config, items):
        if hasattr(config, "workerinput"):  # an xdist worker (its option.dist is "no")
            rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
            items.sort(key=lambda it: rank.get(it.path.name, len(rank)))  # stable


def pytest_configure(config):
    config.pluginmanager.register(_LongestFirst(), "balbot-longest-first")


# --------------------------------------------------------------------------- toolchains
# The firmware, simavr and Arduino tests need Debian's cross-compilers, simavr and the
# Arduino AVR core (`make toolchains` installs them as root).  Without one, a test that needs
# it skips with one line naming the tool and the install command; in CI (the CI variable
# set) it fails instead.  One mechanism: ``need(...)`` in a test or fixture, or the marker
# ``@pytest.mark.tools(...)``; the skips are counted once in the terminal summary.

#: the files the firmware tests need besides programs, by the name ``need()`` takes
TOOL_FILES = {
    "arduino-core": Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h"),
    "libsimavr": Path("/usr/include/simavr/sim_avr.h"),
}
#: the Debian package of each tool (the Makefile's FW_PKGS)
TOOL_PACKAGES = {
    "gcc": "gcc", "cc": "gcc", "g++": "g++", "simavr": "simavr",
    "arm-none-eabi-gcc": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "arm-none-eabi-g++": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "arduino-core": "arduino-core-avr", "libsimavr": "libsimavr-dev",
}
#: the tool groups (what firmware in the loop and the Arduino build need)
FIL_TOOLS = ("avr-gcc", "avr-g++", "avr-gcc-ar", "avr-objcopy", "avr-size", "avr-nm",
             "avr-objdump", "cc", "arduino-core", "libsimavr")
#: the reason of every toolchain skip ends so (the terminal summary counts them by it)
INSTALL_HINT = "(install: make toolchains, or apt-get install --no-install-recommends {})"


def _package(tool: str) -> str:
    if tool in TOOL_PACKAGES:
        return TOOL_PACKAGES[tool]
    return "gcc-avr avr-libc" if tool.startswith("avr-") else tool


def missing_tools(*tools: str) -> list[str]:
    """Those of ``tools`` (program names or keys of TOOL_FILES) this machine lacks."""
    import shutil

    return [t for t in dict.fromkeys(tools)
            if not (TOOL_FILES[t].is_file() if t in TOOL_FILES else shutil.which(t))]


def toolchain_reason(missing: list[str]) -> str:
    """The one line of a toolchain skip: what is missing and what installs it."""
    names = [f"{TOOL_FILES[t]} ({t})" if t in TOOL_FILES else t for t in missing]
    pkgs = " ".join(dict.fromkeys(" ".join(_package(t) for t in missing).split()))
    return f"{', '.join(names)} not found " + INSTALL_HINT.format(pkgs)


def need(*tools: str) -> None:
    """Skip the calling test (or every test of the calling fixture) when one of ``tools``
    is missing, naming it and its install command; in CI, fail instead."""
    missing = missing_tools(*tools)
    if not missing:
        return
    reason = toolchain_reason(missing)
    if os.environ.get("CI"):
        pytest.fail(reason + " [CI: a missing tool is a failure]", pytrace=False)
    pytest.skip(reason)


_NEED_LINE = need.__code__.co_firstlineno


def pytest_runtest_setup(item):
    for mark in item.iter_markers("tools"):
        need(*mark.args)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A toolchain skip is reported at need() (not at each test, as a skip raised in a
    fixture is), so that `-ra` folds all the skips of one reason into one line."""
    outcome = yield
    rep = outcome.get_result()
    longrepr = rep.longrepr
    if (rep.skipped and isinstance(longrepr, tuple) and len(longrepr) == 3
            and "(install: make toolchains" in str(longrepr[2])):
        rep.longrepr = (__file__, _NEED_LINE, longrepr[2])


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """One line per toolchain reason: how many tests it skipped (-ra lists where)."""
    counts: dict[str, int] = {}
    for rep in terminalreporter.stats.get("skipped", []):
        longrepr = rep.longrepr
        msg = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else ""
        msg = msg.removeprefix("Skipped: ")
        if "(install: make toolchains" in msg:
            counts[msg] = counts.get(msg, 0) + 1
    for msg, n in sorted(counts.items()):
        terminalreporter.write_line(f"skipped {n} test{'s' if n != 1 else ''}: {msg}",
                                    yellow=True, bold=True)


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
@pytest.fixture(scope="session")  # built once per worker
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
    from fwtests import fw

    from balbot_cli.cli.app import main

    need("gcc")
    folder = tmp_path_factory.mktemp("fw_host")
    assert main(["export-controller", *params, "-o", str(folder)]) == 0
    return fw.build_host(folder)


@pytest.fixture(scope="session")  # built once per worker
def host_exe(tmp_path_factory):
    """The lab robot's exported controller built for the host (tools/firmware.py)."""
    return _host_build(tmp_path_factory)


@pytest.fixture(scope="session")  # built once per worker
def host_exe_balboa(tmp_path_factory):
    """The Balboa preset's exported controller built for the host."""
    from fwtests import BALBOA

    return _host_build(tmp_path_factory, str(BALBOA))
