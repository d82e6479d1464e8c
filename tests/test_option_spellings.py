"""One set of option names and unit spellings across commands and the API (issue 30).

Oracles: the command line itself (every command's options read from the typer app), the
SI values written out from definitions (10 ms = 0.01 s, 0.3 deg/s = 0.3 pi/180 rad/s), and
the same command run with the SI number, whose output must be byte for byte the same.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict

import pytest

from balbot_cli import api
from balbot_cli.cli.app import app, main
from balbot_cli.cli.common import quantity_option
from balbot_cli.design.sweep import parse_grid

#: commands whose value options take a grid (a list of values) instead of one value
GRID_COMMANDS = {"sweep", "tune"}


def _options() -> dict[str, list[tuple[str, str, str | None]]]:
    import typer.main

    group = typer.main.get_command(app)
    found: dict[str, list[tuple[str, str, str | None]]] = defaultdict(list)
    for name, command in group.commands.items():  # type: ignore[attr-defined]
        for p in command.params:
            if p.param_type_name != "option":
                continue
            flag = max(p.opts, key=len)
            found[flag].append((name, type(p.type).__name__, p.metavar))
    return found


def test_an_option_has_one_form_in_every_command():
    """The same flag is the same type and metavar in every command that takes one value,
    and a grid (a string) or that same type in the grid commands; so it accepts the same
    spellings everywhere."""
    seen = 0
    for flag, uses in _options().items():
        if len({cmd for cmd, _, _ in uses}) < 2:
            continue
        seen += 1
        lists = GRID_COMMANDS | ({"compare"} if flag == "--r" else set())  # compare: R1,R2,..
        single = {(t, m) for cmd, t, m in uses if cmd not in lists}
        if flag in ("--output", "--scenario"):  # a path or a name: the metavar says which
            single = {(t, None) for t, _ in single}
        assert len(single) <= 1, (flag, uses)
        same = {t for t, _ in single}
        assert {t for cmd, t, _ in uses if cmd in lists} <= {"StringParamType"} | same, \
            (flag, uses)
    assert seen >= 10  # the enumeration found the shared options (not vacuous)


SPELLINGS = [
    # flag, kind, spellings, the SI value written out
    ("--ts", "time", ["0.01", "10 ms", "10ms", "0.01 s", "10e-3", "1e-2 s", "10000 us",
                      "10000 µs"], 0.01),
    ("--fc", "frequency", ["0.35", "0.35 Hz", "350 mHz", "21 rpm", "0.35 rev/s"], 0.35),
    ("--latency", "time", ["0.004", "4 ms", "4000 us"], 0.004),
    ("--gyro-bias", "angular_velocity", ["0.3 deg/s", "0.3 dps", "0.3 °/s"],
     0.3 * math.pi / 180),
]


@pytest.mark.parametrize(("flag", "kind", "spellings", "si"), SPELLINGS,
                         ids=[s[0] for s in SPELLINGS])
def test_a_quantity_reads_the_same_on_every_path(flag, kind, spellings, si):
    for text in spellings:
        assert quantity_option(flag, text, kind) == pytest.approx(si, rel=1e-12), text
        assert api._quantity(flag, text, kind) == pytest.approx(si, rel=1e-12), text
        if flag in ("--ts", "--fc"):  # the grid commands read one value the same way
            assert parse_grid(flag, text) == pytest.approx((si,), rel=1e-12), text
            assert parse_grid(flag, f"{text},{text}") == pytest.approx((si, si), rel=1e-12)


def test_a_wrong_kind_is_refused_alike_on_every_path():
    messages = set()
    for call in (lambda: quantity_option("--ts", "5 kg", "time"),
                 lambda: api._quantity("--ts", "5 kg", "time"),
                 lambda: parse_grid("--ts", "5 kg")):
        with pytest.raises(ValueError) as info:
            call()
        messages.add(str(info.value))
    assert len(messages) == 1, messages
    assert messages.pop().startswith("--ts: '5 kg' has units of kg, which is a mass")


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("args", "spelled", "si"), [
    (["design", "--json"], ["--ts", "5 ms"], ["--ts", "0.005"]),
    (["sweep", "--r", "100,400", "--json"], ["--ts", "5 ms,10 ms"], ["--ts", "0.005,0.01"]),
    (["sweep", "--r", "100", "--json"], ["--fc", "150 mHz:0.3 Hz:2"], ["--fc", "0.15:0.3:2"]),
    (["export-gains", "--format", "json", "--force"], ["--fc", "0.35 Hz"], ["--fc", "0.35"]),
    (["simulate", "--t-end", "2", "--json"], ["--gyro-bias", "0.3 deg/s"],
     ["--gyro-bias", repr(0.3 * math.pi / 180)]),
], ids=["design --ts", "sweep --ts", "sweep --fc", "export-gains --fc", "simulate --gyro-bias"])
def test_commands_give_the_same_answer_for_a_unit_and_its_si_number(capsys, args, spelled,
                                                                     si):
    code, a, err = run(capsys, *args, *spelled)
    assert code == 0, err
    code, b, err = run(capsys, *args, *si)
    assert code == 0, err
    assert a == b
    json.loads(a)


def test_the_api_takes_the_cli_spellings():
    robot = api.load_robot()
    a = api.design(robot, ts="50 ms", estimator={"fc": "0.2 Hz"})
    b = api.design(robot, ts=0.05, estimator={"fc": 0.2})
    assert a.design.Ts == 0.05
    assert (a.design.K == b.design.K).all()
    assert api.filter_design(robot, fc="2.2 rad/s", ts="10 ms").tilt.fc == pytest.approx(
        2.2 / (2 * math.pi), rel=1e-12)
