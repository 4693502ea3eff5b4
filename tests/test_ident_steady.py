"""The nonlinear model's steady state (identification/steady.py) against the twin that integrates it.

The solve is CasADi's Newton on the continuous ODE (stick-slip clamp in its ``tau_stick`` form);
the twin (msplab.twin) steps the same actuator by implicit Euler with Moreau's stick-slip, so
it is an independent integration of the model: started at the solved state it must stay
there, and from rest on a long stroke it must head for it (the chambers' slow mode has a time
constant ~ chamber length / speed, so only a long stroke lets a step settle:
tests/test_ident_foreign.py). The foreign rigs' K_v from fitted models is in that file.
"""

import dataclasses
import json
import re

import numpy as np
import pytest

from msplab.identification import steady
from msplab.identification.steady import TOLERANCE, NoSteadyState, steady_kv, steady_offset, steady_offsets, steady_state
from msplab.identification.steps import OFFSET_VELOCITY
from msplab.models.parameters import G
from msplab.twin import Twin

NEWTON_TOL = 1.0e-6
"""The twin's Newton tolerance per step (msplab.twin._RESIDUAL_TOL: m, m/s, bar)."""


def _lift(act):
    """What the supply lifts extending, N: F_L < (P_s - P_atm) A_A (test_a_load_the_supply_cannot_lift_...)."""
    return (act.P_supply - act.P_atm) * act.area_A


def _loaded(act, share):
    """``act`` whose load (F_load and the load mass's weight) is ``share`` times :func:`_lift`."""
    return dataclasses.replace(act, F_load=share * _lift(act) - act.mass_load * G)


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


def test_inside_the_overlap_the_rounded_edges_still_slide(thesis):
    # 0.05 V past V_hi = 0.59 V is 5.64 V, 14 mV inside the calibrated valve's overlap
    # (5 + u_null +- u_overlap): its metering edges are rounded over u_edge = 0.1 V, so flow passes
    # there and the model slides steadily (the twin, started at the state, stays at it); the
    # retracting step 0.1 V past a V_low of 0.5 V, 4.4 V, 0.26 V inside the overlap, still slides
    # at a few mm/s; the null itself drives neither way.
    act = thesis.actuator
    centre = 5.0 + act.u_null
    lo, hi = centre - act.u_overlap, centre + act.u_overlap
    assert lo < 5.0 + thesis.linear.V_hi + 0.05 < hi and lo < 5.0 - 0.5 - 0.1 < hi
    inside = steady_kv(thesis, u=0.05).extending
    z0 = np.array([0.5 * act.stroke, inside.velocity, inside.p_A, inside.p_B])
    run = Twin([act], compiled=False).simulate(np.full(100, inside.u_valve), z0)
    assert 0.01 < inside.velocity < 0.05 and np.abs(run.xdot[:, 0] - inside.velocity).max() < NEWTON_TOL
    slow = steady_kv(thesis, u=0.1, offsets=(1.0, 0.5)).retracting
    assert -0.01 < slow.velocity < -0.001
    with pytest.raises(NoSteadyState, match=rf"u_valve = {centre:.4g} V is the model's valve null \(5 \+ u_null\): it drives neither way"):
        steady_state(act, centre, 0.1)


def test_a_load_the_supply_cannot_lift_has_no_steady_state(thesis):
    # Extending needs p_A A_A - p_B A_B - P_atm A_r > F_L with p_A < P_s and p_B > P_atm, i.e.
    # F_L < (P_s - P_atm) A_A: past that no steady state (an error that says so); at 99 % of it the
    # steady state has p_A within 1 % of the gauge supply of P_s and balances the forces.
    act = thesis.actuator
    lift = _lift(act)
    for share in (1.01, 0.99):
        load = _loaded(act, share)
        if share > 1:
            # the iterates end with the logistic pressures at its limits: p_A at supply, p_B at atmosphere
            with pytest.raises(NoSteadyState, match=r"at u_valve = 6.09 V Newton found no steady state from \+0.3 m/s "
                                                    + re.escape(f"(v nan m/s, p_A {act.P_supply:.4g} Pa, p_B {act.P_atm:.4g} Pa, residual nan)")):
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
    lift = _lift(act)
    stuck = dataclasses.replace(act, F_load=lift - 5.0 - act.mass_load * G)
    with pytest.raises(NoSteadyState, match=r"6.09 V the zero-rate state is the piston stuck \(v [0-9.e+-]+ m/s, p_A [0-9.e+]+ Pa, "
                                            r"p_B [0-9.e+]+ Pa, residual [0-9.e+-]+: the sticking law's .* inside the friction clamp's "
                                            r"rounding F_round = 0.05 N\): no steady sliding"):
        steady_state(stuck, 6.09, 0.01)


