"""The nonlinear grey-box actuator model (section 5.1) fitted to a log by multiple shooting.

Unknowns: the valve constant C_v (m/V), static and Coulomb friction F_sf, F_df (N), the viscous
coefficient beta (N s/m), the moving mass M (kg), and the initial state (x0, v0 and the chamber
pressures p_A0, p_B0 that the thesis had to guess, 5.1.4). Everything else is the prior's
:class:`~msplab.models.parameters.ActuatorParameters` (the valve dead band included); the supply
pressure is the log's ``ps_Pa`` column if it has one, else the prior's P_s.

Discretisation: the twin's own scheme (:func:`msplab.twin.actuator_step`: implicit Euler,
``substeps`` steps per 10 ms sample, default 5, h = 2 ms, Moreau's stick-slip), with the free
parameters symbolic. Multiple shooting is lifted to every step: each step's state is a
decision variable and the implicit-Euler residual of each step is an equality constraint, an
SX expression (no rootfinder inside the NLP; measurements sit on every ``substeps``-th node).
IPOPT runs with the constrained Gauss-Newton Hessian until that converges or cycles, then with
the exact Hessian (below). A 15 s window at 2 substeps is 3000
steps, 12,000 states; an iteration costs about a third of the one-node-per-sample form with
the steps solved by a rootfinder inside each interval, which this replaced (2.9 s against
17 s of process time on the 9 s twin log of ``tests/test_ident_fits.py``).
Friction is the stick-slip clamp of :mod:`msplab.models.piston`, rounded over
:data:`ROUNDING` (0.5 N) in the fit instead of the twin's 0.05 N: with every step free, IPOPT
chatters across the sharper stick/slip corner of a foreign rig's log and does not converge
(300 iterations on the LuGre rig of ``tests/plants.py``, where 0.5 N converges in 45), and on
the twin's own log the estimates stay within 0.6 standard errors of the truth, as with 0.05 N.
The stick-slip law is chosen over the ``smooth`` (Brown-McPhee) form because the smooth law
has no true sticking: under the sub-static forces that hold the piston still between the
random levels it creeps, and over a minute the creep biases C_v and the friction against data
that stick. The step matters for friction: the Moreau law's sticking impulse M v / h scales
with h, so the model must step as the data's source does (h = 5 ms biased F_coulomb by +20 %
to +56 % on a twin log made at 2 ms).

Why the fit ran to its limits, and the Hessian (the 15 s window of the 60 s logs of
``benchmarks/bench_identification.py``, 2 substeps): with the Gauss-Newton Hessian alone, on
the far twin IPOPT holds the objective within 0.3 % from iteration 20 on while its constraint
violation stays at 1e-3 to 1e-1, all of it in the velocity of a few steps at stick/slip
corners (8 steps over 1e-3 m/s after 60 iterations, the largest 0.054 m/s), until its limit.
Gauss-Newton drops the constraints' curvature weighted by their multipliers; at the rounded
clamp's corner that curvature is of order 1/``rounding``, and the multipliers are large where
the model misses the data (1/2 chi^2 = 8.3e4 over 4,500 residuals there), so every step
overshoots a corner. The exact Hessian converges there (70 iterations from the data's start,
``Solve_Succeeded``), but on the LuGre rig (position only) it starts with an inertia
regularisation of 1e7-1e8 and crawls (3 iterations in 60 s of process time), where
Gauss-Newton converges. So :data:`HESSIAN` is ``"switch"``: Gauss-Newton until it converges
or cycles (:data:`~msplab.identification.fitting.CYCLING`), then exact from its last iterate.
Far twin: 37 + 22 iterations, 22 s of process time, ``Solve_Succeeded``, the estimates of the
exact run from the start to 6 digits (before: 835 iterations to the 120 s budget); LuGre rig:
91 Gauss-Newton iterations, 14 s, ``Solve_Succeeded``, validation 91.1 %, supply 5.11 bar
against 5.0 (before: 819 iterations, ``Error_In_Step_Computation``). :data:`TOL` is 1e-4 on
IPOPT's scaled KKT error, not 1e-8: on the LuGre rig Gauss-Newton reaches a KKT point at
iteration 91 (scaled error 2.1e-5, objective constant to 8 digits over its last 6 iterations),
and with a tolerance of 1e-5 or 1e-8 it does not stop there but steps off into points that
violate the model (objective 1.3e3 to 6e3 at violations of 2e-3 to 3e-2, with restoration
phases) until its limit; on the far twin
the estimates at 1e-4 are those at 1e-8 to 6 significant digits and the objective to 5e-7
(one standard error moves it by 1/2). A homotopy that solves with the clamp rounded over 5 N
(or 10 N, then 2 N) and warm-starts the 0.5 N fit from it was measured before the switch, on
the heavy Stribeck rig of ``tests/plants.py``: its wide stages stopped at 300 iterations too
(supply 9.35 bar either way, against 8.5), so it is not kept.
There the model does not describe the log to its noise (position residuals 1.8 mm RMS
against the encoder's 0.11 mm, lag-1 autocorrelation 0.99: another valve law, ISO 6358,
and another friction law than the model's), and the Gauss-Newton standard errors, which
assume white residuals, are far too small (P_supply 9.34 +- 0.05 bar against 8.5);
:func:`correlation_warnings` says so in the report, with the errors scaled 13 times
(+- 0.58 bar).

Measurements: position (weight 1 / encoder resolution) and, when the log has them, both chamber
pressures (weight 1 / ``pressure_sigma``). From position alone the friction forces barely
change the motion (the valve sets the velocity; friction only shifts the chamber pressures),
and the Gauss-Newton errors say so; with logged pressures the force balance pins them down.
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np
from scipy.signal import savgol_filter

from msplab.identification.fitting import (
    CONVERGED,
    OVER_BUDGET,
    FitReport,
    fit_percent,
    identifiability_warnings,
    residual_stats,
    shooting_fit,
    simulate_steps,
    solver_problems,
)
from msplab.identification.logs import Log, excitation_warnings
from msplab.models.actuator import equilibrium_pressures
from msplab.models.parameters import Parameters
from msplab.twin import ENCODER_STEP, actuator_step

FREE = ("Cv", "F_static", "F_coulomb", "beta", "mass")
"""Estimated actuator parameters by default, in the order of ``theta``."""
VALVE = ("u_overlap", "u_null", "u_edge")
"""The valve's dead band: overlap (V), null offset (V) and edge rounding (V), added by ``valve=True``."""
SUPPLY = "P_supply"
"""Name of the supply pressure (Pa) when it is fitted."""
BOUNDS = {
    "Cv": (1e-5, 2e-2), "F_static": (0.0, 500.0), "F_coulomb": (0.0, 300.0), "beta": (0.0, 1e4),
    "mass": (0.5, 400.0), "u_overlap": (0.0, 2.0), "u_null": (-0.5, 0.5), "u_edge": (0.0, 0.6),
    SUPPLY: (2.0e5, 1.2e6),
}
"""Bounds of every parameter the fit can estimate (SI; V for the valve)."""
SCALE_FLOOR = {"u_null": 0.1, "u_edge": 0.1, "u_overlap": 0.1, "F_static": 1.0, "F_coulomb": 1.0, "beta": 10.0}
"""Smallest scale (units of the parameter) of a decision variable whose start value is near 0."""
ROUNDING = 0.5
"""Width over which the fit's stick-slip friction clamp is rounded, N (the model's ``F_round``)."""
CORRELATED = 3.0
"""Factor by which white-residual standard errors understate the uncertainty (AR(1) residuals,
``sqrt((1 + rho) / (1 - rho))``) above which the report warns that the model misses the log."""
HESSIAN = "switch"
"""IPOPT's Lagrangian Hessian in the fit (:data:`~msplab.identification.fitting.HESSIANS`): Gauss-Newton,
then exact once Gauss-Newton cycles (module docstring)."""
TOL = 1e-4
"""IPOPT's tolerance on its scaled KKT error (module docstring)."""
START_FACTORS = (1.0, 0.7, 1.4)
"""Multi-start: the factors on C_v and the friction forces of each start, in order (``starts``)."""
_Z_SCALE = np.array([1.0, 1.0, 1.0e5, 1.0e5])


