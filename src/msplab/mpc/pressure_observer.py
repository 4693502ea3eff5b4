"""The pressure-state EKF: position, velocity, both chamber pressures and a valve offset.

Model
-----
The nonlinear actuator of :mod:`msplab.models.actuator` (valve 5.1-5.6 with its dead band,
chambers 5.12-5.15, piston 5.16 with the *smooth* friction law, which an explicit
integrator can carry; the twin's stick-slip clamp has a 0.2 ms time constant), on the
constant supply ``P_supply`` of the parameter set, driven by the control ``u`` (V) through
the friction function of fig. 5.10 (the offsets ``V_hi``, ``V_low`` the controller uses), with
a valve-offset state ``d`` (V) added to the valve voltage::

    u_valve = ff(u)                                             (fig. 5.10)
    s = (x, xdot, p_A, p_B),   ds/dt = f(s, u_valve + d)        (the actuator ODE)
    s[k+1] = RK4 over the 10 ms sample of f, ``SUBSTEPS`` steps  (u_valve held)
    d[k+1] = d[k] + w_d[k]                                      (random walk)

discretised with ``casadi.integrator("rk", ...)`` (classical RK4, expanded to SX) and its
Jacobian by CasADi's AD. ``d`` is the valve's null error as the filter sees it: whatever
makes the plant move at a valve voltage where the model would not (offsets, a load, a
supply other than the model's). Filtering runs through filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` (:class:`msplab.mpc.observer.EKF`), with the
control held over the last sample as the input, as the linear EKF takes it (``u = 0`` is
the closed valve, 5 V).

Inside the filter the pressures are in units of :data:`PRESSURE_SCALE` (bar), so that the
covariance is not spread over 20 decades; measurements and :func:`pressures` are in Pa.

Measurements
------------
The encoder (``R = q^2 / 12`` plus any noise variance), and, where a log has them
(``pA_Pa, pB_Pa`` columns, :mod:`msplab.identification.logs`), the two chamber pressures
(``sensors=True``: ``y = (x m, p_A, p_B)`` with the pressures over :data:`PRESSURE_SCALE`,
as :func:`measurement` builds it from Pa, each pressure with variance ``pressure_noise^2``). The CAN protocol (``msplab.dbc``) carries no pressures: in the
closed loop (``make_controller("nmpc")``) the filter is encoder only.

Tuning (:class:`PressureTuning`)
--------------------------------
- ``sigma_force`` (N): a white force on the piston per sample, entering as ``dt^2 / 2m`` on
  the position and ``dt / m`` on the velocity: the friction law's error (smooth against
  stick-slip, the Coulomb and viscous levels) and the mass's.
- ``sigma_pressure`` (Pa per sample, each chamber): the flow law's and the heat transfer's
  error.
- ``sigma_d`` (V per sample): how fast the offset may drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from msplab.compiled import compile_function
from msplab.models.actuator import equilibrium_pressures, rhs_expr
from msplab.models.friction_function import valve_expr
from msplab.models.parameters import (
    SAMPLE_TIME, ActuatorParameters, ControlParameters, require_non_negative, require_positive,
)
from msplab.mpc.observer import EKF, QUANTISATION_VARIANCE, ObserverModel

PRESSURE_SCALE = 1.0e5
"""Pa per unit of the filter's pressure states (bar)."""
STATE_NAMES = ("x", "xdot", "p_A", "p_B", "d")
"""Filter states: position m, velocity m/s, pressures (bar inside the filter), valve offset V."""
SUBSTEPS = 4
"""RK4 steps per 10 ms sample (2.5 ms: the smooth friction's fastest mode, about -220 1/s
for the thesis set, needs h < 12 ms; a nearly empty chamber's pressure mode about 1/40 ms)."""
_SCALE = np.array([1.0, 1.0, PRESSURE_SCALE, PRESSURE_SCALE])


@dataclass(frozen=True)
class PressureTuning:
    """Noise figures of the pressure EKF (module docstring, "Tuning")."""

    sigma_force: float = 30.0
    """Std of the white force on the piston per sample, N."""
    sigma_pressure: float = 2.0e3
    """Std of the white pressure change of each chamber per sample, Pa."""
    sigma_d: float = 0.005
    """Std of the valve offset's random walk per sample, V."""
    noise_std: float = 0.0
    """Std of the encoder noise on top of quantisation, m."""
    pressure_noise: float = 2.0e3
    """Std of each pressure sensor's noise, Pa (used with ``sensors=True`` only)."""

    def __post_init__(self) -> None:
        require_non_negative(self, "sigma_force", "sigma_pressure", "sigma_d", "noise_std", error=ValueError)
        require_positive(self, "pressure_noise", error=ValueError)  # a noiseless sensor makes R singular


