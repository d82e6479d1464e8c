"""Issue 31, path classes: one output policy for every path-taking option.

Every refusal is exit 2, one line ``balbot: error: OPTION: ...`` naming the option,
nothing written, and comes before the work (well under 2 s of the command itself).
Classes: a trailing slash (a folder) on an output file or an input; read-only folders
and unwritable parents, as an unprivileged user (a subprocess under ``setpriv`` when the
tests run as root); dangling symbolic links; a 5,000-character path; the input as the
output (by inode, through links).
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from balbot_cli import fileio
from balbot_cli.cli.app import main
from balbot_cli.errors import OptionError
from balbot_cli.robot.params import default_params_text

REPO = Path(__file__).resolve().parent.parent
NOBODY = 65534
#: the work of a command: building the model, discretizing, solving the LQR, simulating.
#: A refusal must come before any of it runs; checked by watching the calls, not by a
#: clock (the suite runs on loaded machines)
WORK = {"robot/plant.py": {"linear_model", "plant_params"},
        "design/discretize.py": {"zoh", "zoh_delayed"},
        "design/lqr.py": {"dlqr", "design_lqr", "loop_margins"},
        "design/batch.py": {"dare", "dlqr", "zoh", "margins", "step_responses"},
        "sim/simulate.py": {"simulate"},
        "sim/batch.py": {"simulate_batch", "run_batch"}}


def watch_work():
    """A profile hook that records the first call of a :data:`WORK` function (``started``)."""
    started: list[str] = []

    def hook(frame, event, arg):
        if event == "call" and not started:
            code = frame.f_code
            name = code.co_filename.replace(os.sep, "/").rsplit("/balbot_cli/", 1)[-1]
            if code.co_name in WORK.get(name, ()):
                started.append(f"{name}:{code.co_name}")

    return started, hook


def run(capsys, *args: str) -> tuple[int, str, str, str | None]:
    """exit code, stdout, stderr and the first call into the work (``None``: none ran)."""
    started, hook = watch_work()
    sys.setprofile(hook)
    try:
        code = main(list(args))
    finally:
        sys.setprofile(None)
    out, err = capsys.readouterr()
    return code, out, err, (started[0] if started else None)


def test_the_work_watch_sees_the_work(capsys, tmp_path):
    """The watch of :func:`refused` is not vacuous: a command that runs sees its work."""
    code, _, _, work = run(capsys, "design", "--r", "20", "-o", str(tmp_path / "d.json"))
    assert code == 0 and work is not None and work.split(":")[0] in WORK


def refused(code: int, err: str, work: str | None, option: str, *parts: str) -> None:
    assert code == 2, (code, err)
    assert err.startswith(f"balbot: error: {option}: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert len(err) < 600, err  # long paths are shortened
    for part in parts:
        assert part in err, (part, err)
    assert work is None, f"refused after the work began ({work}): {err}"


def snapshot(folder: Path) -> dict[str, tuple[int, bytes | None]]:
    """Every entry below ``folder`` with its mode and (files) content."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            st = p.lstat()
            data = p.read_bytes() if stat.S_ISREG(st.st_mode) else None
            out[str(p.relative_to(folder))] = (st.st_mode, data)
    return out


@pytest.fixture
def work(tmp_path, monkeypatch) -> Path:
    """A folder with robot.toml, d.json (a saved design) and f.svg, as the cwd."""
    (tmp_path / "robot.toml").write_text(default_params_text(), "utf-8")
    (tmp_path / "d.json").write_text(_design_text(), "utf-8")
    (tmp_path / "f.svg").write_text("<svg/>\n", "utf-8")
    monkeypatch.chdir(tmp_path)
    return tmp_path


_DESIGN: list[str] = []


def _design_text() -> str:
    if not _DESIGN:
        from balbot_cli.cli.common import dump_json
        from balbot_cli.design.designfile import design_file_dict
        from balbot_cli.design.stages import build_design
        from balbot_cli.robot.params import load_params

        _DESIGN.append(dump_json(design_file_dict(build_design(load_params()))))
    return _DESIGN[0]


