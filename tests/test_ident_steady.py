"""The nonlinear model's steady state (identification/steady.py) against the twin that integrates it.

The solve is CasADi's Newton on the continuous ODE (stick-slip clamp in its ``tau_stick`` form);
the twin (msplab.twin) steps the same actuator by implicit Euler with Moreau's stick-slip, so
it is an independent integration of the model: started at the solved state it must stay
there, and from rest on a long stroke it must head for it (the chambers' slow mode has a time
constant ~ chamber length / speed, so only a long stroke lets a step settle:
tests/test_ident_foreign.py). The foreign rigs' K_v from fitted models is in that file.
"""

import dataclasses

import numpy as np
import pytest

from msplab.identification.steady import NoSteadyState, steady_kv, steady_state
from msplab.models.parameters import G
from msplab.twin import Twin

NEWTON_TOL = 1.0e-6
"""The twin's Newton tolerance per step (msplab.twin._RESIDUAL_TOL: m, m/s, bar)."""


def _states(gain):
    return (("ext", gain.extending), ("ret", gain.retracting))


def test_twin_started_at_the_steady_state_stays_there(thesis):
    # A zero of the ODE is a fixed point of the twin's implicit-Euler step: over 1 s from
    # mid-stroke the velocity and pressures stay within the twin's Newton tolerance and the
    # piston travels v t; a 2 % velocity kick decays back to it (the state is stable).
    # Also the slow state 0.07 V past V_hi (5.66 V, 14 mV past the overlap's edge: 0.036 m/s), where
    # Newton from the plain pressures had landed on a root with p_B below zero.
    near_edge = steady_kv(thesis, u=0.07).extending
    assert 0 < near_edge.velocity < 0.05
    for _, s in (*_states(steady_kv(thesis)), ("edge", near_edge)):
        z0 = np.array([0.5 * thesis.actuator.stroke, s.velocity, s.p_A, s.p_B])
        run = Twin([thesis.actuator], compiled=False).simulate(np.full(100, s.u_valve), z0)
        assert np.abs(run.xdot[:, 0] - s.velocity).max() < NEWTON_TOL
        assert np.abs(run.p_A[:, 0] - s.p_A).max() < NEWTON_TOL * 1e5
        assert np.abs(run.p_B[:, 0] - s.p_B).max() < NEWTON_TOL * 1e5
        assert run.x[-1, 0] - z0[0] == pytest.approx(s.velocity * 1.0, abs=NEWTON_TOL)
        kicked = Twin([thesis.actuator], compiled=False).simulate(np.full(100, s.u_valve), z0 * [1, 1.02, 1, 1])
        assert abs(kicked.xdot[-1, 0] / s.velocity - 1) < 1e-4 < abs(kicked.xdot[0, 0] / s.velocity - 1)


def test_twin_on_a_long_stroke_heads_for_the_steady_state(thesis):
    # The thesis's actuator stretched to a 10 m stroke (dead volumes, valve, friction its own), the
    # +-0.5 V steps from rest: the velocity falls monotonically towards the solved one, from above
    # (1.24 ext / 1.59 ret times it after 2.5 % of the stroke), and is within 1 % of it after 87.5 %
    # (measured 1.0061 / 1.0049). The approach goes with the fraction of the stroke travelled (a 40 m
    # stroke gives the same ratios to 0.001 at the same fractions: the slow mode's time constant is
    # ~ chamber length / speed). The middle-half reading of the thesis's 1.2 m stroke, the figure the
    # preset is calibrated to (0.647 / 0.631 against K_v = 0.65 of (5.25)), is not steady: the
    # steady K_v is 0.603 / 0.564.
    act, L = thesis.actuator, 10.0
    long = dataclasses.replace(act, stroke=L, volume_A0=act.dead_volume_A + act.area_A * L / 2,
                               volume_B0=act.dead_volume_B + act.area_B * L / 2)
    for _, s in _states(steady_kv(thesis)):
        x0 = 0.05 * act.stroke if s.velocity > 0 else L - 0.05 * act.stroke
        run = Twin([long], compiled=False).simulate(np.full(int(0.9 * L / abs(s.velocity) / 0.01), s.u_valve), x0)
        at = np.searchsorted(np.abs(run.x[:, 0] - x0), L * np.array([0.025, 0.125, 0.25, 0.5, 0.75, 0.875]))
        ratio = run.xdot[at, 0] / s.velocity
        assert np.all(np.diff(ratio) < 0) and 1.0 < ratio[-1] < 1.01


