"""K_v from every step of a log (5.25): segmentation, steady windows, K_v per step and per direction.

A step log holds the valve at a rest voltage (5 V, closed) and leaves it for a while at
another constant voltage, then comes back (fig. 5.6, repeated). :func:`segment_steps` finds
every such hold (a change of level without the rest between starts a new step);
:func:`steady_window` finds where inside a hold the piston moves at a steady velocity;
:func:`fit_steps` turns the steady velocities into K_v.

Steady velocity. A hold's samples (at least :data:`MIN_STEADY` s of them, within
:data:`STOP_MARGIN` of neither end stop) are fitted by a line from a start time that moves
forward in 50 ms steps from the valve switching; the first start from which a parabola through
the rest of the hold has the same slope over its three thirds (spread under
:data:`STEADY_CHANGE`, 1 %, of the velocity plus two standard errors) is the steady window (pneumatic chambers settle slowly: a slow
pressure mode can keep the velocity drifting for a second after the first overshoot). A hold whose
piston moved less than :data:`MIN_TRAVEL` encoder steps did not move (the valve sat inside its
dead band); a hold with no agreeing window never reached steady state. Both are named in the
report's warnings and skipped.

Steady velocity a step is heading to. A window that passes that test can still be short of
steady: a slow mode (the chambers' common-mode pressure) may leave the velocity creeping for
seconds, longer than a short hold. :func:`approach_fit` therefore fits each direction's steady
steps jointly, from the switch to the end of the window, as one linear response (a fast
second-order mode and a slow first-order one, :func:`unit_response`) shared by the steps,
scaled by each step's steady velocity, plus each step's start position and the slow mode's
velocity carried over from the steps before. Every step reports both velocities (``velocity``,
the window mean, and ``velocity_inf``, with standard errors). K_v is read from the steady
velocities only where that model holds: its residual within :data:`RESPONSE_RMS` of the
encoder's quantisation and the steady velocities fixed to :data:`STEADY_SE`; otherwise from the
window means, with a warning saying which test failed (a nonlinear rig whose slow time constant
changes with position and speed fails the first). ``extra["approach"]`` has each direction's
shape, its standard errors, the residual and which velocities were used.

From velocities to K_v. K_v of (5.25) is velocity per volt of *control input*, the input after
the friction function, so each step's valve voltage is turned into ``u = u_valve - 5 - V_hi``
(extending) or ``u_valve - 5 + V_low`` (retracting). The offsets are given (from ramps), or else
read off the steps themselves by the definition of section 5.2.2: the valve opening whose
steady velocity is 2.5 cm/s, found on a straight line through the (opening, velocity) pairs of
the slowest moving steps of each direction (when the slowest is faster than
:data:`EXTRAPOLATION_LIMIT` times 2.5 cm/s that is an extrapolation over the valve's rounded
edge, and the fit says it is not identified). K_v per step is then ``v / u``; per direction the
report gives the K_v-against-opening line (K_v(u) = a + b u, a least-squares fit of the per-step
values) evaluated at u = 0.5 V (the thesis's step, ``Kv_ext``/``Kv_ret``), and the pooled mean
and standard deviation (spread) of the steps; with fewer than three steps or 0.1 V of
openings in a direction, ``Kv_ext``/``Kv_ret`` is their mean, with the larger of the spread
and the steps' own standard errors over sqrt(n). ``Kv`` is the mean of the two directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from msplab.identification.fitting import FitReport, fit_percent, residual_stats
from msplab.identification.logs import Log, LogError
from msplab.twin import ENCODER_STEP

OFFSET_VELOCITY = 0.025
"""Mean velocity that defines a valve offset (section 5.2.2: about 2.5 cm/s), m/s."""
VALVE_REST = 5.0
"""Closed valve, V."""
LEVEL_TOLERANCE = 1e-3
"""Valve voltages closer than this are one level, V (DAC resolution is 0.15 mV)."""
MIN_HOLD = 0.2
"""Shortest hold read as a step, s."""
MIN_STEADY = 0.3
"""Shortest steady window, s."""
MIN_TRAVEL = 8
"""Encoder steps a hold must travel to count as moving."""
STEADY_CHANGE = 0.01
"""Largest spread of the slopes of a steady window's thirds, as a fraction of the velocity
(beyond two standard errors)."""
STOP_MARGIN = 0.03
"""Fraction of the stroke next to each end stop excluded from the steady windows."""
U_STEP = 0.5
"""Control input at which K_v is quoted (the thesis's step), V."""
EXTRAPOLATION_LIMIT = 2.0
"""Offsets read off steps whose slowest speed exceeds this many times 2.5 cm/s are extrapolations
(the opening's edge is rounded): the step fit is then reported as not identified."""
MIN_U = 0.15
"""Steps with a smaller control input are left out of the K_v-against-opening line, V."""
TAU_RANGE = (0.02, 30.0)
"""Bounds of the slow approach's time constant, s."""
STEADY_SE = 0.02
"""Largest relative standard error of the steady velocities of :func:`approach_fit` (median over a
direction's steps) for K_v to be read from them."""
RESPONSE_RMS = 2.0
"""Largest root-mean-square residual of :func:`approach_fit`, in units of the encoder's
quantisation (step / sqrt(12)), for its steady velocities to be used: beyond it the steps do
not follow one linear response and its extrapolation is not evidence."""


@dataclass
class Step:
    """One hold of the valve away from rest.

    Attributes
    ----------
    start, stop : int
        Sample slice of the hold.
    u_valve : float
        Valve voltage held, V.
    t0 : float
        Time of the switch, s.
    dt : float
        The log's sample period (median step of its times), s.
    velocity, velocity_std : float
        Steady velocity and its standard error, m/s (NaN when not steady).
    window : tuple of int
        Sample slice of the steady window.
    status : str
        ``"steady"``, ``"not moving"``, ``"not steady"`` or ``"too short"``.
    fit : float
        Fit percent of the line over the steady window.
    residuals : ndarray or None
        Residuals of that line, m.
    velocity_inf, velocity_inf_std : float
        Steady velocity the step is heading to and its standard error, m/s, from
        :func:`approach_fit` (NaN when not fitted).
    u, Kv : float
        Control input (V) and K_v (m/(V s)), set by :func:`fit_steps`.
    """

    start: int
    stop: int
    u_valve: float
    t0: float
    dt: float
    velocity: float = float("nan")
    velocity_std: float = float("nan")
    window: tuple[int, int] = (0, 0)
    status: str = ""
    fit: float = float("nan")
    residuals: np.ndarray | None = None
    velocity_inf: float = float("nan")
    velocity_inf_std: float = float("nan")
    u: float = float("nan")
    Kv: float = float("nan")

    @property
    def direction(self) -> str:
        """``"ext"`` (valve above rest) or ``"ret"``."""
        return "ext" if self.u_valve > VALVE_REST else "ret"

    def to_dict(self) -> dict:
        """JSON form (NaN as None)."""
        def f(v):
            return None if not np.isfinite(v) else float(v)
        return {
            "t0_s": float(self.t0), "duration_s": (self.stop - self.start) * self.dt, "u_valve_V": float(self.u_valve),
            "status": self.status, "velocity": f(self.velocity), "velocity_std": f(self.velocity_std),
            "velocity_inf": f(self.velocity_inf), "velocity_inf_std": f(self.velocity_inf_std),
            "steady_from_s": f((self.window[0] - self.start) * self.dt) if self.status == "steady" else None,
            "u": f(self.u), "Kv": f(self.Kv),
        }


def segment_steps(log: Log, rest: float = VALVE_REST) -> list[Step]:
    """Every hold of one constant valve voltage other than ``rest`` (V) in a one-cylinder log.

    Raises
    ------
    LogError
        When the log cannot be read as steps: the valve never rests at ``rest``, or no hold of
        one voltage lasts :data:`MIN_HOLD` s (a random input changes level every few samples).
    """
    u = log.u_valve[:, 0]
    dt = float(np.median(np.diff(log.t)))
    at_rest = np.abs(u - rest) <= LEVEL_TOLERANCE
    if at_rest.mean() < 0.05:
        raise LogError(
            f"{log.source}: not a step log: the valve rests at {rest:g} V in {100 * at_rest.mean():.1f} % of "
            f"the samples (a step log returns to rest between steps; need at least 5 %)"
        )
    change = np.flatnonzero(np.abs(np.diff(u)) > LEVEL_TOLERANCE) + 1
    bounds = np.concatenate([[0], change, [len(u)]])
    steps = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if np.abs(u[a] - rest) <= LEVEL_TOLERANCE:
            continue
        steps.append(Step(int(a), int(b), float(u[a]), float(log.t[a]), dt))
    long_enough = [s for s in steps if (s.stop - s.start) * dt >= MIN_HOLD]
    if not long_enough:
        longest = max(((s.stop - s.start) * dt for s in steps), default=0.0)
        raise LogError(
            f"{log.source}: not a step log: {len(steps)} valve holds away from {rest:g} V, the longest "
            f"{longest:.2f} s (a step must hold one voltage for at least {MIN_HOLD} s)"
        )
    for s in steps:
        if (s.stop - s.start) * dt < MIN_HOLD:
            s.status = "too short"
    return steps


def _line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(slope, slope standard error, residuals) of a least-squares line."""
    coef, cov = np.polyfit(t, y, 1, cov="unscaled")
    resid = y - np.polyval(coef, t)
    s2 = max(float(np.dot(resid, resid)) / max(len(t) - 2, 1), ENCODER_STEP**2 / 12.0)
    return float(coef[0]), float(np.sqrt(s2 * cov[0, 0])), resid


def steady_window(t: np.ndarray, y: np.ndarray, stroke: float) -> tuple[int, float, float, np.ndarray] | str:
    """Steady part of one hold: (first sample, velocity m/s, its standard error m/s, residuals m).

    ``t`` (s) and ``y`` (m) are the hold's samples; returns the reason as a string when there
    is none (see the module docstring).
    """
    inside = (y > STOP_MARGIN * stroke) & (y < (1 - STOP_MARGIN) * stroke)
    # The window ends where the piston first comes near an end stop.
    end = int(np.argmin(inside)) if not inside.all() else len(y)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.01
    n_min = max(int(round(MIN_STEADY / dt)), 6)
    if abs(y[min(end, len(y)) - 1] - y[0]) < MIN_TRAVEL * ENCODER_STEP:
        return "not moving"
    for first in range(0, max(end - n_min, 0) + 1, max(int(round(0.05 / dt)), 1)):
        tt, yy = t[first:end], y[first:end]
        if len(tt) < n_min:
            break
        span = tt[-1] - tt[0]
        cut = np.linspace(0, len(tt), 4).astype(int)
        parts = [_line(tt[a:b], yy[a:b])[:2] for a, b in zip(cut[:-1], cut[1:])]
        v = np.array([p[0] for p in parts])
        v_std = np.array([p[1] for p in parts])
        if np.ptp(v) <= STEADY_CHANGE * abs(v.mean()) + 2.0 * np.sqrt(np.sum(v_std**2)):
            v, s, resid = _line(tt, yy)
            if abs(v) * span < MIN_TRAVEL * ENCODER_STEP:
                return "not moving"
            return first, v, s, resid
    return "not steady"


@dataclass
class Approach:
    """One direction's step responses fitted jointly (:func:`approach_fit`).

    Attributes
    ----------
    velocity_inf, velocity_inf_std : ndarray, shape (n,)
        Steady velocity of each step and its standard error, m/s.
    shape : dict of str to float
        The shared response: ``wn`` (rad/s), ``zeta``, ``slow_fraction`` (a), ``tau`` (s),
        ``delay`` (s).
    shape_std : dict of str to float
        Their standard errors.
    rms : float
        Root-mean-square residual, m.
    """

    velocity_inf: np.ndarray
    velocity_inf_std: np.ndarray
    shape: dict
    shape_std: dict
    rms: float


SHAPE = ("wn", "zeta", "slow_fraction", "tau", "delay")
_SHAPE_START = np.array([20.0, 0.7, 0.0, 1.0, 0.05])
_SHAPE_LOW = np.array([2.0, 0.05, -1.0, TAU_RANGE[0], 0.0])
_SHAPE_HIGH = np.array([200.0, 5.0, 0.9, TAU_RANGE[1], 0.3])


def _phi1(z: np.ndarray) -> np.ndarray:
    """``(e^z - 1) / z`` of complex ``z`` (1 at z = 0), without the cancellation of ``e^z - 1`` near 0."""
    zero = z == 0
    z = np.where(zero, 1.0, z)
    return np.where(zero, 1.0, np.expm1(z) / z)


_SERIES_TERMS = 18
"""Terms of the Taylor series of the exponential's second divided difference over nodes closer
than 1 / s: the remainder, at most sum_{k >= 18} (k + 1) / (k + 2)! < 1e-17, is below the rounding
of the sum (about 1/2)."""


def _exp_divided_differences(x: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Divided differences ``e[x2]``, ``e[x1, x2]``, ``e[x0, x1, x2]`` of ``e(p) = exp(p s)`` over the nodes ``x``
    (1/s, complex, any of them coinciding; ``x1``, ``x2`` must be the farthest pair) at times ``s`` (s >= 0).

    By the Hermite-Genocchi formula, with ``d_i = (x_i - x0) s``: ``e[x1, x2] = s e^(x1 s) phi1((x2 - x1) s)``
    and ``e[x0, x1, x2] = s^2 e^(x0 s) F`` with ``F = (phi1(d2) - phi1(d1)) / (d2 - d1)`` where
    ``|d2 - d1| >= 1`` (rounding error at most that of the phi1 values, |d2 - d1| being the largest
    distance), else its Taylor series ``F = sum_k h_k(d1, d2) / (k + 2)!`` (``h_k``: the sum of
    ``d1^i d2^(k - i)``; every ``|d_i| < 1`` there).
    """
    x0, x1, x2 = x
    d1, d2 = (x1 - x0) * s, (x2 - x0) * s
    far = np.abs(d2 - d1) >= 1.0
    F = np.empty(len(s), complex)
    F[far] = (_phi1(d2[far]) - _phi1(d1[far])) / (d2[far] - d1[far])
    a, b = d1[~far], d2[~far]
    h, power, total, factorial = np.ones_like(a), np.ones_like(a), np.zeros_like(a), 2.0
    for k in range(_SERIES_TERMS):
        total += h / factorial
        power = power * a
        h = b * h + power  # h_(k+1)(a, b) = b h_k(a, b) + a^(k+1)
        factorial *= k + 3
    F[~far] = total
    return np.exp(x2 * s), s * np.exp(x1 * s) * _phi1((x2 - x1) * s), s**2 * np.exp(x0 * s) * F


def unit_response(t: np.ndarray, wn: float, zeta: float, slow_fraction: float, tau: float, delay: float) -> np.ndarray:
    """Position (m) at times ``t`` (s) after a unit step of velocity demand at t = 0.

    The velocity responds as ``G(s) = ((1 - a) tau s + 1) w_n^2 / ((tau s + 1)(s^2 + 2 zeta w_n s +
    w_n^2))`` (unit steady gain) after a dead time ``delay`` (s): a fast second-order mode and a
    slow first-order one carrying the fraction ``a`` of the steady velocity (a > 0 approaches it
    from below, a < 0 from above). The position ``G(s)/s^2`` in partial fractions,
    ``h(t) = t - a tau - 2 zeta / w_n + f[p0, p1, p2]``: the sum over the three poles ``p_i`` of G of
    their residues ``r_i exp(p_i t)`` is the second divided difference of ``f(p) = g(p) exp(p t)``,
    ``g(p) = w_n^2 ((1 - a) / p + 1 / (tau p^2))``, over them. By Leibniz's rule that is
    ``g[p0] e[p0, p1, p2] + g[p0, p1] e[p1, p2] + g[p0, p1, p2] e[p2]``, ``g``'s divided differences in
    closed form (of 1/p: ``(-1)^k / (p0 ... pk)``; of 1/p^2: that times ``1/p0 + ... + 1/pk``) and the
    exponential's by :func:`_exp_divided_differences`: no difference of nearly equal terms, so
    coinciding poles (zeta = 1, and tau = 1 / w_n with it, or a root of an overdamped pair at
    -1 / tau) need no special case.
    """
    root = np.sqrt(complex(zeta**2 - 1.0))
    poles = np.array([-1.0 / tau, wn * (-zeta + root), wn * (-zeta - root)])
    gaps = [abs(poles[1] - poles[2]), abs(poles[0] - poles[2]), abs(poles[0] - poles[1])]
    first = int(np.argmax(gaps))  # the node off the farthest pair
    p0, p1, p2 = poles[[first, *(i for i in range(3) if i != first)]]
    inverse = (1.0 / p0, -1.0 / (p0 * p1), 1.0 / (p0 * p1 * p2))
    sums = (1.0 / p0, 1.0 / p0 + 1.0 / p1, 1.0 / p0 + 1.0 / p1 + 1.0 / p2)
    g = [wn**2 * (1.0 - slow_fraction + sk / tau) * ik for ik, sk in zip(inverse, sums)]
    s = np.maximum(np.asarray(t, float) - delay, 0.0)
    e2, e12, e012 = _exp_divided_differences(np.array([p0, p1, p2]), s)
    h = s - slow_fraction * tau - 2.0 * zeta / wn + (g[0] * e012 + g[1] * e12 + g[2] * e2).real
    return np.where(s > 0.0, h, 0.0)


def _approach_start(holds: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Start of :func:`approach_fit`: for each step c_i its first sample (m), v_inf_i the slope of
    the second half of its hold (m/s), b_i = 0 (no slow velocity carried over), then the shape's
    :data:`_SHAPE_START`. The fit has other minima where the slow mode is nearly as fast as the
    fast one (tau of seconds traded against the b_i), so the start decides which it ends at."""
    p0 = []
    for t, y in holds:
        tail = slice(len(t) // 2, None)
        p0 += [y[0], np.polyfit(t[tail], y[tail], 1)[0], 0.0]
    return np.concatenate([p0, _SHAPE_START])


def approach_fit(holds: list[tuple[np.ndarray, np.ndarray]]) -> Approach:
    """Fit one direction's step responses jointly, ``y_i(t) = c_i + v_inf_i h(t) + b_i tau (1 - exp(-t/tau))``.

    ``h`` is :func:`unit_response`, its five shape parameters shared by the direction's steps
    (one valve, one pair of chambers); ``c_i``, ``v_inf_i`` and ``b_i`` are each step's: its
    start position, steady velocity and the slow mode's velocity left over from the steps before
    (the slow mode does not die out in a short rest). Nonlinear least squares (scipy
    ``least_squares``, bounded); standard errors from its Jacobian with the residual variance
    floored at the encoder's quantisation.

    Parameters
    ----------
    holds : list of (ndarray, ndarray)
        Each step's (time from the switch s, position m), from the switch to the end of its
        steady window.
    """
    n = len(holds)
    t_all = np.concatenate([t for t, _ in holds])
    y_all = np.concatenate([y for _, y in holds])
    which = np.repeat(np.arange(n), [len(t) for t, _ in holds])
    cache: dict[tuple, np.ndarray] = {}

    def residual(p):
        shape = tuple(p[3 * n :])
        if shape not in cache:  # the per-step columns of the Jacobian reuse one response
            cache.clear()
            cache[shape] = unit_response(t_all, *shape)
        tau = shape[3]
        carried = tau * -np.expm1(-t_all / tau)
        return p[3 * which] + p[3 * which + 1] * cache[shape] + p[3 * which + 2] * carried - y_all

    p0 = _approach_start(holds)
    lo = np.concatenate([np.full(3 * n, -np.inf), _SHAPE_LOW])
    hi = np.concatenate([np.full(3 * n, np.inf), _SHAPE_HIGH])
    sol = least_squares(residual, p0, bounds=(lo, hi), x_scale="jac")
    dof = max(len(sol.fun) - len(p0), 1)
    s2 = max(float(sol.fun @ sol.fun) / dof, ENCODER_STEP**2 / 12.0)
    se = np.sqrt(np.abs(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)))) * np.sqrt(s2)
    return Approach(
        sol.x[1 : 3 * n : 3].copy(), se[1 : 3 * n : 3].copy(),
        dict(zip(SHAPE, map(float, sol.x[3 * n :]))), dict(zip(SHAPE, map(float, se[3 * n :]))),
        float(np.sqrt(np.mean(sol.fun**2))),
    )


def _steady_velocities(
    t: np.ndarray, y: np.ndarray, mine: list[Step], d: str, warnings: list[str]
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Velocities (m/s) and standard errors K_v is read from for the steady steps ``mine`` of direction ``d``.

    Fits :func:`approach_fit` to the steps' holds, from the switch to the end of the steady
    window, and sets each step's ``velocity_inf``. When the fit's residual is within
    :data:`RESPONSE_RMS` of the encoder's quantisation and the median relative standard error of
    the steady velocities is under :data:`STEADY_SE`, those are the velocities (a warning names
    each step whose window mean is more than two standard errors from its steady velocity: K_v
    then rests on the extrapolation), else the windows' mean velocities, with a warning saying
    why. Returns the summary (shape, its standard errors, residual ``rms_m``, ``velocity``:
    ``"steady"`` or ``"window mean"``) too.
    """
    fit = approach_fit([(t[s.start : s.window[1]] - t[s.start], y[s.start : s.window[1]]) for s in mine])
    for s, v, e in zip(mine, fit.velocity_inf, fit.velocity_inf_std):
        s.velocity_inf, s.velocity_inf_std = float(v), float(e)
    relative = float(np.median(fit.velocity_inf_std / np.abs(fit.velocity_inf)))
    floor = ENCODER_STEP / np.sqrt(12.0)
    shape = f"slow fraction {fit.shape['slow_fraction']:+.3f}, tau {fit.shape['tau']:.3g} +- {fit.shape_std['tau']:.2g} s"
    why = []
    if fit.rms > RESPONSE_RMS * floor:
        why.append(f"do not follow one linear response (rms {1e3 * fit.rms:.2f} mm against the encoder's {1e3 * floor:.2f} mm)")
    if not relative < STEADY_SE:
        why.append(f"do not fix their steady velocities (median standard error {100 * relative:.1f} %)")
    use = not why
    if not use:
        warnings.append(
            f"the {d} steps' responses {' and '.join(why)} ({shape}): K_v_{d} is read from the windows' mean "
            f"velocities, which a slow mode may leave short of steady"
        )
    else:
        for s in mine:
            if abs(s.velocity_inf - s.velocity) > 2.0 * s.velocity_inf_std:
                warnings.append(
                    f"step at t = {s.t0:.2f} s to {s.u_valve:.3f} V: window mean {s.velocity:.4f} m/s, heading to "
                    f"{s.velocity_inf:.4f} +- {s.velocity_inf_std:.4f} m/s ({shape}): K_v rests on the extrapolation"
                )
    summary = {"shape": fit.shape, "shape_std": fit.shape_std, "rms_m": fit.rms,
               "velocity": "steady" if use else "window mean"}
    if use:
        return fit.velocity_inf, fit.velocity_inf_std, summary
    return np.array([s.velocity for s in mine]), np.array([s.velocity_std for s in mine]), summary


def offset_from_steps(du: np.ndarray, v: np.ndarray, threshold: float = OFFSET_VELOCITY) -> float:
    """Valve opening (V from rest) whose steady speed is ``threshold`` (m/s), from steps of one direction.

    ``du`` are the steps' openings |u_valve - 5| (V), ``v`` their steady speeds (m/s, > 0). A line
    through the three slowest moving steps is solved for ``threshold``; fewer than two moving
    steps is an error.
    """
    order = np.argsort(v)
    if len(order) < 2:
        raise ValueError(f"{len(order)} moving step(s): need two to place the 2.5 cm/s offset")
    pick = order[: min(3, len(order))]
    slope, icpt = np.polyfit(du[pick], v[pick], 1)
    if slope <= 0:
        raise ValueError("the steady speed does not grow with the opening over the slowest steps")
    return float((threshold - icpt) / slope)


def fit_steps(
    log: Log, V_hi: float | None = None, V_low: float | None = None, stroke: float = 1.2, rest: float = VALVE_REST
) -> FitReport:
    """K_v of (5.25) from every step of a one-cylinder log (see the module docstring).

    Parameters
    ----------
    log : Log
        One cylinder.
    V_hi, V_low : float or None
        Friction-function offsets, V; None reads each off the steps (2.5 cm/s rule).
    stroke : float
        Stroke, m.
    rest : float
        Rest valve voltage, V.

    Returns
    -------
    FitReport
        ``Kv``, ``Kv_ext``, ``Kv_ret`` (m/(V s), at u = 0.5 V), ``Kv_ext_mean``, ``Kv_ret_mean``
        (pooled); ``V_hi``, ``V_low`` when read off the steps; ``extra["steps"]`` has every
        step with its status.

    Raises
    ------
    LogError
        When the log cannot be read as steps, or no direction has a steady step.
    """
    y = log.x[:, 0]
    steps = segment_steps(log, rest)
    warnings = []
    for s in steps:
        if s.status == "too short":
            continue
        found = steady_window(log.t[s.start : s.stop], y[s.start : s.stop], stroke)
        if isinstance(found, str):
            s.status = found
            continue
        first, s.velocity, s.velocity_std, resid = found
        s.window, s.residuals = (s.start + first, s.start + first + len(resid)), resid
        s.fit = fit_percent(y[s.window[0] : s.window[1]], y[s.window[0] : s.window[1]] - resid)
        s.status = "steady"
    for s in steps:
        if s.status not in ("steady", "not moving"):
            warnings.append(f"step at t = {s.t0:.2f} s to {s.u_valve:.3f} V skipped: {s.status}")
    estimates, std, problems = {}, {}, []
    offsets = {"ext": V_hi, "ret": V_low}
    sign = {"ext": 1.0, "ret": -1.0}
    name = {"ext": "V_hi", "ret": "V_low"}
    curves, approaches = {}, {}
    for d in ("ext", "ret"):
        mine = [s for s in steps if s.direction == d and s.status == "steady" and sign[d] * s.velocity > 0]
        velocity = velocity_std = np.empty(0)
        if mine:
            velocity, velocity_std, approaches[d] = _steady_velocities(log.t, y, mine, d, warnings)
        du = np.array([abs(s.u_valve - rest) for s in mine])
        speed = sign[d] * velocity
        if offsets[d] is None:
            try:
                offsets[d] = offset_from_steps(du, speed)
            except ValueError as err:
                warnings.append(f"{name[d]} not read off the steps: {err}")
                continue
            estimates[name[d]] = offsets[d]
            std[name[d]] = float("nan")
            if speed.min() > EXTRAPOLATION_LIMIT * OFFSET_VELOCITY:
                problems.append(
                    f"{name[d]} = {offsets[d]:.3f} V is extrapolated from steps no slower than {speed.min():.3f} m/s "
                    f"(the 2.5 cm/s rule needs a step near it, or ramp offsets): K_v_{d} rests on it"
                )
        for s, v in zip(mine, velocity):
            s.u = sign[d] * (abs(s.u_valve - rest) - offsets[d])
            s.Kv = abs(v / s.u) if sign[d] * s.u > 0 else float("nan")
        keep = [i for i, s in enumerate(mine) if abs(s.u) >= MIN_U and np.isfinite(s.Kv)]
        used = [mine[i] for i in keep]
        if not used:
            warnings.append(f"no steady {d} step opens the valve {MIN_U} V past {name[d]}: K_v_{d} not identified")
            continue
        u = np.array([abs(s.u) for s in used])
        kv = np.array([s.Kv for s in used])
        estimates[f"Kv_{d}_mean"] = float(kv.mean())
        std[f"Kv_{d}_mean"] = float(kv.std(ddof=1)) if len(kv) > 1 else float("nan")
        if len(used) >= 3 and np.ptp(u) > 0.1:
            coef, cov = np.polyfit(u, kv, 1, cov=True)
            g = np.array([U_STEP, 1.0])
            estimates[f"Kv_{d}"] = float(np.polyval(coef, U_STEP))
            std[f"Kv_{d}"] = float(np.sqrt(g @ cov @ g))
            curves[d] = {"slope_per_V": float(coef[0]), "at_0V": float(coef[1]), "u_range_V": [float(u.min()), float(u.max())]}
        else:
            se = np.array([abs(velocity_std[i] / mine[i].u) for i in keep])
            estimates[f"Kv_{d}"] = float(kv.mean())
            spread = float(kv.std(ddof=1)) if len(kv) > 1 else 0.0
            std[f"Kv_{d}"] = float(max(spread, np.sqrt(np.mean(se**2))) / np.sqrt(len(kv)))
            warnings.append(f"{len(used)} steady {d} step(s) over {np.ptp(u):.2f} V of opening: K_v_{d} is their mean, not a curve")
    if "Kv_ext" not in estimates and "Kv_ret" not in estimates:
        raise LogError(
            f"{log.source}: none of {len(steps)} steps gave K_v "
            f"({', '.join(sorted({s.status for s in steps}))}): nothing to fit"
        )
    both = [estimates[k] for k in ("Kv_ext", "Kv_ret") if k in estimates]
    estimates = {"Kv": float(np.mean(both))} | estimates
    std = {"Kv": float(np.sqrt(sum(std.get(k, np.nan) ** 2 for k in ("Kv_ext", "Kv_ret") if k in std)) / len(both))} | std
    steady = [s for s in steps if s.status == "steady"]
    resid = np.concatenate([s.residuals for s in steady])
    return FitReport(
        method="step",
        estimates=estimates,
        std=std,
        fit_percent=float(np.mean([s.fit for s in steady])),
        residuals=residual_stats(resid),
        warnings=warnings,
        problems=problems,
        extra={
            "steps": [s.to_dict() for s in steps],
            "steps_steady": len(steady),
            "steps_total": len(steps),
            "offsets_used": {"V_hi": offsets["ext"], "V_low": offsets["ret"]},
            "Kv_curve": curves,
            "approach": approaches,
        },
    )
