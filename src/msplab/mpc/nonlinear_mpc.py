"""Nonlinear MPC of one actuator by real-time iteration, on the pressure EKF's estimate.

Problem
-------
Per 10 ms sample, with the estimate ``z = (x, xdot, p_A, p_B, d)`` of
:mod:`msplab.mpc.pressure_observer` (pressures in bar), the preview ``r[0..N]`` (m) and the
control ``u_prev`` (V) held over the last sample, the NLP over the controls
``U = (u_0 .. u_{N-1})`` (V, before the friction function) and the stroke slack ``e`` (m),
the states ``s_j`` following from the model run, is::

    min  sum_{j=1..N}  q_x (x_j - r_j)^2 + q_v (xdot_j - rdot_j)^2
       + sum_{j=0..N-1} r_du (u_j - u_{j-1})^2 + r_u u_j^2 + w_1 e + w_2 e^2
    s.t. s_{j+1} = F(s_j, u_j, d),  s_0 = (x, xdot, p_A, p_B)
         -(5 - V_low) <= u_j <= 5 - V_hi,   |u_j - u_{j-1}| <= du_max
         margin - e <= x_j <= stroke - margin + e,  e >= 0

the cost, bounds and soft stroke margin of the linear MPC (:mod:`msplab.mpc.linear_mpc`,
same :class:`~msplab.mpc.linear_mpc.MPCSettings` fields), with the prediction ``F`` the
nonlinear actuator: the friction function of fig. 5.10 (its jump at u = 0 smoothed by a
``tanh`` over :attr:`NMPCSettings.smoothing` V, so that the problem is differentiable), the
valve offset ``d`` added to the valve voltage, then one RK4 sample of the actuator ODE with
the smooth friction law (:func:`msplab.mpc.pressure_observer.design_sample`). ``F`` is one
CasADi Function of one stage (SX), lifted over the horizon with ``.mapaccum(N)`` (CasADi's
``map`` for a recursion); the NLP is MX over that lift (never expanded to SX as a whole).

Real-time iteration
-------------------
One SQP step per sample (Diehl's RTI, Gauss-Newton): the model is run from the estimate
under a guess ``Ū`` and linearised along that run (the stages' Jacobians by AD, in the same
``mapaccum``), the linearised states are eliminated (condensing: the state deviations are
linear in ``U - Ū``), and the cost, quadratic in those states, gives the QP's exact
Hessian over ``(U, e)``: N + 1 variables, as the linear MPC's QP. It is solved by
``casadi.conic`` (plugin :attr:`MPCSettings.solver`, daqp by default: dense, fast at this
size; the multiple-shooting form with the states as variables has a singular Hessian,
which daqp refuses). The QP data come from one Function of ``(Ū, p)``, compiled to C
(:mod:`msplab.compiled`) with every parameter that differs between cylinders, plant presets
and settings an input (:data:`RUNTIME_NAMES`, the stroke band, the rate limit), so one
library serves them all. The solution gives the command and, shifted one sample (the last
control repeated), the next sample's guess. Without a guess from the previous sample (the
first sample, after a hold of the valve, a fallback) the guess is ``u_prev`` held. A model
run that leaves its domain (NaN) is a failed solve. Iterated at a fixed estimate the step
converges to the NLP's solution (``tests/test_nmpc.py`` checks it against IPOPT on
:attr:`NMPCProblem.nlp`); ``nlpsol`` with IPOPT or fatrop on the same NLP each sample is
many times slower than the RTI step (``benchmarks/bench_mpc.py``), which is why it is not
the controller.

Protocol, fallback and reference monitoring are the linear MPC's (:class:`NonlinearMPC`
is a :class:`~msplab.mpc.linear_mpc.LinearMPC` with another model, observer and solve):
the SLMC steps alongside; a failed QP or a late solve gives its command, counted by reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any

import casadi as ca
import numpy as np

from msplab.compiled import compile_function
from msplab.models.linear import natural_frequency
from msplab.models.parameters import SAMPLE_TIME, ActuatorParameters, ControlParameters, Parameters
from msplab.mpc.linear_mpc import LinearMPC, MPCSettings, design_inputs, solver_options
from msplab.mpc.pressure_observer import PressureTuning, design_sample, pressure_ekf
from msplab.platform.controller import ControllerError
from msplab.twin import RUNTIME_FIELDS, cylinder_actuators

_NOT_NMPC = ("scheduled", "sigma_u", "sigma_g")
""":class:`MPCSettings` fields of the linear model only (the nonlinear model has its own
spring and its own process noise)."""


@dataclass(frozen=True)
class NMPCSettings(MPCSettings):
    """The linear MPC's settings (:class:`MPCSettings`, except ``scheduled``, ``sigma_u`` and ``sigma_g``)
    and the nonlinear model's (SI units, V for voltages)."""

    sigma_force: float = PressureTuning.sigma_force
    """Observer: std of the white force on the piston per sample, N (:class:`PressureTuning`)."""
    sigma_pressure: float = PressureTuning.sigma_pressure
    """Observer: std of each chamber's white pressure change per sample, Pa."""
    smoothing: float = 0.01
    """Width of the tanh that smooths the friction function's jump at u = 0 in the prediction, V."""
    hold_swing: bool = False
    """As :attr:`MPCSettings.hold_swing`, off: on the NMPC it made the mismatched steps worse
    (``step`` 18.58 against 18.50 mm, ``platform-steps`` heave 6.94 against 6.69 mm, roll
    0.289 against 0.279 deg, with fewer reversals, 2.7 against 3.8 per s), the nominal ones
    hardly better (``step`` 13.94 against 13.96 mm, ``platform-steps`` heave 3.50 against 3.53 mm)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in _NOT_NMPC:
            default = next(f.default for f in fields(MPCSettings) if f.name == name)
            if getattr(self, name) != default:
                raise ControllerError(f"NMPCSettings.{name}: an option of the linear MPC only, not of the NMPC")
        if not (math.isfinite(self.smoothing) and self.smoothing > 0.0):
            raise ControllerError(f"NMPCSettings.smoothing = {self.smoothing!r} V: must be finite and > 0")
        try:
            self.tuning
        except ValueError as err:
            raise ControllerError(str(err)) from None

    @property
    def tuning(self) -> PressureTuning:
        """The pressure EKF's noise figures."""
        return PressureTuning(self.sigma_force, self.sigma_pressure, self.sigma_d, self.noise_std)


