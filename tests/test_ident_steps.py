"""The step stage's steady velocities (steps.approach_fit) on a plant with a slow mode of known gain.

The plant here is written for these tests and shares nothing with msplab's models: a dead zone
(the friction function's offsets) ahead of a linear velocity response with a fast second-order
mode and a slow first-order one, ``G(s) = K_v ((1 - a) tau s + 1) w_n^2 / ((tau s + 1)(s^2 +
2 zeta w_n s + w_n^2))``, discretised exactly for the 10 ms valve hold (scipy.signal.cont2discrete,
zero-order hold), with encoder noise and quantisation. Its steady velocity per volt is K_v by
the final-value theorem, G(0) = K_v; the slow mode does not die out in the design's 0.5 s rests,
so every step starts with some of it left over.
"""

import numpy as np
import pytest
from scipy import signal

import plants
from msplab.identification import experiments, steps

KV, WN, ZETA, SLOW, TAU = 0.5, 25.0, 0.5, 0.15, 0.6
V_HI, V_LOW = 0.6, 0.7


class SlowModePlant:
    """One cylinder: dead zone (V_HI, V_LOW) then G(s) above, position by an exact ZOH step."""

    n = 1

    def __init__(self, seed: int = 1):
        num = KV * WN**2 * np.array([(1 - SLOW) * TAU, 1.0])
        den = np.polymul(np.polymul([TAU, 1.0], [1.0, 2 * ZETA * WN, WN**2]), [1.0, 0.0])
        A, B, C, D = signal.tf2ss(num, den)
        self.A, self.B, self.C, _, _ = signal.cont2discrete((A, B, C, D), 0.01, method="zoh")
        self.rng = np.random.default_rng(seed)

    def reset(self, positions):
        self.state = np.zeros(len(self.A))
        self.x0 = float(positions[0])

    def step(self, u_valve):
        v = float(u_valve[0])
        u = max(v - 5.0 - V_HI, 0.0) - max(5.0 - V_LOW - v, 0.0)
        self.state = self.A @ self.state + self.B[:, 0] * u
        x = self.x0 + float((self.C @ self.state)[0]) + self.rng.normal(0.0, 1e-4)
        return np.array([np.round(x / plants.ENCODER) * plants.ENCODER])


@pytest.mark.parametrize(
    "shape",
    [
        (25.0, 0.5, 0.15, 0.6, 0.03),  # distinct poles: a complex pair and -1/tau
        (20.0, 0.9, 0.15, 0.6, 0.03),  # distinct: -1/tau farther from the pair than its two poles apart
        (40.0, 2.5, 0.4, 0.05, 0.1),  # distinct real poles, a fast slow mode
        (10.0, 1.0, -0.3, 2.0, 0.0),  # double pole (zeta = 1), the slow mode from above
        (20.0, 1.25, 0.2, 0.1, 0.0),  # double pole: -1/tau on the overdamped pair's slow root (-10)
        (20.0, 1.25, 0.2, 0.025, 0.05),  # double pole: -1/tau on its fast root (-40)
        # double pole: -1/tau on the slow root of a barely overdamped pair (-12.8; the fast one -31.2)
        (20.0, 1.1, 0.2, 1.0 / (20.0 * (1.1 - np.sqrt(0.21))), 0.0),
        (10.0, 1.0, 0.3, 0.1, 0.02),  # triple pole (zeta = 1, tau = 1 / w_n)
        (2.0, 1.0, 0.9, 0.5, 0.0),  # triple pole, slow
        (20.0, 1.0 + 1e-6, 0.2, 0.05 * (1.0 + 1e-6), 0.0),  # three poles within 1e-6 w_n
    ],
)
@pytest.mark.filterwarnings("error")  # no 0/0 at coinciding poles (a RuntimeWarning to the fit)
def test_unit_response_is_the_step_response_of_its_transfer_function(shape):
    # Partial fractions against scipy.signal's own simulation of G(s)/s (its state-space matrix
    # exponential), to 1e-9 of the response's range whether the poles coincide or not.
    wn, zeta, a, tau, delay = shape
    t = np.linspace(0.0, 1.5, 151)
    num = np.array([(1 - a) * tau, 1.0]) * wn**2
    den = np.polymul(np.polymul([tau, 1.0], [1.0, 2 * zeta * wn, wn**2]), [1.0, 0.0])
    _, h = signal.step(signal.lti(num, den), T=t)
    assert np.abs(steps.unit_response(t + delay, *shape) - h).max() < 1e-9 * np.ptp(h)
    assert np.all(steps.unit_response(np.linspace(0.0, delay, 5), *shape) == 0.0)


@pytest.fixture(scope="module")
def slow_report():
    log = experiments.run(experiments.steps(seed=3, stroke=1.0), SlowModePlant(), stroke=1.0, margin=0.1)
    return steps.fit_steps(log, V_HI, V_LOW, stroke=1.0)


def test_slow_mode_plant_gives_its_steady_gain(slow_report):
    report = slow_report
    assert report.estimates["Kv_ext"] == pytest.approx(KV, rel=0.015)
    assert report.estimates["Kv_ret"] == pytest.approx(KV, rel=0.015)
    steady = [s for s in report.extra["steps"] if s["status"] == "steady"]
    assert len(steady) >= 12
    for s in steady:
        # Each step's steady velocity is K_v u (final value), within three of its standard errors ...
        assert abs(s["velocity_inf"] - KV * s["u"]) < 3.0 * s["velocity_inf_std"]
    # ... while the windows' mean velocities read the still-settling slow mode, 5-10 % short.
    window = np.array([s["velocity"] / s["u"] for s in steady])
    assert np.all(window < 0.97 * KV) and np.median(window) < 0.95 * KV
    assert sum("K_v rests on the extrapolation" in w for w in report.warnings) >= len(steady) // 2


def test_slow_mode_plant_shape_recovered(slow_report):
    for d in ("ext", "ret"):
        fit = slow_report.extra["approach"][d]
        assert fit["velocity"] == "steady"
        shape, std = fit["shape"], fit["shape_std"]
        assert shape["wn"] == pytest.approx(WN, rel=0.02) and shape["zeta"] == pytest.approx(ZETA, rel=0.03)
        assert shape["slow_fraction"] == pytest.approx(SLOW, abs=3 * std["slow_fraction"])
        assert shape["tau"] == pytest.approx(TAU, abs=3 * std["tau"]) and std["tau"] < 0.2 * TAU
        # The residual is the encoder's (0.1 mm noise and 0.37 mm steps): the model is the plant's.
        assert fit["rms_m"] < steps.RESPONSE_RMS * plants.ENCODER / np.sqrt(12.0)
