"""Linear MPC of one actuator with reference preview, on the EKF's estimate.

Per 10 ms sample k, with the EKF estimate ``z = (x, xdot, xddot, d, g)`` of
:mod:`msplab.mpc.observer`, the preview ``r[0..N]`` (m) and the control ``u_prev`` (V)
held over the last sample, the controller solves the QP over the controls
``U = (u_0 .. u_{N-1})`` (V, after the friction function)::

    min  sum_{j=1..N}  q_x (x_j - r_j)^2 + q_v (xdot_j - rdot_j)^2
       + sum_{j=0..N-1} r_du g^2 (u_j - u_{j-1})^2 + r_u g^2 u_j^2      (u_{-1} = u_prev)
    s.t. z_{j+1} = Phi z_j + Gamma g u_j,  z_0 = z                    (linear model + offset,
                                                                       the estimated gain g)
         -(5 - V_low) <= u_j <= 5 - V_hi                              (the friction function's
                                                                       linear range: valve 0..10 V)
         |u_j - u_{j-1}| <= du_max                                    (input rate, if finite)
         margin - e <= x_j <= stroke - margin + e,  e >= 0            (the stroke margin,
                                                                       softened)
    plus  w_1 e + w_2 e^2  in the cost, with w_1 large enough to be an exact penalty: the
    margin holds whenever it can; a state already past it (overshoot, a reference that
    runs into it) leaves the QP feasible and is pulled back as hard as the input allows.

The gain ``g`` is the EKF's (:mod:`msplab.mpc.observer`), clipped to :data:`GAIN_RANGE`.
The rate and input weights act on ``g u``, the control as the plant feels it: in ``w = g u``
the QP is then the design's (same weights, bounds ``g`` times the valve's), so the closed
loop is the designed one at any gain rather than slower by ``g^2`` where the plant is
weaker. Beyond the range, an estimate says more about what the linear model misses
(stiction holding the piston against a small control, the spring near the end stops) than
about the valve's gain: on ``stroke-limit`` on the ``mismatched`` plant the unclipped gain
fell to 0.13 and the piston ran 8.2 mm past the stroke margin (clipped: 3.0 mm).

``rdot_j`` is the preview's central difference, limited to the velocities the valve can
give, ``-K_v (5 - V_low) .. K_v (5 - V_hi)`` (the model's steady velocity at full opening):
across a reference step the difference is a velocity no actuator reaches (0.1 m over two
samples is 5 m/s), and chasing it made the MPC overshoot every step (``step``: raw RMS
18.3 mm unlimited, 17.0 mm limited; the SLMC's delay-aligned 17.9 mm). The QP is built once as CasADi
expressions in ``U`` and the parameter vector ``(z, r_1..r_N, u_prev)`` and handed to
``casadi.qpsol`` (plugin :attr:`MPCSettings.solver`). The default is ``daqp``, the fastest
of the plugins this CasADi ships on this QP and one whose generated C compiles (against
the ``daqp`` headers and ``libdaqpstat.a`` that ship inside the ``casadi`` package);
``qrqp`` generates fully self-contained C but is about five times slower; ``qpoases``,
``proxqp`` and ``highs`` do not generate C (``benchmarks/bench_qpsol.py`` measures them).
Solves start cold: along the closed-loop runs measured (sine-1.2, 15 s) a warm start from
the previous solution shifted by one sample changed no command (qrqp and qpOASES need two
iterations either way, daqp starts from its own guess) and cost CPU time for the extra
arguments. The first control
goes through the friction function of fig. 5.10 to the valve.

Fallback
--------
The thesis's SLMC (:class:`msplab.platform.slmc.SLMC`, same parameter set and cylinder)
steps alongside on every sample so its filters are warm. When the QP fails (solver
status not success, e.g. an infeasible stroke constraint or the iteration limit) or its
solve takes longer than :attr:`MPCSettings.deadline`, the sample's command is the
fallback's (the SLMC's, or 5 V closed with ``fallback="closed"``); each such sample is
counted in :attr:`LinearMPC.fallbacks` by reason.

Reference monitoring
--------------------
As the SLMC's (section 6.4), with the preview and the estimated velocity: once the
reference has been constant for more than ``hold_steps`` samples, the whole preview equals
it, and ``|r_0 - y| + |xdot| / w_n < hold_band`` (:attr:`MPCSettings.hold_swing`; without
it ``|r_0 - y| < hold_band``), the valve is closed (stick-slip would
otherwise make a limit cycle about a fixed set point). ``|xdot| / w_n`` is how far the
piston swings on its pneumatic spring once the valve closes (``w_n`` the design model's at
mid-stroke, its softest): a piston crossing the band fast is not at the set point, and
closing the valve then let it swing out and the MPC reopen it, reversing the valve at every
crossing (on the ``mismatched`` plant, ``platform-steps``: heave raw RMS 3.83 against 4.01 mm,
2.4 against 4.2 reversals/s; ``step``: 17.61 against 17.52 mm, 4.4 against 6.5 reversals/s).
A step coming into the preview releases the hold, so the move starts before the step.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import casadi as ca
import numpy as np

from msplab.compiled import BufferedCall
from msplab.models.friction_function import valve_expr
from msplab.models.kinematics import STROKE_MARGIN
from msplab.models.linear import LinearModel, linear_model, stiffness_scale
from msplab.models.parameters import SAMPLE_TIME, VALVE_CLOSED, ControlParameters, Parameters, resolve
from msplab.mpc.observer import (
    EKF, GAIN_PRIOR, STATE_NAMES, ObserverTuning, augmented_matrices, linear_observer_model, scheduled_matrices,
)
from msplab.platform.controller import ControllerError, check_options, cylinder_control, finite_scalar
from msplab.platform.slmc import SLMC

SOLVERS = ("daqp", "qrqp", "qpoases", "proxqp", "highs")
"""``casadi.qpsol`` plugins the MPC accepts: those this CasADi ships that solve its QP to the
active-set answer (``benchmarks/bench_qpsol.py``; osqp at its default tolerances missed daqp's
first control by up to 1.3 V, hpipm needs the states among the variables)."""
N_STATES = len(STATE_NAMES)
"""Entries of the estimate the QP takes (:data:`msplab.mpc.observer.STATE_NAMES`)."""
GAIN_RANGE = (1.0 - 3.0 * GAIN_PRIOR, 1.0 + 3.0 * GAIN_PRIOR)
"""The gain estimates the QP predicts with (the EKF's prior, three sigma; beyond, clipped)."""
FALLBACKS = ("slmc", "closed")
"""What a failed or late solve falls back to."""
FALLBACK_REASONS = ("solver", "deadline")
"""Keys of :attr:`LinearMPC.fallbacks`."""


@dataclass(frozen=True)
class MPCSettings:
    """Numbers of one linear MPC (SI units, V for voltages)."""

    horizon: int = 25
    """Prediction horizon N, samples (10 ms each)."""
    scheduled: bool = True
    """Schedule the model's pneumatic spring on the estimated position
    (:func:`msplab.models.linear.stiffness_scale`), in the QP's prediction and in the EKF;
    False: the mid-stroke model (5.20) everywhere."""
    q_position: float = 1.0e6
    """Weight on the position error, 1/m^2."""
    q_velocity: float = 1.0e4
    """Weight on the velocity error, s^2/m^2."""
    r_rate: float = 1000.0
    """Weight on the control's change per sample, 1/V^2."""
    r_input: float = 0.0
    """Weight on the control itself, 1/V^2."""
    rate_limit: float = math.inf
    """Largest change of the control per sample, V (inf: no rate constraint)."""
    stroke_margin: float = STROKE_MARGIN
    """Clearance the predicted position keeps from each end stop, m."""
    slack_linear: float = 1.0e7
    """Linear penalty on the stroke-margin slack, 1/m (exact-penalty weight)."""
    slack_quadratic: float = 1.0e9
    """Quadratic penalty on the stroke-margin slack, 1/m^2."""
    solver: str = "daqp"
    """``casadi.qpsol`` plugin (:data:`SOLVERS`)."""
    max_iter: int = 100
    """Iteration limit of the QP solver."""
    deadline: float = math.inf
    """Solve-time budget, s; a slower solve is discarded for the fallback (inf: none)."""
    fallback: str = "slmc"
    """``"slmc"`` or ``"closed"`` (:data:`FALLBACKS`)."""
    reference_monitoring: bool = True
    """Close the valve on a constant, reached reference (as the SLMC, section 6.4)."""
    hold_steps: int = 10
    """Reference monitoring engages after this many samples of a constant reference."""
    hold_band: float = 2.0e-3
    """... while the measured error (with ``hold_swing`` plus the closed-valve swing) is below this, m."""
    hold_swing: bool = True
    """Count the swing ``|xdot| / w_n`` a closed valve leaves into the hold band (module docstring)."""
    sigma_u: float = ObserverTuning.sigma_u
    """Observer: input-equivalent process noise, V (:class:`ObserverTuning`)."""
    sigma_d: float = ObserverTuning.sigma_d
    """Observer: offset random walk per sample, V."""
    noise_std: float = 0.0
    """Observer: encoder noise on top of quantisation, m."""
    sigma_g: float = ObserverTuning.sigma_g
    """Observer: the input gain's random walk per sample (0: the gain stays the design's)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 2 <= self.horizon <= 200):
            raise ControllerError(f"MPCSettings.horizon = {self.horizon!r}: must be an integer in [2, 200]")
        for name in ("q_position", "q_velocity", "r_rate", "r_input", "hold_band", "slack_linear", "slack_quadratic"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ControllerError(f"MPCSettings.{name} = {value!r}: must be finite and >= 0")
        if not self.q_position > 0.0:
            raise ControllerError(f"MPCSettings.q_position = {self.q_position!r}: must be > 0")
        if not self.rate_limit > 0.0:
            raise ControllerError(f"MPCSettings.rate_limit = {self.rate_limit!r} V: must be > 0 (inf: none)")
        if not self.deadline > 0.0:
            raise ControllerError(f"MPCSettings.deadline = {self.deadline!r} s: must be > 0 (inf: none)")
        if not (math.isfinite(self.stroke_margin) and self.stroke_margin >= 0.0):
            raise ControllerError(f"MPCSettings.stroke_margin = {self.stroke_margin!r} m: must be finite and >= 0")
        if self.solver not in SOLVERS:
            raise ControllerError(f"MPCSettings.solver = {self.solver!r}: allowed {', '.join(SOLVERS)}")
        if self.fallback not in FALLBACKS:
            raise ControllerError(f"MPCSettings.fallback = {self.fallback!r}: allowed {', '.join(FALLBACKS)}")
        for name in ("max_iter", "hold_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ControllerError(f"MPCSettings.{name} = {value!r}: must be an integer >= 1")
        ObserverTuning(self.sigma_u, self.sigma_d, self.noise_std, self.sigma_g)

    @property
    def tuning(self) -> ObserverTuning:
        """The observer's noise figures."""
        return ObserverTuning(self.sigma_u, self.sigma_d, self.noise_std, self.sigma_g)


def solver_options(settings: MPCSettings) -> dict[str, Any]:
    """Options of the qpsol plugin: quiet, bounded iterations, no exception on failure."""
    common: dict[str, Any] = {"error_on_fail": False}
    n = settings.max_iter
    plugin = {
        "qrqp": {"print_iter": False, "print_header": False, "print_info": False, "max_iter": n},
        "qpoases": {"printLevel": "none", "nWSR": n},
        "daqp": {"daqp": {"iter_limit": n}},
        "proxqp": {"proxqp": {"max_iter": n}},
        "highs": {"highs": {"output_flag": False}},
    }[settings.solver]
    return {**common, **plugin}


@dataclass(frozen=True)
class MPCProblem:
    """The MPC's QP for one model and settings (module docstring).

    Attributes
    ----------
    solver : casadi.Function
        ``casadi.qpsol`` over ``(U, e)`` (N + 1,) with parameter ``p = (z[5], r[1..N], u_prev)``.
    qp : dict
        The QP's expressions as handed to ``casadi.qpsol`` (``x``, ``p``, ``f``, ``g``), so
        that other solvers can be given exactly the same problem.
    lbx, ubx : ndarray, shape (N,)
        Control bounds, V.
    lbg, ubg : ndarray
        Bounds of the constraint rows (rate rows first, then stroke rows).
    horizon : int
    """

    solver: ca.Function
    qp: dict
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    horizon: int

    @property
    def n_params(self) -> int:
        return N_STATES + self.horizon + 1


def build_problem(
    model: LinearModel, settings: MPCSettings, V_hi: float, V_low: float, stroke: float, dt: float = SAMPLE_TIME,
    scale=None,
) -> MPCProblem:
    """The QP of the module docstring for ``model``, offsets ``V_hi``/``V_low`` (V) and ``stroke`` (m);
    ``scale(x)``: the spring scheduled on the estimated position (:func:`scheduled_matrices`), or None."""
    N = settings.horizon
    U = ca.SX.sym("U", N)
    eps = ca.SX.sym("eps")  # stroke-margin slack, m
    z0 = ca.SX.sym("z", N_STATES)
    r = ca.SX.sym("r", N)  # r_1 .. r_N
    u_prev = ca.SX.sym("u_prev")
    p = ca.vertcat(z0, r, u_prev)
    # the velocity reference at j = 1 differences r_2 against "now": the estimate's position
    ref = [z0[0]] + [r[j] for j in range(N)]
    if scale is None:
        Phi, Gamma = (ca.DM(m) for m in augmented_matrices(model, dt))
    else:
        x, Phi_x, Gamma_x = scheduled_matrices(model, scale, dt)
        Phi, Gamma = (ca.substitute(m, x, z0[0]) for m in (Phi_x, Gamma_x))
    # the estimated gain, within the range the QP trusts (the QP's Hessian is a function of p)
    gain = ca.fmin(ca.fmax(z0[4], GAIN_RANGE[0]), GAIN_RANGE[1])
    Gamma = Gamma * gain
    # a step's finite difference asks for a velocity the valve cannot give: the reference
    # velocity is limited to the model's steady velocity at full opening each way
    v_lo, v_hi = -model.Kv * (5.0 - V_low), model.Kv * (5.0 - V_hi)
    z = z0[:4]
    cost = 0
    rate_rows, stroke_rows = [], []
    last = u_prev
    for j in range(N):
        du = U[j] - last
        # weights on what the control does (gain x control): the design's closed loop at any gain
        cost += settings.r_rate * (gain * du) ** 2 + settings.r_input * (gain * U[j]) ** 2
        rate_rows.append(du)
        last = U[j]
        z = ca.mtimes(Phi, z) + Gamma * U[j]
        k = j + 1
        cost += settings.q_position * (z[0] - ref[k]) ** 2
        if settings.q_velocity:
            ahead, span = (ref[k + 1], 2 * dt) if k < N else (ref[k], dt)
            v_ref = ca.fmin(ca.fmax((ahead - ref[k - 1]) / span, v_lo), v_hi)
            cost += settings.q_velocity * (z[1] - v_ref) ** 2
        stroke_rows.append(z[0])
    cost += settings.slack_linear * eps + settings.slack_quadratic * eps**2
    rows, lbg, ubg = [], [], []
    if math.isfinite(settings.rate_limit):
        rows += rate_rows
        lbg += [-settings.rate_limit] * N
        ubg += [settings.rate_limit] * N
    lo, hi = settings.stroke_margin, stroke - settings.stroke_margin
    rows += [x + eps for x in stroke_rows] + [x - eps for x in stroke_rows]
    lbg += [lo] * N + [-math.inf] * N
    ubg += [math.inf] * N + [hi] * N
    qp = {"x": ca.vertcat(U, eps), "p": p, "f": cost, "g": ca.vertcat(*rows)}
    solver = ca.qpsol("mpc_qp", settings.solver, qp, solver_options(settings))
    lbx = np.append(np.full(N, -(5.0 - V_low)), 0.0)
    ubx = np.append(np.full(N, 5.0 - V_hi), math.inf)
    return MPCProblem(solver, qp, lbx, ubx, np.array(lbg, float), np.array(ubg, float), N)


def design_inputs(params: Parameters | str | None, cylinder: int | None, settings_type: type, name: str, options: dict):
    """What an MPC is designed from: the resolved parameter set, the offsets of the single
    actuator or platform cylinder ``cylinder`` (:func:`cylinder_control`), the settings
    ``settings_type(**options)`` (options checked, errors naming ``name``) and the SLMC
    fallback stepping alongside (None for ``fallback="closed"``)."""
    params = resolve(params)
    control = cylinder_control(params, cylinder, name)
    check_options(settings_type, options, name)
    settings = replace(settings_type(), **options)
    fallback = SLMC.from_params(params, cylinder=cylinder) if settings.fallback == "slmc" else None
    return params, control, settings, fallback


class LinearMPC:
    """MPC + EKF of one actuator behind the controller protocol (module docstring).

    Parameters
    ----------
    model : LinearModel
        Design model (5.19-5.24).
    settings : MPCSettings
    control : ControlParameters
        Offsets of the friction function (and the SLMC fallback's phi).
    stroke : float
        Stroke length, m.
    fallback : Controller or None
        Controller whose command replaces a failed solve (None: valve closed).
    scale : callable or None
        ``scale(x)``, the spring's position schedule (:func:`stiffness_scale`), or None.

    Attributes
    ----------
    preview : int
        Reference samples read per step (horizon + 1).
    fallbacks : Counter
        Samples that used the fallback, by reason (:data:`FALLBACK_REASONS`), since reset.
    solves : int
        QPs solved since reset.
    solve_times : list of float
        Wall time of each solve, s (since reset).
    estimate : ndarray, shape (5,)
        The EKF's estimate of the last step.
    u : float
        Control of the last step, V (0 while the valve is held closed).
    held : bool
        Reference monitoring closed the valve on the last step.
    coast_wn : float
        The design model's natural frequency at mid-stroke, rad/s (reference monitoring's swing).
    """

    def __init__(
        self,
        model: LinearModel,
        settings: MPCSettings,
        control: ControlParameters,
        stroke: float,
        fallback: Any | None = None,
        scale=None,
    ) -> None:
        self.model = model
        self.settings = settings
        self.control = control
        self.stroke = stroke
        self.problem = build_problem(model, settings, control.V_hi, control.V_low, stroke, scale=scale)
        P = self.problem
        # the QP evaluated into bound arrays; constant inputs (x0 = lam_x0 = lam_g0 = 0, bounds) set once
        self._qp = BufferedCall(P.solver)
        names = P.solver.name_in()
        for name, value in (("lbx", P.lbx), ("ubx", P.ubx), ("lbg", P.lbg), ("ubg", P.ubg)):
            self._qp.inputs[names.index(name)][:] = value
        self._qp_p = self._qp.inputs[names.index("p")]
        self.observer = EKF(linear_observer_model(model, settings.tuning, scale=scale))
        self.coast_wn = model.wn
        self.fallback = fallback
        self.preview = settings.horizon + 1
        self._u_lo, self._u_hi = -(5.0 - control.V_low), 5.0 - control.V_hi
        self.reset()

    @classmethod
    def from_params(
        cls, params: Parameters | str | None = None, cylinder: int | None = None, **options: Any
    ) -> "LinearMPC":
        """The MPC for a parameter set: the linear model of ``params.linear``, offsets of
        ``params.control`` (single actuator) or of Table 7.1's cylinder ``cylinder``.

        Parameters
        ----------
        params : Parameters, str or None
            Parameter set (None: ``"thesis"``).
        cylinder : int or None
            None: the single actuator; 0, 1, 2: platform cylinder 1, 2, 3.
        **options
            :class:`MPCSettings` fields (``horizon=30``, ``rate_limit=0.2``, ...).

        Raises
        ------
        ControllerError
            For an unknown option or cylinder, or a value out of range.
        """
        params, control, settings, fallback = design_inputs(params, cylinder, MPCSettings, "MPC", options)
        scale = partial(stiffness_scale, params.actuator) if settings.scheduled else None
        return cls(linear_model(params.linear), settings, control, params.actuator.stroke, fallback, scale)

    def reset(self) -> None:
        """Forget the estimate, the counters and the reference monitor."""
        self.observer.reset()
        if self.fallback is not None:
            self.fallback.reset()
        self._u_prev = 0.0
        self._r_prev = math.nan
        self._same = 0
        self.fallbacks: Counter = Counter()
        self.solves = 0
        self.solve_times: list[float] = []
        self.estimate = np.zeros(N_STATES)
        self.u = 0.0
        self.held = False

    def _preview(self, r: Any, t: float) -> np.ndarray:
        arr = np.asarray(r, float).reshape(-1)
        if arr.size < self.preview:
            raise ControllerError(
                f"MPC.step at t = {t!r} s: reference preview has {arr.size} samples, needs {self.preview} (horizon + 1)"
            )
        arr = arr[: self.preview]
        bad = np.flatnonzero(~np.isfinite(arr)) if not math.isfinite(arr.sum()) else ()
        if len(bad):
            raise ControllerError(f"MPC.step at t = {t!r} s: reference r[{bad[0]}] = {float(arr[bad[0]])!r} m is not finite")
        return arr

    def solve(self, z: np.ndarray, r: np.ndarray, u_prev: float) -> tuple[np.ndarray, bool, float]:
        """Solve the QP for estimate ``z`` (5,), preview ``r`` (N + 1,) m and ``u_prev`` V.

        Returns
        -------
        (U, success, seconds) : ndarray of shape (N + 1,), bool, float
            The controls and, last, the stroke-margin slack (m).
        """
        N = self.settings.horizon
        p = self._qp_p
        p[:N_STATES] = z
        p[N_STATES : N_STATES + N] = r[1 : N + 1]
        p[N_STATES + N] = u_prev
        start = time.perf_counter()
        U = self._qp.evaluate()[0].copy()
        seconds = time.perf_counter() - start
        success = bool(self._qp.stats()["success"]) and bool(np.all(np.isfinite(U)))
        return U, success, seconds

    def step(self, t: float, y: Any, r: Any) -> float:
        """One sample: EKF update, QP, friction function (module docstring).

        Parameters
        ----------
        t : float
            Sample time, s (error messages only).
        y : float or array of one value
            Measured position, m.
        r : array_like, shape (>= horizon + 1,)
            Reference preview, m (r[0] now).

        Returns
        -------
        float
            Valve voltage, V in [0, 10].

        Raises
        ------
        ControllerError
            For a non-finite measurement or reference, or a preview that is too short
            (the controller's state is left as it was).
        """
        y = finite_scalar(y, "measured position y", t, "MPC")
        ref = self._preview(r, t)
        s = self.settings
        fallback_valve = VALVE_CLOSED
        fallback_u = 0.0
        if self.fallback is not None:
            fallback_valve = float(self.fallback.step(t, y, ref))
            fallback_u = min(max(float(self.fallback.u), self._u_lo), self._u_hi)
        z = self.observer.step(y, self._u_prev)
        self.estimate = z
        if abs(ref[0] - self._r_prev) <= 1e-9 and ref.max() - ref.min() <= 1e-9:
            self._same += 1
        else:
            self._same = 1
        self._r_prev = ref[0]
        coast = abs(z[1]) / self.coast_wn if s.hold_swing else 0.0  # the closed-valve swing, m
        if s.reference_monitoring and self._same > s.hold_steps and abs(ref[0] - y) + coast < s.hold_band:
            self.held = True
            self._u_prev = self.u = 0.0
            return VALVE_CLOSED
        self.held = False
        U, success, seconds = self.solve(z, ref, self._u_prev)
        self.solves += 1
        self.solve_times.append(seconds)
        if not success or seconds > s.deadline:
            self.fallbacks["solver" if not success else "deadline"] += 1
            self._u_prev = self.u = fallback_u
            return fallback_valve
        u = float(U[0])
        self._u_prev = self.u = u
        return float(valve_expr(u, self.control.V_hi, self.control.V_low))

    def step_function(self, solver=None) -> ca.Function:
        """``mpc_step(z[5], r[N+1], u_prev, U0[N+1], lam_x0[N+1], lam_g0[m]) -> (u_valve, u, U[N+1], lam_x[N+1], lam_g[m])``.

        The QP solve and friction function of one sample (no observer, no fallback) as a
        CasADi Function for code generation. The warm-start inputs are passed to the solver;
        the plugins used here start from their own guess, as :meth:`solve` does.

        Parameters
        ----------
        solver : callable or None
            What solves the QP, called with the keywords of a ``casadi.qpsol`` Function and
            returning its ``x``, ``lam_x``, ``lam_g`` (e.g. the rescaled QP of
            :mod:`msplab.mpc.qp_scaling`); None: :attr:`problem`'s own solver.
        """
        P = self.problem
        N = P.horizon
        m = P.lbg.size
        z, r, u_prev = ca.MX.sym("z", N_STATES), ca.MX.sym("r", N + 1), ca.MX.sym("u_prev")
        U0, lx, lg = ca.MX.sym("U0", N + 1), ca.MX.sym("lam_x0", N + 1), ca.MX.sym("lam_g0", m)
        sol = (solver or P.solver)(
            x0=U0, p=ca.vertcat(z, r[1:], u_prev), lbx=P.lbx, ubx=P.ubx, lbg=P.lbg, ubg=P.ubg, lam_x0=lx, lam_g0=lg
        )
        u = sol["x"][0]
        uv = valve_expr(u, self.control.V_hi, self.control.V_low)
        return ca.Function(
            "mpc_step", [z, r, u_prev, U0, lx, lg], [uv, u, sol["x"], sol["lam_x"], sol["lam_g"]],
            ["z", "r", "u_prev", "U0", "lam_x0", "lam_g0"], ["u_valve", "u", "U", "lam_x", "lam_g"],
        )
