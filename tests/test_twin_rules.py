"""The twin's own rules (``msplab.twin``) one at a time: what mutation testing showed
``test_twin.py`` and ``test_compiled.py`` left open.

Expected values come from the documented models: the encoder (the count nearest the true
position plus Gaussian noise and lost frames from the seeded generator), the state layout
(x, xdot, p_A, p_B per actuator, then the line) and the run's rule (a sample whose Newton
residual exceeds the tolerance is redone with ten times the substeps); from physics worked
out by hand (Newton's law (5.16), independent cylinders on separate supplies, a falling
supply slowing the flow (5.2)); and from a finite-difference derivative of the sample for
its AD sensitivities. The cylinders' offsets and the refused arguments:
tests/test_twin_setup.py.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from msplab import twin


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


def _residual(step, z_new, z_old, u, theta):
    return np.asarray(step(z_new, np.concatenate([z_old, u, theta]))).ravel()


def test_identification_step_is_the_twins_step(thesis):
    # actuator_step (what identification constrains every step with) is the twin's own
    # implicit-Euler step, the supply pressure an input and the free parameters theta: at the
    # set's values its residual is zero, in the twin's Newton scale, on the twin's next state
    # (one substep per sample, so a sample is one step), to the Newton tolerance.
    a = thesis.actuator
    free = ("F_static", "Cv", "mass")
    step = twin.actuator_step(a, free, substeps=1)
    tw = twin.single(thesis, compiled=False, substeps=1)
    z = tw.initial_state(0.5)
    theta = np.array([a.F_static, a.Cv, a.mass_piston + a.mass_load])
    for u in (5.0, 6.2, 3.9):
        tw.reset(z)
        tw.step(u)
        assert np.abs(_residual(step, tw.state, z, [u, a.P_supply], theta)).max() < 1e-8
    # Another value of a free parameter is another plant: half the valve leaves a residual.
    tw.reset(z)
    tw.step(6.2)
    off = _residual(step, tw.state, z, [6.2, a.P_supply], theta * [1.0, 0.5, 1.0])
    assert np.abs(off).max() > 1e-4


def test_identification_step_sensitivities_are_the_twins(thesis):
    # By the implicit-function theorem the residual's Jacobians give the step's sensitivity,
    # dz_new/dCv = -(dr/dz_new)^-1 dr/dCv (AD on the SX residual); against a central difference
    # of the twin's own sample (its rootfinder), 1e-4 relative in C_v: the difference's own
    # error (second order, about 1e-8 relative) and the Newton tolerance bound the agreement.
    a = thesis.actuator
    step = twin.actuator_step(a, ("Cv",), substeps=1)
    z0 = np.array([0.5, 0.1, 3.0e5, 2.5e5])
    u = [6.0, a.P_supply]

    def sample(Cv):
        tw = twin.single(dataclasses.replace(thesis, actuator=dataclasses.replace(a, Cv=Cv)), compiled=False, substeps=1)
        tw.reset(z0)
        tw.step(u[0])
        return tw.state.copy()

    z1 = sample(a.Cv)
    zn, zo = ca.SX.sym("zn", 4), ca.SX.sym("zo", 6)
    th = ca.SX.sym("th")
    r = step(zn, ca.vertcat(zo, th))
    jac = ca.Function("j", [zn, zo, th], [ca.jacobian(r, zn), ca.jacobian(r, th)])
    dr_dz, dr_dth = (np.asarray(m) for m in jac(z1, np.concatenate([z0, u]), a.Cv))
    ad = -np.linalg.solve(dr_dz, dr_dth).ravel()
    h = 1e-4 * a.Cv
    fd = (sample(a.Cv + h) - sample(a.Cv - h)) / (2 * h)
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


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "vm"])
def test_each_sample_of_a_run_follows_from_the_one_before(thesis, compiled):
    # z[k+1] is the sample from z[k] (h = 10 ms here) when its Newton residual is within
    # tolerance, else the ten-times-finer sample. A full opening into the end stop makes
    # some coarse samples fail; every sample is re-derived from its predecessor.
    tw = twin.single(thesis, substeps=1, compiled=compiled)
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


def test_identification_step_under_smooth_friction(thesis):
    # actuator_step with friction="smooth" is the smooth-friction twin's step (the
    # stick-slip one: above); the two laws differ from rest, so the law is not the
    # default's in disguise.
    a = thesis.actuator
    z = twin.single(thesis).initial_state(0.5)
    smooth = twin.actuator_step(a, (), substeps=1, friction="smooth")
    sticky = twin.actuator_step(a, (), substeps=1)
    tw = twin.single(thesis, compiled=False, friction="smooth", substeps=1)
    for u in (5.0, 5.7, 4.1):
        tw.reset(z)
        tw.step(u)
        assert np.abs(_residual(smooth, tw.state, z, [u, a.P_supply], [])).max() < 1e-8
    assert np.abs(_residual(sticky, tw.state, z, [4.1, a.P_supply], [])).max() > 1e-6


def test_initial_state_is_at_rest_in_balance(thesis):
    # initial_state: each piston at its x0, at rest, with pressures that balance its load
    # (5.16); the shared line starts at its source pressure. The balance is checked by the
    # dynamics: with smooth friction (no force at rest) and a sealed closed valve, a piston
    # out of balance would accelerate; this one stays within a micrometre for 0.5 s.
    tw = twin.platform(thesis)
    z = tw.initial_state([0.2, 0.6, 1.0])
    assert z.shape == (13,) and tw.n_states == 13
    np.testing.assert_array_equal(z[[0, 4, 8]], [0.2, 0.6, 1.0])
    np.testing.assert_array_equal(z[[1, 5, 9]], 0.0)
    assert z[12] == thesis.supply.P_source
    assert np.all(z[[2, 6, 10]] > z[[3, 7, 11]])  # chamber A carries the load
    tw.reset()
    np.testing.assert_array_equal(tw.state[[0, 4, 8]], 0.6)  # the documented default x0
    sealed = dataclasses.replace(thesis.actuator, leak_fraction=0.0, u_edge=0.0)
    one = twin.Twin([sealed], friction="smooth")
    r = one.simulate(np.full(50, 5.0 + sealed.u_null), one.initial_state(0.3))
    assert np.abs(r.x[:, 0] - 0.3).max() < 1e-6
    # the same run from a state whose chamber B is 0.1 bar off balance moves (the check can fail)
    off = one.initial_state(0.3) + np.array([0.0, 0.0, 0.0, 1.0e4])
    assert np.abs(one.simulate(np.full(50, 5.0 + sealed.u_null), off).x[:, 0] - 0.3).max() > 1e-4


def test_a_sample_that_fails_even_finer_is_named(thesis, monkeypatch):
    # When the ten-times-finer redo fails too, simulate() raises TwinError naming the sample
    # and its time (k * 10 ms), and step() says only that the step did not converge. The
    # finer sample is replaced by one that never converges; the first coarse failure of a
    # full opening into the end stop (h = 10 ms) is then the sample named.
    tw = twin.single(thesis, substeps=1)
    fine = tw._step_fine
    monkeypatch.setattr(tw, "_step_fine", lambda *args: (fine(*args)[0], np.array([1.0])))
    u = np.full(300, 10.0)
    z, first = tw.initial_state(0.6), None
    for k in range(len(u)):
        z, err = (np.array(v, copy=True) for v in tw._step(z, u[k : k + 1], tw._theta))
        if err[0] > 1e-6:
            first = k
            break
    assert first is not None and first > 0
    with pytest.raises(twin.TwinError, match=rf"at sample {first} \(t = {first * 0.01:.2f} s\) \(residual"):
        tw.simulate(u, 0.6)
    tw.reset(0.6)
    with pytest.raises(twin.TwinError, match=r"^implicit step did not converge \(residual"):
        for v in u:
            tw.step(v)


def test_a_run_leaves_the_twin_at_its_end(thesis):
    # simulate() "leaves the twin at its end": its state is the run's last row, and steps
    # after it continue the run as if it had been one longer run.
    u = 5.0 + 1.2 * np.sin(np.arange(80) * 0.1)
    tw = twin.single(thesis)
    r = tw.simulate(u[:50], 0.5)
    z_end = np.array([r.x[-1, 0], r.xdot[-1, 0], r.p_A[-1, 0], r.p_B[-1, 0]])
    np.testing.assert_array_equal(tw.state, z_end)
    after = [tw.step(v)[0] for v in u[50:]]
    whole = twin.single(thesis).simulate(u, 0.5)
    np.testing.assert_allclose(after, whole.y[51:, 0], atol=1e-12)
    assert np.ptp(whole.x[50:, 0]) > 10 * twin.ENCODER_STEP  # the second part moves


def test_platform_result_columns_are_each_cylinders_states(thesis):
    # TwinResult's (N + 1, 3) arrays take cylinder i's x, xdot, p_A, p_B from state entries
    # 4i .. 4i + 3 (the line pressure, entry 12, is p_supply): checked on the first row
    # (initial_state) and the last (the state the run leaves), with three different commands.
    tw = twin.platform(thesis)
    u = np.column_stack([np.full(40, 6.5), np.full(40, 5.0), np.full(40, 3.5)])
    z0 = tw.initial_state([0.3, 0.6, 0.9])
    r = tw.simulate(u, z0)
    for row, z in ((0, z0), (-1, tw.state)):
        for name, offset in (("x", 0), ("xdot", 1), ("p_A", 2), ("p_B", 3)):
            np.testing.assert_array_equal(getattr(r, name)[row], z[offset : 12 : 4], err_msg=name)
        assert r.p_supply[row] == z[12]
    assert len({round(float(p), 1) for p in r.p_A[-1]}) == 3  # three different cylinders' pressures


def test_a_force_accelerates_piston_and_load_together(thesis):
    # (5.16), Newton's second law: without friction and with the valve sealed shut, 0.1 bar
    # more in chamber A than the balance (31.2 N) gives the moving mass M = m_piston + m_load
    # (20 + 10 kg) xdot = F t after one 10 ms sample: 10.4 mm/s. The chambers' compression
    # over the 0.05 mm travelled takes about 0.5 % of the force; 1 % is allowed.
    a = dataclasses.replace(
        thesis.actuator, mass_load=10.0, beta=0.0, F_static=0.0, F_coulomb=0.0, leak_fraction=0.0, u_edge=0.0
    )
    tw = twin.Twin([a], friction="smooth")
    z0 = tw.initial_state(0.6) + np.array([0.0, 0.0, 1.0e4, 0.0])
    r = tw.simulate(np.full(1, 5.0 + a.u_null), z0)
    expected = 1.0e4 * a.area_A * 0.01 / (a.mass_piston + a.mass_load)
    assert r.xdot[1, 0] == pytest.approx(expected, rel=0.01)


def test_without_the_shared_line_the_cylinders_are_independent(thesis):
    # On separate constant supplies the three cylinders do not interact: each moves as the
    # single-actuator twin of its own parameters under its own commands (stick-slip, end
    # stops and all), to round-off.
    t = np.arange(200) * 0.01
    u = np.column_stack([5.0 + 1.2 * np.sin(2.0 * t + k) for k in range(3)])
    plat = twin.platform(thesis, shared_supply=False).simulate(u, [0.3, 0.6, 0.9])
    for i, act in enumerate(twin.cylinder_actuators(thesis)):
        alone = twin.Twin([act]).simulate(u[:, i], [0.3, 0.6, 0.9][i])
        for name in ("x", "xdot"):
            np.testing.assert_allclose(getattr(plat, name)[:, i], getattr(alone, name)[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(plat.p_A[:, i], alone.p_A[:, 0], rtol=0, atol=1e-3)


def test_the_shared_line_slows_every_cylinder(thesis):
    # On the shared line the valves see the line's pressure, which falls while all three
    # draw: each cylinder extends less in 0.4 s with the valves open than on its own
    # constant 7 bar (the valve's flow grows with its upstream pressure, (5.2)): 81 % of
    # the travel at this commit, with the line 18 % down.
    u = np.full((40, 3), 7.5)
    shared = twin.platform(thesis).simulate(u, 0.1)
    own = twin.platform(thesis, shared_supply=False).simulate(u, 0.1)
    assert shared.p_supply.min() < 0.95 * thesis.supply.P_source
    travel_shared, travel_own = shared.x[-1] - 0.1, own.x[-1] - 0.1
    assert np.all(travel_own > 0) and np.all(travel_shared < 0.9 * travel_own)


@pytest.mark.parametrize(
    "build, name",
    [
        (lambda p: twin.platform(p), "twin_3_shared_stick_slip_5"),
        (lambda p: twin.platform(p, shared_supply=False, friction="smooth"), "twin_3_own_smooth_5"),
        (lambda p: twin.single(p, substeps=4), "twin_1_own_stick_slip_4"),
    ],
)
def test_sample_functions_are_named_for_their_structure(thesis, build, name):
    # The sample's name (the compiled library's file name and entry point in the cache,
    # msplab.compiled) says which model it is: actuators, supply, friction law, substeps;
    # the finer redo is the same model with ten times the substeps. Inputs and outputs by name.
    tw = build(thesis)
    fine = name.rsplit("_", 1)[0] + f"_{10 * int(name.rsplit('_', 1)[1])}"
    assert (tw._sample.name(), tw._sample_fine.name()) == (name, fine)
    assert tw._sample.name_in() == ["z", "u_valve", "theta"]
    assert tw._sample.name_out() == ["z_next", "residual"]


def test_identification_step_is_named_as_documented(thesis):
    # actuator_step's docstring: residual(z_new[4], [z_old[4]; u[2]; theta]) -> r[4].
    step = twin.actuator_step(thesis.actuator, ("Cv",))
    assert step.name() == "residual"
    assert [step.size1_in(i) for i in range(2)] == [4, 7] and step.size1_out(0) == 4


def test_lost_frames_follow_the_seeds_draws(thesis):
    # frame_loss: from the second reading on, reading k is lost (the previous one repeated)
    # when the seeded generator's next uniform draw is below frame_loss; without encoder
    # noise nothing else draws from it. The piston moves (6.5 V), so a fresh reading differs.
    seed, p = 5, 0.4
    tw = twin.single(thesis, quantise=False, seed=seed, frame_loss=p)
    tw.reset(0.2)
    y = np.array([tw.step(6.5)[0] for _ in range(200)])
    rng = np.random.default_rng(seed)
    expected = rng.random(199) < p
    np.testing.assert_array_equal(np.diff(y) == 0, expected)


def test_virtual_machine_twins_keep_their_own_supply_line(thesis):
    # On the virtual machine the line's values are baked into the sample: a twin with a
    # 20 l reservoir is another model than the thesis's line, even after the thesis's was
    # built in this process (compiled, they are inputs of one library).
    from msplab.models.parameters import Parameters, SupplyParameters

    u = np.full((40, 3), 7.5)
    bare = twin.platform(thesis, compiled=False).simulate(u, 0.1).p_supply.min()
    buffered = Parameters(supply=SupplyParameters(reservoir_volume=0.02), actuator=thesis.actuator)
    tank = twin.platform(buffered, compiled=False).simulate(u, 0.1).p_supply.min()
    assert tank > bare + 0.05e5
    assert twin.single(thesis, compiled=False)._sample.class_name() == "MXFunction"  # not compiled


def test_commands_in_range_pass_and_the_first_bad_one_is_named(thesis):
    # [0, 10] V is closed at both ends; integer volts are volts; the error names the first
    # command outside the range, not one at an end of it.
    tw = twin.single(thesis)
    r = tw.simulate(np.array([0, 10, 5, 5]), 0.6)
    assert r.u_valve.dtype == float and r.u_valve[:, 0].tolist() == [0.0, 10.0, 5.0, 5.0]
    with pytest.raises(ValueError, match=r"u_valve\[4, 0\] = -0.1 V"):
        tw.simulate(np.array([0.0, 10.0, 0.5, 9.99, -0.1]))
    assert tw.initial_state()[0] == 0.6  # the documented default x0


@pytest.mark.parametrize("substeps", [None, 2])
def test_identification_step_is_implicit_euler_in_the_newton_scale(thesis, substeps):
    # actuator_step's docstring: r = (z_new - z_old - h f(z_new)) / scale, h = 10 ms / substeps
    # (default 5, the twin's), scale (1 m, 1 m/s, 1 bar, 1 bar). By hand: f's position entry is
    # x' = xdot, so dr_x/dxdot_new = -h; f depends on z_old only through the stick-slip
    # start velocity, so the pressure entries' dr/dp_old are -1/1e5 Pa and dr_x/dx_old = -1.
    options = {} if substeps is None else {"substeps": substeps}
    h = 0.01 / (substeps or 5)
    step = twin.actuator_step(thesis.actuator, **options)
    zn, zo = ca.SX.sym("zn", 4), ca.SX.sym("zo", 6)
    r = step(zn, zo)
    jac = ca.Function("j", [zn, zo], [ca.jacobian(r, zn), ca.jacobian(r, zo)])
    z = np.array([0.5, 0.1, 3.0e5, 2.5e5])
    dr_dzn, dr_dzo = (np.asarray(m) for m in jac(z, np.concatenate([z, [6.0, thesis.actuator.P_supply]])))
    assert dr_dzn[0, 1] == pytest.approx(-h, rel=1e-12)
    assert dr_dzo[0, 0] == pytest.approx(-1.0, rel=1e-12)
    np.testing.assert_allclose(np.diag(dr_dzo)[2:], -1e-5, rtol=1e-12)


def test_implicit_euler_sample_is_backward_euler_by_hand():
    # implicit_euler_sample on a linear law, dz/dt = -lam z + theta u + k z_start (z_start: the
    # state the step starts from, as the stick-slip friction uses it): each of the n steps of
    # h = 10 ms / n solves z' = z + h (-lam z' + theta u + k z), so by hand
    # z' = (z (1 + h k) + h theta u) / (1 + h lam), n times per sample. Newton solves a linear
    # step exactly, so the reported residual is round-off. Two states with their own rates.
    lam, k = np.array([30.0, 5.0]), np.array([2.0, -1.0])
    theta = ca.SX.sym("theta")

    def rhs(z, u, z_start, h):
        return -ca.DM(lam) * z + theta * u[0] + ca.DM(k) * z_start

    n, z0, u, th = 3, np.array([0.4, -1.5]), 2.0, 0.7
    sample = twin.implicit_euler_sample(rhs, theta, 2, 1, n, [1.0, 1.0])
    assert sample.name() == "sample"
    assert sample.name_in() == ["z", "u", "theta"] and sample.name_out() == ["z_next", "residual"]
    z_next, residual = (np.asarray(v).ravel() for v in sample(z0, u, th))
    h, expected = 0.01 / n, z0.copy()
    for _ in range(n):
        expected = (expected * (1 + h * k) + h * th * u) / (1 + h * lam)
    np.testing.assert_allclose(z_next, expected, rtol=1e-13)
    assert residual[0] < 1e-13
