"""Every controller against the SLMC, on the nonlinear twin, through the hardware interface.

The criteria are issue 9's: the MPC+EKF's raw RMS error (no delay shift) no worse than the
SLMC's delay-aligned RMS and under a tenth of the SLMC's raw RMS; on the platform ship run
below the thesis's own delay-aligned figures (section 8.3: heave 5.88 mm, pitch 0.13 deg,
roll 0.12 deg). The controllers are designed on the ``thesis`` set and run on the twin
built from it and from ``mismatched`` (mass +30 %, friction x1.5, 6 bar): the design model
is the linear model (5.19-5.24), the plant the nonlinear twin (5.1-5.18), so even the
nominal case is a model the controller was not built from. The full scenario list at full
length is the ``heavy`` case; the default suite runs shorter windows of the same scenarios.
"""

import json

import numpy as np
import pytest

from msplab.cli import main
from msplab.platform.scenarios import run_scenario

THESIS_SHIP = {"heave": ("rms_mm", 5.88), "pitch": ("rms_deg", 0.13), "roll": ("rms_deg", 0.12)}
"""Section 8.3: the thesis's platform ship-motion errors (RMS, delay-aligned)."""


def _rms(summary, axis):
    m = summary["axes"][axis]
    unit = "deg" if "rms_deg" in m else "mm"
    return m[f"rms_{unit}"], m[f"rms_aligned_{unit}"]


def _check_against_slmc(name, plant, duration, axes, backend="twin", tenth=True):
    """MPC raw RMS <= SLMC aligned RMS and (``tenth``) < 0.1 SLMC raw RMS on ``axes``."""
    slmc = run_scenario(name, "slmc", "thesis", duration, plant_params=plant, backend=backend).summary
    mpc = run_scenario(name, "mpc", "thesis", duration, plant_params=plant, backend=backend).summary
    for axis in axes:
        raw_mpc, _ = _rms(mpc, axis)
        raw_slmc, aligned_slmc = _rms(slmc, axis)
        assert raw_mpc <= aligned_slmc, (name, plant, axis, raw_mpc, aligned_slmc)
        assert not tenth or raw_mpc < 0.1 * raw_slmc, (name, plant, axis, raw_mpc, raw_slmc)
    return slmc, mpc


@pytest.mark.parametrize("plant", [None, "mismatched"])
def test_mpc_beats_slmc_on_the_sine(plant):
    slmc, mpc = _check_against_slmc("sine-1.2", plant, 15.0, ["x"])
    # the preview removes the lag: the SLMC's ~200 ms (DESIGN.md) against under one sample
    assert slmc["axes"]["x"]["delay_s"] > 0.15 and abs(mpc["axes"]["x"]["delay_s"]) < 0.01
    # and it does so without more valve activity than the SLMC (reversals per second)
    assert mpc["valves"]["x"]["reversals_per_s"] <= 2.0 * slmc["valves"]["x"]["reversals_per_s"] + 1.0


def test_mpc_on_the_platform_ship_run_beats_the_thesis_figures():
    slmc, mpc = _check_against_slmc("platform-ship", None, 30.0, ["heave", "pitch", "roll"])
    lag = run_scenario("platform-ship", "slmc-lag", "thesis", 30.0, backend="twin").summary
    for axis, (key, thesis) in THESIS_SHIP.items():
        assert mpc["axes"][axis][key] < thesis, (axis, mpc["axes"][axis][key], thesis)
        assert mpc["axes"][axis][key] <= _rms(lag, axis)[1], axis  # and below the lag-matched SLMC's aligned
    # the lag-matched SLMC removes most of the tilt that Table 7.1's unequal phi cause
    assert lag["axes"]["pitch"]["rms_aligned_deg"] < slmc["axes"]["pitch"]["rms_aligned_deg"]
    assert lag["axes"]["roll"]["rms_aligned_deg"] < slmc["axes"]["roll"]["rms_aligned_deg"]
    assert mpc["lockdowns"] == 0 and sum(mpc["fallbacks"].values()) < 0.01 * 3 * 3000


def _step_rms_bound(reference, v_max, dt):
    """Least raw RMS error (m) of any trajectory whose speed stays under ``v_max`` (m/s) on a
    piecewise-constant ``reference`` (m, sampled at ``dt`` s): each step of height A is best
    crossed at full speed centred on it, the error running linearly from -A/2 to A/2 over
    A / v_max, which costs A^3 / (12 v_max) of the integral of e^2."""
    heights = np.abs(np.diff(reference))
    return float(np.sqrt(np.sum(heights**3) / (12.0 * v_max) / (len(reference) * dt)))


