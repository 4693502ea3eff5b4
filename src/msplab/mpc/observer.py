"""The EKF observer of one actuator: position, velocity, acceleration, an input offset and gain.

Model
-----
The linear model of :mod:`msplab.models.linear` (5.23, states ``s = (x, xdot, xddot)``,
input the control ``u`` after the friction function), discretised by zero-order hold at
10 ms, with an input-disturbance state ``d`` (V) added to the control and a gain state
``g`` (dimensionless) multiplying it::

    s[k+1] = Ad s[k] + Bd (g[k] u[k] + d[k])
    d[k+1] = d[k] + w_d[k]                    (random walk)
    g[k+1] = g[k] + w_g[k]                    (random walk, from 1: the design's K_v)
    y[k]   = x[k] + v[k]                      (encoder)

``d`` absorbs whatever makes the plant's velocity differ from ``K_v u`` by a constant at
low frequency (valve offsets not matching the friction function's, a load), so a
controller that subtracts it tracks without a steady offset. ``g`` is the plant's velocity
gain over the design's ``K_v``: a supply pressure, a mass or a valve unlike the design's
change the velocity in proportion to the opening, which no constant offset can absorb (on a
step at full opening an offset-only filter takes the missing velocity for an offset and
keeps it when the valve turns to brake). The two are told apart by the control's changes:
at rest with the valve still, ``g`` is not observable and only its variance grows. Filtering runs through
filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter`, with the state transition and
its Jacobian from CasADi (``predict_x`` is overridden, as filterpy's docs suggest for a
nonlinear transition); for this linear model the Jacobian is constant and the EKF is the
Kalman filter, but the same class runs any discrete model given as CasADi Functions.

Tuning
------
- Measurement noise: the encoder quantises to q = 15 pi / 128 mm, a uniform error of
  variance ``R = q^2 / 12`` (1.13e-8 m^2), plus any noise variance the caller adds.
- Process noise: the model's error is carried as an input-equivalent white noise ``w_u``
  (V, std ``sigma_u``) on the control, entering through ``Bd`` like the control does,
  and the disturbance's random walk ``w_d`` (V per sample, std ``sigma_d``):
  and the gain's (``w_g``, per sample, std ``sigma_g``):
  ``Q = G diag(sigma_u^2, sigma_d^2, sigma_g^2) G^T`` with ``G = [[Bd, 0, 0], [0, 1, 0],
  [0, 0, 1]]``. ``sigma_u`` sets how much the filter trusts the model's acceleration
  between counts, ``sigma_d`` how fast the offset estimate follows a change (its time
  constant is set by the ratio ``sigma_d / sigma_u`` and R), ``sigma_g`` the gain's.
  ``sigma_g = 0`` (with the gain's initial variance 0) keeps ``g = 1``: the offset-only filter.

Sample order: at sample k the filter predicts with the control held over the previous
sample, then updates with the position read at k; the controller then acts on the
updated estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from msplab.compiled import BufferedCall
from msplab.models.linear import LinearModel
from msplab.models.parameters import SAMPLE_TIME
from msplab.twin import ENCODER_STEP

QUANTISATION_VARIANCE = ENCODER_STEP**2 / 12.0
"""Variance of the encoder's rounding error, m^2 (q^2 / 12)."""

GAIN_PRIOR = 0.2
"""Std of the gain state's initial value about 1 (the design's K_v within 20 %, one sigma)."""

STATE_NAMES = ("x", "xdot", "xddot", "d", "g")
"""Observer states: position m, velocity m/s, acceleration m/s^2, input offset V, input gain (1)."""


@dataclass(frozen=True)
class ObserverTuning:
    """Noise figures of the observer (module docstring, "Tuning")."""

    sigma_u: float = 0.05
    """Std of the input-equivalent process noise, V."""
    sigma_d: float = 0.01
    """Std of the offset's random walk per 10 ms sample, V."""
    noise_std: float = 0.0
    """Std of the encoder noise on top of quantisation, m."""
    sigma_g: float = 0.01
    """Std of the gain's random walk per 10 ms sample (dimensionless; 0: the gain stays 1)."""

    def __post_init__(self) -> None:
        for name in ("sigma_u", "sigma_d", "noise_std", "sigma_g"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"ObserverTuning.{name} = {value!r}: must be finite and >= 0")
        if self.sigma_u == 0.0 and self.sigma_d == 0.0:
            raise ValueError("ObserverTuning: sigma_u and sigma_d are both 0, the filter would stop listening")

    @property
    def R(self) -> float:
        """Measurement variance, m^2: quantisation plus encoder noise."""
        return QUANTISATION_VARIANCE + self.noise_std**2


