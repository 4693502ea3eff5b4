"""The linear fit (5.22)-(5.23) on logs of the linear model itself, integrated apart from msplab.

:func:`linear_log` plays a random control input (fig. 5.11, through the friction function) into
x''' + 2 zeta w_n x'' + w_n^2 x' = K_v w_n^2 u, with u the exact (unsmoothed) dead zone of
fig. 5.10, discretised exactly for the zero-order hold (scipy.signal.cont2discrete), and reads
it through the encoder (15 pi / 128 mm). The fit must return the constructor's K_v, w_n, zeta,
V_hi and V_low within a few of its own standard errors.
"""

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.signal import cont2discrete

from msplab.identification import experiments, linearfit
from msplab.identification.fitting import CONVERGED, LIMIT_STATUSES
from msplab.identification.logs import Log
from msplab.models.linear import linear_model
from msplab.twin import ENCODER_STEP

TRUTH = {"Kv": 0.6, "wn": 25.0, "zeta": 0.5, "V_hi": 0.6, "V_low": 0.7}


def _discrete(Kv, wn, zeta):
    A = np.array([[0, 1, 0], [0, 0, 1], [0, -wn**2, -2 * zeta * wn]])
    B = np.array([[0], [0], [Kv * wn**2]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(3), np.zeros((3, 1))), 0.01, "zoh")
    return Ad, Bd[:, 0]


def _dead_zone(uv, V_hi, V_low, eps=0.0):
    """Fig. 5.10's dead zone, exact (eps = 0) or each corner rounded as 0.5 (z + sqrt(z^2 + eps^2))."""
    def ramp(z):
        return 0.5 * (z + np.sqrt(z**2 + eps**2))
    return ramp(uv - 5 - V_hi) - ramp(5 - V_low - uv)


def _simulate(uv, x0, Kv, wn, zeta, V_hi, V_low, eps=0.0):
    """States (N, 3) of x, x', x'' at the N samples of valve voltages uv (N,), from (x0[3])."""
    Ad, Bd = _discrete(Kv, wn, zeta)
    z, zs = np.asarray(x0, float), []
    for uk in _dead_zone(uv, V_hi, V_low, eps):
        zs.append(z)
        z = Ad @ z + Bd * uk
    return np.array(zs)


def plant_states(seconds=6.0, seed=1, x0=0.6, **truth):
    """The random valve input (N,) and the plant's exact states (N, 3) behind :func:`linear_log`."""
    p = {**TRUTH, **truth}
    uv = experiments.random_control(seconds, p["V_hi"], p["V_low"], amplitude=1.0, hold=(0.2, 0.6), seed=seed).u_valve
    return uv, _simulate(uv, [x0, 0.0, 0.0], **p)


def linear_log(seconds=6.0, seed=1, x0=0.6, quantise=True, **truth):
    uv, z = plant_states(seconds, seed, x0, **truth)
    x = np.round(z[:, 0] / ENCODER_STEP) * ENCODER_STEP if quantise else z[:, 0]
    return Log(t=np.arange(len(uv)) * 0.01, u_valve=uv[:, None], x=x[:, None], source="linear")


@pytest.fixture
def fitted(thesis):
    # Function-scoped on purpose: mutation testing maps a test to the code it runs, and a
    # cached fit would be credited to the first test only (0.6 s per test).
    return thesis, linearfit.fit_linear(linear_log(), thesis)


def test_recovers_the_model_within_its_errors(fitted):
    prior, report = fitted
    e, s = report.estimates, report.std
    assert report.method == "linear" and list(e) == ["Kv", "wn", "zeta", "V_hi", "V_low", "beta"]
    for name, truth in TRUTH.items():
        assert abs(e[name] - truth) < 4 * s[name], name
        assert 0 < s[name] < 0.005 * truth, name
    assert report.status == "Solve_Succeeded" and report.identified and report.warnings == []
    # 600 samples: the first 400 fitted, the last 200 simulated from the fitted state.
    extra = dict(report.extra)
    # the fitted run's end against the data at the split: within an encoder step on the exact model
    assert abs(extra.pop("drift_at_split_m")) < ENCODER_STEP
    # the validation's start: the reading at the split (sample 399), the fitted run's v and a
    # there, in m/s and m/s^2: the plant's at sample 399 within a tenth of their change over the
    # sample before (the state 10 ms older is a whole change away)
    x_split, v_split, a_split = extra.pop("state_at_split")
    _, z = plant_states()
    assert x_split == linear_log().x[399, 0]
    assert abs(v_split - z[399, 1]) < 0.1 * abs(z[399, 1] - z[398, 1])
    assert abs(a_split - z[399, 2]) < 0.1 * abs(z[399, 2] - z[398, 2])
    extra.pop("cov_wn_zeta"), extra.pop("stage1")
    assert extra == {"samples_fit": 400, "samples_validation": 200}
    assert report.fit_percent > 99.5 and report.fit_percent_validation > 99.5
    # Residuals of whole encoder counts: about one count / sqrt 12.
    assert report.residuals["std"] == pytest.approx(ENCODER_STEP / np.sqrt(12), rel=0.3)
    assert report.bounds == {"Kv": (0.02, 5.0), "wn": (5.0, 200.0), "zeta": (0.02, 10.0), "V_hi": (0.0, 3.0), "V_low": (0.0, 3.0)}
    assert report.iterations > 0 and report.solve_time > 0


