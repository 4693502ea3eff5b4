"""The observer comparison (issue 9): the EKF and the SLMC's filter chain against the twin's truth.

Sources of the expected numbers:

- the SLMC chain's velocity lag is the low-frequency group delay of ``w1 / (s + w1)``,
  ``w1 / (w1^2 + omega^2)`` = 1/w1 = 20 ms at 1.2 rad/s (Tustin's differentiator adds no
  phase: its response is purely imaginary);
- its velocity noise is the encoder's quantisation (white, variance q^2/12, while the
  piston moves several counts per sample) through the Tustin stage and the comparison's
  high-pass, integrated over the spectrum;
- the EKF's velocity and acceleration errors are bounded by its own steady-state
  standard deviations, from the Riccati equation (``scipy.linalg.solve_discrete_are``,
  not filterpy) of the model and noise figures it runs on.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
from scipy import signal

from msplab.cli import main
from msplab.models.linear import linear_model
from msplab.models.parameters import resolve
from msplab.mpc.linear_mpc import MPCSettings
from msplab.mpc.observer import linear_observer_model
from msplab.mpc.observer_compare import NOISE_CUTOFF, compare_observers, slmc_chain
from msplab.platform.slmc import SLMC, derivative_filter
from msplab.twin import ENCODER_STEP, SAMPLE_TIME


@pytest.fixture(scope="module")
def sine():
    """15 s of sine-1.2 with the SLMC in the loop (metrics from 3 s)."""
    return compare_observers("sine-1.2", "slmc", duration=15.0)


def test_chain_is_the_slmcs_own_filters():
    y = 0.6 + np.round(0.3 * np.sin(1.2 * np.arange(500) * SAMPLE_TIME) / ENCODER_STEP) * ENCODER_STEP
    slmc = SLMC.from_params(None)
    seen = []
    for k, yk in enumerate(y):
        slmc.step(k * SAMPLE_TIME, yk, [0.6])
        seen.append((slmc.velocity, slmc.acceleration))
    v, a = slmc_chain(y, resolve(None))
    np.testing.assert_allclose(np.column_stack([v, a]), np.array(seen), rtol=0, atol=1e-9)


def test_slmc_velocity_lag_is_its_filter_delay(sine):
    w1 = SLMC.from_params(None).settings.w1
    omega = 1.2
    expected = w1 / (w1**2 + omega**2) * 1e3
    # 3 ms: the twin's velocity is not a pure sine (it stalls on static friction at every
    # reversal), which moves a least-squares shift by a fraction of a 10 ms sample
    assert sine.summary["observers"]["slmc"]["velocity"]["lag_ms"] == pytest.approx(expected, abs=3.0)


def test_slmc_velocity_noise_is_quantisation_through_the_filter(sine):
    b0, b1, a1 = derivative_filter(SLMC.from_params(None).settings.w1, SAMPLE_TIME)
    w, h = signal.freqz([b0, b1], [1.0, a1], worN=20000)
    _, hp = signal.sosfreqz(signal.butter(4, NOISE_CUTOFF, "highpass", fs=1 / SAMPLE_TIME, output="sos"), worN=w)
    # two-sided spectrum q^2/12 over [-pi, pi]; sosfiltfilt applies the high-pass twice
    variance = ENCODER_STEP**2 / 12 / np.pi * np.trapezoid(np.abs(h) ** 2 * np.abs(hp) ** 4, w)
    expected = np.sqrt(variance) * 1e3
    # 10 %: the error above 3 Hz also holds true motion the filter does not follow (the
    # 10 ms valve hold, stick-slip at reversals); quantisation is the bulk of it
    assert sine.summary["observers"]["slmc"]["velocity"]["rms_noise"] == pytest.approx(expected, rel=0.10)


def test_ekf_is_earlier_and_closer_than_the_slmc_chain(sine):
    ekf, slmc = sine.summary["observers"]["ekf"]["velocity"], sine.summary["observers"]["slmc"]["velocity"]
    assert abs(ekf["lag_ms"]) < slmc["lag_ms"]
    assert ekf["rms"] < slmc["rms"]


def test_ekf_errors_within_its_own_steady_state_deviation(sine):
    model = linear_observer_model(linear_model(resolve(None).linear), MPCSettings().tuning)
    # at u = 0 the gain state is decoupled (its column of F is u Bd = 0) and unobservable, so
    # the other states' steady covariance is the Riccati solution of the first four alone
    Phi = np.asarray(model.F(model.z0, 0.0), float)
    assert not np.any(Phi[:4, 4])
    Phi, H = Phi[:4, :4], np.asarray(model.H(model.z0), float)[:, :4]
    prior = scipy.linalg.solve_discrete_are(Phi.T, H.T, model.Q[:4, :4], np.array([[model.R]]))
    post = prior - prior @ H.T @ H @ prior / ((H @ prior @ H.T).item() + model.R)
    ekf = sine.summary["observers"]["ekf"]
    assert ekf["velocity"]["rms"] < np.sqrt(post[1, 1]) * 1e3
    assert ekf["acceleration"]["rms"] < np.sqrt(post[2, 2])


def test_cli_json_and_plot(capsys, tmp_path):
    plot = tmp_path / "observe.png"
    assert main(["observe", "--scenario", "sine-1.2", "--duration", "6", "--json", "--plot", str(plot)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["observers"]) == {"ekf", "slmc"}
    assert {"lag_ms", "rms", "rms_aligned", "rms_noise"} == set(out["observers"]["ekf"]["velocity"])
    assert out["units"] == {"velocity": "mm/s", "acceleration": "m/s^2"}
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize("argv, message", [
    (["observe", "--scenario", "platform-ship"], "invalid choice"),
    (["observe", "--scenario", "sine-1.2", "--duration", "2"], "must be at least"),
    (["observe", "--scenario", "sine-1.2", "--controller", "pid"], "invalid choice"),
])
def test_bad_input_exits_2(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