# --------------------------------------------------------------------- trailing slash
#: (option, argv with {P} for the path): every output-file option of the issue's 21 cases
FILE_OUTPUTS = [
    ("-o", ["design", "robot.toml", "-o", "{P}"]),
    ("--plot", ["filter", "robot.toml", "--plot", "{P}"]),
    ("-o", ["export-gains", "robot.toml", "--format", "c", "-o", "{P}"]),
    ("-o", ["export-gains", "robot.toml", "--format", "json", "-o", "{P}"]),
    ("-o", ["simulate", "robot.toml", "-o", "{P}"]),
    ("--plot", ["verify", "robot.toml", "--plot", "{P}"]),
    ("-o", ["robust", "robot.toml", "-o", "{P}"]),
    ("--plot", ["robust", "robot.toml", "--plot", "{P}"]),
    ("-o", ["sweep", "robot.toml", "-o", "{P}"]),
    ("--plot", ["sweep", "robot.toml", "--plot", "{P}"]),
    ("PATH", ["init", "{P}"]),
]


def _ids(cases):
    return [" ".join(a[:1] + [o]) for o, a in cases]


@pytest.mark.parametrize("target", ["new.svg/", "f.svg/", "new.svg/.", "f.svg//"])
@pytest.mark.parametrize(("option", "argv"), FILE_OUTPUTS, ids=_ids(FILE_OUTPUTS))
def test_a_trailing_slash_on_an_output_file_is_refused(capsys, work, option, argv, target):
    before = snapshot(work)
    code, out, err, dt = run(capsys, *[a.replace("{P}", target) for a in argv])
    refused(code, err, dt, option, repr(target))
    assert "names a folder" in err
    assert snapshot(work) == before  # no file `new`, f.svg untouched


INPUTS = [
    ("PARAMS", ["model", "robot.toml/"]),
    ("PARAMS", ["design", "robot.toml/"]),
    ("PARAMS", ["report", "robot.toml/", "-o", "rep"]),
    ("PARAMS", ["export-controller", "robot.toml/", "-o", "fw"]),
    ("--q-file", ["design", "robot.toml", "--q-file", "robot.toml/"]),
    ("--design", ["export-gains", "robot.toml", "--design", "d.json/", "--format", "c"]),
    ("DESIGN.json", ["compare", "--params", "robot.toml", "d.json/", "d.json"]),
    ("--params", ["compare", "--params", "robot.toml/", "d.json", "d.json"]),
    ("--replay", ["log", "--replay", "robot.toml/"]),
    ("--from-sweep", ["design", "robot.toml", "--from-sweep", "robot.toml/"]),
]


@pytest.mark.parametrize(("option", "argv"), INPUTS, ids=_ids(INPUTS))
def test_an_input_file_with_a_trailing_slash_is_refused(capsys, work, option, argv):
    before = snapshot(work)
    code, out, err, dt = run(capsys, *argv)
    refused(code, err, dt, option, "ends in '/'", "is a file")
    assert out == "" and snapshot(work) == before


def test_read_input_refuses_a_file_spelled_as_a_folder(work):
    with pytest.raises(OptionError, match="ends in '/'"):
        fileio.read_input(fileio.given_path("robot.toml/"),
                          fail=lambda why: OptionError("X", why))
    assert fileio.read_input(fileio.given_path("robot.toml"),
                             fail=lambda why: OptionError("X", why)).data


def test_a_trailing_slash_on_a_folder_output_is_accepted(work):
    assert fileio.check_output_dir(fileio.given_path("out/"), option="--plot-dir") is False
    assert fileio.write_dir(fileio.given_path("out/"), {"a.svg": "<svg/>"}) is False
    assert (work / "out" / "a.svg").read_text() == "<svg/>"
    with pytest.raises(OptionError, match="exists and is not a folder|names a folder"):
        fileio.check_output_dir(fileio.given_path("f.svg/"), option="-o")


def test_a_folder_output_on_an_existing_file_spelled_as_a_folder_is_refused(capsys, work):
    before = snapshot(work)
    code, out, err, dt = run(capsys, "report", "robot.toml", "-o", "f.svg/")
    refused(code, err, dt, "-o", "'f.svg/'")
    assert snapshot(work) == before


