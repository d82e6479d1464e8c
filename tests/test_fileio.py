"""Issue 12: outputs that never destroy anything, inputs that never hang.

One test (at least) per reproduction of the issue, through the CLI where the issue
used the CLI, plus the folder swap under injected faults and real kills.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from balbot_cli import fileio
from balbot_cli.cli.app import main
from balbot_cli.errors import InputError, OptionError
from balbot_cli.robot.params import default_params_text

ROOT = os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="mknod needs root")


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *parts: str) -> None:
    assert err.startswith("balbot: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for part in parts:
        assert part in err, (part, err)


@pytest.fixture
def params(tmp_path) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(default_params_text(), "utf-8")
    return p


@pytest.fixture(scope="module")
def design_json(tmp_path_factory) -> Path:
    from balbot_cli.cli.common import dump_json
    from balbot_cli.design.designfile import design_file_dict
    from balbot_cli.design.stages import build_design
    from balbot_cli.robot.params import load_params

    p = tmp_path_factory.mktemp("design") / "d.json"
    p.write_text(dump_json(design_file_dict(build_design(load_params()))))
    return p


def chardev(path: Path) -> Path:
    os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a copy of /dev/null
    return path


# ----------------------------------------------------------------------------- -o devices
@needs_root
@pytest.mark.parametrize("argv", [["export-gains", "--format", "c"], ["design"],
                                  ["simulate", "--t-end", "0.1"]])
def test_output_to_a_device_is_refused_and_the_device_stays(capsys, tmp_path, argv):
    dev = chardev(tmp_path / "n")
    code, out, err = run(capsys, *argv, "-o", str(dev))
    assert (code, out) == (2, "")
    one_line_error(err, "-o: ", "is a character device, not a regular file")
    assert stat.S_ISCHR(os.lstat(dev).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["n"]


@needs_root
def test_output_through_a_symlink_to_a_device_is_refused(capsys, tmp_path):
    dev = chardev(tmp_path / "n")
    (tmp_path / "link").symlink_to(dev)
    code, _, err = run(capsys, "design", "-o", str(tmp_path / "link"))
    assert code == 2
    one_line_error(err, "character device (through a symbolic link)")
    assert (tmp_path / "link").is_symlink() and stat.S_ISCHR(os.lstat(dev).st_mode)


def test_output_to_a_fifo_or_socket_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(tmp_path / "sock"))
    try:
        for target, kind in ((fifo, "FIFO"), (tmp_path / "sock", "socket")):
            # a subprocess: if a regression opened the FIFO, the timeout would catch it
            done = subprocess.run([sys.executable, "-m", "balbot_cli", "export-gains",
                                   "--format", "json", "-o", str(target)],
                                  capture_output=True, text=True, timeout=60)
            assert done.returncode == 2 and done.stdout == ""
            one_line_error(done.stderr, kind)
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
        assert stat.S_ISSOCK(os.lstat(tmp_path / "sock").st_mode)
    finally:
        sock.close()


def test_overwriting_a_regular_file_says_so(capsys, tmp_path):
    target = tmp_path / "g.h"
    target.write_text("old")
    code, out, err = run(capsys, "export-gains", "--format", "c", "-o", str(target))
    assert (code, out, err) == (0, "", f"overwrote {target}\n")
    assert target.read_text().startswith("/*")


def test_a_symlink_to_a_regular_file_is_written_through(capsys, tmp_path):
    real = tmp_path / "real.json"
    real.write_text("{}")
    (tmp_path / "link.json").symlink_to(real)
    assert run(capsys, "export-gains", "--format", "json", "-o", str(tmp_path / "link.json")
               )[0] == 0
    assert (tmp_path / "link.json").is_symlink()
    assert json.loads(real.read_text())["robot"]


def test_dangling_symlink_and_missing_parent_are_refused(capsys, tmp_path):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    code, _, err = run(capsys, "design", "-o", str(tmp_path / "dangling"))
    assert code == 2
    one_line_error(err, "dangling")
    code, _, err = run(capsys, "design", "-o", str(tmp_path / "no" / "d.json"))
    assert code == 2
    one_line_error(err, "does not exist")
    assert not (tmp_path / "nowhere").exists() and not (tmp_path / "no").exists()


# ----------------------------------------------------------------------------- -o == input
@pytest.mark.parametrize("argv", [["design"], ["export-gains", "--format", "c"],
                                  ["simulate", "--t-end", "0.1"]])
def test_output_onto_the_parameter_file_is_refused(capsys, params, argv):
    before = params.read_bytes()
    code, out, err = run(capsys, *argv, str(params), "-o", str(params))
    assert (code, out) == (2, "")
    one_line_error(err, "is the command's input PARAMS")
    assert params.read_bytes() == before


def test_output_onto_a_hard_link_or_symlink_of_the_input_is_refused(capsys, params, tmp_path):
    os.link(params, tmp_path / "hard.toml")
    (tmp_path / "soft.toml").symlink_to(params)
    before = params.read_bytes()
    for alias in ("hard.toml", "soft.toml"):
        code, _, err = run(capsys, "design", str(params), "-o", str(tmp_path / alias))
        assert code == 2
        one_line_error(err, "is the command's input PARAMS")
    assert params.read_bytes() == before


def test_output_onto_the_design_file_is_refused(capsys, design_json, tmp_path):
    d = tmp_path / "D.json"
    d.write_bytes(design_json.read_bytes())
    code, _, err = run(capsys, "export-gains", "--design", str(d), "--format", "json",
                       "-o", str(d))
    assert code == 2
    one_line_error(err, "is the command's input --design")
    assert d.read_bytes() == design_json.read_bytes()


@pytest.mark.parametrize("command", ["report", "export-controller"])
def test_folder_output_holding_an_input_is_refused(capsys, params, tmp_path, command):
    folder = tmp_path / "dir"
    folder.mkdir()
    inner = folder / "robot.toml"
    inner.write_bytes(params.read_bytes())
    code, _, err = run(capsys, command, str(inner), "-o", str(folder))
    assert code == 2
    one_line_error(err, "holds the command's input PARAMS")
    assert [p.name for p in folder.iterdir()] == ["robot.toml"]


# ----------------------------------------------------------------------------- inputs
@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom", "/dev/null"])
def test_devices_as_params_are_refused_without_reading(capsys, device):
    code, out, err = run(capsys, "model", device)
    assert (code, out) == (2, "")
    one_line_error(err, f"{device}: is a character device, expected a TOML parameter file")


def test_devices_as_design_file_are_refused(capsys):
    code, _, err = run(capsys, "export-gains", "--format", "c", "--design", "/dev/zero")
    assert code == 2
    one_line_error(err, "--design: /dev/zero: is a character device")


def test_fifo_as_params_or_design_does_not_hang(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for argv in (["model", str(fifo)], ["export-gains", "--format", "c", "--design", str(fifo)]):
        done = subprocess.run([sys.executable, "-m", "balbot_cli", *argv],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2
        one_line_error(done.stderr, "is a FIFO")


def test_fifo_swapped_in_after_the_check_does_not_block(tmp_path, monkeypatch):
    """The open itself is non-blocking: a FIFO that replaces the file between the stat
    and the open is refused (fstat), not waited on."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    real_stat = os.stat
    monkeypatch.setattr(fileio.os, "stat", lambda p, *a, **k: real_stat(__file__))
    with pytest.raises(InputError, match="is a FIFO"):
        fileio.read_input(fifo, fail=InputError)


