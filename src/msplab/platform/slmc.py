"""The thesis's sliding-mode position controller (SLMC) of one actuator, sections 6.2-6.4.

Per 10 ms sample, with ``y`` the measured position and ``x_R = r[0]`` the reference (m):

    v[k]     velocity:      y -> s / (s/w1 + 1)  (first-order LPF at w1 = 50 rad/s, then d/dt)
    a[k]     acceleration:  v -> s / (s/w2 + 1)  (LPF at w2 = 100 rad/s, then d/dt)   (6.2.1)
    sigma    = -c1 (x_R - y) + c2 v + a,   c1 = w_n^2,  c2 = 2 zeta w_n               (6.2)
    u        = -V sat(sigma / phi)                                                  (6.3, 6.4)
    u_valve  = friction function of fig. 5.10 (offsets V_hi, V_low)                  (6.3)
    u_valve  = 5 V (closed) if x_R has not changed for more than 10 samples and
               |x_R - y| < 2 mm  (reference monitoring)                             (6.4)

``w_n`` and ``zeta`` come from the linear model (5.19)-(5.22) of the parameter set; ``V`` is
5 V and ``phi`` the boundary layer (250 for the single actuator of chapter 6, Table 7.1 per
cylinder). The ``K_e x`` term of (6.1) is left out, as the thesis does. Inside the boundary
layer the law is the state feedback (6.5), ``u = -(V/phi) [-c1, c2, 1] (x_R - y, v, a)``.

Discretisation (say how)
------------------------
Each filter-and-differentiate block ``w s / (s + w)`` is discretised at 100 Hz with
``scipy.signal.cont2discrete(..., method="bilinear")`` (Tustin), once per controller; the
result is a first-order difference equation
``v[k] = b0 y[k] + b1 y[k-1] - a1 v[k-1]`` (at 50 rad/s: b0 = 40 1/s, b1 = -40 1/s,
a1 = -0.6; at 100 rad/s: 200/3, -200/3, -1/3), run on plain floats. Tustin keeps the
filters' zero at DC exactly (a constant position gives zero velocity) and their pole
inside the unit circle for any cut-off. Other ``scipy`` methods (``"zoh"``,
``"backward_diff"``, ...) can be chosen with ``discretisation``. On the first sample after
:meth:`SLMC.reset` the filters start at rest at the measured position (v = a = 0).

The modified saturation of fig. 8.10
------------------------------------
The figure itself is not in the text; the words are "the valve opening or control input was
increased nonlinearly with respect to the total control feedback". This module's
reconstruction keeps the small-signal slope (so the closed-loop poles of fig. 6.4 are
unchanged) and adds a quadratic term, ``sat_mod(s) = sgn(s) min(1, |s| + g s^2)`` with
``s = sigma / phi`` and ``g = modified_gain`` (default 1: full opening already at
|s| = 0.618 instead of 1).

Faults
------
A non-finite measurement or reference raises :class:`~msplab.platform.controller.ControllerError`
naming the sample time and the value; the controller's state is left as it was before the
call, so a caller (the hardware node) can close the valve, flag the fault and carry on. The
controller never returns a NaN command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import signal

from msplab.models.friction_function import valve_expr
from msplab.models.linear import SAMPLE_TIME, linear_model
from msplab.models.parameters import (
    VALVE_CLOSED,
    Parameters,
    require_at_most,
    require_non_negative,
    require_positive,
    resolve,
)
from msplab.platform.controller import ControllerError, check_options, cylinder_control, finite_scalar


DISCRETISATIONS = ("bilinear", "zoh", "foh", "backward_diff", "euler")
"""``scipy.signal.cont2discrete`` methods accepted for the feedback filters."""

SATURATIONS = ("linear", "modified")
"""``"linear"`` is (6.4); ``"modified"`` the reconstruction of fig. 8.10 (module docstring)."""


@dataclass(frozen=True)
class SLMCSettings:
    """Numbers of one SLMC (SI units; V for voltages)."""

    c1: float
    """Sliding-surface position coefficient, 1/s^2 (thesis: w_n^2)."""
    c2: float
    """Sliding-surface velocity coefficient, 1/s (thesis: 2 zeta w_n)."""
    phi: float = 250.0
    """Boundary layer thickness of (6.4), m/s^2 (the thesis's unitless 250)."""
    V: float = 5.0
    """Switching gain, V (the valve's 5 V half range)."""
    V_hi: float = 0.59
    """Upper valve offset of the friction function, V."""
    V_low: float = 0.78
    """Lower valve offset of the friction function, V."""
    w1: float = 50.0
    """Cut-off of the position low-pass filter before the first differentiation, rad/s."""
    w2: float = 100.0
    """Cut-off of the velocity low-pass filter before the second differentiation, rad/s."""
    dt: float = SAMPLE_TIME
    """Sample period, s."""
    discretisation: str = "bilinear"
    """``scipy.signal.cont2discrete`` method for the two filters (:data:`DISCRETISATIONS`)."""
    friction_function: bool = True
    """Apply the friction function of fig. 5.10 (False: u_valve = 5 + u, as fig. 6.8's 'without')."""
    reference_monitoring: bool = True
    """Close the valve on a constant, reached reference (section 6.4)."""
    hold_steps: int = 10
    """Reference monitoring engages once the reference has been constant for more than this many samples."""
    hold_band: float = 2.0e-3
    """Reference monitoring closes the valve while |x_R - y| is below this, m."""
    hold_tolerance: float = 1.0e-9
    """Two reference samples closer than this count as 'the same', m."""
    saturation: str = "linear"
    """Saturation function: ``"linear"`` (6.4) or ``"modified"`` (fig. 8.10, reconstructed)."""
    modified_gain: float = 1.0
    """g of the modified saturation ``min(1, |s| + g s^2)``, dimensionless."""

    def __post_init__(self) -> None:
        require_positive(self, "c1", "c2", "phi", "V", "w1", "w2", "dt", "hold_band", error=ControllerError)
        require_non_negative(self, "V_hi", "V_low", "hold_tolerance", "modified_gain", error=ControllerError)
        require_at_most(self, 5.0, "V", "V_hi", "V_low", unit="V", error=ControllerError)
        if self.discretisation not in DISCRETISATIONS:
            raise ControllerError(
                f"SLMCSettings.discretisation = {self.discretisation!r}: allowed {', '.join(DISCRETISATIONS)}"
            )
        if self.saturation not in SATURATIONS:
            raise ControllerError(
                f"SLMCSettings.saturation = {self.saturation!r}: allowed {', '.join(SATURATIONS)}"
            )
        if not (isinstance(self.hold_steps, int) and self.hold_steps >= 1):
            raise ControllerError(f"SLMCSettings.hold_steps = {self.hold_steps!r}: must be an integer >= 1")


def derivative_filter(cutoff: float, dt: float, method: str = "bilinear") -> tuple[float, float, float]:
    """Coefficients of the discretised filter-and-differentiate block ``cutoff s / (s + cutoff)``.

    Parameters
    ----------
    cutoff : float
        Low-pass cut-off w, rad/s.
    dt : float
        Sample period, s.
    method : str
        ``scipy.signal.cont2discrete`` method.

    Returns
    -------
    (b0, b1, a1) : tuple of float
        ``out[k] = b0 in[k] + b1 in[k-1] - a1 out[k-1]``; b0, b1 in 1/s.
    """
    num, den, _ = signal.cont2discrete(([cutoff, 0.0], [1.0, cutoff]), dt, method=method)
    num = np.atleast_1d(np.squeeze(num))
    b0, b1 = (float(num[0]), float(num[1])) if num.size == 2 else (0.0, float(num[0]))
    return b0 / den[0], b1 / den[0], float(den[1] / den[0])


def sample_inputs(t: float, y: Any, r: Any) -> tuple[float, float]:
    """The checked ``(y, r[0])`` (m) of one SLMC sample (:meth:`SLMC.step` for the arguments).

    Raises
    ------
    ControllerError
        If ``y`` or ``r[0]`` is not one finite value (the message names which, and ``t``).
    """
    y = finite_scalar(y, "measured position y", t, "SLMC")
    return y, finite_scalar(r if isinstance(r, (float, int)) else r[0], "reference r[0]", t, "SLMC")


class SLMC:
    """Sliding-mode position controller of one actuator (module docstring for the law).

    Parameters
    ----------
    settings : SLMCSettings
        The controller's numbers.

    Attributes
    ----------
    preview : int
        Reference samples read per step (1: only r[0]).
    velocity, acceleration : float
        Filtered derivative estimates of the last step, m/s and m/s^2.
    sigma : float
        Switching function of the last step, m/s^2.
    u : float
        Control input of the last step before the friction function, V in [-5, 5]
        (0 while reference monitoring holds the valve closed).
    held : bool
        Reference monitoring closed the valve on the last step.
    """

    preview = 1

    def __init__(self, settings: SLMCSettings) -> None:
        self.settings = settings
        self._configure()
        self.reset()

    @classmethod
    def from_params(
        cls, params: Parameters | str | None = None, cylinder: int | None = None, **overrides: Any
    ) -> "SLMC":
        """The thesis's SLMC for a parameter set.

        Parameters
        ----------
        params : Parameters, str or None
            Parameter set (or preset name; None: ``"thesis"``). ``c1 = w_n^2`` and
            ``c2 = 2 zeta w_n`` come from its linear model (Table B.2).
        cylinder : int or None
            None: the single actuator of chapter 6 (``params.control``); 0, 1 or 2: the
            platform cylinder 1, 2 or 3 of Table 7.1 (``params.cylinders``).
        **overrides
            Any :class:`SLMCSettings` field (e.g. ``phi=150``, ``friction_function=False``).

        Raises
        ------
        ControllerError
            For an unknown field or cylinder index, or a value out of range.
        """
        params = resolve(params)
        control = cylinder_control(params, cylinder, "SLMC")
        check_options(SLMCSettings, overrides, "SLMC")
        model = linear_model(params.linear)
        base = SLMCSettings(
            c1=model.wn**2,
            c2=2.0 * model.zeta * model.wn,
            phi=control.phi,
            V=control.V,
            V_hi=control.V_hi,
            V_low=control.V_low,
        )
        return cls(replace(base, **overrides))

    @classmethod
    def lag_matched(
        cls, params: Parameters | str | None = None, cylinder: int | None = None, **overrides: Any
    ) -> "SLMC":
        """The SLMC with phi chosen so that every cylinder has the single actuator's lag.

        The SLMC's low-frequency lag is about ``phi / (V c1 K_v) + c2 / c1`` (its linear
        loop with the friction function's unit slope). Table 7.1's unequal phi give the three
        cylinders lags of about 205, 260 and 170 ms, which tilt the platform under heave.
        Here the target lag is that of ``params.control`` (chapter 6, phi = 250) and each
        cylinder's phi is ``V_i c1 K_v (lag - c2 / c1)``. A parameter set has one K_v (its
        linear model), so cylinders with the same switching gain V get the same phi (250 on
        the thesis set); Table 7.1's offsets stay per cylinder.

        Parameters
        ----------
        params, cylinder, **overrides
            As :meth:`from_params` (``phi`` may not be overridden).
        """
        if "phi" in overrides:
            raise ControllerError("SLMC.lag_matched chooses phi itself; do not pass phi")
        params = resolve(params)
        model = linear_model(params.linear)
        c1, c2 = model.wn**2, 2.0 * model.zeta * model.wn
        single = params.control
        lag = single.phi / (single.V * c1 * model.Kv) + c2 / c1
        control = cylinder_control(params, cylinder, "SLMC")
        phi = control.V * c1 * model.Kv * (lag - c2 / c1)
        return cls.from_params(params, cylinder=cylinder, phi=phi, **overrides)

    def configure(self, **changes: Any) -> None:
        """Change settings (e.g. ``phi``, ``V_hi`` from the bus) without resetting the filters.

        Parameters
        ----------
        **changes
            :class:`SLMCSettings` fields and their new values (units as there).
        """
        self.settings = replace(self.settings, **changes)
        self._configure()

    def _configure(self) -> None:
        s = self.settings
        self._b0v, self._b1v, self._a1v = derivative_filter(s.w1, s.dt, s.discretisation)
        self._b0a, self._b1a, self._a1a = derivative_filter(s.w2, s.dt, s.discretisation)

    def reset(self) -> None:
        """Forget the filter states and the reference-monitoring counter."""
        self._started = False
        self._y_prev = 0.0
        self._v_prev = 0.0
        self._r_prev = math.nan
        self._same = 0
        self.velocity = 0.0
        self.acceleration = 0.0
        self.sigma = 0.0
        self.u = 0.0
        self.held = False

    def step(self, t: float, y: Any, r: Any) -> float:
        """One sample of the SLMC.

        Parameters
        ----------
        t : float
            Sample time, s (used in error messages only; the law assumes one call per ``dt``).
        y : float or array of one value
            Measured position, m.
        r : float or array, shape (K,)
            Reference preview, m; only ``r[0]`` is used.

        Returns
        -------
        float
            Valve voltage, V in [0, 10].

        Raises
        ------
        ControllerError
            If ``y`` or ``r[0]`` is not finite (the state is left unchanged).
        """
        y, x_ref = sample_inputs(t, y, r)
        s = self.settings
        if not self._started:
            self._started = True
            self._y_prev = y
        v = self._b0v * y + self._b1v * self._y_prev - self._a1v * self.velocity
        a = self._b0a * v + self._b1a * self._v_prev - self._a1a * self.acceleration
        self._y_prev, self._v_prev = y, v
        self.velocity, self.acceleration = v, a

        if abs(x_ref - self._r_prev) <= s.hold_tolerance:
            self._same += 1
        else:
            self._same = 1
        self._r_prev = x_ref
        error = x_ref - y
        sigma = -s.c1 * error + s.c2 * v + a
        self.sigma = sigma
        if s.reference_monitoring and self._same > s.hold_steps and abs(error) < s.hold_band:
            self.held = True
            self.u = 0.0
            return VALVE_CLOSED
        self.held = False
        ratio = sigma / s.phi
        if s.saturation == "modified":
            ratio = math.copysign(abs(ratio) + s.modified_gain * ratio * ratio, ratio)
        if ratio > 1.0:
            ratio = 1.0
        elif ratio < -1.0:
            ratio = -1.0
        u = -s.V * ratio
        self.u = u
        if s.friction_function:
            return valve_expr(u, s.V_hi, s.V_low)
        return VALVE_CLOSED + u