def step_function(params, substeps: int = 5, free=FREE, scale=None, friction: str = "stick-slip", fit_supply: bool = False) -> ca.Function:
    """``step(z_old[4], z_new[4], u[2], theta[n]) -> residual[4]`` of one implicit-Euler step
    (h = 10 ms / ``substeps``) of the twin (:func:`msplab.twin.actuator_step`), as SX.

    The residual is zero on the twin's step, in the fit's scaling:
    ``z = (x [m], xdot [m/s], p_A [bar], p_B [bar])``, ``u = (u_valve [V], p_supply [bar])``,
    ``theta`` = the ``free`` parameters (ActuatorParameters fields, then ``P_supply`` when
    ``fit_supply``, which replaces ``u[1]``) divided by ``scale`` (default their values in
    ``params``).
    """
    free = tuple(free)
    residual = actuator_step(params, free, substeps, friction)
    names = free + ((SUPPLY,) if fit_supply else ())
    if scale is None:
        scale = [getattr(params, n) for n in names]
    n = len(names)
    z_old, z_new, u, th = ca.SX.sym("z_old", 4), ca.SX.sym("z_new", 4), ca.SX.sym("u", 2), ca.SX.sym("theta", n)
    phys = th * ca.DM(list(scale))
    supply = phys[n - 1] if fit_supply else u[1] * 1e5
    z_scale = ca.DM(_Z_SCALE)
    r = residual(z_new * z_scale, ca.vertcat(z_old * z_scale, u[0], supply, phys[: len(free)]))
    return ca.Function("nonlinear_step", [z_old, z_new, u, th], [r])