RUNTIME_NAMES = RUNTIME_FIELDS + ("V_hi", "V_low")
"""Numbers the stage takes as its input ``theta``: the twin's run-time actuator fields
(:data:`msplab.twin.RUNTIME_FIELDS`) and the friction function's offsets. With them (and the
stroke band) inputs, one compiled QP-data library serves the three cylinders, every supply,
mass, friction and dead band, and any stroke margin; geometry and gas stay baked in."""


def stage_function(act: ActuatorParameters, smoothing: float) -> ca.Function:
    """``nmpc_stage(s[4], u, d, theta) -> s_next[4]``: one sample of the prediction (module docstring).

    ``s = (x m, xdot m/s, p_A bar, p_B bar)``, ``u`` the control (V), ``d`` the valve offset
    (V), ``theta`` the values of :data:`RUNTIME_NAMES` (:func:`stage_theta`).
    """
    sample = design_sample(act, free=RUNTIME_FIELDS)
    s, u, d = ca.SX.sym("s", 4), ca.SX.sym("u"), ca.SX.sym("d")
    theta = ca.SX.sym("theta", len(RUNTIME_NAMES))
    V_hi, V_low = theta[-2], theta[-1]

    def step(v):
        return 0.5 * (1.0 + ca.tanh(v / smoothing))

    u_valve = 5.0 + u + V_hi * step(u) - V_low * step(-u) + d
    return ca.Function("nmpc_stage", [s, u, d, theta], [sample(s, u_valve, theta[:-2])],
                       ["s", "u", "d", "theta"], ["s_next"])


def stage_theta(act: ActuatorParameters, control: ControlParameters) -> np.ndarray:
    """The stage's ``theta``: :data:`RUNTIME_NAMES` of ``act`` and ``control``."""
    return np.array([float(getattr(act, name)) for name in RUNTIME_FIELDS] + [control.V_hi, control.V_low])


