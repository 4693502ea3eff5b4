"""The velocity gain K_v (5.25) a nonlinear parameter set holds: its steady state at a constant valve.

K_v is the steady velocity of the +-u steps through the friction function, per volt: at the
valve voltages ``5 + V_hi + u`` (extending) and ``5 - V_low - u`` (retracting). A log's short
holds cannot show it where the chambers' slow mode outlasts them (``tests/test_ident_foreign.py``),
but a model of the chambers fitted across the whole log (:mod:`msplab.identification.nonlinear`)
has it in its equations: the velocity and chamber pressures at which the actuator ODE
(:func:`msplab.models.actuator.actuator`) has zero acceleration and zero pressure rates. The
chamber volumes only scale the pressure rates (5.15), so that state is the same at every
position; it is solved at mid-stroke, by CasADi's Newton rootfinder, for the velocity (m/s) and
the chamber pressures written as logistic functions between atmosphere and supply (so Newton
cannot land on a root with a pressure below atmosphere, as it did from the plain pressures near
the dead band's edge and under loads near what the supply lifts), from both pressures midway;
residuals ``(xddot / 10 [m/s^2], dp_A / 1e6, dp_B / 1e6 [Pa/s])``.
In steady sliding the stick-slip clamp is saturated, so friction is the Coulomb-Stribeck limit
at that velocity.

The same equations give the model's own offsets (5.2.1's rule, :func:`steady_offsets`): with
the velocity held at +-2.5 cm/s, the valve voltage is the unknown instead. The metering edges
are rounded (``u_edge``) and the valve leaks, so the model slides slowly inside its overlap
``5 + u_null +- u_overlap`` too; only the null itself drives neither way.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from msplab.identification.steps import OFFSET_VELOCITY
from msplab.models.actuator import actuator
from msplab.models.parameters import ActuatorParameters, Parameters

TOLERANCE = 1e-10
"""Newton's tolerance on the scaled residuals (module docstring)."""
OPENING_STARTS = (0.01, 0.2, 0.8)
"""Newton's starts of :func:`steady_offset`: valve voltages past the dead band's edge
(``5 + u_null +- u_overlap``), V."""


class NoSteadyState(ValueError):
    """The model has no steady sliding state at that valve voltage (or Newton found none)."""


@dataclass(frozen=True)
class SteadyState:
    """A steady sliding state of the actuator at a constant valve voltage (SI)."""

    u_valve: float
    """Valve voltage, V."""
    velocity: float
    """Piston velocity, m/s (> 0 extending)."""
    p_A: float
    """Chamber A pressure, Pa absolute."""
    p_B: float
    """Chamber B pressure, Pa absolute."""


@dataclass(frozen=True)
class SteadyGain:
    """K_v per direction from the model's steady states at the +-u steps (m/(V s); V)."""

    Kv_ext: float
    Kv_ret: float
    u: float
    """Control input of the steps past the offsets, V."""
    V_hi: float
    V_low: float
    extending: SteadyState
    retracting: SteadyState

    def to_dict(self) -> dict:
        """JSON form (m/(V s), V, m/s, Pa)."""
        return {
            "Kv_ext": self.Kv_ext, "Kv_ret": self.Kv_ret, "u": self.u, "V_hi": self.V_hi, "V_low": self.V_low,
            **{
                name: {"u_valve_V": s.u_valve, "velocity": s.velocity, "p_A_Pa": s.p_A, "p_B_Pa": s.p_B}
                for name, s in (("extending", self.extending), ("retracting", self.retracting))
            },
        }


def _zero_rates(act: ActuatorParameters, friction: str, velocity, u_valve, w) -> tuple[ca.SX, ca.SX]:
    """(scaled residuals of the module docstring, chamber pressures Pa) at mid-stroke for the
    pressures' logistic unknowns ``w`` (2), at ``velocity`` (m/s) and ``u_valve`` (V)."""
    span = act.P_supply - act.P_atm
    # Logistic: inside (atmosphere, supply). A root cannot sit where it saturates in floating point:
    # a chamber at supply or atmosphere has no flow in or out, so a moving piston changes its pressure.
    pressures = act.P_atm + span / (1.0 + ca.exp(-w))
    s = ca.vertcat(act.stroke / 2.0, velocity, pressures)
    ds = actuator(act, friction=friction).ode(s, u_valve, act.P_supply, ca.DM.zeros(0, 1))[0]
    return ca.vertcat(ds[1] / 10.0, ds[2] / 1e6, ds[3] / 1e6), pressures