def test_newton_ending_off_a_root_is_no_steady_state(thesis):
    # Friction of twice what the supply lifts ((P_s - P_atm) A_A), smooth law (no stuck-state check):
    # Newton from 0.3 m/s ends at a finite velocity with residuals far above its tolerance (measured
    # 0.65); that point is no zero of the rates and must not be returned as a state.
    act = thesis.actuator
    lift = _lift(act)
    stiff = dataclasses.replace(act, F_coulomb=2 * lift, F_static=2 * lift)
    with pytest.raises(NoSteadyState, match=r"Newton found no steady state from \+0.3 m/s \(v [0-9.e+-]+ m/s") as err:
        steady_state(stiff, 6.09, 0.3, friction="smooth")
    found = re.search(r"\(v ([^ ]+) m/s, p_A ([^ ]+) Pa, p_B ([^ ]+) Pa, residual ([^)]+)\)", str(err.value))
    v, p_A, p_B, left = (float(g) for g in found.groups())
    assert np.isfinite(v) and act.P_atm <= p_B < p_A <= act.P_supply and left > 1e6 * TOLERANCE  # printed to 4 digits


def test_newton_stopped_at_its_iteration_limit_is_no_steady_state(thesis):
    # Retracting 0.01 V past the dead band's edge the model slides at 3.4 cm/s (Newton from -1 cm/s;
    # the state balances the forces (5.16) with the stick-slip limit to 1e-6 of the lift). From -1 m/s,
    # 30 times that, Newton creeps towards a point where its Jacobian is singular (v -0.876 m/s, p_A's
    # logistic saturating at atmosphere; measured: residual 0.2834 after 20 iterations, 0.2804 after
    # 100) and stops at its 100-iteration limit (CasADi's max_iteration_reached): that is an error
    # saying Newton found no steady state, with its end point, not CasADi's own RuntimeError.
    act = thesis.actuator
    lift = _lift(act)
    u_valve = 5.0 + act.u_null - act.u_overlap - 0.01
    s = steady_state(act, u_valve, -0.01)
    limit = act.F_coulomb + (act.F_static - act.F_coulomb) * np.exp(-((s.velocity / act.v_stribeck) ** 2))
    pushed = s.p_A * act.area_A - s.p_B * act.area_B - act.P_atm * act.area_rod - act.F_load - act.mass_load * G
    assert -0.05 < s.velocity < 0 and abs(pushed + limit - act.beta * s.velocity) < 1e-6 * lift
    with pytest.raises(NoSteadyState, match=rf"at u_valve = {u_valve:.4g} V Newton found no steady state from -1 m/s") as err:
        steady_state(act, u_valve, -1.0)
    found = re.search(r"\(v ([^ ]+) m/s, p_A ([^ ]+) Pa, p_B ([^ ]+) Pa, residual ([^)]+)\)", str(err.value))
    v, p_A, p_B, left = (float(g) for g in found.groups())
    assert v < 10 * s.velocity and act.P_atm <= p_A < p_B <= act.P_supply and left > 1e6 * TOLERANCE


def test_the_friction_law_is_the_one_asked_for(thesis):
    # Slow (0.07 V past V_hi: 0.036 m/s), where the laws part: the smooth law's state balances the
    # forces (5.16) with Brown & McPhee's F_f = F_df tanh(10 v/v_s) + (F_sf - F_df) z / (z^2/4 + 3/4)^2,
    # z = v/v_s (msplab.models.piston), to 1e-6 of the lift, and not with the stick-slip limit.
    act = thesis.actuator
    lift = _lift(act)
    s = steady_kv(thesis, u=0.07, friction="smooth").extending
    z = s.velocity / act.v_stribeck
    laws = {
        "smooth": act.F_coulomb * np.tanh(10 * z) + (act.F_static - act.F_coulomb) * z / (0.25 * z * z + 0.75) ** 2,
        "stick-slip": act.F_coulomb + (act.F_static - act.F_coulomb) * np.exp(-z * z),
    }
    pushed = s.p_A * act.area_A - s.p_B * act.area_B - act.P_atm * act.area_rod - act.F_load - act.mass_load * G
    net = {law: pushed - f - act.beta * s.velocity for law, f in laws.items()}
    assert abs(net["smooth"]) < 1e-6 * lift < 1e-3 * abs(net["stick-slip"])


