"""Tracking and valve-activity metrics, as the thesis reads its figures 6.9-8.9.

Tracking
--------
The raw error is ``e[k] = r[k] - y[k]``. The thesis shifts "the reference signal over the
measured position signal by adding a constant delay" (section 6.3, fig. 6.9) before it
reads an RMS: :func:`best_delay` finds that delay as the one that minimises the RMS of
``r(t - D) - y(t)``, first on the 10 ms grid from 0 to ``max_delay``, then refined between
the neighbouring grid points with the reference interpolated linearly. Every candidate
delay is scored on the same samples (those at least ``max_delay`` after the window start),
so the grid search compares like with like.

Valve activity
--------------
The valve's direction is ``sgn(u_valve - 5 V)`` (0 closed). A *reversal* is a sample where
the valve opens in the direction opposite to the last open direction (a closed spell in
between does not hide it). Chattering is the time between reversals that follow each other
within ``chatter_interval`` (default 0.1 s, ten samples): a 1.2 rad/s sine reverses every
2.6 s, the chatter of fig. 6.10 every sample or two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from msplab.twin import SAMPLE_TIME
from msplab.models.parameters import VALVE_CLOSED



def _check_pair(y: np.ndarray, r: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    y, r = np.asarray(y, float).ravel(), np.asarray(r, float).ravel()
    if y.shape != r.shape:
        raise ValueError(f"{where}: y has {y.size} samples and r {r.size}; they must match")
    for name, a in (("y", y), ("r", r)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"{where}: {name}[{bad[0]}] = {float(a[bad[0]])!r} is not finite")
    return y, r


def rms(e: np.ndarray) -> float:
    """Root mean square of the array ``e`` (in e's units)."""
    e = np.asarray(e, float)
    return float(np.sqrt(np.mean(e * e)))


def running_rms(e: np.ndarray, window: float, dt: float = SAMPLE_TIME) -> np.ndarray:
    """Causal running RMS of ``e`` over the last ``window`` s (what an operator sees live).

    Sample k is the RMS of the finite values among ``e[k - W + 1 .. k]``, W = round(window/dt)
    (fewer at the start); NaN (samples that never arrived) are left out, and a window with no
    finite value gives NaN.

    Parameters
    ----------
    e : array_like, shape (N,) or (N, m)
        Error per sample (any unit; the result has the same), columns independent.
    window : float
        Window length, s (> 0).
    dt : float
        Sample period, s.

    Returns
    -------
    ndarray, shape of ``e``
    """
    e = np.asarray(e, float)
    w = int(round(window / dt))
    if w < 1:
        raise ValueError(f"running_rms: window = {window!r} s is under one sample ({dt:g} s)")
    ok = np.isfinite(e)
    pad = [(1, 0)] + [(0, 0)] * (e.ndim - 1)
    sq = np.pad(np.cumsum(np.where(ok, e * e, 0.0), axis=0), pad)
    count = np.pad(np.cumsum(ok, axis=0), pad)
    lo = np.maximum(np.arange(1, e.shape[0] + 1) - w, 0)
    hi = np.arange(1, e.shape[0] + 1)
    total, seen = sq[hi] - sq[lo], count[hi] - count[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(seen > 0, np.sqrt(np.maximum(total, 0.0) / seen), np.nan)


def _shifted(r: np.ndarray, delay: float, dt: float) -> np.ndarray:
    """``r(t - delay)`` on the sample grid, linear interpolation (held at the first sample)."""
    k = np.arange(r.size, dtype=float)
    return np.interp(k - delay / dt, k, r)


@dataclass(frozen=True)
class DelayFit:
    """The constant reference delay that best explains the output.

    Attributes
    ----------
    delay : float
        D, s: the output follows ``r(t - D)``.
    rms : float
        RMS of ``r(t - D) - y(t)`` over the scored samples (units of y).
    peak : float
        Largest ``|r(t - D) - y(t)|`` over the scored samples.
    start : int
        First scored sample.
    """

    delay: float
    rms: float
    peak: float
    start: int


def best_delay(
    y: np.ndarray,
    r: np.ndarray,
    dt: float = SAMPLE_TIME,
    max_delay: float = 0.5,
    start: int = 0,
    refine: bool = True,
) -> DelayFit:
    """The reference delay D in [0, max_delay] minimising the RMS of ``r(t - D) - y(t)``.

    Parameters
    ----------
    y, r : array_like, shape (N,)
        Output and reference on the same 100 Hz grid (same units).
    dt : float
        Sample period, s.
    max_delay : float
        Largest delay tried, s.
    start : int
        First sample of the window; samples before ``start + max_delay/dt`` are not scored.
    refine : bool
        Refine the 10 ms grid optimum with a bounded scalar search on the interpolated
        reference (``False``: grid only).

    Returns
    -------
    DelayFit

    Raises
    ------
    ValueError
        If the arrays differ in length, hold a non-finite value, or leave no sample to score.
    """
    y, r = _check_pair(y, r, "best_delay")
    if not (math.isfinite(max_delay) and max_delay >= 0):
        raise ValueError(f"best_delay: max_delay = {max_delay!r} s must be finite and >= 0")
    n_max = int(round(max_delay / dt))
    k0 = start + n_max
    if k0 >= y.size:
        raise ValueError(
            f"best_delay: window starts at sample {start} and max_delay = {max_delay} s needs "
            f"{n_max} more, but there are only {y.size} samples"
        )
    target = y[k0:]
    scores = np.array([rms(r[k0 - d : r.size - d] - target) for d in range(n_max + 1)])
    d = int(np.argmin(scores))
    delay = d * dt

    def score(D: float) -> float:
        return rms(_shifted(r, D, dt)[k0:] - target)

    if refine and n_max > 0:
        lo, hi = max(d - 1, 0) * dt, min(d + 1, n_max) * dt
        found = minimize_scalar(score, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
        if found.fun < scores[d]:
            delay = float(found.x)
    e = _shifted(r, delay, dt)[k0:] - target
    return DelayFit(delay=delay, rms=rms(e), peak=float(np.max(np.abs(e))), start=k0)


@dataclass(frozen=True)
class AxisMetrics:
    """Tracking of one axis (units of the inputs times ``scale``).

    Attributes
    ----------
    rms, peak : float
        RMS and largest |r - y| over the window.
    rms_aligned, peak_aligned : float
        The same after shifting the reference by ``delay``.
    delay : float
        Best constant reference delay, s.
    """

    rms: float
    peak: float
    rms_aligned: float
    peak_aligned: float
    delay: float


def axis_metrics(
    y: np.ndarray,
    r: np.ndarray,
    dt: float = SAMPLE_TIME,
    start: int = 0,
    max_delay: float = 0.5,
    scale: float = 1.0,
) -> AxisMetrics:
    """Raw and delay-aligned RMS and peak error of one axis, from sample ``start`` on.

    Parameters
    ----------
    y, r : array_like, shape (N,)
        Output and reference (e.g. m or rad).
    dt : float
        Sample period, s.
    start : int
        First sample of the window (skip the start-up transient).
    max_delay : float
        Largest reference delay searched, s.
    scale : float
        Factor applied to the errors (1e3 for mm from m, 180/pi for degrees from rad).

    Returns
    -------
    AxisMetrics
    """
    y, r = _check_pair(y, r, "axis_metrics")
    e = r[start:] - y[start:]
    fit = best_delay(y, r, dt, max_delay, start)
    return AxisMetrics(
        rms=rms(e) * scale,
        peak=float(np.max(np.abs(e))) * scale,
        rms_aligned=fit.rms * scale,
        peak_aligned=fit.peak * scale,
        delay=fit.delay,
    )


@dataclass(frozen=True)
class ValveActivity:
    """How busy a valve was.

    Attributes
    ----------
    reversals : int
        Number of direction reversals.
    reversals_per_s : float
        Reversals per second of the window, 1/s.
    chatter_time : float
        Time spent chattering (reversal intervals shorter than ``chatter_interval``), s.
    chatter_fraction : float
        ``chatter_time`` over the window length.
    closed_fraction : float
        Fraction of samples with the valve closed (5 V).
    """

    reversals: int
    reversals_per_s: float
    chatter_time: float
    chatter_fraction: float
    closed_fraction: float


def valve_activity(
    u_valve: np.ndarray,
    dt: float = SAMPLE_TIME,
    chatter_interval: float = 0.1,
    closed_tolerance: float = 1e-9,
) -> ValveActivity:
    """Reversals and chattering of one valve's command series.

    Parameters
    ----------
    u_valve : array_like, shape (N,)
        Valve voltage per sample, V.
    dt : float
        Sample period, s.
    chatter_interval : float
        Reversals closer together than this count as chattering, s.
    closed_tolerance : float
        |u_valve - 5| at or below this is a closed valve, V.

    Returns
    -------
    ValveActivity
    """
    u = np.asarray(u_valve, float).ravel()
    if u.size == 0:
        raise ValueError("valve_activity: u_valve is empty")
    bad = np.flatnonzero(~np.isfinite(u))
    if bad.size:
        raise ValueError(f"valve_activity: u_valve[{bad[0]}] = {float(u[bad[0]])!r} V is not finite")
    direction = np.sign(u - VALVE_CLOSED)
    direction[np.abs(u - VALVE_CLOSED) <= closed_tolerance] = 0.0
    open_k = np.flatnonzero(direction)
    flips = open_k[1:][np.diff(direction[open_k]) != 0]
    gaps = np.diff(flips) * dt
    chatter = float(np.sum(gaps[gaps < chatter_interval - 1e-12]))
    duration = u.size * dt
    return ValveActivity(
        reversals=int(flips.size),
        reversals_per_s=flips.size / duration,
        chatter_time=chatter,
        chatter_fraction=chatter / duration,
        closed_fraction=float(np.mean(direction == 0)),
    )


@dataclass(frozen=True)
class StepMetrics:
    """One reference step's response.

    Attributes
    ----------
    time : float
        When the reference stepped, s.
    size : float
        Step size (units of the reference).
    overshoot : float
        Largest excursion past the new reference, as a fraction of |size|.
    settling_time : float
        Time after the step until |r - y| stays within the band, s (NaN if it never does
        before the next step).
    """

    time: float
    size: float
    overshoot: float
    settling_time: float


def step_metrics(
    y: np.ndarray,
    r: np.ndarray,
    dt: float = SAMPLE_TIME,
    band: float = 0.05,
    min_band: float = 0.0,
    breaks: np.ndarray | None = None,
) -> list[StepMetrics]:
    """Overshoot and settling time of every step in a piecewise-constant reference.

    Parameters
    ----------
    y, r : array_like, shape (N,)
        Output and piecewise-constant reference.
    dt : float
        Sample period, s.
    band : float
        Settling band as a fraction of |step size| (0.05: 5 %).
    min_band : float
        Smallest settling band in the reference's units (e.g. the encoder step).
    breaks : array_like of int, optional
        Further samples where a step's window ends (e.g. where another axis of a
        multi-axis reference steps and disturbs this one).

    Returns
    -------
    list of StepMetrics
        One per change of ``r``, in time order.
    """
    y, r = _check_pair(y, r, "step_metrics")
    jumps = np.flatnonzero(np.abs(np.diff(r)) > 1e-12) + 1
    stops = np.union1d(jumps, np.asarray([] if breaks is None else breaks, dtype=int))
    stops = np.append(stops, r.size)
    out = []
    for k in jumps:
        end = stops[np.searchsorted(stops, k, side="right")]
        size = float(r[k] - r[k - 1])
        seg = (y[k:end] - r[k]) * math.copysign(1.0, size)
        outside = np.flatnonzero(np.abs(seg) > max(band * abs(size), min_band))
        if outside.size == 0:
            settle = 0.0
        elif outside[-1] == seg.size - 1:
            settle = math.nan
        else:
            settle = float(outside[-1] + 1) * dt
        out.append(StepMetrics(k * dt, size, max(float(np.max(seg)), 0.0) / abs(size), settle))
    return out