def _newton(unknowns: ca.SX, residual: ca.SX, start: list[float], pressures: ca.SX) -> tuple[np.ndarray, tuple, float, bool]:
    """CasADi's Newton on ``residual(unknowns) = 0`` from ``start``: (root, ``pressures`` there (Pa),
    largest |residual| there, Newton's own success flag)."""
    f = ca.Function("zero_rates", [unknowns], [residual, pressures])
    # NaN iterates (a load past what the supply lifts) are refused by the caller's checks, not printed
    options = {"abstol": TOLERANCE, "max_iter": 100, "error_on_fail": False, "show_eval_warnings": False}
    newton = ca.rootfinder("steady", "newton", f, options)
    sol = newton(start)[0]  # the root (the pressures, f's second output, are passed through)
    left, at = (np.asarray(x, float).ravel() for x in f(sol))
    return np.asarray(sol, float).ravel(), tuple(map(float, at)), float(np.max(np.abs(left))), bool(newton.stats()["success"])


def _sliding(act: ActuatorParameters, friction: str, state: SteadyState, direction: float, found: str) -> SteadyState:
    """``state`` if it is steady sliding the way the valve drives (``direction`` +-1), else
    :class:`NoSteadyState` naming why (``found``: the state as text)."""
    v = state.velocity
    if friction == "stick-slip" and act.mass * abs(v) / act.tau_stick <= act.F_round:
        raise NoSteadyState(
            f"at u_valve = {state.u_valve:.4g} V the zero-rate state is the piston stuck ({found}: the sticking "
            f"law's M |v| / tau_stick = {act.mass * abs(v) / act.tau_stick:.2g} N is inside the friction "
            f"clamp's rounding F_round = {act.F_round:g} N): no steady sliding"
        )
    if not np.sign(v) == direction:
        raise NoSteadyState(f"at u_valve = {state.u_valve:.4g} V the zero-rate state moves the wrong way ({found}): no steady sliding")
    return state


def _found(v: float, p_A: float, p_B: float, left: float) -> str:
    """A solve's end point as text (m/s, Pa)."""
    return f"v {v:.4g} m/s, p_A {p_A:.4g} Pa, p_B {p_B:.4g} Pa, residual {left:.2g}"


def steady_state(act: ActuatorParameters, u_valve: float, velocity_guess: float, friction: str = "stick-slip") -> SteadyState:
    """The state at which ``act``'s ODE has zero acceleration and pressure rates at ``u_valve`` (V).

    Parameters
    ----------
    act : ActuatorParameters
        The model (supply ``act.P_supply``).
    u_valve : float
        Constant valve voltage, V, not the valve's null ``5 + u_null``. Inside the overlap
        ``5 + u_null +- u_overlap`` the model's rounded metering edges and its leak still pass
        flow, and it may slide there slowly (mm/s on the thesis valve 0.3 V inside the edge).
    velocity_guess : float
        Newton's start, m/s; its sign is the direction the valve drives.
    friction : str
        Friction law of the model (:func:`msplab.models.piston.friction_expr`).

    Raises
    ------
    NoSteadyState
        When ``u_valve`` is the valve's null, Newton does not converge (e.g. a load the
        supply cannot lift), or it lands on the piston stuck (stick-slip law: friction holds it,
        ``M |v| / tau_stick <= F_round``) or on a velocity of the other sign than the valve drives.
    """
    u_valve = float(u_valve)
    centre = 5.0 + act.u_null
    if u_valve == centre:
        raise NoSteadyState(f"u_valve = {u_valve:.4g} V is the model's valve null (5 + u_null): it drives neither way")
    direction = 1.0 if u_valve > centre else -1.0
    if not np.sign(velocity_guess) == direction:
        raise ValueError(f"velocity_guess = {velocity_guess!r} m/s: must have the sign {direction:+g} the valve at {u_valve:.4g} V drives")
    w = ca.SX.sym("w", 3)
    residual, pressures = _zero_rates(act, friction, w[0], u_valve, w[1:])
    sol, (p_A, p_B), left, success = _newton(w, residual, [float(velocity_guess), 0.0, 0.0], pressures)  # pressures start midway
    v = float(sol[0])
    found = _found(v, p_A, p_B, left)
    if not (success and left <= TOLERANCE and np.isfinite(v)):
        raise NoSteadyState(f"at u_valve = {u_valve:.4g} V Newton found no steady state from {velocity_guess:+.4g} m/s ({found})")
    return _sliding(act, friction, SteadyState(u_valve=u_valve, velocity=v, p_A=p_A, p_B=p_B), direction, found)


