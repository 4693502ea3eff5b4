"""The nonlinear grey-box fit (section 5.1) on short twin logs, against the twin's own parameters.

Fast by design: 3 s logs of the ``far`` twin (mass +30 %, friction x1.5, 6 bar; the prior is
the thesis preset) made with one implicit-Euler substep per 10 ms sample and fitted with the
same one substep, so model and data step alike (the module docstring: the step must match the
data's). The answer key is the twin's parameter set; the tolerance is a few of the fit's own
standard errors. The long fits (60 s, five substeps) stay in tests/test_ident_fits.py.
"""

import dataclasses
import inspect

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, fitting, nonlinear
from msplab.identification.fitting import LIMIT_STATUSES, OVER_BUDGET
from msplab.models.actuator import equilibrium_pressures


def _log(far, seconds=3.0, seed=3, pressures=True, supply=True):
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=seed, substeps=1), 1000.0, seed=seed + 1)
    log = experiments.run(experiments.random_control(seconds, far.control.V_hi, far.control.V_low, seed=seed), plant)
    return dataclasses.replace(
        log, p_A=log.p_A if pressures else None, p_B=log.p_B if pressures else None,
        p_supply=log.p_supply if supply else None,
    )


@pytest.fixture(scope="module")
def far_log(far):
    return _log(far)


@pytest.fixture
def report(far_log, thesis):
    # Function-scoped on purpose: mutation testing maps a test to the code it runs, and a
    # cached fit would be credited to the first test only (1.3 s per test).
    return nonlinear.fit_nonlinear(far_log, thesis, substeps=1, budget=60.0)


def test_recovers_the_twin_within_its_errors(report, far):
    a = far.actuator
    e, s = report.estimates, report.std
    assert list(e) == ["Cv", "F_static", "F_coulomb", "beta", "mass", "pA0", "pB0"]
    for name, truth in (("Cv", a.Cv), ("F_static", a.F_static), ("F_coulomb", a.F_coulomb), ("beta", a.beta), ("mass", a.mass)):
        assert abs(e[name] - truth) < 4 * s[name], name
    # The logged pressures pin the force balance: errors of 0.01-20 % (F_static least).
    assert s["Cv"] < 1e-3 * a.Cv and s["mass"] < 0.01 * a.mass and s["F_static"] < 0.5 * a.F_static
    assert report.identified and report.warnings == [] and report.fit_percent_validation > 99.0
    assert report.extra["pressures_used"] and report.extra["supply"] == "logged" and report.extra["substeps"] == 1
    assert report.extra["samples_fit"] == 200 and report.extra["samples_validation"] == 100
    assert report.extra["friction"] == "stick-slip" and report.extra["valve_dead_band_fitted"] is False
    assert report.bounds == {n: nonlinear.BOUNDS[n] for n in nonlinear.FREE}
    assert len(report.extra["starts"]) == 1 and report.extra["starts"][0]["start_factor"] == 1.0
    assert report.extra["budget_s"] == 60.0 and 0 < report.solve_time < 60.0
    assert report.iterations == report.extra["starts"][0]["iterations"] > 0
    assert report.method == "nonlinear"


def test_fit_figure_from_the_residuals(report, far_log):
    # fit_percent = 100 (1 - ||y - x_fit|| / ||y - mean y||) over the 200 fitted samples, with
    # ||y - x_fit||^2 = n (std^2 + mean^2) of the reported position residuals.
    y = far_log.x[:200, 0]
    r = report.residuals
    miss = np.sqrt(200 * (r["std"] ** 2 + r["mean"] ** 2))
    assert report.fit_percent == pytest.approx(100 * (1 - miss / np.linalg.norm(y - y.mean())), rel=1e-9)
    assert 99.0 < report.fit_percent < 100.0


def test_parameter_set_written(report, far, thesis):
    e = report.estimates
    act = report.params.actuator
    assert report.params.name.startswith("nonlinear fit of ")
    assert (act.Cv, act.F_static, act.F_coulomb, act.beta) == (e["Cv"], e["F_static"], e["F_coulomb"], e["beta"])
    assert act.mass_piston == pytest.approx(e["mass"] - thesis.actuator.mass_load, rel=1e-12)
    # The clamp's rounding the fit used (ROUNDING), not the prior's 0.05 N.
    assert act.F_round == nonlinear.ROUNDING != thesis.actuator.F_round
    # The supply was logged, so the prior's is kept.
    assert act.P_supply == thesis.actuator.P_supply
    assert report.params.linear == thesis.linear


