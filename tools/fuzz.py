"""A time-boxed random campaign over every balbot command and option (issue 31).

    python tools/fuzz.py --seconds S --seed N [--jobs J] [--report FILE]
    python tools/fuzz.py --setup DIR      # build a case folder to replay a printed command in

The commands and their options are read from the typer/click application (name, type,
flag or not, metavar, help), not listed here.  Case i of seed N is drawn from its own
generator, so the case list is the same for a seed whatever the number of jobs; the campaign
runs cases 0, 1, 2, ... until the time box and reports the prefix it ran.

Each case picks a command, a random subset of its options and hostile values by the option's
type (numbers, units, lists, grids, paths, arbitrary text), and runs ``balbot ...`` in a fresh
case folder holding a copy of params/lab_robot.toml (``params.toml``) and a few fixtures
(a saved design, a sweep CSV, a Q file, a log, a folder, a read-only folder, links).
Cheap options are added where a command has them (short runs) unless the case fuzzes exactly
that option.  A case is *clean* when it exits 0, or exits 2 with exactly one stderr line
``balbot: error: SOMETHING: ...``, prints no traceback, leaves the inputs unchanged, writes
nothing outside its folder and, on an error, writes nothing at all.  Anything else is a
*defect*, grouped in classes (kind, command, detail), each with a shrunk reproducing command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LAB_PARAMS = ROOT / "params" / "lab_robot.toml"
SAMPLE_LOG = ROOT / "params" / "samples" / "balboa_wheels_off.csv"

TIMEOUT_S = 10.0
#: figures (matplotlib) and the report take seconds of legitimate work: their own limits
PLOT_TIMEOUT_S = 30.0
REPORT_TIMEOUT_S = 60.0
#: relative weights of the commands (report and identify are slow: rarely)
WEIGHT = {"report": 0.05, "identify": 0.3}
#: cheap options added to the slow commands unless the case fuzzes that option
CHEAP = {
    "simulate": [("--t-end", "0.2")],
    "verify": [("--t-end", "0.1")],
    "robust": [("--runs", "2"), ("--t-end", "0.2")],
    "sweep": [("--r", "1,2")],
    "log": [("--duration", "0.1")],
}
#: options some commands need to do anything (unless fuzzed)
NEEDED = {"export-gains": [("--format", "c")], "export-controller": [("-o", "fw")]}
#: values never used (a slow engine)
NEVER = {("verify", "--engine"): {"simavr"}}
PARAMS_FILE = "params.toml"
#: the files of the case folder that are inputs: never to change
INPUT_FILES = (PARAMS_FILE, "design.json", "sweep.csv", "qfile.txt", "wheels.csv",
               "ro/inside.toml")
LONG = "x" * 5000

# ------------------------------------------------------------------------------ values
NUMBERS = ["nan", "inf", "-inf", "0", "-1", "1e308", "-1e308", "1e-320", "1e-300",
           "99999999999999999999999", "-99999999999999999999999", "18446744073709551616",
           "1e30", "-1e30", "", " ", "abc", "one", "5 ms", "1 V", "1,2,x",
           "1:2:99999999999999999999999",
           "0x10", "1_000", "+1", "-0", "1e", "1.5", "NaN", "--"]
VALID_NUMBERS = ["1", "0.5", "2", "0.1", "3"]
UNITS = ["5 ms", "10 ms", "0.35 Hz", "2.2 rad/s", "1 V", "3 furlongs", "1e-300 s", "1e300 ms",
         "nan ms", "inf s", "-5 ms", "5 ms ms", "ms", "5ms", "5 m/s", "0 s", "1e-320 s",
         "5 rpm/rad", "0.01", "1 kHz", "1e30 Hz"]
LISTS = ["1,1,1,1", "1,2,x", "nan,1,1,1", "inf,1,1,1", "1e308,1e308,1e308,1e308",
         "1e-320,1,1,1", "-1,1,1,1", "1,1,1,1,1", ",,,", "1;2;3;4", "1 2 3 4", "1e300,1e-300",
         "1e-300,1e300", ",".join(["1"] * 16), ",".join(["1e308"] * 16),
         ",".join(["1", "0", "0", "0", "0"] * 3 + ["1"]), "0,0,0,0", "1", "1,2"]
GRIDS = ["1:2:99999999999999999999999", "1:2:18446744073709551616", "1:2:1000000000",
         "1:2:1e18", "0:0:0", "1:2:0", "1:2:-3", "nan:1:2", "1:inf:2", "1:2:x", "1:2:3:lin",
         "1:2:3:log", "0:1:2:log", "-1:1:2:log", "1:2", ":::", "1,2,x", "1,nan", "1:10:3",
         "1,2", "1e308:1e308:2", "1e-320:1:2"]
TEXT = ["ü€😀", "\x01\x1b[31mred\x1b[0m", "A" * 10000, "", " ", "-", "a\nb", "\t", "%s%n",
        "$(id)", "'", '"', "\\", "\u202e", "\ufeffx", "\udcff".encode("utf-8", "surrogatepass")
        .decode("utf-8", "replace"), "null", "true", "[]", "{}"]
PATHS = [PARAMS_FILE, "missing.toml", "dir", "dir/", f"{PARAMS_FILE}/", "/dev/null",
         "link.toml", LONG, "ro/inside.toml", "ro/out.svg", "ro", "", "design.json",
         "sweep.csv", "qfile.txt", "wheels.csv", "dangling", "out.svg", "out.csv", "out.json",
         "new/", "missing/out.csv", "outdir", "dirlink", "dirlink/params.toml", ".",
         "link.svg", "out.svg/", "dir/new.svg"]


# ----------------------------------------------------------------------------- options
@dataclass(frozen=True)
class Param:
    name: str            # click's name
    opt: str | None      # the option's longest spelling, None for an argument
    kind: str            # flag, number, path, choice, unit, list, grid, text
    required: bool = False
    nargs: int = 1
    choices: tuple[str, ...] = ()
    spellings: tuple[str, ...] = ()  # every spelling of an option (-o, --output)
    is_input: bool = False  # a path the command reads (not one it writes)


@dataclass(frozen=True)
class Command:
    name: str
    params: tuple[Param, ...]

    def option(self, spelling: str) -> Param | None:
        for p in self.params:
            if spelling in p.spellings:
                return p
        return None


def _choices(metavar: str, help_text: str) -> tuple[str, ...]:
    if "|" in metavar:
        return tuple(w for w in metavar.strip("[]").split("|") if w)
    m = re.search(r"((?:[a-z][a-z0-9-]*, )+[a-z][a-z0-9-]* or [a-z][a-z0-9-]*)", help_text)
    if m:
        return tuple(w for w in re.split(r", | or ", m.group(1)) if w)
    words = re.findall(r"(?:^|[:;.] )([a-z][a-z0-9-]+): ", help_text)
    if not words:  # "tilt (...), step (...) or all", "lab (...) or balboa-32u4 (...)"
        head = help_text.split(";")[0]
        words = re.findall(r"(?:^|: |, | or )([a-z][a-z0-9-]+)(?= \(|,| or |[.]?$)", head)
    return tuple(w for w in words if w != "default")


def _kind(p: Any) -> tuple[str, tuple[str, ...]]:
    tname = getattr(p.type, "name", "")
    metavar = str(getattr(p, "metavar", None) or "")
    help_text = str(getattr(p, "help", None) or "")
    if getattr(p, "is_flag", False) or tname == "boolean":
        return "flag", ()
    if tname in ("float", "int", "integer"):
        return "number", ()
    if tname == "path":
        return "path", ()
    if tname == "choice":
        return "choice", tuple(p.type.choices)
    choices = _choices(metavar, help_text)
    if "|" in metavar or (choices and metavar.upper() != metavar):
        return "choice", choices
    if metavar == "GRID" or "START:STOP" in help_text:
        return "grid", ()
    if metavar in ("TIME", "FREQ") or re.search(r"with a unit|\(\"[0-9.]+ [a-zA-Z/]+\"", help_text):
        return "unit", ()
    if "," in metavar or "comma" in help_text.lower():
        return "list", ()
    if choices:
        return "choice", choices
    return "text", ()


#: the help of a path a command writes (-o, --plot, --plot-dir, --raw, init PATH)
OUTPUT_HELP = re.compile(r"^(write|save|folder|where to write|also write)\b", re.I)


def enumerate_commands() -> dict[str, Command]:
    """Every command of the app and each of its parameters, from typer/click."""
    import typer

    from balbot_cli.cli.app import app

    group = typer.main.get_command(app)
    out: dict[str, Command] = {}
    for name, cmd in group.commands.items():  # type: ignore[attr-defined]
        params = []
        for p in cmd.params:
            if p.name in ("help",):
                continue
            kind, choices = _kind(p)
            opt, spellings = None, ()
            if p.param_type_name == "option":
                opt = max(p.opts, key=len)
                spellings = (*p.opts, *getattr(p, "secondary_opts", []))
            help_text = str(getattr(p, "help", None) or "")
            is_input = kind == "path" and not OUTPUT_HELP.match(help_text)
            params.append(Param(p.name, opt, kind, bool(p.required), int(p.nargs), choices,
                                tuple(spellings), is_input))
        out[name] = Command(name, tuple(params))
    return out


# ------------------------------------------------------------------------------- cases
@dataclass
class Case:
    index: int
    command: str
    parts: list[tuple[str, list[str], bool]]  # (label, args, fuzzed)
    input_labels: frozenset[str] = frozenset()  # the parts naming files the command reads

    @property
    def argv(self) -> list[str]:
        opts = [a for label, args, _ in self.parts if not label.startswith("ARG ") for a in args]
        pos = [a for label, args, _ in self.parts if label.startswith("ARG ") for a in args]
        return [self.command, *opts, *pos]

    def fuzzed(self) -> list[str]:
        return [label for label, _, f in self.parts if f]

    @property
    def inputs(self) -> list[str]:
        """The values of the parts that name an input file."""
        out = []
        for label, args, _ in self.parts:
            if label in self.input_labels:
                out += args if label.startswith("ARG ") else args[1:]
        return out

    def without(self, i: int) -> Case:
        return Case(self.index, self.command, self.parts[:i] + self.parts[i + 1:],
                    self.input_labels)


def _value(rng: random.Random, p: Param, command: str) -> str:
    if p.kind == "path":
        return rng.choice(PATHS)
    pools = {"number": NUMBERS, "unit": UNITS + NUMBERS, "list": LISTS + NUMBERS,
             "grid": GRIDS + NUMBERS, "text": TEXT + NUMBERS[:6]}
    if p.kind == "choice":
        choices = [c for c in p.choices if c not in NEVER.get((command, p.opt or ""), set())]
        if choices and rng.random() < 0.4:
            return rng.choice(choices)
        if choices and rng.random() < 0.3:
            c = rng.choice(choices)
            return rng.choice([c.upper(), f" {c}", f"{c} ", c[:-1], c + c])
        return rng.choice(TEXT + NUMBERS[:6])
    if p.kind in ("number", "unit") and rng.random() < 0.25:
        return rng.choice(VALID_NUMBERS)
    return rng.choice(pools.get(p.kind, TEXT))


def _positional(rng: random.Random, p: Param) -> list[str] | None:
    hostile = rng.random() < 0.25
    if p.name == "port":
        return [rng.choice(PATHS + TEXT[:6])] if rng.random() < 0.5 else None
    if p.name in ("designs",):
        if not hostile and rng.random() < 0.3:
            return None
        return [rng.choice(PATHS) if hostile else "design.json" for _ in range(rng.randint(1, 2))]
    if p.name == "logs":
        return [rng.choice(PATHS) if hostile else "wheels.csv"]
    if p.name == "path":  # init
        return [rng.choice(PATHS + ["new.toml", "robot.toml"])]
    if not p.required and rng.random() < 0.4:
        return None
    return [rng.choice(PATHS) if hostile else PARAMS_FILE]


def make_case(commands: dict[str, Command], seed: int, index: int) -> Case:
    """Case `index` of `seed`: its own generator, so the list does not depend on the jobs."""
    rng = random.Random(f"balbot-fuzz:{seed}:{index}")
    names = sorted(commands)
    name = rng.choices(names, weights=[WEIGHT.get(n, 1.0) for n in names])[0]
    cmd = commands[name]
    options = [p for p in cmd.params if p.opt is not None]
    k = min(len(options), rng.choice([0, 1, 1, 1, 2, 2, 3, 4]))
    chosen = rng.sample(options, k) if k else []
    parts: list[tuple[str, list[str], bool]] = []
    for p in chosen:
        assert p.opt is not None
        spelling = rng.choice(p.spellings) if p.spellings else p.opt
        if p.kind == "flag":
            parts.append((p.opt, [spelling], True))
        else:
            parts.append((p.opt, [spelling, _value(rng, p, name)], True))
    fuzzed = {p.opt for p in chosen}
    for opt, value in [*CHEAP.get(name, []), *NEEDED.get(name, [])]:
        cheap = cmd.option(opt)
        if cheap is not None and cheap.opt not in fuzzed:
            parts.append((f"cheap {cheap.opt}", [opt, value], False))
    for p in cmd.params:
        if p.opt is None:
            args = _positional(rng, p)
            if args is not None:
                parts.append((f"ARG {p.name}", args, True))
    inputs = frozenset([p.opt for p in chosen if p.is_input and p.opt]
                       + [f"ARG {p.name}" for p in cmd.params if p.opt is None and p.is_input])
    return Case(index, name, parts, inputs)


# ------------------------------------------------------------------------------ folders
def build_fixtures(folder: Path, balbot: list[str], env: dict[str, str]) -> None:
    """The files every case folder starts from (built once, copied per case)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(LAB_PARAMS, folder / PARAMS_FILE)
    shutil.copyfile(SAMPLE_LOG, folder / "wheels.csv")
    (folder / "qfile.txt").write_text("# Q diagonal\n1, 1, 1, 1\n")
    for args in (["design", PARAMS_FILE, "-o", "design.json"],
                 ["sweep", PARAMS_FILE, "--r", "100,500", "-o", "sweep.csv"]):
        subprocess.run([*balbot, *args], cwd=folder, env=env, capture_output=True, check=True,
                       stdin=subprocess.DEVNULL, timeout=120)
    (folder / "dir").mkdir()
    (folder / "dir" / "keep.txt").write_text("keep\n")
    (folder / "ro").mkdir()
    shutil.copyfile(LAB_PARAMS, folder / "ro" / "inside.toml")
    os.symlink(PARAMS_FILE, folder / "link.toml")
    os.symlink(PARAMS_FILE, folder / "link.svg")  # an output name that is the input
    os.symlink("nowhere/target.csv", folder / "dangling")
    os.symlink("dir", folder / "dirlink")


