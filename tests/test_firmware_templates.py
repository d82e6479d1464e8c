"""The firmware templates (balbot_cli/firmware/templates/): found as package data through
importlib.resources, every placeholder filled by the exporters, and the one substitution
scheme (``${name}``, ``$$``) strict both ways: a missing or an unused value raises."""

from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path

import pytest

from balbot_cli.design.stages import DesignOptions
from balbot_cli.firmware import c_source
from balbot_cli.firmware.bundle import build_export
from balbot_cli.firmware.c_source import (
    GAINS_HEADER,
    TEMPLATES,
    TemplateError,
    fill_template,
    render_template,
    template_placeholders,
    template_text,
)
from balbot_cli.firmware.layout import LAYOUTS, layout_files

ROOT = Path(__file__).resolve().parent.parent


def _resource(name: str):
    return importlib.resources.files("balbot_cli.firmware") / "templates" / name


@pytest.fixture(scope="module")
def bundles(lab):
    return [build_export(lab, DesignOptions(), None),
            build_export(lab, DesignOptions(integral=False), None, force=True)]


# --------------------------------------------------------------------------- package data
@pytest.mark.parametrize("name", TEMPLATES)
def test_template_is_found_through_importlib_resources(name):
    res = _resource(name)
    assert res.is_file(), f"templates/{name} is not package data"
    assert template_text(name) == res.read_text(encoding="utf-8")


def test_the_templates_folder_holds_exactly_the_known_templates():
    folder = importlib.resources.files("balbot_cli.firmware") / "templates"
    assert sorted(p.name for p in folder.iterdir() if p.is_file()) == sorted(TEMPLATES)


def test_pyproject_ships_the_templates():
    """Every file balbot reads from its own folders at run time (the C templates, the preset
    robots, the simavr harness) matches a package-data pattern of its folder's package, so a
    wheel (not only an editable install) has it."""
    import fnmatch

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = data["tool"]["setuptools"]["package-data"]
    pkg = ROOT / "balbot_cli"
    folders = {"balbot_cli.firmware.templates": pkg / "firmware" / "templates",
               "balbot_cli.data": pkg / "data", "balbot_cli.sim.fil": pkg / "sim" / "fil"}
    for name, folder in folders.items():
        files = [f.name for f in folder.iterdir() if f.is_file() and f.suffix != ".py"]
        assert files, folder
        for f in files:
            assert any(fnmatch.fnmatch(f, p) for p in patterns.get(name, ())), (name, f)


@pytest.mark.parametrize("name", TEMPLATES)
def test_template_is_plain_ascii_text_with_well_formed_placeholders(name):
    text = template_text(name)
    assert text.isascii() and text.endswith("\n") and "\r" not in text and "\t" not in text
    template_placeholders(text, name)  # raises on a '$' that is neither ${name} nor $$


# --------------------------------------------------------------------------- real templates
@pytest.mark.parametrize("name", TEMPLATES)
def test_each_template_needs_exactly_its_placeholders(name):
    names = template_placeholders(template_text(name))
    values = {n: f"<{n}>" for n in names}
    text = render_template(name, **values)
    assert "${" not in text and all(f"<{n}>" in text for n in names)
    for n in names:
        with pytest.raises(TemplateError, match=n):
            render_template(name, **{k: v for k, v in values.items() if k != n})
    with pytest.raises(TemplateError, match="surplus"):
        render_template(name, **values, surplus="x")


def test_the_exporters_fill_every_placeholder_of_every_template(bundles, monkeypatch):
    used: list[str] = []
    real = c_source.template_text

    def spy(name: str) -> str:
        used.append(name)
        return real(name)

    monkeypatch.setattr(c_source, "template_text", spy)
    for bundle in bundles:
        for prefix in ("balbot", "robo"):
            for layout in LAYOUTS:
                files = layout_files(bundle, "{}", layout, prefix)
                for path, text in files.items():
                    assert "${" not in text, path
                    if prefix != "balbot":
                        assert "balbot_step" not in text and "BALBOT_" not in text, path
    assert set(used) == set(TEMPLATES)


# --------------------------------------------------------------------------- the scheme
def test_fill_replaces_braced_placeholders_and_doubled_dollars():
    assert fill_template("a ${x} b $$ ${y}$$", {"x": "1", "y": "2"}) == "a 1 b $ 2$"


def test_values_are_not_expanded_again():
    assert fill_template("[${x}]", {"x": "${y} $z $$"}) == "[${y} $z $$]"


def test_a_missing_value_raises():
    with pytest.raises(TemplateError, match=r"without a value: \['y'\]"):
        fill_template("${x} ${y}", {"x": "1"})


def test_an_unused_value_raises():
    with pytest.raises(TemplateError, match=r"without a placeholder: \['z'\]"):
        fill_template("${x}", {"x": "1", "z": "2"})


@pytest.mark.parametrize("text", ["cost: $x", "a lone $ sign", "${1x}", "$", "ok\n${x\n"])
def test_any_other_dollar_raises_with_its_line(text):
    with pytest.raises(TemplateError, match=r"t\.c, line \d+: a '\$' must start"):
        fill_template(text, {}, "t.c")


def test_a_value_that_is_not_a_string_raises():
    with pytest.raises(TemplateError, match="strings"):
        fill_template("${n}", {"n": 3})


def test_an_unknown_template_raises():
    with pytest.raises(TemplateError, match="unknown template"):
        render_template("nope.c")


def test_a_real_template_without_its_values_raises():
    with pytest.raises(TemplateError, match="identity"):
        render_template(GAINS_HEADER)
