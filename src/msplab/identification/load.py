"""The piston-load dynamics (5.16) alone, where the driving force is known.

    F = M a + beta v + F_c sgn(v) + offset                       (moving samples)
    |F - offset| <= F_s                                          (sticking)

with F the force on the piston other than friction: P_A A_A - P_B A_B - P_a A_r from logged
chamber pressures, a ``force_N`` column, or a real data set's drive force. The offset takes
the constant load (F_L, gravity) and sensor offsets.

Method (the inverse-dynamics least squares the EMPS benchmark itself uses, IDIM-LS): position
and force pass through the same zero-phase Butterworth low-pass (order 4, ``cutoff`` Hz);
velocity and acceleration are central differences of the filtered position; the samples moving
faster than ``v_min`` and away from the end stops are the regression data; IPOPT solves the
bounded least squares (:func:`msplab.identification.fitting.least_squares`; mass > 0,
friction >= 0) and the Gauss-Newton Hessian gives the standard errors. Static friction is not
in the regression: it is the median, over the sticking intervals (|v| < ``v_stick`` for at least
50 ms) that end in motion, of the largest |F - offset| reached while stuck — the breakaway force.

Coulomb friction in each direction and the offset are not separately identifiable from moving
samples ([v > 0] + [v < 0] = 1, a collinear regressor set): the fit estimates the mean Coulomb
force and the offset, and splits F_c into F_c+ and F_c- only when the offset is given.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

from msplab.identification.fitting import (
    FitReport,
    fit_percent,
    identifiability_warnings,
    least_squares,
    residual_stats,
)
from msplab.identification.logs import Log, LogError
from msplab.identification.realdata import EmpsData, ZillenData
from msplab.models.parameters import ActuatorParameters

import casadi as ca

STICK_MIN_DURATION = 0.05
"""Shortest sticking interval counted for the breakaway force, s."""


def _uniform(t: np.ndarray, *signals: np.ndarray):
    """Resample jittered samples onto a uniform grid at the median step (linear interpolation)."""
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt)) + 1)
    return (grid, dt) + tuple(np.interp(grid, t, s) for s in signals)


def derivatives(t, x, force, cutoff: float):
    """Filtered position, velocity, acceleration and force on a uniform grid.

    Parameters
    ----------
    t, x, force : ndarray, shape (N,)
        Time (s), position (m), force (N).
    cutoff : float
        Low-pass cut-off, Hz (below the Nyquist frequency).

    Returns
    -------
    (t, dt, x_f, v, a, force_f)
        Arrays of shape (M,) on the uniform grid (s, m, m/s, m/s^2, N) and its step dt (s).
    """
    t, dt, x, force = _uniform(np.asarray(t, float), np.asarray(x, float), np.asarray(force, float))
    nyquist = 0.5 / dt
    if not 0 < cutoff < nyquist:
        raise ValueError(f"cutoff = {cutoff!r} Hz: must be in (0, {nyquist:g}) Hz")
    b, a_ = butter(4, cutoff / nyquist)
    xf, ff = filtfilt(b, a_, x), filtfilt(b, a_, force)
    v = np.gradient(xf, dt)
    return t, dt, xf, v, np.gradient(v, dt), ff


def _breakaway(v, force, offset, v_stick, dt):
    """Largest |force - offset| in each sticking interval that ends in motion, N (array)."""
    still = np.abs(v) < v_stick
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    peaks = []
    for start, stop in zip(edges[::2], edges[1::2]):
        if (stop - start) * dt >= STICK_MIN_DURATION and start > 0 and stop < len(v):
            peaks.append(np.max(np.abs(force[start:stop] - offset)))
    return np.asarray(peaks)


def fit_load(
    t: np.ndarray,
    x: np.ndarray,
    force: np.ndarray,
    cutoff: float = 5.0,
    v_min: float = 0.01,
    v_stick: float | None = None,
    offset: float | None = None,
    stroke: tuple[float, float] | None = None,
    validation_fraction: float = 1.0 / 3.0,
    source: str = "log",
) -> FitReport:
    """Fit mass, viscous, Coulomb, static friction and offset to a known-force record.

    Parameters
    ----------
    t, x, force : ndarray, shape (N,)
        Time (s), position (m) and driving force (N, same sign as x).
    cutoff : float
        Low-pass cut-off for position and force, Hz.
    v_min : float
        Samples slower than this (m/s) are left out of the regression.
    v_stick : float or None
        Speed below which the piston counts as sticking, m/s (default ``v_min / 5``).
    offset : float or None
        Known constant force offset, N: then F_c+ and F_c- are fitted separately.
    stroke : (float, float) or None
        Positions (m) within 2 cm of which (end stops) samples are left out.
    validation_fraction : float
        Tail of the record kept out of the fit; its force is predicted from its motion.
    source : str
        Name for messages.

    Returns
    -------
    FitReport
        ``mass`` (kg), ``viscous`` (N s/m), ``F_coulomb`` (N, mean of both directions),
        ``F_static`` (N), ``offset`` (N), and with a known offset ``F_coulomb_pos``/``_neg``.
    """
    t, dt, xf, v, a, ff = derivatives(t, x, force, cutoff)
    v_stick = v_min / 5 if v_stick is None else v_stick
    edge = int(np.ceil(3.0 / (cutoff * dt)))  # filter start-up transients
    use = np.zeros(len(t), bool)
    use[edge:-edge] = True
    if stroke is not None:
        use &= (xf > stroke[0] + 0.02) & (xf < stroke[1] - 0.02)
    moving = use & (np.abs(v) > v_min)
    n_fit = int(round(len(t) * (1.0 - validation_fraction)))
    fit_rows = moving & (np.arange(len(t)) < n_fit)
    val_rows = moving & (np.arange(len(t)) >= n_fit)
    warnings = []
    if fit_rows.sum() < 50:
        raise LogError(
            f"{source}: only {int(fit_rows.sum())} samples move faster than {v_min} m/s: need 50 "
            "(no motion, or lower v_min)"
        )
    for name, sel in (("positive", v > v_min), ("negative", v < -v_min)):
        if (fit_rows & sel).sum() < 20:
            warnings.append(f"{int((fit_rows & sel).sum())} samples move in the {name} direction: Coulomb friction poorly identified")
    pos, neg = (v > 0).astype(float), (v < 0).astype(float)
    if offset is None:
        names = ["mass", "viscous", "F_coulomb", "offset"]
        columns = [a, v, np.sign(v), np.ones_like(v)]
        known = 0.0
        lb, ub = [1e-6, 0.0, 0.0, -np.inf], [np.inf] * 4
    else:
        names = ["mass", "viscous", "F_coulomb_pos", "F_coulomb_neg"]
        columns = [a, v, pos, -neg]
        known = float(offset)
        lb, ub = [1e-6, 0.0, 0.0, 0.0], [np.inf] * 4
    A = np.column_stack(columns)
    # Scale the columns so IPOPT sees unit-size unknowns.
    scale = np.maximum(np.abs(A[fit_rows]).max(axis=0), 1e-12)
    As = A / scale
    theta = ca.MX.sym("theta", len(names))
    r = ca.mtimes(ca.DM(As[fit_rows]), theta) - ca.DM(ff[fit_rows] - known)
    sol = least_squares(ca.Function("residual", [theta], [r]), np.zeros(len(names)), np.array(lb) * scale, np.array(ub) * scale)
    est = sol.theta / scale
    std = sol.std / scale
    pred = A @ est + known  # the force predicted with the offset, fitted (a column) or known
    estimates = dict(zip(names, map(float, est)))
    stds = dict(zip(names, map(float, std)))
    if offset is not None:
        estimates["F_coulomb"] = 0.5 * (estimates["F_coulomb_pos"] + estimates["F_coulomb_neg"])
        stds["F_coulomb"] = 0.5 * float(np.hypot(stds["F_coulomb_pos"], stds["F_coulomb_neg"]))
        estimates["offset"], stds["offset"] = float(offset), 0.0
    else:
        warnings.append(
            "F_coulomb is the mean of both directions: the direction asymmetry is not separable "
            "from the offset without a known offset"
        )
    peaks = _breakaway(v[use], ff[use], estimates["offset"], v_stick, dt)
    peaks = peaks[peaks > estimates["F_coulomb"]]
    if len(peaks) >= 3:
        estimates["F_static"] = float(np.median(peaks))
        stds["F_static"] = float(1.2533 * np.std(peaks) / np.sqrt(len(peaks)))
    else:
        estimates["F_static"], stds["F_static"] = float("nan"), float("nan")
        warnings.append(
            f"{len(peaks)} sticking intervals (|v| < {v_stick:g} m/s for {STICK_MIN_DURATION * 1e3:g} ms) "
            "ended in motion: static friction not identified (need 3)"
        )
    order = ["mass", "viscous", "F_coulomb", "F_static", "offset"] + (
        ["F_coulomb_pos", "F_coulomb_neg"] if offset is not None else []
    )
    estimates = {k: estimates[k] for k in order}
    stds = {k: stds[k] for k in order}
    fitted = [k for k in names if k != "offset"]
    warnings += identifiability_warnings(fitted, [estimates[k] for k in fitted], [stds[k] for k in fitted])
    return FitReport(
        method="load",
        estimates=estimates,
        std=stds,
        fit_percent=fit_percent(ff[fit_rows], pred[fit_rows]),
        fit_percent_validation=fit_percent(ff[val_rows], pred[val_rows]) if val_rows.sum() > 20 else None,
        residuals=residual_stats(ff[fit_rows] - pred[fit_rows]),
        iterations=sol.iterations,
        solve_time=sol.solve_time,
        warnings=warnings,
        extra={"samples_fit": int(fit_rows.sum()), "breakaway_events": int(len(peaks)), "cutoff_Hz": cutoff},
    )


def piston_force(log: Log, params: ActuatorParameters) -> np.ndarray:
    """Force on the piston from a one-cylinder log, N (N,): ``force_N``, else P_A A_A - P_B A_B - P_a A_r."""
    if log.force is not None:
        return log.force[:, 0]
    if log.p_A is None or log.p_B is None:
        raise LogError(
            f"{log.source}: the load fit needs a force_N column or both pA_Pa and pB_Pa (chamber pressures)"
        )
    return log.p_A[:, 0] * params.area_A - log.p_B[:, 0] * params.area_B - params.P_atm * params.area_rod


def fit_load_log(log: Log, params: ActuatorParameters, **options) -> FitReport:
    """:func:`fit_load` on a one-cylinder pneumatic log (force from the pressures), end stops excluded."""
    options.setdefault("stroke", (0.0, params.stroke))
    return fit_load(log.t, log.x[:, 0], piston_force(log, params), source=log.source, **options)


def fit_emps(data: EmpsData, cutoff: float = 20.0, v_min: float = 0.01) -> FitReport:
    """The EMPS benchmark's load model from one experiment (force gtau * vir)."""
    return fit_load(data.t, data.q, data.force, cutoff=cutoff, v_min=v_min, source=data.source)