def copy_fixtures(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, symlinks=True)
    os.chmod(dst / "ro", 0o555)


def remove_tree(path: Path) -> None:
    def onerror(func: Any, p: str, _exc: Any) -> None:
        try:
            os.chmod(os.path.dirname(p), 0o755)
            os.chmod(p, 0o755)
        except OSError:
            pass
        try:
            func(p)
        except OSError:
            pass
    for dirpath, dirnames, _ in os.walk(path):
        for d in dirnames:
            full = os.path.join(dirpath, d)
            if not os.path.islink(full):
                try:
                    os.chmod(full, 0o755)
                except OSError:
                    pass
    shutil.rmtree(path, onerror=onerror)


def snapshot(folder: Path) -> dict[str, tuple[Any, ...]]:
    """Every entry of `folder` (links not followed): kind, mode, inode, size, content hash."""
    out: dict[str, tuple[Any, ...]] = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for n in [*dirnames, *filenames]:
            full = os.path.join(dirpath, n)
            rel = os.path.relpath(full, folder)
            try:
                st = os.lstat(full)
            except OSError:
                continue
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(full))
            elif stat.S_ISDIR(st.st_mode):
                out[rel] = ("dir", stat.S_IMODE(st.st_mode), st.st_ino)
            elif stat.S_ISREG(st.st_mode):
                h = hashlib.sha256()
                try:
                    with open(full, "rb") as f:
                        h.update(f.read(4 << 20))
                except OSError:
                    pass
                out[rel] = ("file", stat.S_IMODE(st.st_mode), st.st_size, h.hexdigest())
            else:
                out[rel] = ("special", stat.S_IFMT(st.st_mode))
    return out


