"""K_v from a step (5.25) and offsets from ramps (5.2.2) on a twin far from the thesis's values.

Truth is defined independently of the estimators, on a noise-free twin with the same
parameters: K_v = the twin's true steady velocity (state xdot, not the encoder) per volt of
control input; an offset = the valve voltage (from 5 V) whose constant command gives a mean
velocity of 2.5 cm/s, found by bisection on constant-valve runs.
"""

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, openloop, steps


def _steady_true_velocity(params, u_valve, seconds=8.0):
    result = twin.single(params).simulate(np.full(int(seconds * 100), u_valve), 0.6)
    # Mean over the last half of the run (stick-slip averaged out).
    half = len(result.x) // 2
    return (result.x[-1, 0] - result.x[half, 0]) / (result.t[-1] - result.t[half])


def _offset_truth(params, sign):
    lo, hi = 0.3, 1.2
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        v = sign * _steady_true_velocity(params, 5.0 + sign * mid)
        lo, hi = (mid, hi) if v < openloop.OFFSET_VELOCITY else (lo, mid)
    return 0.5 * (lo + hi)


def test_kv_within_5_percent(far, far_kv):
    control = far.control
    kv_true = far_kv
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=4))
    log = experiments.run(experiments.step(0.5, 5.0, control.V_hi, control.V_low), plant)
    report = steps.fit_steps(log, control.V_hi, control.V_low)
    assert report.extra["steps_steady"] == 1
    assert report.estimates["Kv"] == pytest.approx(kv_true, rel=0.05)
    assert report.std["Kv"] < 0.01 * kv_true
    # Steady velocity means a straight line over the middle of the stroke (5.25): it fits.
    assert report.fit_percent > 95.0 and report.residuals["std"] < 5e-3


def test_kv_depends_on_opening(thesis):
    # The thesis's complaint (5.2.3): K_v is not constant; here it grows with u between 0.2 and
    # 1 V (0.61, 0.65, 0.67 m/(V s)), by more than 5 % over the range.
    plant = experiments.TwinPlant(twin.single(thesis))
    u, kv = openloop.kv_curve(plant, [0.2, 0.5, 1.0], thesis.control.V_hi, thesis.control.V_low, duration=3.0)
    assert kv[0] < kv[1] < kv[2]
    assert kv[2] / kv[0] > 1.05
    assert kv[1] == pytest.approx(0.65, rel=0.05)  # (5.25) on the thesis preset


def test_offsets_within_50_mV(far):
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=5))
    report = openloop.fit_ramps(experiments.run(experiments.ramps(), plant))
    assert report.estimates["V_hi"] == pytest.approx(_offset_truth(far, +1.0), abs=0.05)
    assert report.estimates["V_low"] == pytest.approx(_offset_truth(far, -1.0), abs=0.05)