def simulate_emps(data: EmpsData, estimates: dict, pulse_gain: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop simulation of an EMPS experiment with an identified load model.

    The benchmark's controller (description eq. 6): ``vir = kp kv (qg - q) - kv qdot``, with
    qdot the first difference of the 2-tap average of q, saturated at +-10 V; the load
    ``M qdd = gtau vir + pulse_gain pulses - viscous qd - F_c sgn(qd) - offset`` stepped at the
    data's 1 ms by semi-implicit Euler with exact Coulomb sticking (the piston stops when the
    step's momentum is below the static limit F_static dt).

    Returns
    -------
    (q, vir) : ndarrays, shape (N,)
        Simulated position (m) and drive command (V).
    """
    M, Fv, Fc = estimates["mass"], estimates["viscous"], estimates["F_coulomb"]
    Fs = estimates["F_static"] if np.isfinite(estimates.get("F_static", np.nan)) else Fc
    off = estimates["offset"]
    dt = float(np.median(np.diff(data.t)))
    pulses = data.pulses if data.pulses is not None else np.zeros_like(data.t)
    n = len(data.t)
    q, vir = np.empty(n), np.empty(n)
    pos, vel, qf_prev, q_prev = data.q[0], 0.0, data.q[0], data.q[0]
    for k in range(n):
        q[k] = pos
        qf = 0.5 * pos + 0.5 * q_prev
        qdot = (qf - qf_prev) / dt
        qf_prev, q_prev = qf, pos
        u = np.clip(data.kp * data.kv * (data.qg[k] - pos) - data.kv * qdot, -10.0, 10.0)
        vir[k] = u
        drive = data.gtau * u + pulse_gain * pulses[k] - off
        v_free = vel + dt * (drive - Fv * vel) / M
        limit = (Fs if vel == 0.0 else Fc) * dt / M
        vel = 0.0 if abs(v_free) <= limit else v_free - np.sign(v_free) * Fc * dt / M
        pos = pos + dt * vel
    return q, vir


def seal_friction(tests: list[ZillenData], cutoff: float = 5.0, v_min: float = 0.002) -> dict:
    """Seal friction against chamber pressure and velocity from Zillen tests (one per pressure).

    Each test is fitted by :func:`fit_load` with the authors' force balance F = Force - p A;
    then the Coulomb force is regressed on the mean gauge pressure, ``F_c = F_c0 + k_p p``.

    Returns
    -------
    dict
        ``tests``: per file the mean pressure (Pa), the :class:`FitReport` dict; ``F_c0`` (N),
        ``k_p`` (N/Pa) and their standard errors, and the viscous coefficients (N s/m).
    """
    rows = []
    for test in tests:
        report = fit_load(test.t, test.x, test.friction_force, cutoff=cutoff, v_min=v_min, source=test.source)
        rows.append({"source": test.source, "pressure_Pa": float(np.mean(test.p)), "fit": report})
    p = np.array([r["pressure_Pa"] for r in rows])
    fc = np.array([r["fit"].estimates["F_coulomb"] for r in rows])
    out = {"tests": [{"source": r["source"], "pressure_Pa": r["pressure_Pa"], **r["fit"].to_dict()} for r in rows]}
    if len(rows) >= 2:
        if len(rows) > 3:
            (k_p, f0), cov = np.polyfit(p, fc, 1, cov=True)
            std = np.sqrt(np.diag(cov))
        else:  # numpy's scaled covariance needs more points than the line's 2 + 2
            k_p, f0 = np.polyfit(p, fc, 1)
            std = np.full(2, np.nan)
        out.update({"F_c0": float(f0), "F_c0_std": float(std[1]), "k_p": float(k_p), "k_p_std": float(std[0])})
    return out
