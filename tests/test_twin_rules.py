"""The twin's own rules (``msplab.twin``) one at a time: what mutation testing showed
``test_twin.py`` and ``test_compiled.py`` left open.

Expected values come from Table 7.1 (the per-cylinder offsets), the documented models of
the encoder (the count nearest the true position plus Gaussian noise from the seeded
generator) and of the state layout (x, xdot, p_A, p_B per actuator, then the line), and
from a finite-difference derivative of the sample for its AD sensitivities.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from msplab import twin
from msplab.models.parameters import preset

TABLE_7_1 = ((0.74, 0.58), (0.5, 0.55), (0.55, 0.78))
"""Table 7.1: V_hi, V_low of cylinders 1, 2, 3 (V)."""
TABLE_B_2 = (0.59, 0.78)
"""Table B.2: V_hi, V_low of the single actuator (V), the set's ``control``."""


def test_cylinder_valve_edges_move_by_table_7_1_offsets(thesis):
    # The valve opens at 5 + u_null + u_overlap (extending) and 5 + u_null - u_overlap
    # (retracting), to first order (msplab.models.valve). Cylinder i's edges move from the
    # single actuator's by its offsets' differences: the upper edge up by V_hi,i - 0.59, the
    # lower edge down by V_low,i - 0.78; the other parameters are the set's own.
    base = thesis.actuator
    cylinders = twin.cylinder_actuators(thesis)
    assert len(cylinders) == 3
    for act, (v_hi, v_low) in zip(cylinders, TABLE_7_1):
        upper = act.u_null + act.u_overlap - (base.u_null + base.u_overlap)
        lower = (base.u_null - base.u_overlap) - (act.u_null - act.u_overlap)
        assert upper == pytest.approx(v_hi - TABLE_B_2[0], abs=1e-12)
        assert lower == pytest.approx(v_low - TABLE_B_2[1], abs=1e-12)
        assert dataclasses.replace(act, u_overlap=base.u_overlap, u_null=base.u_null) == base


def test_cylinder_overlap_does_not_go_negative(thesis):
    # A set whose own offsets (0.9 V both ways) exceed its 0.74 V overlap, and a cylinder
    # that opens at once (offsets 0): the shift would give an overlap of 0.74 - 0.9 < 0;
    # the valve gets none (a negative overlap is no valve), the null offset still moves.
    control = dataclasses.replace(thesis.control, V_hi=0.9, V_low=0.9)
    instant = dataclasses.replace(thesis.cylinders[0], V_hi=0.0, V_low=0.0)
    params = dataclasses.replace(thesis, control=control, cylinders=(instant, *thesis.cylinders[1:]))
    first, second, _ = twin.cylinder_actuators(params)
    assert first.u_overlap == 0.0
    assert first.u_null == pytest.approx(thesis.actuator.u_null, abs=1e-12)  # (-0.9 + 0.9) / 2
    assert second.u_overlap == pytest.approx(thesis.actuator.u_overlap + 0.5 * (0.5 - 0.9 + 0.55 - 0.9), abs=1e-12)


def test_platform_step_reads_the_three_positions(thesis):
    # The state is (x, xdot, p_A, p_B) per cylinder, then the line pressure: step() reads
    # entries 0, 4, 8 (the positions), quantised to the encoder count, as simulate() does.
    u = np.column_stack([5.0 + 1.5 * np.sin(np.arange(30) * 0.2 + k) for k in range(3)])
    tw = twin.platform(thesis)
    batch = tw.simulate(u, 0.4)
    tw.reset(0.4)
    readings = np.array([tw.step(row) for row in u])
    assert readings.shape == (30, 3)
    np.testing.assert_allclose(readings, batch.y[1:], atol=1e-12)
    assert np.ptp(batch.x[:, 0]) > 3 * twin.ENCODER_STEP  # the positions move: not a constant read


def test_readings_are_position_plus_the_seeds_noise_without_frame_loss(thesis):
    # No frame loss: each reading is the true position plus the next draw of N(0, sigma^2)
    # from the seeded generator, rounded to the nearest count, and nothing else uses it.
    sigma, seed = 2e-4, 11
    tw = twin.single(thesis, noise_std=sigma, seed=seed, frame_loss=0.0)
    tw.reset(0.6)
    rng = np.random.default_rng(seed)
    q = twin.ENCODER_STEP
    for u in 5.0 + np.linspace(-1.0, 1.0, 40):
        y = tw.step(u)[0]
        expected = np.round((tw.state[0] + rng.normal(0.0, sigma)) / q) * q
        assert y == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("friction", ["stick-slip", "smooth"])