def test_given_path_is_a_path_that_keeps_the_text():
    p = fileio.given_path("a/b/")
    assert p == Path("a/b") and isinstance(p, Path) and fileio.spelled(p) == "a/b/"
    assert fileio.spelled(Path("x")) == "x" and fileio.spelled("y/") == "y/"
    assert fileio.spelled(p / "c") == "a/b/c"  # derived paths are plain


# --------------------------------------------------------------------- dangling links
FOLDER_OUTPUTS = [
    ("-o", ["report", "robot.toml", "-o", "{P}"]),
    ("-o", ["export-controller", "robot.toml", "-o", "{P}"]),
    ("--plot-dir", ["design", "robot.toml", "--plot-dir", "{P}"]),
    ("--plot-dir", ["compare", "--params", "robot.toml", "d.json", "d.json",
                    "--plot-dir", "{P}"]),
]


@pytest.mark.parametrize("where", ["dangle", "dangle/sub", "dangle/"])
@pytest.mark.parametrize(("option", "argv"), FOLDER_OUTPUTS, ids=_ids(FOLDER_OUTPUTS))
def test_a_dangling_link_as_folder_output_is_refused(capsys, work, option, argv, where):
    (work / "dangle").symlink_to(work / "nowhere")
    before = snapshot(work)
    code, out, err, dt = run(capsys, *[a.replace("{P}", where) for a in argv])
    refused(code, err, dt, option, "dangling")
    assert not (work / "nowhere").exists() and snapshot(work) == before


def test_a_looping_link_as_folder_output_is_refused(capsys, work):
    (work / "loop").symlink_to(work / "loop")
    code, out, err, dt = run(capsys, "report", "robot.toml", "-o", "loop")
    refused(code, err, dt, "-o", "dangling or looping")


@pytest.mark.parametrize(("option", "argv"), FILE_OUTPUTS, ids=_ids(FILE_OUTPUTS))
def test_a_dangling_link_as_file_output_is_refused(capsys, work, option, argv):
    (work / "dangle.svg").symlink_to(work / "nowhere.svg")
    code, out, err, dt = run(capsys, *[a.replace("{P}", "dangle.svg") for a in argv])
    refused(code, err, dt, option, "dangling")
    assert not (work / "nowhere.svg").exists()