def test_moving_mass_split_off_the_load(far_log, far):
    # A prior that carries 10 kg of its moving mass as load: the fitted total is written as
    # piston mass = total - 10 kg, the load kept.
    a = far.actuator
    prior = dataclasses.replace(far, actuator=dataclasses.replace(a, mass_piston=a.mass_piston - 10.0, mass_load=10.0))
    fitted = nonlinear.fit_nonlinear(far_log, prior, substeps=1, budget=60.0)
    act = fitted.params.actuator
    assert act.mass_load == 10.0 and act.mass_piston == pytest.approx(fitted.estimates["mass"] - 10.0, rel=1e-12)


def test_a_zero_prior_value_moves_from_its_floor_scale(far_log, far):
    # A prior without viscous friction (beta = 0): beta is scaled by its floor (10 N s/m), the
    # model moves with it, and the fit recovers the twin's 525 N s/m within its errors.
    prior = dataclasses.replace(far, actuator=dataclasses.replace(far.actuator, beta=0.0))
    fitted = nonlinear.fit_nonlinear(far_log, prior, substeps=1, budget=60.0)
    assert fitted.identified
    assert abs(fitted.estimates["beta"] - far.actuator.beta) < 4 * fitted.std["beta"] < 0.5 * far.actuator.beta


def test_one_pressure_column_is_not_used(far_log, thesis):
    # Only p_A logged: the force balance needs both chambers, so the fit is position-only.
    fitted = nonlinear.fit_nonlinear(dataclasses.replace(far_log, p_B=None), thesis, substeps=1, max_iter=1)
    assert fitted.extra["pressures_used"] is False


def test_initial_pressures_of_a_log_that_starts_moving(far_log, far):
    # The log cut where p_A changes fastest in its first second: the initial pressures are the
    # first sample's (within their errors and the sensors' 1 kPa), not the next one's.
    k = 10 + int(np.argmax(np.abs(np.diff(far_log.p_A[10:100, 0]))))
    cut = dataclasses.replace(
        far_log, t=far_log.t[k:] - far_log.t[k], u_valve=far_log.u_valve[k:], x=far_log.x[k:],
        p_A=far_log.p_A[k:], p_B=far_log.p_B[k:], p_supply=far_log.p_supply[k:],
    )
    fitted = nonlinear.fit_nonlinear(cut, far, substeps=1, budget=60.0)
    tol = 4 * np.hypot(fitted.std["pA0"], 1000.0)
    assert abs(fitted.estimates["pA0"] - cut.p_A[0, 0]) < tol < abs(cut.p_A[1, 0] - cut.p_A[0, 0])
    assert abs(fitted.estimates["pB0"] - cut.p_B[0, 0]) < 4 * np.hypot(fitted.std["pB0"], 1000.0)


def test_initial_pressures_within_their_errors(far_log, report):
    # The run's first sample holds 5 V from rest: the logged pressures (sigma 1 kPa) there.
    for name, column in (("pA0", far_log.p_A), ("pB0", far_log.p_B)):
        assert abs(report.estimates[name] - column[0, 0]) < 4 * np.hypot(report.std[name], 1000.0)


def test_supply_fitted_when_not_logged_and_given_when_passed(far, thesis):
    # No ps_Pa column and no supply given: P_supply is fitted, here from a prior that is the
    # twin's own set but for 7 bar of supply (the twin's is 6 bar).
    log = _log(far, supply=False)
    prior = dataclasses.replace(far, actuator=dataclasses.replace(far.actuator, P_supply=7e5))
    fitted = nonlinear.fit_nonlinear(log, prior, substeps=1, budget=60.0)
    e, s = fitted.estimates, fitted.std
    assert list(e) == ["Cv", "F_static", "F_coulomb", "beta", "mass", "P_supply", "pA0", "pB0"]
    assert fitted.extra["supply"] == "fitted" and fitted.bounds["P_supply"] == nonlinear.BOUNDS["P_supply"]
    assert abs(e["P_supply"] - 6e5) < 4 * s["P_supply"] and s["P_supply"] < 2000.0
    assert fitted.params.actuator.P_supply == e["P_supply"]
    # Given: used as is, not estimated, and written into the parameter set.
    given = nonlinear.fit_nonlinear(log, prior, substeps=1, budget=60.0, supply=6e5, max_iter=2)
    assert given.extra["supply"] == "given" and "P_supply" not in given.estimates
    assert given.params.actuator.P_supply == 6e5
    # Mass held at the prior's: not estimated, and the prior's piston mass kept.
    held = nonlinear.fit_nonlinear(_log(far), thesis, substeps=1, fit_mass=False, max_iter=2)
    assert "mass" not in held.estimates and held.params.actuator.mass_piston == thesis.actuator.mass_piston


