"""The saved design file (``balbot design -o``): its format, and reading it back checked.

:func:`design_to_dict` is the design's JSON form (also what ``design --json`` prints);
:func:`load_design_file` recomputes the design from the saved inputs and refuses a file
whose other fields differ (edited, or made from other parameters); :func:`resolve_design`
and :func:`resolve_controller` take a saved design or make a new one."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DesignError, OptionError
from ..estimate.stage import FilterOptions, FilterResult, build_filter
from ..robot.model import build_model

# the design file's kind, its embedded-robot marker and the reading of its JSON live with the
# parameter files: a command finds the file a design names without importing numerics
from ..robot.paramfile import (  # noqa: F401 - re-exported
    DESIGN_FILE_KIND,
    EMBEDDED_PARAMS,
    design_params_file,
    read_design_json,
)
from ..robot.params import ParamsFile
from .discretize import MAX_TS
from .lqr import (
    _LAW_INTEGRAL,
    _LAW_NOMINAL,
    STATE_ORDER,
    Design,
    Margins,
    _f,
    _json_float,
    _rows,
)
from .stages import DesignOptions, DesignResult, build_design


def margins_to_dict(mg: Margins) -> dict:
    """JSON-ready margins (``null`` for infinite values)."""
    return {
        "gain_min": _json_float(mg.gain_min),
        "gain_max": _json_float(mg.gain_max),
        "phase_deg": _json_float(mg.phase_deg),
        "phase_crossover_hz": _json_float(mg.phase_crossover_hz),
        "disk": {
            "alpha": _json_float(mg.disk_alpha),
            "gain_min": _json_float(mg.disk_gain_min),
            "gain_max": _json_float(mg.disk_gain_max),
            "phase_deg": _json_float(mg.disk_phase_deg),
        },
    }


def design_to_dict(design: Design) -> dict:
    """A JSON-ready dictionary of a design (plain lists, floats and ``None``).

    Keys: ``Ts``, ``Phi`` (4x4), ``Gamma`` (4x1 nested list), ``H`` (list of 4),
    ``K`` (list of 4), ``Ki`` (number or null), ``Nx`` (list of 4), ``Nu``,
    ``poles`` (list of ``[re, im]``), ``pole_info`` (list of dicts ``z_re``,
    ``z_im``, ``wn``, ``zeta``, ``tau``), ``margins`` (``gain_min``,
    ``gain_max``, ``phase_deg``, ``disk``: ``alpha``, ``gain_min``,
    ``gain_max``, ``phase_deg``), ``weights`` (``q``, ``qi``, ``r``),
    ``dare_residual``, ``integral``, ``state_order``, ``control_law``; ``cost``
    (``"continuous"``) only for a design of continuous-time weights.

    Infinite values (``inf`` is not valid JSON), e.g. an unbounded
    ``gain_max`` or no unit-gain crossing, are encoded as ``null``.
    The augmented matrices are not included: they follow from ``Phi``,
    ``Gamma`` and ``H``.
    """
    mg = design.margins
    return {
        "Ts": _f(design.Ts),
        "Phi": _rows(design.Phi),
        "Gamma": _rows(design.Gamma),
        "H": _rows(design.H),
        "K": _rows(design.K),
        "Ki": None if design.Ki is None else _f(design.Ki),
        "Nx": _rows(design.Nx),
        "Nu": _f(design.Nu),
        "poles": [[_f(p.real), _f(p.imag)] for p in design.poles],
        "pole_info": [
            {
                "z_re": _f(p.z.real),
                "z_im": _f(p.z.imag),
                "wn": _json_float(p.wn),
                "zeta": _json_float(p.zeta),
                "tau": _json_float(p.tau),
            }
            for p in design.pole_info
        ],
        "margins": margins_to_dict(mg),
        "weights": {
            "q": [_f(v) for v in design.weights.q],
            "qi": None if design.weights.qi is None else _f(design.weights.qi),
            "r": _f(design.weights.r),
        },
        "dare_residual": _f(design.dare_residual),
        "integral": bool(design.integral),
        "state_order": list(STATE_ORDER),
        "control_law": _LAW_INTEGRAL if design.integral else _LAW_NOMINAL,
        # what the weights weigh, only when not the default sum over samples (a discrete
        # design's file is as before)
        **({"cost": design.cost} if design.cost != "discrete" else {}),
    }


def resolve_design(params: ParamsFile, opts: DesignOptions = DesignOptions(),  # noqa: B008 (frozen)
                   design_file: Path | None = None) -> DesignResult:
    """A saved design (``--design FILE``, hash-checked) or a new one from ``opts``.

    Raises
    ------
    OptionError
        When a design file is combined with design options: the saved design fixes the
        weights, Ts and integral action, so the options would be silently ignored.
    """
    if design_file is None:
        return build_design(params, opts)
    given = opts.given()
    if given:
        raise OptionError("--design", f"cannot be combined with {', '.join(given)} (the saved"
                          " design fixes the weights, Ts and integral action)")
    return load_design_file(Path(design_file), params)


def resolve_controller(params: ParamsFile, design_opts: DesignOptions | None = None,
                       design_file: Path | None = None,
                       filter_opts: FilterOptions | None = None
                       ) -> tuple[DesignResult, FilterResult]:
    """The design (:func:`resolve_design`: a saved one or a new one) and its estimator at the
    design's ``Ts`` (:func:`build_filter`): what every command that runs a controller needs."""
    dr = resolve_design(params, design_opts or DesignOptions(), design_file)
    return dr, build_filter(params, filter_opts or FilterOptions(), ts=dr.design.Ts)




