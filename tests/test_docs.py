"""The docs stay true: the README's CLI reference is generated from --help."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import cli_reference  # noqa: E402


def test_readme_cli_reference_is_up_to_date():
    current = (ROOT / "README.md").read_text("utf-8")
    assert cli_reference.updated(current) == current, (
        "README.md is out of date: run `python tools/cli_reference.py`")


def test_every_command_has_help_and_is_in_the_tour():
    readme = (ROOT / "README.md").read_text("utf-8")
    tour = readme.split("## A short tour", 1)[1].split("\n## ", 1)[0]
    for name in cli_reference.commands():
        text = cli_reference.help_text(name)
        assert len(text.splitlines()) > 3
        assert f"balbot {name}" in tour, f"`balbot {name}` is missing from the README's tour"


def test_readme_starts_with_the_two_setup_commands():
    readme = (ROOT / "README.md").read_text("utf-8")
    setup = readme.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    assert "make report" in setup and "make test" in setup
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci


def test_check_mode_of_the_generator():
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "cli_reference.py"), "--check"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout
