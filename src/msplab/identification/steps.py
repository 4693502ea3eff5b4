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
:data:`STEADY_CHANGE`, 2 %, of the velocity plus two standard errors) is the steady window (pneumatic chambers settle slowly: a slow
pressure mode can keep the velocity drifting for a second after the first overshoot). A hold whose
piston moved less than :data:`MIN_TRAVEL` encoder steps did not move (the valve sat inside its
dead band); a hold with no agreeing window never reached steady state. Both are named in the
report's warnings and skipped.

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
    u, Kv : float
        Control input (V) and K_v (m/(V s)), set by :func:`fit_steps`.
    """

    start: int
    stop: int
    u_valve: float
    t0: float
    velocity: float = float("nan")
    velocity_std: float = float("nan")
    window: tuple[int, int] = (0, 0)
    status: str = ""
    fit: float = float("nan")
    residuals: np.ndarray | None = None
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
            "t0_s": float(self.t0), "duration_s": (self.stop - self.start) * 0.01, "u_valve_V": float(self.u_valve),
            "status": self.status, "velocity": f(self.velocity), "velocity_std": f(self.velocity_std),
            "steady_from_s": f((self.window[0] - self.start) * 0.01) if self.status == "steady" else None,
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
        steps.append(Step(int(a), int(b), float(u[a]), float(log.t[a])))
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
    curves = {}
    for d in ("ext", "ret"):
        mine = [s for s in steps if s.direction == d and s.status == "steady" and sign[d] * s.velocity > 0]
        du = np.array([abs(s.u_valve - rest) for s in mine])
        speed = np.array([sign[d] * s.velocity for s in mine])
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
        for s in mine:
            s.u = sign[d] * (abs(s.u_valve - rest) - offsets[d])
            s.Kv = abs(s.velocity / s.u) if sign[d] * s.u > 0 else float("nan")
        used = [s for s in mine if abs(s.u) >= MIN_U and np.isfinite(s.Kv)]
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
            se = np.array([abs(s.velocity_std / s.u) for s in used])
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
        },
    )
