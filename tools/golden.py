"""Golden comparison of every command's output, for refactorings that must change nothing.

    python tools/golden.py capture BEFORE.json --tag before    # on the old tree
    python tools/golden.py capture AFTER.json --tag after      # on the new tree
    python tools/golden.py diff BEFORE.json AFTER.json

Each case runs ``balbot`` in its own empty folder (always the same path, so messages that
name files read the same), and records the exit code, stdout, stderr and a SHA-256 of every
file the command wrote.  The cases cover each command on both presets, the option groups,
the exports, the report and a set of bad inputs.  Not a test: the manifest is the old tree's
own output, the oracle of a move that must keep every byte.  The tree is the one this file
sits in (``PYTHONPATH``), so an old commit checked out with ``git worktree`` captures its own
manifest with the same interpreter.
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parent.parent
WORK = pathlib.Path("/tmp/balbot-golden")
BALBOA = str(WORK / "_params" / "balboa_32u4.toml")  # a copy at a fixed path: messages

PRESETS = {"lab": [], "balboa": [BALBOA]}


def cases() -> dict[str, list]:
    """Name -> argument list, or a list of them run in turn in one folder."""
    out: dict[str, list] = {}
    for name, robot in PRESETS.items():
        def add(key: str, *args: str, _robot: list[str] = robot, _name: str = name) -> None:
            out[f"{_name}:{key}"] = [args[0], *_robot, *args[1:]]
        add("model", "model")
        add("model-json", "model", "--json")
        add("model-torque", "model", "--input", "torque", "--json")
        add("design", "design")
        add("design-json", "design", "--json")
        add("design-nolat", "design", "--latency", "0", "--json")
        add("design-opts", "design", "--q", "1,200,0.1,5", "--r", "20", "--qi", "0.5",
            "--order", "3", "--fc", "0.5", "--json")
        add("design-noint", "design", "--no-integral", "--ts", "4 ms")
        add("design-save", "design", "-o", "saved.toml")
        add("design-plots", "design", "--plot-dir", "plots")
        add("filter", "filter")
        add("filter-json", "filter", "--order", "3", "--method", "tustin", "--json")
        add("filter-plot", "filter", "--plot", "f.svg", "--freq", "0.1,1,10")
        add("gains-c", "export-gains", "--format", "c")
        add("gains-json", "export-gains", "--format", "json")
        add("gains-file", "export-gains", "--format", "c", "--fc", "0.3", "-o", "g.h")
        out[f"{name}:gains-saved"] = [["design", *robot, "--r", "30", "-o", "saved.toml"],
                                      ["export-gains", *robot, "--format", "json",
                                       "--force", "--design", "saved.toml"]]
        add("controller", "export-controller", "-o", "fw")
        add("controller-arduino", "export-controller", "--layout", "arduino", "-o", "ino")
        add("controller-pio", "export-controller", "--layout", "platformio",
            "--prefix", "robo", "-o", "pio")
        add("sim", "simulate")
        add("sim-json", "simulate", "--json", "--t-end", "3")
        add("sim-csv", "simulate", "--scenario", "step", "-o", "run.csv", "--t-end", "4")
        add("sim-dist", "simulate", "--disturbance", "0.5", "--yaw-setpoint", "30",
            "--json", "--t-end", "3")
        add("sim-raw", "simulate", "--raw-step", "--setpoint", "0.2", "--delay", "--json",
            "--t-end", "3")
        add("sim-mc", "simulate", "--runs", "5", "--json", "--t-end", "2")
        add("robust", "robust", "--runs", "40", "--t-end", "3", "-o", "r.csv",
            "--plot", "r.svg")
        add("robust-json", "robust", "--runs", "30", "--scenario", "step", "--json",
            "--t-end", "3")
        add("sweep", "sweep", "--r", "1:100:4:log", "--fc", "0.2:1:2", "-o", "s.csv",
            "--plot", "s.svg")
        add("sweep-json", "sweep", "--r", "5:50:3:log", "--json")
        add("verify", "verify", "--t-end", "2", "--json", "--plot", "v.svg")
        add("report", "report", "-o", "rep")
        add("bad-q", "design", "--q", "1,2,3")
        add("bad-ts", "design", "--ts", "-1")
        add("bad-lat", "simulate", "--latency", "1 s")
        add("bad-runs", "robust", "--runs", "0")
    out["compare"] = ["compare", "--r", "1,10,100", "--json"]
    out["compare-balboa"] = ["compare", "--params", BALBOA, "--r", "100,1000",
                             "--plot-dir", "cmp"]
    out["init"] = ["init", "new.toml", "--preset", "balboa-32u4"]
    out["init-lab"] = ["init", "lab.toml"]
    out["bad-preset"] = ["init", "x.toml", "--preset", "balboa"]
    out["bad-format"] = ["export-gains", "--format", "xml"]
    out["schema"] = ["schema"]
    out["schema-export"] = ["schema", "--export"]
    out["help"] = ["--help"]
    out["version"] = ["--version"]
    out["bad-file"] = ["design", "missing.toml"]
    out["bad-command"] = ["desgin"]
    return out


def run_case(name: str, args: list, tag: str) -> dict:
    """Run one case (one or more commands in turn) in its own empty folder; its record.

    The folder stays (``WORK/tag/case``, stdout beside it) for ``diff`` to show the lines.
    """
    folder = WORK / tag / name.replace(":", "_")
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    env = {**os.environ, "COLUMNS": "100", "NO_COLOR": "1", "TERM": "dumb",
           "PYTHONPATH": str(ROOT)}
    steps = args if isinstance(args[0], list) else [args]
    record: dict = {"args": args, "rc": [], "stdout": [], "stderr": ""}
    for step in steps:
        done = subprocess.run([sys.executable, "-m", "balbot_cli", *step], cwd=folder,
                              capture_output=True, env=env, timeout=600)
        record["rc"].append(done.returncode)
        record["stdout"].append(hashlib.sha256(done.stdout).hexdigest())
        folder.with_name(folder.name + f".stdout{len(record['rc'])}").write_bytes(done.stdout)
        record["stderr"] += done.stderr.decode(errors="replace")[-2000:]
    record["files"] = {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
                       for p in sorted(folder.rglob("*")) if p.is_file()}
    return record


def capture(path: pathlib.Path, jobs: int, tag: str) -> None:
    (WORK / "_params").mkdir(parents=True, exist_ok=True)  # that name it read the same
    shutil.copyfile(ROOT / "params" / "balboa_32u4.toml", BALBOA)
    todo = cases()
    with ThreadPoolExecutor(jobs) as pool:
        results = dict(zip(todo, pool.map(lambda kv: run_case(*kv, tag), todo.items()),
                           strict=True))
    path.write_text(json.dumps({"tag": tag, "cases": results}, indent=1, sort_keys=True) + "\n")
    print(f"{len(results)} cases, {sum(len(r['files']) for r in results.values())} files "
          f"-> {path}")


def diff(before: pathlib.Path, after: pathlib.Path) -> int:
    ma, mb = json.loads(before.read_text()), json.loads(after.read_text())
    a, b = ma["cases"], mb["cases"]
    bad = 0
    for name in sorted(set(a) | set(b)):
        if a.get(name) != b.get(name):
            bad += 1
            ra, rb = a.get(name, {}), b.get(name, {})
            keys = [k for k in ("rc", "stdout", "stderr") if ra.get(k) != rb.get(k)]
            fa, fb = ra.get("files", {}), rb.get("files", {})
            files = sorted(f for f in set(fa) | set(fb) if fa.get(f) != fb.get(f))
            print(f"DIFFERS {name}: {' '.join(keys)} {' '.join(files)}")
            folder = name.replace(":", "_")
            shown = [f"{folder}.stdout{i + 1}" for i, (x, y) in
                     enumerate(zip(ra.get("stdout", []), rb.get("stdout", []), strict=False))
                     if x != y]
            for rel in [*shown, *(f"{folder}/{f}" for f in files)]:
                fa_, fb_ = WORK / ma["tag"] / rel, WORK / mb["tag"] / rel
                if fa_.is_file() and fb_.is_file():
                    lines = difflib.unified_diff(
                        fa_.read_text(errors="replace").splitlines(),
                        fb_.read_text(errors="replace").splitlines(), str(fa_), str(fb_),
                        n=0, lineterm="")
                    print("\n".join(line[:300] for line in list(lines)[:40]))
            if "stderr" in keys:
                print("  before:", ra.get("stderr", "")[-300:])
                print("  after: ", rb.get("stderr", "")[-300:])
    print(f"{len(a)} cases before, {len(b)} after, {bad} differ")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("capture")
    c.add_argument("out", type=pathlib.Path)
    c.add_argument("-j", "--jobs", type=int, default=2)
    c.add_argument("--tag", default="after", help="folder under /tmp/balbot-golden")
    d = sub.add_parser("diff")
    d.add_argument("before", type=pathlib.Path)
    d.add_argument("after", type=pathlib.Path)
    ns = ap.parse_args()
    if ns.cmd == "capture":
        capture(ns.out, ns.jobs, ns.tag)
        return 0
    return diff(ns.before, ns.after)


if __name__ == "__main__":
    sys.exit(main())