def test_beta_and_the_parameter_set(fitted):
    prior, report = fitted
    e, s = report.estimates, report.std
    M = prior.linear.mass
    # (5.22): beta = 2 zeta w_n M, its error by the delta method from the errors and covariance
    # of w_n and zeta (a correlation within [-1, 1])
    assert e["beta"] == pytest.approx(2 * e["zeta"] * e["wn"] * M, rel=1e-12)
    assert abs(report.extra["cov_wn_zeta"]) <= s["wn"] * s["zeta"]
    assert_delta_beta(report, M)
    lin = report.params.linear
    assert (lin.Kv, lin.V_hi, lin.V_low, lin.beta) == (e["Kv"], e["V_hi"], e["V_low"], e["beta"])
    assert (report.params.control.V_hi, report.params.control.V_low) == (e["V_hi"], e["V_low"])
    # V_T = 4 kappa P_s A^2 / (M w_n^2), so that the model gives back the fitted w_n and zeta.
    assert lin.volume_total == pytest.approx(4 * lin.kappa * lin.P_supply * lin.area**2 / (M * e["wn"] ** 2), rel=1e-12)
    model = linear_model(lin)
    assert model.wn == pytest.approx(e["wn"], rel=1e-9)
    assert report.params.name == "linear fit of linear" and report.params.actuator == prior.actuator


def assert_delta_beta(report, M):
    """beta = 2 M zeta w_n: var = (2 M)^2 (zeta^2 var w_n + w_n^2 var zeta + 2 w_n zeta cov), to
    the rounding of its terms (they nearly cancel when w_n and zeta are strongly correlated)."""
    e, s, c = report.estimates, report.std, report.extra["cov_wn_zeta"]
    terms = (2 * M) ** 2 * np.array([e["zeta"] ** 2 * s["wn"] ** 2, e["wn"] ** 2 * s["zeta"] ** 2, 2 * e["wn"] * e["zeta"] * c])
    assert abs(report.std["beta"] ** 2 - terms.sum()) <= 1e-12 * np.abs(terms).sum()


def test_beta_error_ignores_a_parameter_the_log_leaves_open(thesis):
    # A piston that does not move with the valve held at 10 V: the log never reaches the
    # retract offset, so V_low's variance is infinite; beta's error is still the delta method
    # of w_n and zeta (not 0 x inf = NaN).
    log = Log(t=np.arange(300) * 0.01, u_valve=np.full((300, 1), 10.0), x=np.full((300, 1), 0.6), source="blocked")
    report = linearfit.fit_linear(log, thesis, max_iter=20)
    assert report.std["V_low"] == np.inf and np.isfinite(report.std["wn"]) and np.isfinite(report.std["zeta"])
    assert_delta_beta(report, thesis.linear.mass)