# ------------------------------------------------------------------------------ running
@dataclass
class Result:
    returncode: int | None            # None: timed out (killed)
    stdout: str = ""
    stderr: str = ""
    changed_inputs: list[str] = field(default_factory=list)
    written_on_error: list[str] = field(default_factory=list)
    written_outside: list[str] = field(default_factory=list)
    replaced_folders: list[str] = field(default_factory=list)
    seconds: float = 0.0


def case_inputs(values: list[str], folder: Path) -> list[str]:
    """The fixture files named as inputs (through links, a trailing slash, ./ ...)."""
    named = set()
    for a in values:
        if not a or len(a) > 4096 or "\x00" in a:
            continue
        try:
            named.add(os.path.realpath(os.path.join(folder, a.rstrip("/") or a)))
        except (OSError, ValueError):
            pass
    real = os.path.realpath(folder)
    return [rel for rel in INPUT_FILES if os.path.join(real, rel) in named]


def timeout_for(argv: list[str]) -> float:
    if argv and argv[0] == "report":
        return REPORT_TIMEOUT_S
    if any(a.startswith("--plot") for a in argv):
        return PLOT_TIMEOUT_S
    return TIMEOUT_S


def run_case(argv: list[str], fixtures: Path, work_root: Path, balbot: list[str],
             env_base: dict[str, str], timeout: float | None = None,
             inputs: list[str] | None = None) -> Result:
    """Run `balbot argv` in a fresh case folder; `inputs`: the values naming input files."""
    box = Path(tempfile.mkdtemp(prefix="case-", dir=work_root))
    w, home, tmp = box / "w", box / "home", box / "tmp"
    try:
        copy_fixtures(fixtures, w)
        home.mkdir()
        tmp.mkdir()
        before = snapshot(w)
        env = dict(env_base, HOME=str(home), TMPDIR=str(tmp), OPENBLAS_NUM_THREADS="1")
        t0 = time.monotonic()
        proc = subprocess.Popen([*balbot, *argv], cwd=w, env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout or timeout_for(argv))
            rc: int | None = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
            rc = None
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # anything it left behind
            except OSError:
                pass
        res = Result(rc, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"),
                     seconds=time.monotonic() - t0)
        after = snapshot(w)
        for rel in case_inputs(argv[1:] if inputs is None else inputs, w):
            if before.get(rel) != after.get(rel):
                res.changed_inputs.append(rel)
        for rel in ("ro", "dir"):  # a folder output is swapped (new inode): keep its kind, mode
            if before.get(rel, ())[:2] != after.get(rel, ())[:2]:
                res.replaced_folders.append(rel)
        if rc != 0:
            res.written_on_error = sorted(k for k in set(before) | set(after)
                                          if before.get(k) != after.get(k))
        outside = [p.name for p in box.iterdir() if p.name not in ("w", "home", "tmp")]
        outside += [f"home/{p}" for p in snapshot(home)]
        outside += [f"$TMPDIR/{p}" for p in snapshot(tmp)]
        res.written_outside = sorted(outside)
        return res
    finally:
        remove_tree(box)


