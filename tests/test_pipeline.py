"""Saved designs: round trip, and refusal of designs made from other parameters."""

import json

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.design.designfile import design_file_dict, load_design_file
from balbot_cli.design.stages import DesignOptions, build_design
from balbot_cli.errors import OptionError
from balbot_cli.robot.params import parse_params


@pytest.fixture(scope="module")
def saved(lab, tmp_path_factory):
    result = build_design(lab, DesignOptions(q="10,1000,0,0", r=50.0))
    path = tmp_path_factory.mktemp("d") / "design.json"
    path.write_text(json.dumps(design_file_dict(result)))
    return result, path


def test_saved_design_round_trips_exactly(lab, saved):
    result, path = saved
    loaded = load_design_file(path, lab).design
    d = result.design
    for name in ("Phi", "Gamma", "K", "Nx", "poles", "Phi_e", "Gamma_e"):
        assert_close(getattr(loaded, name), getattr(d, name), rtol=0, atol=0, what=name)
    assert (loaded.Ki, loaded.Nu, loaded.Ts, loaded.integral) == (d.Ki, d.Nu, d.Ts, d.integral)
    assert loaded.weights == d.weights
    assert loaded.margins.gain_min == d.margins.gain_min
    assert loaded.margins.phase_deg == d.margins.phase_deg
    assert [p.wn for p in loaded.pole_info] == [p.wn for p in d.pole_info]


def test_design_for_other_parameters_is_refused(lab, saved):
    _, path = saved
    other = parse_params(lab.text.replace('name = "lab-robot"', 'name = "other"').encode(),
                         source="other.toml")
    with pytest.raises(OptionError, match=r"^--design: .* was designed for other parameters"
                                          r" \(digest .*\) than other\.toml"):
        load_design_file(path, other)


@pytest.mark.parametrize("content", ["", "{}", "[1, 2]", '{"kind": "balbot-design"}'])
def test_broken_design_files_are_refused(lab, tmp_path, content):
    path = tmp_path / "d.json"
    path.write_text(content)
    with pytest.raises(OptionError, match="^--design: "):
        load_design_file(path, lab)


def test_missing_design_file(lab, tmp_path):
    with pytest.raises(OptionError, match="no such file"):
        load_design_file(tmp_path / "none.json", lab)


def test_truncated_design_is_refused(lab, saved, tmp_path):
    result, _ = saved
    data = design_file_dict(result)
    del data["design"]["K"]
    path = tmp_path / "d.json"
    path.write_text(json.dumps(data))
    with pytest.raises(OptionError, match="incomplete design file"):
        load_design_file(path, lab)
    assert np.all(np.isfinite(result.design.K))


def test_design_file_with_design_options_is_refused(lab, saved):
    from balbot_cli.design.designfile import resolve_design

    _, path = saved
    with pytest.raises(OptionError, match=r"^--design: cannot be combined with --q, --ts,"
                                          r" --no-integral \("):
        resolve_design(lab, DesignOptions(q="1,1,0,0", ts=0.02, integral=False), path)
    assert resolve_design(lab, DesignOptions(), path).design.weights.r == 50.0


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda d: d["K"].__setitem__(1, -d["K"][1]), r"design\.K\[1\] = .* does not match"),
        (lambda d: d.__setitem__("Ts", 0.02), r"design\.Phi\[0\]\[1\] = .* does not match"),
        (lambda d: d.__setitem__("Ts", -1.0), "design.Ts = -1.0 is not a sample time"),
        (lambda d: d.__setitem__("Nu", 0.5), "design.Nu = 0.5 does not match"),
        (lambda d: d.__setitem__("Ki", None), r"design\.Ki = None does not match"),
        # margins are recomputed, not believed: the tampered values
        (lambda d: d["margins"].__setitem__("phase_deg", 89.0), "design.margins.phase_deg = 89"),
        (lambda d: d["margins"].__setitem__("gain_max", 1000), "design.margins.gain_max = 1000"),
        (lambda d: d["margins"]["disk"].__setitem__("alpha", "x"), "design.margins.disk.alpha"),
        (lambda d: d["weights"].__setitem__("r", 0.0), "design.weights.r: expected a finite"),
        (lambda d: d.__setitem__("extra", 1), "unknown field design.extra"),
    ],
)
def test_edited_design_files_are_refused(lab, saved, tmp_path, edit, expected):
    result, _ = saved
    data = design_file_dict(result)
    edit(data["design"])
    path = tmp_path / "d.json"
    path.write_text(json.dumps(data))
    with pytest.raises(OptionError, match="^--design: .*" + expected):
        load_design_file(path, lab)


# ----------------------------------------------------------- the digest of the values (issue 30)
def _edited(lab, old: str, new: str, source: str = "edited.toml"):
    assert old in lab.text
    return parse_params(lab.text.replace(old, new, 1).encode(), source=source)


def test_comments_and_spellings_keep_a_saved_design_valid(lab, saved):
    """The digest is of the validated values: a comment, a blank line or the same value in
    another unit leaves the design valid, although the file's bytes (and SHA-256) differ."""
    _, path = saved
    reference = load_design_file(path, lab).design
    for edited in (parse_params((lab.text + "\n# tuned on the bench, 20 Dec\n\n").encode(),
                                source="commented.toml"),
                   _edited(lab, 'ts = "10 ms"', 'ts = 0.01   # seconds')):
        assert edited.sha256 != lab.sha256
        loaded = load_design_file(path, edited).design
        assert_close(loaded.K, reference.K, rtol=0, atol=0)


def test_any_changed_value_refuses_the_saved_design(lab, saved):
    _, path = saved
    # one part's mass 1 g heavier: a different robot, however small the change
    edited = _edited(lab, 'mass = "456 g"', 'mass = "457 g"')
    with pytest.raises(OptionError, match=r"designed for other parameters"):
        load_design_file(path, edited)


def test_a_design_saved_before_the_digest_is_checked_by_the_bytes(lab, saved, tmp_path):
    _, path = saved
    data = json.loads(path.read_text())
    for key in ("params_digest", "params_file"):
        del data[key]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    load_design_file(old, lab)  # the same bytes: accepted
    commented = parse_params((lab.text + "# x\n").encode(), source="c.toml")
    with pytest.raises(OptionError, match=r"designed for other parameters"):
        load_design_file(old, commented)  # no digest: only the bytes can vouch
