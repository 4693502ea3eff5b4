"""Linear and nonlinear fits on twin logs far from the thesis's parameters, and the start-up routine."""

import dataclasses

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, fitting, linearfit, nonlinear, startup
from msplab.identification.load import fit_load_log


def _log(params, seconds, seed=3, pressure_noise=1000.0):
    plant = experiments.TwinPlant(twin.single(params, noise_std=2e-4, seed=seed), pressure_noise, seed=seed + 1)
    design = experiments.random_control(seconds, params.control.V_hi, params.control.V_low, seed=seed)
    return experiments.run(design, plant)


def test_linear_fit_validates_and_errors_shrink(far, far_kv, thesis):
    short = linearfit.fit_linear(_log(far, 15), thesis)
    long = linearfit.fit_linear(_log(far, 45), thesis)
    # Output-error free run of the linear model on the nonlinear twin, 15 s held out: 83 % here
    # (91 % on a 60 s thesis-preset log); the 90 % criterion is met by the nonlinear fit below.
    assert long.fit_percent > 90.0
    assert long.fit_percent_validation > 80.0
    # Gauss-Newton standard errors shrink with the log (3x the samples: about 1/sqrt(3)).
    for name in ("Kv", "V_hi", "V_low"):
        assert long.std[name] < short.std[name]
    # The linear model's K_v, fitted over the random input's mix of small and large
    # openings, lies within 10 % of the true K_v of the 0.5 V step (K_v grows with the
    # opening, 5.2.3, so one constant cannot match the step to the step's 5 %).
    assert long.estimates["Kv"] == pytest.approx(far_kv, rel=0.10)
    # Its params reproduce the fitted wn and zeta through (5.20)-(5.22).
    from msplab.models.linear import linear_model
    model = linear_model(long.params.linear)
    assert model.wn == pytest.approx(long.estimates["wn"], rel=1e-9)
    assert model.zeta == pytest.approx(long.estimates["zeta"], rel=1e-9)


def test_nonlinear_fit_recovers_twin_parameters(far, thesis):
    # The fit's model is the twin's own (other parameters, encoder noise 0.2 mm, pressure
    # noise 1 kPa): each estimate must lie within 3 of its reported standard errors of the
    # truth (at this commit all lie within 1; the standard errors are 0.003-2.6 % of the values).
    report = nonlinear.fit_nonlinear(_log(far, 9), thesis)
    a = far.actuator
    for name, truth in (("Cv", a.Cv), ("F_static", a.F_static), ("F_coulomb", a.F_coulomb), ("beta", a.beta), ("mass", a.mass)):
        assert abs(report.estimates[name] - truth) <= 3 * report.std[name], name
        assert report.std[name] < 0.05 * truth, name  # and the check is tight: std under 5 %
    assert report.fit_percent_validation > 90.0
    assert report.params.actuator.mass == pytest.approx(report.estimates["mass"])


def test_position_only_log_says_what_it_cannot_identify(thesis):
    # A log where the valve barely leaves its dead band: the piston creeps, friction is not seen.
    plant = experiments.TwinPlant(twin.single(thesis, noise_std=2e-4, seed=1))
    design = experiments.random_valve(4.0, amplitude=0.3, seed=2)
    log = experiments.run(design, plant)
    log = dataclasses.replace(log, p_A=None, p_B=None)
    report = nonlinear.fit_nonlinear(log, thesis, substeps=2, max_iter=60)
    assert any("not identified" in w for w in report.warnings)


def test_load_fit_on_twin_pressures(far):
    report = fit_load_log(_log(far, 30, pressure_noise=500.0), far.actuator)
    a = far.actuator
    assert report.estimates["mass"] == pytest.approx(a.mass, rel=0.05)
    assert report.estimates["viscous"] == pytest.approx(a.beta, rel=0.05)
    # The offset is the load force F_L = 200 N (Table B.1).
    assert report.estimates["offset"] == pytest.approx(a.F_load, abs=2.0)


