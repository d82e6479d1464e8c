"""A corpus of generated bad inputs across every command (issue 12).

Every case must give: exit status 2, exactly one line ``balbot: error: ...`` on stderr,
nothing on stdout, no traceback, no file created, changed or removed anywhere in the
case's folder, and less than 2 s of CPU time (a wall-clock alarm catches hangs).

The corpus is a fixed enumeration (flags x bad values, file kinds x commands, output
kinds x commands) plus randomly mutated parameter and design files drawn from a seeded
generator.  ``make fuzz`` runs a longer campaign with a random seed:
``BALBOT_FUZZ_SEED=S BALBOT_FUZZ_RANDOM=N pytest tests/test_fuzz_cli.py``.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from balbot_cli.cli.app import main
from balbot_cli.fileio import MAX_INPUT_BYTES
from balbot_cli.robot.params import default_params_text

SEED = int(os.environ.get("BALBOT_FUZZ_SEED", "12"))
N_RANDOM = int(os.environ.get("BALBOT_FUZZ_RANDOM", "60"))
CPU_LIMIT_S = 2.0
HANG_LIMIT_S = 60
ROOT = os.geteuid() == 0

LAB = default_params_text()
DESIGN_COMMANDS = ["design", "export-gains", "export-controller", "simulate", "report"]
PARAMS_COMMANDS = ["model", "filter", *DESIGN_COMMANDS]
DESIGN_FILE_COMMANDS = ["export-gains", "export-controller", "simulate", "report"]


def base(command: str) -> list[str]:
    """The command with what it needs besides the bad input (outputs in the case folder)."""
    return {"export-gains": ["export-gains", "--format", "c"],
            "export-controller": ["export-controller", "-o", "fw"],
            "report": ["report", "-o", "rep"],
            "simulate": ["simulate", "--t-end", "0.1"]}.get(command, [command])


Setup = Callable[[Path], list[str]]


@dataclass(frozen=True)
class Case:
    id: str
    setup: Setup  # builds the case's files in the (current) case folder, returns argv


# ----------------------------------------------------------------------------- helpers
def _write(name: str, data: str | bytes) -> Path:
    p = Path(name)
    p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return p


def _fifo(name: str) -> Path:
    os.mkfifo(name)
    return Path(name)


_SOCKETS: list[socket.socket] = []


def _socket(name: str) -> Path:
    s = socket.socket(socket.AF_UNIX)
    s.bind(name)
    _SOCKETS.append(s)
    return Path(name)


def _chardev(name: str) -> Path:
    os.mknod(name, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    return Path(name)


def _sparse(name: str, size: int) -> Path:
    with open(name, "wb") as fh:
        fh.truncate(size)
    return Path(name)


_DESIGN_TEXT: list[str] = []


def design_text() -> str:
    """A valid saved design of the embedded lab robot (computed once)."""
    if not _DESIGN_TEXT:
        from balbot_cli.cli.common import dump_json
        from balbot_cli.design.designfile import design_file_dict
        from balbot_cli.design.stages import build_design
        from balbot_cli.robot.params import load_params

        _DESIGN_TEXT.append(dump_json(design_file_dict(build_design(load_params()))))
    return _DESIGN_TEXT[0]


def _edited_design(edit: Callable[[dict], None]) -> str:
    data = json.loads(design_text())
    edit(data)
    return json.dumps(data)


# ----------------------------------------------------------------------------- corpus
FLAG_VALUES = {
    "--ts": ["0", "-1", "5", "nan", "inf", "abc", ""],
    "--q": ["1,2,3", "a,b,c,d", "-1,1,1,1", "nan,1,1,1", "", "1,1,1,1,1", "inf,1,1,1"],
    "--qi": ["-1", "nan", "inf", "abc"],
    "--r": ["0", "-1", "nan", "inf", "abc", "1e-320"],
}
SIMULATE_VALUES = {
    "--theta0": ["90", "-90", "1e6", "nan", "abc"],
    "--setpoint": ["1e4", "nan", "inf"],
    "--disturbance": ["1e6", "-1e3", "nan", "inf", "101"],
    "--disturbance-at": ["-1", "nan"],
    "--t-end": ["0", "-1", "1e5", "nan", "inf"],
    "--runs": ["0", "-1", "1000000", "abc", "1.5"],
    "--seed": ["-1", "abc"],
    "--gyro-bias": ["nan", "inf"],
    "--gyro-drift": ["nan", "-inf"],
}
# the commands that came later: sweep, robust, verify, compare
NEW_COMMAND_VALUES = {
    "sweep": {"--r": ["0:1:3", "10:1:0", "1:10:-2", "-1:10:3:log", "a,b", "", "1:2", "nan",
                      "1e-320", "1e-300,1e300"],
              "--fc": ["0", "-1,0.2", "100", "0.1:1:0"], "--order": ["0", "4", "1.5"],
              "--ts": ["0", "-0.01", "5"], "--q-theta": ["-1", "nan"],
              "--qi": ["-1"], "--q-gamma-dot": ["1:1e30:1000000:log,2"],
              # issue 31: COUNTs past any integer or the design limit, weights whose
              # Riccati solution overflows
              "--q-gamma": ["1:2:99999999999999999999999", "1:2:18446744073709551616",
                            "1:2:1000000000", "1e308"],
              "--q-theta-dot": ["1e-300,1e300", "1:2:1.5"]},
    "robust": {"--runs": ["0", "-1", "abc", "1e12", "10000000"], "--scenario": ["x", ""],
               "--seed": ["-1", "100000000000000000000000000000"],
               "--first": ["-1", "1e30", "1000000000000000000000000000000"],
               "--t-end": ["0", "-1", "nan"],
               "--theta0": ["90", "nan"], "--fc": ["0"], "--r": ["0"],
               # issue 31: options of scenarios not run are checked too
               "--setpoint": ["nan", "inf", "1e300", "1001"],
               "--disturbance": ["nan", "-inf", "1e300", "101"]},
    "verify": {"--engine": ["bullet", ""], "--scenario": ["x"], "--theta0": ["45", "nan"],
               "--turn": ["720"], "--t-end": ["0", "1e4"],
               "--timestep": ["0", "-1", "0.003", "1e-300", "1e-7"],
               "--friction": ["0", "-1", "nan"], "--r": ["-1"]},
    "compare": {"--r": ["0", "a", "-1,2", ""], "--fc": ["0"], "--order": ["7"]},
}
FILTER_VALUES = {
    "--order": ["0", "4", "abc", "-1"],
    "--fc": ["0", "-1", "nan", "inf", "1e6"],
    "--tc": ["0", "-1", "nan", "1e-9"],
    "--method": ["", "x", "euler"],
}

PARAMS_KINDS: dict[str, Callable[[], str]] = {
    "missing": lambda: "absent.toml",
    "folder": lambda: (os.mkdir("d.toml"), "d.toml")[1],
    "dev-zero": lambda: "/dev/zero",
    "dev-urandom": lambda: "/dev/urandom",
    "dev-null": lambda: "/dev/null",
    "fifo": lambda: str(_fifo("p.toml")),
    "socket": lambda: str(_socket("s.toml")),
    "empty": lambda: str(_write("e.toml", "")),
    "blank": lambda: str(_write("b.toml", "\n  \n\t\n")),
    "not-utf8": lambda: str(_write("u.toml", LAB.encode() + b"\n# \xff\xfe\n")),
    "binary": lambda: str(_write("r.toml", random.Random(1).randbytes(4096))),
    "syntax": lambda: str(_write("x.toml", LAB + "\nbroken = \n")),
    "deep-tables": lambda: str(_write("t.toml", "x = " + "{a = " * 10_000 + "1" + "}" * 10_000)),
    "deep-arrays": lambda: str(_write("a.toml", "x = " + "[" * 100_000 + "]" * 100_000)),
    "oversize": lambda: str(_sparse("big.toml", MAX_INPUT_BYTES + 1)),
    "long-name": lambda: "y" * 300 + ".toml",
    "unknown-key": lambda: str(_write("k.toml", "zzz_unknown = 1\n" + LAB)),
    "json-not-toml": lambda: str(_write("j.toml", design_text())),
    "huge-integer": lambda: str(_write("h.toml", LAB.replace('gravity = "9.81 m/s^2"',
                                                             "gravity = " + "9" * 5000))),
}

DESIGN_KINDS: dict[str, Callable[[], str]] = {
    "missing": lambda: "absent.json",
    "folder": lambda: (os.mkdir("d.json"), "d.json")[1],
    "dev-zero": lambda: "/dev/zero",
    "fifo": lambda: str(_fifo("p.json")),
    "empty": lambda: str(_write("e.json", "")),
    "not-json": lambda: str(_write("n.json", "design = 1\n")),
    "list": lambda: str(_write("l.json", "[1, 2]")),
    "deep": lambda: str(_write("deep.json", "[" * 100_000 + "]" * 100_000)),
    "deep-object": lambda: str(_write("do.json", '{"a": ' * 50 + "1" + "}" * 50)),
    "kind": lambda: str(_write("k.json", _edited_design(lambda d: d.update(kind="x")))),
    "hash": lambda: str(_write("h.json", _edited_design(  # the digest of the values counts
        lambda d: d.update(params_digest="0" * 64)))),
    "margin-89": lambda: str(_write("m.json", _edited_design(
        lambda d: d["design"]["margins"].update(phase_deg=89.0)))),
    "gain-1000": lambda: str(_write("g.json", _edited_design(
        lambda d: d["design"]["margins"].update(gain_max=1000)))),
    "margin-nan": lambda: str(_write("nan.json", _edited_design(
        lambda d: d["design"]["margins"].update(phase_deg=float("nan"))))),
    "margin-text": lambda: str(_write("t.json", _edited_design(
        lambda d: d["design"]["margins"]["disk"].update(alpha="big")))),
    "truncated": lambda: str(_write("tr.json", design_text()[: len(design_text()) // 2])),
    "huge-digits": lambda: str(_write("hd.json", design_text().replace(
        '"Ts": 0.01', '"Ts": 1' + "0" * 5000, 1))),
    "oversize": lambda: str(_sparse("big.json", MAX_INPUT_BYTES + 1)),
    "extra-key": lambda: str(_write("x.json", _edited_design(lambda d: d.update(extra=1)))),
    "gain-K": lambda: str(_write("K.json", _edited_design(
        lambda d: d["design"]["K"].__setitem__(0, d["design"]["K"][0] * 1.01)))),
}


def _file_output_kinds() -> dict[str, Callable[[], str]]:
    kinds: dict[str, Callable[[], str]] = {
        "fifo": lambda: str(_fifo("o.fifo")),
        "socket": lambda: str(_socket("o.sock")),
        "symlink-fifo": lambda: (_fifo("f"), os.symlink("f", "o.lnk"), "o.lnk")[2],
        "dangling": lambda: (os.symlink("nowhere", "o.lnk"), "o.lnk")[1],
        "folder": lambda: (os.mkdir("odir"), "odir")[1],
        "no-parent": lambda: "nope/o.txt",
        "long-name": lambda: "z" * 300,
        "params": lambda: str(_write("robot.toml", LAB)),
        "hardlink-params": lambda: (_write("robot.toml", LAB), os.link("robot.toml", "o.h"),
                                    "o.h")[2],
        "symlink-params": lambda: (_write("robot.toml", LAB), os.symlink("robot.toml", "o.s"),
                                   "o.s")[2],
    }
    if ROOT:
        kinds["chardev"] = lambda: str(_chardev("o.dev"))
        kinds["symlink-chardev"] = lambda: (_chardev("n"), os.symlink("n", "o.lnk"), "o.lnk")[2]
    return kinds


def _folder_output_kinds() -> dict[str, Callable[[], str]]:
    kinds: dict[str, Callable[[], str]] = {
        "file": lambda: str(_write("ofile", "keep")),
        "fifo": lambda: str(_fifo("ofifo")),
        "with-subfolder": lambda: (os.makedirs("odir/sub"), "odir")[1],
        "holds-params": lambda: (os.mkdir("odir"), _write("odir/robot.toml", LAB), "odir")[2],
        "long-name": lambda: "w" * 300,
        "parent-is-file": lambda: (_write("pf", "x"), "pf/out")[1],
        "current-folder": lambda: ".",
    }
    if ROOT:
        kinds["chardev"] = lambda: str(_chardev("odev"))
    return kinds


def _with_params_if_needed(kind: str) -> list[str]:
    return ["robot.toml"] if kind.endswith("params") else []


def _mutated_params(rng: random.Random) -> str:
    """The lab file with one change that makes it invalid (each kind is invalid by the
    parameter file's rules: wrong type, unknown unit, unknown key, broken syntax)."""
    lines = LAB.splitlines()
    values = [i for i, line in enumerate(lines)
              if " = " in line and not line.startswith(("#", "name ", "[")) and
              not line.lstrip().startswith("#")]
    i = rng.choice(values)
    key = lines[i].split(" = ", 1)[0]
    kind = rng.randrange(6)
    if kind == 0:
        lines[i] = f'{key} = "banana"'
    elif kind == 1:
        lines[i] = f"{key} = 1979-05-27T07:32:00Z"
    elif kind == 2:
        lines[i] = f"{key} = {{}}"
    elif kind == 3:
        lines.insert(i + 1, f"{key}_{rng.randrange(10**6)}_unknown = 1")
    elif kind == 4:
        lines[i] = f"{key} = "
    else:
        lines.insert(i + 1, lines[i])  # a duplicate key
    return "\n".join(lines) + "\n"


def _mutated_design(rng: random.Random) -> str:
    """A saved design with one number scaled by a factor far outside the tolerance, a
    number replaced by text, or one key removed."""
    data = json.loads(design_text())
    paths = []

    def walk(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, (*path, k))
        elif isinstance(node, list):
            for j, v in enumerate(node):
                walk(v, (*path, j))
        elif isinstance(node, int | float) and not isinstance(node, bool) and node != 0:
            paths.append(path)

    walk(data["design"], ("design",))
    path = rng.choice(paths)
    parent = data
    for k in path[:-1]:
        parent = parent[k]
    kind = rng.randrange(3)
    if kind == 0:
        parent[path[-1]] *= rng.choice([1.01, 0.9, -1.0, 10.0])
    elif kind == 1:
        parent[path[-1]] = rng.choice(["x", None, [], {}, True])
    elif isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent.append(1.0)
    return json.dumps(data)


def corpus(seed: int = SEED, n_random: int = N_RANDOM) -> list[Case]:
    cases: list[Case] = []

    def add(id_: str, setup: Setup) -> None:
        cases.append(Case(id_, setup))

    for command in DESIGN_COMMANDS:
        for flag, values in FLAG_VALUES.items():
            for v in values:
                add(f"{command}{flag}={v!r}", lambda d, c=command, f=flag, v=v: [*base(c), f, v])
        add(f"{command}--qi-without-integral",
            lambda d, c=command: [*base(c), "--no-integral", "--qi", "1"])
    for flag, values in SIMULATE_VALUES.items():
        for v in values:
            add(f"simulate{flag}={v!r}", lambda d, f=flag, v=v: [*base("simulate"), f, v])
    for flag, values in FILTER_VALUES.items():
        for v in values:
            add(f"filter{flag}={v!r}", lambda d, f=flag, v=v: ["filter", f, v])
    add("filter--fc-and--tc", lambda d: ["filter", "--fc", "1", "--tc", "0.1"])
    for command, flags in NEW_COMMAND_VALUES.items():
        for flag, values in flags.items():
            for v in values:
                add(f"{command}{flag}={v!r}", lambda d, c=command, f=flag, v=v: [c, f, v])
        add(f"{command}-unknown-option", lambda d, c=command: [c, "--bogus"])
        for kind, make in PARAMS_KINDS.items():
            if command == "compare":
                add(f"compare-params-{kind}", lambda d, m=make: ["compare", "--params", m()])
            else:
                add(f"{command}-params-{kind}", lambda d, c=command, m=make: [c, m()])
    add("compare-design-missing", lambda d: ["compare", "absent.json"])
    add("compare-design-not-json", lambda d: ["compare", str(_write("x.json", "{{"))])
    add("sweep-output-is-params", lambda d: ["sweep", str(_write("p.toml", LAB)), "--r",
                                             "1,2", "-o", "p.toml"])
    add("robust-output-device", lambda d: ["robust", "--runs", "1", "-o", str(_chardev("dev"))]
        if ROOT else ["robust", "--runs", "0"])
    for v in ["x", "", "h", "C99"]:
        add(f"export-gains--format={v!r}", lambda d, v=v: ["export-gains", "--format", v])
    # export-gains without --format writes the C header (issue 30); no longer bad input
    add("export-controller-no-output", lambda d: ["export-controller"])
    add("init-no-path", lambda d: ["init"])
    add("init-existing", lambda d: (_write("exists.toml", "x"), ["init", "exists.toml"])[1])
    for command in [*PARAMS_COMMANDS, "init", "schema"]:
        add(f"{command}-unknown-option", lambda d, c=command: [*base(c), "--bogus"])
        add(f"{command}-debug-after-command", lambda d, c=command: [*base(c), "--debug"])
        add(f"{command}-extra-argument", lambda d, c=command: [*base(c), "a.toml", "b.toml"])
    add("unknown-command", lambda d: ["frobnicate"])
    add("design-with-design-file", lambda d: ["export-gains", "--format", "c", "--design",
                                              str(_write("ok.json", design_text())), "--r", "1"])

    for command in PARAMS_COMMANDS:
        for kind, make in PARAMS_KINDS.items():
            add(f"{command}-params-{kind}", lambda d, c=command, m=make: [*base(c), m()])
    for command in DESIGN_FILE_COMMANDS:
        for kind, make in DESIGN_KINDS.items():
            add(f"{command}-design-{kind}",
                lambda d, c=command, m=make: [*base(c), "--design", m()])
    for command in ["design", "export-gains", "simulate", "init"]:
        for kind, make in _file_output_kinds().items():
            if command == "init":
                if kind.endswith("params"):
                    continue  # init --force overwrites a regular file on purpose
                add(f"init-output-{kind}", lambda d, m=make: ["init", "--force", m()])
                continue
            add(f"{command}-output-{kind}", lambda d, c=command, k=kind, m=make:
                [*base(c), *_with_params_if_needed(k), "-o", m()])
    for command in ["export-gains", "simulate"]:
        add(f"{command}-output-is-design", lambda d, c=command: [
            *base(c), "--design", str(_write("D.json", design_text())), "-o", "D.json"])
    for command in ["export-controller", "report"]:
        for kind, make in _folder_output_kinds().items():
            add(f"{command}-folder-{kind}", lambda d, c=command, k=kind, m=make:
                [c, *_with_params_if_needed(k), "-o", m()])
        add(f"{command}-folder-holds-design", lambda d, c=command: [
            c, "--design", (os.mkdir("odir"), str(_write("odir/D.json", design_text())))[1],
            "-o", "odir"])

    rng = random.Random(seed)
    for i in range(n_random):
        command = PARAMS_COMMANDS[i % len(PARAMS_COMMANDS)]
        if i % 3 == 2:
            text = _mutated_design(rng)
            command = DESIGN_FILE_COMMANDS[i % len(DESIGN_FILE_COMMANDS)]
            add(f"random-{seed}-{i}-{command}-design", lambda d, c=command, t=text: [
                *base(c), "--design", str(_write("m.json", t))])
        else:
            text = _mutated_params(rng)
            add(f"random-{seed}-{i}-{command}-params",
                lambda d, c=command, t=text: [*base(c), str(_write("m.toml", t))])
    return cases


CASES = corpus()


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 300
    assert len({c.id for c in CASES}) == len(CASES)
    covered = {a for c in CASES for a in [c.id.split("-")[0]]}
    assert {"model", "design", "filter", "export", "simulate", "report", "init",
            "schema", "sweep", "robust", "verify", "compare"} <= covered


# ----------------------------------------------------------------------------- running
def snapshot(folder: Path) -> dict[str, tuple]:
    out = {}
    for root, dirs, files in os.walk(folder, followlinks=False):
        for name in dirs + files:
            p = os.path.join(root, name)
            st = os.lstat(p)
            out[os.path.relpath(p, folder)] = (stat.S_IFMT(st.st_mode), st.st_size,
                                               st.st_mtime_ns, st.st_ino)
    return out


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang(f"no answer within {HANG_LIMIT_S} s")


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    try:
        argv = case.setup(tmp_path)
        before = snapshot(tmp_path)
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(HANG_LIMIT_S)
        cpu = time.process_time()
        try:
            code = main(argv)
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        cpu = time.process_time() - cpu
        after = snapshot(tmp_path)
    finally:
        while _SOCKETS:
            _SOCKETS.pop().close()
    out, err = capsys.readouterr()
    assert code == 2, (argv, err)
    assert out == "", argv
    assert err.startswith("balbot: error: ") and err.count("\n") == 1, (argv, err)
    assert "Traceback" not in err and len(err) < 1000, err
    assert after == before, (argv, sorted(set(after) ^ set(before)))
    assert cpu < CPU_LIMIT_S, (argv, cpu)
