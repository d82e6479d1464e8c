"""Hostile numbers (issue 31, the numeric classes): every case is refused cleanly.

Each case runs through ``balbot_cli.cli.app.main`` (a subprocess where a signal is
involved) and must give exit status 2, exactly one stderr line ``balbot: error: KEY: ...``
naming the key or option, nothing on stdout, no file written in the case folder, and less
than 2 s of CPU time.  The classes: tracebacks (overflow, grid COUNTs past any integer,
Riccati solutions that overflow, eigen-solvers on 1e308, tampered sweep files, huge run
indices, SIGINT while starting), memory (grid sizes from START:STOP:COUNT before any
allocation; large robust batches need --yes), hangs (MuJoCo time steps bounded below),
messages that name no key, and values silently accepted before.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from balbot_cli.cli.app import main
from balbot_cli.robot.params import default_params_text

LAB = default_params_text()
CPU_LIMIT_S = 2.0


def _robot(old: str, new: str, name: str = "robot.toml") -> str:
    text = LAB.replace(old, new, 1)
    assert text != LAB, old
    Path(name).write_text(text, "utf-8")
    return name


def _refused(argv: list[str], key: str, capsys, *, accepted: str | None = None) -> str:
    """Run ``argv`` in the current folder: exit 2, one line naming ``key``, nothing written."""
    before = sorted(p.name for p in Path(".").iterdir())
    capsys.readouterr()
    t0 = time.process_time()
    code = main(argv)
    cpu = time.process_time() - t0
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert code == 2, (argv, code, err)
    assert len(lines) == 1, lines
    assert lines[0].startswith("balbot: error: "), lines
    assert key in lines[0], (key, lines[0])
    assert "Traceback" not in err
    if accepted is not None:
        assert accepted in lines[0], (accepted, lines[0])
    assert out == ""
    assert sorted(p.name for p in Path(".").iterdir()) == before, "a file was written"
    assert cpu < CPU_LIMIT_S, f"{cpu:.2f} s of CPU"
    return lines[0]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


# ----------------------------------------------------------------------------- saved sweeps
_SWEEP: dict[str, str] = {}


def _sweep_files() -> tuple[str, str]:
    """(CSV, JSON) text of a small real sweep, computed once."""
    if not _SWEEP:
        import contextlib
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            csv_path = Path(d) / "s.csv"
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
                assert main(["sweep", "--r", "100,500", "--fc", "0.2,0.4", "-o", str(csv_path),
                             "--json"]) == 0
            _SWEEP["csv"] = csv_path.read_text("utf-8")
            _SWEEP["json"] = buf.getvalue()
    return _SWEEP["csv"], _SWEEP["json"]


def _json_sweep(edit) -> str:
    data = json.loads(_sweep_files()[1])
    edit(data)
    Path("sweep.json").write_text(json.dumps(data), "utf-8")
    return "sweep.json"


def _csv_sweep(edit) -> str:
    rows = list(csv.reader(io.StringIO(_sweep_files()[0])))
    header = [h.split(" [", 1)[0] for h in rows[0]]
    rows = edit(header, rows) or rows
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    Path("sweep.csv").write_text(buf.getvalue(), "utf-8")
    return "sweep.csv"


def _set_csv(column: str, value: str, row: int = 1):
    def edit(header, rows):
        rows[row][header.index(column)] = value
    return edit


# ----------------------------------------------------------------------------- tracebacks
def test_tiny_wheel_radius_names_the_key_and_range(capsys):
    f = _robot('radius = "34 mm"', 'radius = "1e-300 m"')
    _refused(["model", f], "wheel.shape.radius", capsys, accepted="expected a length in (1e-6 m,"
             " 100 m)")


@pytest.mark.parametrize("grid", ["1:2:99999999999999999999999", "1:2:18446744073709551616"])
def test_grid_count_past_any_integer(grid, capsys):
    _refused(["sweep", "--r", grid, "-o", "out.csv"], "--r", capsys,
             accepted="expected 1 <= COUNT <= 1000000")


@pytest.mark.parametrize("grid", ["1e-320", "1e-300,1e300"])
def test_sweep_weights_whose_riccati_overflows(grid, capsys):
    _refused(["sweep", "--r", grid, "-o", "out.csv"], "--r", capsys,
             accepted="expected values 1e-12 <= R <= 1e12")


def test_design_tiny_r_is_keyed(capsys):
    _refused(["design", "--r", "1e-320", "-o", "d.json"], "--r", capsys)


@pytest.mark.parametrize("argv,key", [
    (["sweep", "--q-theta", "1e308", "--q-gamma", "1e308"], "--q-gamma"),
    (["design", "--q", "1e308,1e308,1e308,1e308"], "--q"),
    (["design", "--q", ",".join("1e308" if i % 5 == 0 else "0" for i in range(16))], "--q"),
])
def test_q_of_1e308_is_keyed(argv, key, capsys):
    _refused([*argv, "-o", "out.x"], key, capsys)


@pytest.mark.parametrize("make", [
    lambda: _json_sweep(lambda d: d["designs"][0].__setitem__("order", float("inf"))),
    lambda: _json_sweep(lambda d: d.__setitem__("designs", None)),
    lambda: _csv_sweep(_set_csv("order", "inf")),
    lambda: _csv_sweep(_set_csv("verdict", "x" * 200_000)),
    lambda: _csv_sweep(_set_csv("r", "1" * 200_000)),
    lambda: (Path("deep.json").write_text('{"kind": "balbot-sweep", "designs": '
                                          + "[" * 100_000 + "]" * 100_000 + "}", "utf-8"),
             "deep.json")[1],
], ids=["json-order-inf", "json-designs-null", "csv-order-inf", "csv-200kB-cell",
        "csv-200kB-number", "json-100000-deep"])
def test_tampered_sweep_files(make, capsys):
    path = make()
    _refused(["design", "--from-sweep", path, "--row", "0", "-o", "d.json"], "--from-sweep",
             capsys)


def test_deep_sweep_json_names_the_nesting_bound(capsys):
    Path("deep.json").write_text('{"kind": "balbot-sweep", "designs": ' + "[" * 100_000
                                 + "]" * 100_000 + "}", "utf-8")
    _refused(["design", "--from-sweep", "deep.json", "--row", "0"], "--from-sweep", capsys,
             accepted="nested deeper than 32 levels")


@pytest.mark.parametrize("value", ["1e30", "1000000000000000000000000000000"])
def test_robust_huge_first(value, capsys):
    _refused(["robust", "--first", value, "--runs", "1", "-o", "r.csv"], "--first", capsys)


def test_robust_huge_seed(capsys):
    _refused(["robust", "--seed", "100000000000000000000000000000", "--runs", "1"], "--seed",
             capsys)


def _run_script(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=env)


def test_sigint_during_start_up_is_one_line_and_130():
    # the interrupt lands while the app is being imported (argv[0] as the program's)
    r = _run_script("import os, signal, sys\nsys.argv[0] = 'balbot'\nimport balbot_cli\n"
                    "os.kill(os.getpid(), signal.SIGINT)\nimport balbot_cli.cli.app\n"
                    "sys.exit(0)\n")
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert r.stderr.splitlines() == ["balbot: interrupted"], r.stderr


def test_sigint_during_a_run_is_one_line_and_130(tmp_path):
    out = str(tmp_path / "r.csv")
    r = _run_script("import os, signal, sys, threading\n"
                    "from balbot_cli.cli.app import main\n"
                    "threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
                    f"sys.exit(main(['robust', '--runs', '5000', '-o', {out!r}]))\n")
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert r.stderr.splitlines() == ["balbot: interrupted"], r.stderr
    assert not (tmp_path / "r.csv").exists()


def test_sigint_of_the_program_soon_after_start(tmp_path):
    """The real program, interrupted once its own code runs: never a traceback."""
    exe = Path(sys.executable).with_name("balbot")
    if not exe.exists():
        pytest.skip("no balbot program next to the interpreter")
    p = subprocess.Popen([str(exe), "robust", "--runs", "5000"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(1.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, (p.returncode, err)
    assert err.splitlines() == ["balbot: interrupted"], err


# ----------------------------------------------------------------------------- memory
def test_grid_count_checked_before_allocation(capsys):
    _refused(["sweep", "--r", "1:2:1000000000", "-o", "out.csv"], "--r", capsys,
             accepted="expected 1 <= COUNT <= 1000000")
    _refused(["sweep", "--yes", "--r", "1:2:1000000000"], "--r", capsys)


def test_yes_bound_counts_the_grid_vectors(capsys):
    # 10^12 designs from two vectors of 10^6: refused from the COUNTs, even with --yes
    _refused(["sweep", "--yes", "--r", "1:2:1000000", "--qi", "0:1:1000000", "-o", "o.csv"],
             "--yes", capsys, accepted="expected at most 10,000,000")
    _refused(["sweep", "--r", "1:2:1001", "--qi", "0:1:1000"], "--yes", capsys)


def test_robust_large_batch_needs_yes(capsys):
    line = _refused(["robust", "--runs", "10000000", "-o", "r.csv"], "--runs", capsys)
    assert "--yes" in line


# ----------------------------------------------------------------------------- hang
def test_verify_tiny_timestep(capsys):
    _refused(["verify", "--timestep", "1e-300", "--plot", "v.svg"], "--timestep", capsys,
             accepted="expected 1e-6 s <= timestep <= 0.01 s")


def test_verify_sample_count_is_bounded():
    from balbot_cli.errors import OptionError
    from balbot_cli.sim.verify import VerifyOptions, switch_steps

    with pytest.raises(OptionError, match="--timestep: expected at most 1,000,000 MuJoCo"):
        VerifyOptions(t_end=60.0, timestep=1e-5)
    with pytest.raises(OptionError, match="--timestep: expected 1e-6 s"):
        switch_steps(0.01, 1e-300, 0.0)


# ----------------------------------------------------------------------------- messages
@pytest.mark.parametrize("old,new,key,accepted", [
    ('mass = "456 g"', "mass = 1e300", "body[0].mass", "expected a mass in (1e-6 kg, 10000 kg)"),
    ('radius = "34 mm"', 'radius = "1e300 m"', "wheel.shape.radius",
     "expected a length in (1e-6 m, 100 m)"),
    ('gravity = "9.81 m/s^2"', "gravity = 1.8e308", "gravity", "finite"),
    ('gravity = "9.81 m/s^2"', "gravity = 1.7e308", "gravity", "expected an acceleration"),
])
def test_overflowing_magnitudes_name_the_key(old, new, key, accepted, capsys):
    f = _robot(old, new)
    for command in (["model", f], ["design", f, "-o", "d.json"]):
        _refused(command, key, capsys, accepted=accepted)


# ----------------------------------------------------------------------------- silently accepted
@pytest.mark.parametrize("option", ["--setpoint", "--disturbance"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e300", "1001"])
def test_robust_options_of_scenarios_not_run(option, value, capsys):
    _refused(["robust", option, value, "--runs", "1", "-o", "r.csv"], option, capsys)


@pytest.mark.parametrize("value", [1.5, 2.9, True, 2.0, "2"])
def test_json_sweep_order_stays_an_integer(value, capsys):
    path = _json_sweep(lambda d: d["designs"][0].__setitem__("order", value))
    _refused(["design", "--from-sweep", path, "--row", "0", "-o", "d.json"], "--from-sweep",
             capsys, accepted="`order` must be an integer")


@pytest.mark.parametrize("value", ["1.5", "2.9", "true", "2.0"])
def test_csv_sweep_order_stays_an_integer(value, capsys):
    path = _csv_sweep(_set_csv("order", value))
    _refused(["design", "--from-sweep", path, "--row", "0", "-o", "d.json"], "--from-sweep",
             capsys, accepted="`order` must be an integer")


def _design_json(argv, capsys) -> dict:
    capsys.readouterr()
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_row_is_the_index_column_not_the_position(capsys):
    # rows reversed and the first two deleted: --row 3 is still design 3 (fc 0.4, r 500)
    def edit(header, rows):
        return [rows[0], *rows[1:][::-1][:2]]
    path = _csv_sweep(edit)
    want = _design_json(["design", "--r", "500", "--fc", "0.4"], capsys)
    got = _design_json(["design", "--from-sweep", path, "--row", "3"], capsys)
    assert got["K"] == pytest.approx(want["K"], rel=1e-12)
    _refused(["design", "--from-sweep", path, "--row", "0"], "--row", capsys,
             accepted="`index` column")
    rev = _json_sweep(lambda d: d.__setitem__("designs", d["designs"][::-1]))
    got = _design_json(["design", "--from-sweep", rev, "--row", "3"], capsys)
    assert got["K"] == pytest.approx(want["K"], rel=1e-12)


def test_tampered_index_column(capsys):
    path = _json_sweep(lambda d: d["designs"][0].__setitem__("index", 0.5))
    _refused(["design", "--from-sweep", path, "--row", "0"], "--from-sweep", capsys,
             accepted="`index` must be an integer")
    path = _json_sweep(lambda d: d["designs"][1].__setitem__("index", 0))
    _refused(["design", "--from-sweep", path, "--row", "0"], "--from-sweep", capsys,
             accepted="appears 2 times")


@pytest.mark.parametrize("speed", ["350 rpm/rad", "36.6 rad/s/rad"])
def test_speed_whose_angle_cancels(speed, capsys):
    f = _robot('no_load_speed = "350 rpm"', f'no_load_speed = "{speed}"')
    _refused(["model", f], "motor.datasheet.no_load_speed", capsys,
             accepted="expected an angular speed")


def test_frequency_whose_angle_cancels():
    from balbot_cli.robot.units import UnitConversionError, to_si

    with pytest.raises(UnitConversionError, match="cancel"):
        to_si("350 rpm/rad", "frequency")
    assert to_si("10.3 mV*s", "back_emf_constant") == pytest.approx(0.0103)  # SI's implicit rad
    assert to_si("2.2 rad/s", "frequency") == pytest.approx(2.2 / (2 * 3.141592653589793))



@pytest.mark.parametrize("make", [
    lambda: __import__("pydantic_core").SchemaError(
        'Error building "default" validator:\n  SchemaError: Error building "literal"'
        ' validator:\n  KeyboardInterrupt: '),
    lambda: RuntimeError("wrapped"),
])
def test_an_interrupt_that_a_library_wrapped_is_still_an_interrupt(monkeypatch, capsys, make):
    """pydantic-core turns a SIGINT that lands while it builds a validator into a
    SchemaError naming the KeyboardInterrupt (a fresh clone's first run, machine loaded: the
    SIGINT test above failed so once); a KeyboardInterrupt in an exception's chain is the
    same. Both are one line and 130, as an interrupt anywhere else."""
    import balbot_cli.cli.app as app

    exc = make()
    if isinstance(exc, RuntimeError):
        exc.__context__ = KeyboardInterrupt()

    def boom(args, debug):
        raise exc

    monkeypatch.setattr(app, "_run", boom)
    assert app.main(["model"]) == 130
    assert capsys.readouterr().err.splitlines() == ["balbot: interrupted"]
    other = ValueError("not an interrupt")
    monkeypatch.setattr(app, "_run", lambda args, debug: (_ for _ in ()).throw(other))
    with pytest.raises(ValueError):
        app.main(["model"])