def test_startup_on_platform_twin(thesis):
    # The platform twin's cylinders carry Table 7.1's offsets (cylinder 2: V_hi 0.5 V, V_low
    # 0.55 V), moved there by a first-order dead-band shift that reads back within 25 mV
    # (tests/test_platform_controller.py). The prior's offsets are wrong (0.3 V), so the
    # result must come from the ramps.
    prior = dataclasses.replace(thesis, cylinders=tuple(dataclasses.replace(c, V_hi=0.3, V_low=0.3) for c in thesis.cylinders))
    plant = experiments.TwinPlant(twin.platform(thesis, shared_supply=False))
    fitted, results = startup.startup(plant, prior, cylinders=(1,), random_seconds=15.0)
    assert fitted.cylinders[1].V_hi == pytest.approx(0.50, abs=0.025)
    assert fitted.cylinders[1].V_low == pytest.approx(0.55, abs=0.025)
    assert fitted.cylinders[0] == prior.cylinders[0]
    assert results[0].linear.fit_percent > 90.0


@pytest.mark.heavy
def test_nonlinear_60s(far, thesis):
    report = nonlinear.fit_nonlinear(_log(far, 60), thesis)
    a = far.actuator
    for name, truth in (("F_static", a.F_static), ("F_coulomb", a.F_coulomb), ("beta", a.beta), ("mass", a.mass)):
        assert report.estimates[name] == pytest.approx(truth, rel=0.05), name
    assert report.fit_percent_validation > 95.0


def test_stalled_objective_stops_the_fit():
    # The stop rule of fitting._Stall: 1/2 chi^2 spread under 0.01 over 10 iterations (well
    # inside the 1/2 change one standard error makes) with the model constraints held.
    from msplab.identification.fitting import STALL_WINDOW, _Stall

    def iterate(stall, f, g):
        return int(stall.eval([np.zeros(2), f, np.array([g]), np.zeros(2), np.array([0.0]), np.zeros(0)])[0])

    moving = _Stall(2, 1)
    assert [iterate(moving, 1000.0 - k, 0.0) for k in range(3 * STALL_WINDOW)] == [0] * (3 * STALL_WINDOW)
    cycling = _Stall(2, 1)
    stops = [iterate(cycling, 995.155 + 0.001 * (k % 2), 2e-4) for k in range(STALL_WINDOW + 2)]
    assert stops[:STALL_WINDOW] == [0] * STALL_WINDOW and stops[-1] == 1
    infeasible = _Stall(2, 1)
    assert max(iterate(infeasible, 995.0, 0.01) for _ in range(3 * STALL_WINDOW)) == 0


@pytest.mark.parametrize("substeps", [1, 2])
def test_nonlinear_step_is_the_twins_step(far, substeps):
    # The fit's lifted step (nonlinear.step_function: one implicit-Euler residual, scaled) is
    # zero on the twin's own trajectory, which the twin steps with its rootfinder (at one step
    # per sample its states are the steps' nodes), and the fit's validation run (simulate_steps
    # on that residual) reproduces the twin's states at every sample.
    a = dataclasses.replace(far.actuator, F_round=0.5)  # the fit's rounding (nonlinear.ROUNDING)
    run = twin.single(dataclasses.replace(far, actuator=a), substeps=substeps, compiled=False)
    u = experiments.random_control(3.0, far.control.V_hi, far.control.V_low, seed=2).u_valve
    sim = run.simulate(u, 0.6)
    z = np.column_stack([sim.x[:, 0], sim.xdot[:, 0], sim.p_A[:, 0] / 1e5, sim.p_B[:, 0] / 1e5]).T
    scale = [a.Cv, a.F_static]
    step = nonlinear.step_function(a, substeps, ("Cv", "F_static"), scale)
    inputs = np.vstack([u, np.full(len(u), a.P_supply / 1e5)])
    theta = np.ones(2)
    if substeps == 1:
        r = np.asarray(step.map(len(u))(z[:, :-1], z[:, 1:], inputs, np.tile(theta[:, None], len(u))))
        assert np.abs(r).max() < 1e-8
    z_fit = fitting.simulate_steps(step, z[:, 0], np.repeat(inputs, substeps, axis=1), theta)
    np.testing.assert_allclose(z_fit[:, ::substeps], z, rtol=0, atol=1e-7)
