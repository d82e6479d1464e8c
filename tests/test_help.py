"""Every command's --help, the list of commands taken from balbot_cli.cli.app.app itself.

The oracle is the click command typer builds from the declarations: each declared option
and argument must be in the help text, each command in the root help, and the help must
not run the command (no file written, no heavy import).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import typer.main

from balbot_cli.cli.app import app, main

ROOT = Path(__file__).resolve().parents[1]
GROUP = typer.main.get_command(app)
COMMANDS = sorted(GROUP.commands)


def _help(capsys, *args: str) -> str:
    code = main([*args, "--help"])
    out, err = capsys.readouterr()
    assert (code, err) == (0, ""), f"balbot {' '.join(args)} --help: exit {code}, {err!r}"
    return out


def test_the_command_list_is_the_apps():
    registered = {c.name or c.callback.__name__ for c in app.registered_commands}
    assert set(COMMANDS) == registered
    # the nine commands of the handout's workflow are among them (new ones are checked below
    # as soon as they are registered)
    assert set(COMMANDS) >= {"model", "init", "schema", "design", "filter", "export-gains",
                             "export-controller", "simulate", "report"}


def test_root_help_lists_every_command(capsys):
    out = _help(capsys)
    assert out.startswith("Usage: balbot ")
    for name in COMMANDS:
        assert f" {name} " in out or out.rstrip().endswith(f" {name}"), name


@pytest.mark.parametrize("name", COMMANDS)
def test_command_help_names_every_option(capsys, name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = _help(capsys, name)
    flat = " ".join(out.split())
    assert flat.startswith(f"Usage: balbot {name}"), out.splitlines()[0]
    command = GROUP.commands[name]
    summary = (command.help or "").strip().split("\n")[0].rstrip(".")
    assert summary and " ".join(summary.split()) in flat, f"{name}: summary {summary!r}"
    for param in command.params:
        if param.param_type_name == "option":  # typer may vendor its own click
            if param.hidden:
                continue
            for opt in (*param.opts, *param.secondary_opts):
                assert opt in out, f"{name}: {opt} missing from --help"
        else:
            assert (param.metavar or param.name).upper() in out.upper(), f"{name}: {param.name}"
    assert "--help" in out
    assert list(tmp_path.iterdir()) == [], f"{name} --help wrote files"


def test_no_command_help_imports_heavy_libraries():
    code = (
        "import sys, io, contextlib\nfrom balbot_cli.cli.app import main\n"
        f"for name in {COMMANDS!r}:\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        assert main([name, '--help']) == 0, name\n"
        "heavy = ('scipy.linalg', 'scipy.signal', 'matplotlib', 'control')\n"
        "print([m for m in heavy if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("name", COMMANDS)
def test_unknown_option_is_a_one_line_usage_error(capsys, name):
    code = main([name, "--no-such-option"])
    out, err = capsys.readouterr()
    assert code == 2
    assert "--no-such-option" in err and "Traceback" not in err


@pytest.mark.parametrize("name", COMMANDS)
def test_a_command_runs_as_in_the_whole_app(capsys, name):
    """main() gives typer only the named command (cli._command_app); oracle: the same help
    and the same usage error from the app with all commands (typer's own group)."""
    from typer.testing import CliRunner

    runner = CliRunner()
    for args in ([name, "--help"], [name, "--no-such-option"]):
        code = main(list(args))
        out, err = capsys.readouterr()
        whole = runner.invoke(app, args, prog_name="balbot")
        assert code == whole.exit_code, args
        if code == 0:
            assert out == whole.output, args
        else:  # main prints click's message on one line; the group prints it after usage
            assert err.startswith("balbot: error: No such option: --no-such-option"), err
            assert "No such option: --no-such-option" in whole.output
