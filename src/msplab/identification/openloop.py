"""The thesis's open-loop identifications: steady velocity of a step (5.25), valve offsets from ramps.

Both read measured positions (quantised encoder) at 100 Hz. :func:`fit_ramps` reads the
offsets of every ramp in a log (K_v from step logs is :mod:`msplab.identification.steps`) and
returns a
:class:`~msplab.identification.fitting.FitReport`; :func:`kv_curve` measures K_v as a function
of the control input on a plant (the thesis's complaint that K_v is not constant, 5.2.3).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from msplab.identification.experiments import run, step
from msplab.identification.fitting import FitReport
from msplab.identification.logs import Log, LogError
from msplab.identification.steps import OFFSET_VELOCITY
from msplab.models.parameters import Parameters
from msplab.twin import SAMPLE_TIME


def steady_velocity(t: np.ndarray, y: np.ndarray, stroke: float = 1.2) -> float:
    """Steady velocity (m/s) of a step: the slope of y over the middle half of the stroke.

    The acceleration transient and the end stop lie outside [L/4, 3L/4] for the steps of
    fig. 5.6; fewer than 20 samples there is an error.
    """
    return _steady_slope(t, y, stroke)[0]


def _steady_window(t: np.ndarray, y: np.ndarray, stroke: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples (t s, y m) of a step inside the middle half of the stroke (at least 20)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    inside = (y >= 0.25 * stroke) & (y <= 0.75 * stroke)
    if inside.sum() < 20:
        raise ValueError(
            f"the step crossed the middle half of the stroke in {int(inside.sum())} samples: "
            "need at least 20 (run longer or open the valve further)"
        )
    return t[inside], y[inside]


def _line(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares line: (coefficients (slope m/s, intercept m), slope std m/s, residuals m)."""
    coef, cov = np.polyfit(t, y, 1, cov="unscaled")
    resid = y - np.polyval(coef, t)
    s2 = float(np.dot(resid, resid)) / max(len(t) - 2, 1)
    return coef, float(np.sqrt(s2 * cov[0, 0])), resid


def _steady_slope(t: np.ndarray, y: np.ndarray, stroke: float) -> tuple[float, float]:
    """(slope m/s, its standard error m/s) of y over the middle half of the stroke."""
    coef, std, _ = _line(*_steady_window(t, y, stroke))
    return float(coef[0]), std


def mean_velocity(y: np.ndarray, window: float = 0.5) -> np.ndarray:
    """Velocity (m/s) averaged over a centred ``window`` (s): stick-slip cycles averaged out."""
    n = max(int(round(window / SAMPLE_TIME)), 1)
    y = np.asarray(y, float)
    v = np.full(y.shape, np.nan)
    half = n // 2
    v[half : len(y) - (n - half)] = (y[n:] - y[:-n]) / (n * SAMPLE_TIME)
    return v


def ramp_offset(
    u_valve: np.ndarray,
    y: np.ndarray,
    direction: str,
    threshold: float = OFFSET_VELOCITY,
    window: float = 0.5,
) -> float:
    """Valve offset (V from 5 V) at which the ramp's mean velocity first reaches ``threshold``.

    ``u_valve`` (V) and ``y`` (m) are sampled together; ``direction`` is the ramp's;
    ``window`` (s) is the averaging window of :func:`mean_velocity`.
    """
    sign = 1.0 if direction == "up" else -1.0
    v = sign * mean_velocity(y, window)
    crossed = np.flatnonzero(v >= threshold)
    if not crossed.size:
        raise ValueError(
            f"the ramp never reached a mean velocity of {threshold} m/s "
            f"(largest {np.nanmax(v):.4f} m/s): run it longer or faster"
        )
    return float(abs(np.asarray(u_valve, float)[crossed[0]] - 5.0))