def test_inside_the_dead_band_is_an_error(thesis):
    # 0.05 V past V_hi = 0.59 V is 5.64 V, inside the calibrated valve's overlap around its null
    # (5 + u_null +- u_overlap): no flow path is open, so there is no steady sliding.
    act = thesis.actuator
    lo, hi = 5.0 + act.u_null - act.u_overlap, 5.0 + act.u_null + act.u_overlap
    assert lo < 5.0 + thesis.linear.V_hi + 0.05 < hi
    with pytest.raises(NoSteadyState, match=rf"extending \(u = 0.05 V past the offset 0.59 V\): u_valve = 5.64 V is inside "
                                            rf"the model's dead band \[{lo:.4g}, {hi:.4g}\] V"):
        steady_kv(thesis, u=0.05)
    with pytest.raises(NoSteadyState, match="dead band"):
        steady_state(act, hi - 1e-3, 0.1)


def test_a_load_the_supply_cannot_lift_has_no_steady_state(thesis):
    # Extending needs p_A A_A - p_B A_B - P_atm A_r > F_L with p_A < P_s and p_B > P_atm, i.e.
    # F_L < (P_s - P_atm) A_A: past that no steady state (an error that says so); at 99 % of it the
    # steady state has p_A within 1 % of the gauge supply of P_s and balances the forces.
    act = thesis.actuator
    lift = (act.P_supply - act.P_atm) * act.area_A
    for share in (1.01, 0.99):
        load = dataclasses.replace(act, F_load=share * lift - act.mass_load * G)
        if share > 1:
            with pytest.raises(NoSteadyState, match=r"at u_valve = 6.09 V Newton found no steady state from \+0.3 m/s"):
                steady_state(load, 6.09, 0.3)
            continue
        s = steady_state(load, 6.09, 0.3)
        assert act.P_supply - 0.01 * (act.P_supply - act.P_atm) < s.p_A < act.P_supply and act.P_atm < s.p_B
        limit = act.F_coulomb + (act.F_static - act.F_coulomb) * np.exp(-((s.velocity / act.v_stribeck) ** 2))
        net = s.p_A * act.area_A - s.p_B * act.area_B - act.P_atm * act.area_rod - share * lift - limit - act.beta * s.velocity
        assert abs(net) < 1e-6 * lift


def test_a_stuck_piston_is_no_steady_state(thesis):
    # 5 N short of the lift (below the static 19 N), Newton from 1 cm/s lands on the sticking law's
    # root: v ~ 1e-10 m/s, p_A at the supply less the leak's drop; the error says the piston sticks.
    act = thesis.actuator
    lift = (act.P_supply - act.P_atm) * act.area_A
    stuck = dataclasses.replace(act, F_load=lift - 5.0 - act.mass_load * G)
    with pytest.raises(NoSteadyState, match=r"6.09 V the zero-rate state is the piston stuck .* inside the friction clamp's "
                                            r"rounding F_round = 0.05 N\): no steady sliding"):
        steady_state(stuck, 6.09, 0.01)


def test_bad_arguments_say_what_is_allowed(thesis):
    with pytest.raises(ValueError, match=r"u = -0.5 V: must be finite and > 0"):
        steady_kv(thesis, u=-0.5)
    with pytest.raises(ValueError, match=r"velocity_guess = -0.1 m/s: must have the sign \+1"):
        steady_state(thesis.actuator, 6.5, -0.1)


def test_newton_start_does_not_choose_the_state(thesis):
    # Starts from 3 % to 10 times the linear K_v's velocity (0.33 m/s) all land on the same state.
    s = steady_kv(thesis).extending
    for guess in (0.01, 0.05, 1.0, 3.0):
        other = steady_state(thesis.actuator, s.u_valve, guess)
        assert other.velocity == pytest.approx(s.velocity, rel=1e-9) and other.p_A == pytest.approx(s.p_A, rel=1e-9)