@dataclass(frozen=True)
class NMPCProblem:
    """The NLP of the module docstring and its RTI QP, for one model and settings.

    Variables ``w = (U [N], e)``; parameters ``p = (s_0[4], d, r_1..r_N, u_prev, theta, lo, hi)``
    with ``theta`` the stage's (:func:`stage_theta`) and ``lo, hi`` the stroke band (m).

    Attributes
    ----------
    nlp : dict
        ``x``, ``p``, ``f``, ``g`` (MX) of the NLP with the states eliminated by the model
        run, as ``casadi.nlpsol`` takes them (rows of ``g``: rate, stroke low, stroke high).
    lbx, ubx : ndarray, shape (N + 1,)
    lbg, ubg : ndarray
    qp_data : casadi.Function
        ``(U_guess[N], p) -> (H, q, A, shift)``: the QP of one SQP step at the guess, its row
        bounds ``lbg + shift``, ``ubg + shift``
        (the model run from ``s_0`` under ``U_guess`` with the stages' Jacobians by AD, one
        ``mapaccum(N)``; the linearised states eliminated); compiled to C where a compiler is found.
    qp : casadi.Function
        ``casadi.conic`` over the sparsities of ``H`` and ``A``.
    stage : casadi.Function
        The prediction of one sample, :func:`stage_function`.
    horizon : int
    """

    nlp: dict
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    qp_data: ca.Function
    qp: ca.Function
    stage: ca.Function
    horizon: int


def _cost_and_rows(settings: MPCSettings, x, v, U, eps, p, dt: float):
    """The cost and the constraint rows (rate, stroke low, stroke high; the band's bounds
    moved into the rows, the rate's left to the bounds, infinite without a limit: one
    compiled library for every limit) of the module docstring for predicted positions ``x`` and
    velocities ``v`` (N each) and the parameters ``p``, any CasADi type."""
    N = settings.horizon
    s0, r, u_prev, lo, hi = p[:4], p[5 : 5 + N], p[5 + N], p[-2], p[-1]
    ref = ca.vertcat(s0[0], r)  # ref[k], k = 0..N: "now" is the estimate's position
    rdot = ca.vertcat((ref[2:] - ref[: N - 1]) / (2 * dt), (ref[N] - ref[N - 1]) / dt)
    du = U - ca.vertcat(u_prev, U[: N - 1])
    cost = (settings.q_position * ca.sumsqr(x - r) + settings.q_velocity * ca.sumsqr(v - rdot)
            + settings.r_rate * ca.sumsqr(du) + settings.r_input * ca.sumsqr(U)
            + settings.slack_linear * eps + settings.slack_quadratic * eps**2)
    return cost, ca.vertcat(du, x + eps - lo, x - eps - hi)