def test_gain_is_the_steady_velocity_per_volt_at_the_offsets(thesis):
    # (5.25): the steps are 5 + V_hi + u and 5 - V_low - u; K_v is |v| / u in each direction, with
    # the velocities of steady_state called on its own at those voltages; offsets given or the
    # linear set's.
    act = thesis.actuator
    g = steady_kv(thesis, u=0.4, offsets=(0.62, 0.81))
    assert (g.u, g.V_hi, g.V_low) == (0.4, 0.62, 0.81)
    assert (g.extending.u_valve, g.retracting.u_valve) == (5.0 + 0.62 + 0.4, 5.0 - 0.81 - 0.4)
    for s in (g.extending, g.retracting):
        alone = steady_state(act, s.u_valve, np.sign(s.velocity) * 0.1)
        assert s.velocity == pytest.approx(alone.velocity, rel=1e-9) and s.p_B == pytest.approx(alone.p_B, rel=1e-9)
    assert g.Kv_ext == pytest.approx(g.extending.velocity / 0.4, rel=1e-15)
    assert g.Kv_ret == pytest.approx(-g.retracting.velocity / 0.4, rel=1e-15) and g.Kv_ret > 0
    default = steady_kv(thesis)
    assert (default.V_hi, default.V_low) == (thesis.linear.V_hi, thesis.linear.V_low)


def test_newton_starts_from_the_linear_gain(thesis, monkeypatch):
    # The docstring: Newton starts from params.linear.Kv u, signed by the direction, with the
    # friction law passed on.
    calls = []

    def spy(act, u_valve, velocity_guess, friction):
        calls.append((velocity_guess, friction))
        return steady.SteadyState(u_valve, velocity_guess, act.P_supply, act.P_atm)

    monkeypatch.setattr(steady, "steady_state", spy)
    steady_kv(thesis, u=0.4, friction="smooth")
    Kv = thesis.linear.Kv
    assert calls == [(pytest.approx(Kv * 0.4, rel=1e-15), "smooth"), (pytest.approx(-Kv * 0.4, rel=1e-15), "smooth")]


def test_json_form_holds_the_fields(thesis):
    # Keys name their units (V, Pa; velocity m/s, K_v m/(V s)); every value is the field's, and the
    # form survives a JSON round trip.
    g = steady_kv(thesis)
    d = g.to_dict()
    assert list(d) == ["Kv_ext", "Kv_ret", "u", "V_hi", "V_low", "extending", "retracting"]
    assert [d[k] for k in ("Kv_ext", "Kv_ret", "u", "V_hi", "V_low")] == [g.Kv_ext, g.Kv_ret, g.u, g.V_hi, g.V_low]
    for name, s in (("extending", g.extending), ("retracting", g.retracting)):
        assert d[name] == {"u_valve_V": s.u_valve, "velocity": s.velocity, "p_A_Pa": s.p_A, "p_B_Pa": s.p_B}
    assert json.loads(json.dumps(d)) == d


def test_bad_arguments_say_what_is_allowed(thesis):
    with pytest.raises(ValueError, match=r"u = -0.5 V: must be finite and > 0"):
        steady_kv(thesis, u=-0.5)
    with pytest.raises(ValueError, match=r"u = 0.0 V: must be finite and > 0"):
        steady_kv(thesis, u=0.0)
    with pytest.raises(ValueError, match=r"u = nan V: must be finite and > 0"):
        steady_kv(thesis, u=float("nan"))
    with pytest.raises(ValueError, match=r"velocity_guess = -0.1 m/s: must have the sign \+1"):
        steady_state(thesis.actuator, 6.5, -0.1)


def test_newton_start_does_not_choose_the_state(thesis):
    # Starts from 3 % to 10 times the linear K_v's velocity (0.33 m/s) all land on the same state.
    s = steady_kv(thesis).extending
    for guess in (0.01, 0.05, 1.0, 3.0):
        other = steady_state(thesis.actuator, s.u_valve, guess)
        assert other.velocity == pytest.approx(s.velocity, rel=1e-9) and other.p_A == pytest.approx(s.p_A, rel=1e-9)


def test_offsets_are_where_the_twin_slides_at_2p5_cm_s(thesis):
    # The thesis's offset rule (2.5 cm/s) on the model's steady state: the twin (implicit Euler,
    # Moreau's stick-slip), started at the solved state at that constant voltage, stays at 2.5 cm/s
    # to its Newton tolerance and its pressures within 100 steps' worth of it (1e-6 bar a step);
    # steady_state at that voltage gives the velocity back. The thesis valve's steady offsets
    # (measured 0.625 / 0.807 V) are not Table 7.1's 0.59 / 0.78 V, which the valve was
    # calibrated to read on a ramp (a moving, stick-slipping piston), so they are not asserted
    # against it; a faster rule opens the valve further.
    act = thesis.actuator
    V_hi, V_low = steady_offsets(thesis)
    for d, offset in ((1.0, V_hi), (-1.0, V_low)):
        s = steady_offset(act, d)
        assert s.u_valve == 5.0 + d * offset and s.velocity == d * OFFSET_VELOCITY
        z0 = np.array([0.5 * act.stroke, s.velocity, s.p_A, s.p_B])
        run = Twin([act], compiled=False).simulate(np.full(100, s.u_valve), z0)
        assert np.abs(run.xdot[:, 0] - s.velocity).max() < NEWTON_TOL
        assert np.abs(run.p_A[:, 0] - s.p_A).max() < 100 * NEWTON_TOL * 1e5
        assert np.abs(run.p_B[:, 0] - s.p_B).max() < 100 * NEWTON_TOL * 1e5
        assert steady_state(act, s.u_valve, d * 0.01).velocity == pytest.approx(s.velocity, rel=1e-9)
        assert d * (steady_offset(act, d, velocity=0.05).u_valve - s.u_valve) > 0.05