def test_position_only_log_errors_grow(far, thesis, report):
    log = _log(far, pressures=False)
    fitted = nonlinear.fit_nonlinear(log, thesis, substeps=1, budget=60.0, max_iter=40)
    assert fitted.extra["pressures_used"] is False
    # The objective is 1/2 chi^2 of the position residuals weighted by the encoder's
    # quantisation noise q / sqrt(12): 1/2 n (std^2 + mean^2) / (q^2 / 12) over n = 200 samples.
    r = fitted.residuals
    chi2 = 200 * (r["std"] ** 2 + r["mean"] ** 2) / (twin.ENCODER_STEP**2 / 12.0)
    assert fitted.extra["starts"][0]["objective"] == pytest.approx(0.5 * chi2, rel=1e-9)
    # From position alone the friction barely changes the motion (the module docstring): the
    # friction errors are larger than with the pressures logged (measured: 1.7 times).
    for name in ("F_static", "F_coulomb"):
        assert fitted.std[name] > 1.3 * report.std[name], name


def test_limits_budget_and_starts(far_log, thesis):
    limited = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, max_iter=1, starts=3)
    assert [t["start_factor"] for t in limited.extra["starts"]] == [1.0, 0.7, 1.4]
    assert all(t["status"] in LIMIT_STATUSES and t["iterations"] == 1 for t in limited.extra["starts"])
    assert limited.iterations == 3 and not limited.identified
    over = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, budget=0.05)
    assert over.status == OVER_BUDGET and not over.identified and len(over.extra["starts"]) == 1


def test_fit_window_and_its_checks(far_log, thesis):
    short = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, fit_seconds=1.0, max_iter=2)
    assert short.extra["samples_fit"] == 100 and short.extra["samples_validation"] == 200
    assert nonlinear.fit_nonlinear(far_log, thesis, substeps=1, fit_seconds=0.05, max_iter=1).extra["samples_fit"] == 20
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="fit_seconds = .*: must be finite and > 0"):
            nonlinear.fit_nonlinear(far_log, thesis, fit_seconds=bad)
    for bad in (0.95, -0.1):
        with pytest.raises(ValueError, match=f"validation_fraction = {bad!r} leaves"):
            nonlinear.fit_nonlinear(far_log, thesis, validation_fraction=bad)
    whole = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, validation_fraction=0.0, max_iter=1)
    assert whole.fit_percent_validation is None and whole.extra["samples_fit"] == 300


def test_valve_dead_band_added(far_log, thesis):
    fitted = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, valve=True, max_iter=1)
    assert list(fitted.estimates)[:8] == ["Cv", "F_static", "F_coulomb", "beta", "mass", "u_overlap", "u_null", "u_edge"]
    assert fitted.extra["valve_dead_band_fitted"] is True and fitted.bounds["u_null"] == (-0.5, 0.5)


def test_step_function_is_the_twins_sample(far):
    # One 10 ms sample of the twin (one substep, no encoder) from a moving state: the step's
    # residual at (z_old, twin's z_new) is zero with theta = 1 (the parameters as given).
    a = far.actuator
    tw = twin.single(far, substeps=1, quantise=False)
    z0 = np.array([0.5, 0.05, 4.0e5, 3.5e5])
    tw.reset(z0)
    tw.step([6.2])
    z1 = tw.state
    step = nonlinear.step_function(a, substeps=1)
    scale = np.array([1.0, 1.0, 1e5, 1e5])
    r = np.asarray(step(z0 / scale, z1 / scale, [6.2, a.P_supply / 1e5], np.ones(len(nonlinear.FREE))), float).ravel()
    assert np.abs(r).max() < 1e-6
    # theta scaled by the values given: theta = 2 for the mass is twice the mass.
    heavier = np.asarray(step(z0 / scale, z1 / scale, [6.2, a.P_supply / 1e5], [1, 1, 1, 1, 2.0]), float).ravel()
    assert np.abs(heavier).max() > 1e-4
    # By default a step is 2 ms (five per sample, the module docstring): five steps from z0
    # reach the twin's sample at five substeps.
    tw5 = twin.single(far, substeps=5, quantise=False)
    tw5.reset(z0)
    tw5.step([6.2])
    five = fitting.simulate_steps(
        nonlinear.step_function(a), z0 / scale, np.tile([[6.2], [a.P_supply / 1e5]], 5), np.ones(len(nonlinear.FREE)),
    )
    np.testing.assert_allclose(five[:, -1] * scale, tw5.state, rtol=1e-9, atol=1e-9)
    # The friction law given is the one stepped: zero on the smooth-friction twin's sample.
    smooth = twin.single(far, substeps=1, quantise=False, friction="smooth", compiled=False)
    smooth.reset(z0)
    smooth.step([6.2])
    step_smooth = nonlinear.step_function(a, substeps=1, friction="smooth")
    r = np.asarray(step_smooth(z0 / scale, smooth.state / scale, [6.2, a.P_supply / 1e5], np.ones(len(nonlinear.FREE))), float)
    assert np.abs(r).max() < 1e-6 < np.abs(np.asarray(step(z0 / scale, smooth.state / scale, [6.2, a.P_supply / 1e5], np.ones(5)))).max()
    # theta is in units of the scale given: scale 2x the values, theta 1/2.
    halves = nonlinear.step_function(a, substeps=1, scale=[2 * getattr(a, n) for n in nonlinear.FREE])
    r = np.asarray(halves(z0 / scale, z1 / scale, [6.2, a.P_supply / 1e5], np.full(len(nonlinear.FREE), 0.5)), float)
    assert np.abs(r).max() < 1e-6
    fitted_supply = nonlinear.step_function(a, substeps=1, fit_supply=True)
    r = np.asarray(fitted_supply(z0 / scale, z1 / scale, [6.2, 0.0], np.ones(6)), float).ravel()
    assert np.abs(r).max() < 1e-6


