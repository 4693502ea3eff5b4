"""Least-squares machinery shared by the fits: IPOPT, multiple shooting, Gauss-Newton errors, reports.

Two problem shapes:

:func:`least_squares`
    ``min 1/2 ||r(theta)||^2`` over bounded parameters (the piston-load fit).
:func:`shooting_fit`
    Output-error fitting of a discrete-time model written as a step residual
    ``step(z_k, z_{k+1}, u_k, theta) = 0`` (explicit or implicit), every state ``z_k`` a
    decision variable (multiple shooting over one-sample intervals; with an implicit step it is
    a collocation/full discretisation). The initial state is free. Starting from states read
    off the data keeps an integrating, lightly damped plant from drifting away during the
    iterations, which single shooting cannot avoid.

Standard errors come from the Gauss-Newton Hessian ``J^T J``: for the shooting fits ``J`` is
the sensitivity of the weighted residuals to (theta, z_0) through the model, obtained from the
constraint Jacobian by the implicit-function theorem (``dz/dp = -G_z^{-1} G_p``), so it is the
single-shooting Jacobian at the solution. With ``s^2 = ||r||^2 / (m - n_p)`` the covariance is
``s^2 (J^T J)^{-1}``. The residuals of a fit to quantised, filtered or slightly mis-modelled
data are correlated in time, so these errors are a lower bound: they show what the data can
and cannot pin down (and shrink as the log grows), not a calibrated confidence interval.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from msplab.models.parameters import Parameters

POORLY_IDENTIFIED = 0.5
"""Relative standard error above which a parameter is reported as not identified by the data."""
MIN_VALIDATION = 50.0
"""Held-out validation fit (percent) below which a fit is reported as not identified."""
AT_BOUND = 1e-3
"""An estimate closer to a bound than this fraction of the bound interval sits on the bound."""
LIMIT_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")
"""IPOPT return statuses of a solver stopped by a limit, not by convergence."""


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """Fit in percent, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` (NRMSE fit; 100 is perfect).

    ``y`` and ``yhat`` have the same shape (N,) or (N, n); NaN entries of ``y`` are ignored.
    """
    y, yhat = np.asarray(y, float), np.asarray(yhat, float)
    ok = np.isfinite(y)
    spread = np.linalg.norm(y[ok] - y[ok].mean())
    if spread == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y[ok] - yhat[ok]) / spread))


def residual_stats(r: np.ndarray) -> dict[str, float]:
    """Mean, standard deviation, largest magnitude and lag-1 autocorrelation of residuals ``r`` (N,)."""
    r = np.asarray(r, float).ravel()
    r = r[np.isfinite(r)]
    d = r - r.mean()
    lag1 = float(np.dot(d[1:], d[:-1]) / np.dot(d, d)) if len(r) > 2 and np.dot(d, d) > 0 else float("nan")
    return {"mean": float(r.mean()), "std": float(r.std()), "max_abs": float(np.abs(r).max()), "lag1": lag1}


@dataclass
class FitReport:
    """What a fit found and how well (units: SI and volts).

    Attributes
    ----------
    method : str
        ``step``, ``ramp``, ``linear``, ``nonlinear`` or ``load``.
    estimates, std : dict of str to float
        Estimates and their standard errors by name (``Kv``, ``V_hi``, ...).
    fit_percent : float or None
        Fit (see :func:`fit_percent`) on the data used to fit.
    fit_percent_validation : float or None
        Fit on data not used to fit.
    residuals : dict
        :func:`residual_stats` of the fit residual (output units, m or N).
    iterations : int
        Solver iterations (0 for closed-form estimates).
    solve_time : float
        Solver wall time, s.
    warnings : list of str
        What the data could not identify, with numbers.
    params : Parameters or None
        The parameter set with the estimates written in.
    extra : dict
        Method-specific details (fitted trajectories are not kept here).
    bounds : dict of str to (float, float)
        Bounds the solver kept each estimate in (same units as the estimate).
    status : str
        Solver return status ('' for closed-form estimates).
    problems : list of str
        Reasons found by the fit itself why it cannot be trusted (see :attr:`reasons`).
    """

    method: str
    estimates: dict[str, float]
    std: dict[str, float]
    fit_percent: float | None = None
    fit_percent_validation: float | None = None
    residuals: dict[str, float] = field(default_factory=dict)
    iterations: int = 0
    solve_time: float = 0.0
    warnings: list[str] = field(default_factory=list)
    params: Parameters | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    status: str = ""
    problems: list[str] = field(default_factory=list)

    @property
    def reasons(self) -> list[str]:
        """Why the fit is not identified: held-out validation under :data:`MIN_VALIDATION` %, a
        solver stopped by a limit, an estimate on its bound, or the fit's own ``problems``."""
        out = list(self.problems)
        if self.fit_percent_validation is not None and not self.fit_percent_validation >= MIN_VALIDATION:
            out.append(f"held-out validation fit {self.fit_percent_validation:.1f} % is below {MIN_VALIDATION:g} %")
        if self.status in LIMIT_STATUSES or self.status == OVER_BUDGET:
            out.append(f"the solver stopped at a limit ({self.status}) after {self.iterations} iterations")
        for name, (lo, hi) in self.bounds.items():
            value = self.estimates.get(name)
            if value is None or not np.isfinite(value):
                continue
            tol = AT_BOUND * (hi - lo)
            if value <= lo + tol or value >= hi - tol:
                out.append(f"{name} = {value:.4g} sits on its bound [{lo:g}, {hi:g}]")
        return out

    @property
    def identified(self) -> bool:
        """True when :attr:`reasons` is empty."""
        return not self.reasons

    def to_dict(self) -> dict[str, Any]:
        """Flat JSON form: each estimate with its ``_std`` twin, then the fit figures."""
        out: dict[str, Any] = {"method": self.method}
        for name, value in self.estimates.items():
            out[name] = _finite_or_none(value)
            out[f"{name}_std"] = _finite_or_none(self.std.get(name, float("nan")))
        out["fit_percent"] = _finite_or_none(self.fit_percent)
        out["fit_percent_validation"] = _finite_or_none(self.fit_percent_validation)
        out["residuals"] = {k: _finite_or_none(v) for k, v in self.residuals.items()}
        out["iterations"] = self.iterations
        out["solve_time_s"] = self.solve_time
        out["warnings"] = list(self.warnings)
        out["identified"] = self.identified
        out["reasons"] = self.reasons
        out["bounds"] = {k: [float(lo), float(hi)] for k, (lo, hi) in self.bounds.items()}
        if self.status:
            out["solver_status"] = self.status
        out.update(self.extra)
        return out

    def summary(self) -> str:
        """A few human-readable lines."""
        lines = [f"{self.method} fit ({self.iterations} iterations, {self.solve_time:.2f} s)"]
        for name, value in self.estimates.items():
            std = self.std.get(name, float("nan"))
            bound = f"   bounds [{self.bounds[name][0]:g}, {self.bounds[name][1]:g}]" if name in self.bounds else ""
            lines.append(f"  {name:>12} = {value:.6g}  +- {std:.2g}{bound}")
        if self.fit_percent is not None:
            lines.append(f"  fit {self.fit_percent:.1f} %")
        if self.fit_percent_validation is not None:
            lines.append(f"  validation fit {self.fit_percent_validation:.1f} %")
        lines += [f"  warning: {w}" for w in self.warnings]
        reasons = self.reasons
        if reasons:
            lines.append(f"  NOT IDENTIFIED ({self.method}): " + "; ".join(reasons))
        return "\n".join(lines)


def _finite_or_none(value):
    if value is None:
        return None
    value = float(value)
    return value if np.isfinite(value) else None


def identifiability_warnings(names, values, stds, threshold: float = POORLY_IDENTIFIED) -> list[str]:
    """One warning per estimate whose relative standard error exceeds ``threshold``."""
    out = []
    for name, value, std in zip(names, values, stds):
        if not np.isfinite(std) or abs(std) > threshold * max(abs(value), 1e-12):
            rel = "infinite" if not np.isfinite(std) else f"{100 * std / max(abs(value), 1e-12):.0f} %"
            out.append(f"{name} is not identified by this log: standard error {std:.3g} ({rel} of {value:.4g})")
    return out


def _to_scipy(dm: ca.DM) -> sp.csc_matrix:
    rows, cols = dm.sparsity().get_triplet()
    return sp.csc_matrix((np.asarray(dm.nonzeros(), float), (rows, cols)), shape=dm.shape)


def _covariance(J: np.ndarray, r: np.ndarray, m: int) -> np.ndarray:
    """``s^2 (J^T J)^{-1}`` with ``s^2 = ||r||^2 / (m - n)``; singular directions get inf."""
    n = J.shape[1]
    s2 = float(np.dot(r, r)) / max(m - n, 1)
    H = J.T @ J
    try:
        cov = s2 * np.linalg.inv(H)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov = s2 * np.linalg.pinv(H)
        null = np.abs(np.diag(H)) < 1e-14 * max(np.abs(np.diag(H)).max(), 1e-300)
        cov[null, :] = np.inf
        cov[:, null] = np.inf
    return cov


STALL_WINDOW = 10
"""Iterations over which a stalled objective is judged (see :class:`_Stall`)."""
STALL_CHI2 = 0.01
"""Spread of the objective 1/2 chi^2 over :data:`STALL_WINDOW` iterations that counts as
converged: the residuals are weighted by 1/sigma, so parameters then sit within about
0.1 standard error of the optimum (one standard error moves 1/2 chi^2 by 1/2)."""
STALL_VIOLATION = 1e-3
"""Largest model-constraint violation (scaled states: mm, mm/s, mbar) a stalled stop allows."""
STALLED = "Stalled_Objective_Converged"
"""Status of a fit stopped by :class:`_Stall`."""
CYCLE_WINDOW = 20
"""Iterations over which a cycling Gauss-Newton run is judged (see :class:`_Stall`)."""
CYCLE_SPREAD = 0.01
"""Relative spread of the objective over :data:`CYCLE_WINDOW` iterations under which a
Gauss-Newton run whose constraints never held to :data:`STALL_VIOLATION` in that window counts
as cycling (on the far twin of ``benchmarks/bench_identification.py`` 0.1-0.3 % from
iteration 20 on; a run still converging, the LuGre rig's there, moves 6-40 %). The heavy
Stribeck rig of ``tests/plants.py`` (20 s log) cycles too, with a period of 13 iterations over
1.4 %: with a spread of 3 % it switched there after 66 iterations and the exact Hessian ended
worse (1/2 chi^2 2.37e5 against the 1.83e5 of the second start's Gauss-Newton run, supply 10.4
bar against 8.5, at its budget), so the spread stays 1 % and that rig's first start runs to
its iteration limit."""
CYCLING = "Gauss_Newton_Cycling"
"""Status of a Gauss-Newton run stopped by :class:`_Stall` as cycling (``hessian="switch"``
then goes on with the exact Hessian; never a final status)."""
OVER_BUDGET = "Time_Budget_Exceeded"
"""Status of a fit stopped by its time budget (:class:`_Stall`)."""
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level", STALLED)
"""Solver statuses of a converged fit. IPOPT's ``Solved_To_Acceptable_Level`` is one: it is a
convergence test at a looser tolerance, not a limit (15 consecutive iterates, IPOPT's
``acceptable_iter``, with the scaled KKT error, constraint violation included, under its
``acceptable_tol`` of 1e-6, or such an iterate where the line search cannot go on). A run that
reaches ``max_iter`` stops as ``Maximum_Iterations_Exceeded`` (:data:`LIMIT_STATUSES`, not
identified) even if its last iterate is acceptable; IPOPT checks the acceptable count first."""


def solver_problems(status: str, iterations: int) -> list[str]:
    """The reason a solver status gives for distrust: none when converged or stopped at a limit
    (:attr:`FitReport.reasons` names limits itself), else the status."""
    if status in CONVERGED or status in LIMIT_STATUSES or status == OVER_BUDGET:
        return []
    return [f"the solver failed ({status}) after {iterations} iterations"]


class _Stall(ca.Callback):
    """IPOPT iteration callback that stops a least-squares fit whose objective has stopped moving.

    The stick-slip friction makes the model constraints piecewise smooth; near the optimum
    IPOPT can cycle across a stick/slip corner with the objective fixed to 1e-6 and a
    constraint violation of 1e-4 (scaled units), never reaching its KKT tolerance (seen on
    30 s logs: 300 iterations, 240 s, for an answer reached in 15). It stops when the
    objective spread less than :data:`STALL_CHI2` over :data:`STALL_WINDOW` iterations and
    the constraints hold to :data:`STALL_VIOLATION`. With ``cycle`` it also stops (``cycling``)
    when the objective spread less than :data:`CYCLE_SPREAD` of its size over
    :data:`CYCLE_WINDOW` iterations while the constraints never held to
    :data:`STALL_VIOLATION` in them: the Gauss-Newton steps overshooting the corners.
    """

    def __init__(self, nx: int, ng: int, budget: float = float("inf"), cycle: bool = False):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.objective, self.violation, self.stalled = nx, ng, [], [], False
        self.budget, self.start, self.over_budget = budget, time.perf_counter(), False
        self.cycle, self.cycling = cycle, False
        self.construct("stall", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        sizes = {"x": self.nx, "f": 1, "g": self.ng, "lam_x": self.nx, "lam_g": self.ng}
        return ca.Sparsity.dense(sizes[name], 1) if name in sizes else ca.Sparsity(0, 0)

    def eval(self, arg):
        self.objective.append(float(arg[1]))
        h = self.objective
        violation = float(np.max(np.abs(np.asarray(arg[2])))) if self.ng else 0.0
        self.violation.append(violation)
        if len(h) > STALL_WINDOW and violation < STALL_VIOLATION:
            recent = h[-STALL_WINDOW:]
            self.stalled = max(recent) - min(recent) < STALL_CHI2
        if self.cycle and len(h) >= CYCLE_WINDOW and min(self.violation[-CYCLE_WINDOW:]) >= STALL_VIOLATION:
            recent = h[-CYCLE_WINDOW:]
            self.cycling = max(recent) - min(recent) < CYCLE_SPREAD * max(abs(max(recent)), abs(min(recent)))
        self.over_budget = time.perf_counter() - self.start > self.budget
        return [1 if self.stalled or self.cycling or self.over_budget else 0]


HESSIANS = ("gauss-newton", "exact", "switch")
"""Lagrangian Hessians of :func:`shooting_fit`: Gauss-Newton, exact, or Gauss-Newton until it
converges or cycles (:data:`CYCLING`), then exact from its last iterate (see :func:`_ipopt`)."""


def _ipopt(w, R, g, w0, lbw, ubw, max_iter: int, tol: float, budget: float = float("inf"), hessian: str = "gauss-newton", cycle: bool = False):
    """IPOPT on ``min 1/2 ||R(w)||^2 s.t. g(w) = 0``, bounds on w.

    ``hessian``: ``"gauss-newton"`` replaces the Lagrangian Hessian by ``lam_f J_R^T J_R``
    (constrained Gauss-Newton, as in Bock's multiple shooting): positive semidefinite, so IPOPT
    needs no inertia corrections, and where the model's constraints are smooth or their
    multipliers small (a fit to its noise) it converges nearly as fast as Newton. It drops
    ``sum_i lam_g,i grad^2 g_i``, which is not small where the constraints bend sharply and the
    multipliers are large (a stick-slip corner under a fit that misses the data): there its
    steps overshoot the corner every iteration (:mod:`msplab.identification.nonlinear`).
    ``"exact"`` is CasADi's exact Hessian of the Lagrangian (IPOPT regularises its inertia).
    A fit whose objective stalls stops early with status :data:`STALLED` (:class:`_Stall`); with
    ``cycle``, one that cycles with status :data:`CYCLING`; one that runs past ``budget`` (s of
    wall time, counted from this call, so the solver's construction is in it) stops with the
    iterate it has and status :data:`OVER_BUDGET`.
    """
    entered = time.perf_counter()
    options = {
        "ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": max_iter,
        "ipopt.tol": tol, "ipopt.sb": "yes", "ipopt.bound_relax_factor": 0.0,
    }
    if hessian == "gauss-newton":
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
        J = ca.jacobian(R, w)
        options["hess_lag"] = ca.Function(
            "gauss_newton", [w, ca.MX.sym("p", 0), lam_f, lam_g], [lam_f * ca.triu(ca.mtimes(J.T, J))],
            ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"],
        )
    stall = _Stall(w.shape[0], g.shape[0], budget, cycle)
    options["iteration_callback"] = stall
    solver = ca.nlpsol("fit", "ipopt", {"x": w, "f": 0.5 * ca.sumsqr(R), "g": g}, options)
    start = time.perf_counter()
    stall.start = entered
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
    elapsed = time.perf_counter() - start
    stats = solver.stats()
    status = (
        STALLED if stall.stalled else CYCLING if stall.cycling else OVER_BUDGET if stall.over_budget
        else stats.get("return_status", "")
    )
    return np.asarray(sol["x"], float).ravel(), int(stats.get("iter_count", 0)), elapsed, status


@dataclass
class Solution:
    """A solved fit.

    Attributes
    ----------
    theta : ndarray, shape (n_theta,)
        Parameters (in the caller's scaling).
    z : ndarray, shape (nz, K + 1) or (0, 0)
        State trajectory (shooting fits), caller's scaling.
    cov : ndarray, shape (n_p, n_p)
        Gauss-Newton covariance of (theta, z_0) (shooting) or theta.
    residual : ndarray, shape (m,)
        Weighted residuals at the solution (measured entries only).
    iterations : int
        IPOPT iterations.
    solve_time : float
        Wall time of the solver, s.
    status : str
        IPOPT's return status.
    switched : int
        Gauss-Newton iterations before the exact Hessian took over (``hessian="switch"``;
        0 when it did not).
    """

    theta: np.ndarray
    z: np.ndarray
    cov: np.ndarray
    residual: np.ndarray
    iterations: int
    solve_time: float
    status: str
    switched: int = 0

    @property
    def std(self) -> np.ndarray:
        """Standard errors of (theta, z_0), shape (n_p,)."""
        return np.sqrt(np.diag(self.cov))


def least_squares(
    residual: ca.Function, theta0, lb, ub, max_iter: int = 100, tol: float = 1e-10
) -> Solution:
    """Solve ``min 1/2 ||residual(theta)||^2`` subject to ``lb <= theta <= ub`` with IPOPT.

    ``residual(theta[n]) -> r[m]`` (weighted); the covariance is the Gauss-Newton one.
    """
    theta = ca.MX.sym("theta", residual.size1_in(0))
    r = residual(theta)
    w, iters, elapsed, status = _ipopt(theta, r, ca.MX(0, 1), theta0, lb, ub, max_iter, tol)
    jac = ca.Function("residual_jacobian", [theta], [ca.jacobian(r, theta), r])
    J, rv = (np.asarray(a, float) for a in jac(w))
    rv = rv.ravel()
    return Solution(w, np.empty((0, 0)), _covariance(J, rv, len(rv)), rv, iters, elapsed, status)


def shooting_fit(
    step: ca.Function,
    u: np.ndarray,
    y: np.ndarray,
    outputs: list[int],
    sigma: np.ndarray,
    theta0: np.ndarray,
    theta_bounds: tuple[np.ndarray, np.ndarray],
    z_guess: np.ndarray,
    z_bounds: tuple[np.ndarray, np.ndarray],
    max_iter: int = 100,
    tol: float = 1e-8,
    covariance: bool = True,
    fixed: np.ndarray | None = None,
    budget: float = float("inf"),
    hessian: str = "gauss-newton",
) -> Solution:
    """Output-error fit by multiple shooting (see the module docstring).

    Parameters
    ----------
    step : casadi.Function
        ``step(z_old[nz], z_new[nz], u[nu], theta[n]) -> residual[nz]``, zero on the model.
    u : ndarray, shape (nu, K)
        Inputs of the K intervals.
    y : ndarray, shape (ny, K + 1)
        Measurements at the K + 1 nodes; NaN where nothing is measured.
    outputs : list of int
        State index measured by each row of ``y``.
    sigma : ndarray, shape (ny,)
        Measurement standard deviation of each output (weights 1/sigma), state units.
    theta0 : ndarray, shape (n,)
        Initial parameter guess.
    theta_bounds, z_bounds : (lower, upper)
        Bounds of theta, shape (n,), and of every state, shape (nz,).
    z_guess : ndarray, shape (nz, K + 1)
        Initial state trajectory (from the data).
    max_iter, tol : int, float
        IPOPT limits.
    covariance : bool
        Compute the Gauss-Newton covariance (else ``cov`` is all NaN).
    fixed : ndarray of bool, shape (n,), or None
        Parameters held at ``theta0`` (not estimated; their covariance entries are NaN).
    budget : float
        Wall-time budget from this call to the solver's stop, s (status :data:`OVER_BUDGET` when
        it runs out; the covariance after it is not counted).
    hessian : str
        IPOPT's Lagrangian Hessian, one of :data:`HESSIANS` (see :func:`_ipopt`); with
        ``"switch"`` the two runs share ``max_iter`` and ``budget``.
    """
    if hessian not in HESSIANS:
        raise ValueError(f"shooting_fit: hessian = {hessian!r}; allowed {', '.join(map(repr, HESSIANS))}")
    entered = time.perf_counter()
    nz, K = z_guess.shape[0], u.shape[1]
    theta0 = np.asarray(theta0, float)
    fixed = np.zeros(len(theta0), bool) if fixed is None else np.asarray(fixed, bool)
    free = np.flatnonzero(~fixed)
    n = len(free)
    Z = ca.MX.sym("Z", nz, K + 1)
    shared = ca.MX.sym("theta", n)
    T = ca.repmat(shared, 1, K + 1)
    rows = []
    for i in range(len(theta0)):
        rows.append(ca.DM.ones(1, K) * theta0[i] if fixed[i] else T[int(np.searchsorted(free, i)), :-1])
    G = step.map(K)(Z[:, :-1], Z[:, 1:], ca.DM(u), ca.vertcat(*rows))
    G = ca.vec(G)
    y = np.asarray(y, float)
    mask = np.isfinite(y)
    weights = np.where(mask, 1.0 / np.asarray(sigma, float)[:, None], 0.0)
    R = ca.vec((Z[outputs, :] - ca.DM(np.where(mask, y, 0.0))) * ca.DM(weights))
    lb_t, ub_t = np.asarray(theta_bounds[0])[free], np.asarray(theta_bounds[1])[free]
    w = ca.vertcat(shared, ca.vec(Z))
    w0 = np.concatenate([theta0[free], z_guess.ravel(order="F")])
    lbw = np.concatenate([lb_t, np.tile(z_bounds[0], K + 1)])
    ubw = np.concatenate([ub_t, np.tile(z_bounds[1], K + 1)])
    first = "gauss-newton" if hessian == "switch" else hessian
    left = budget - (time.perf_counter() - entered)  # the problem's construction counts
    wsol, iters, elapsed, status = _ipopt(w, R, G, w0, lbw, ubw, max_iter, tol, left, first, hessian == "switch")
    switched = 0
    if status == CYCLING:
        switched = iters
        left = budget - (time.perf_counter() - entered)
        wsol, more, extra, status = _ipopt(w, R, G, wsol, lbw, ubw, max_iter - iters, tol, left, "exact")
        iters, elapsed = iters + more, elapsed + extra
    theta = theta0.copy()
    z, theta[free] = wsol[n:].reshape(nz, K + 1, order="F"), wsol[:n]
    node0 = np.arange(n + nz)
    rest = np.arange(n + nz, len(wsol))
    n_all = len(theta0) + nz
    kept = np.concatenate([free, len(theta0) + np.arange(nz)])  # covariance rows of (theta, z_0)
    cov_all = np.full((n_all, n_all), np.nan)
    if not covariance:
        return Solution(theta, z, cov_all, np.array([]), iters, elapsed, status, switched)

    # Gauss-Newton covariance of p = (theta, z_0); every other variable follows from them
    # through the constraints (implicit-function theorem).
    jac = ca.Function("jacobians", [w], [ca.jacobian(G, w), ca.jacobian(R, w), R])
    JG, JR, Rv = jac(wsol)
    JG, JR = _to_scipy(JG), _to_scipy(JR)
    dz_dp = -spla.splu(JG[:, rest].tocsc()).solve(JG[:, node0].toarray())
    J = JR[:, node0].toarray() + JR[:, rest] @ dz_dp
    measured = mask.ravel(order="F")
    rv = np.asarray(Rv, float).ravel()[measured]
    cov_all[np.ix_(kept, kept)] = _covariance(J[measured], rv, int(measured.sum()))
    return Solution(theta, z, cov_all, rv, iters, elapsed, status, switched)


def simulate_steps(step: ca.Function, z0: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Run the model ``step`` forward from ``z0`` (nz,) over inputs ``u`` (nu, K): states (nz, K + 1).

    Each step is solved for ``z_new`` by Newton's method from ``z_old``.
    """
    nz = step.size1_in(0)
    z_new = ca.SX.sym("z_new", nz)
    z_old = ca.SX.sym("z_old", nz)
    uu = ca.SX.sym("u", step.size1_in(2))
    th = ca.SX.sym("theta", step.size1_in(3))
    g = ca.Function("g", [z_new, ca.vertcat(z_old, uu, th)], [step(z_old, z_new, uu, th)])
    solve = ca.rootfinder("forward", "newton", g, {"error_on_fail": False, "abstol": 1e-12})
    zs, us = ca.MX.sym("z", nz), ca.MX.sym("u", step.size1_in(2))
    ths = ca.MX.sym("theta", step.size1_in(3))
    one = ca.Function("one", [zs, us, ths], [solve(zs, ca.vertcat(zs, us, ths))])
    K = u.shape[1]
    run = one.mapaccum("run", K, [0], [0])
    traj = np.asarray(run(z0, ca.DM(u), ca.repmat(ca.DM(theta), 1, K)), float)
    return np.column_stack([np.asarray(z0, float).ravel(), traj])