def build_problem(stage: ca.Function, settings: MPCSettings, V_hi: float, V_low: float, dt: float = SAMPLE_TIME) -> NMPCProblem:
    """The NLP and the RTI QP of the module docstring for the prediction ``stage``, with the
    control bounds of the offsets ``V_hi``, ``V_low`` (V)."""
    N = settings.horizon
    n_theta = stage.size1_in(3)
    lbg = np.concatenate([np.full(N, -settings.rate_limit), np.zeros(N), np.full(N, -math.inf)])
    ubg = np.concatenate([np.full(N, settings.rate_limit), np.full(N, math.inf), np.zeros(N)])
    lbx = np.append(np.full(N, -(5.0 - V_low)), 0.0)
    ubx = np.append(np.full(N, 5.0 - V_hi), math.inf)
    # the NLP: states eliminated by the model run
    w, p = ca.MX.sym("w", N + 1), ca.MX.sym("p", 4 + 1 + N + 1 + n_theta + 2)
    s0, d, theta = p[:4], p[4], p[6 + N : 6 + N + n_theta]
    U, eps = w[:N], w[N]
    lifted = (ca.repmat(d, 1, N), ca.repmat(theta, 1, N))
    S = stage.mapaccum("nmpc_rollout", N)(s0, U.T, *lifted)
    cost, g = _cost_and_rows(settings, S[0, :].T, S[1, :].T, U, eps, p, dt)
    nlp = {"x": w, "p": p, "f": cost, "g": g}

    # one SQP step: the stages linearised along the run under the guess, states condensed
    s, u, dd, th = ca.SX.sym("s", 4), ca.SX.sym("u"), ca.SX.sym("d"), ca.SX.sym("theta", n_theta)
    s_next = stage(s, u, dd, th)
    linear_run = ca.Function(  # the stage, its Jacobians by AD, run along the horizon
        "nmpc_stage_lin", [s, u, dd, th], [s_next, ca.jacobian(s_next, s), ca.jacobian(s_next, u)]
    ).mapaccum("nmpc_linear_run", N)
    A_sym, B_sym = ca.SX.sym("A", 4, 4 * N), ca.SX.sym("B", 4, N)
    S_sym, ps = ca.SX.sym("S", 4, N), ca.SX.sym("p", p.numel())
    ws, U_guess = ca.SX.sym("w", N + 1), ca.SX.sym("U_guess", N)
    dz, states = ca.SX.zeros(4), []
    for j in range(N):
        dz = ca.mtimes(A_sym[:, 4 * j : 4 * j + 4], dz) + B_sym[:, j] * (ws[j] - U_guess[j])
        states.append(S_sym[:, j] + dz)
    Z = ca.horzcat(*states)
    cost_l, g_l = _cost_and_rows(settings, Z[0, :].T, Z[1, :].T, ws[:N], ws[N], ps, dt)
    H, grad = ca.hessian(cost_l, ws)
    A_l = ca.jacobian(g_l, ws)
    q0, g0 = (ca.substitute(e, ws, ca.DM.zeros(N + 1)) for e in (grad, g_l))
    condense = ca.Function("nmpc_condense", [S_sym, A_sym, B_sym, U_guess, ps], [H, q0, A_l, -g0])
    Ug = ca.MX.sym("U_guess", N)
    S_run, A_all, B_all = linear_run(s0, Ug.T, *lifted)
    qp_data = ca.Function(
        "nmpc_qp_data", [Ug, p], condense(S_run, A_all, B_all, Ug, p), ["U_guess", "p"], ["H", "q", "A", "shift"]
    )
    qp = ca.conic("nmpc_qp", settings.solver, {"h": H.sparsity(), "a": A_l.sparsity()}, solver_options(settings))
    return NMPCProblem(nlp, lbx, ubx, lbg, ubg, compile_function(qp_data), qp, stage, N)