def test_defaults_are_the_documented_ones(far_log, thesis):
    # One iteration at the defaults: five substeps per sample (the module docstring), the
    # clamp rounded over ROUNDING (0.5 N), the stick-slip law, one start.
    fitted = nonlinear.fit_nonlinear(far_log, thesis, max_iter=1)
    assert fitted.extra["substeps"] == 5 and fitted.extra["friction"] == "stick-slip"
    assert fitted.extra["rounding_N"] == nonlinear.ROUNDING == 0.5
    assert len(fitted.extra["starts"]) == 1 and fitted.iterations == 1
    assert fitted.extra["budget_s"] == 120.0
    # This one iterate has F_coulomb above F_static: no valid parameter set, and a reason it is
    # not identified naming the estimates (a fit that returns no parameter set is not a result).
    e = fitted.estimates
    assert e["F_coulomb"] > e["F_static"] and fitted.params is None
    assert (
        f"the estimates (F_coulomb {e['F_coulomb']:.3g} N, F_static {e['F_static']:.3g} N, mass {e['mass']:.3g} kg) "
        "do not form a valid parameter set: no parameter set returned"
    ) in fitted.reasons and not fitted.identified
    # The same iterate as with the documented values given (the pressure weight 2 kPa).
    given = nonlinear.fit_nonlinear(
        far_log, thesis, max_iter=1, substeps=5, pressure_sigma=2000.0, budget=120.0, starts=1, rounding=0.5,
    )
    assert given.estimates == fitted.estimates and given.std == fitted.std


def test_rounding_budget_substeps_and_starts_checked(far_log, thesis):
    rounded = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, rounding=2.0, max_iter=1)
    assert rounded.extra["rounding_N"] == 2.0
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="rounding = .* N: must be finite and > 0"):
            nonlinear.fit_nonlinear(far_log, thesis, rounding=bad)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="budget = .* s: must be > 0"):
            nonlinear.fit_nonlinear(far_log, thesis, budget=bad)
    for bad in ({"substeps": 0}, {"substeps": 1.5}, {"starts": 0}, {"starts": 2.5}):
        with pytest.raises(ValueError, match="each must be a whole number >= 1"):
            nonlinear.fit_nonlinear(far_log, thesis, **bad)
    # Three start factors (1.0, 0.7, 1.4): a fourth start would repeat the first (IPOPT is
    # deterministic), so more than 3 is refused (3 runs in test_limits_budget_and_starts).
    for bad in (4, 10):
        with pytest.raises(ValueError, match=rf"starts = {bad}: at most 3 \(start factors 1.0, 0.7, 1.4"):
            nonlinear.fit_nonlinear(far_log, thesis, starts=bad)
    # A budget spent before the solver starts: the first start still runs and stops at once.
    spent = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, budget=1e-9, starts=3)
    assert spent.status == OVER_BUDGET and spent.iterations == 0 and not spent.identified
    assert len(spent.extra["starts"]) == 1 and 0 < spent.solve_time < 60.0


def test_fit_window_limits(far_log, thesis):
    # The split may leave exactly 20 samples to fit (300 * (1 - 14/15) = 20), not 19.
    least = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, validation_fraction=14 / 15, max_iter=1)
    assert least.extra["samples_fit"] == 20 and least.extra["samples_validation"] == 280
    with pytest.raises(ValueError, match="leaves 19 of 300 samples"):
        nonlinear.fit_nonlinear(far_log, thesis, substeps=1, validation_fraction=1 - 19 / 300)
    # fit_seconds past the split: the window stops at the validation tail (200 of 300).
    capped = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, fit_seconds=10.0, max_iter=1)
    assert capped.extra["samples_fit"] == 200 and capped.extra["samples_validation"] == 100
    # Validation needs two held-out samples (a fit figure of one sample is 0/0).
    one = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, validation_fraction=1 / 300, max_iter=1)
    assert one.extra["samples_validation"] == 1 and one.fit_percent_validation is None
    two = nonlinear.fit_nonlinear(far_log, thesis, substeps=1, validation_fraction=2 / 300, max_iter=1)
    assert two.extra["samples_validation"] == 2 and np.isfinite(two.fit_percent_validation)