def correlation_warnings(residuals: dict, est_std: dict) -> list[str]:
    """A warning when the position residuals are so correlated that the standard errors mislead.

    The Gauss-Newton standard errors assume white residuals. With lag-1 autocorrelation
    ``rho`` (an AR(1) model of the residuals) they understate the uncertainty by about
    ``sqrt((1 + rho) / (1 - rho))``; past :data:`CORRELATED` the model does not describe the
    log to its noise (another valve or friction law than the rig's) and the warning gives the
    estimates with their standard errors scaled by that factor.

    Parameters
    ----------
    residuals : dict
        :func:`~msplab.identification.fitting.residual_stats` of the position residuals (m).
    est_std : dict of str to (float, float)
        Estimate and standard error of each fitted parameter (SI; V for the valve).
    """
    rho = residuals["lag1"]
    factor = float(np.sqrt((1.0 + rho) / max(1.0 - rho, 1e-12)))
    if not factor >= CORRELATED:  # also no lag-1 estimate (NaN: constant residuals)
        return []
    scaled = ", ".join(f"{n} {v:.4g} +- {factor * e:.2g}" for n, (v, e) in est_std.items())
    return [
        f"the position residuals are correlated (lag-1 autocorrelation {rho:.3f}, RMS "
        f"{1e3 * residuals['std']:.3g} mm against the encoder's {1e3 * ENCODER_STEP / np.sqrt(12.0):.3g} mm): "
        f"the model does not describe this log to its noise, so the standard errors understate the "
        f"uncertainty about {factor:.0f} times and a bias of that size can hide in the estimates; scaled: {scaled}"
    ]