def test_offsets_of_other_valves(thesis):
    # Edges not rounded, no overlap, a wide overlap about a shifted null: each offset is the voltage
    # where steady_state slides at 2.5 cm/s, on its own side of the null.
    act = thesis.actuator
    for valve in (dict(u_edge=0.0), dict(u_overlap=0.0), dict(u_null=0.3, u_overlap=1.2)):
        other = dataclasses.replace(act, **valve)
        for d in (1.0, -1.0):
            s = steady_offset(other, d)
            assert d * (s.u_valve - 5.0 - other.u_null) > 0
            assert steady_state(other, s.u_valve, d * 0.01).velocity == pytest.approx(d * OFFSET_VELOCITY, rel=1e-9)


def test_offset_errors_say_why(thesis):
    act = thesis.actuator
    # A load past what the supply lifts: no voltage slides it out; every start named.
    load = _loaded(act, 1.01)
    # The last start's iterates end with the logistic pressures at their limits (p_A at supply, p_B at
    # atmosphere), as steady_state's do there.
    with pytest.raises(NoSteadyState, match=r"no valve voltage found at which the model slides steadily at \+0.025 m/s "
                                            r"\(Newton from 0.01, 0.2, 0.8 V past the dead band's edge; last: v 0.025 m/s, "
                                            + re.escape(f"p_A {act.P_supply:.4g} Pa, p_B {act.P_atm:.4g} Pa")):
        steady_offset(load, 1.0)
    # A rule so slow that the sticking law holds the piston.
    with pytest.raises(NoSteadyState, match=r"the zero-rate state is the piston stuck \(v 1e-09 m/s"):
        steady_offset(act, 1.0, velocity=1e-9)
    for bad, match in (((0.0,), r"direction = 0.0: must be \+1 \(extending\) or -1 \(retracting\)"),
                       ((1.0, -0.025), r"velocity = -0.025 m/s: must be finite and > 0"),
                       ((1.0, 0.0), r"velocity = 0.0 m/s: must be finite and > 0"),
                       ((1.0, float("nan")), r"velocity = nan m/s: must be finite and > 0")):
        with pytest.raises(ValueError, match=match):
            steady_offset(act, *bad)


def test_offsets_use_the_friction_law_asked_for(thesis):
    # The smooth law's offsets are its own steady_offset's, not the stick-slip law's: at 2.5 cm/s
    # the laws' friction differs a little (measured 67 and 61 uV apart), far beyond the 1e-10
    # tolerance the voltages are solved to.
    act = thesis.actuator
    smooth = steady_offsets(thesis, friction="smooth")
    assert smooth == (steady_offset(act, 1.0, friction="smooth").u_valve - 5.0, 5.0 - steady_offset(act, -1.0, friction="smooth").u_valve)
    assert min(abs(a - b) for a, b in zip(smooth, steady_offsets(thesis))) > 1e-6


def test_gain_errors_name_the_direction(thesis):
    # A load past the lift stops the extending step; an offset that puts the retracting step on the
    # valve's null (u_null = 0: 5 - (-0.5) - 0.5 = 5 V exactly) stops that one.
    act = thesis.actuator
    load = dataclasses.replace(thesis, actuator=_loaded(act, 1.01))
    with pytest.raises(NoSteadyState, match=r"^extending \(u = 0.5 V past the offset 0.59 V\): at u_valve = 6.09 V Newton found no steady state"):
        steady_kv(load)
    centred = dataclasses.replace(thesis, actuator=dataclasses.replace(act, u_null=0.0))
    with pytest.raises(NoSteadyState, match=r"^retracting \(u = 0.5 V past the offset -0.5 V\): u_valve = 5 V is the model's valve null"):
        steady_kv(centred, offsets=(0.59, -0.5))


def test_failed_solves_print_nothing(thesis, capfd):
    # Newton's NaN iterates (a load past the lift) are refused by the checks; CasADi's evaluation
    # warnings would only repeat them on stderr, once per iteration.
    act = thesis.actuator
    load = _loaded(act, 1.01)
    with pytest.raises(NoSteadyState):
        steady_state(load, 6.09, 0.3)
    assert capfd.readouterr() == ("", "")
