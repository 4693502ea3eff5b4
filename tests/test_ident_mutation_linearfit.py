"""The linear fit (5.22)-(5.23) on logs of the linear model itself, integrated apart from msplab.

:func:`linear_log` plays a random control input (fig. 5.11, through the friction function) into
x''' + 2 zeta w_n x'' + w_n^2 x' = K_v w_n^2 u, with u the exact (unsmoothed) dead zone of
fig. 5.10, discretised exactly for the zero-order hold (scipy.signal.cont2discrete), and reads
it through the encoder (15 pi / 128 mm). The fit must return the constructor's K_v, w_n, zeta,
V_hi and V_low within a few of its own standard errors.
"""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from msplab.identification import experiments, linearfit
from msplab.identification.fitting import LIMIT_STATUSES
from msplab.identification.logs import Log
from msplab.models.linear import linear_model
from msplab.twin import ENCODER_STEP

TRUTH = {"Kv": 0.6, "wn": 25.0, "zeta": 0.5, "V_hi": 0.6, "V_low": 0.7}


def _discrete(Kv, wn, zeta):
    A = np.array([[0, 1, 0], [0, 0, 1], [0, -wn**2, -2 * zeta * wn]])
    B = np.array([[0], [0], [Kv * wn**2]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(3), np.zeros((3, 1))), 0.01, "zoh")
    return Ad, Bd[:, 0]


def linear_log(seconds=6.0, seed=1, x0=0.6, quantise=True, **truth):
    p = {**TRUTH, **truth}
    uv = experiments.random_control(seconds, p["V_hi"], p["V_low"], amplitude=1.0, hold=(0.2, 0.6), seed=seed).u_valve
    u = np.where(uv > 5 + p["V_hi"], uv - 5 - p["V_hi"], np.where(uv < 5 - p["V_low"], uv - 5 + p["V_low"], 0.0))
    Ad, Bd = _discrete(p["Kv"], p["wn"], p["zeta"])
    z, xs = np.array([x0, 0.0, 0.0]), []
    for uk in u:
        xs.append(z[0])
        z = Ad @ z + Bd * uk
    x = np.array(xs)
    x = np.round(x / ENCODER_STEP) * ENCODER_STEP if quantise else x
    return Log(t=np.arange(len(u)) * 0.01, u_valve=uv[:, None], x=x[:, None], source="linear")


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
    x_split, v_split, _ = extra.pop("state_at_split")
    true_x = linear_log(quantise=False).x[:, 0]
    assert x_split == linear_log().x[399, 0] and abs(v_split - np.gradient(true_x, 0.01)[399]) < 0.01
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
    # (5.22): beta = 2 zeta w_n M; its error lies between the difference and the sum of the two terms.
    assert e["beta"] == pytest.approx(2 * e["zeta"] * e["wn"] * M, rel=1e-12)
    a, b = 2 * M * e["wn"] * s["zeta"], 2 * M * e["zeta"] * s["wn"]
    assert abs(a - b) <= s["beta"] <= a + b
    lin = report.params.linear
    assert (lin.Kv, lin.V_hi, lin.V_low, lin.beta) == (e["Kv"], e["V_hi"], e["V_low"], e["beta"])
    assert (report.params.control.V_hi, report.params.control.V_low) == (e["V_hi"], e["V_low"])
    # V_T = 4 kappa P_s A^2 / (M w_n^2), so that the model gives back the fitted w_n and zeta.
    assert lin.volume_total == pytest.approx(4 * lin.kappa * lin.P_supply * lin.area**2 / (M * e["wn"] ** 2), rel=1e-12)
    model = linear_model(lin)
    assert model.wn == pytest.approx(e["wn"], rel=1e-9)
    assert report.params.name == "linear fit of linear" and report.params.actuator == prior.actuator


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
    extra = dict(report.extra)
    assert abs(extra.pop("drift_at_split_m")) < ENCODER_STEP
    extra.pop("state_at_split")
    assert report.fit_percent_validation is None and extra == {"samples_fit": 300, "samples_validation": 0}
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
    # A cubic is read exactly by the Savitzky-Golay derivatives (polynomial order 3).
    t = np.arange(50) * 0.01
    y = 0.5 + 0.1 * t + 0.2 * t**2 + 0.05 * t**3
    z = linearfit._initial_states(y, 0.01)
    np.testing.assert_allclose(z[0], y)
    np.testing.assert_allclose(z[1], 0.1 + 0.4 * t + 0.15 * t**2, atol=1e-9)
    np.testing.assert_allclose(z[2], (0.4 + 0.3 * t) / 10.0, atol=1e-8)
    # Short records: an odd window of at most the record (10 samples: 9; 4: the minimum 5 fails).
    assert linearfit._initial_states(y[:10], 0.01).shape == (3, 10)
    assert linearfit._initial_states(y[:7], 0.01).shape == (3, 7)


def test_validation_needs_two_held_out_samples(thesis):
    log = linear_log(seconds=3.0)
    one = linearfit.fit_linear(log, thesis, validation_fraction=1 / 300, max_iter=2)
    assert one.extra["samples_validation"] == 1 and one.fit_percent_validation is None
    two = linearfit.fit_linear(log, thesis, validation_fraction=2 / 300, max_iter=2)
    assert two.extra["samples_validation"] == 2 and two.fit_percent_validation is not None
