"""Full LQR weights: [design] q and --q as a 4x4 symmetric PSD matrix, --q-file.

Oracle: python-control's dlqr on the augmented model with the same full Q (an independent
Riccati solver), and the diagonal given as 4 or as 16 numbers giving the same design.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import assert_close, lazy_import

from balbot_cli.cli.app import main
from balbot_cli.design.lqr import augment
from balbot_cli.design.stages import DesignOptions, build_design
from balbot_cli.errors import OptionError
from balbot_cli.robot.params import parse_params

control = lazy_import("control")

FULL = [[30.0, 0.0, 2.0, 0.0], [0.0, 13000.0, 0.0, 40.0], [2.0, 0.0, 1.0, 0.0],
        [0.0, 40.0, 0.0, 2.0]]


def csv(m) -> str:
    return ",".join(repr(float(v)) for v in np.ravel(m))


def test_full_q_matches_python_control_dlqr(lab):
    dr = build_design(lab, DesignOptions(q=csv(FULL), qi=0.2, r=300.0))
    d = dr.design
    phi_e, gamma_e = augment(d.Phi, d.Gamma, np.array([[1.0, 0.0, 0.0, 0.0]]))
    q_e = np.zeros((5, 5))
    q_e[0, 0] = 0.2
    q_e[1:, 1:] = FULL
    k_ref, _, _ = control.dlqr(phi_e, gamma_e, q_e, np.array([[300.0]]))
    assert_close(np.concatenate([[d.Ki], d.K]), np.ravel(k_ref), rtol=1e-7)
    assert d.weights.q == tuple(np.ravel(FULL))
    assert_close(d.weights.Q, np.array(FULL), rtol=0)


def test_diagonal_as_16_numbers_is_the_diagonal(lab):
    a = build_design(lab, DesignOptions(q="30,13000,1,2")).design
    b = build_design(lab, DesignOptions(q=csv(np.diag([30.0, 13000.0, 1.0, 2.0])))).design
    assert np.array_equal(a.K, b.K) and a.Ki == b.Ki


def test_design_table_q_replaces_bryson(lab):
    rows = "[" + ", ".join("[" + ", ".join(repr(v) for v in row) + "]" for row in FULL) + "]"
    text = lab.text.replace("integrator_weight = 0.1", f"integrator_weight = 0.1\nq = {rows}")
    params = parse_params(text.encode(), source="q.toml")
    from_file = build_design(params).design
    from_flag = build_design(lab, DesignOptions(q=csv(FULL))).design
    assert np.array_equal(from_file.K, from_flag.K)
    diag = parse_params(lab.text.replace("integrator_weight = 0.1",
                                         "integrator_weight = 0.1\nq = [30, 13000, 1, 2]")
                        .encode(), source="d.toml")
    assert build_design(diag).design.weights.q == (30.0, 13000.0, 1.0, 2.0)


@pytest.mark.parametrize("q, message", [
    ("1,2,3", "got 3"),
    (",".join(["1"] * 15), "got 15"),
    ("1,0,0,4, 0,1,0,0, 0,0,1,0, 0,0,0,1", "must be symmetric: Q[0][3] = 4 but Q[3][0] = 0"),
    ("1,0,0,0, 0,1,2,0, 0,2,1,0, 0,0,0,1", "positive semidefinite: its smallest eigenvalue is -1"),
    ("1,2,x,4", "got 'x'"),
    ("1,-2,3,4", "got -2.0"),
])
def test_bad_q_is_refused_with_the_reason(lab, q, message):
    with pytest.raises(OptionError) as exc:
        build_design(lab, DesignOptions(q=q))
    assert message in str(exc.value) and str(exc.value).startswith("--q: ")


@pytest.mark.parametrize("value, message", [
    ("[[1, 2], [3, 4]]", "design.q: expected 4 comma-separated numbers"),
    ("[1, 2, 3, 4, 5]", "design.q: expected 4 comma-separated numbers"),
    ("[[1,0,0,1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "design.q: the 4x4 Q must be symmetric"),
])
def test_bad_design_q_names_the_key(capsys, tmp_path, lab, value, message):
    p = tmp_path / "bad.toml"
    p.write_text(lab.text.replace("integrator_weight = 0.1",
                                  f"integrator_weight = 0.1\nq = {value}"))
    assert main(["design", str(p)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_q_file(capsys, tmp_path):
    f = tmp_path / "q.txt"
    f.write_text("# Q row by row\n" + "\n".join(" ".join(str(v) for v in row) for row in FULL)
                 + "\n")
    assert main(["design", "--q-file", str(f), "--json"]) == 0
    by_file = json.loads(capsys.readouterr().out)
    assert main(["design", "--q", csv(FULL), "--json"]) == 0
    by_flag = json.loads(capsys.readouterr().out)
    assert by_file["K"] == by_flag["K"]
    assert main(["design", "--q-file", str(f), "--q", "1,2,3,4"]) == 2
    assert "give either --q or --q-file" in capsys.readouterr().err
    empty = tmp_path / "e.txt"
    empty.write_text("# nothing\n")
    assert main(["design", "--q-file", str(empty)]) == 2
    assert "--q-file" in capsys.readouterr().err
    # -o may not overwrite the weights it read
    assert main(["design", "--q-file", str(f), "-o", str(f)]) == 2
    capsys.readouterr()
    assert f.read_text().startswith("# Q row by row")