SCHEDULE_SUBSTEPS = 8
"""RK4 steps per 10 ms sample of the position-scheduled model (:func:`scheduled_matrices`)."""


def scheduled_matrices(model: LinearModel, scale, dt: float = SAMPLE_TIME, substeps: int = SCHEDULE_SUBSTEPS):
    """``(Phi, Gamma)`` of the augmented model at a piston position, as SX in that position.

    The linear model with its spring scaled by ``scale(x)`` (:func:`msplab.models.linear.
    stiffness_scale`): ``w_n^2 -> w_n^2 s(x)`` in the state matrix and in ``K_v w_n^2``,
    ``2 zeta w_n`` unchanged, the position frozen over the sample. The sample's transition
    is RK4 at ``dt / substeps`` of the continuous model with the held control and offset as
    states (exact ZOH needs a matrix exponential, which SX has not); at mid-stroke it
    matches :func:`augmented_matrices` to about 1e-8.

    Returns
    -------
    x : casadi.SX
        The position symbol, m.
    Phi, Gamma : casadi.SX, shapes (4, 4), (4, 1)
    """
    x = ca.SX.sym("x_schedule")
    w2 = model.wn**2 * scale(x)
    A = ca.SX.zeros(5, 5)
    A[0, 1] = A[1, 2] = 1.0
    A[2, 1] = -w2
    A[2, 2] = -2.0 * model.zeta * model.wn
    A[2, 3] = A[2, 4] = model.Kv * w2
    hA = A * (dt / substeps)
    step = ca.SX.eye(5) + hA + ca.mtimes(hA, hA) / 2 + ca.mtimes([hA, hA, hA]) / 6 + ca.mtimes([hA, hA, hA, hA]) / 24
    E = ca.SX.eye(5)
    for _ in range(substeps):
        E = ca.mtimes(step, E)
    return x, E[:4, :4], E[:4, 4]