def test_reading_held_at_the_priors_end_stop_is_not_a_stuck_encoder(far_log, thesis):
    # The last half of the log holds its reading with the valve 3 V open: at the end stop of a
    # cylinder whose stroke ends there (the prior's), that is the stop, not a stuck encoder.
    x = far_log.x.copy()
    x[150:] = x[150]
    u = far_log.u_valve.copy()
    u[150:] = 8.0
    held = dataclasses.replace(far_log, x=x, u_valve=u)
    short = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, stroke=float(x[150, 0]) + 0.005))
    at_stop = nonlinear.fit_nonlinear(held, short, substeps=1, max_iter=1)
    assert not any("encoder stuck" in w for w in at_stop.warnings)
    mid_stroke = nonlinear.fit_nonlinear(held, thesis, substeps=1, max_iter=1)
    # samples 151-299 repeat sample 150: 149 unchanged readings of 10 ms
    assert any("encoder stuck: the reading did not change for 1.49 s" in w for w in mid_stroke.warnings)


def test_supply_given_is_the_one_modelled(far, thesis):
    # A log without its supply column and the twin's 6 bar given (the prior's is 7 bar): the
    # fit recovers the twin as with the supply logged. (Modelled at the prior's 7 bar instead,
    # IPOPT runs to its 300 iterations and C_v is 7.5 standard errors off.)
    log = _log(far, supply=False)
    a = far.actuator
    right = nonlinear.fit_nonlinear(log, thesis, substeps=1, supply=6e5, budget=60.0)
    assert right.extra["supply"] == "given" and right.identified
    for name, truth in (("Cv", a.Cv), ("F_coulomb", a.F_coulomb), ("mass", a.mass)):
        assert abs(right.estimates[name] - truth) < 4 * right.std[name], name


def test_correlated_residuals_warned_with_the_fits_errors(far_log, thesis):
    # A 2 mm, 0.5 Hz wave added to the reading, which no actuator parameter explains: the
    # residuals are correlated and the warning scales each reported error by the AR(1) factor.
    t = far_log.t
    wavy = dataclasses.replace(far_log, x=far_log.x + 2e-3 * np.sin(np.pi * t)[:, None])
    fitted = nonlinear.fit_nonlinear(wavy, thesis, substeps=1, max_iter=5)
    rho = fitted.residuals["lag1"]
    factor = np.sqrt((1 + rho) / (1 - rho))
    assert factor > nonlinear.CORRELATED
    (warning,) = [w for w in fitted.warnings if "residuals are correlated" in w]
    scaled = ", ".join(f"{n} {fitted.estimates[n]:.4g} +- {factor * fitted.std[n]:.2g}" for n in nonlinear.FREE)
    assert warning.endswith("scaled: " + scaled)


def _scripted(monkeypatch, script, solution=None):
    """Replace the solver: call k reports ``script[k]`` (status, objective 1/2 chi^2; inf: no
    residuals) on one real IPOPT iteration, or on ``solution`` without solving (instant).
    Returns the calls' (start theta, bounds, keyword arguments) and the solutions returned."""
    calls, solutions = [], []
    real = fitting.shooting_fit

    def fake(*args, **kwargs):
        status, objective = script[len(calls)]
        calls.append((np.array(args[5]), args[6], kwargs))
        sol = solution if solution is not None else real(*args, **{**kwargs, "max_iter": 1})
        residual = np.array([]) if objective == np.inf else np.array([np.sqrt(2 * objective)])
        solutions.append(dataclasses.replace(sol, status=status, residual=residual))
        return solutions[-1]

    monkeypatch.setattr(nonlinear, "shooting_fit", fake)
    return calls, solutions


def test_a_converged_start_is_kept_over_a_better_unconverged_one(far_log, far, monkeypatch):
    calls, _ = _scripted(monkeypatch, [("Maximum_Iterations_Exceeded", 1.0), ("Solve_Succeeded", 5.0)])
    fitted = nonlinear.fit_nonlinear(far_log, far, substeps=1, starts=3, max_iter=7, budget=60.0)
    assert fitted.status == "Solve_Succeeded" and fitted.problems == []
    assert [(t["start_factor"], t["status"], t["iterations"]) for t in fitted.extra["starts"]] == [
        (1.0, "Maximum_Iterations_Exceeded", 1), (0.7, "Solve_Succeeded", 1)]
    assert [t["objective"] for t in fitted.extra["starts"]] == pytest.approx([1.0, 5.0], rel=1e-12)
    assert fitted.iterations == 2
    assert [c[2]["max_iter"] for c in calls] == [7, 7]
    assert 0 < calls[1][2]["budget"] < calls[0][2]["budget"] <= 60.0