KEYED = re.compile(r"^balbot: error: (\S[^\n]*?): \S")
TRACE = "Traceback (most recent call last)"


def _exception(text: str) -> str:
    i = text.rfind(TRACE)
    tail = text[i:].splitlines()
    exc = "?"
    for line in tail[1:]:
        m = re.match(r"^([A-Za-z_][\w.]*(?:Error|Exception|Interrupt|Exit|Warning|Iteration))\b",
                     line)
        if m:
            exc = m.group(1)
    frames = re.findall(r'File "([^"]*balbot_cli[^"]*)", line \d+, in (\w+)', text[i:])
    where = f" in {Path(frames[-1][0]).name}:{frames[-1][1]}" if frames else ""
    return exc + where


def classify(res: Result, command: str = "") -> tuple[str, str]:
    """('clean', '') or (defect kind, detail) for one result."""
    text = res.stdout + "\n" + res.stderr
    if res.returncode is None:
        return "timeout", f"no exit within the time limit ({res.seconds:.0f} s)"
    if TRACE in text:
        return "traceback", _exception(text)
    if res.changed_inputs and not (command == "init" and res.returncode == 0):
        return "input changed", ", ".join(sorted({p.split("/")[0] for p in res.changed_inputs}))
    if res.replaced_folders:
        return "folder replaced", ", ".join(res.replaced_folders)
    if res.written_outside:
        return "wrote outside the case folder", res.written_outside[0].split("/")[0]
    if res.returncode not in (0, 2, 130):
        return "exit status", f"exit {res.returncode}"
    if res.returncode == 0:
        return "clean", ""
    if res.returncode == 2 and res.written_on_error:
        return "wrote on error", "partial output"
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    if res.returncode == 130:
        return "clean", ""
    if len(lines) != 1:
        return "exit 2 not one line", f"{len(lines)} lines"
    if not KEYED.match(lines[0]):
        return "exit 2 names no option or key", ""
    return "clean", ""


