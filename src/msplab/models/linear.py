"""The simplified linear model of section 5.2: a mass-spring-damper behind an integrator.

    k      = 4 kappa P_s A^2 / V_T                                     (5.20)
    w_n    = sqrt(k / M)                                               (5.19, 5.21)
    zeta   = beta / (2 sqrt(M k))                                      (5.22)
    x''' + 2 zeta w_n x'' + w_n^2 x' = K_v w_n^2 u                     (5.23, dots restored)
    G_p(s) = K_v w_n^2 / (s (s^2 + 2 zeta w_n s + w_n^2))               (5.24)

with u the control input *after* the friction function (fig. 5.8). Table B.2's values
give k = 10225 N/m (the table prints 10181, a slip: its own w_n = 22.61 rad/s and
zeta = 0.387 follow from 10225), w_n = 22.61 rad/s, zeta = 0.387.

State space: states (x, xdot, xddot), input u (V), output x (m); the 100 Hz discrete
model is the zero-order-hold discretisation (the valve command is held per sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy import signal

from msplab.models.parameters import SAMPLE_TIME, ActuatorParameters, LinearParameters


@dataclass(frozen=True)
class LinearModel:
    """Numbers of the linear model for one parameter set (SI units)."""

    k: float
    """Pneumatic spring stiffness, N/m."""
    wn: float
    """Natural frequency, rad/s."""
    zeta: float
    """Damping ratio."""
    Kv: float
    """Velocity gain, m/(V s)."""

    @property
    def A(self) -> np.ndarray:
        """Continuous state matrix, shape (3, 3)."""
        return np.array([[0, 1, 0], [0, 0, 1], [0, -self.wn**2, -2 * self.zeta * self.wn]], float)

    @property
    def B(self) -> np.ndarray:
        """Continuous input matrix, shape (3, 1), m/(V s^3)."""
        return np.array([[0.0], [0.0], [self.Kv * self.wn**2]])

    @property
    def C(self) -> np.ndarray:
        """Output matrix (position), shape (1, 3)."""
        return np.array([[1.0, 0.0, 0.0]])

    @property
    def poles(self) -> np.ndarray:
        """Open-loop poles (fig. 5.7), rad/s, shape (3,): the integrator and the complex pair."""
        return np.roots([1.0, 2 * self.zeta * self.wn, self.wn**2, 0.0])

    def transfer_function(self) -> signal.TransferFunction:
        """G_p(s) of (5.24), m/V."""
        return signal.TransferFunction([self.Kv * self.wn**2], [1.0, 2 * self.zeta * self.wn, self.wn**2, 0.0])

    def discrete(self, dt: float = SAMPLE_TIME) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ZOH discretisation ``(Ad, Bd, Cd)`` at ``dt`` (s), shapes (3,3), (3,1), (1,3)."""
        Ad, Bd, Cd, _, _ = signal.cont2discrete((self.A, self.B, self.C, np.zeros((1, 1))), dt, "zoh")
        return Ad, Bd, Cd

    def ode(self) -> ca.Function:
        """``linear(s[3], u) -> ds[3]``: (5.23) as a CasADi Function."""
        s, u = ca.SX.sym("s", 3), ca.SX.sym("u")
        ds = ca.mtimes(ca.DM(self.A), s) + ca.DM(self.B) * u
        return ca.Function("linear", [s, u], [ds], ["s", "u"], ["ds"])


def stiffness(params: LinearParameters) -> float:
    """k = 4 kappa P_s A^2 / V_T (5.20), N/m."""
    return 4.0 * params.kappa * params.P_supply * params.area**2 / params.volume_total


def stiffness_scale(actuator: ActuatorParameters, x):
    """k(x) / k(mid-stroke): the pneumatic spring at piston position ``x`` (m, float or SX).

    (5.20) is the spring of two closed chambers at mid-stroke; at any position the
    chambers' springs add as ``kappa (p_A A_A^2 / V_A(x) + p_B A_B^2 / V_B(x))`` with
    ``V_A = V_dA + A_A x``, ``V_B = V_dB + A_B (L - x)`` and the chamber pressures at rest
    (:func:`msplab.models.actuator.equilibrium_pressures`). This ratio is 1 at mid-stroke
    and grows without bound toward the ends (on the thesis's actuator: about 5 at 5 cm and
    14 at 1 cm from the end), so w_n grows as its square root while 2 zeta w_n = beta / M
    stays. ``tests/test_linear.py`` checks it against the eigenvalues of the nonlinear
    model's Jacobian (5.12-5.18).
    """
    return _spring(actuator, x) / _spring(actuator, 0.5 * actuator.stroke)


def natural_frequency(actuator: ActuatorParameters) -> float:
    """w_n of the actuator at rest at mid-stroke, rad/s: ``sqrt(k / M)`` with the chambers'
    spring ``k = kappa (p_A A_A^2 / V_A + p_B A_B^2 / V_B)`` at their rest pressures (that of
    :func:`stiffness_scale`) and the moving mass ``M``: the frequency at which the piston
    swings with the valve closed, its amplitude ``v / w_n`` from a velocity ``v``."""
    return math.sqrt(actuator.kappa * _spring(actuator, 0.5 * actuator.stroke) / actuator.mass)


def _spring(a: ActuatorParameters, position):
    """``p_A A_A^2 / V_A + p_B A_B^2 / V_B`` at ``position`` (m) with the rest pressures, N/m per kappa."""
    from msplab.models.actuator import equilibrium_pressures

    p_A, p_B = equilibrium_pressures(a)
    V_A = a.dead_volume_A + a.area_A * position
    V_B = a.dead_volume_B + a.area_B * (a.stroke - position)
    return p_A * a.area_A**2 / V_A + p_B * a.area_B**2 / V_B


def linear_model(params: LinearParameters) -> LinearModel:
    """The linear model's k, w_n, zeta and K_v from Table B.2-style parameters."""
    k = stiffness(params)
    return LinearModel(
        k=k,
        wn=math.sqrt(k / params.mass),
        zeta=params.beta / (2.0 * math.sqrt(params.mass * k)),
        Kv=params.Kv,
    )
