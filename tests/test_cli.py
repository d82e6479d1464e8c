"""The command line: exit codes, one-line errors, JSON keys, lazy imports, no partial files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli import __version__
from balbot_cli.cli.app import main

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    assert run(capsys, "--version") == (0, f"balbot {__version__}\n", "")


def test_help_lists_the_commands(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for command in ("model", "init", "schema"):
        assert f"  {command}" in out


def test_model_text_has_the_tables(capsys):
    code, out, err = run(capsys, "model")
    assert (code, err) == (0, "")
    for needle in ("Composite body", "mass           1.0555 kg", "Open-loop poles", "unstable",
                   "A =", "B =", "controllable"):
        assert needle in out


def test_model_json_keys_and_values(capsys, lab_model):
    code, out, _ = run(capsys, "model", "--json")
    assert code == 0
    data = json.loads(out)
    for key in ("mass", "com", "inertia"):
        assert key in data["body"]
    for key in ("states", "input", "M", "Fv", "G", "A", "B", "poles"):
        assert key in data["model"]
    assert data["model"]["states"] == ["gamma", "theta", "gamma_dot", "theta_dot"]
    assert data["model"]["input"] == "u_a"
    assert_close(data["model"]["A"], lab_model.linear.A, rtol=1e-15)
    assert np.shape(data["model"]["B"]) == (4, 1)
    assert np.shape(data["body"]["inertia"]) == (3, 3)
    poles = sorted(complex(re, im).real for re, im in data["model"]["poles"])
    assert_close(poles, sorted(lab_model.linear.poles.real), rtol=1e-15)
    assert data["params_sha256"] == lab_model.params.sha256


def test_model_json_is_byte_identical_across_processes(capsys):
    # another interpreter with another string-hash seed: no set/dict-order or id() leaks
    code = "import sys; from balbot_cli.cli.app import main; sys.exit(main(['model', '--json']))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           cwd=ROOT, env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert (other.returncode, other.stderr) == (0, "")
    assert run(capsys, "model", "--json") == (0, other.stdout, "")


BROKEN = {
    "syntax.toml": (b'name = "x"\nbody = = 1\n', "TOML syntax error"),
    "empty.toml": (b"", "file is empty"),
    "unknown.toml": (None, "colour: unknown key"),
}


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b'name = "x"\nbody = = 1\n', "TOML syntax error: Invalid value (at line 2, column 8)"),
        (b"", "file is empty"),
        ("colour = 'red'\n", "colour: unknown key"),
        ("<-mass", "body[0].mass: missing (required key)"),
        ('<mass = "456 g"|mass = "456 mm"', "body[0].mass: '456 mm' has units of mm"),
        ('<mass = "456 g"|mass = -1', "body[0].mass: must be greater than 0 kg (got -1)"),
        ('<mass = "456 g"|mass = nan', "body[0].mass: must be a finite number (got nan)"),
        ('<mass = "456 g"|mass = inf', "body[0].mass: must be a finite number (got inf)"),
        ('<mass = "456 g"|mass = [1]', "body[0].mass: must be a number or a string with a unit"),
    ],
)
def test_broken_files_get_one_line_and_exit_2(capsys, tmp_path, lab, content, expected):
    if isinstance(content, str) and content.startswith("<-"):
        text = lab.text.replace('mass = "456 g"\n', "", 1)
    elif isinstance(content, str) and content.startswith("<"):
        old, new = content[1:].split("|")
        text = lab.text.replace(old, new, 1)
    elif isinstance(content, str):
        text = content + lab.text
    else:
        text = None
    path = tmp_path / "robot.toml"
    path.write_bytes(content if text is None else text.encode())
    code, out, err = run(capsys, "model", str(path))
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"balbot: error: {path}: ")
    assert expected in err, err
    assert "Traceback" not in err


def test_missing_file_and_directory(capsys, tmp_path):
    assert run(capsys, "model", str(tmp_path / "no.toml")) == (
        2, "", f"balbot: error: {tmp_path / 'no.toml'}: no such file\n")
    code, _, err = run(capsys, "model", str(tmp_path))
    assert code == 2 and "is a directory" in err


def test_debug_shows_the_traceback(tmp_path):
    from balbot_cli.errors import ParameterError

    with pytest.raises(ParameterError):
        main(["--debug", "model", str(tmp_path / "no.toml")])


def test_unknown_option_is_a_usage_error(capsys):
    code, out, err = run(capsys, "model", "--bogus")
    assert code == 2 and out == ""
    assert err == "balbot: error: No such option: --bogus\n"


def test_init_writes_a_copy_and_refuses_to_overwrite(capsys, tmp_path, lab):
    target = tmp_path / "robot.toml"
    code, _, err = run(capsys, "init", str(target))
    renamed = lab.text.replace('name = "lab-robot"', 'name = "robot"')
    assert code == 0 and target.read_text() == renamed
    target.write_text("# mine\n")
    code, _, err = run(capsys, "init", str(target))
    assert code == 2 and "exists; use --force" in err
    assert target.read_text() == "# mine\n"
    assert run(capsys, "init", str(target), "--force")[0] == 0
    assert target.read_text() == renamed
    assert run(capsys, "init", str(tmp_path / "missing" / "r.toml"))[0] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.toml"]  # no temp files left


def test_schema_is_json_schema_of_the_file(capsys, lab):
    code, out, _ = run(capsys, "schema")
    assert code == 0
    schema = json.loads(out)
    assert schema["additionalProperties"] is False
    assert {"name", "body", "wheel", "rotor", "motor"} <= set(schema["required"])


# pint imports the bare `scipy` package (~10 ms) for its compat layer when it exists; the
# costly parts are scipy's submodules, matplotlib and python-control.
HEAVY = ("scipy.linalg", "scipy.signal", "scipy.integrate", "matplotlib", "control")


@pytest.mark.parametrize(("argv", "heavy"), [(["--help"], ("scipy", *HEAVY)),
                                             (["--version"], ("scipy", *HEAVY)),
                                             (["model", "--json"], HEAVY)])
def test_fast_commands_do_not_import_heavy_libraries(argv, heavy):
    code = (
        "import sys; from balbot_cli.cli.app import main; import io, contextlib\n"
        f"with contextlib.redirect_stdout(io.StringIO()): rc = main({argv!r})\n"
        f"heavy = [m for m in {heavy!r} if m in sys.modules]\n"
        "print(rc, heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "0 []"


def test_console_script_end_to_end(tmp_path):
    exe = Path(sys.executable).with_name("balbot")
    if not exe.exists():
        pytest.skip("console script not installed (run through `make test`)")
    done = subprocess.run([exe, "model", str(tmp_path / "x.toml")], capture_output=True,
                          text=True)
    assert done.returncode == 2
    assert done.stderr == f"balbot: error: {tmp_path / 'x.toml'}: no such file\n"


# ----------------------------------------------------------------------------- design
DESIGN_KEYS = {"Ts", "Phi", "Gamma", "H", "K", "Ki", "Nx", "Nu", "poles", "margins", "weights"}


def test_design_json_keys_and_bryson_defaults(capsys, lab):
    code, out, err = run(capsys, "design", "--json")
    assert (code, err) == (0, "")
    data = json.loads(out)
    assert DESIGN_KEYS <= set(data)
    assert {"gain_min", "gain_max", "phase_deg", "disk"} <= set(data["margins"])
    d = lab.robot.design
    # Bryson's rule from the [design] table: Q = diag(1/gamma_max^2, 1/theta_max^2, 0, 0)
    assert_close(data["weights"]["q"], [(18 / np.pi) ** 2, (360 / np.pi) ** 2, 0, 0], rtol=1e-12)
    assert_close(data["weights"]["r"], d.rho / d.u_max**2, rtol=1e-15)
    assert data["weights"]["qi"] == d.integrator_weight
    assert len(data["K"]) == 4 and isinstance(data["Ki"], float)
    assert data["Ts"] == 0.01
    assert all(abs(complex(re, im)) < 1 for re, im in data["poles"])


def test_design_options_override_and_no_integral(capsys):
    code, out, _ = run(capsys, "design", "--json", "--no-integral", "--q", "1,2,0,0", "--r", "3",
                       "--ts", "0.005")
    assert code == 0
    data = json.loads(out)
    assert data["Ki"] is None and data["Ts"] == 0.005
    assert data["weights"] == {"q": [1.0, 2.0, 0.0, 0.0], "qi": None, "r": 3.0}
    assert len(data["poles"]) == 4


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--q", "1,2,3"], "--q: expected 4 comma-separated numbers >= 0"),
        (["--q", "1,-2,0,0"], "--q: expected 4 comma-separated numbers >= 0"),
        (["--q", "1,nan,0,0"], "--q: expected 4 comma-separated numbers >= 0"),
        (["--r", "0"], "--r: expected a finite number > 0, got 0.0"),
        (["--r", "nan"], "--r: expected a finite number > 0"),
        (["--qi", "-1"], "--qi: expected a finite number >= 0"),
        (["--ts", "0"], "--ts: expected a sample time 0 < Ts <= 1 s, got 0.0"),
        (["--ts", "5"], "--ts: expected a sample time 0 < Ts <= 1 s, got 5.0"),
        (["--q", "0,0,0,0", "--qi", "0"], "--q/--qi: no stabilizing LQR design:"),
        (["--r", "1e300"], "--r: no stabilizing LQR design:"),
        (["--ts", "-0.01"], "--ts: expected a sample time 0 < Ts <= 1 s"),
        (["--ts", "abc"], "--ts: cannot read 'abc'"),
    ],
)
def test_bad_design_options_exit_2_with_one_line(capsys, args, expected):
    code, out, err = run(capsys, "design", *args)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("balbot: error: ") and expected in err, err


def test_design_output_file_records_the_parameter_hash(capsys, tmp_path, lab):
    target = tmp_path / "design.json"
    code, _, err = run(capsys, "design", "-o", str(target))
    assert code == 0 and f"wrote {target}" in err
    saved = json.loads(target.read_text())
    assert saved["params_sha256"] == lab.sha256
    assert saved["kind"] == "balbot-design"
    assert DESIGN_KEYS <= set(saved["design"])


def test_design_refused_leaves_no_output_file(capsys, tmp_path):
    target = tmp_path / "design.json"
    assert run(capsys, "design", "--r", "-1", "-o", str(target))[0] == 2
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- filter
def test_filter_json_keys(capsys, lab):
    code, out, _ = run(capsys, "filter", "--json")
    assert code == 0
    data = json.loads(out)
    for key in ("order", "fc", "Tc", "Ts", "method", "bias_error", "drift_error"):
        assert key in data
    for key in ("lowpass", "highpass", "velocity"):
        assert set(data[key]) == {"num", "den"}
    assert data["order"] == 1 and data["fc"] == 0.2  # the lab file's [estimator]
    assert_close(data["Tc"], 1 / (2 * np.pi * 0.2), rtol=1e-15)
    # exactly complementary: H + (1 - H) = 1 with a common denominator
    assert_close(np.add(data["lowpass"]["num"], data["highpass"]["num"]), data["lowpass"]["den"],
                 rtol=0, atol=1e-15)


def test_filter_tc_option_and_zoh_warning(capsys):
    code, out, err = run(capsys, "filter", "--tc", "0.5", "--order", "3", "--method", "zoh",
                         "--json")
    assert code == 0 and json.loads(out)["Tc"] == 0.5
    assert "balbot: warning: zoh" in err


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--order", "4"], "--order: must be 1, 2 or 3 (got 4)"),
        (["--order", "0"], "--order: must be 1, 2 or 3 (got 0)"),
        (["--fc", "0"], "--fc:"),
        (["--fc", "-1"], "--fc:"),
        (["--fc", "50"], "--fc: must be below the Nyquist frequency"),
        (["--fc", "1", "--tc", "1"], "give either --fc or --tc, not both"),
        (["--method", "euler"], "--method: unknown method 'euler'"),
    ],
)
def test_bad_filter_options_exit_2(capsys, args, expected):
    code, out, err = run(capsys, "filter", *args)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and expected in err, err


# ----------------------------------------------------------------------------- simulate
def test_simulate_json_keys(capsys):
    code, out, _ = run(capsys, "simulate", "--json", "--t-end", "3", "--latency", "0")
    assert code == 0
    data = json.loads(out)
    for key in ("fell", "max_abs_theta", "final_theta", "final_position", "peak_voltage",
                "saturated_fraction", "settling_time"):
        assert key in data
    assert data["fell"] is False
    # without latency the largest tilt is the initial 5 deg (the controller turns it back at
    # once): exact
    assert_close(data["max_abs_theta"], np.radians(5), rtol=1e-15)
    # with the file's 4.6 ms the robot falls on until the first duty lands: a little more
    # (the linear pendulum's free fall over 4.4 ms is theta0 cosh(~15/s x 4.4 ms) = 1.002
    # theta0; the first duties then act late too)
    code, out, _ = run(capsys, "simulate", "--json", "--t-end", "3")
    late = json.loads(out)["max_abs_theta"]
    assert np.radians(5) < late < np.radians(5) * 1.05


def test_simulate_monte_carlo(capsys, tmp_path):
    target = tmp_path / "runs.csv"
    code, out, err = run(capsys, "simulate", "--runs", "3", "--t-end", "2", "--json", "-o",
                         str(target))
    assert code == 0 and f"wrote {target}" in err
    data = json.loads(out)
    assert data["runs"] == 3 and [r["seed"] for r in data["per_run"]] == [0, 1, 2]
    assert target.read_text().splitlines()[0].startswith("seed,fell,")
    assert len(target.read_text().splitlines()) == 4


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--runs", "0"], "--runs: expected a whole number of runs from 1 to 100000"),
        (["--theta0", "95"], "--theta0: expected a tilt with |theta0| < 90 deg"),
        (["--t-end", "0"], "--t-end:"),
        (["--seed", "-1"], "--seed:"),
    ],
)
def test_bad_simulate_options_exit_2(capsys, tmp_path, args, expected):
    target = tmp_path / "run.csv"
    code, out, err = run(capsys, "simulate", *args, "-o", str(target))
    assert code == 2 and out == "" and expected in err, err
    assert not target.exists()


# ----------------------------------------------------------------------------- output files
def test_output_path_that_is_a_folder_is_refused(capsys, tmp_path):
    code, out, err = run(capsys, "design", "-o", str(tmp_path))
    assert (code, out) == (2, "")
    assert err == f"balbot: error: -o: '{tmp_path}' is a folder; give a file name\n"
    assert list(tmp_path.iterdir()) == []


def test_failed_multi_file_export_leaves_nothing_behind(capsys, tmp_path):
    (tmp_path / "balbot_controller.c").mkdir()  # the last file cannot be written
    code, _, err = run(capsys, "export-controller", "-o", str(tmp_path))
    assert code == 2 and "balbot_controller.c' is a folder" in err
    assert [p.name for p in tmp_path.iterdir()] == ["balbot_controller.c"]


def test_written_files_follow_the_umask(capsys, tmp_path):
    import os

    old = os.umask(0o022)
    try:
        assert run(capsys, "design", "-o", str(tmp_path / "d.json"))[0] == 0
    finally:
        os.umask(old)
    assert (tmp_path / "d.json").stat().st_mode & 0o777 == 0o644


def test_unstable_tilt_filter_is_not_exported(capsys, tmp_path, lab):
    text = lab.text.replace('method = "backward-euler"', 'method = "forward-euler"').replace(
        'crossover = "0.2 Hz"', 'crossover = "40 Hz"')
    params = tmp_path / "fe.toml"
    params.write_text(text)
    code, out, err = run(capsys, "export-gains", str(params), "--format", "c", "-o",
                         str(tmp_path / "g.h"))
    assert (code, out) == (2, "")
    assert "estimator.method: the forward-euler tilt filter is unstable" in err
    assert not (tmp_path / "g.h").exists()
    code, out, err = run(capsys, "filter", str(params))  # the analysis still shows it
    assert code == 0 and "UNSTABLE" in out and "balbot: warning: forward-euler" in err


def test_lost_filter_properties_are_warned_by_every_command(capsys, tmp_path, lab):
    params = tmp_path / "zoh.toml"
    params.write_text(lab.text.replace('method = "backward-euler"', 'method = "zoh"')
                      .replace("order = 1 ", "order = 2 "))
    # (the zoh filter's design is fragile with the file's latency: --force)
    code, _, err = run(capsys, "export-gains", str(params), "--format", "json", "--force")
    assert code == 0
    assert err.startswith("balbot: warning: zoh: high-pass has only 1 zero at z = 1")


def test_crossover_above_nyquist_after_ts_names_the_file_key(capsys, tmp_path, lab):
    params = tmp_path / "fc.toml"
    params.write_text(lab.text.replace('crossover = "0.2 Hz"', 'crossover = "0.6 Hz"'))
    code, _, err = run(capsys, "simulate", str(params), "--ts", "1")
    assert code == 2
    assert "estimator.crossover at --ts 1 s: must be below the Nyquist frequency 0.5 Hz" in err


def test_simulate_a_saved_design_is_the_same_run(capsys, tmp_path):
    saved = tmp_path / "d.json"
    assert run(capsys, "design", "-o", str(saved))[0] == 0
    fresh = run(capsys, "simulate", "--json", "--t-end", "2")
    loaded = run(capsys, "simulate", "--design", str(saved), "--json", "--t-end", "2")
    assert fresh[0] == loaded[0] == 0 and fresh[1] == loaded[1]
    code, _, err = run(capsys, "simulate", "--design", str(saved), "--no-integral")
    assert code == 2 and "--design: cannot be combined with --no-integral" in err


def test_design_reports_the_margins_as_implemented(capsys):
    code, out, _ = run(capsys, "design", "--json")
    data = json.loads(out)
    assert code == 0 and set(data["margins_implemented"]) == set(data["margins"])
    # the estimator in the loop can only cost margin (tests/test_loop.py checks the values)
    assert data["margins_implemented"]["gain_max"] < data["margins"]["gain_max"]
    code, out, _ = run(capsys, "design")
    assert "Margins as implemented (with the estimator in the loop)" in out


@pytest.mark.parametrize("engine", ["mujoco", "simavr"])
@pytest.mark.parametrize("how", ["symlink", "hardlink"])
def test_verify_plot_never_replaces_its_parameter_file(capsys, tmp_path, engine, how):
    """Issue 31's data loss: `verify ROBOT --plot P` with P a link to ROBOT is refused before
    any work, naming --plot, and the parameter file keeps its bytes."""
    robot = tmp_path / "robot.toml"
    robot.write_bytes((Path(__file__).resolve().parent.parent / "params" / "lab_robot.toml")
                      .read_bytes())
    before = robot.read_bytes()
    plot = tmp_path / "plot.svg"
    (plot.symlink_to if how == "symlink" else plot.hardlink_to)(robot)
    code, out, err = run(capsys, "verify", str(robot), "--engine", engine, "--plot", str(plot))
    assert code == 2 and out == ""
    assert err.startswith("balbot: error: --plot: ") and "input PARAMS" in err, err
    assert robot.read_bytes() == before


@pytest.mark.parametrize("args, expected", [
    (["robust", "--first", "1e30"], "--first: expected an integer, got '1e30'"),
    (["robust", "--runs", "2.5"], "--runs: expected an integer, got '2.5'"),
    (["simulate", "--t-end", "ten"], "--t-end: expected a number, got 'ten'"),
    (["design", "--r", "1,2"], "--r: expected a number, got '1,2'"),
])
def test_a_value_the_option_type_refuses_is_said_like_every_refusal(capsys, args, expected):
    """An integer or number option given what is not one: one line ``--option: expected
    ..., got '...'`` (the form of balbot's own refusals), exit 2, not the option parser's
    ``Invalid value for '--first': '1e30' is not a valid int.``"""
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"balbot: error: {expected}"]


@pytest.mark.parametrize("make", [
    lambda tmp: ["design", "a" * 5000],
    lambda tmp: ["simulate", str(tmp / ("d/" * 2000)) + "robot.toml"],
    lambda tmp: ["simulate", "--design", str(tmp / ("e" * 300 + ".json"))],
])
def test_a_very_long_path_is_named_shortened(capsys, tmp_path, make):
    """A path of thousands of characters is refused in one readable line: its first and
    last 60 characters and its length, not the whole path."""
    args = make(tmp_path)
    path = next(a for a in args[1:] if len(a) > 250)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and len(err[0]) < 400, err
    assert f"({len(path)} characters)" in err[0] and path[:60] in err[0]