def first_line(res: Result) -> str:
    text = res.stderr if res.stderr.strip() else res.stdout
    if TRACE in text:
        last = [ln for ln in text.splitlines() if ln.strip()]
        return last[-1][:300] if last else ""
    for ln in text.splitlines():
        if ln.strip():
            return ln[:300]
    return "(no output)" if res.returncode is not None else "(killed after the time limit)"


def quote(arg: str) -> str:
    """Shell quoting that keeps the line printable (long runs and control characters)."""
    if len(arg) > 100 and arg == arg[0] * len(arg) and arg[0].isalnum():
        return f"\"$(printf '%{len(arg)}s' '' | tr ' ' {arg[0]})\""
    if arg.isprintable():
        return shlex.quote(arg)
    out = []
    for ch in arg:
        if ch == "'" or ch == "\\":
            out.append("\\" + ch)
        elif ch.isprintable():
            out.append(ch)
        elif ord(ch) < 0x100:
            out.append(f"\\x{ord(ch):02x}")
        else:
            out.append(f"\\u{ord(ch):04x}" if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}")
    return "$'" + "".join(out) + "'"


def command_line(argv: list[str]) -> str:
    return " ".join(["balbot", *(quote(a) for a in argv)])


# ----------------------------------------------------------------------------- campaign
@dataclass
class Campaign:
    seconds: float
    seed: int
    jobs: int = 2
    shrink: bool = True
    quiet: bool = False
    results: list[tuple[Case, Result, tuple[str, str]]] = field(default_factory=list)
    defects: list[dict[str, Any]] = field(default_factory=list)

    def run(self) -> None:
        commands = enumerate_commands()
        balbot = balbot_command()
        root = Path(tempfile.mkdtemp(prefix="balbot-fuzz-"))
        try:
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1",
                       BALBOT_CACHE_DIR=str(root / "cache" / "balbot"),
                       XDG_CACHE_HOME=str(root / "cache"),
                       MPLCONFIGDIR=str(root / "cache" / "matplotlib"))
            env.pop("PYTHONWARNINGS", None)
            fixtures = root / "fixtures"
            build_fixtures(fixtures, balbot, dict(env, HOME=str(root)))
            work = root / "cases"
            work.mkdir()
            # the time box starts after the fixtures; shrinking the defects gets its last fifth
            start = time.monotonic()
            end = start + self.seconds
            stop_cases = start + self.seconds * (0.8 if self.shrink else 1.0)
            done: dict[int, tuple[Case, Result]] = {}
            lock = threading.Lock()

            def one(case: Case) -> None:
                res = run_case(case.argv, fixtures, work, balbot, env, inputs=case.inputs)
                with lock:
                    done[case.index] = (case, res)

            indices: Iterator[int] = iter(range(10**9))
            with ThreadPoolExecutor(max_workers=self.jobs) as pool:
                pending: set[Future[None]] = set()
                while True:
                    while len(pending) < self.jobs and (time.monotonic() < stop_cases
                                                        or not done and not pending):
                        i = next(indices)
                        pending.add(pool.submit(one, make_case(commands, self.seed, i)))
                    if not pending:
                        break
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        f.result()
            for i in sorted(done):
                case, res = done[i]
                self.results.append((case, res, classify(res, case.command)))
            self.defects = self._classes(fixtures, work, balbot, env, end)
            if LAB_PARAMS.read_bytes() != (fixtures / PARAMS_FILE).read_bytes():
                self.defects.append({"class": "repository parameter file changed",
                                     "kind": "input changed", "command": "", "detail": "",
                                     "count": 1, "repro": "", "first_line": str(LAB_PARAMS)})
        finally:
            remove_tree(root)

    def _classes(self, fixtures: Path, work: Path, balbot: list[str], env: dict[str, str],
                 end: float) -> list[dict[str, Any]]:
        groups: dict[tuple[str, str, str], list[tuple[Case, Result]]] = {}
        for case, res, (kind, detail) in self.results:
            if kind != "clean":
                groups.setdefault((kind, case.command, detail), []).append((case, res))
        out = []
        for (kind, command, detail), members in sorted(groups.items(),
                                                       key=lambda kv: -len(kv[1])):
            case, res = min(members, key=lambda cr: (len(cr[0].argv), len("".join(cr[0].argv))))
            if self.shrink:
                case, res = self._shrink(case, res, (kind, detail), fixtures, work, balbot, env,
                                         end)
            label = f"{kind}: {command}" + (f" ({detail})" if detail else "")
            out.append({"class": label, "kind": kind, "command": command, "detail": detail,
                        "count": len(members), "case": case.index,
                        "options": sorted({lb for c, _ in members for lb in c.fuzzed()}),
                        "repro": command_line(case.argv), "first_line": first_line(res)})
        return out

    def _shrink(self, case: Case, res: Result, key: tuple[str, str], fixtures: Path, work: Path,
                balbot: list[str], env: dict[str, str], end: float) -> tuple[Case, Result]:
        """Drop fuzzed parts one by one while the case stays in its class (until `end`)."""
        i = 0
        while i < len(case.parts):
            if time.monotonic() > end - 2:
                break
            label, _, fuzzed = case.parts[i]
            if not fuzzed:
                i += 1
                continue
            trial = case.without(i)
            r = run_case(trial.argv, fixtures, work, balbot, env, inputs=trial.inputs)
            if classify(r, trial.command) == key:
                case, res = trial, r
            else:
                i += 1
        return case, res

    # ------------------------------------------------------------------------ reporting
    def summary(self) -> dict[str, Any]:
        n = len(self.results)
        clean = sum(1 for *_, (k, _) in self.results if k == "clean")
        per: dict[str, list[int]] = {}
        for case, _, (k, _) in self.results:
            per.setdefault(case.command, [0, 0])
            per[case.command][0] += 1
            per[case.command][1] += k == "clean"
        return {"seed": self.seed, "seconds": self.seconds, "jobs": self.jobs, "cases": n,
                "clean": clean, "clean_fraction": clean / n if n else None,
                "per_command": {c: {"cases": v[0], "clean": v[1]} for c, v in sorted(per.items())},
                "defects": self.defects}

    def text(self) -> str:
        s = self.summary()
        n, c = s["cases"], s["clean"]
        frac = f"{100 * c / n:.1f} %" if n else "n/a"
        lines = [f"fuzz: seed {self.seed}, {self.seconds:g} s, {self.jobs} jobs: {n:,} cases",
                 "per command (clean/cases): " + ", ".join(
                     f"{k} {v['clean']}/{v['cases']}" for k, v in s["per_command"].items()),
                 f"clean: {c:,} / {n:,} = {frac}"]
        if self.defects:
            lines.append(f"{len(self.defects)} defect classes (replay in a folder made by "
                         "`python tools/fuzz.py --setup DIR`):")
            for d in self.defects:
                lines.append(f"- {d['class']}: {d['count']} case(s)")
                if d["repro"]:
                    lines.append(f"    {d['repro']}")
                lines.append(f"    -> {d['first_line']}")
        else:
            lines.append("no defects")
        return "\n".join(lines)