#: Relative and absolute tolerance between a saved number and its recomputed value.
DESIGN_FILE_RTOL, DESIGN_FILE_ATOL = 1e-6, 1e-9


def params_digest(params: ParamsFile) -> str:
    """SHA-256 of the *validated* parameters in canonical JSON (every key, defaults filled,
    sorted, SI numbers): a comment, a blank line, a reordered table or ``"68 mm"`` written as
    ``0.068`` leaves it unchanged; any change of a value changes it."""
    import hashlib

    canonical = json.dumps(params.robot.model_dump(mode="json", by_alias=True),
                           sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def design_file_dict(result: DesignResult, params_file: str | None = None) -> dict:
    """What ``balbot design -o FILE`` saves: the design, the parameter file it was made from
    (``params_file``: its path relative to the design file's folder, or
    :data:`EMBEDDED_PARAMS`; commands given ``--design`` alone read it), the digest of its
    validated parameters (:func:`params_digest`) and, for reference, the SHA-256 of its bytes."""
    params = result.model.params
    return {
        "kind": DESIGN_FILE_KIND,
        "tool": f"balbot {__version__}",
        "robot": params.robot.name,
        "params_file": EMBEDDED_PARAMS if params_file is None else params_file,
        "params_digest": params_digest(params),
        "params_sha256": params.sha256,
        "design": design_to_dict(result.design),
    }


def load_design_file(path: Path, params: ParamsFile) -> DesignResult:
    """Read a saved design; refuse it when it was made from other parameters or edited.

    Only the design's inputs are taken from the file (``Ts``, ``weights``,
    ``integral``): the design is recomputed from them and this model, and every other
    saved field (``Phi`` ... ``poles``, ``pole_info``, ``margins``, ``dare_residual``) must
    equal its recomputed value within :data:`DESIGN_FILE_RTOL`/:data:`DESIGN_FILE_ATOL`.
    The returned design is the recomputed one: nothing shown or exported is read unchecked.

    Raises
    ------
    OptionError
        ``--design: ...`` for a missing, unreadable, oversized, too deeply nested or
        foreign file, a hash mismatch, or a field (named) that does not match.
    """
    from .lqr import design_lqr, make_weights

    label = str(path)

    def fail(why: str) -> OptionError:
        return OptionError("--design", f"{label}: {why}")

    def refuse(why: str) -> OptionError:
        return fail(f"{why}; the file was edited or is corrupt (redo `balbot design -o`)")

    data = read_design_json(path)
    digest = data.get("params_digest")
    same = (digest == params_digest(params)) if "params_digest" in data \
        else data.get("params_sha256") == params.sha256   # saved before the digest
    if not same:
        saved = str(digest if "params_digest" in data else data.get("params_sha256"))
        raise OptionError(
            "--design", f"{label} was designed for other parameters (digest {saved[:12]}...)"
            f" than {params.source} (digest {params_digest(params)[:12]}...; only the values"
            " count, not comments or layout); redo `balbot design -o` with these parameters")
    extra = sorted(set(data) - {"kind", "tool", "robot", "params_file", "params_digest",
                                "params_sha256", "design"})
    if extra:
        raise refuse(f"unknown field {extra[0]!r}")
    if not isinstance(data.get("tool"), str):
        raise fail("incomplete design file (no 'tool')")
    if data.get("robot") != params.robot.name:
        raise refuse(f"robot = {_short(data.get('robot'))} is not this parameter file's"
                     f" robot name {params.robot.name!r}")
    d = data.get("design")
    if not isinstance(d, dict):
        raise fail("incomplete design file (no 'design' object)")
    for key in ("Ts", "weights", "integral"):
        if key not in d:
            raise fail(f"incomplete design file (no design.{key})")
    ts, integral, w = d["Ts"], d["integral"], d["weights"]
    cost = d.get("cost", "discrete")
    if cost not in ("discrete", "continuous"):
        raise refuse(f"design.cost = {_short(cost)} is not \"discrete\" or \"continuous\"")
    if isinstance(ts, bool) or not isinstance(ts, int | float) or not (
            math.isfinite(ts) and 0 < ts <= MAX_TS):
        raise refuse(f"design.Ts = {_short(ts)} is not a sample time 0 < Ts <= {MAX_TS:g} s")
    if not isinstance(integral, bool):
        raise refuse(f"design.integral = {_short(integral)} is not true or false")
    if not isinstance(w, dict) or set(w) != {"q", "qi", "r"}:
        raise refuse("design.weights is not an object with q, qi and r")
    for key in ("q", "r"):
        if w[key] is None:
            raise refuse(f"design.weights.{key} is null")
    if (w["qi"] is None) == integral:
        raise refuse("design.weights.qi does not match design.integral (a number exactly"
                     " with integral action)")
    try:
        weights = make_weights(q=w["q"], qi=w["qi"], r=w["r"],
                               defaults=_NO_DEFAULTS, integral=integral)
    except OptionError as exc:
        raise refuse(f"design.weights.{exc.option.lstrip('-')}: {str(exc).split(': ', 1)[1]}"
                     ) from None
    model = build_model(params)
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            design = design_lqr(model.linear.A, model.linear.B, Ts=float(ts),
                                weights=weights, integral=integral, cost=cost)
    except DesignError as exc:
        raise refuse(f"its weights give no stabilizing design ({exc})") from None
    mismatch = _first_mismatch(d, design_to_dict(design), "design")
    if mismatch is not None:
        raise (fail if mismatch.startswith("incomplete") else refuse)(mismatch)
    return DesignResult(model=model, design=design)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _first_mismatch(saved: object, expected: object, where: str) -> str | None:
    """The first field of ``saved`` that differs from ``expected`` (dotted path), or None."""
    if isinstance(expected, dict):
        if not isinstance(saved, dict):
            return f"{where} is not an object"
        for key in saved:
            if key not in expected:
                return f"unknown field {where}.{key}"
        for key, value in expected.items():
            if key not in saved:
                return f"incomplete design file (no {where}.{key})"
            found = _first_mismatch(saved[key], value, f"{where}.{key}")
            if found is not None:
                return found
        return None
    if isinstance(expected, list):
        if not isinstance(saved, list) or len(saved) != len(expected):
            return (f"{where} is not a list of {len(expected)}"
                    f" (got {_short(saved)})")
        for i, (s, e) in enumerate(zip(saved, expected, strict=True)):
            found = _first_mismatch(s, e, f"{where}[{i}]")
            if found is not None:
                return found
        return None
    if isinstance(expected, bool) or expected is None or isinstance(expected, str):
        if type(saved) is not type(expected) or saved != expected:
            return f"{where} = {_short(saved)} does not match the recomputed {_short(expected)}"
        return None
    # a number
    if isinstance(saved, bool) or not isinstance(saved, int | float) or not (
            abs(saved - expected) <= DESIGN_FILE_ATOL + DESIGN_FILE_RTOL * abs(expected)):
        return (f"{where} = {_short(saved)} does not match the value recomputed from the model,"
                f" Ts and weights ({expected:.9g})")
    return None


class _NoDefaults:
    q = (0.0, 0.0, 0.0, 0.0)
    qi = 0.0
    r = 1.0


_NO_DEFAULTS = _NoDefaults()  # every weight comes from the file (make_weights needs defaults)
