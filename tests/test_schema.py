"""`balbot schema` against a second validator (jsonschema) and every shipped parameter file.

The schema is for editors that validate TOML: a file balbot loads must validate, and a file
balbot rejects for its structure (unknown key, missing key, wrong type, out-of-range
value) should fail it.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from pathlib import Path

import pytest

from balbot_cli.cli.app import main
from balbot_cli.errors import ParameterError
from balbot_cli.robot.params import load_params, parse_params

jsonschema = pytest.importorskip("jsonschema")  # dev extra

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted([*ROOT.glob("params/*.toml"), *ROOT.glob("balbot_cli/data/*.toml")])


@pytest.fixture(scope="module")
def validator():
    from balbot_cli.robot.params import json_schema

    s = json_schema()
    cls = jsonschema.validators.validator_for(s)
    cls.check_schema(s)
    return cls(s)


def _errors(validator, data) -> list[str]:
    return [f"{'.'.join(map(str, e.absolute_path))}: {e.message}"
            for e in validator.iter_errors(data)]


def test_schema_command_prints_a_valid_draft_2020_12_schema(capsys):
    assert main(["schema"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    s = json.loads(out)
    assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(s)


def test_shipped_files_are_all_found():
    names = {p.relative_to(ROOT).as_posix() for p in SHIPPED}
    assert {"params/lab_robot.toml", "params/balboa_32u4.toml", "balbot_cli/data/lab_robot.toml",
            "balbot_cli/data/balboa_32u4.toml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_shipped_file_loads(path):
    load_params(path)  # the oracle's premise: balbot accepts every shipped file


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_shipped_file_validates_against_the_schema(validator, path):
    errors = _errors(validator, tomllib.loads(path.read_text("utf-8")))
    assert errors == []


_QUANTITY = re.compile(r"^([-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)\s*\S")


def _numbers_only(node):
    """The file with every unit string ("456 g") replaced by its number (456.0): the same
    structure with the values the schema's types describe (magnitudes do not matter here)."""
    if isinstance(node, dict):
        return {k: _numbers_only(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_numbers_only(v) for v in node]
    if isinstance(node, str) and (m := _QUANTITY.match(node)):
        return float(m.group(1))
    return node


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_shipped_file_structure_validates_against_the_schema(validator, path):
    data = _numbers_only(tomllib.loads(path.read_text("utf-8")))
    assert _errors(validator, data) == []


def _new_errors(validator, data) -> list[str]:
    return _errors(validator, _numbers_only(data))


def _lab() -> dict:
    return tomllib.loads((ROOT / "params" / "lab_robot.toml").read_text("utf-8"))


def test_the_numbers_only_lab_file_is_clean(validator):
    assert _new_errors(validator, _lab()) == []


def _rejected_by_balbot(data: dict) -> None:
    import tomli_w

    with pytest.raises(ParameterError):
        parse_params(tomli_w.dumps(data).encode())


BROKEN = {
    "unknown top-level key": lambda d: d.update(colour="red"),
    "unknown key in a table": lambda d: d["motor"].update(gear=30),
    "missing required key": lambda d: d["body"][0].pop("mass"),
    "missing required table": lambda d: d.pop("motor"),
    "wrong type (bool mass)": lambda d: d["body"][0].update(mass=True),
    "wrong type (table for a number)": lambda d: d["friction"].update(wheel={"a": 1}),
    "unknown shape type": lambda d: d["wheel"]["shape"].update(type="sphere"),
    "bits not an integer": lambda d: d["pwm"].update(bits=8.5),
    "unknown IMU chip": lambda d: d["imu"].update(chip="bmi160"),
    "IMU address no chip has": lambda d: d["imu"].update(address=0x70),
    "unknown analog pin": lambda d: d["battery"].update(sense="A12"),
    "divider not above 1": lambda d: d["battery"].update(divider=1),
}


@pytest.mark.parametrize("name", BROKEN)
def test_a_broken_file_fails_the_schema(validator, name):
    data = copy.deepcopy(_lab())
    BROKEN[name](data)
    _rejected_by_balbot(data)
    assert _new_errors(validator, data), f"{name}: the schema accepts it"


def test_an_out_of_range_value_fails_the_schema(validator):
    data = copy.deepcopy(_lab())
    data["friction"]["wheel"] = -0.0015
    _rejected_by_balbot(data)
    assert _new_errors(validator, data)


@pytest.mark.parametrize(("table", "key"), [("Imu", "chip"), ("Imu", "address"),
                                            ("Battery", "sense"), ("Battery", "divider"),
                                            ("Battery", "cutoff")])
def test_the_imu_chip_and_battery_sense_keys_are_described(table, key):
    from balbot_cli.robot.params import json_schema

    prop = json_schema()["$defs"][table]["properties"][key]
    assert len(prop["description"]) > 20
    assert key not in json_schema()["$defs"][table].get("required", [])  # optional


def test_the_chip_list_of_the_schema():
    from balbot_cli.robot.params import json_schema

    chip = json_schema()["$defs"]["Imu"]["properties"]["chip"]
    enums = [a["enum"] for a in chip["anyOf"] if "enum" in a]
    assert enums == [["lsm6ds33", "lsm6dso", "mpu6050"]]