def balbot_command() -> list[str]:
    exe = Path(sys.executable).parent / "balbot"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("balbot")
    return [found] if found else [sys.executable, "-m", "balbot_cli"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="time box (default 120)")
    ap.add_argument("--seed", type=int, default=None, help="case list seed (default: random)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel cases (default 2)")
    ap.add_argument("--report", type=Path, help="also write the summary as JSON to FILE")
    ap.add_argument("--no-shrink", action="store_true", help="do not shrink the defects")
    ap.add_argument("--setup", type=Path, metavar="DIR",
                    help="only build a case folder in DIR (to replay a printed command)")
    a = ap.parse_args(argv)
    if a.setup is not None:
        if a.setup.exists():
            ap.error(f"--setup: {a.setup} exists")
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        with tempfile.TemporaryDirectory() as t:
            build_fixtures(Path(t) / "f", balbot_command(), env)
            copy_fixtures(Path(t) / "f", a.setup)
        print(f"case folder: {a.setup} (cd there and run a printed command)")
        return 0
    if a.seconds <= 0 or a.jobs < 1:
        ap.error("--seconds must be > 0 and --jobs >= 1")
    seed = a.seed if a.seed is not None else random.SystemRandom().randrange(2**32)
    camp = Campaign(a.seconds, seed, a.jobs, shrink=not a.no_shrink)
    camp.run()
    print(camp.text(), flush=True)
    if a.report is not None:
        a.report.write_text(json.dumps(camp.summary(), indent=2, ensure_ascii=False) + "\n")
        print(f"wrote {a.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
