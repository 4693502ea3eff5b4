"""The simplified linear model (5.19)-(5.24) against Table B.2 and independent derivations."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from scipy import signal

from msplab.models.linear import linear_model
from msplab.models.parameters import preset


def test_k_wn_zeta_of_table_b2(thesis):
    model = linear_model(thesis.linear)
    # (5.20) by hand: 4 * 1.4 * 7e5 * 3.1172e-3^2 / 3.7251e-3 = 10225.3 N/m.
    assert model.k == pytest.approx(10225.3, abs=0.1)
    # Table B.2 prints wn = 22.61 rad/s and zeta = 0.387: both follow from k = 10225 (the
    # table's own k = 10181 N/m would give 22.56 rad/s: the slip DESIGN.md records).
    assert round(model.wn, 2) == 22.61
    assert round(model.zeta, 3) == 0.387


def test_poles_fig_5_7(thesis):
    model = linear_model(thesis.linear)
    poles = sorted(model.poles, key=lambda p: (p.real, p.imag))
    wn, zeta = model.wn, model.zeta
    # Integrator at 0 and -zeta wn +- j wn sqrt(1 - zeta^2) = -8.75 +- 20.85 j.
    assert poles[0] == pytest.approx(complex(-zeta * wn, -wn * np.sqrt(1 - zeta**2)))
    assert poles[1] == pytest.approx(complex(-zeta * wn, wn * np.sqrt(1 - zeta**2)))
    assert abs(poles[2]) < 1e-9
    assert poles[1].real == pytest.approx(-8.75, abs=0.01)


def test_velocity_gain_and_state_space(thesis):
    model = linear_model(thesis.linear)
    tf = model.transfer_function()
    # s G(s) -> Kv as s -> 0: the DC velocity gain of (5.24).
    s = 1e-6j
    _, h = signal.freqs(tf.num, tf.den, worN=[s.imag])
    assert (s * h[0]).real == pytest.approx(0.65, rel=1e-6)
    # State space and transfer function agree at 3 rad/s.
    w = 3.0
    g_ss = (model.C @ np.linalg.solve(1j * w * np.eye(3) - model.A, model.B))[0, 0]
    _, g_tf = signal.freqs(tf.num, tf.den, worN=[w])
    assert g_ss == pytest.approx(g_tf[0], rel=1e-9)


def test_discrete_is_zoh(thesis):
    model = linear_model(thesis.linear)
    Ad, Bd, Cd = model.discrete(0.01)
    # Independent ZOH: the block exponential expm([[A, B], [0, 0]] dt).
    block = np.zeros((4, 4))
    block[:3, :3], block[:3, 3:] = model.A, model.B
    expected = scipy.linalg.expm(block * 0.01)
    np.testing.assert_allclose(Ad, expected[:3, :3], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Bd, expected[:3, 3:], rtol=1e-9, atol=1e-15)
    # A held 0.5 V gives 0.325 m/s in steady state (5.25): Kv u.
    x = np.zeros((3, 1))
    for _ in range(300):
        x = Ad @ x + Bd * 0.5
    assert x[1, 0] == pytest.approx(0.325, rel=1e-4)


def test_stiffness_schedule_matches_the_nonlinear_models_linearisation():
    """k(x)/k(mid) of :func:`stiffness_scale` against the nonlinear actuator (5.12-5.18)
    itself: the squared natural frequency of its Jacobian at rest (valve closed, no Coulomb
    or static friction, chambers at the equilibrium pressures) at x, over that at
    mid-stroke. An independent path: AD through the chamber and piston equations against
    the closed form. Agreement to 0.1 %; toward the ends the spring grows more than
    tenfold, which the mid-stroke model (5.20) cannot show."""
    import casadi as ca

    from msplab.models.actuator import actuator, equilibrium_pressures
    from msplab.models.linear import natural_frequency, stiffness_scale

    a = dataclasses.replace(preset("thesis").actuator, F_static=0.0, F_coulomb=0.0)
    ode = actuator(a, friction="smooth").ode
    s = ca.SX.sym("s", 4)
    jac = ca.Function("J", [s], [ca.jacobian(ode(s, 5.0, a.P_supply, ca.DM.zeros(0, 1))[0], s)])
    p_A, p_B = equilibrium_pressures(a)

    def wn2(x):
        ev = np.linalg.eigvals(np.asarray(jac([x, 0.0, p_A, p_B])))
        return float(np.abs(ev[np.abs(ev.imag) > 1e-6][0]) ** 2)

    for x in (0.02, 0.05, 0.3, 1.0, 1.15, 1.19):
        assert stiffness_scale(a, x) == pytest.approx(wn2(x) / wn2(0.6), rel=1e-3)
    assert stiffness_scale(a, 0.6) == 1.0 and stiffness_scale(a, 1.19) > 10.0
    # and the mid-stroke frequency itself (what the MPCs' reference monitoring takes the
    # closed-valve swing v / w_n from)
    assert natural_frequency(a) == pytest.approx(math.sqrt(wn2(0.6)), rel=1e-3)