def test_oversized_input_is_refused(capsys, tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:  # sparse: nothing is really written
        fh.truncate(fileio.MAX_INPUT_BYTES + 1)
    code, _, err = run(capsys, "model", str(big))
    assert code == 2
    one_line_error(err, "is larger than 1 MiB")
    exact = tmp_path / "exact.bin"
    exact.write_bytes(b"x" * fileio.MAX_INPUT_BYTES)
    assert len(fileio.read_input(exact, fail=InputError).data) == fileio.MAX_INPUT_BYTES


def test_a_file_growing_past_the_limit_is_read_with_a_bound(tmp_path, monkeypatch):
    p = tmp_path / "grows"
    p.write_bytes(b"x" * (fileio.MAX_INPUT_BYTES + 10))
    real_stat = os.stat

    class Small:  # the stat says small, the content is not (it grew after the stat)
        def __init__(self, st):
            self.st_mode, self.st_size = st.st_mode, 10

    monkeypatch.setattr(fileio.os, "stat", lambda path, *a, **k: Small(real_stat(path)))
    with pytest.raises(InputError, match="larger than 1 MiB"):
        fileio.read_input(p, fail=InputError)


def test_deeply_nested_toml_is_refused_before_parsing(capsys, tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "{a = " * 10_000 + "1" + "}" * 10_000 + "\n")
    code, _, err = run(capsys, "model", str(deep))
    assert code == 2
    one_line_error(err, f"nested deeper than {fileio.MAX_NESTING} levels")
    arrays = tmp_path / "arrays.toml"
    arrays.write_text("x = " + "[" * 33 + "]" * 33 + "\n")
    assert run(capsys, "model", str(arrays))[0] == 2


def test_brackets_in_strings_and_comments_do_not_count(tmp_path, lab):
    from balbot_cli.robot.params import load_params

    text = default_params_text()
    p = tmp_path / "ok.toml"
    p.write_text("# " + "[" * 100 + "\n" + text.replace(
        'name = "lab-robot"', 'name = "lab-robot"  # {{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{', 1))
    assert load_params(p).robot.name == lab.robot.name
    fileio.check_nesting('x = "' + "[" * 100 + '"\ny = \'' + "{" * 100 + "'\n",
                         syntax="toml", fail=InputError)
    fileio.check_nesting('{"a": "' + "[" * 100 + '\\"[["}', syntax="json", fail=InputError)
    with pytest.raises(InputError):
        fileio.check_nesting("[" * 33, syntax="json", fail=InputError)
    fileio.check_nesting("[" * 32 + "]" * 32, syntax="json", fail=InputError)


def test_deeply_nested_design_json_is_refused(capsys, tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    code, _, err = run(capsys, "export-gains", "--format", "c", "--design", str(deep))
    assert code == 2
    one_line_error(err, "--design: ", "nested deeper than 32 levels")


@pytest.mark.parametrize("where", ["params", "output", "design", "folder"])
def test_overlong_path_components_give_one_line(capsys, tmp_path, where):
    long = str(tmp_path / ("x" * 300))
    argv = {"params": ["model", long], "output": ["design", "-o", long],
            "design": ["export-gains", "--format", "c", "--design", long],
            "folder": ["export-controller", "-o", long]}[where]
    code, _, err = run(capsys, *argv)
    assert code == 2
    one_line_error(err, "longer than 255 bytes")


@pytest.mark.skipif(ROOT, reason="root reads every file")
def test_unreadable_input_gives_one_line(capsys, params):
    params.chmod(0)
    code, _, err = run(capsys, "model", str(params))
    assert code == 2
    one_line_error(err, "cannot read")


def test_unreadable_input_gives_one_line_even_as_root(tmp_path, monkeypatch):
    p = tmp_path / "r.toml"
    p.write_text("x = 1\n")

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(fileio.os, "open", denied)
    with pytest.raises(InputError, match=r"^cannot read \(Permission denied\)$"):
        fileio.read_input(p, fail=InputError)


# ----------------------------------------------------------------------------- flags
@pytest.mark.parametrize(("argv", "expected"), [
    (["simulate", "--disturbance", "1e6"], "--disturbance: expected a voltage with |V| <= 100"),
    (["simulate", "--disturbance", "-101"], "|V| <= 100"),
    (["simulate", "--theta0", "90"], "--theta0: expected a tilt with |theta0| < 90 deg"),
    (["simulate", "--setpoint", "1e4"], "--setpoint: expected |setpoint| <= 1000 m"),
    (["simulate", "--t-end", "1e5"], "--t-end: expected 0 < t_end <= 3600 s"),
    (["simulate", "--runs", "0"], "--runs: "),
    (["simulate", "--runs", "1000001"], "--runs: expected a whole number of runs from 1 to"
                                        " 100000"),
    (["design", "--ts", "2"], "--ts: expected a sample time 0 < Ts <= 1 s"),
    (["filter", "--fc", "1e6"], "--fc: must be below the Nyquist frequency 50 Hz"),
    (["filter", "--fc", "0"], "--fc: must be a finite number greater than 0 Hz"),
    (["filter", "--method", ""], "--method: unknown method ''; accepted: backward-euler"),
])
def test_flags_outside_their_bounds_name_the_bound(capsys, argv, expected):
    code, out, err = run(capsys, *argv)
    assert (code, out) == (2, "")
    one_line_error(err, expected)


def test_debug_after_the_command_is_a_usage_error(capsys):
    code, out, err = run(capsys, "model", "--debug")
    assert (code, out) == (2, "")
    one_line_error(err, "No such option: --debug")
    with pytest.raises(InputError):  # as a global option it still shows the traceback
        main(["--debug", "model", "/nonexistent.toml"])


# ----------------------------------------------------------------------------- saved designs
@pytest.mark.parametrize(("edit", "field"), [
    (lambda m: m.__setitem__("phase_deg", 89.0), "design.margins.phase_deg"),
    (lambda m: m.__setitem__("gain_max", 1000), "design.margins.gain_max"),
    (lambda m: m.__setitem__("phase_deg", "sixty"), "design.margins.phase_deg"),
    (lambda m: m["disk"].__setitem__("alpha", None), "design.margins.disk.alpha"),
])
def test_report_refuses_tampered_margins(capsys, design_json, tmp_path, edit, field):
    data = json.loads(design_json.read_text())
    edit(data["design"]["margins"])
    d = tmp_path / "t.json"
    d.write_text(json.dumps(data))
    code, _, err = run(capsys, "report", "--design", str(d), "-o", str(tmp_path / "rep"))
    assert code == 2
    one_line_error(err, field)
    assert not (tmp_path / "rep").exists()


def test_nan_in_a_design_file_is_refused(capsys, design_json, tmp_path):
    text = design_json.read_text()
    data = json.loads(text)
    data["design"]["margins"]["phase_deg"] = float("nan")
    d = tmp_path / "nan.json"
    d.write_text(json.dumps(data))  # writes NaN (not JSON, but Python reads it)
    code, _, err = run(capsys, "export-gains", "--format", "c", "--design", str(d))
    assert code == 2
    one_line_error(err, "design.margins.phase_deg = nan")


def test_an_untouched_design_file_loads_and_gives_the_same_export(capsys, design_json,
                                                                  tmp_path):
    a, b = tmp_path / "a.h", tmp_path / "b.h"
    assert run(capsys, "export-gains", "--format", "c", "-o", str(a))[0] == 0
    assert run(capsys, "export-gains", "--format", "c", "--design", str(design_json),
               "-o", str(b))[0] == 0
    assert a.read_bytes() == b.read_bytes()


# ----------------------------------------------------------------------------- folders
OLD = {"a.txt": "old a\n", "b.txt": "old b\n", "c.txt": "old c\n"}
NEW = {"a.txt": "new a\n", "b.txt": "new b\n", "c.txt": "new c\n", "d.txt": "new d\n"}


def contents(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir()}


def strays(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if ".balbot-" in p.name)


def test_write_dir_creates_then_replaces_a_folder(tmp_path):
    out = tmp_path / "sub" / "out"
    assert fileio.write_dir(out, OLD) is False
    assert contents(out) == OLD
    (out / "mine.txt").write_text("keep")  # a file balbot does not write survives
    assert fileio.write_dir(out, NEW) is True
    assert contents(out) == {**NEW, "mine.txt": "keep"}
    assert strays(out.parent) == []


def test_write_dir_refuses_a_folder_with_subfolders(tmp_path):
    out = tmp_path / "out"
    (out / "keep").mkdir(parents=True)
    with pytest.raises(OptionError, match="is a folder; balbot replaces a folder of regular"):
        fileio.write_dir(out, NEW)
    assert [p.name for p in out.iterdir()] == ["keep"] and strays(tmp_path) == []


def test_write_dir_refuses_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OptionError, match="current folder"):
        fileio.write_dir(Path("."), NEW)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("exchange", [True, False])
@pytest.mark.parametrize("step", range(6))
def test_a_fault_at_any_step_keeps_the_old_folder(tmp_path, monkeypatch, exchange, step):
    """Every os.rename / os.link / file creation / exchange can fail: the folder is then
    the complete old one and nothing else is left next to it."""
    out = tmp_path / "out"
    fileio.write_dir(out, OLD)
    calls = [0]

    def faulty(real):
        def wrapped(*a, **k):
            calls[0] += 1
            if calls[0] == step + 1:
                raise OSError(5, "Input/output error (injected)")
            return real(*a, **k)
        return wrapped

    monkeypatch.setattr(fileio, "_write_new", faulty(fileio._write_new))
    monkeypatch.setattr(fileio.os, "rename", faulty(os.rename))
    monkeypatch.setattr(fileio.os, "link", faulty(os.link))
    if exchange:
        monkeypatch.setattr(fileio, "_exchange", faulty(fileio._exchange))
    else:
        monkeypatch.setattr(fileio, "_exchange", lambda a, b: False)
    try:
        fileio.write_dir(out, NEW)
    except (OptionError, OSError):
        assert contents(out) == OLD
    else:
        assert contents(out) == NEW  # fewer steps than `step`: nothing failed
    assert strays(tmp_path) == []


_KILL_CHILD = r"""
import os, sys, shutil
from balbot_cli import fileio
step, exchange = int(sys.argv[2]), sys.argv[3] == "1"
calls = [0]
def killer(real):
    def wrapped(*a, **k):
        calls[0] += 1
        if calls[0] == step:
            os._exit(137)  # SIGKILL-like: no finally, no cleanup
        out = real(*a, **k)
        calls[0] += 1
        if calls[0] == step:
            os._exit(137)
        return out
    return wrapped
fileio._write_new = killer(fileio._write_new)
os.rename = killer(os.rename)
os.link = killer(os.link)
shutil.rmtree = killer(shutil.rmtree)
fileio._exchange = killer(fileio._exchange) if exchange else (lambda a, b: False)
""" + f"fileio.write_dir(sys.argv[1], {NEW!r})\n"


@pytest.mark.parametrize("exchange", [True, False])
def test_a_kill_at_any_instant_leaves_old_or_new_complete(tmp_path, exchange):
    """Kill the writer just before and just after each step; the folder is then the old
    or the new one, complete (after the next run's clean-up for the two-rename fallback),
    and the next write leaves no staging folder behind."""
    out = tmp_path / "out"
    seen = set()
    for step in range(1, 40):
        if out.exists():
            import shutil
            shutil.rmtree(out)
        fileio.write_dir(out, OLD)
        done = subprocess.run([sys.executable, "-c", _KILL_CHILD, str(out), str(step),
                               "1" if exchange else "0"], capture_output=True, timeout=60)
        assert done.returncode in (0, 137), done.stderr
        fileio._remove_stale(str(tmp_path), "out")  # what the next write does first
        got = contents(out)
        assert got in (OLD, NEW), (step, got)
        seen.add("new" if got == NEW else "old")
        assert strays(tmp_path) == [], step
        if done.returncode == 0:
            break
    assert seen == {"old", "new"}


def test_export_controller_fault_between_renames_keeps_the_old_files(capsys, tmp_path,
                                                                      monkeypatch):
    folder = tmp_path / "fw"
    assert run(capsys, "export-controller", "-o", str(folder))[0] == 0
    before = {p.name: p.read_bytes() for p in folder.iterdir()}

    def broken(a, b):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(fileio, "_exchange", broken)
    # (R = 10 is fragile: --force, so that the write is what fails)
    code, _, err = run(capsys, "export-controller", "--r", "10", "--force", "-o", str(folder))
    assert code == 2
    one_line_error(err, "cannot replace folder")
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert strays(tmp_path) == []