def test_identification_sample_is_the_twins_sample(thesis, friction):
    # actuator_sample (what identification shoots with) is the twin's own sample with the
    # supply pressure as an input and the free parameters as theta: at the set's values it
    # gives the next state of the twin with the same friction law, to round-off.
    a = thesis.actuator
    free = ("F_static", "Cv", "mass")
    sample = twin.actuator_sample(a, free, friction=friction)
    tw = twin.single(thesis, compiled=False, friction=friction)
    z = tw.initial_state(0.5)
    theta = [a.F_static, a.Cv, a.mass_piston + a.mass_load]
    for u in (5.0, 6.2, 3.9):
        z_next, residual = sample(z, [u, a.P_supply], theta)
        tw.reset(z)
        tw.step(u)
        np.testing.assert_allclose(np.asarray(z_next).ravel() / twin._SCALE, tw.state / twin._SCALE, rtol=0, atol=1e-9)
        assert float(residual) <= 1e-6
    # Another value of a free parameter is another plant: a lighter valve moves less.
    slower, _ = sample(z, [6.2, a.P_supply], [a.F_static, 0.5 * a.Cv, theta[2]])
    faster, _ = sample(z, [6.2, a.P_supply], theta)
    assert 0.0 < float(slower[1]) < float(faster[1])


def test_identification_sample_sensitivities_match_finite_differences(thesis):
    # AD through the rootfinder (implicit-function theorem) against a central difference of
    # the sample itself; the step is 1e-4 relative, so the difference's own error (second
    # order, about 1e-8 relative) and the Newton tolerance bound the agreement.
    a = thesis.actuator
    sample = twin.actuator_sample(a, ("Cv",), substeps=5)
    z0 = np.array([0.5, 0.1, 3.0e5, 2.5e5])
    u = [6.0, a.P_supply]
    th = ca.MX.sym("th")
    jac = ca.Function("dz_dCv", [th], [ca.jacobian(sample(z0, u, th)[0], th)])
    ad = np.asarray(jac(a.Cv)).ravel()
    h = 1e-4 * a.Cv
    fd = (np.asarray(sample(z0, u, a.Cv + h)[0]) - np.asarray(sample(z0, u, a.Cv - h)[0])).ravel() / (2 * h)
    assert np.all(np.abs(ad) > 0)
    np.testing.assert_allclose(ad, fd, rtol=1e-4)


def test_platform_takes_the_given_cylinders_and_single_its_own_supply(thesis):
    # platform(actuators=...) builds the twin of those three cylinders, not the set's; the
    # single-actuator twin feeds its valve the constant P_supply and takes no supply line.
    light = [dataclasses.replace(thesis.actuator, mass_load=m) for m in (1.0, 2.0, 3.0)]
    tw = twin.platform(thesis, actuators=light, shared_supply=False)
    assert tw.actuators == tuple(light) and tw.supply is None
    assert twin.platform(thesis).actuators == twin.cylinder_actuators(thesis)
    assert twin.single(thesis).supply is None and twin.single(thesis).n_states == 4
    with pytest.raises(TypeError, match="supply"):
        twin.single(thesis, supply=thesis.supply)


def test_each_sample_of_a_run_follows_from_the_one_before(thesis):
    # The run's rule, sample by sample: z[k+1] is the sample from z[k] (h = 10 ms here)
    # when its Newton residual is within tolerance, else the ten-times-finer sample. A full
    # opening into the end stop makes some coarse samples fail; every sample is re-derived
    # from its predecessor with the twin's own sample Functions.
    tw = twin.single(thesis, substeps=1)
    u = np.full(300, 10.0)
    r = tw.simulate(u, 0.6)
    z = np.column_stack([r.x[:, 0], r.xdot[:, 0], r.p_A[:, 0], r.p_B[:, 0]])
    redone = 0
    for k in range(len(u)):
        coarse, err = tw._step(z[k], u[k : k + 1], tw._theta)
        if err[0] > 1e-6:
            redone += 1
            expected, err = tw._step_fine(z[k], u[k : k + 1], tw._theta)
            assert err[0] <= 1e-6
        else:
            expected = coarse
        np.testing.assert_allclose(z[k + 1] / twin._SCALE, expected / twin._SCALE, rtol=0, atol=1e-12)
    assert redone >= 1