def test_stage_one_holds_wn_and_zeta_at_the_prior(fitted):
    # Stage 1 is the least-squares fit of K_v, V_hi, V_low (and the start state) with w_n and
    # zeta held at the prior's (22.6 rad/s, 0.387: not the log's): scipy's least_squares on the
    # plant of this file with the fit's 10 mV corners gives it within 0.001 of its own standard
    # error (the difference is RK4's against the exact discretisation).
    prior, report = fitted
    stage1 = report.extra["stage1"]
    model = linear_model(prior.linear)
    assert (stage1["estimates"]["wn"], stage1["estimates"]["zeta"]) == (model.wn, model.zeta)
    log = linear_log()
    y, uv = log.x[:400, 0], log.u_valve[:400, 0]
    sigma = ENCODER_STEP / np.sqrt(12)

    def residual(q):
        Kv, V_hi, V_low, *z0 = q
        return (_simulate(uv, z0, Kv, model.wn, model.zeta, V_hi, V_low, eps=linearfit.EPS_DEAD)[:, 0] - y) / sigma

    lin = prior.linear
    ls = least_squares(residual, [lin.Kv, lin.V_hi, lin.V_low, y[0], 0.0, 0.0], x_scale=[0.1, 0.1, 0.1, 1e-3, 1e-2, 1e-1],
                       xtol=1e-12, ftol=1e-12, gtol=1e-12)
    cov = ls.fun @ ls.fun / (len(y) - 6) * np.linalg.inv(ls.jac.T @ ls.jac)
    for i, name in enumerate(("Kv", "V_hi", "V_low")):
        assert abs(stage1["estimates"][name] - ls.x[i]) < 1e-3 * np.sqrt(cov[i, i]), name
    # the report's iterations and solve time are both stages'
    assert stage1["status"] == "Solve_Succeeded" and 0 < stage1["iterations"] < report.iterations
    assert 0 < stage1["solve_time"] < report.solve_time


def test_a_failed_solver_is_a_problem_with_its_iterations(thesis):
    # 1 MV on the valve: the steady speed K_v u is above the 5 m/s state bound for any K_v >= 0.02,
    # so no trajectory within the bounds follows the log and IPOPT reports it infeasible.
    log = Log(t=np.arange(300) * 0.01, u_valve=np.full((300, 1), 1e6), x=np.full((300, 1), 0.6), source="1 MV")
    report = linearfit.fit_linear(log, thesis)
    assert report.status not in CONVERGED + LIMIT_STATUSES and not report.identified
    assert report.iterations > report.extra["stage1"]["iterations"] > 0
    assert report.problems == [f"the solver failed ({report.status}) after {report.iterations} iterations"]


def test_the_default_limit_is_100_iterations_a_stage(thesis):
    # 10 kV: infeasible as 1 MV, but IPOPT does not see it within stage 2's default limit
    # (fit_linear's max_iter = 100), so stage 2 stops there after stage 1's own iterations.
    log = Log(t=np.arange(200) * 0.01, u_valve=np.full((200, 1), 1e4), x=np.full((200, 1), 0.6), source="10 kV")
    report = linearfit.fit_linear(log, thesis)
    assert report.status == "Maximum_Iterations_Exceeded" and not report.identified
    assert report.iterations - report.extra["stage1"]["iterations"] == 100


def test_a_reading_held_at_the_strokes_end_is_not_a_stuck_encoder(thesis):
    # The valve 1.5 V open for 3 s; the piston reaches 0.9 m after 1 s and stays. With a 0.9 m
    # stroke that is the end stop; with the prior's 1.2 m it is a reading stuck mid-stroke.
    t = np.arange(300) * 0.01
    x = np.round(np.minimum(0.5 + 0.4 * t, 0.9) / ENCODER_STEP) * ENCODER_STEP
    log = Log(t=t, u_valve=np.full((300, 1), 6.5), x=x[:, None], source="end stop")
    stuck = [w for w in linearfit.fit_linear(log, thesis, max_iter=1).warnings if w.startswith("encoder stuck")]
    assert len(stuck) == 1 and "for 1.99 s" in stuck[0]  # 199 readings equal to the one at 1.00 s
    assert not any(w.startswith("encoder stuck") for w in linearfit.fit_linear(log, thesis, max_iter=1, stroke=0.9).warnings)


def test_errors_describe_the_scatter_over_logs(thesis):
    # Four logs of other random inputs: the estimates scatter like the reported errors (the
    # sample spread of 4 draws lies within a factor 4 of the mean error with high probability).
    reports = [linearfit.fit_linear(linear_log(seed=seed), thesis) for seed in (2, 3, 4, 5)]
    for name in TRUTH:
        values = np.array([r.estimates[name] for r in reports])
        errors = np.mean([r.std[name] for r in reports])
        assert errors / 4 < np.std(values, ddof=1) < 4 * errors, name


def test_validation_fraction(thesis):
    log = linear_log(seconds=3.0)
    report = linearfit.fit_linear(log, thesis, validation_fraction=0.0)
    extra = report.extra
    assert abs(extra["drift_at_split_m"]) < ENCODER_STEP
    assert report.fit_percent_validation is None and (extra["samples_fit"], extra["samples_validation"]) == (300, 0)
    for bad in (0.95, -0.1):
        with pytest.raises(ValueError, match=f"validation_fraction = {bad!r} leaves"):
            linearfit.fit_linear(log, thesis, validation_fraction=bad)
    # 20 samples are enough to be asked for (the short fit may not be trusted).
    assert linearfit.fit_linear(log, thesis, validation_fraction=1 - 20 / 300, max_iter=3).extra["samples_fit"] == 20