# --------------------------------------------------------------------- long paths
def _long(n: int = 5000) -> str:
    return "/".join(["a" * 199] * (n // 200)) + "/" + "b" * (n % 200 or 1)


LONG = [
    ("-o", ["design", "robot.toml", "-o", "{P}"]),
    ("-o", ["simulate", "robot.toml", "-o", "{P}"]),
    ("--plot", ["verify", "robot.toml", "--plot", "{P}.svg"]),
    ("-o", ["sweep", "robot.toml", "-o", "{P}"]),
    ("PATH", ["init", "{P}"]),
] + FOLDER_OUTPUTS


@pytest.mark.parametrize(("option", "argv"), LONG, ids=_ids(LONG))
def test_a_5000_character_path_is_refused_before_the_work(capsys, work, option, argv):
    before = snapshot(work)
    code, out, err, dt = run(capsys, *[a.replace("{P}", _long()) for a in argv])
    refused(code, err, dt, option, "too long", "characters)")
    assert snapshot(work) == before


def test_a_5000_character_component_is_refused(capsys, work):
    code, out, err, dt = run(capsys, "design", "robot.toml", "-o", "c" * 5000)
    refused(code, err, dt, "-o", "longer than 255 bytes")


# --------------------------------------------------------------------- input as output
@pytest.mark.parametrize("how", ["same", "symlink", "hardlink", "folder-symlink"])
def test_verify_plot_never_replaces_its_parameter_file(capsys, work, how):
    params = work / "p.svg"  # a parameter file may have any name
    params.write_text(default_params_text(), "utf-8")
    plot = {"same": "p.svg", "symlink": "ln.svg", "hardlink": "hl.svg",
            "folder-symlink": "dir/p.svg"}[how]
    if how == "symlink":
        (work / "ln.svg").symlink_to(params)
    elif how == "hardlink":
        os.link(params, work / "hl.svg")
    elif how == "folder-symlink":
        (work / "dir").symlink_to(work)
    code, out, err, dt = run(capsys, "verify", "p.svg", "--plot", plot)
    refused(code, err, dt, "--plot", "input PARAMS")
    assert params.read_text("utf-8") == default_params_text()


# --------------------------------------------------------------------- non-regular
@pytest.mark.parametrize(("option", "argv"), FILE_OUTPUTS, ids=_ids(FILE_OUTPUTS))
def test_a_fifo_as_file_output_is_refused(capsys, work, option, argv):
    os.mkfifo(work / "fifo.svg")
    code, out, err, dt = run(capsys, *[a.replace("{P}", "fifo.svg") for a in argv])
    refused(code, err, dt, option, "FIFO")


# --------------------------------------------------------------------- permissions
def _unprivileged_prefix() -> list[str]:
    """How to run a command as an unprivileged user: nothing to add when the tests are
    not root; ``setpriv`` or ``runuser`` as root (skip when neither works)."""
    if os.geteuid() != 0:
        return []
    for prefix in (["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"],
                   ["runuser", "-u", "nobody", "--"]):
        if shutil.which(prefix[0]) is None:
            continue
        try:
            done = subprocess.run([*prefix, sys.executable, "-c",
                                   "import os, balbot_cli; print(os.geteuid())"],
                                  capture_output=True, text=True, timeout=60, cwd="/")
        except (OSError, subprocess.TimeoutExpired):
            continue
        if done.returncode == 0 and done.stdout.strip() != "0":
            return prefix
    pytest.skip("running as root and neither setpriv nor runuser can drop to nobody")


#: runs main(argv) under the work watch and prints {"code", "work"} as the last stdout line
_DRIVER = f"""
import json, sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
from test_output_policy import watch_work
from balbot_cli.cli.app import main
started, hook = watch_work()
sys.setprofile(hook)
code = main(sys.argv[1:])
sys.setprofile(None)
print(json.dumps({{"code": code, "work": started[0] if started else None}}))
sys.exit(code)
"""


@pytest.fixture(scope="module")
def as_user():
    prefix = _unprivileged_prefix()

    def call(cwd: Path, *args: str) -> tuple[int, str, float]:
        env = {**os.environ, "BALBOT_NO_CACHE": "1", "HOME": str(cwd),
               "PYTHONPATH": str(REPO)}
        done = subprocess.run([*prefix, sys.executable, "-c", _DRIVER, *args], cwd=cwd,
                              env=env, capture_output=True, text=True, timeout=300)
        assert "Traceback" not in done.stderr, done.stderr
        last = json.loads(done.stdout.strip().splitlines()[-1])
        assert last["code"] == done.returncode
        return last["code"], done.stderr, last["work"]

    return call


@pytest.fixture
def shared(work):
    """A world-writable folder outside pytest's private tmp (the unprivileged user must
    reach it), with a copy of the inputs and the folders of the permission cases."""
    base = Path(tempfile.mkdtemp(prefix="balbot-policy-"))
    try:
        os.chmod(base, 0o777)
        for name in ("robot.toml", "d.json"):
            shutil.copy(work / name, base / name)
            os.chmod(base / name, 0o644)
        for name in ("ro", "ro_parent", "ro_mine"):
            (base / name).mkdir()
            (base / name / "keep.txt").write_text("old\n")
        (base / "rw_in_ro").mkdir()
        if os.geteuid() == 0:
            os.chown(base / "ro_mine", NOBODY, NOBODY)  # the user's own read-only folder
            os.chown(base / "ro_parent", 0, 0)
        (base / "ro_parent" / "rw").mkdir()
        os.chmod(base / "ro_parent" / "rw", 0o777)
        for name in ("ro", "ro_parent", "ro_mine"):
            os.chmod(base / name, 0o555)
        (base / "ro.json").write_text("old\n")
        os.chmod(base / "ro.json", 0o444)
        if os.geteuid() == 0:
            os.chown(base / "ro.json", NOBODY, NOBODY)
        yield base
    finally:
        for root, dirs, _ in os.walk(base):
            for d in dirs:
                os.chmod(Path(root) / d, 0o755)
        shutil.rmtree(base, ignore_errors=True)


PERMISSION_CASES = [
    # (option, argv with {P}, target, message part)
    ("-o", FOLDER_OUTPUTS[0][1], "ro", "read-only"),
    ("-o", FOLDER_OUTPUTS[0][1], "ro_mine", "read-only"),
    ("-o", FOLDER_OUTPUTS[0][1], "ro/new", "no permission to write in"),
    ("-o", FOLDER_OUTPUTS[0][1], "ro_parent/rw", "no permission to write in its folder"),
    ("-o", FOLDER_OUTPUTS[1][1], "ro", "read-only"),
    ("-o", FOLDER_OUTPUTS[1][1], "ro/fw", "no permission to write in"),
    ("--plot-dir", FOLDER_OUTPUTS[2][1], "ro", "read-only"),
    ("--plot-dir", FOLDER_OUTPUTS[2][1], "ro_mine", "read-only"),
    ("--plot-dir", FOLDER_OUTPUTS[3][1], "ro", "read-only"),
    ("--plot-dir", FOLDER_OUTPUTS[3][1], "ro/plots", "no permission to write in"),
    ("-o", ["design", "robot.toml", "-o", "{P}"], "ro/d.json", "no permission to write in"),
    ("-o", ["design", "robot.toml", "-o", "{P}"], "ro.json", "read-only"),
    ("-o", ["simulate", "robot.toml", "-o", "{P}"], "ro/s.csv", "no permission to write in"),
    ("--plot", ["sweep", "robot.toml", "--plot", "{P}"], "ro/p.svg",
     "no permission to write in"),
    ("PATH", ["init", "{P}"], "ro/r.toml", "no permission to write in"),
]


@pytest.mark.parametrize(("option", "argv", "target", "part"), PERMISSION_CASES,
                         ids=[f"{a[0]} {o} {t}" for o, a, t, _ in PERMISSION_CASES])
def test_an_unwritable_place_is_refused_for_an_unprivileged_user(as_user, shared, option,
                                                                   argv, target, part):
    before = snapshot(shared)
    code, err, dt = as_user(shared, *[a.replace("{P}", target) for a in argv])
    refused(code, err, dt, option, part)
    assert snapshot(shared) == before  # mode 555 kept: nothing swapped, nothing written


def test_the_unprivileged_user_may_still_write_where_allowed(as_user, shared):
    code, err, _ = as_user(shared, "design", "robot.toml", "-o", "ro_parent/rw/d.json")
    assert code == 0, err
    assert json.loads((shared / "ro_parent" / "rw" / "d.json").read_text())


def test_root_replacing_a_read_only_folder_keeps_its_mode_and_owner(work):
    folder = work / "ro"
    folder.mkdir()
    (folder / "old.txt").write_text("old\n")
    os.chmod(folder, 0o555)
    try:
        if os.geteuid() != 0:
            with pytest.raises(OptionError, match="read-only"):
                fileio.write_dir(folder, {"a.svg": "<svg/>"})
            return
        os.chown(folder, NOBODY, NOBODY)
        assert fileio.write_dir(folder, {"a.svg": "<svg/>"}) is True
        st = folder.stat()
        assert stat.S_IMODE(st.st_mode) == 0o555 and (st.st_uid, st.st_gid) == (NOBODY,
                                                                                NOBODY)
        assert sorted(p.name for p in folder.iterdir()) == ["a.svg", "old.txt"]
    finally:
        os.chmod(folder, 0o755)


def test_two_outputs_of_one_command_are_never_one_file(capsys, tmp_path, monkeypatch):
    """`sweep -o a.csv --plot a.csv` wrote the CSV, then replaced it with the SVG; now it is
    refused before any work, naming both options, and nothing is written."""
    monkeypatch.chdir(tmp_path)
    code, out, err, work = run(capsys, "sweep", "--r", "50,500", "-o", "a.csv", "--plot",
                               "a.csv")
    refused(code, err, work, "--plot", "'a.csv' is also -o")
    assert out == "" and list(tmp_path.iterdir()) == []
    code, _, err, work = run(capsys, "sweep", "--r", "50,500", "-o", "a.csv", "--plot",
                             "./a.csv")
    refused(code, err, work, "--plot", "is also -o")
