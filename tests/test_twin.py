"""The digital twin: the thesis's open-loop figures, stick-slip, stops, supply, encoder."""

import dataclasses

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, openloop
from msplab.models.parameters import Parameters, SupplyParameters, preset


def run_step(params, u, **options):
    e = experiments.step(u, 5.0, 0.59, 0.78)
    r = twin.single(params, **options).simulate(e.u_valve, e.x0)
    return openloop.steady_velocity(r.t, r.y[:, 0])


def run_ramp(params, direction):
    e = experiments.ramp(0.1, direction, 12.0)
    r = twin.single(params).simulate(e.u_valve, e.x0)
    return openloop.ramp_offset(e.u_valve, r.y[1:, 0], direction), r


def test_step_of_half_a_volt_gives_thesis_velocity(thesis):
    # (5.25): 0.325 m/s for u = 0.5 V through the friction function. The twin: 0.3235 m/s.
    v = run_step(thesis, 0.5)
    assert v == pytest.approx(0.325, rel=0.03)
    # Retracting is 2.5 % slower (gravity is carried by chamber A's pressure, not the valve).
    assert -run_step(thesis, -0.5) == pytest.approx(0.325, rel=0.05)


def test_ramp_offsets_near_table_b2(thesis):
    # Fig. 5.9 and the 2.5 cm/s rule: V_hi = 0.59 V, V_low = 0.78 V (Table B.2).
    up, r = run_ramp(thesis, "up")
    down, _ = run_ramp(thesis, "down")
    assert up == pytest.approx(0.59, abs=0.02)
    assert down == pytest.approx(0.78, abs=0.02)
    # Below the offset the rod sticks and slips, as fig. 5.9 shows: the true velocity
    # returns to rest several times before the mean velocity reaches 2.5 cm/s.
    v = r.xdot[:, 0]
    reach = np.flatnonzero(np.abs(r.u_valve[:, 0] - 5.0) >= up)[0]
    first_motion = np.flatnonzero(np.abs(v) > 1e-3)[0]
    at_rest = np.abs(v[first_motion:reach]) < 1e-5
    assert np.count_nonzero(np.diff(at_rest.astype(int)) == 1) >= 3


def test_literal_valve_law_cannot_give_the_thesis_figures():
    # The record in msplab.models.valve: with (5.2) the step is far too slow and the
    # offsets come out symmetric, well short of 0.59 / 0.78 V.
    literal = preset("thesis-literal-valve")
    assert run_step(literal, 0.5) / 0.5 < 0.4
    up, _ = run_ramp(literal, "up")
    down, _ = run_ramp(literal, "down")
    assert abs(up - down) < 0.05 and down < 0.6


def test_substeps_converge(thesis):
    # Implicit Euler at h = 2 ms against h = 0.2 ms: steady velocity within 1 %.
    coarse = run_step(thesis, 0.5, substeps=5)
    fine = run_step(thesis, 0.5, substeps=50)
    assert coarse == pytest.approx(fine, rel=0.01)


def _sticky(thesis):
    """No leakage and sharp edges: a closed valve passes (next to) nothing."""
    a = dataclasses.replace(thesis.actuator, leak_fraction=0.0, u_edge=0.0)
    return dataclasses.replace(thesis, actuator=a)


@pytest.mark.parametrize("net, moves", [(15.0, False), (-15.0, False), (25.0, True), (-25.0, True)])
def test_sticks_below_static_friction_and_slips_above(thesis, net, moves):
    params = _sticky(thesis)
    a = params.actuator
    tw = twin.single(params)
    p_B = 3.0e5
    p_A = (net + a.F_load + p_B * a.area_B + a.P_atm * a.area_rod) / a.area_A
    closed = np.full(100, 5.0 + a.u_null)
    r = tw.simulate(closed, np.array([0.6, 0.0, p_A, p_B]))
    travel = r.x[-1, 0] - 0.6
    if moves:
        # |F_net| > F_static = 19 N: it breaks away in the direction of the force.
        assert np.sign(travel) == np.sign(net) and abs(travel) > 1e-4
    else:
        # Stuck: under a micrometre in a second (an encoder count is 368 um); what creeps
        # is the rounding of the friction clamp over 0.05 N.
        assert abs(travel) < 1e-6


