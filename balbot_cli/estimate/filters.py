"""State estimation: complementary tilt filter, encoder kinematics, velocity filter, yaw PI.

This module is the single specification of the on-robot estimator: the simulator
runs :class:`Estimator` and the C99 exporter emits the same difference equations
with the same coefficients (plain float64 arithmetic, explicit state, no hidden
randomness).

Complementary filters (lab 4 handout, "Tilt angle estimation")
----------------------------------------------------------------
With :math:`T_c = 1/(2\\pi f_c)` the continuous pairs of order :math:`n` are

.. math::

    H_1(s) = \\frac{1}{T_c s + 1}, \\quad
    H_2(s) = \\frac{2 T_c s + 1}{(T_c s + 1)^2}, \\quad
    H_3(s) = \\frac{3 T_c^2 s^2 + 3 T_c s + 1}{(T_c s + 1)^3}, \\quad
    1 - H_n(s) = \\frac{(T_c s)^n}{(T_c s + 1)^n}.

The discrete pair is built *exactly complementary*: both filters share the
denominator and the low-pass numerator is ``den - hp_num``, so
:math:`H(z) + [1 - H(z)] = 1` is a polynomial identity and :math:`H(1) = 1`.
The high-pass is built in factored form

.. math::

    1 - H(z) = \\frac{g \\, (z - 1)^q \\, R(z)}{(z - p)^n}

because its number ``q`` of zeros at :math:`z = 1` decides bias/drift rejection
and must be structural, not the result of a rounding-sensitive deflation:

- backward-euler, :math:`s = (1 - z^{-1})/T_s`: :math:`p = T_c/(T_c+T_s)`,
  :math:`g = p^n`, :math:`R = 1`, :math:`q = n`;
- tustin, :math:`s = \\frac{2}{T_s}\\frac{z-1}{z+1}`: :math:`p = (2T_c-T_s)/(2T_c+T_s)`,
  :math:`g = (2T_c/(2T_c+T_s))^n`, :math:`R = 1`, :math:`q = n`;
- forward-euler, :math:`s = (z-1)/T_s`: :math:`p = 1 - T_s/T_c`, :math:`g = 1`,
  :math:`R = 1`, :math:`q = n`;
- zoh (exact zero-order hold of :math:`H(s)`): :math:`p = e^{-T_s/T_c}`, :math:`g = 1`,
  :math:`R(z)` of degree :math:`n - 1` (see :func:`_zoh_rest`), :math:`q = 1`.

Backward Euler, Tustin and forward Euler map :math:`s^n` to
:math:`(z-1)^n \\times` (something non-zero at :math:`z=1`) and keep all ``n``
zeros; the exact ZOH of :math:`1 - H(s)` keeps only the one zero that comes from
the hold factor :math:`(1 - z^{-1})`.  Forward Euler is stable only for
:math:`|1 - T_s/T_c| < 1`, i.e. :math:`T_s < 2 T_c` (:math:`f_c < f_s/\\pi`).

All polynomials are in descending powers of :math:`z`, numerator and denominator
of equal length ``n + 1``, ``den[0] == 1``; read as coefficients of
:math:`z^0, z^{-1}, \\dots, z^{-n}` they are the direct-form coefficients.

One sensor missing
------------------
A robot may have the gyroscope only or the accelerometer only
(:attr:`ComplementaryFilter.sensors`, from ``[imu]``).  The filter is then the complementary
pair with the missing input set to zero, nothing else changes:

- **gyro only** (no accelerometer, e.g. the LEGO NXTway-GS): the accelerometer tilt is the
  constant :attr:`EstimatorConfig.tilt_rest` (the controller's tilt set-point, the trim; 0 in
  the linear model), so :math:`\\hat\\vartheta = [1 - H(z)]\\hat\\vartheta_g` (plus that
  constant), the high-passed gyro integral.  For order 1 this is the leaky integrator
  :math:`T_c s/(T_c s + 1) \\cdot \\dot\\vartheta / s = \\dot\\vartheta/(s + \\omega_c)`,
  :math:`\\omega_c = 1/T_c`: the crossover becomes the leak frequency.  A constant gyro bias
  ``b`` leaves the bounded error ``bias_error.value * b`` (``b / omega_c`` for order 1),
  it does not drift; the price is that a constant tilt is not seen (it leaks away with the
  time constant :math:`T_c`) and the estimate of the true tilt is only right relative to
  the upright start (the firmware calibrates the gyro's offset at rest before arming).
- **accelerometer only**: the gyro rate is 0, so :math:`\\hat\\vartheta = H(z)
  \\hat\\vartheta_a`, the low-passed accelerometer tilt (every acceleration of the IMU
  in it, lagged by the low-pass).

In both cases :math:`\\dot{\\hat\\vartheta}` is the real derivative of :math:`\\hat\\vartheta`
(the velocity filter, as :math:`\\dot{\\hat\\gamma}` and as with both sensors), and the
readings of the missing sensor are never read.

``scipy`` is not used; the module imports only ``numpy`` and the standard library.

*Size.* Over 800 lines: the complementary filters (three orders, four discretizations), the
velocity filter and the runtime estimator the firmware mirrors, kept together because the
runtime estimator runs the designed filters' difference equations.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from decimal import Decimal, localcontext
from typing import Literal, NamedTuple, get_args

import numpy as np

from ..errors import InputError, OptionError

__all__ = ["Method", "METHODS", "DEFAULT_METHOD", "ContinuousPair", "continuous_pair",
           "SteadyStateError", "ComplementaryFilter", "design_complementary", "VelocityFilter",
           "velocity_filter", "EstimatorConfig", "Measurements", "StateEstimate", "Estimator",
           "YawPI", "YawController", "WheelVoltages", "split_voltages", "with_sensors"]

Method = Literal["backward-euler", "tustin", "zoh", "forward-euler"]
#: Accepted discretization methods, in the order they are listed to the user.
METHODS: tuple[Method, ...] = get_args(Method)
DEFAULT_METHOD: Method = "backward-euler"

_ORDERS = (1, 2, 3)
_INF = float("inf")
_NAN = float("nan")


# --------------------------------------------------------------------------- helpers
def _g(x: float) -> str:
    """Compact number for messages (``60.0`` -> ``60``)."""
    return format(float(x), "g")


def _finite_positive(value: object, what: str) -> float:
    """``value`` as a float if it is a finite real number > 0, else :class:`InputError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{what}: expected a finite number > 0, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise InputError(f"{what}: expected a finite number > 0, got {_g(v)}")
    return v


def _binomial_power(root: float, n: int) -> np.ndarray:
    """Coefficients of :math:`(z - root)^n`, descending powers, length ``n + 1``."""
    return np.array([math.comb(n, k) * (-root) ** k for k in range(n + 1)], dtype=float)


def _tuple(a: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) + 0.0 for v in np.asarray(a, dtype=float))


# --------------------------------------------------------------------------- continuous
@dataclass(frozen=True)
class ContinuousPair:
    """The continuous complementary pair of the handout, in descending powers of ``s``.

    Attributes
    ----------
    order : int
        Filter order ``n`` (1, 2 or 3).
    Tc : float
        Time constant [s].
    lp_num, hp_num, den : tuple of float, length n + 1
        :math:`H(s) = lp(s)/den(s)`, :math:`1 - H(s) = hp(s)/den(s)` with
        :math:`den(s) = (T_c s + 1)^n` and :math:`hp(s) = (T_c s)^n`.
    """

    order: int
    Tc: float
    lp_num: tuple[float, ...]
    hp_num: tuple[float, ...]
    den: tuple[float, ...]


def continuous_pair(order: int, Tc: float) -> ContinuousPair:
    """Continuous complementary pair :math:`H_n(s)`, :math:`1 - H_n(s)` of the handout.

    Parameters
    ----------
    order : {1, 2, 3}
        Filter order ``n``.
    Tc : float
        Time constant :math:`T_c = 1/(2\\pi f_c)` [s], > 0.

    Returns
    -------
    ContinuousPair
        ``den`` = :math:`(T_c s + 1)^n` (``den[k] = C(n, k) Tc^(n-k)``),
        ``hp_num`` = :math:`(T_c s)^n`, ``lp_num = den - hp_num``.
    """
    n = _check_order(order)
    tc = _finite_positive(Tc, "Tc")
    den = np.array([math.comb(n, k) * tc ** (n - k) for k in range(n + 1)])
    hp = np.zeros(n + 1)
    hp[0] = tc**n
    lp = den - hp
    lp[0] = 0.0  # exactly: (Tc s)^n cancels the leading term of (Tc s + 1)^n
    return ContinuousPair(order=n, Tc=tc, lp_num=_tuple(lp), hp_num=_tuple(hp), den=_tuple(den))


# --------------------------------------------------------------------------- discrete
@dataclass(frozen=True)
class SteadyStateError:
    """Asymptotic tilt error :math:`e[k] = \\hat\\vartheta[k] - \\vartheta` per unit input.

    For large ``k`` the error follows :math:`e[k] \\approx \\text{slope}\\, t_k +
    \\text{offset}` with :math:`t_k = k T_s`.

    Attributes
    ----------
    value : float
        :math:`\\lim_{k\\to\\infty} e[k]` [rad per unit input]; ``±inf`` when the
        error grows without bound (the sign of ``slope``), ``inf`` when the filter
        is unstable.
    slope : float
        Growth rate of the error [rad/s per unit input]; ``0.0`` when bounded,
        ``nan`` when the filter is unstable.
    offset : float
        Intercept of the asymptote [rad per unit input]; equals ``value`` when
        bounded, ``nan`` when the filter is unstable.
    """

    value: float
    slope: float
    offset: float

    @property
    def bounded(self) -> bool:
        """``True`` when the error tends to a finite limit."""
        return math.isfinite(self.value)


@dataclass(frozen=True)
class ComplementaryFilter:
    """A discrete, exactly complementary tilt filter pair (build with :func:`design_complementary`).

    The fused estimate (handout) and its realization in :class:`Estimator`:

    .. math::

        \\hat\\vartheta = H(z)\\,\\hat\\vartheta_a + [1 - H(z)]\\,\\hat\\vartheta_g
        = \\hat\\vartheta_a + D(z)\\,\\big(T_s y_g - (1 - z^{-1})\\hat\\vartheta_a\\big),
        \\qquad D(z) = \\frac{1 - H(z)}{1 - z^{-1}}
        = \\frac{\\text{hp\\_incr\\_num}(z)}{\\text{den}(z)}

    with the gyro integral :math:`\\hat\\vartheta_g[k] = \\hat\\vartheta_g[k-1] + T_s y_g[k]`,
    i.e. :math:`(1 - z^{-1})\\hat\\vartheta_g = T_s y_g`.

    Attributes
    ----------
    order : int
        ``n`` in 1..3.
    fc : float
        Crossover frequency [Hz].
    Tc : float
        Time constant :math:`1/(2\\pi f_c)` [s].
    Ts : float
        Sample period [s].
    method : str
        One of :data:`METHODS`.
    lp_num, lp_den : tuple of float, length n + 1
        Low-pass :math:`H(z)`, descending powers of ``z``, ``lp_den[0] == 1``.
    hp_num, hp_den : tuple of float, length n + 1
        High-pass :math:`1 - H(z)`; ``hp_den == lp_den`` and
        ``lp_num + hp_num == lp_den`` (to rounding).
    zeros_at_one : int
        Multiplicity ``q`` of the zero of :math:`1 - H(z)` at :math:`z = 1`
        (structural, from the factored form).
    stable : bool
        All poles strictly inside the unit circle.
    bias_error : SteadyStateError
        Tilt error per unit constant gyro bias :math:`b_g = 1` rad/s [rad].
    drift_error : SteadyStateError
        Tilt error per unit gyro drift :math:`d_g = 1` rad/s² (gyro error
        :math:`d_g t_k`, :math:`t_k = k T_s`, ``k = 0`` the first sample) [rad].
    warnings : tuple of str
        Properties of the continuous filter that this discretization loses.
    hp_incr_num : tuple of float, length n + 1
        Numerator of :math:`D(z) = [1 - H(z)]/(1 - z^{-1})` over ``lp_den``
        (dimensionless), :math:`g\\, z (z-1)^{q-1} R(z)`; ``hp_incr_num[-1] == 0``.
        The factor :math:`1 - z^{-1}` is cancelled analytically, not by deflation.
    pole : float
        The ``n``-fold real pole ``p`` of both filters.
    sensors : str
        The inputs the filter fuses (:data:`balbot_cli.robot.sensors.SENSOR_SETS`):
        ``"both"``, ``"gyro"`` (no accelerometer: the accelerometer input is 0) or
        ``"accel"`` (no gyroscope: the gyro input is 0); see the module docstring, "One
        sensor missing", and :func:`with_sensors`.
    """

    order: int
    fc: float
    Tc: float
    Ts: float
    method: Method
    lp_num: tuple[float, ...]
    lp_den: tuple[float, ...]
    hp_num: tuple[float, ...]
    hp_den: tuple[float, ...]
    zeros_at_one: int
    stable: bool
    bias_error: SteadyStateError
    drift_error: SteadyStateError
    warnings: tuple[str, ...]
    hp_incr_num: tuple[float, ...]
    pole: float
    sensors: str = "both"


def with_sensors(tilt: ComplementaryFilter, sensors: str) -> ComplementaryFilter:
    """``tilt`` fusing the inputs of ``sensors`` (``"both"``, ``"gyro"``, ``"accel"``): the
    same coefficients, the missing sensor's input set to zero where it runs
    (:class:`Estimator`, :func:`balbot_cli.design.loop.implemented_loop`)."""
    from ..robot.sensors import check_sensors

    check_sensors(sensors)
    if tilt.sensors == sensors:
        return tilt
    import dataclasses

    return dataclasses.replace(tilt, sensors=sensors)


@dataclass(frozen=True)
class _Factored:
    """``1 - H(z) = gain (z - 1)^q R(z) / (z - pole)^n`` plus exact values at ``z = 1``."""

    pole: float
    one_minus_pole: float  # 1 - pole, computed without cancellation
    gain: float
    q: int
    rest: tuple[float, ...]  # R(z), monic, descending powers, degree n - q
    rest_at_one: float  # R(1)
    drest_at_one: float  # R'(1)


def _zoh_rest(n: int, x: float) -> tuple[tuple[float, ...], float, float]:
    """``R(z)``, ``R(1)``, ``R'(1)`` of the exact ZOH high-pass, :math:`x = T_s/T_c`.

    The ZOH of :math:`1 - H(s)` is :math:`(1 - z^{-1})\\,\\mathcal{Z}\\{\\sigma(kT_s)\\}`
    with the sampled step response :math:`\\sigma(t) = \\mathcal{L}^{-1}\\{(T_c s)^n /
    (s (T_c s + 1)^n)\\}`; with :math:`a = 1/T_c`, :math:`q = e^{-a T_s}`:

    - n = 1: :math:`\\sigma = e^{-at}`, :math:`R = 1`
    - n = 2: :math:`\\sigma = e^{-at}(1 - at)`, :math:`R = z - q(1 + x)`
    - n = 3: :math:`\\sigma = e^{-at}(1 - 2at + a^2t^2/2)`,
      :math:`R = z^2 + q(x^2/2 - 2x - 2) z + q^2 (1 + 2x + x^2/2)`

    using :math:`\\mathcal{Z}\\{k q^k\\} = qz/(z-q)^2`,
    :math:`\\mathcal{Z}\\{k^2 q^k\\} = qz(z+q)/(z-q)^3`.  :math:`R(1) = O(x^{n})` is
    a difference of O(1) terms, so it is evaluated with 60 significant digits
    (``decimal``) and rounded once.
    """
    with localcontext() as ctx:
        ctx.prec = 60
        X = Decimal(x)  # exact binary value of x
        Q = (-X).exp()
        one = Decimal(1)
        if n == 1:
            coeffs = [one]
            r1, dr1 = one, Decimal(0)
        elif n == 2:
            coeffs = [one, -Q * (1 + X)]
            r1, dr1 = 1 - Q * (1 + X), one
        else:
            c1 = Q * (X * X / 2 - 2 * X - 2)
            c2 = Q * Q * (1 + 2 * X + X * X / 2)
            coeffs = [one, c1, c2]
            r1, dr1 = 1 + c1 + c2, 2 + c1
        return tuple(float(c) for c in coeffs), float(r1), float(dr1)


def _factor(n: int, Tc: float, Ts: float, method: Method) -> _Factored:
    """Factored high-pass of the discretized pair (see the module docstring)."""
    if method == "backward-euler":
        # s = (z - 1)/(Ts z):  Tc s/(Tc s + 1) = Tc (z - 1)/((Tc + Ts) z - Tc)
        pole = Tc / (Tc + Ts)
        return _Factored(pole, Ts / (Tc + Ts), pole**n, n, (1.0,), 1.0, 0.0)
    if method == "tustin":
        # s = (2/Ts)(z - 1)/(z + 1):  Tc s/(Tc s + 1) = 2Tc (z - 1)/((2Tc + Ts) z - (2Tc - Ts))
        pole = (2 * Tc - Ts) / (2 * Tc + Ts)
        gain = (2 * Tc / (2 * Tc + Ts)) ** n
        return _Factored(pole, 2 * Ts / (2 * Tc + Ts), gain, n, (1.0,), 1.0, 0.0)
    if method == "forward-euler":
        # s = (z - 1)/Ts:  Tc s/(Tc s + 1) = (z - 1)/(z - (1 - Ts/Tc))
        return _Factored(1.0 - Ts / Tc, Ts / Tc, 1.0, n, (1.0,), 1.0, 0.0)
    # zoh
    x = Ts / Tc
    rest, r1, dr1 = _zoh_rest(n, x)
    return _Factored(math.exp(-x), -math.expm1(-x), 1.0, 1, rest, r1, dr1)


def _steady_state(fac: _Factored, n: int, Ts: float, stable: bool, kind: int) -> SteadyStateError:
    """Closed-form asymptote of :math:`e = [1 - H(z)]\\,\\tilde\\Theta_g(z)`.

    ``kind = 2``: unit bias, :math:`\\tilde\\vartheta_g[k] = T_s (k + 1)`,
    :math:`\\tilde\\Theta_g = T_s z^2/(z-1)^2`.  ``kind = 3``: unit drift
    :math:`\\tilde y_g[k] = k T_s`, :math:`\\tilde\\vartheta_g[k] = T_s^2 k(k+1)/2`,
    :math:`\\tilde\\Theta_g = T_s^2 z^2/(z-1)^3`.  Hence

    .. math::

        E(z) = \\frac{\\Phi(z)}{(z-1)^m}, \\quad
        \\Phi(z) = \\frac{K g z^2 R(z)}{(z-p)^n}, \\quad m = \\text{kind} - q,
        \\quad K = T_s^{\\text{kind}-1}.

    ``m <= 0``: :math:`e \\to 0`.  ``m = 1`` (final value theorem):
    :math:`e \\to \\Phi(1)`.  ``m = 2`` (residue of :math:`E(z) z^{k-1}` at the
    double pole): :math:`e[k] \\approx \\Phi(1) k + \\Phi'(1) - \\Phi(1)`, i.e. slope
    :math:`\\Phi(1)/T_s` per second, offset :math:`\\Phi'(1) - \\Phi(1)`, where
    :math:`\\Phi'(1) = K g [(2R(1) + R'(1))(1-p) - n R(1)] / (1-p)^{n+1}`.
    """
    if not stable:
        return SteadyStateError(_INF, _NAN, _NAN)
    m = kind - fac.q
    if m <= 0:
        return SteadyStateError(0.0, 0.0, 0.0)
    K = Ts ** (kind - 1)
    w = fac.one_minus_pole
    phi1 = K * fac.gain * fac.rest_at_one / w**n
    if m == 1:
        return SteadyStateError(phi1, 0.0, phi1)
    dphi1 = K * fac.gain * ((2 * fac.rest_at_one + fac.drest_at_one) * w
                            - n * fac.rest_at_one) / w ** (n + 1)
    slope = phi1 / Ts
    return SteadyStateError(math.copysign(_INF, slope), slope, dphi1 - phi1)


def _check_order(order: object) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) \
            or int(order) not in _ORDERS:
        raise OptionError("--order", f"must be 1, 2 or 3 (got {order!r})")
    return int(order)


def _check_method(method: object) -> Method:
    if method not in METHODS:
        raise OptionError(
            "--method", f"unknown method {method!r}; accepted: {', '.join(METHODS)}")
    return method  # type: ignore[return-value]


def _check_freq(Ts: float, fc: float | None, Tc: float | None) -> tuple[float, float]:
    """Validate exactly one of ``fc``/``Tc`` against Nyquist; return ``(fc, Tc)``."""
    nyquist = 0.5 / Ts
    if fc is not None and Tc is not None:
        raise OptionError("--tc", "give exactly one of --fc and --tc (got both)")
    if fc is None and Tc is None:
        raise OptionError("--fc", "give exactly one of --fc and --tc (got neither)")
    if fc is not None:
        opt, value, unit = "--fc", fc, "Hz"
    else:
        opt, value, unit = "--tc", Tc, "s"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise OptionError(opt, f"must be a number in {unit} (got {value!r})")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise OptionError(opt, f"must be a finite number greater than 0 {unit} (got {_g(v)})")
    if fc is not None:
        if v >= nyquist:
            raise OptionError(
                "--fc", f"must be below the Nyquist frequency {_g(nyquist)} Hz (got {_g(v)})")
        return v, 1.0 / (2.0 * math.pi * v)
    f = 1.0 / (2.0 * math.pi * v)
    if f >= nyquist:
        raise OptionError(
            "--tc", f"must be greater than Ts/pi = {_g(Ts / math.pi)} s so that"
            f" fc = 1/(2 pi Tc) is below the Nyquist frequency {_g(nyquist)} Hz"
            f" (got {_g(v)} s, fc = {_g(f)} Hz)")
    return f, v


def _method_warnings(n: int, q: int, method: str, fac: _Factored, Ts: float, Tc: float,
                     fc: float, stable: bool, bias: SteadyStateError,
                     drift: SteadyStateError) -> tuple[str, ...]:
    """Properties of the continuous order-``n`` pair that the discrete pair loses."""
    out: list[str] = []
    if not stable:
        out.append(
            f"{method}: unstable: pole z = 1 - Ts/Tc = {fac.pole:.6g} (multiplicity {n}) is not"
            f" inside the unit circle; forward Euler needs Ts < 2 Tc, i.e. fc < fs/pi ="
            f" {_g(1.0 / (math.pi * Ts))} Hz (got fc = {_g(fc)} Hz)")
        return tuple(out)
    head = f"{method}: high-pass has only {q} zero{'s' if q != 1 else ''} at z = 1"
    if n >= 2 and q < 2:
        out.append(f"{head}: a constant gyro bias is not rejected"
                   f" (tilt error {bias.value:.3g} rad per rad/s of bias)")
    if n >= 3 and q == 2:
        out.append(f"{head}: a gyro drift is not rejected"
                   f" (tilt error {drift.value:.3g} rad per rad/s^2 of drift)")
    if n >= 2 and q < 2:
        kept = f"keeps it at Tc^2 = {Tc * Tc:.3g} rad" if n == 2 else "rejects it"
        out.append(f"{head}: a gyro drift makes the tilt error grow without bound"
                   f" ({drift.slope:.3g} rad/s per rad/s^2 of drift; the continuous"
                   f" order-{n} filter {kept})")
    return tuple(out)


def unstable_filter_message(tilt, ts: float) -> str:
    """Why an unstable tilt filter (``tilt.stable`` false) is refused for a controller."""
    return (f"the {tilt.method} tilt filter is unstable at Ts = {ts:g} s (pole"
            f" {tilt.pole:.6g}; forward Euler needs Ts < 2 Tc = {2 * tilt.Tc:.6g} s):"
            " use backward-euler, tustin or zoh, or a lower crossover")


def design_complementary(*, order: int, Ts: float, fc: float | None = None,
                         Tc: float | None = None,
                         method: Method = DEFAULT_METHOD) -> ComplementaryFilter:
    """Design the discrete complementary tilt filter pair of order 1, 2 or 3.

    Parameters
    ----------
    order : {1, 2, 3}
        Filter order ``n``.
    Ts : float
        Sample period [s], > 0.
    fc : float, optional
        Crossover frequency [Hz], ``0 < fc < 1/(2 Ts)``.  Exactly one of ``fc``
        and ``Tc``.
    Tc : float, optional
        Time constant [s], :math:`T_c = 1/(2\\pi f_c)`.
    method : {"backward-euler", "tustin", "zoh", "forward-euler"}
        Discretization of the continuous pair: :math:`s = (1 - z^{-1})/T_s`,
        :math:`s = \\frac{2}{T_s}\\frac{z-1}{z+1}`, exact zero-order hold of
        :math:`H(s)`, :math:`s = (z-1)/T_s`.

    Returns
    -------
    ComplementaryFilter
        Exactly complementary pair, its properties, closed-form bias and drift
        errors, and warnings for properties the method loses.

    Raises
    ------
    OptionError
        ``--order``, ``--fc``, ``--tc`` or ``--method`` outside what is accepted.
    InputError
        ``Ts`` not a finite number > 0.

    Examples
    --------
    >>> f = design_complementary(order=1, Ts=0.01, Tc=0.09)
    >>> [round(c, 6) for c in f.lp_num], [round(c, 6) for c in f.lp_den]
    ([0.1, 0.0], [1.0, -0.9])
    >>> round(f.bias_error.value, 12)  # = Tc for backward Euler, any Ts
    0.09
    """
    n = _check_order(order)
    meth = _check_method(method)
    ts = _finite_positive(Ts, "Ts")
    fc_, tc = _check_freq(ts, fc, Tc)

    fac = _factor(n, tc, ts, meth)
    q = fac.q
    den = _binomial_power(fac.pole, n)
    hp = fac.gain * np.convolve(_binomial_power(1.0, q), fac.rest)
    lp = den - hp  # H = 1 - HP: same denominator, so H + HP = 1 identically
    # D(z) = HP(z) / (1 - z^-1) = g z (z - 1)^(q-1) R(z) / (z - p)^n: the (1 - z^-1) of the
    # gyro integrator is cancelled analytically against one of the q >= 1 zeros of HP at
    # z = 1, so the realization has no free-running integrator (see Estimator).
    incr = np.append(fac.gain * np.convolve(_binomial_power(1.0, q - 1), fac.rest), 0.0)
    stable = abs(fac.pole) < 1.0
    bias = _steady_state(fac, n, ts, stable, kind=2)
    drift = _steady_state(fac, n, ts, stable, kind=3)
    warns = _method_warnings(n, q, meth, fac, ts, tc, fc_, stable, bias, drift)
    return ComplementaryFilter(
        order=n, fc=fc_, Tc=tc, Ts=ts, method=meth,
        lp_num=_tuple(lp), lp_den=_tuple(den), hp_num=_tuple(hp), hp_den=_tuple(den),
        zeros_at_one=q, stable=stable, bias_error=bias, drift_error=drift,
        warnings=warns, hp_incr_num=_tuple(incr), pole=float(fac.pole),
    )


# --------------------------------------------------------------------------- velocity
@dataclass(frozen=True)
class VelocityFilter:
    """The "real derivative" :math:`H_\\omega(z) = (1 - z^{-N})/(N T_s)`.

    Unpacks as ``num, den = velocity_filter(3, 0.01)``.

    Attributes
    ----------
    N : int
        Window length [samples], >= 1.
    Ts : float
        Sample period [s].
    num, den : tuple of float, length N + 1
        Descending powers of ``z``: ``num = [1, 0, ..., 0, -1]/(N Ts)`` [1/s],
        ``den = [1, 0, ..., 0]``.
    """

    N: int
    Ts: float
    num: tuple[float, ...]
    den: tuple[float, ...]

    def __iter__(self) -> Iterator[tuple[float, ...]]:
        return iter((self.num, self.den))


def _check_window(N: object) -> int:
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or int(N) < 1:
        raise OptionError("--velocity-window", f"must be an integer >= 1 (got {N!r})")
    return int(N)


def velocity_filter(N: int, Ts: float) -> VelocityFilter:
    """Real-derivative velocity filter :math:`(1 - z^{-N})/(N T_s)`.

    Parameters
    ----------
    N : int
        Window [samples], >= 1 (the handout uses 3).
    Ts : float
        Sample period [s].

    Returns
    -------
    VelocityFilter
        Its output for a ramp :math:`x[k] = c\\, k T_s` is exactly ``c`` from
        sample ``N`` on; the group delay is :math:`N T_s / 2`.
    """
    n = _check_window(N)
    ts = _finite_positive(Ts, "Ts")
    num = [0.0] * (n + 1)
    num[0] = 1.0 / (n * ts)
    num[-1] = -1.0 / (n * ts)
    den = [1.0] + [0.0] * n
    return VelocityFilter(N=n, Ts=ts, num=tuple(num), den=tuple(den))


# --------------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class EstimatorConfig:
    """Everything :class:`Estimator` needs.

    Attributes
    ----------
    Ts : float
        Sample period [s]; must equal ``filter.Ts``.
    filter : ComplementaryFilter
        Tilt filter pair.
    velocity_window : int
        ``N`` of the real derivative (>= 1).
    gear_ratio : float
        Gearbox ratio ``N`` (rotor angle / wheel angle relative to the body), > 0.
    counts_per_rev : float
        Encoder counts per MOTOR (rotor) revolution, after quadrature decoding, > 0.
    wheel_radius : float
        ``r`` [m], > 0.
    wheel_distance : float
        ``w`` [m], distance between the wheels, > 0.
    mounting : 3x3 tuple
        ``R_sb``, rows the sensor axes in body coordinates (a signed permutation that is a
        rotation); default: the sensor is aligned with {b}.
    tilt_rest : float
        The tilt [rad] a missing accelerometer is taken to read (``filter.sensors ==
        "gyro"``): the controller's tilt set-point, the trim (0 for a centred robot); the
        gyro-only estimate leaks toward it.  Not used with an accelerometer.
    """

    Ts: float
    filter: ComplementaryFilter
    velocity_window: int
    gear_ratio: float
    counts_per_rev: float
    wheel_radius: float
    wheel_distance: float
    mounting: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    tilt_rest: float = 0.0

    @property
    def sensors(self) -> str:
        """The sensors the estimator reads: ``filter.sensors``."""
        return self.filter.sensors

    @property
    def has_accel(self) -> bool:
        return self.filter.sensors != "gyro"

    @property
    def has_gyro(self) -> bool:
        return self.filter.sensors != "accel"

    def __post_init__(self) -> None:
        ts = _finite_positive(self.Ts, "Ts")
        if not isinstance(self.filter, ComplementaryFilter):
            raise InputError(
                f"filter: expected a ComplementaryFilter, got {type(self.filter).__name__}")
        if not math.isclose(self.filter.Ts, ts, rel_tol=1e-12, abs_tol=0.0):
            raise InputError(
                f"Ts: the filter was designed for Ts = {_g(self.filter.Ts)} s (got {_g(ts)} s)")
        _check_window(self.velocity_window)
        _finite_positive(self.gear_ratio, "gear_ratio")
        _finite_positive(self.counts_per_rev, "counts_per_rev")
        _finite_positive(self.wheel_radius, "wheel_radius")
        _finite_positive(self.wheel_distance, "wheel_distance")
        m = np.asarray(self.mounting, dtype=float)
        if m.shape != (3, 3) or not np.array_equal(np.abs(m).sum(axis=0), np.ones(3)) \
                or not np.array_equal(np.abs(m).sum(axis=1), np.ones(3)) \
                or round(float(np.linalg.det(m))) != 1:
            raise InputError(f"mounting: expected a signed axis permutation that is a rotation,"
                             f" got {self.mounting!r}")
        if not math.isfinite(float(self.tilt_rest)):
            raise InputError(f"tilt_rest: expected a finite tilt in rad, got {self.tilt_rest!r}")

    def body_axes(self) -> tuple[tuple[int, float], tuple[int, float], tuple[int, float]]:
        """For body x, y, z: ``(sensor axis index, sign)`` with ``v_b[j] = sign v_s[index]``."""
        out = []
        for j in range(3):
            i = next(i for i in range(3) if self.mounting[i][j] != 0.0)
            out.append((i, float(self.mounting[i][j])))
        return tuple(out)  # type: ignore[return-value]

    @property
    def velocity(self) -> VelocityFilter:
        """The real-derivative filter for ``velocity_window`` and ``Ts``."""
        return velocity_filter(self.velocity_window, self.Ts)


@dataclass(frozen=True, slots=True)
class Measurements:
    """One sample of the raw sensors, as the chips report them.

    Attributes
    ----------
    enc_left, enc_right : int
        Cumulative encoder counts of each rotor RELATIVE TO THE BODY
        (:math:`\\Delta\\vartheta_{rot}`), zero at the reference pose, positive for
        forward wheel rotation.
    acc : tuple of 3 floats
        Accelerometer specific force in the SENSOR's own axes x, y, z [m/s²]
        (a sensor aligned with {b}, upright at rest: ``(0, 0, +g)``).
    gyro : tuple of 3 floats
        Gyroscope angular rate in the sensor's own axes [rad/s] (aligned with {b},
        pitching forward: ``gyro[1] > 0``).

    The estimator maps both to body axes with the mounting ``R_sb`` of
    :class:`EstimatorConfig` (``v_b = R_sb^T v_s``).  The readings of a sensor the robot
    does not have (``EstimatorConfig.sensors``) are not read (they may be anything, NaN).
    """

    enc_left: int
    enc_right: int
    acc: tuple[float, float, float]
    gyro: tuple[float, float, float]

    @classmethod
    def aligned(cls, enc_left: int, enc_right: int, f_x: float, f_z: float,
                w_y: float) -> Measurements:
        """The readings of a sensor aligned with {b}: body specific force ``f_x, f_z``
        [m/s²] and pitch rate ``w_y`` [rad/s] (upright at rest: ``f_z = +g``)."""
        return cls(enc_left, enc_right, (f_x, 0.0, f_z), (0.0, w_y, 0.0))


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """The estimator's output at one sample (angles [rad], rates [rad/s]).

    Attributes
    ----------
    gamma, theta, gamma_dot, theta_dot : float
        The controller's state :math:`[\\gamma, \\vartheta, \\dot\\gamma, \\dot\\vartheta]`.
    psi : float
        Yaw :math:`(r/w)(\\vartheta_r - \\vartheta_l)`.
    theta_l, theta_r : float
        Wheel angles :math:`\\Delta\\vartheta_{rot}/N + \\hat\\vartheta`.
    theta_acc : float
        Raw accelerometer tilt :math:`\\text{atan2}(-f_x, f_z)` (body axes); without an
        accelerometer the constant ``EstimatorConfig.tilt_rest`` that stands for it.
    theta_gyro : float
        Diagnostic: the high-passed gyro estimate :math:`[1 - H(z)]\\hat\\vartheta_g`
        (bounded under a gyro bias).  The raw gyro integral is deliberately not
        kept (it grows without bound with a bias).  In exact arithmetic
        ``theta = H(z) theta_acc + theta_gyro``.
    """

    gamma: float
    theta: float
    gamma_dot: float
    theta_dot: float
    psi: float
    theta_l: float
    theta_r: float
    theta_acc: float
    theta_gyro: float

    @property
    def x(self) -> np.ndarray:
        """``[gamma, theta, gamma_dot, theta_dot]`` as a float array, shape (4,)."""
        return np.array([self.gamma, self.theta, self.gamma_dot, self.theta_dot])


def _df2t_step(b: tuple[float, ...], a: tuple[float, ...], s: list[float], u: float) -> float:
    """One step of a direct-form-II-transposed filter ``b(z)/a(z)``, ``a[0] == 1``.

    ``y = b0 u + s1``; ``s_i <- b_i u - a_i y + s_(i+1)`` (``s_(n+1) = 0``).
    """
    y = b[0] * u + s[0]
    n = len(s)
    for i in range(n - 1):
        s[i] = b[i + 1] * u - a[i + 1] * y + s[i + 1]
    s[n - 1] = b[n] * u - a[n] * y
    return y


class Estimator:
    """The runtime state estimator (the specification the C exporter copies).

    Per sample ``k``, with :math:`[1, a_1, \\dots, a_n]` = ``filter.lp_den`` and
    :math:`d_0..d_n` = ``filter.hp_incr_num`` (:math:`d_n = 0`):

    .. math::

        f^b &= R_{sb}^T f^s, \\quad \\omega^b = R_{sb}^T \\omega^s \\\\
        \\hat\\vartheta_a &= \\text{atan2}(-f^b_x, f^b_z) \\\\
        v &= T_s \\omega^b_y - (\\hat\\vartheta_a - \\hat\\vartheta_a^{prev}), \\quad
        \\hat\\vartheta_a^{prev} \\leftarrow \\hat\\vartheta_a \\\\
        c &= d_0 v + s_1, \\quad
        s_i \\leftarrow d_i v - a_i c + s_{i+1} \\; (i = 1..n, \\; s_{n+1} = 0) \\\\
        \\hat\\vartheta &= \\hat\\vartheta_a + c \\\\
        \\hat\\vartheta_{l,r} &= \\frac{2\\pi\\,\\text{counts}_{l,r}}{\\text{cpr}\\;N}
            + \\hat\\vartheta, \\quad
        \\hat\\gamma = \\frac{\\hat\\vartheta_r + \\hat\\vartheta_l}{2}, \\quad
        \\hat\\psi = \\frac{r}{w}(\\hat\\vartheta_r - \\hat\\vartheta_l) \\\\
        \\dot{\\hat\\gamma} &= \\frac{\\hat\\gamma[k] - \\hat\\gamma[k-N_w]}{N_w T_s}, \\quad
        \\dot{\\hat\\vartheta} = \\frac{\\hat\\vartheta[k] - \\hat\\vartheta[k-N_w]}{N_w T_s}

    Why this is the handout's filter: :math:`\\hat\\vartheta = \\hat\\vartheta_a +
    [1 - H(z)](\\hat\\vartheta_g - \\hat\\vartheta_a)` and
    :math:`1 - H(z) = D(z)(1 - z^{-1})`, while :math:`(1 - z^{-1})\\hat\\vartheta_g =
    T_s\\omega_y`, so :math:`c = D(z)\\,v`.  The gyro integral is never formed: a
    constant gyro bias ``b`` gives the constant input ``v = Ts b`` and bounded
    states (steady-state error :math:`D(1) T_s b`, zero when :math:`q \\ge 2`).  The
    low-frequency path is :math:`\\hat\\vartheta_a` itself, so :math:`H(1) = 1`
    holds exactly in floating point whatever the coefficient rounding: with the
    robot at rest (``v = 0``) the output is exactly the accelerometer angle.

    ``theta_gyro`` (diagnostic only, not needed for control) is the handout's
    high-passed gyro estimate :math:`[1 - H(z)]\\hat\\vartheta_g = D(z)\\,T_s\\omega_y`,
    computed by a second filter with the same coefficients and states ``s_diag``;
    it is bounded under a gyro bias.  The raw gyro integral is not kept.

    Start-up: :meth:`reset` sets :math:`\\hat\\vartheta_a^{prev} = \\vartheta_0` and
    zero filter states (the filter is then at rest at :math:`\\vartheta_0`).  The
    velocity history (ring buffers of the last ``N_w`` values of
    :math:`\\hat\\gamma` and :math:`\\hat\\vartheta`, oldest at ``hist_index``) is
    filled with the first sample, so both rates start at 0 and are exact
    differences from sample ``N_w`` on.

    One sensor missing (``config.sensors``, module docstring): without an accelerometer
    :math:`\\hat\\vartheta_a` is the constant ``config.tilt_rest`` (:meth:`accel_tilt`), so
    :math:`v = T_s\\omega_y` after the first sample and :math:`\\hat\\vartheta =
    \\text{tilt\\_rest} + D(z) T_s \\omega_y`, the gyro integral high-passed (leaking
    toward ``tilt_rest``); without a gyroscope :math:`\\omega_y = 0`, so
    :math:`\\hat\\vartheta = H(z)\\hat\\vartheta_a`.  The missing sensor's readings are not
    read.

    State (public, the C struct): ``theta_acc_prev``, ``s_tilt`` and ``s_diag``
    (``n`` floats each), ``gamma_hist``, ``theta_hist`` (``N_w`` floats each),
    ``hist_index``, ``started``.
    """

    def __init__(self, config: EstimatorConfig):
        if not isinstance(config, EstimatorConfig):
            raise InputError(f"config: expected an EstimatorConfig, got {type(config).__name__}")
        self.config = config
        f = config.filter
        self._n = f.order
        self._Ts = float(config.Ts)
        self._a = f.lp_den
        self._d = f.hp_incr_num
        self._Nw = int(config.velocity_window)
        self._inv_NwTs = 1.0 / (self._Nw * self._Ts)
        self._rad_per_count = 2.0 * math.pi / float(config.counts_per_rev)
        self._gear = float(config.gear_ratio)
        self._r_over_w = float(config.wheel_radius) / float(config.wheel_distance)
        (self._ix, self._sx), _, (self._iz, self._sz) = config.body_axes()
        self._igy, self._sgy = config.body_axes()[1]
        self._accel = config.has_accel
        self._gyro = config.has_gyro
        self._rest = float(config.tilt_rest)
        self.theta_acc_prev = 0.0
        self.s_tilt: list[float] = [0.0] * self._n
        self.s_diag: list[float] = [0.0] * self._n
        self.gamma_hist: list[float] = [0.0] * self._Nw
        self.theta_hist: list[float] = [0.0] * self._Nw
        self.hist_index = 0
        self.started = False
        self.reset()

    def reset(self, theta0: float = 0.0) -> None:
        """Restart at rest with tilt ``theta0`` [rad] and empty velocity history."""
        self.theta_acc_prev = float(theta0)
        for i in range(self._n):
            self.s_tilt[i] = 0.0
            self.s_diag[i] = 0.0
        for i in range(self._Nw):
            self.gamma_hist[i] = 0.0
            self.theta_hist[i] = 0.0
        self.hist_index = 0
        self.started = False

    def accel_tilt(self, meas: Measurements) -> float:
        """The accelerometer tilt ``atan2(-f_x, f_z)`` of body-axis specific force [rad];
        without an accelerometer ``config.tilt_rest`` (the readings are not read)."""
        if not self._accel:
            return self._rest
        fx = self._sx * float(meas.acc[self._ix])
        fz = self._sz * float(meas.acc[self._iz])
        return math.atan2(-fx, fz)

    def step(self, meas: Measurements) -> StateEstimate:
        """Process one sample and return the state estimate."""
        theta_a = self.accel_tilt(meas)
        # rad per sample; 0 without a gyroscope (its readings are not read)
        gyro_incr = self._Ts * (self._sgy * float(meas.gyro[self._igy])) if self._gyro else 0.0
        v = gyro_incr - (theta_a - self.theta_acc_prev)
        self.theta_acc_prev = theta_a
        theta = theta_a + _df2t_step(self._d, self._a, self.s_tilt, v)
        theta_gyro = _df2t_step(self._d, self._a, self.s_diag, gyro_incr)

        theta_l = meas.enc_left * self._rad_per_count / self._gear + theta
        theta_r = meas.enc_right * self._rad_per_count / self._gear + theta
        gamma = 0.5 * (theta_r + theta_l)
        psi = self._r_over_w * (theta_r - theta_l)

        if not self.started:
            for i in range(self._Nw):
                self.gamma_hist[i] = gamma
                self.theta_hist[i] = theta
            self.started = True
        j = self.hist_index  # oldest entry: the value N_w samples ago
        gamma_dot = (gamma - self.gamma_hist[j]) * self._inv_NwTs
        theta_dot = (theta - self.theta_hist[j]) * self._inv_NwTs
        self.gamma_hist[j] = gamma
        self.theta_hist[j] = theta
        self.hist_index = (j + 1) % self._Nw

        return StateEstimate(gamma=gamma, theta=theta, gamma_dot=gamma_dot,
                             theta_dot=theta_dot, psi=psi, theta_l=theta_l, theta_r=theta_r,
                             theta_acc=theta_a, theta_gyro=theta_gyro)


# --------------------------------------------------------------------------- yaw
@dataclass(frozen=True)
class YawPI:
    """Yaw PI gains.

    Attributes
    ----------
    kp : float
        Proportional gain [V/rad], finite, >= 0.
    ki : float
        Integral gain [V/(rad s)], finite, >= 0.
    Ts : float
        Sample period [s], > 0.
    """

    kp: float
    ki: float
    Ts: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(float(v)) or float(v) < 0.0:
                raise InputError(f"yaw.{name}: expected a finite number >= 0, got {v!r}")
        _finite_positive(self.Ts, "Ts")


class YawController:
    """Discrete yaw PI, forward-Euler integrator (no algebraic loop).

    .. math::

        e[k] = \\psi_{ref}[k] - \\hat\\psi[k], \\quad
        u_\\Delta[k] = k_p e[k] + k_i x[k], \\quad
        x[k+1] = x[k] + T_s e[k]

    Sign: with :math:`u_l = u_\\Sigma - u_\\Delta`, :math:`u_r = u_\\Sigma + u_\\Delta`
    and :math:`\\psi = (r/w)(\\vartheta_r - \\vartheta_l)`, a positive
    :math:`u_\\Delta` turns the robot toward :math:`+\\psi`, so a positive error
    :math:`\\psi_{ref} > \\hat\\psi` gives a positive :math:`u_\\Delta`.  No
    saturation or anti-windup (the voltage limit is applied downstream).
    """

    def __init__(self, gains: YawPI):
        if not isinstance(gains, YawPI):
            raise InputError(f"gains: expected a YawPI, got {type(gains).__name__}")
        self.gains = gains
        self.x_yaw = 0.0

    def reset(self, x0: float = 0.0) -> None:
        """Set the integrator state :math:`x` [rad s]."""
        self.x_yaw = float(x0)

    def step(self, psi_hat: float, psi_ref: float = 0.0) -> float:
        """Return :math:`u_\\Delta` [V] for the yaw estimate and reference [rad]."""
        e = float(psi_ref) - float(psi_hat)
        u = self.gains.kp * e + self.gains.ki * self.x_yaw
        self.x_yaw += self.gains.Ts * e
        return u


class WheelVoltages(NamedTuple):
    """Left and right motor voltages [V]."""

    u_l: float
    u_r: float


def split_voltages(u_sum: float, u_delta: float) -> WheelVoltages:
    """:math:`u_l = u_\\Sigma - u_\\Delta`, :math:`u_r = u_\\Sigma + u_\\Delta` [V]."""
    return WheelVoltages(float(u_sum) - float(u_delta), float(u_sum) + float(u_delta))


# --------------------------------------------------------------------------- output
def _finite_or_none(x: float) -> float | None:
    return float(x) + 0.0 if math.isfinite(x) else None


def _num(x: float, fmt: str = ".10g") -> str:
    if x == 0.0:
        x = 0.0  # -0.0 prints as 0
    return format(float(x), fmt)