def _ramp_segments(u_valve: np.ndarray) -> list[tuple[str, slice]]:
    """Monotone ramps away from 5 V in a valve sequence: ('up'|'down', sample slice)."""
    out = []
    for direction, sign in (("up", 1.0), ("down", -1.0)):
        away = sign * (u_valve - 5.0) > 1e-9
        edges = np.flatnonzero(np.diff(np.concatenate([[0], away.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2]):
            if stop - start > 10:
                out.append((direction, slice(int(start), int(stop))))
    return sorted(out, key=lambda item: item[1].start)


def fit_ramps(log: Log, threshold: float = OFFSET_VELOCITY, window: float = 0.5) -> FitReport:
    """Valve offsets V_hi (up ramps) and V_low (down ramps) by the thesis's 2.5 cm/s rule (5.2.2).

    Every ramp segment of the log (valve moving monotonically away from 5 V) gives one offset,
    reported in ``extra["ramps"]``; the estimate per direction is the mean over its ramps.
    Uncertainty: the stick-slip cycles make the mean velocity scatter about a straight line
    through the crossing (the samples from 0.1 V below the crossing to 0.02 V above it); that
    scatter divided by the line's slope (m/(V s)) is one ramp's standard error in volts: NaN
    with 5 samples or fewer there (no line), inf for a line that falls through the crossing.
    With several ramps in a direction the standard error is the larger of the ramps' spread
    over sqrt(n) and the mean single-ramp error over sqrt(n); NaN when neither is known.
    """
    u_valve, y = log.u_valve[:, 0], log.x[:, 0]
    per_ramp, warnings = [], []
    for direction, sl in _ramp_segments(u_valve):
        name = "V_hi" if direction == "up" else "V_low"
        t0 = float(log.t[sl.start])
        try:
            offset = ramp_offset(u_valve[sl], y[sl], direction, threshold, window)
        except ValueError as err:
            warnings.append(f"{name} not identified from the {direction} ramp at t = {t0:.1f} s: {err}")
            continue
        sign = 1.0 if direction == "up" else -1.0
        v = sign * mean_velocity(y[sl], window)
        du = np.abs(u_valve[sl] - 5.0)
        near = np.isfinite(v) & (du > offset - 0.1) & (du <= offset + 0.02)
        std = float("nan")
        if near.sum() > 5 and np.ptp(du[near]) > 0:
            slope, icpt = np.polyfit(du[near], v[near], 1)
            scatter = np.std(v[near] - (slope * du[near] + icpt))
            std = float(scatter / slope) if slope > 0 else float("inf")
        rate = float(np.median(np.abs(np.diff(u_valve[sl])))) / float(np.median(np.diff(log.t)))
        per_ramp.append({"name": name, "t0_s": t0, "rate_V_per_s": rate, "offset_V": offset, "offset_std_V": std})
    if not per_ramp:
        raise LogError(
            f"{log.source}: no valve ramp away from 5 V gave an offset (need u_valve rising above or falling "
            "below 5 V slowly enough to pass 2.5 cm/s)" + ("; " + "; ".join(warnings) if warnings else "")
        )
    estimates, stds = {}, {}
    for name in ("V_hi", "V_low"):
        rows = [r for r in per_ramp if r["name"] == name]
        if not rows:
            continue
        values = np.array([r["offset_V"] for r in rows])
        single = np.array([r["offset_std_V"] for r in rows])
        n = len(rows)
        estimates[name] = float(values.mean())
        spread = float(values.std(ddof=1)) if n > 1 else float("nan")
        mean_single = float(np.nanmean(single)) if not np.isnan(single).all() else float("nan")
        stds[name] = float(np.fmax(spread, mean_single) / np.sqrt(n))  # NaN only when neither is known
    return FitReport(method="ramp", estimates=estimates, std=stds, warnings=warnings, extra={"ramps": per_ramp})


def with_offsets(params: Parameters, V_hi: float | None = None, V_low: float | None = None) -> Parameters:
    """``params`` with the friction-function offsets (V) written into ``linear`` and ``control``."""
    changes = {k: v for k, v in (("V_hi", V_hi), ("V_low", V_low)) if v is not None}
    return dataclasses.replace(
        params,
        linear=dataclasses.replace(params.linear, **changes),
        control=dataclasses.replace(params.control, **changes),
    )


def kv_curve(plant, u_values: Sequence[float], V_hi: float, V_low: float, duration: float = 4.0, stroke: float = 1.2):
    """K_v against the control input u: one step of fig. 5.6 per value on ``plant``.

    Parameters
    ----------
    plant : Plant
        Twin or rig (:class:`msplab.identification.experiments.Plant`).
    u_values : sequence of float
        Control inputs, V (non-zero, in [-5, 5]; through the friction function with ``V_hi``,
        ``V_low``).
    duration : float
        Length of each step, s (the ``stop`` guard ends it at the end-stop margin).

    Returns
    -------
    (u, Kv) : ndarrays, shape (n,)
        Control inputs (V) and K_v = steady velocity / u, m/(V s).
    """
    kv = []
    for u in u_values:
        log = run(step(u, duration, V_hi, V_low, stroke), plant, stroke=stroke)
        kv.append(steady_velocity(log.t, log.x[:, 0], stroke) / u)
    return np.asarray(u_values, float), np.asarray(kv)