def test_among_unconverged_starts_the_first_best_objective_is_kept(far_log, thesis, monkeypatch):
    # Three limit stops, objectives 3, 1, 1: the second is kept (the third only ties it).
    # The prior's C_v (0.9e-5 m/V) and F_static (600 N) sit past their bounds (1e-5 m/V,
    # 500 N), so the start vectors show the clipping: theta is scaled by the prior.
    prior = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, Cv=0.9e-5, F_static=600.0))
    script = [("Maximum_Iterations_Exceeded", 3.0), ("Maximum_CpuTime_Exceeded", 1.0), ("Maximum_WallTime_Exceeded", 1.0)]
    calls, solutions = _scripted(monkeypatch, script)
    fitted = nonlinear.fit_nonlinear(far_log, prior, substeps=1, starts=3, budget=60.0)
    assert fitted.status == "Maximum_CpuTime_Exceeded" and not fitted.identified
    assert fitted.estimates["Cv"] == pytest.approx(solutions[1].theta[0] * 0.9e-5, rel=1e-12)
    lo_cv, hi_fs = nonlinear.BOUNDS["Cv"][0] / 0.9e-5, nonlinear.BOUNDS["F_static"][1] / 600.0
    expected = [[lo_cv, hi_fs, 1.0, 1.0, 1.0], [lo_cv, 0.7 * hi_fs, 0.7, 1.0, 1.0], [1.4 * lo_cv, hi_fs, 1.4, 1.0, 1.0]]
    np.testing.assert_allclose([c[0] for c in calls], expected, rtol=1e-12)
    a = prior.actuator
    scale = np.array([0.9e-5, 600.0, a.F_coulomb, a.beta, a.mass])
    lower, upper = calls[0][1]
    np.testing.assert_allclose(lower, [nonlinear.BOUNDS[n][0] for n in nonlinear.FREE] / scale, rtol=1e-12)
    np.testing.assert_allclose(upper, [nonlinear.BOUNDS[n][1] for n in nonlinear.FREE] / scale, rtol=1e-12)


def test_a_start_out_of_budget_or_failed(far_log, far, monkeypatch):
    # A failed solve without residuals (objective inf), then one out of budget (objective 2):
    # the budget stops the multi-start, and the better of the two, the budget's, is reported.
    _scripted(monkeypatch, [("Restoration_Failed", np.inf), (OVER_BUDGET, 2.0)])
    fitted = nonlinear.fit_nonlinear(far_log, far, substeps=1, starts=3, budget=60.0)
    assert [t["objective"] for t in fitted.extra["starts"]] == [np.inf, pytest.approx(2.0, rel=1e-12)]
    assert fitted.status == OVER_BUDGET and not fitted.identified and fitted.problems == []
    # A failed solve reported: its status and iterations are the reason not to trust it.
    _scripted(monkeypatch, [("Restoration_Failed", 1.0)])
    failed = nonlinear.fit_nonlinear(far_log, far, substeps=1, budget=60.0)
    assert failed.problems == ["the solver failed (Restoration_Failed) after 1 iterations"] and not failed.identified


def test_the_next_start_runs_while_budget_is_left(far_log, far, monkeypatch):
    # Solver calls that take no time: with nearly 0.9 s of budget left after a failed start,
    # the next start runs (the multi-start stops only once the budget is spent).
    _, solutions = _scripted(monkeypatch, [("Maximum_Iterations_Exceeded", 1.0)])
    nonlinear.fit_nonlinear(far_log, far, substeps=1, budget=60.0)
    _scripted(monkeypatch, [("Maximum_Iterations_Exceeded", 2.0), ("Maximum_Iterations_Exceeded", 1.0)], solutions[0])
    fitted = nonlinear.fit_nonlinear(far_log, far, substeps=1, starts=2, budget=0.9)
    assert len(fitted.extra["starts"]) == 2
    # 1 us of budget: spent by the first start, so the second does not run; the first is reported.
    _scripted(monkeypatch, [("Maximum_Iterations_Exceeded", 2.0)], solutions[0])
    spent = nonlinear.fit_nonlinear(far_log, far, substeps=1, starts=2, budget=1e-6)
    assert len(spent.extra["starts"]) == 1 and spent.status == "Maximum_Iterations_Exceeded"


