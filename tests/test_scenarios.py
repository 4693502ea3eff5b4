"""The thesis's closed-loop experiments on the nonlinear twin (chapters 6-8).

The twin is not the rig: its valve dead band and friction are fitted to the thesis's K_v
and offsets, not to its closed-loop runs, and the thesis does not give fig. 6.9's
amplitude. So the bands below are wide on purpose and say which thesis number they hold
the twin to; the twin's own numbers (thesis preset) are in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from msplab.models.parameters import preset
from msplab.platform.scenarios import ScenarioError, get_scenario, run_scenario, scenario_names

SHORT = 15.0
"""Default-suite length of the sine runs, s (3 s start-up skipped, 1 s delay search)."""


@pytest.fixture(scope="module")
def sine12():
    return run_scenario("sine-1.2", duration=SHORT).summary


def test_sine_1_2_matches_thesis_order(sine12):
    """Fig. 6.9: delay-aligned RMS about 1.6 mm with about 140 ms of lag. The twin gives
    about 4 mm at 205 ms. Band: 0.5-8 mm, i.e. within a factor of 5 of 1.6 mm (same order
    of magnitude; the amplitude of fig. 6.9 is not stated and the twin's friction is not
    the rig's). Lag: 120-250 ms, which holds both the rig's 140 ms and the SLMC's own
    low-frequency lag phi/(V c1 K_v) + c2/c1 = 185 ms plus the filters' ~15 ms and the
    friction function's reversal delay."""
    x = sine12["axes"]["x"]
    assert 0.5 <= x["rms_aligned_mm"] <= 8.0
    assert 0.12 <= x["delay_s"] <= 0.25
    # raw error of a 0.3 m sine lagged by D: 2 A sin(wD/2)/sqrt(2); the aligned one is much smaller
    raw = 1e3 * 2 * 0.3 * math.sin(1.2 * x["delay_s"] / 2) / math.sqrt(2)
    assert x["rms_mm"] == pytest.approx(raw, rel=0.1)
    assert x["peak_aligned_mm"] <= 15.0  # fig. 6.9: within a 5 mm bound on the rig


def test_friction_function_makes_the_difference(sine12):
    """Fig. 6.8: without the friction function tracking is clearly worse (twin: ~37 mm vs 4)."""
    without = run_scenario("sine-1.2", duration=SHORT, friction_function=False).summary["axes"]["x"]
    assert without["rms_aligned_mm"] >= 3.0 * sine12["axes"]["x"]["rms_aligned_mm"]


def test_reference_monitoring_stops_chatter():
    """Fig. 6.10: on a constant reference the friction function's offsets make the valve
    jump between 5 + V_hi and 5 - V_low; reference monitoring closes it once the error is
    under 2 mm. The step scenario holds each level 3 s (twin: 18 vs 0.75 reversals/s)."""
    on = run_scenario("step", duration=8.0).summary
    off = run_scenario("step", duration=8.0, reference_monitoring=False).summary
    assert off["valves"]["x"]["reversals_per_s"] >= 5.0
    assert off["valves"]["x"]["chatter_fraction"] >= 0.1
    assert on["valves"]["x"]["reversals_per_s"] <= 0.2 * off["valves"]["x"]["reversals_per_s"]
    assert on["valves"]["x"]["closed_fraction"] >= 0.5
    # and it costs no accuracy (6.4: "nor does it deliver any additional positioning accuracy")
    assert on["axes"]["x"]["rms_mm"] == pytest.approx(off["axes"]["x"]["rms_mm"], rel=0.05)


def test_added_mass_changes_little(sine12):
    """Fig. 6.14: +10 kg (50 % more mass) gives "almost no change".

    Read at the figure's scale (a 0.3 m sine): the aligned error moves by under 2 mm, under
    1 % of the amplitude (twin: 4.0 -> 5.0 mm), and the lag by under 30 ms.
    """
    heavy = run_scenario("mass-10kg", duration=SHORT).summary["axes"]["x"]
    assert abs(heavy["rms_aligned_mm"] - sine12["axes"]["x"]["rms_aligned_mm"]) < 2.0
    assert heavy["delay_s"] == pytest.approx(sine12["axes"]["x"]["delay_s"], abs=0.03)


def test_platform_steps_settle_within_a_second():
    """7.2.1: heave, pitch and roll steps with minimal overshoot and settling under 1 s."""
    s = run_scenario("platform-steps").summary
    assert s["lockdowns"] == 0
    for axis in ("heave", "pitch", "roll"):
        steps = s["steps"][axis]
        assert len(steps) == 2
        for step in steps:
            assert step["settling_s"] is not None and step["settling_s"] < 1.0
            assert step["overshoot"] < 0.1


def test_scenario_catalogue_and_errors():
    assert scenario_names() == [
        "step", "sine-0.5", "sine-1.2", "sine-2.0", "sine-ramp-0.5", "sine-ramp-1.2", "sine-ramp-2.0",
        "mass-10kg", "stroke-limit", "ship-heave", "platform-steps", "platform-sine-1.2", "platform-ship",
    ]
    t = np.arange(3000) * 0.01
    r = get_scenario("sine-1.2").reference(t, preset("thesis"))
    assert r.min() == pytest.approx(0.3, abs=1e-3) and r.max() == pytest.approx(0.9, abs=1e-3)  # 0.3 m about mid
    with pytest.raises(ScenarioError, match="unknown scenario 'sine'; allowed: step"):
        run_scenario("sine")
    with pytest.raises(ScenarioError, match="duration = 2.0 s must be at least 5 s"):
        run_scenario("sine-1.2", duration=2.0)


def test_unequal_boundary_layers_couple_heave_into_attitude():
    """8.3 reports 0.13 deg pitch and 0.12 deg roll RMS on the ship run. On the twin, Table
    7.1's boundary layers (250, 320, 200) give the three cylinders lags of about 205, 260
    and 170 ms; under the ship's +-0.5 m heave that lag difference tilts the platform
    (twin: ~0.65 deg). With one phi for all three, pitch and roll fall to the thesis's
    order (twin: 0.04 and 0.06 deg), so the gap is the twin's identical cylinders, not the
    kinematics. Factor 3 asserted."""
    table = run_scenario("platform-ship", duration=30.0).summary["axes"]
    equal = run_scenario("platform-ship", duration=30.0, phi=250.0).summary["axes"]
    assert table["p2"]["delay_s"] - table["p3"]["delay_s"] >= 0.05
    assert abs(equal["p2"]["delay_s"] - equal["p3"]["delay_s"]) <= 0.02
    for axis in ("pitch", "roll"):
        assert equal[axis]["rms_aligned_deg"] <= 0.4  # thesis 0.13 / 0.12 deg, within a factor 3
        assert table[axis]["rms_aligned_deg"] >= 3.0 * equal[axis]["rms_aligned_deg"]


@pytest.mark.heavy
@pytest.mark.parametrize("name", scenario_names())
def test_full_length_scenarios(name):
    """Every scenario at full length gives finite metrics and a lag of the SLMC's order."""
    s = run_scenario(name).summary
    for axis, m in s["axes"].items():
        assert all(math.isfinite(v) for v in m.values()), axis
        if axis not in ("pitch", "roll"):  # attitude errors there are coupling, not lag
            assert 0.1 <= m["delay_s"] <= 0.3, axis


@pytest.mark.heavy
def test_platform_ship_heave_matches_thesis_order():
    """8.3: heave RMS 5.88 mm after delay alignment on the rig (twin: ~6 mm). Band 2-20 mm:
    the sea is synthetic (the thesis's record is not public), so only the order is held."""
    s = run_scenario("platform-ship").summary
    assert 2.0 <= s["axes"]["heave"]["rms_aligned_mm"] <= 20.0


def test_plant_params_change_the_twin_not_the_controller(thesis):
    # The controller is designed on ``params`` (phi 250), the twin built from
    # ``plant_params`` (15 kg load, noisy encoder; its phi of 100 must not reach the
    # controller): the same valve commands as the loop assembled by hand.
    from dataclasses import replace

    from msplab import twin
    from msplab.platform.controller import make_controller
    from msplab.platform.loop import run

    heavy = replace(thesis, actuator=replace(thesis.actuator, mass_load=15.0), control=replace(thesis.control, phi=100.0))
    result = run_scenario("sine-1.2", "slmc", thesis, 6.0, plant_params=heavy, twin_options={"noise_std": 2e-4, "seed": 5})
    ref = get_scenario("sine-1.2").reference(np.arange(600) * 0.01, thesis)
    by_hand = run(make_controller("slmc", thesis), twin.single(heavy, noise_std=2e-4, seed=5), ref, x0=float(ref[0]))
    np.testing.assert_array_equal(result.loop.u_valve, by_hand.u_valve)
    nominal = run_scenario("sine-1.2", "slmc", thesis, 6.0)
    assert np.max(np.abs(nominal.loop.x - result.loop.x)) > 1e-3
    assert result.summary["plant_params"] == "thesis" and result.summary["fallbacks"] == {}  # the SLMC has none