class NonlinearMPC(LinearMPC):
    """NMPC + pressure EKF of one actuator behind the controller protocol (module docstring).

    Parameters
    ----------
    actuator : ActuatorParameters
        Design actuator (the nonlinear model's numbers).
    settings : NMPCSettings
    control : ControlParameters
        Offsets of the friction function (and the SLMC fallback's phi).
    fallback : Controller or None
        Controller whose command replaces a failed or late solve (None: valve closed).

    Attributes
    ----------
    estimate : ndarray, shape (5,)
        The pressure EKF's estimate of the last step (pressures in bar).
    trajectory : ndarray, shape (N + 1,) or None
        The last QP solution ``(U, e)``, the next sample's guess once shifted.

    The other attributes are :class:`LinearMPC`'s.
    """

    def __init__(
        self, actuator: ActuatorParameters, settings: NMPCSettings, control: ControlParameters,
        fallback: Any | None = None,
    ) -> None:
        self.actuator = actuator
        self.settings = settings
        self.control = control
        self.stroke = actuator.stroke
        self.problem = build_problem(stage_function(actuator, settings.smoothing), settings, control.V_hi, control.V_low)
        self._constants = np.append(
            stage_theta(actuator, control), [settings.stroke_margin, actuator.stroke - settings.stroke_margin]
        )
        self._bounds = tuple(ca.DM(b) for b in (self.problem.lbx, self.problem.ubx, self.problem.lbg, self.problem.ubg))
        self._defaults = [ca.DM()] * 5
        self.observer = pressure_ekf(actuator, control, settings.tuning)
        self.coast_wn = natural_frequency(actuator)
        self.fallback = fallback
        self.preview = settings.horizon + 1
        self._u_lo, self._u_hi = -(5.0 - control.V_low), 5.0 - control.V_hi
        self.reset()

    @classmethod
    def from_params(cls, params: Parameters | str | None = None, cylinder: int | None = None, **options: Any) -> "NonlinearMPC":
        """The NMPC for a parameter set, as :meth:`LinearMPC.from_params` (``**options``:
        :class:`NMPCSettings` fields); its model is ``params.actuator``, for platform cylinder
        ``cylinder`` that actuator with the cylinder's Table 7.1 offsets
        (:func:`msplab.twin.cylinder_actuators`).

        Raises
        ------
        ControllerError
            For an unknown option or cylinder, or a value out of range.
        """
        params, control, settings, fallback = design_inputs(params, cylinder, NMPCSettings, "NMPC", options)
        actuator = params.actuator if cylinder is None else cylinder_actuators(params)[cylinder]
        return cls(actuator, settings, control, fallback)

    def reset(self) -> None:
        """Forget the estimate, the guess, the counters and the reference monitor."""
        super().reset()
        self.estimate = np.zeros(5)
        self.trajectory: np.ndarray | None = None
        self._sample = 0
        self._guess_sample = -1

    def step(self, t: float, y: Any, r: Any) -> float:
        """One sample: pressure EKF update, one RTI step, friction function (:meth:`LinearMPC.step`)."""
        self._sample += 1
        return super().step(t, y, r)

    def parameters(self, z: np.ndarray, r: np.ndarray, u_prev: float) -> np.ndarray:
        """The NLP's parameter vector ``p`` for estimate ``z`` (5,), preview ``r`` (N + 1,) m, ``u_prev`` V
        (and the controller's constants: the stage's ``theta``, the stroke band)."""
        N = self.problem.horizon
        return np.concatenate([z[:5], r[1 : N + 1], [u_prev], self._constants])

    def rti(self, U_guess: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, bool]:
        """One SQP step (the QP at the controls ``U_guess``, (N,) V) for the parameters ``p``:
        ``(w, success)`` with ``w = (U, e)``."""
        P = self.problem
        H, q, A, shift = P.qp_data.call([ca.DM(U_guess), ca.DM(p)])
        if not (H.is_regular() and A.is_regular() and q.is_regular()):
            return np.full(P.horizon + 1, math.nan), False  # the model run left its domain (NaN)
        lbx, ubx, lbg, ubg = self._bounds
        # positional (h, g, a, lba, uba, lbx, ubx, x0, lam_x0, lam_a0, q, p): the plugins start cold
        w = P.qp.call([H, q, A, lbg + shift, ubg + shift, lbx, ubx, *self._defaults])[0].full().ravel()
        return w, bool(P.qp.stats()["success"]) and bool(np.all(np.isfinite(w)))

    def solve(self, z: np.ndarray, r: np.ndarray, u_prev: float) -> tuple[np.ndarray, bool, float]:
        """One RTI step for estimate ``z`` (5,), preview ``r`` (N + 1,) m and ``u_prev`` V, at the
        previous sample's controls shifted one sample (the last repeated), or with ``u_prev``
        held where the previous sample has none (module docstring).

        Returns
        -------
        (U, success, seconds) : ndarray of shape (N + 1,), bool, float
            The controls and, last, the stroke-margin slack (m); the wall time of the step.
        """
        N = self.problem.horizon
        start = time.perf_counter()
        warm = self.trajectory is not None and self._guess_sample == self._sample - 1
        guess = np.append(self.trajectory[1:N], self.trajectory[N - 1]) if warm else np.full(N, u_prev)
        w, success = self.rti(guess, self.parameters(z, r, u_prev))
        seconds = time.perf_counter() - start
        self.trajectory = w if success else None
        self._guess_sample = self._sample
        return w, success, seconds

    def step_function(self) -> ca.Function:
        """Not offered: the NMPC has no generated-C path (its QP data come from ``linearise``)."""
        raise NotImplementedError("NonlinearMPC.step_function: no code generation for the NMPC (msplab codegen mpc is the linear MPC)")