def _stop_log(far, x0, level, seconds=2.0):
    """A twin log (one substep, as :func:`_log`) with the valve held at ``level`` V from ``x0``
    and no guard (neither "stop" nor "mirror"): the piston runs into an end stop and its
    exhausting chamber empties to the atmosphere (measured: 1.01 bar), states the random
    designs never reach."""
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=3, substeps=1), 1000.0, seed=4)
    return experiments.run(experiments.Experiment("held", np.full(int(round(seconds / 0.01)), level), x0, guard="none"), plant)


@pytest.mark.parametrize("x0, level, end", [(1.0, 5.9, 1.2), (0.2, 4.0, 0.0)], ids=["extend", "retract"])
def test_a_log_into_an_end_stop_with_a_chamber_at_atmosphere(far, x0, level, end):
    # The state bounds must leave room for the piston at its end stop (0 and the 1.2 m
    # stroke) and a chamber at the atmosphere: the fitted position follows the reading to a
    # few encoder steps there, and C_v, beta and the mass are recovered within their errors.
    log = _stop_log(far, x0, level)
    a = far.actuator
    assert abs(log.x[-1, 0] - end) < 2e-3 and min(log.p_A.min(), log.p_B.min()) < 1.1e5  # the log reaches both
    fitted = nonlinear.fit_nonlinear(log, far, substeps=1, budget=60.0, validation_fraction=0.0)
    # Converged; not 'identified': one stroke at one opening does not pin the friction forces.
    assert fitted.status in fitting.CONVERGED
    assert fitted.residuals["max_abs"] < 3 * twin.ENCODER_STEP
    for name in ("Cv", "beta", "mass"):
        assert abs(fitted.estimates[name] - getattr(a, name)) < 4 * fitted.std[name], name


def test_supply_fitted_from_a_prior_far_below_it(far):
    # No supply column, and a prior of 3 bar for the twin's 6 bar: the chambers (logged, up
    # to 5.9 bar) lie above 1.5 x the prior's supply, so the pressure bound must not follow
    # the prior; the fit finds the twin's supply within its errors.
    log = _log(far, supply=False)
    prior = dataclasses.replace(far, actuator=dataclasses.replace(far.actuator, P_supply=3e5))
    fitted = nonlinear.fit_nonlinear(log, prior, substeps=1, budget=60.0)
    e, s = fitted.estimates, fitted.std
    assert fitted.identified and e["P_supply"] > 1.5 * 3e5
    assert abs(e["P_supply"] - 6e5) < 4 * s["P_supply"] and s["P_supply"] < 2000.0


class _Handed(Exception):
    """Raised by the stand-in solver of :func:`_problem` with the problem it was handed."""


def _problem(monkeypatch, log, prior, **options):
    """The arguments (by name) of fit_nonlinear's first ``shooting_fit`` call on ``log``, one
    substep per sample; nothing is solved (the stand-in raises before IPOPT runs)."""
    signature = inspect.signature(fitting.shooting_fit)

    def handed(*args, **kwargs):
        raise _Handed(signature.bind(*args, **kwargs).arguments)

    monkeypatch.setattr(nonlinear, "shooting_fit", handed)
    with pytest.raises(_Handed) as caught:
        nonlinear.fit_nonlinear(log, prior, substeps=1, **options)
    return caught.value.args[0]


def test_the_solver_is_given_the_log_in_bar(far_log, far, monkeypatch):
    # The step's pressures are in bar (step_function; 1 bar = 1e5 Pa exactly): the solver's
    # chamber measurements, their weights and the supply input are the log's pascals / 1e5 to
    # the floats' precision. (A unit off by 1e-5, 6 Pa of 6 bar, moves the estimates of a
    # noisy log by under 0.01 of their errors, so only the problem handed over shows it.)
    got = _problem(monkeypatch, far_log, far, pressure_sigma=1500.0)
    n = 200  # samples fitted (2/3 of the 3 s log)
    assert got["outputs"] == [0, 2, 3]
    np.testing.assert_array_equal(got["y"][0], far_log.x[:n, 0])
    np.testing.assert_allclose(got["y"][1:] * 1e5, [far_log.p_A[:n, 0], far_log.p_B[:n, 0]], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got["sigma"] * [1.0, 1e5, 1e5], [twin.ENCODER_STEP / np.sqrt(12.0), 1500.0, 1500.0], rtol=1e-12)
    # the inputs of the n - 1 steps: the valve voltage and the logged supply
    np.testing.assert_array_equal(got["u"][0], far_log.u_valve[: n - 1, 0])
    np.testing.assert_allclose(got["u"][1] * 1e5, far_log.p_supply[: n - 1], rtol=1e-12, atol=0)
    given = _problem(monkeypatch, far_log, far, supply=6.1e5)
    np.testing.assert_allclose(given["u"][1] * 1e5, 6.1e5, rtol=1e-12)