def test_mpc_on_the_steps_meets_the_slmc_aligned():
    # fig. 6.5's 0.1 m and 0.3 m steps, whole: the preview lets the MPC start before each step
    slmc = run_scenario("step", "slmc", "thesis", backend="twin")
    mpc = run_scenario("step", "mpc", "thesis", backend="twin")
    raw_mpc, _ = _rms(mpc.summary, "x")
    raw_slmc, aligned_slmc = _rms(slmc.summary, "x")
    assert raw_mpc <= aligned_slmc, (raw_mpc, aligned_slmc)
    # "under a tenth of the SLMC's raw RMS" cannot hold on steps: with the top speed either
    # controller reached on the twin (encoder differences), no trajectory comes under this
    # bound, and it is above a tenth
    dt = mpc.loop.t[1] - mpc.loop.t[0]
    v_max = max(np.max(np.abs(np.diff(run.loop.y[:, 0]))) / dt for run in (slmc, mpc))  # encoder, m/s
    bound_mm = 1e3 * _step_rms_bound(mpc.loop.r[:, 0], v_max, dt)
    assert 0.1 * raw_slmc < bound_mm < raw_mpc, (raw_slmc, bound_mm, raw_mpc)


def test_mpc_on_the_steps_mismatched():
    _check_against_slmc("step", "mismatched", None, ["x"], tenth=False)


def test_mpc_on_the_platform_heave_step_mismatched():
    # the heave step up and back down (1 s and 4 s) of platform-steps on the mismatched plant:
    # the EKF's gain state, the QP predicting with it and the swing-aware reference monitoring
    # (msplab.mpc.linear_mpc) bring the MPC's raw heave error under the SLMC's delay-aligned one
    # (7 s: 6.28 against 8.26 mm; 12.54 mm with the offset-only EKF)
    _check_against_slmc("platform-steps", "mismatched", 7.0, ["heave"], tenth=False)


@pytest.mark.heavy
@pytest.mark.parametrize("plant", [None, "mismatched"])
def test_mpc_on_the_platform_steps(plant):
    _check_against_slmc("platform-steps", plant, None, ["heave", "pitch", "roll"], tenth=False)


def test_compare_cli_over_can(capsys):
    """`msplab compare` runs both controllers through the CAN interface (virtual bus, twin
    node, lockstep) and reports each one's scenario fields under its name."""
    assert main(["compare", "--scenario", "sine-1.2", "--duration", "8", "--backend", "can",
                 "--plant-params", "mismatched", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["backend"] == "can" and out["plant_params"] == "mismatched" and out["params"] == "thesis"
    assert set(out["controllers"]) == {"slmc", "mpc"}
    for name in ("slmc", "mpc"):
        assert {"axes", "valves", "fallbacks"} <= set(out["controllers"][name])
    assert out["controllers"]["mpc"]["axes"]["x"]["rms_mm"] < out["controllers"]["slmc"]["axes"]["x"]["rms_aligned_mm"]


def test_compare_cli_errors(capsys):
    assert main(["compare", "--scenario", "sine-1.2", "--controllers", "slmc,pid"]) == 2
    assert "unknown ['pid']; allowed:" in capsys.readouterr().err
    assert main(["compare", "--scenario", "sine-1.2", "--plant-params", "nosuch"]) == 2
    assert "--plant-params 'nosuch': not a preset" in capsys.readouterr().err


SMOOTH = ["sine-0.5", "sine-1.2", "sine-2.0", "sine-ramp-0.5", "sine-ramp-1.2", "sine-ramp-2.0", "mass-10kg", "ship-heave"]


@pytest.mark.heavy
@pytest.mark.parametrize("plant", [None, "mismatched"])
@pytest.mark.parametrize("name", SMOOTH)
def test_every_smooth_scenario_full_length(name, plant):
    _check_against_slmc(name, plant, None, ["x"])


@pytest.mark.heavy
@pytest.mark.parametrize("plant", [None, "mismatched"])
@pytest.mark.parametrize("name", ["platform-sine-1.2", "platform-ship"])
def test_every_platform_scenario_full_length(name, plant):
    _check_against_slmc(name, plant, None, ["heave", "pitch", "roll"])