def test_closed_valve_holds_apart_from_leakage(thesis):
    """With the valve at 5 V only leakage moves the piston. Bound, independent of the valve
    code: chamber A's energy balance (5.12) with its pressure not falling gives
    p_A V_A' <= R T mdot_in,A, and mdot_in,A is at most the supply land's leak area (the
    documented law by hand, tests/test_valve.py) passing choked flow psi_max = 0.4842 from
    P_s; so x' <= R T mdot / (p_A,min A_A). Over 10 s that is 4.8 cm; the twin creeps 2 mm
    (static friction holds it for 7 s, then it slides slowly): the bound is a bound, 24x wide."""
    from test_valve import _hand_area

    tw = twin.single(thesis)
    r = tw.simulate(np.full(1000, 5.0), 0.6)
    a = thesis.actuator
    assert np.all(np.diff(r.p_A[:, 0]) >= -1.0)  # the bound's premise: p_A does not fall (1 Pa)
    mdot = _hand_area(a, 5.0) * 0.4842 * a.P_supply * np.sqrt(2 / (a.R * a.T))
    bound = a.R * a.T * mdot / (r.p_A[:, 0].min() * a.area_A) * 10.0
    drift = np.abs(r.x[:, 0] - 0.6).max()
    assert drift < bound < 0.05
    assert drift < 0.0025  # the leak is small: 2 mm in 10 s at this commit


def test_pressures_stay_within_atmosphere_and_supply(thesis):
    rng = np.random.default_rng(1)
    u = np.repeat(5.0 + rng.uniform(-1.5, 1.5, 60), 50)  # 30 s of random steps, 0.5 s each
    r = twin.single(thesis).simulate(u, 0.6)
    a = thesis.actuator
    for p in (r.p_A, r.p_B):
        assert p.min() >= a.P_atm * (1 - 1e-6) and p.max() <= a.P_supply * (1 + 1e-6)


@pytest.mark.parametrize("u_valve, end", [(10.0, 1.2), (0.0, 0.0)])
def test_end_stops_hold(thesis, u_valve, end):
    r = twin.single(thesis).simulate(np.full(400, u_valve), 0.6)
    assert abs(r.x[-1, 0] - end) < 1e-3  # less than 1 mm into the stop
    assert abs(r.x[:, 0] - 0.6).max() < 0.6 + 2e-3
    assert abs(r.xdot[-1, 0]) < 1e-3


def test_encoder_quantisation_and_noise(thesis):
    tw = twin.single(thesis)
    r = tw.simulate(np.full(200, 6.5), 0.2)
    q = 15 * np.pi / 128 * 1e-3  # 0.368 mm per count
    counts = r.y[:, 0] / q
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.abs(r.y[:, 0] - r.x[:, 0]).max() <= q / 2 + 1e-12
    noisy = [twin.single(thesis, noise_std=1e-3, quantise=False, seed=7).simulate(np.full(500, 5.0), 0.6) for _ in range(2)]
    np.testing.assert_array_equal(noisy[0].y, noisy[1].y)
    assert np.std(noisy[0].y[:, 0] - noisy[0].x[:, 0]) == pytest.approx(1e-3, rel=0.1)


def test_step_and_simulate_agree(thesis):
    u = 5.0 + np.sin(np.arange(150) * 0.05)
    tw = twin.single(thesis)
    batch = tw.simulate(u, 0.5)
    tw.reset(0.5)
    y = [tw.step(v)[0] for v in u]
    np.testing.assert_allclose(y, batch.y[1:, 0], atol=1e-12)


def test_shared_supply_drops_with_total_draw(thesis):
    n = 40  # 0.4 s with valves wide open
    one = np.column_stack([np.full(n, 7.5), np.full(n, 5.0), np.full(n, 5.0)])
    three = np.full((n, 3), 7.5)
    tw = twin.platform(thesis)
    drop_one = thesis.supply.P_source - tw.simulate(one, 0.1).p_supply.min()
    drop_three = thesis.supply.P_source - tw.simulate(three, 0.1).p_supply.min()
    assert drop_three > 2 * drop_one > 0
    # A 20 l reservoir at the valves (26 times the line's air) buffers the same draw.
    buffered = Parameters(supply=SupplyParameters(reservoir_volume=0.02), actuator=thesis.actuator)
    drop_res = buffered.supply.P_source - twin.platform(buffered).simulate(three, 0.1).p_supply.min()
    assert drop_res < 0.75 * drop_three
    # Without the shared line each valve sees the constant P_s.
    r = twin.platform(thesis, shared_supply=False).simulate(three, 0.1)
    assert np.all(r.p_supply == thesis.actuator.P_supply)