def _quadratic_slopes(t, y, window):
    """The slope at each sample of the least-squares quadratic (numpy.polyfit) over the
    ``window`` samples centred on it, or over the first or last ``window`` near the ends."""
    v = np.empty(len(y))
    for k in range(len(y)):
        lo = min(max(k - window // 2, 0), len(y) - window)
        v[k] = np.polyfit(t[lo : lo + window] - t[k], y[lo : lo + window], 2)[1]
    return v


@pytest.mark.parametrize("samples, window", [(200, 21), (21, 21), (20, 19)])
def test_the_start_is_read_off_the_log(far_log, far, monkeypatch, samples, window):
    # The states IPOPT starts from: the reading, its velocity as the slope of the local
    # least-squares quadratic over 21 samples (0.2 s; over the longest odd number of samples
    # a shorter window has), and the logged chamber pressures.
    got = _problem(monkeypatch, far_log, far, fit_seconds=samples / 100.0)
    z = got["z_guess"]
    assert z.shape == (4, samples)
    np.testing.assert_array_equal(z[0], far_log.x[:samples, 0])
    v = _quadratic_slopes(far_log.t[:samples], far_log.x[:samples, 0], window)
    np.testing.assert_allclose(z[1], v, rtol=0, atol=1e-10 * np.abs(v).max())
    np.testing.assert_allclose(z[2:] * 1e5, [far_log.p_A[:samples, 0], far_log.p_B[:samples, 0]], rtol=1e-12, atol=0)


def test_a_position_only_start_balances_the_piston_at_the_logged_supply(far, monkeypatch):
    # No chamber pressures logged: the start holds the piston still without friction at the
    # log's mean supply (6 bar), not the prior's 7 bar: chamber B at the mean of atmosphere
    # and supply, chamber A balancing the load (models.actuator.equilibrium_pressures).
    log = _log(far, pressures=False)
    prior = dataclasses.replace(far, actuator=dataclasses.replace(far.actuator, P_supply=7e5))
    z = _problem(monkeypatch, log, prior)["z_guess"]
    a = dataclasses.replace(prior.actuator, F_round=nonlinear.ROUNDING, P_supply=float(np.mean(log.p_supply)))
    assert np.mean(log.p_supply) == pytest.approx(6e5, rel=0.01)
    pA, pB = equilibrium_pressures(a)
    assert pB == pytest.approx(0.5 * (a.P_atm + np.mean(log.p_supply)), rel=1e-12)
    np.testing.assert_allclose(z[2:] * 1e5, np.array([[pA], [pB]]) * np.ones(z.shape[1]), rtol=1e-12)


def test_a_prior_value_near_zero_is_scaled_by_its_floor(far_log, far, monkeypatch):
    # beta = 0, F_coulomb = 0.4 N and the valve's null offset 0 in the prior: their decision
    # variables are in units of SCALE_FLOOR (10 N s/m, 1 N, 0.1 V), so their bounds are the
    # BOUNDS over those units. (Scaled by 1e-12 instead, the zero-beta fit of
    # test_a_zero_prior_value_moves_from_its_floor_scale reaches the same optimum in 53
    # iterations instead of 21: measured at d3c2bcb, with the Gauss-Newton Hessian alone.)
    a = dataclasses.replace(far.actuator, beta=0.0, F_coulomb=0.4, u_null=0.0)
    got = _problem(monkeypatch, far_log, dataclasses.replace(far, actuator=a), valve=True)
    names = nonlinear.FREE + nonlinear.VALVE
    i = {n: names.index(n) for n in ("beta", "F_coulomb", "u_null")}
    lower, upper = got["theta_bounds"]
    for name, floor in (("beta", 10.0), ("F_coulomb", 1.0), ("u_null", 0.1)):
        assert nonlinear.SCALE_FLOOR[name] == floor
        assert (lower[i[name]] * floor, upper[i[name]] * floor) == pytest.approx(nonlinear.BOUNDS[name], rel=1e-12), name
        assert got["theta0"][i[name]] * floor == pytest.approx(getattr(a, name), abs=1e-12), name


def test_the_iteration_limit_by_default(far_log, far, monkeypatch):
    # IPOPT's limit is the signature's 300 iterations unless given (the fits here converge
    # in 16 to 28 from the thesis and twin priors, so no fit of this file reaches it).
    assert _problem(monkeypatch, far_log, far)["max_iter"] == 300
    assert _problem(monkeypatch, far_log, far, max_iter=4)["max_iter"] == 4