def test_short_log_and_iteration_limit(thesis):
    report = linearfit.fit_linear(linear_log(seconds=2.5), thesis, max_iter=2)
    assert "log is 2.50 s long: shorter than the 3 s this fit needs" in report.warnings
    assert report.status in LIMIT_STATUSES and not report.identified
    # Both stages ran to the limit: their iterations add up.
    assert report.iterations == 4
    assert any("stopped at a limit" in r for r in report.reasons)


def test_control_input_is_the_dead_zone():
    # 10 mV smoothing: exact to eps^2 / (4 |z|) away from the corners.
    for uv, expected in ((6.0, 0.4), (7.5, 1.9), (3.8, -0.5), (5.3, 0.0), (4.5, 0.0)):
        assert float(linearfit.control_input(uv, 0.6, 0.7)) == pytest.approx(expected, abs=3e-4)
    # eps / 2 at the corner, less the far corner's eps^2 / (4 x 1.3 V).
    assert float(linearfit.control_input(5.6, 0.6, 0.7)) == pytest.approx(0.005 - 1e-4 / 5.2, abs=1e-7)
    # With eps = 0.2 V: 0.5 (z + sqrt(z^2 + eps^2)) at z = 0.4, less the same at z = -1.7.
    expected = 0.5 * (0.4 + np.sqrt(0.2)) - 0.5 * (-1.7 + np.sqrt(2.93))
    assert float(linearfit.control_input(6.0, 0.6, 0.7, eps=0.2)) == pytest.approx(expected, rel=1e-12)


def test_step_function_is_the_exact_discretisation():
    # RK4 with 4 substeps against the zero-order-hold exact step (w_n h = 0.0625): within 1e-4
    # in the scaled states (m, m/s, 10 m/s^2); 0.1 V more input moves the acceleration by ~0.04.
    Ad, Bd = _discrete(0.6, 25.0, 0.5)
    step = linearfit.step_function()
    scale = np.array([1.0, 1.0, 10.0])
    z = np.array([0.6, 0.05, 0.3])
    exact = Ad @ z + Bd * 0.4  # u_valve 6.0 V is u = 0.4 V past V_hi = 0.6 V
    theta = np.array([0.6, 25.0 / 20.0, 0.5, 0.6, 0.7])
    r = np.asarray(step(z / scale, exact / scale, 6.0, theta), float).ravel()
    assert np.abs(r).max() < 1e-4
    assert np.abs(np.asarray(step(z / scale, exact / scale, 6.1, theta), float)).max() > 1e-2


def test_initial_states_read_off_the_record():
    # Savitzky-Golay derivatives: the least-squares cubic (numpy.polyfit) of the odd window of
    # 21 samples, or of the longest odd one the record holds (at least 5), around each sample;
    # the first and last half-windows read off the first and last window's cubic.
    rng = np.random.default_rng(7)
    for n, window in ((50, 21), (22, 21), (21, 21), (10, 9), (9, 9), (6, 5)):
        t = np.arange(n) * 0.01
        y = rng.normal(0.0, 1e-3, n) + 0.3 * t
        z = linearfit._initial_states(y, 0.01)
        np.testing.assert_array_equal(z[0], y)
        half = window // 2
        for k in range(n):
            lo = min(max(k - half, 0), n - window)
            cubic = np.polyfit(t[lo : lo + window], y[lo : lo + window], 3)
            assert z[1, k] == pytest.approx(np.polyval(np.polyder(cubic), t[k]), abs=1e-9), (n, k)
            assert z[2, k] == pytest.approx(np.polyval(np.polyder(cubic, 2), t[k]) / 10.0, abs=1e-7), (n, k)


def test_validation_needs_two_held_out_samples(thesis):
    log = linear_log(seconds=3.0)
    one = linearfit.fit_linear(log, thesis, validation_fraction=1 / 300, max_iter=2)
    assert one.extra["samples_validation"] == 1 and one.fit_percent_validation is None
    two = linearfit.fit_linear(log, thesis, validation_fraction=2 / 300, max_iter=2)
    assert two.extra["samples_validation"] == 2 and two.fit_percent_validation is not None
