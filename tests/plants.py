"""Test plants that are *not* msplab's twin, and their answer keys by the thesis's procedures.

A :class:`ForeignPlant` is a servo-pneumatic actuator written here from scratch, sharing no code
with :mod:`msplab.models` or :mod:`msplab.twin`:

* valve: ISO 6358 flow through each metering path, ``mdot = C(s) p_up rho_0 phi(p_down/p_up)``,
  ``phi = sqrt(1 - ((r - b)/(1 - b))^2)`` above the critical ratio ``b`` (1 below it), made
  linear in (1 - r) above r = 0.99; the sonic conductance opens as ``C = C_max s^n`` with a
  per-direction overlap, a null offset and a quadratic (rounded) edge of its own width;
* chambers: polytropic (exponent ``n_poly``) filling and emptying;
* friction: LuGre (bristle state z) or a regularised Stribeck law with viscous term;
* integrator: fixed-step classical RK4 at ``h`` (0.5 ms) over each 10 ms valve hold, written
  out in CasADi SX (so a 60 s log takes a fraction of a second);
* supply pressure other than the thesis's 7 bar absolute, a load force of its own;
* the encoder of the rig: 15 pi / 128 mm steps at 100 Hz.

API
---
``plant = ForeignPlant(spec)``; ``plant.reset([x0])``; ``plant.step([u_valve]) -> y`` (m,
shape (1,): hold one 10 ms sample, quantised reading at its end; this is
:class:`msplab.identification.experiments.Plant`, so ``experiments.run`` plays any design on
it and closed-loop tests can drive it); ``plant.simulate(u_valve, x0) -> (t, x_encoder)``;
``plant.states(u_valve, x0) -> z`` (true states, (N + 1, 5): x, v, p_A, p_B, z_bristle).

Answer keys (:func:`key_offsets`, :func:`key_kv`) come from the plant's own equations and true
states, never its constructor arguments: an offset is the constant valve voltage (from 5 V)
whose run reaches a mean velocity of 2.5 cm/s (section 5.2.2, found by bisection); K_v is the
steady velocity of the +-0.5 V steps through the friction function with those offsets, per
volt (5.25), the steady velocity being the one at which the plant's equations have zero
acceleration and zero chamber-pressure rates (:func:`steady_state`). The thesis read it as the
mean velocity over the middle half of a full-stroke step (:func:`midstroke_kv`); on these rigs
that mean is still a transient (the chambers' slow mode has a time constant that grows with
the chamber length, so a longer stroke only stretches the approach: see
tests/test_ident_foreign.py), and is kept only as the start of the zero-rate solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import fsolve

ENCODER = 15.0 * np.pi / 128.0 * 1e-3
"""Encoder resolution, m."""
DT = 0.01
"""Sample and valve-hold period, s."""


@dataclass(frozen=True)
class ForeignSpec:
    """Constructor values of a foreign actuator (SI; valve voltages in V)."""

    name: str
    supply: float
    """Supply pressure, Pa absolute."""
    mass: float
    """Moving mass, kg."""
    load: float
    """Constant force against extension (gravity, external load), N."""
    friction: str
    """``"lugre"`` or ``"stribeck"``."""
    F_static: float
    F_coulomb: float
    viscous: float
    """N s/m."""
    v_stribeck: float
    """m/s."""
    C_max: float
    """Sonic conductance of a fully open path, m^3/(s Pa)."""
    overlap_ext: float
    overlap_ret: float
    null: float
    edge: float
    """Width of the rounded opening edge, V."""
    exponent: float
    """Opening law C ~ s^exponent."""
    b_crit: float = 0.3
    n_poly: float = 1.25
    stroke: float = 1.0
    area_A: float = 2.0e-3
    area_B: float = 1.7e-3
    dead_A: float = 1.5e-4
    dead_B: float = 1.5e-4
    sigma0: float = 4.0e4
    """LuGre bristle stiffness, N/m."""
    sigma1: float = 300.0
    """LuGre bristle damping, N s/m."""
    h: float = 5.0e-4
    """RK4 step, s."""


SMALL = ForeignSpec(
    name="small LuGre rig, 5 bar", supply=5.0e5, mass=12.0, load=118.0, friction="lugre",
    F_static=32.0, F_coulomb=16.0, viscous=400.0, v_stribeck=0.015, C_max=5.2e-8,
    overlap_ext=0.45, overlap_ret=0.62, null=0.06, edge=0.12, exponent=1.3, stroke=1.0,
)
"""Light piston, LuGre friction, 5 bar absolute supply, narrow asymmetric dead band."""

HEAVY = ForeignSpec(
    name="heavy Stribeck rig, 8.5 bar", supply=8.5e5, mass=45.0, load=440.0, friction="stribeck",
    F_static=70.0, F_coulomb=38.0, viscous=650.0, v_stribeck=0.008, C_max=8.5e-8,
    overlap_ext=0.85, overlap_ret=0.7, null=-0.12, edge=0.25, exponent=1.0, stroke=1.2,
    area_A=3.1e-3, area_B=2.8e-3, dead_A=2.0e-4, dead_B=2.5e-4,
)
"""Heavy load, Stribeck friction, 8.5 bar absolute supply, wide dead band with a soft edge."""

P_ATM = 1.013e5
T_AIR = 293.0
R_AIR = 287.0
RHO0 = 1.185  # ISO 6358 reference density, kg/m^3


def _soft_ramp(e, w):
    """max(e, 0) with a quadratic blend over [-w/2, w/2]."""
    return ca.if_else(e <= -w / 2, 0, ca.if_else(e >= w / 2, e, (e + w / 2) ** 2 / (2 * w)))


def _flow(p_up, p_down, C, s: ForeignSpec):
    """ISO 6358 mass flow from p_up to p_down (either sign), kg/s."""
    hi, lo = ca.fmax(p_up, p_down), ca.fmin(p_up, p_down)
    r = lo / hi
    b = s.b_crit

    def phi_sub(rr):
        return ca.sqrt(ca.fmax(1 - ((rr - b) / (1 - b)) ** 2, 0))

    r_lin = 0.99
    phi = ca.if_else(r <= b, 1.0, ca.if_else(r < r_lin, phi_sub(r), phi_sub(r_lin) * (1 - r) / (1 - r_lin)))
    m = C * hi * RHO0 * phi
    return ca.if_else(p_up >= p_down, m, -m)


def _rhs(z, u_valve, s: ForeignSpec):
    x, v, pA, pB, zb = z[0], z[1], z[2], z[3], z[4]
    e = u_valve - 5.0 - s.null
    open_ext = ca.fmin(_soft_ramp(e - s.overlap_ext, s.edge) / (5.0 - s.overlap_ext), 1.0)
    open_ret = ca.fmin(_soft_ramp(-e - s.overlap_ret, s.edge) / (5.0 - s.overlap_ret), 1.0)
    leak = 1e-4 * s.C_max
    C_ext = s.C_max * open_ext**s.exponent + leak
    C_ret = s.C_max * open_ret**s.exponent + leak
    mA = _flow(s.supply, pA, C_ext, s) - _flow(pA, P_ATM, C_ret, s)
    mB = _flow(s.supply, pB, C_ret, s) - _flow(pB, P_ATM, C_ext, s)
    VA = s.dead_A + s.area_A * x
    VB = s.dead_B + s.area_B * (s.stroke - x)
    dpA = s.n_poly / VA * (R_AIR * T_AIR * mA - pA * s.area_A * v)
    dpB = s.n_poly / VB * (R_AIR * T_AIR * mB + pB * s.area_B * v)
    g = s.F_coulomb + (s.F_static - s.F_coulomb) * ca.exp(-((v / s.v_stribeck) ** 2))
    if s.friction == "lugre":
        dz = v - s.sigma0 * ca.fabs(v) / g * zb
        friction = s.sigma0 * zb + s.sigma1 * dz + s.viscous * v
    else:
        dz = -zb / 1e-3  # unused state, decays
        friction = g * ca.tanh(v / 1.5e-3) + s.viscous * v
    # End stops: stiff springs (the designs keep clear of them).
    stop = 1e6 * (ca.fmax(-x, 0) - ca.fmax(x - s.stroke, 0)) - 2e4 * v * ((x < 0) + (x > s.stroke))
    dv = (pA * s.area_A - pB * s.area_B - P_ATM * (s.area_A - s.area_B) - s.load - friction + stop) / s.mass
    return ca.vertcat(v, dv, dpA, dpB, dz)


class ForeignPlant:
    """A foreign actuator (see the module docstring): ``reset``, ``step``, ``simulate``, ``states``.

    Parameters
    ----------
    spec : ForeignSpec
        Its construction.
    noise_std : float
        Encoder noise before quantisation, m.
    seed : int or None
        Seed of the noise.
    """

    n = 1

    def __init__(self, spec: ForeignSpec, noise_std: float = 0.0, seed: int | None = None):
        self.spec = spec
        self.stroke = spec.stroke
        self._rng = np.random.default_rng(seed)
        self.noise_std = noise_std
        z, u = ca.SX.sym("z", 5), ca.SX.sym("u")
        h = spec.h
        zk = z
        for _ in range(int(round(DT / h))):
            k1 = _rhs(zk, u, spec)
            k2 = _rhs(zk + h / 2 * k1, u, spec)
            k3 = _rhs(zk + h / 2 * k2, u, spec)
            k4 = _rhs(zk + h * k3, u, spec)
            zk = zk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._sample = ca.Function("foreign_sample", [z, u], [zk])
        self._runs: dict[int, ca.Function] = {}
        self.reset([spec.stroke / 2])

    def rest_state(self, x0: float) -> np.ndarray:
        """State at rest at ``x0`` (m): chamber pressures balancing the load, bristles relaxed."""
        s = self.spec
        # Chamber B at 45 % of the gauge supply, A carrying the load.
        pB = P_ATM + 0.45 * (s.supply - P_ATM)
        pA = (s.load + pB * s.area_B + P_ATM * (s.area_A - s.area_B)) / s.area_A
        return np.array([x0, 0.0, pA, pB, 0.0])

    def reset(self, positions) -> None:
        """Rest at ``positions[0]`` (m)."""
        self.z = self.rest_state(float(np.asarray(positions, float).ravel()[0]))

    def _measure(self, x):
        x = np.asarray(x, float)
        if self.noise_std > 0:
            x = x + self._rng.normal(0.0, self.noise_std, x.shape)
        return np.round(x / ENCODER) * ENCODER

    def step(self, u_valve) -> np.ndarray:
        """Hold ``u_valve[0]`` (V) for 10 ms; the reading at the end (m, shape (1,))."""
        u = float(np.asarray(u_valve, float).ravel()[0])
        self.z = np.asarray(self._sample(self.z, u), float).ravel()
        return self._measure(self.z[:1])

    def states(self, u_valve, x0: float) -> np.ndarray:
        """True states (N + 1, 5) from rest at ``x0`` (m) under ``u_valve`` (N,) V held 10 ms each."""
        u = np.asarray(u_valve, float).ravel()
        if len(u) not in self._runs:
            self._runs[len(u)] = self._sample.mapaccum("run", len(u))
        traj = np.asarray(self._runs[len(u)](self.rest_state(x0), u[None, :]), float)
        return np.vstack([self.rest_state(x0), traj.T])

    def simulate(self, u_valve, x0: float) -> tuple[np.ndarray, np.ndarray]:
        """(t s (N,), encoder reading m (N,)): the reading at t[k] is before command k."""
        z = self.states(u_valve, x0)
        t = np.arange(len(u_valve)) * DT
        return t, self._measure(z[:-1, 0])


def _mean_velocity(plant: ForeignPlant, u_valve: float, x0: float, seconds: float = 4.0) -> float:
    """Mean true velocity (m/s) over the last half of a constant-valve run from rest."""
    z = plant.states(np.full(int(seconds / DT), u_valve), x0)
    half = len(z) // 2
    return float((z[-1, 0] - z[half, 0]) / ((len(z) - 1 - half) * DT))


def key_offsets(plant: ForeignPlant, threshold: float = 0.025) -> tuple[float, float]:
    """(V_hi, V_low), V: the constant valve offsets from 5 V giving a mean velocity of ``threshold``."""
    out = []
    for sign in (+1.0, -1.0):
        x0 = 0.15 * plant.stroke if sign > 0 else 0.85 * plant.stroke
        lo, hi = 0.0, 2.5
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            if sign * _mean_velocity(plant, 5.0 + sign * mid, x0) < threshold:
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    return out[0], out[1]


def midstroke_kv(plant: ForeignPlant, V_hi: float, V_low: float, u: float = 0.5) -> tuple[float, float]:
    """(extending, retracting), m/(V s): the thesis's reading of the +-u steps (5.25), per volt.

    The steps start from rest 5 % of the stroke from the end they leave; the velocity is the mean
    true velocity over the middle half of the stroke (not steady on these rigs: see the module
    docstring).
    """
    out = []
    for sign, level, x0 in ((1.0, 5.0 + V_hi + u, 0.05), (-1.0, 5.0 - V_low - u, 0.95)):
        z = plant.states(np.full(600, level), x0 * plant.stroke)
        inside = (z[:, 0] > 0.25 * plant.stroke) & (z[:, 0] < 0.75 * plant.stroke)
        if inside.sum() < 20:
            raise RuntimeError(f"{plant.spec.name}: the {sign:+g} step crossed mid-stroke in {inside.sum()} samples")
        out.append(float(sign * z[inside, 1].mean()) / u)
    return out[0], out[1]


def steady_state(spec: ForeignSpec, u_valve: float, guess: float) -> np.ndarray:
    """(v m/s, p_A Pa, p_B Pa) at which the rig's equations have zero acceleration and chamber-pressure rates.

    At a constant valve voltage ``u_valve`` (V), with the LuGre bristles at their steady
    deflection sign(v) g(v) / sigma0 (dz = 0); the chamber volumes only scale the pressure
    rates, so the state is the same at every position (solved at mid-stroke). scipy ``fsolve``
    from the velocity ``guess`` (m/s) and the supply's 70 % / 60 % in the chambers.

    Raises
    ------
    RuntimeError
        When the solve does not converge, or lands on a velocity of the other sign than ``guess``
        or on pressures outside (atmosphere, supply).
    """
    z, u = ca.SX.sym("z", 5), ca.SX.sym("u")
    rhs = ca.Function("rhs", [z, u], [_rhs(z, u, spec)])

    def balance(w):
        v, pA, pB = w[0], w[1] * 1e5, w[2] * 1e5
        g = spec.F_coulomb + (spec.F_static - spec.F_coulomb) * np.exp(-((v / spec.v_stribeck) ** 2))
        bristle = np.sign(v) * g / spec.sigma0 if spec.friction == "lugre" else 0.0
        d = np.asarray(rhs([spec.stroke / 2, v, pA, pB, bristle], u_valve), float).ravel()
        return [d[1] / 10.0, d[2] / 1e6, d[3] / 1e6]

    w, _, ok, msg = fsolve(balance, [guess, 0.7e-5 * spec.supply, 0.6e-5 * spec.supply], full_output=True, xtol=1e-12)
    state = np.array([w[0], w[1] * 1e5, w[2] * 1e5])
    if ok != 1 or np.sign(state[0]) != np.sign(guess) or not (P_ATM < state[1:]).all() or not (state[1:] < spec.supply).all():
        raise RuntimeError(f"{spec.name}: no steady state at {u_valve:.4f} V from {guess:+.4f} m/s ({msg.strip()}): {state}")
    return state


def key_kv(plant: ForeignPlant, V_hi: float, V_low: float, u: float = 0.5) -> tuple[float, float]:
    """(K_v extending, K_v retracting), m/(V s): steady velocity of the +-u steps (5.25) per volt.

    :func:`steady_state` at 5 + V_hi + u and 5 - V_low - u V, started from :func:`midstroke_kv`.
    """
    guess = midstroke_kv(plant, V_hi, V_low, u)
    return (
        float(steady_state(plant.spec, 5.0 + V_hi + u, guess[0] * u)[0]) / u,
        -float(steady_state(plant.spec, 5.0 - V_low - u, -guess[1] * u)[0]) / u,
    )


def user_prior(spec: ForeignSpec, params):
    """``params`` with what a user knows of the rig written in: stroke, bore and rod areas, chamber
    volumes at mid-stroke, moving mass and load force. Valve, friction and supply stay the prior's."""
    import dataclasses

    act = dataclasses.replace(
        params.actuator, stroke=spec.stroke, area_A=spec.area_A, area_B=spec.area_B,
        area_rod=spec.area_A - spec.area_B, volume_A0=spec.dead_A + spec.area_A * spec.stroke / 2,
        volume_B0=spec.dead_B + spec.area_B * spec.stroke / 2, mass_piston=spec.mass, mass_load=0.0,
        F_load=spec.load,
    )
    return dataclasses.replace(params, actuator=act)


def nonlinear_design(spec: ForeignSpec, identified, prior):
    """The nonlinear model msplab can build from its identification ``identified`` of a rig:
    :func:`msplab.identification.pipeline.nonlinear_start` (C_v scaled by the identified K_v,
    the dead band from the identified offsets, the prior's friction and gas laws) with the
    rig's supply pressure, which a user reads off the regulator."""
    import dataclasses

    from msplab.identification.pipeline import nonlinear_start

    lin = identified.linear
    design = nonlinear_start(identified, prior, {"Kv": lin.Kv, "V_hi": lin.V_hi, "V_low": lin.V_low})
    return dataclasses.replace(design, actuator=dataclasses.replace(design.actuator, P_supply=spec.supply))