def augmented_matrices(model: LinearModel, dt: float = SAMPLE_TIME) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of the augmented model ``z+ = Phi z + Gamma u``, shapes (4, 4), (4, 1)."""
    Ad, Bd, _ = model.discrete(dt)
    Phi = np.zeros((4, 4))
    Phi[:3, :3] = Ad
    Phi[:3, 3:] = Bd
    Phi[3, 3] = 1.0
    Gamma = np.zeros((4, 1))
    Gamma[:3] = Bd
    return Phi, Gamma


@dataclass(frozen=True)
class ObserverModel:
    """A discrete model the EKF runs, as CasADi Functions.

    Attributes
    ----------
    f : casadi.Function
        ``f(z[n], u) -> z_next[n]``: one sample of the model.
    F : casadi.Function
        ``F(z[n], u) -> dfdz[n, n]``: its Jacobian (CasADi AD).
    h : casadi.Function
        ``h(z[n]) -> y[m]``: the measurement (the position, m; more where sensors add to it).
    H : casadi.Function
        ``H(z[n]) -> dhdz[m, n]``.
    fF, hH : casadi.Function
        ``fF(z, u) -> (z_next, dfdz)`` and ``hH(z) -> (y, dhdz)``: each pair in one call
        (what the filter runs per sample).
    z0, P0 : ndarray, shape (n,), or None
        The state an :class:`EKF` on the model starts from and the diagonal of its initial
        covariance (None: :class:`EKF`'s defaults).
    Q : ndarray, shape (n, n)
        Process noise covariance per sample.
    R : float or ndarray, shape (m, m)
        Measurement variance, m^2 (a covariance matrix for m > 1 measurements).
    """

    f: ca.Function
    F: ca.Function
    h: ca.Function
    H: ca.Function
    Q: np.ndarray
    R: float
    fF: ca.Function
    hH: ca.Function
    z0: np.ndarray | None = None
    P0: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of states."""
        return self.f.size1_in(0)


def linear_observer_model(
    model: LinearModel, tuning: ObserverTuning = ObserverTuning(), dt: float = SAMPLE_TIME, scale=None
) -> ObserverModel:
    """The offset- and gain-augmented linear model (module docstring) for ``model`` at ``dt`` (s).

    ``scale``: None for the mid-stroke model (5.20); else ``scale(x)`` (e.g.
    :func:`msplab.models.linear.stiffness_scale`) schedules the spring on the estimated
    position (:func:`scheduled_matrices`), and the filter is an EKF proper: its Jacobian
    carries the derivative of the transition with respect to the position (and, with the
    gain state, to the gain). It starts at rest with ``g = 1`` (the design's ``K_v``),
    the gain's initial variance (0.2)^2, or 0 for ``tuning.sigma_g = 0``.
    """
    Phi, Gamma = augmented_matrices(model, dt)
    z, u = ca.SX.sym("z", 5), ca.SX.sym("u")
    u_gain = z[4] * u  # the control through the plant's gain, before the offset
    if scale is None:
        z4_next = ca.mtimes(ca.DM(Phi), z[:4]) + ca.DM(Gamma) * u_gain
    else:
        x, Phi_x, Gamma_x = scheduled_matrices(model, scale, dt)
        z4_next = ca.substitute(ca.mtimes(Phi_x, z[:4]) + Gamma_x * u_gain, x, z[0])
    z_next = ca.vertcat(z4_next, z[4])
    f = ca.Function("observer_f", [z, u], [z_next], ["z", "u"], ["z_next"])
    F = ca.Function("observer_F", [z, u], [ca.jacobian(z_next, z)], ["z", "u"], ["dfdz"])
    h = ca.Function("observer_h", [z], [z[0]], ["z"], ["y"])
    H = ca.Function("observer_H", [z], [ca.jacobian(z[0], z)], ["z"], ["dhdz"])
    G = np.zeros((5, 3))
    G[:3, 0:1] = Gamma[:3]
    G[3, 1] = G[4, 2] = 1.0
    Q = G @ np.diag([tuning.sigma_u**2, tuning.sigma_d**2, tuning.sigma_g**2]) @ G.T
    # dense outputs: the filter evaluates them into bound arrays (compiled.BufferedCall)
    fF = ca.Function("observer_fF", [z, u], [z_next, ca.densify(ca.jacobian(z_next, z))], ["z", "u"], ["z_next", "dfdz"])
    hH = ca.Function("observer_hH", [z], [z[0], ca.densify(ca.jacobian(z[0], z))], ["z"], ["y", "dhdz"])
    z0 = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    P0 = np.array([tuning.R, 0.05**2, 1.0**2, 0.3**2, GAIN_PRIOR**2 if tuning.sigma_g > 0.0 else 0.0])
    return ObserverModel(f, F, h, H, Q, tuning.R, fF, hH, z0, P0)


class _CasadiEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the transition ``f`` and Jacobian ``F`` of an :class:`ObserverModel`
    (``fF`` evaluated into bound arrays, :class:`msplab.compiled.BufferedCall`).

    ``F`` is the bound Jacobian itself, not a copy: filterpy only reads it, right after
    :meth:`predict_x` has evaluated it at the state being predicted.
    """

    def __init__(self, model: ObserverModel) -> None:
        n = model.n
        super().__init__(dim_x=n, dim_z=model.h.size1_out(0))
        self._fF = BufferedCall(model.fF)
        self._z_in, self._u_in = self._fF.inputs
        x_next, F = self._fF.outputs
        self._x_next, self.F = x_next.reshape(n, 1), F.reshape(n, n, order="F")

    def predict_x(self, u=0.0) -> None:
        self._z_in[:] = self.x[:, 0]
        self._u_in[0] = u
        self._fF.evaluate()
        self.x = self._x_next.copy()


class EKF:
    """The observer of one actuator (module docstring).

    Parameters
    ----------
    model : ObserverModel
        Discrete model, noise covariances.
    P0 : array_like, shape (n,)
        Initial variances (diagonal of P). Default: the model's ``P0``, else position R,
        velocity (0.05 m/s)^2, acceleration (1 m/s^2)^2, offset (0.3 V)^2, 1 for any further state.
    z0 : array_like, shape (n,) or None
        State the filter starts from (its position replaced by the first measurement);
        None: the model's ``z0``, else zeros (at rest).

    Attributes
    ----------
    z : ndarray, shape (n,)
        Last estimate (after the update), in :data:`STATE_NAMES` units.
    P : ndarray, shape (n, n)
        Its covariance.
    """

    def __init__(self, model: ObserverModel, P0=None, z0=None) -> None:
        self.model = model
        z0 = model.z0 if z0 is None else z0
        P0 = model.P0 if P0 is None else P0
        self.z0 = np.zeros(model.n) if z0 is None else np.array(z0, float).reshape(model.n)
        self._dim_z = model.h.size1_out(0)
        if P0 is None:
            P0 = [model.R, 0.05**2, 1.0**2, 0.3**2][: model.n] + [1.0] * max(0, model.n - 4)
        self.P0 = np.diag(np.asarray(P0, float))
        self._hH = BufferedCall(model.hH)
        (self._hH_z,) = self._hH.inputs
        y_next, H = self._hH.outputs
        self._y_next, self._H = y_next.reshape(self._dim_z, 1), H.reshape(self._dim_z, model.n, order="F")
        self._filter = _CasadiEKF(model)
        self._filter.Q = model.Q
        self._filter.R = np.atleast_2d(model.R)
        self.reset()

    def reset(self, y0: float | None = None) -> None:
        """Forget the estimate; the next :meth:`step` starts at rest at its measurement."""
        self._started = y0 is not None
        self._filter.x = self.z0.reshape(-1, 1).copy()
        if y0 is not None:
            self._filter.x[0, 0] = y0
        self._filter.P = self.P0.copy()

    def _Hj(self, x: np.ndarray) -> np.ndarray:
        """filterpy's HJacobian: evaluates h and H in one call, keeps h for :meth:`_hx`; H is
        the bound Jacobian (filterpy reads it within the update that asked for it)."""
        self._hH_z[:] = x[:, 0]
        self._hH.evaluate()
        return self._H

    def _hx(self, x: np.ndarray) -> np.ndarray:
        """filterpy's Hx, called right after :meth:`_Hj` at the same state: the bound h (filterpy
        subtracts it from the measurement into a new array)."""
        return self._y_next

    @property
    def z(self) -> np.ndarray:
        return self._filter.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        return self._filter.P.copy()

    def step(self, y: float, u_prev: float) -> np.ndarray:
        """Predict with the control ``u_prev`` (V) held over the last sample, update with ``y`` (m;
        for a model with more measurements, the vector its ``h`` gives).

        The first call after :meth:`reset` only initialises the position to ``y`` (its first entry).

        Returns
        -------
        ndarray, shape (n,)
            The updated estimate.
        """
        # z goes in as shape (1, 1): with shape (1,) filterpy's x + K @ residual broadcasts the
        # state to (n, n) and adds the position innovation to every state
        y = np.array([[y]]) if self._dim_z == 1 else np.asarray(y, float).reshape(-1, 1)
        if not self._started:
            self._started = True
            self._filter.x[0, 0] = y[0, 0]
            self._filter.update(y, self._Hj, self._hx)
            return self.z
        self._filter.predict(u=u_prev)
        self._filter.update(y, self._Hj, self._hx)
        return self.z

    def step_function(self) -> ca.Function:
        """``ekf_step(z[n], P[n,n], u, y) -> (z_next[n], P_next[n,n])``: one predict and update.

        The same equations as filterpy's ``predict`` then ``update`` (Joseph form), as a
        CasADi Function for code generation; the tests check it against :meth:`step`.
        """
        m = self.model
        if self._dim_z != 1:
            raise ValueError(f"EKF.step_function: the model measures {self._dim_z} values; only the encoder alone (1) is generated")
        n = m.n
        z, u, y = ca.SX.sym("z", n), ca.SX.sym("u"), ca.SX.sym("y")
        P = ca.SX.sym("P", n, n)
        F = m.F(z, u)
        zp = m.f(z, u)
        Pp = ca.mtimes([F, P, F.T]) + ca.DM(m.Q)
        H = m.H(zp)
        S = ca.mtimes([H, Pp, H.T]) + m.R
        K = ca.mtimes(Pp, H.T) / S
        z_next = zp + K * (y - m.h(zp))
        I_KH = ca.DM.eye(n) - ca.mtimes(K, H)
        P_next = ca.mtimes([I_KH, Pp, I_KH.T]) + m.R * ca.mtimes(K, K.T)
        return ca.Function("ekf_step", [z, P, u, y], [z_next, P_next], ["z", "P", "u", "y"], ["z_next", "P_next"])
