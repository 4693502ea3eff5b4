"""The linear model of section 5.2 with the friction function, fitted by output error (5.2.3).

Model, the thesis's fig. 5.8 read from the valve side: a logged valve voltage reaches the
plant (5.23) as the control input it corresponds to through the friction function,

    u(u_valve) = ramp(u_valve - 5 - V_hi) - ramp(5 - V_low - u_valve)   (dead zone, V)
    x''' + 2 zeta w_n x'' + w_n^2 x' = K_v w_n^2 u                         (5.23)

i.e. the inverse of fig. 5.10, with the valve voltages the friction function never produces
(inside the offsets) giving u = 0; ``ramp`` is smoothed over 10 mV so IPOPT sees a C^2
problem. Unknowns: K_v, w_n, zeta, V_hi, V_low and the initial state. The 100 Hz
discretisation is RK4 with four substeps per zero-order-hold sample (w_n h = 0.06 for
w_n = 25 rad/s, far inside RK4's accuracy), and every sample's state is a decision variable
(multiple shooting, :func:`msplab.identification.fitting.shooting_fit`).

The viscous coefficient follows from (5.22) with the prior's mass M: beta = 2 zeta w_n M
(N s/m). The returned :class:`~msplab.models.parameters.LinearParameters` keeps A, P_s and M
and sets the effective total volume V_T = 4 kappa P_s A^2 / (M w_n^2) that reproduces the
fitted w_n through (5.20)-(5.21), so that ``linear_model(params.linear)`` gives back the fitted
w_n and zeta.

Validation. The held-out tail is simulated from the state at the split: the last encoder
reading before it, with the fitted run's velocity and acceleration there. The fitted run's
own end position is not used: it carries the position drift the model accumulated over the
whole fitting window (reported as ``drift_at_split_m``), which would be charged to the
held-out part a second time (on the 45 kg Stribeck rig of ``tests/plants.py``, 14.5 mm:
79 % against 84 %). Its velocity and acceleration are: derivatives read off the quantised
encoder (a Savitzky-Golay end window) start an exactly-modelled log's tail 2-4 mm/s off,
which an integrator turns into millimetres (92 % against 99.9 %).

This beta is the linear model's damping, which lumps the valve's flow-pressure damping with
the piston's viscous friction; it is not the nonlinear model's beta, and w_n is the fit's
stiffness, not (5.21) at the supply pressure (the chambers sit near half supply).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
from scipy.signal import savgol_filter

from msplab.identification.fitting import (
    FitReport,
    fit_percent,
    identifiability_warnings,
    residual_stats,
    shooting_fit,
    simulate_steps,
    solver_problems,
)
from msplab.identification.logs import Log, excitation_warnings
from msplab.models import smooth
from msplab.models.linear import linear_model
from msplab.models.parameters import Parameters
from msplab.twin import ENCODER_STEP, SAMPLE_TIME

EPS_DEAD = 0.01
"""Smoothing width of the friction-function dead zone, V."""
SUBSTEPS = 4
"""RK4 steps per 10 ms sample."""
NAMES = ("Kv", "wn", "zeta", "V_hi", "V_low")
_THETA_SCALE = np.array([1.0, 20.0, 1.0, 1.0, 1.0])
_Z_SCALE = np.array([1.0, 1.0, 10.0])


def control_input(u_valve, V_hi, V_low, eps: float = EPS_DEAD):
    """Control input u (V) a valve voltage (V) corresponds to, the dead zone of the module docstring."""
    return smooth.ramp(u_valve - 5.0 - V_hi, eps) - smooth.ramp(5.0 - V_low - u_valve, eps)


def step_function(dt: float = SAMPLE_TIME, substeps: int = SUBSTEPS) -> ca.Function:
    """``step(z_old[3], z_new[3], u_valve, theta[5]) -> residual[3]`` in scaled units.

    ``z = (x [m], xdot [m/s], xddot / 10 [m/s^2])``; ``theta = (K_v, w_n / 20, zeta, V_hi, V_low)``.
    """
    z_old, z_new = ca.SX.sym("z_old", 3), ca.SX.sym("z_new", 3)
    u_valve, th = ca.SX.sym("u_valve"), ca.SX.sym("theta", 5)
    Kv, wn, zeta, V_hi, V_low = (th[i] * _THETA_SCALE[i] for i in range(5))
    u = control_input(u_valve, V_hi, V_low)
    scale = ca.DM(_Z_SCALE)

    def f(s):
        return ca.vertcat(s[1], s[2], -(wn**2) * s[1] - 2 * zeta * wn * s[2] + Kv * wn**2 * u)

    h = dt / substeps
    s = z_old * scale
    for _ in range(substeps):
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("linear_step", [z_old, z_new, u_valve, th], [z_new - s / scale])


def _initial_states(y: np.ndarray, dt: float) -> np.ndarray:
    """(x, xdot, xddot/10) read off a position record (N,): Savitzky-Golay derivatives."""
    window = min(21, len(y) - (1 - len(y) % 2))
    window = max(window, 5)
    v = savgol_filter(y, window, 3, deriv=1, delta=dt)
    a = savgol_filter(y, window, 3, deriv=2, delta=dt)
    return np.vstack([y, v, a / _Z_SCALE[2]])


def fit_linear(
    log: Log,
    params: Parameters,
    validation_fraction: float = 1.0 / 3.0,
    max_iter: int = 100,
    stroke: float | None = None,
) -> FitReport:
    """Fit K_v, w_n, zeta, V_hi, V_low (and beta by (5.22)) to a one-cylinder log by output error.

    Parameters
    ----------
    log : Log
        One cylinder, ideally the random valve input of 5.2.3 (``experiments.random_valve``).
    params : Parameters
        Prior: start values (``params.linear``) and the mass M for beta.
    validation_fraction : float
        Tail of the log kept out of the fit and simulated from the state at the split (see the
        module docstring).
    max_iter : int
        IPOPT iteration limit.
    stroke : float or None
        Stroke for the excitation checks, m (default the prior's).

    Returns
    -------
    FitReport
        Estimates ``Kv`` (m/(V s)), ``wn`` (rad/s), ``zeta``, ``V_hi``, ``V_low`` (V), ``beta``
        (N s/m) with standard errors; ``params`` carries them (see the module docstring).
        ``extra``: ``samples_fit``, ``samples_validation``; ``drift_at_split_m`` and
        ``state_at_split`` (x m, xdot m/s, xddot m/s^2) of the validation; ``cov_wn_zeta``, the
        covariance of w_n and zeta (rad/s), which with their errors gives beta's by the delta
        method; ``stage1``: the estimates (w_n and zeta held at the prior), iterations, solve
        time (s) and status of the first stage, stage 2's start (``iterations`` and
        ``solve_time`` of the report are the two stages' sums).
    """
    stroke = stroke or params.actuator.stroke
    warnings = excitation_warnings(log, min_duration=3.0, stroke=stroke)
    N = len(log.t)
    n_fit = int(round(N * (1.0 - validation_fraction)))
    if not 20 <= n_fit <= N:
        raise ValueError(f"validation_fraction = {validation_fraction!r} leaves {n_fit} of {N} samples to fit")
    dt = float(np.median(np.diff(log.t)))
    y, u = log.x[:, 0], log.u_valve[:, 0]
    step = step_function(dt)
    lin = params.linear
    model0 = linear_model(lin)
    theta0 = np.array([lin.Kv, model0.wn, model0.zeta, lin.V_hi, lin.V_low]) / _THETA_SCALE
    lb = np.array([0.02, 5.0, 0.02, 0.0, 0.0]) / _THETA_SCALE
    ub = np.array([5.0, 200.0, 10.0, 3.0, 3.0]) / _THETA_SCALE
    z_guess = _initial_states(y[:n_fit], dt)
    sigma = np.array([ENCODER_STEP / np.sqrt(12.0)])
    bounds_z = (np.array([-1.0, -5.0, -50.0]), np.array([stroke + 1.0, 5.0, 50.0]))
    # Stage 1 holds w_n and zeta at the prior: K_v and the offsets set the drift, which is what
    # keeps the trajectory near the data; stage 2 frees everything from there.
    stage1 = shooting_fit(
        step, u[None, : n_fit - 1], y[None, :n_fit], [0], sigma, theta0, (lb, ub), z_guess, bounds_z,
        max_iter=max_iter, covariance=False, fixed=np.array([False, True, True, False, False]),
    )
    sol = shooting_fit(
        step, u[None, : n_fit - 1], y[None, :n_fit], [0], sigma, stage1.theta, (lb, ub), stage1.z,
        bounds_z, max_iter=max_iter,
    )
    sol.iterations += stage1.iterations
    sol.solve_time += stage1.solve_time
    theta = sol.theta * _THETA_SCALE
    cov = sol.cov[:5, :5] * np.outer(_THETA_SCALE, _THETA_SCALE)
    std = np.sqrt(np.diag(cov))
    Kv, wn, zeta, V_hi, V_low = theta
    M = lin.mass
    beta = 2.0 * zeta * wn * M
    # delta method over (w_n, zeta) only: another parameter's infinite variance (a direction the
    # log does not identify) must not turn beta's error into 0 * inf = NaN
    grad = 2.0 * M * np.array([zeta, wn])
    beta_std = float(np.sqrt(grad @ cov[1:3, 1:3] @ grad))
    # the covariance of w_n and zeta that goes into it: a near-singular J^T J leaves its two
    # entries unequal by its rounding (1e-9 relative for a log that leaves V_low open)
    cov_wn_zeta = 0.5 * (cov[1, 2] + cov[2, 1])

    x_fit = sol.z[0]
    fit = fit_percent(y[:n_fit], x_fit)
    validation = None
    drift = float(x_fit[-1] - y[n_fit - 1])
    z_split = sol.z[:, -1].copy()
    z_split[0] = y[n_fit - 1]  # the position read at the split; the fitted run's velocity and acceleration
    if n_fit < N - 1:
        z_val = simulate_steps(step, z_split, u[None, n_fit - 1 : N - 1], sol.theta)
        validation = fit_percent(y[n_fit:], z_val[0, 1:])
    warnings += identifiability_warnings(NAMES, theta, std)

    k = M * wn**2
    volume_total = 4.0 * lin.kappa * lin.P_supply * lin.area**2 / k
    fitted = dataclasses.replace(
        params,
        linear=dataclasses.replace(lin, Kv=float(Kv), V_hi=float(V_hi), V_low=float(V_low), beta=float(beta), volume_total=float(volume_total)),
        control=dataclasses.replace(params.control, V_hi=float(V_hi), V_low=float(V_low)),
        name=f"linear fit of {log.source}",
    )
    return FitReport(
        method="linear",
        estimates=dict(zip(NAMES, map(float, theta))) | {"beta": float(beta)},
        std=dict(zip(NAMES, map(float, std))) | {"beta": beta_std},
        fit_percent=fit,
        fit_percent_validation=validation,
        residuals=residual_stats(y[:n_fit] - x_fit),
        iterations=sol.iterations,
        solve_time=sol.solve_time,
        warnings=warnings,
        params=fitted,
        extra={"samples_fit": n_fit, "samples_validation": N - n_fit, "drift_at_split_m": drift,
               "state_at_split": [float(v) for v in z_split * _Z_SCALE], "cov_wn_zeta": float(cov_wn_zeta),
               "stage1": {"estimates": dict(zip(NAMES, map(float, stage1.theta * _THETA_SCALE))),
                          "iterations": stage1.iterations, "solve_time": stage1.solve_time, "status": stage1.status}},
        bounds={name: (float(lo), float(hi)) for name, lo, hi in zip(NAMES, lb * _THETA_SCALE, ub * _THETA_SCALE)},
        status=sol.status,
        problems=solver_problems(sol.status, sol.iterations),
    )
