"""The MPC's QP rescaled for single precision: the same minimiser, better numbers.

The QP of :mod:`msplab.mpc.linear_mpc` mixes scales a float cannot carry together: its
Hessian has about 4e3-7e3 1/V^2 on the controls and 2e9 1/m^2 on the stroke-margin slack
(``slack_quadratic``), its gradient up to 1e7 (``slack_linear``), and its constraint rows
hold 6e-5 m/V beside 1. :func:`scale_problem` substitutes ``x = D xs`` and multiplies the
rows by ``R``::

    min  f(D xs)   s.t.  R lbg <= R g(D xs) <= R ubg,  lbx / D <= xs <= ubx / D

with ``D_i = 1 / sqrt(H_ii)`` (unit Hessian diagonal) and ``R_j = 1 / max_i |A_ji D_i|``
(unit largest entry per row), both at mid-stroke and the design's gain ``g = 1`` (the
Hessian depends on the estimate only through the scheduled spring and the estimated gain,
so these are constants; a gain estimate g scales the controls' Hessian by about g^2). ``D`` and ``R`` are
positive, so the scaled QP has the same minimiser ``x = D xs`` and the same active set;
its multipliers are ``lam_x = lam_xs / D`` and ``lam_g = R lam_gs``. At horizon 20 the
Hessian's condition number at mid-stroke drops from 6.4e6 to 34 (46 at horizon 25).

:meth:`ScaledQP.__call__` takes and returns the original problem's units with the keywords
of a ``casadi.qpsol`` call, so :meth:`msplab.mpc.linear_mpc.LinearMPC.step_function` can
generate code from it; :meth:`ScaledQP.solve` solves it from Python in double (the tests
check it against :meth:`~msplab.mpc.linear_mpc.LinearMPC.solve`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from msplab.mpc.linear_mpc import MPCProblem


@dataclass(frozen=True)
class ScaledQP:
    """A :class:`~msplab.mpc.linear_mpc.MPCProblem` solved in scaled variables (module docstring).

    Attributes
    ----------
    problem : MPCProblem
        The original QP (its bounds, in the original units).
    solver : casadi.Function
        ``casadi.qpsol`` over ``xs`` (N + 1,), parameter ``p`` as the original's.
    x_scale : ndarray, shape (N + 1,)
        ``D``: V per unit of ``xs`` for the controls, m for the slack.
    row_scale : ndarray, shape (m,)
        ``R``: per constraint row, 1 per row unit (1/V or 1/m).
    """

    problem: MPCProblem
    solver: ca.Function
    x_scale: np.ndarray
    row_scale: np.ndarray

    def __call__(self, x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0) -> dict:
        """The scaled solver called in the original units (keywords and outputs of a qpsol call).

        Works on numbers (DM) and on MX symbols, as a ``casadi.qpsol`` Function does.

        Returns
        -------
        dict
            ``x``, ``lam_x``, ``lam_g`` in the original units.
        """
        D, R = ca.DM(self.x_scale), ca.DM(self.row_scale)
        sol = self.solver(x0=x0 / D, p=p, lbx=lbx / D, ubx=ubx / D, lbg=R * lbg, ubg=R * ubg,
                          lam_x0=D * lam_x0, lam_g0=lam_g0 / R)
        return {"x": D * sol["x"], "lam_x": sol["lam_x"] / D, "lam_g": R * sol["lam_g"]}

    def solve(self, z: np.ndarray, r: np.ndarray, u_prev: float) -> tuple[np.ndarray, bool]:
        """As :meth:`msplab.mpc.linear_mpc.LinearMPC.solve` (no timing): ``(U, success)``, U (N + 1,)."""
        P = self.problem
        p = np.concatenate([z, r[1 : P.horizon + 1], [u_prev]])
        n, m = P.lbx.size, P.lbg.size
        sol = self(np.zeros(n), p, P.lbx, P.ubx, P.lbg, P.ubg, np.zeros(n), np.zeros(m))
        U = np.asarray(sol["x"]).reshape(-1)
        return U, bool(self.solver.stats()["success"]) and bool(np.all(np.isfinite(U)))


def scale_problem(problem: MPCProblem, solver: str, options: dict, stroke: float) -> ScaledQP:
    """The QP of ``problem`` rescaled (module docstring), solved by ``casadi.qpsol`` plugin ``solver``.

    Parameters
    ----------
    problem : MPCProblem
    solver : str
        ``casadi.qpsol`` plugin.
    options : dict
        Its options (:func:`msplab.mpc.linear_mpc.solver_options`).
    stroke : float
        Stroke length, m: the scales are taken with the estimate and the preview at mid-stroke
        (gain 1).

    Returns
    -------
    ScaledQP
    """
    qp = problem.qp
    x, p, f, g = qp["x"], qp["p"], qp["f"], qp["g"]
    H, _ = ca.hessian(f, x)
    N = problem.horizon
    mid = np.concatenate([[0.5 * stroke, 0.0, 0.0, 0.0, 1.0], np.full(N, 0.5 * stroke), [0.0]])  # the design's gain
    H0, A0 = (np.array(m) for m in ca.Function("scales", [p], [H, ca.jacobian(g, x)])(mid))
    D = 1.0 / np.sqrt(np.diag(H0))
    R = 1.0 / np.max(np.abs(A0 * D), axis=1)
    xs = ca.SX.sym("xs", x.numel())
    scaled = {"x": xs, "p": p, "f": ca.substitute(f, x, D * xs), "g": R * ca.substitute(g, x, D * xs)}
    return ScaledQP(problem, ca.qpsol("mpc_qp_scaled", solver, scaled, options), D, R)


__all__ = ["ScaledQP", "scale_problem"]