def test_bad_commands_are_named(thesis):
    tw = twin.single(thesis)
    with pytest.raises(ValueError, match=r"u_valve\[3, 0\] = 11.0 V"):
        tw.simulate(np.array([5.0, 5.0, 5.0, 11.0]))
    with pytest.raises(ValueError, match=r"u_valve\[1, 0\] = nan"):
        tw.simulate(np.array([5.0, np.nan]))
    with pytest.raises(ValueError, match=r"expected \(N,\) or \(N, 3\)"):
        twin.platform(thesis).simulate(np.full((4, 2), 5.0))


def test_failed_newton_step_is_redone_finer(thesis, monkeypatch):
    # The end-stop impact at full opening defeats Newton at h = 10 ms: that sample is
    # redone with ten times the substeps, and the run lands where a fine run lands.
    coarse = twin.single(thesis, substeps=1)
    redone = []
    advance = coarse._advance_one
    monkeypatch.setattr(coarse, "_advance_one", lambda *a: redone.append(a[2]) or advance(*a))
    r = coarse.simulate(np.full(300, 10.0), 0.6)
    assert len(redone) == 1
    fine = twin.single(thesis, substeps=10).simulate(np.full(300, 10.0), 0.6)
    assert r.x[-1, 0] == pytest.approx(fine.x[-1, 0], abs=1e-6)
    assert abs(r.x[-1, 0] - 1.2) < 1e-3


def test_lost_frames_repeat_the_last_reading(thesis):
    # frame_loss = 0.3: about 30 % of the closed-loop readings repeat the previous one
    # (binomial over 2000 samples, sd 1 %), the same ones for the same seed; none without it.
    # Fresh readings carry fresh encoder noise, so only a lost frame repeats exactly.
    def repeats(**options):
        tw = twin.single(thesis, quantise=False, noise_std=1e-4, **options)
        tw.reset(0.6)
        y = np.array([tw.step(5.0)[0] for _ in range(2000)])
        return np.diff(y) == 0

    lost = repeats(frame_loss=0.3, seed=4)
    assert lost.mean() == pytest.approx(0.3, abs=0.04)
    np.testing.assert_array_equal(lost, repeats(frame_loss=0.3, seed=4))
    assert not repeats(seed=4).any()
    with pytest.raises(ValueError, match="frame_loss = 1.0"):
        twin.single(thesis, frame_loss=1.0)

# --- calibration kept apart from prediction ------------------------------------------------
# The default valve (overlap, null offset, rounded edge, C_v) was fitted so that the thesis's
# own two tests give K_v = 0.647 m/(V s) and offsets 0.590 / 0.780 V (msplab.models.valve).
# Those four figures are calibration targets: pinned here as regressions, to the precision
# of the measurement (a few standard errors of the fitted slope; the ramp's 1 mV per sample).
# Predictions are figures the calibration did not use.


def _step_slope(params, u):
    e = experiments.step(u, 5.0, 0.59, 0.78)
    r = twin.single(params).simulate(e.u_valve, e.x0)
    return openloop._steady_slope(r.t, r.y[:, 0], 1.2)[:2]


def test_calibration_regression_kv_and_offsets(thesis):
    # calibrated values of this commit (valve.py docstring: 0.647 / 0.631 m/(V s), 0.590 / 0.780 V)
    for u, kv in ((0.5, 0.64690), (-0.5, 0.63080)):
        slope, std = _step_slope(thesis, u)
        assert slope / u == pytest.approx(kv, abs=3 * std / abs(u) + 5e-6)  # + rounding of the pinned value
    up, _ = run_ramp(thesis, "up")
    down, _ = run_ramp(thesis, "down")
    assert up == pytest.approx(0.590, abs=1.5e-3) and down == pytest.approx(0.780, abs=1.5e-3)


def test_prediction_velocity_at_other_openings_and_retraction_slower(thesis):
    """Not calibrated: (5.25)'s linear K_v u beyond the 0.1 V rounded edge (u = 1 and 2 V),
    less than K_v u inside it (u = 0.25 V: part of the travel is still on the rounded edge),
    and retraction slower than extension at every opening (gravity is carried by chamber A)."""
    kv = _step_slope(thesis, 0.5)[0] / 0.5
    for u in (1.0, 2.0):
        assert _step_slope(thesis, u)[0] / u == pytest.approx(kv, rel=0.05)
    assert 0.8 * kv < _step_slope(thesis, 0.25)[0] / 0.25 < kv
    for u in (0.5, 1.0):
        assert -_step_slope(thesis, -u)[0] < _step_slope(thesis, u)[0]