def design_sample(
    act: ActuatorParameters, dt: float = SAMPLE_TIME, substeps: int = SUBSTEPS, free: tuple[str, ...] = (),
) -> ca.Function:
    """``sample(s[4], u_valve, theta) -> s_next[4]``: one sample of the actuator ODE with the
    smooth friction law (module docstring), RK4 by ``casadi.integrator``, expanded to SX.

    ``s = (x m, xdot m/s, p_A bar, p_B bar)`` (pressures over :data:`PRESSURE_SCALE`);
    ``u_valve`` (V) is held over the sample; ``theta`` the values of the ``free`` fields of
    ``act`` (:meth:`ActuatorParameters.symbolic`; empty by default: every number baked in).
    """
    p, theta = act.symbolic(free)
    s, uv = ca.SX.sym("s", 4), ca.SX.sym("u_valve")
    scale = ca.DM(_SCALE)
    ds = rhs_expr(s * scale, uv, p.P_supply, p, "smooth")[0] / scale
    rk = ca.integrator("actuator_rk4", "rk", {"x": s, "p": ca.vertcat(uv, theta), "ode": ds}, 0.0, dt,
                       {"number_of_finite_elements": substeps, "simplify": True})
    s_next = rk(x0=s, p=ca.vertcat(uv, theta))["xf"]
    return ca.Function("design_sample", [s, uv, theta], [s_next], ["s", "u_valve", "theta"], ["s_next"]).expand()


def pressure_observer_model(
    act: ActuatorParameters, control: ControlParameters, tuning: PressureTuning = PressureTuning(),
    sensors: bool = False, dt: float = SAMPLE_TIME,
) -> ObserverModel:
    """The offset-augmented nonlinear model (module docstring) for ``act``.

    Parameters
    ----------
    act : ActuatorParameters
        Design actuator.
    control : ControlParameters
        Offsets ``V_hi``, ``V_low`` (V) of the friction function at the input.
    tuning : PressureTuning
    sensors : bool
        Measure the chamber pressures as well as the position: ``y = (x, p_A, p_B)`` (m, bar, bar:
        :func:`measurement`).
    dt : float
        Sample time, s.
    """
    sample = design_sample(act, dt)
    z, uv = ca.SX.sym("z", 5), ca.SX.sym("u")
    z_next = ca.vertcat(sample(z[:4], valve_expr(uv, control.V_hi, control.V_low) + z[4], ca.DM(0, 1)), z[4])
    y = z[[0, 2, 3]] if sensors else z[0]
    dfdz, dhdz = ca.densify(ca.jacobian(z_next, z)), ca.densify(ca.jacobian(y, z))  # dense: evaluated into bound arrays
    f = ca.Function("pressure_f", [z, uv], [z_next], ["z", "u"], ["z_next"])
    F = ca.Function("pressure_F", [z, uv], [dfdz], ["z", "u"], ["dfdz"])
    h = ca.Function("pressure_h", [z], [y], ["z"], ["y"])
    H = ca.Function("pressure_H", [z], [dhdz], ["z"], ["dhdz"])
    fF = compile_function(ca.Function("pressure_fF", [z, uv], [z_next, dfdz], ["z", "u"], ["z_next", "dfdz"]))
    hH = ca.Function("pressure_hH", [z], [y, dhdz], ["z"], ["y", "dhdz"])
    mass = act.mass
    G = np.zeros((5, 4))
    G[:2, 0] = [dt**2 / (2 * mass), dt / mass]
    G[2, 1] = G[3, 2] = 1.0 / PRESSURE_SCALE
    G[4, 3] = 1.0
    Q = G @ np.diag([tuning.sigma_force**2, tuning.sigma_pressure**2, tuning.sigma_pressure**2, tuning.sigma_d**2]) @ G.T
    r_x = QUANTISATION_VARIANCE + tuning.noise_std**2
    r_p = (tuning.pressure_noise / PRESSURE_SCALE) ** 2
    R = np.diag([r_x, r_p, r_p]) if sensors else r_x
    return ObserverModel(f, F, h, H, Q, R, fF, hH)


def pressure_ekf(
    act: ActuatorParameters, control: ControlParameters, tuning: PressureTuning = PressureTuning(),
    sensors: bool = False, pressures0: tuple[float, float] | None = None,
) -> EKF:
    """The pressure EKF of ``act`` driven through ``control``'s friction function:
    :class:`msplab.mpc.observer.EKF` on :func:`pressure_observer_model`.

    It starts at rest at its first measurement with the chamber pressures ``pressures0``
    (Pa; None: :func:`msplab.models.actuator.equilibrium_pressures`, those that hold the load),
    initial standard deviations: position the encoder's, velocity 0.05 m/s, pressures 0.5 bar,
    offset 0.3 V. Its input is the control (V) held over the last sample.
    """
    model = pressure_observer_model(act, control, tuning, sensors)
    p_A, p_B = equilibrium_pressures(act) if pressures0 is None else pressures0
    z0 = np.array([0.0, 0.0, p_A / PRESSURE_SCALE, p_B / PRESSURE_SCALE, 0.0])
    P0 = [QUANTISATION_VARIANCE + tuning.noise_std**2, 0.05**2, 0.5**2, 0.5**2, 0.3**2]
    return EKF(model, P0=P0, z0=z0)


def measurement(x: float, p_A: float, p_B: float) -> np.ndarray:
    """The measurement vector of a filter with ``sensors=True`` from position (m) and pressures (Pa)."""
    return np.array([x, p_A / PRESSURE_SCALE, p_B / PRESSURE_SCALE])


def pressures(z: np.ndarray) -> np.ndarray:
    """Chamber pressures (p_A, p_B) in Pa of filter states ``z`` (..., 5)."""
    return np.asarray(z, float)[..., 2:4] * PRESSURE_SCALE