def fit_nonlinear(
    log: Log,
    params: Parameters,
    substeps: int = 5,
    validation_fraction: float = 1.0 / 3.0,
    pressure_sigma: float = 2000.0,
    max_iter: int = 300,
    budget: float = 120.0,
    valve: bool = False,
    friction: str = "stick-slip",
    supply: float | None = None,
    fit_mass: bool = True,
    starts: int = 1,
    fit_seconds: float | None = None,
    rounding: float = ROUNDING,
) -> FitReport:
    """Fit C_v, F_static, F_coulomb, beta, mass and the initial pressures to a one-cylinder log.

    Parameters
    ----------
    log : Log
        One cylinder; random valve input (5.1.4) is the design it is meant for.
    params : Parameters
        Prior (start values and every fixed parameter).
    substeps : int
        Implicit-Euler steps per 10 ms sample (a whole number >= 1).
    validation_fraction : float
        Tail kept out of the fit and simulated from the fitted state at the split.
    pressure_sigma : float
        Pressure-sensor standard deviation used as weight, Pa.
    max_iter : int
        IPOPT iteration limit.
    budget : float
        Wall-time budget of all solver runs together (their construction included), s: past it
        the fit stops with the best iterate it has, reported as not identified (status
        ``Time_Budget_Exceeded``). Must be > 0 (``inf``: no limit); the first start always runs,
        stopped at once by a spent budget.
    valve : bool
        Also estimate the valve's dead band (:data:`VALVE`), started from ``params``.
    friction : str
        Friction law of the model, ``"stick-slip"`` (the twin's, with its Stribeck fall from
        static to Coulomb) or ``"smooth"`` (:mod:`msplab.models.piston`); reported.
    supply : float or None
        Supply pressure, Pa: given (used as is), or None to use the log's ``ps_Pa`` column, or
        when the log has none, to fit it from ``params.actuator.P_supply``.
    fit_mass : bool
        Estimate the moving mass (else it is the prior's, as a user who weighed it gives it).
    fit_seconds : float or None
        Fit only the first ``fit_seconds`` (s) of the log, at most the part before the
        validation tail; everything after the fitted window is held out and simulated.
    rounding : float
        Rounding of the stick-slip friction clamp, N (module docstring); the returned
        parameter set carries it as ``F_round``.
    starts : int
        Most starts of a multi-start (a whole number from 1 to 3): the first from ``params``;
        while a start fails (its solver neither converges nor runs out of budget) the next
        scales C_v and the friction forces by 0.7, then 1.4 (a fourth start would repeat the
        first, and IPOPT is deterministic). A converged start is kept over one that stopped
        unconverged (whose iterate need not satisfy the model's steps, so its objective is no
        comparison); among starts alike in that, the best objective.

    Returns
    -------
    FitReport
        ``Cv`` (m/V), ``F_static``, ``F_coulomb`` (N), ``beta`` (N s/m), ``mass`` (kg), ``pA0``,
        ``pB0`` (Pa) with standard errors; ``params`` with the estimates in ``actuator``, or None
        (and not identified, the reason in ``problems``) where F_coulomb > F_static or the mass is
        not above the load's.
    """
    if not (np.isfinite(rounding) and rounding > 0):
        raise ValueError(f"rounding = {rounding!r} N: must be finite and > 0")
    if not budget > 0:
        raise ValueError(f"budget = {budget!r} s: must be > 0 (inf: no limit)")
    if not (int(substeps) == substeps >= 1 and int(starts) == starts >= 1):
        raise ValueError(f"substeps = {substeps!r}, starts = {starts!r}: each must be a whole number >= 1")
    if starts > len(START_FACTORS):  # a further start would repeat one: the same solve again
        factors = ", ".join(map(str, START_FACTORS))
        raise ValueError(f"starts = {starts!r}: at most {len(START_FACTORS)} (start factors {factors}; a further start repeats one)")
    act = dataclasses.replace(params.actuator, F_round=float(rounding))
    warnings = excitation_warnings(log, min_duration=3.0, stroke=act.stroke)
    N = len(log.t)
    n_fit = int(round(N * (1.0 - validation_fraction)))
    if not 20 <= n_fit <= N:
        raise ValueError(f"validation_fraction = {validation_fraction!r} leaves {n_fit} of {N} samples to fit")
    dt = float(np.median(np.diff(log.t)))
    if fit_seconds is not None:
        if not (np.isfinite(fit_seconds) and fit_seconds > 0):
            raise ValueError(f"fit_seconds = {fit_seconds!r}: must be finite and > 0")
        n_fit = max(min(n_fit, int(round(fit_seconds / dt))), 20)
    y = log.x[:, 0]
    fit_supply = supply is None and log.p_supply is None
    if supply is not None:
        ps = np.full(N, float(supply))
    else:
        ps = log.p_supply if log.p_supply is not None else np.full(N, act.P_supply)
    free = tuple(n for n in FREE if fit_mass or n != "mass") + (VALVE if valve else ())
    names_theta = free + ((SUPPLY,) if fit_supply else ())
    start_values = np.array([getattr(act, n) for n in names_theta], float)
    scale = np.maximum(np.abs(start_values), [SCALE_FLOOR.get(n, 1e-12) for n in names_theta])
    substeps = int(substeps)
    step = step_function(act, substeps, free, scale, friction, fit_supply)
    has_p = log.p_A is not None and log.p_B is not None

    def inputs(a: int, b: int) -> np.ndarray:
        """Inputs of the steps of samples a..b-1, shape (2, substeps (b - a)): valve (V) and supply (bar)."""
        return np.repeat(np.vstack([log.u_valve[a:b, 0], ps[a:b] / 1e5]), substeps, axis=1)

    Y = [y[:n_fit]]
    if has_p:
        Y += [log.p_A[:n_fit, 0] / 1e5, log.p_B[:n_fit, 0] / 1e5]
    Y = np.vstack(Y)
    outputs = [0, 2, 3] if has_p else [0]
    sigma = np.array([ENCODER_STEP / np.sqrt(12.0)] + [pressure_sigma / 1e5] * (2 if has_p else 0))

    # States read off the data: the reading; its velocity, the slope of the least-squares
    # quadratic over 21 samples (Savitzky-Golay; the longest odd window of a shorter fit,
    # 19 at the least as n_fit >= 20); the logged pressures, else the load-balancing pair.
    window = min(21, n_fit - (1 - n_fit % 2))
    v = savgol_filter(y[:n_fit], window, 2, deriv=1, delta=dt)
    if has_p:
        pA, pB = log.p_A[:n_fit, 0], log.p_B[:n_fit, 0]
    else:
        pA0, pB0 = equilibrium_pressures(dataclasses.replace(act, P_supply=float(np.mean(ps))))
        pA, pB = np.full(n_fit, pA0), np.full(n_fit, pB0)
    fine = np.arange((n_fit - 1) * substeps + 1) / substeps  # step nodes, in samples
    samples = np.arange(n_fit)
    z_guess = np.vstack([np.interp(fine, samples, row) for row in (y[:n_fit], v, pA / 1e5, pB / 1e5)])
    Y_nodes = np.full((len(Y), len(fine)), np.nan)
    Y_nodes[:, ::substeps] = Y
    lb = np.array([BOUNDS[n][0] for n in names_theta]) / scale
    ub = np.array([BOUNDS[n][1] for n in names_theta]) / scale
    theta0 = np.clip(start_values / scale, lb, ub)
    p_lo, p_hi = 0.5 * act.P_atm / 1e5, 1.5 * max(float(np.max(ps)), BOUNDS[SUPPLY][1] if fit_supply else 0.0) / 1e5
    z_bounds = (np.array([-0.05, -5.0, p_lo, p_lo]), np.array([act.stroke + 0.05, 5.0, p_hi, p_hi]))
    started = time.perf_counter()
    deadline = started + budget
    sol, tried = None, []
    for k in range(int(starts)):
        factor = START_FACTORS[k]
        start = theta0.copy()
        for i, n in enumerate(names_theta):
            if n in ("Cv", "F_static", "F_coulomb"):
                start[i] = np.clip(start[i] * factor, lb[i], ub[i])
        left = deadline - time.perf_counter()
        if k and left <= 0:  # the first start always runs (a spent budget stops it at once)
            break
        trial = shooting_fit(
            step, inputs(0, n_fit - 1), Y_nodes, outputs, sigma, start, (lb, ub), z_guess, z_bounds,
            max_iter=max_iter, tol=TOL, budget=left, hessian=HESSIAN,
        )
        objective = 0.5 * float(np.dot(trial.residual, trial.residual)) if trial.residual.size else np.inf
        tried.append({
            "start_factor": factor, "objective": objective, "status": trial.status, "iterations": trial.iterations,
            "gauss_newton_iterations_before_exact": trial.switched,
        })
        rank = (trial.status not in CONVERGED, objective)
        if sol is None or rank < best_rank:
            sol, best_rank = trial, rank
        if trial.status in CONVERGED or trial.status == OVER_BUDGET:
            break
    iterations = sum(t["iterations"] for t in tried)
    solve_time = time.perf_counter() - started
    theta = sol.theta * scale
    std = sol.std * np.concatenate([scale, _Z_SCALE])
    names = list(names_theta) + ["x0", "v0", "pA0", "pB0"]
    values = np.concatenate([theta, sol.z[:, 0] * _Z_SCALE])

    x_fit = sol.z[0, ::substeps]
    fit = fit_percent(y[:n_fit], x_fit)
    residuals = residual_stats(y[:n_fit] - x_fit)
    warnings += correlation_warnings(residuals, est_std={n: (values[names.index(n)], std[names.index(n)]) for n in names_theta})
    validation = None
    if n_fit < N - 1:
        z_val = simulate_steps(step, sol.z[:, -1], inputs(n_fit - 1, N - 1), sol.theta)
        validation = fit_percent(y[n_fit:], z_val[0, substeps::substeps])
    report_names = list(names_theta) + ["pA0", "pB0"]
    keep = [names.index(n) for n in report_names]
    warnings += identifiability_warnings(report_names, values[keep], std[keep])
    est = dict(zip(names_theta, map(float, theta)))
    mass = est.get("mass", act.mass)
    fitted = None
    problems = solver_problems(sol.status, iterations)
    if est["F_coulomb"] <= est["F_static"] and mass > act.mass_load:
        changes = {n: v for n, v in est.items() if n not in ("mass",)}
        changes["mass_piston"] = mass - act.mass_load
        if fit_supply or supply is not None:
            changes[SUPPLY] = float(est.get(SUPPLY, supply if supply is not None else act.P_supply))
        fitted = dataclasses.replace(
            params, actuator=dataclasses.replace(act, **changes), name=f"nonlinear fit of {log.source}"
        )
    else:
        problems.append(
            f"the estimates (F_coulomb {est['F_coulomb']:.3g} N, F_static {est['F_static']:.3g} N, mass {mass:.3g} kg) "
            "do not form a valid parameter set: no parameter set returned"
        )
    return FitReport(
        method="nonlinear",
        estimates={n: float(values[names.index(n)]) for n in report_names},
        std={n: float(std[names.index(n)]) for n in report_names},
        fit_percent=fit,
        fit_percent_validation=validation,
        residuals=residuals,
        iterations=iterations,
        solve_time=solve_time,
        warnings=warnings,
        params=fitted,
        bounds={n: BOUNDS[n] for n in names_theta},
        status=sol.status,
        problems=problems,
        extra={
            "substeps": substeps, "friction": friction, "rounding_N": float(rounding),
            "valve_dead_band_fitted": bool(valve),
            "supply": "fitted" if fit_supply else ("given" if supply is not None else "logged"),
            "budget_s": float(budget), "starts": tried,
            "pressures_used": has_p, "samples_fit": n_fit, "samples_validation": N - n_fit,
        },
    )