def steady_offset(
    act: ActuatorParameters, direction: float, velocity: float = OFFSET_VELOCITY, friction: str = "stick-slip"
) -> SteadyState:
    """The constant valve voltage at which ``act`` slides steadily at ``velocity`` (m/s) in ``direction``.

    The thesis's offset rule (5.2.1: the valve voltage where the piston reaches 2.5 cm/s) read
    off the model's steady state instead of a slow ramp: the valve voltage and both chamber
    pressures at which the ODE has zero acceleration and pressure rates with the velocity held
    at ``direction * velocity``. The voltage is written ``5 + u_null + direction exp(z)``, on
    the side of the valve's null that drives ``direction`` whatever Newton's path (it may lie
    inside ``u_overlap``: the rounded metering edges pass flow up to ``u_edge`` before it);
    Newton starts from ``u_overlap`` plus each of :data:`OPENING_STARTS` in turn, until one
    converges.

    Parameters
    ----------
    act : ActuatorParameters
        The model (supply ``act.P_supply``).
    direction : float
        +1 extending (the offset V_hi is ``u_valve - 5``), -1 retracting (V_low is ``5 - u_valve``).
    velocity : float
        Speed of the rule, m/s (> 0).
    friction : str
        Friction law of the model.

    Raises
    ------
    NoSteadyState
        When no start converges, or the state found is the piston stuck (as :func:`steady_state`).
    """
    if direction not in (1.0, -1.0):
        raise ValueError(f"direction = {direction!r}: must be +1 (extending) or -1 (retracting)")
    if not (np.isfinite(velocity) and velocity > 0):
        raise ValueError(f"velocity = {velocity!r} m/s: must be finite and > 0")
    w = ca.SX.sym("w", 3)
    u_valve = 5.0 + act.u_null + direction * ca.exp(w[0])
    residual, pressures = _zero_rates(act, friction, direction * velocity, u_valve, w[1:])
    u_at = ca.Function("u_valve", [w], [u_valve])
    for opening in OPENING_STARTS:
        sol, (p_A, p_B), left, success = _newton(w, residual, [float(np.log(act.u_overlap + opening)), 0.0, 0.0], pressures)
        if success and left <= TOLERANCE and np.all(np.isfinite(sol)):
            state = SteadyState(u_valve=float(u_at(sol)), velocity=direction * velocity, p_A=p_A, p_B=p_B)
            return _sliding(act, friction, state, direction, _found(state.velocity, p_A, p_B, left))
    raise NoSteadyState(
        f"no valve voltage found at which the model slides steadily at {direction * velocity:+.4g} m/s "
        f"(Newton from {', '.join(f'{o:g}' for o in OPENING_STARTS)} V past the dead band's edge; "
        f"last: {_found(direction * velocity, p_A, p_B, left)})"
    )


def steady_offsets(params: Parameters, velocity: float = OFFSET_VELOCITY, friction: str = "stick-slip") -> tuple[float, float]:
    """(V_hi, V_low), V: the model's offsets, the voltages past 5 V at which ``params.actuator``
    slides steadily at ``velocity`` (m/s) extending and retracting (:func:`steady_offset`)."""
    ext, ret = (steady_offset(params.actuator, d, velocity, friction) for d in (1.0, -1.0))
    return ext.u_valve - 5.0, 5.0 - ret.u_valve


def steady_kv(
    params: Parameters, u: float = 0.5, offsets: tuple[float, float] | None = None, friction: str = "stick-slip"
) -> SteadyGain:
    """K_v (m/(V s)) per direction of the nonlinear model ``params.actuator`` from its steady states.

    Parameters
    ----------
    params : Parameters
        An identified set (:func:`msplab.identification.nonlinear.fit_nonlinear`); Newton
        starts from its linear K_v (``params.linear.Kv``).
    u : float
        Control input of the steps past the offsets, V (> 0; 0.5 as (5.25)).
    offsets : (float, float) or None
        (V_hi, V_low), V, of the friction function; None: ``params.linear``'s.
    friction : str
        Friction law the model was fitted with.

    Raises
    ------
    NoSteadyState
        As :func:`steady_state`, naming the direction.
    """
    if not (np.isfinite(u) and u > 0):
        raise ValueError(f"u = {u!r} V: must be finite and > 0")
    V_hi, V_low = offsets if offsets is not None else (params.linear.V_hi, params.linear.V_low)
    guess = params.linear.Kv * u
    states = []
    for name, sign, level in (("extending", 1.0, 5.0 + V_hi + u), ("retracting", -1.0, 5.0 - V_low - u)):
        try:
            states.append(steady_state(params.actuator, level, sign * guess, friction))
        except NoSteadyState as err:
            raise NoSteadyState(f"{name} (u = {u:g} V past the offset {V_hi if sign > 0 else V_low:.4g} V): {err}") from None
    ext, ret = states
    return SteadyGain(
        Kv_ext=ext.velocity / u, Kv_ret=-ret.velocity / u, u=float(u), V_hi=float(V_hi), V_low=float(V_low),
        extending=ext, retracting=ret,
    )
