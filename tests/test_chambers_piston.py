"""Chambers (5.12)-(5.15) and piston (5.16)-(5.18): conservation, friction forms, stops."""

import numpy as np
import pytest

from msplab.models.chambers import chambers
from msplab.models.piston import piston


def test_volumes_origin_at_retracted_end(thesis):
    fn = chambers(thesis.actuator)
    out = fn(x=0.6, xdot=0, p_A=3e5, p_B=3e5, mdot_A=0, mdot_B=0)
    # At mid-stroke the thesis's V_0A and V_0B (5.12 with x_thesis = 0).
    assert float(out["V_A"]) == pytest.approx(1.902e-3)
    assert float(out["V_B"]) == pytest.approx(1.713e-3)
    out = fn(x=0.0, xdot=0, p_A=3e5, p_B=3e5, mdot_A=0, mdot_B=0)
    assert float(out["V_A"]) == pytest.approx(thesis.actuator.dead_volume_A)


@pytest.mark.parametrize("x, xdot, p_A, p_B", [(0.2, 0.3, 4e5, 2e5), (1.0, -0.5, 2.5e5, 5e5)])
def test_shut_chambers_are_isentropic(thesis, x, xdot, p_A, p_B):
    # mdot = 0: d/dt (P V^kappa) = V^kappa (dP/dt + kappa P dV/dt / V) = 0.
    a = thesis.actuator
    out = chambers(a)(x=x, xdot=xdot, p_A=p_A, p_B=p_B, mdot_A=0, mdot_B=0)
    V_A, V_B = float(out["V_A"]), float(out["V_B"])
    assert float(out["dp_A"]) + 1.4 * p_A * (a.area_A * xdot) / V_A == pytest.approx(0, abs=1e-6)
    assert float(out["dp_B"]) + 1.4 * p_B * (-a.area_B * xdot) / V_B == pytest.approx(0, abs=1e-6)


def test_energy_balance_with_flow(thesis):
    # d/dt (P V / (kappa - 1)) = c_p T mdot - P dV/dt, c_p = kappa R / (kappa - 1).
    a = thesis.actuator
    x, xdot, p_A, mdot = 0.4, 0.2, 3e5, 2e-3
    out = chambers(a)(x=x, xdot=xdot, p_A=p_A, p_B=3e5, mdot_A=mdot, mdot_B=0)
    V, dV = float(out["V_A"]), a.area_A * xdot
    lhs = (float(out["dp_A"]) * V + p_A * dV) / 0.4
    assert lhs == pytest.approx(1.4 * 287 / 0.4 * 293 * mdot - p_A * dV, rel=1e-12)


def test_force_balance_5_16(thesis):
    a = thesis.actuator
    fn = piston(a, "smooth")
    p_A, p_B, v = 5e5, 3e5, 0.2
    out = fn(x=0.6, xdot=v, p_A=p_A, p_B=p_B)
    f_p = p_A * a.area_A - p_B * a.area_B - a.P_atm * a.area_rod
    assert float(out["F_pneumatic"]) == pytest.approx(f_p)
    expected = (f_p - 200.0 - 350.0 * v - float(out["F_friction"])) / 20.0
    assert float(out["xddot"]) == pytest.approx(expected)
    # Far past the Stribeck region the smooth friction is the Coulomb force (2.4 N) ...
    assert float(out["F_friction"]) == pytest.approx(2.4, rel=0.02)
    # ... and it peaks at F_static at v = v_s (Brown & McPhee's construction).
    peak = float(fn(x=0.6, xdot=a.v_stribeck, p_A=p_A, p_B=p_B)["F_friction"])
    assert peak == pytest.approx(19.0, rel=0.01)


def test_stick_slip_friction_takes_what_it_can(thesis):
    a = thesis.actuator
    fn = piston(a, "stick-slip")
    # At rest with a net force below F_static the friction cancels it: no acceleration.
    p_B = 3e5
    for net in (15.0, -15.0):
        p_A = (net + 200.0 + p_B * a.area_B + a.P_atm * a.area_rod) / a.area_A
        out = fn(x=0.6, xdot=0.0, p_A=p_A, p_B=p_B)
        assert float(out["xddot"]) == pytest.approx(0.0, abs=1e-3)
    # Above F_static it breaks away with (F_net - F_static) / M.
    for net in (30.0, -30.0):
        p_A = (net + 200.0 + p_B * a.area_B + a.P_atm * a.area_rod) / a.area_A
        out = fn(x=0.6, xdot=0.0, p_A=p_A, p_B=p_B)
        assert float(out["xddot"]) == pytest.approx(np.sign(net) * 11.0 / 20.0, rel=0.01)
    # Sliding fast, it is the Coulomb force against the motion.
    out = fn(x=0.6, xdot=-0.3, p_A=4e5, p_B=p_B)
    assert float(out["F_friction"]) == pytest.approx(-2.4, rel=1e-3)


def test_end_stops_push_back(thesis):
    fn = piston(thesis.actuator)
    below = fn(x=-1e-3, xdot=0.0, p_A=1.0133e5, p_B=1.0133e5)
    above = fn(x=1.201, xdot=0.0, p_A=7e5, p_B=1.0133e5)
    k = thesis.actuator.k_stop
    assert float(below["xddot"]) > 0.9 * k * 1e-3 / 20 - 20
    assert float(above["xddot"]) < 0
