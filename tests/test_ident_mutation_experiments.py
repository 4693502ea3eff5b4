"""Excitation designs and the runner, checked against their own definitions (experiments.py).

Each design is compared sample by sample with the formula its docstring states (the friction
function of fig. 5.10 written out here: u_valve = 5 + u + V_hi for u > 0, 5 + u - V_low for
u < 0); :func:`experiments.run` is driven on a plant written here, a pure integrator
x' = g (u_valve - 5) whose trajectory is known in closed form, so each guard's switching
sample can be worked out by hand.
"""

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments as ex


def _runs(u):
    """Lengths of the constant runs of a piecewise-constant sequence."""
    edges = np.flatnonzero(np.diff(u) != 0) + 1
    return np.diff(np.concatenate([[0], edges, [len(u)]]))


def test_experiment_time_axis():
    e = ex.Experiment("x", np.full(4, 5.0), 0.6)
    np.testing.assert_array_equal(e.t, [0.0, 0.01, 0.02, 0.03])
    assert e.guard == "stop"


@pytest.mark.parametrize("duration", [0.0, -1.0, float("nan"), float("inf")])
def test_duration_must_be_finite_and_positive(duration):
    with pytest.raises(ValueError, match="must be finite and > 0"):
        ex.valve_step(6.0, duration)


def test_duration_rounds_to_samples():
    # 0.016 s is 1.6 samples: rounded to 2 (not truncated to 1).
    assert len(ex.valve_step(6.0, 0.016).u_valve) == 2
    assert len(ex.valve_step(6.0, 0.014).u_valve) == 1


def test_step_through_the_friction_function():
    # u = 0.5 V with V_hi = 0.59 V: 5 + 0.5 + 0.59 = 6.09 V, from 5 % of a 1.2 m stroke.
    e = ex.step(0.5, 2.0, 0.59, 0.78)
    assert e.name == "step u=0.5 V" and e.guard == "stop"
    np.testing.assert_allclose(e.u_valve, np.full(200, 6.09), rtol=0, atol=1e-12)
    assert e.x0 == pytest.approx(0.06, abs=1e-15)
    # u = -0.5 V with V_low = 0.78 V: 5 - 0.5 - 0.78 = 3.72 V, from 95 % of a 1.0 m stroke.
    e = ex.step(-0.5, 1.0, 0.59, 0.78, stroke=1.0)
    np.testing.assert_allclose(e.u_valve, np.full(100, 3.72), rtol=0, atol=1e-12)
    assert e.x0 == pytest.approx(0.95, abs=1e-15)


def test_valve_step_range_and_start():
    assert ex.valve_step(10.0, 0.1).u_valve[0] == 10.0
    assert ex.valve_step(0.0, 0.1).u_valve[0] == 0.0
    for bad in (-0.01, 10.01):
        with pytest.raises(ValueError, match=r"must be in \[0, 10\] V"):
            ex.valve_step(bad, 0.1)
    # 5 V counts as the extending side: start at 5 % of the stroke.
    assert ex.valve_step(5.0, 0.1, stroke=2.0).x0 == pytest.approx(0.1, abs=1e-15)
    assert ex.valve_step(4.99, 0.1, stroke=2.0).x0 == pytest.approx(1.9, abs=1e-15)
    assert ex.valve_step(7.0, 0.1).name == "valve step 7 V"
    assert ex.valve_step(7.0, 0.1, name="mine").name == "mine"


def test_ramp_values_and_limits():
    e = ex.ramp(0.5, "up", 2.0, stroke=1.0)
    assert e.name == "ramp up 0.5 V/s" and e.x0 == 0.5 and e.guard == "stop"
    np.testing.assert_allclose(e.u_valve, 5.0 + 0.5 * np.arange(200) * 0.01, rtol=0, atol=1e-12)
    down = ex.ramp(0.5, "down", 2.0)
    np.testing.assert_allclose(down.u_valve, 5.0 - 0.5 * np.arange(200) * 0.01, rtol=0, atol=1e-12)
    # 1 V/s for 5.01 s ends at t = 5.00 s, exactly 10 V: allowed; 5.02 s would pass it.
    assert ex.ramp(1.0, "up", 5.01).u_valve[-1] == pytest.approx(10.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"would pass 10.01 V"):
        ex.ramp(1.0, "up", 5.02)
    with pytest.raises(ValueError, match="allowed are 'up' and 'down'"):
        ex.ramp(1.0, "sideways", 1.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="must be finite and > 0"):
            ex.ramp(bad, "up", 1.0)


def test_random_valve_levels_and_holds():
    e = ex.random_valve(40.0, amplitude=0.5, hold=(0.2, 0.4), seed=3, stroke=1.0)
    assert e.name == "random +-0.5 V" and e.guard == "mirror" and e.x0 == 0.5
    assert len(e.u_valve) == 4000
    runs = _runs(e.u_valve)
    # Every held level lasts 20 to 40 samples (the last may be cut by the end of the run).
    assert runs[:-1].min() >= 20 and runs[:-1].max() <= 40
    assert runs[:-1].min() <= 22 and runs[:-1].max() >= 38  # both ends of the range are drawn
    levels = e.u_valve[np.r_[0, np.cumsum(runs)[:-1]]]
    # Uniform in 5 +- 0.5 V: within the range, spread like a uniform (std 0.5 / sqrt 3).
    assert levels.min() >= 4.5 and levels.max() <= 5.5
    assert np.std(levels) == pytest.approx(0.5 / np.sqrt(3), rel=0.15)
    assert abs(np.mean(levels) - 5.0) < 3 * 0.5 / np.sqrt(3 * len(levels))
    np.testing.assert_array_equal(e.u_valve, ex.random_valve(40.0, 0.5, (0.2, 0.4), seed=3).u_valve)
    assert not np.array_equal(e.u_valve, ex.random_valve(40.0, 0.5, (0.2, 0.4), seed=4).u_valve)


def test_holds_rounded_to_at_least_one_sample():
    e = ex.random_valve(0.5, hold=(0.001, 0.001), seed=0)
    assert np.all(_runs(e.u_valve) == 1)
    e = ex.random_valve(2.0, hold=(0.3, 0.3), seed=0)
    assert np.all(_runs(e.u_valve)[:-1] == 30)
    with pytest.raises(ValueError, match="maximum must not be below the minimum"):
        ex.random_valve(1.0, hold=(0.4, 0.2))


@pytest.mark.parametrize("make", [
    lambda a: ex.random_valve(1.0, amplitude=a),
    lambda a: ex.random_control(1.0, 0.6, 0.7, amplitude=a),
    lambda a: ex.prbs(1.0, amplitude=a),
    lambda a: ex.chirp(1.0, amplitude=a),
    lambda a: ex.ramps(amplitude=a, rate=1.0),
])
def test_amplitude_in_zero_to_five(make):
    assert len(make(5.0).u_valve) > 0
    for bad in (0.0, 5.01):
        with pytest.raises(ValueError, match=r"must be in \(0, 5\] V"):
            make(bad)


def test_random_control_never_inside_the_offsets():
    e = ex.random_control(30.0, V_hi=0.6, V_low=0.7, amplitude=1.0, hold=(0.2, 0.8), seed=1, stroke=1.0)
    assert e.name == "random u +-1 V" and e.guard == "mirror" and e.x0 == 0.5
    d = e.u_valve - 5.0
    up, down = d[d > 0], d[d < 0]
    # u uniform in +-1 V through fig. 5.10: 5 + u + 0.6 above, 5 + u - 0.7 below.
    assert up.min() >= 0.6 and up.max() <= 1.6 and down.max() <= -0.7 and down.min() >= -1.7
    assert len(up) > 0.3 * len(d) and len(down) > 0.3 * len(d)
    runs = _runs(e.u_valve)
    assert runs[:-1].min() >= 20 and runs[:-1].max() <= 80


def test_prbs_two_levels_on_its_clock():
    e = ex.prbs(6.0, amplitude=0.8, hold=0.3, seed=2, stroke=1.0)
    assert e.name == "prbs +-0.8 V" and e.guard == "mirror" and e.x0 == 0.5
    assert set(np.round(e.u_valve, 12)) == {4.2, 5.8}
    # Switches only on the 30-sample clock.
    changes = np.flatnonzero(np.diff(e.u_valve) != 0) + 1
    assert changes.size > 3 and np.all(changes % 30 == 0)


def test_chirp_formula_and_band():
    e = ex.chirp(4.0, amplitude=0.7, f0=0.5, f1=3.0, stroke=1.0)
    assert e.name == "chirp 0.5-3 Hz" and e.guard == "mirror" and e.x0 == 0.5
    t = np.arange(400) * 0.01
    # Instantaneous frequency f0 + (f1 - f0) t / T with T = 4 s: phase 2 pi (f0 t + (f1 - f0) t^2 / 8).
    np.testing.assert_allclose(e.u_valve, 5.0 + 0.7 * np.sin(2 * np.pi * (0.5 * t + 2.5 * t**2 / 8.0)), atol=1e-12)
    assert len(ex.chirp(1.0, f0=1.0, f1=50.0).u_valve) == 100
    for f0, f1 in ((0.0, 1.0), (2.0, 2.0), (1.0, 50.5), (3.0, 2.0)):
        with pytest.raises(ValueError, match="need 0 < f0 < f1 <= 50 Hz"):
            ex.chirp(1.0, f0=f0, f1=f1)


def test_ramps_up_rest_down():
    e = ex.ramps(rate=0.5, amplitude=0.4, stroke=1.0)
    assert e.name == "ramps +-0.4 V at 0.5 V/s" and e.guard == "stop"
    assert e.x0 == pytest.approx(0.15, abs=1e-15)
    # 0.4 V at 0.5 V/s is 0.8 s = 80 samples each way, 1 s (100 samples) at 5 V between.
    up = 5.0 + 0.5 * np.arange(80) * 0.01
    np.testing.assert_allclose(e.u_valve, np.r_[up, np.full(100, 5.0), 10.0 - up], atol=1e-12)


def test_steps_alternate_out_and_back():
    e = ex.steps(n=6, hold=(0.2, 0.4), rest=0.1, opening=(0.5, 1.5), seed=5, stroke=1.0)
    assert e.name == "6 steps of 0.5-1.5 V" and e.guard == "mirror" and e.x0 == 0.5
    u = e.u_valve
    runs = _runs(u)
    starts = np.r_[0, np.cumsum(runs)[:-1]]
    levels = u[starts]
    # Step, rest, step, rest ...: 12 runs, the rests 10 samples at 5 V.
    assert len(runs) == 12
    np.testing.assert_array_equal(levels[1::2], 5.0)
    np.testing.assert_array_equal(runs[1::2], 10)
    d = levels[0::2] - 5.0
    np.testing.assert_array_equal(np.sign(d), [1, -1, 1, -1, 1, -1])
    assert np.all((np.abs(d) >= 0.5) & (np.abs(d) <= 1.5))
    assert np.all((runs[0::2] >= 20) & (runs[0::2] <= 40))
    for bad in ((0.0, 1.0), (1.0, 0.5), (1.0, 5.5)):
        with pytest.raises(ValueError, match="need 0 < low <= high <= 5 V"):
            ex.steps(opening=bad)
    assert len(ex.steps(n=1, opening=(5.0, 5.0), seed=0).u_valve) > 0


def test_design_names_and_defaults():
    s = ex.design("step", V_hi=0.6, V_low=0.7)
    assert len(s.u_valve) == 500 and s.u_valve[0] == pytest.approx(6.1)
    assert len(ex.design("step", duration=2.0).u_valve) == 200
    assert ex.design("steps", seed=1).name == "28 steps of 0.8-2 V"
    np.testing.assert_array_equal(ex.design("steps", seed=1).u_valve, ex.steps(seed=1).u_valve)
    up = ex.design("ramp-up")
    assert up.name == "ramp up 0.05 V/s" and len(up.u_valve) == 3000
    assert ex.design("ramp-down", duration=10.0).u_valve[-1] == pytest.approx(5.0 - 0.05 * 9.99)
    np.testing.assert_array_equal(ex.design("ramps").u_valve, ex.ramps().u_valve)
    r = ex.design("random", seed=2)
    np.testing.assert_array_equal(r.u_valve, ex.random_valve(60.0, seed=2).u_valve)
    ru = ex.design("random-u", duration=5.0, seed=2, V_hi=0.5, V_low=0.9)
    np.testing.assert_array_equal(ru.u_valve, ex.random_control(5.0, 0.5, 0.9, seed=2).u_valve)
    np.testing.assert_array_equal(ex.design("prbs", seed=2).u_valve, ex.prbs(60.0, seed=2).u_valve)
    assert len(ex.design("chirp", duration=3.0).u_valve) == 300 and len(ex.design("chirp").u_valve) == 6000
    assert ex.design("random", stroke=1.0).x0 == 0.5 and ex.design("ramps", stroke=1.0).x0 == pytest.approx(0.15)
    assert ex.design("step", stroke=1.0).x0 == pytest.approx(0.05)
    for name in ("steps", "ramp-up", "random-u", "prbs", "chirp"):
        assert ex.design(name, stroke=1.0).x0 == (0.5 if name != "ramp-up" else 0.5)
    with pytest.raises(ValueError, match="unknown experiment 'walk'"):
        ex.design("walk")
    assert set(ex.DESIGNS) == {"step", "steps", "ramp-up", "ramp-down", "ramps", "random", "random-u", "prbs", "chirp"}


class Integrator:
    """x' = gain (u_valve - 5) per cylinder, exact over each 10 ms hold (a plant written here)."""

    def __init__(self, n=1, gain=0.5, with_sensors=True):
        self.n, self.gain = n, gain
        self.x = np.full(n, 0.6)
        self.commands = []
        if with_sensors:
            self.pressures = lambda: (1e5 * (1 + self.x), 1e5 * (2 + self.x))
            self.supply_pressure = lambda: 7e5 + self.x[0]

    def reset(self, positions):
        self.x = np.array(positions, float)

    def step(self, u):
        self.commands.append(np.array(u, float))
        self.x = self.x + self.gain * (np.asarray(u, float) - 5.0) * 0.01
        return self.x.copy()


def test_run_logs_applied_commands_and_readings():
    plant = Integrator(n=3)
    e = ex.Experiment("test", np.full(10, 6.0), 0.3)
    log = ex.run(e, plant, cylinder=1)
    assert log.source == "test on cylinder 2" and log.n == 1
    # The first step holds all valves at 5 V to read the start; then 10 commands to cylinder 2.
    np.testing.assert_array_equal(plant.commands[0], [5.0, 5.0, 5.0])
    assert len(plant.commands) == 11
    np.testing.assert_array_equal([c[1] for c in plant.commands[1:]], 6.0)
    np.testing.assert_array_equal([c[0] for c in plant.commands[1:]], 5.0)
    np.testing.assert_array_equal(log.t, np.arange(10) * 0.01)
    # Reading k is the position before command k: 0.3 + 0.5 * 1 V * 0.01 s * k.
    np.testing.assert_allclose(log.x[:, 0], 0.3 + 0.005 * np.arange(10), atol=1e-12)
    np.testing.assert_array_equal(log.u_valve[:, 0], 6.0)
    # The other cylinders start at mid-stroke.
    assert plant.x[0] == pytest.approx(0.6) and plant.x[2] == pytest.approx(0.6)
    np.testing.assert_allclose(log.p_A[:, 0], 1e5 * (1 + log.x[:, 0]), atol=1e-6)
    np.testing.assert_allclose(log.p_B[:, 0], 1e5 * (2 + log.x[:, 0]), atol=1e-6)
    np.testing.assert_allclose(log.p_supply, 7e5 + 0.6, atol=1e-9)


def test_run_start_positions_and_plants_without_sensors():
    plant = Integrator(n=2, with_sensors=False)
    log = ex.run(ex.Experiment("e", np.full(3, 5.0), 0.3), plant, cylinder=0, start=[0.2, 0.8])
    np.testing.assert_allclose(log.x[:, 0], 0.2)
    assert plant.x[1] == pytest.approx(0.8)
    assert log.p_A is None and log.p_B is None and log.p_supply is None
    with pytest.raises(ValueError, match="the plant has 2 cylinders"):
        ex.run(ex.Experiment("e", np.full(3, 5.0), 0.3), plant, cylinder=2)
    with pytest.raises(ValueError, match="the plant has 2 cylinders"):
        ex.run(ex.Experiment("e", np.full(3, 5.0), 0.3), plant, cylinder=-1)


def test_run_without_reset_or_n():
    class Bare:
        x = 0.4

        def step(self, u):
            self.x += 0.5 * (u[0] - 5.0) * 0.01
            return np.array([self.x])

    log = ex.run(ex.Experiment("e", np.full(3, 7.0), 0.9), Bare())
    np.testing.assert_allclose(log.x[:, 0], [0.4, 0.41, 0.42])


def test_stop_guard_holds_5_V_past_the_margin():
    # 1 V open at 0.5 (m/s)/V: 5 mm per sample from 1.102 m; the default margin of a stop design
    # is 5 cm, so the reading passes 1.15 m at sample 10 (1.152 m) and 5 V is held from there.
    plant = Integrator()
    log = ex.run(ex.Experiment("up", np.full(30, 6.0), 1.102), plant)
    u = log.u_valve[:, 0]
    assert np.all(u[:10] == 6.0) and np.all(u[10:] == 5.0)
    assert log.x[-1, 0] == pytest.approx(1.152, abs=1e-9)
    # Once stopped it stays stopped, even if a later command points away from the stop.
    e = ex.Experiment("up then down", np.r_[np.full(15, 6.0), np.full(15, 4.0)], 1.102)
    assert np.all(ex.run(e, Integrator()).u_valve[10:, 0] == 5.0)
    # Retracting towards the lower margin, with a margin of 0.1 m given.
    log = ex.run(ex.Experiment("down", np.full(30, 4.0), 0.148), Integrator(), margin=0.1)
    u = log.u_valve[:, 0]
    assert np.all(u[:10] == 4.0) and np.all(u[10:] == 5.0)
    # Driving away from a stop it is near is not stopped.
    assert np.all(ex.run(ex.Experiment("away", np.full(10, 4.0), 1.17), Integrator()).u_valve == 4.0)
    assert np.all(ex.run(ex.Experiment("away", np.full(10, 6.0), 0.03), Integrator()).u_valve == 6.0)


def test_mirror_guard_reflects_until_back_past_mid_stroke():
    # Stroke 1.0 m, default mirror margin 0.15 m: from 0.802 m at 5 mm per sample the reading
    # passes 0.85 m at sample 10; 6 V is then reflected to 4 V until below 0.5 m.
    e = ex.Experiment("m", np.full(150, 6.0), 0.802, guard="mirror")
    log = ex.run(e, Integrator(), stroke=1.0)
    u, x = log.u_valve[:, 0], log.x[:, 0]
    assert np.all(u[:10] == 6.0)
    below = np.flatnonzero(x < 0.5)[0]
    assert np.all(u[10:below] == 4.0)
    # Below mid-stroke the guard is off: 6 V is applied again until 0.85 m.
    assert np.all(u[below : below + 10] == 6.0)
    # Retracting commands are never reflected at the top.
    e = ex.Experiment("m", np.full(20, 4.0), 0.95, guard="mirror")
    assert np.all(ex.run(e, Integrator(), stroke=1.0).u_valve == 4.0)
    # The lower side, with a margin of 0.2 m.
    e = ex.Experiment("m", np.full(60, 3.0), 0.30, guard="mirror")
    log = ex.run(e, Integrator(), stroke=1.0, margin=0.2)
    u = log.u_valve[:, 0]
    first = np.flatnonzero(u != 3.0)[0]
    assert log.x[first, 0] < 0.2 and log.x[first - 1, 0] >= 0.2
    back = first + np.flatnonzero(log.x[first:, 0] > 0.5)[0]
    assert np.all(u[first:back] == 7.0) and u[back] == 3.0


def test_twin_plant_sensors(thesis):
    plant = ex.TwinPlant(twin.single(thesis), pressure_noise_std=1000.0, seed=1)
    assert plant.n == 1
    plant.reset([0.4])
    z = plant.twin.state
    assert z[0] == pytest.approx(0.4)
    samples = np.array([plant.pressures() for _ in range(400)])  # (400, 2, 1)
    # Noise of the given standard deviation about the true chamber pressures.
    np.testing.assert_allclose(samples[:, 0, 0].mean(), z[2], atol=4 * 1000.0 / np.sqrt(400))
    np.testing.assert_allclose(samples[:, 1, 0].mean(), z[3], atol=4 * 1000.0 / np.sqrt(400))
    assert np.std(samples[:, 0, 0]) == pytest.approx(1000.0, rel=0.15)
    exact = ex.TwinPlant(twin.single(thesis))
    exact.reset([0.4])
    a, b = exact.pressures()
    assert a[0] == z[2] and b[0] == z[3]
    assert exact.supply_pressure() == thesis.actuator.P_supply
    y = exact.step([6.0])
    assert y.shape == (1,) and y[0] > 0.4 - 1e-3


def test_twin_plant_platform_pressures_and_supply(thesis):
    tw = twin.platform(thesis)
    plant = ex.TwinPlant(tw)
    assert plant.n == 3
    plant.reset([0.3, 0.6, 0.9])
    z = tw.state
    a, b = plant.pressures()
    np.testing.assert_array_equal(a, z[2:12:4])
    np.testing.assert_array_equal(b, z[3:12:4])
    expected = z[-1] if tw.supply is not None else tw.actuators[0].P_supply
    assert plant.supply_pressure() == expected


def test_defaults_are_the_documented_ones():
    # Stroke 1.2 m (Table B.1): every design starts where its docstring says on that stroke.
    assert ex.valve_step(6.0, 0.1).x0 == pytest.approx(0.06) and ex.valve_step(4.0, 0.1).x0 == pytest.approx(1.14)
    assert ex.ramp(0.1, "up", 1.0).x0 == 0.6
    for e in (ex.random_valve(1.0), ex.random_control(1.0, 0.6, 0.7), ex.prbs(1.0), ex.chirp(1.0), ex.steps(n=2)):
        assert e.x0 == 0.6, e.name
    # ramps(): 0.05 V/s to +-0.8 V, 16 s each way and 1 s between: the 33 s of design("ramps").
    r = ex.ramps()
    assert len(r.u_valve) == 3300 and r.x0 == pytest.approx(0.18) and r.name == "ramps +-0.8 V at 0.05 V/s"
    assert ex.ramps(stroke=2.0).x0 == pytest.approx(0.3)
    # Random designs: +-1 V (5.1.4); prbs on a 0.3 s clock; chirp 0.1 to 5 Hz; steps rest 0.5 s.
    assert np.abs(ex.random_valve(30.0, seed=0).u_valve - 5.0).max() == pytest.approx(1.0, abs=0.05)
    assert np.abs(ex.random_control(30.0, 0.6, 0.7, seed=0).u_valve - 5.0).max() == pytest.approx(1.7, abs=0.05)
    p = ex.prbs(6.0, seed=0)
    assert set(np.round(p.u_valve, 12)) == {4.0, 6.0}
    assert np.all((np.flatnonzero(np.diff(p.u_valve)) + 1) % 30 == 0)
    t = np.arange(1000) * 0.01
    np.testing.assert_allclose(ex.chirp(10.0).u_valve, 5.0 + np.sin(2 * np.pi * (0.1 * t + 4.9 * t**2 / 20.0)), atol=1e-12)
    s = ex.steps(n=4, seed=0)
    np.testing.assert_array_equal(_runs(s.u_valve)[1::2], 50)
    # design()'s offsets are the thesis preset's 0.59 / 0.78 V: u = 0.5 V steps to 6.09 V.
    assert ex.design("step").u_valve[0] == pytest.approx(6.09)
    ru = ex.design("random-u", seed=1)
    assert len(ru.u_valve) == 6000
    d = ru.u_valve - 5.0
    assert d[d > 0].min() >= 0.59 and d[d < 0].max() <= -0.78


def test_random_control_amplitude_both_ways():
    # u uniform in +-0.5 V: never beyond 5 + 0.6 + 0.5 nor 5 - 0.7 - 0.5.
    e = ex.random_control(60.0, 0.6, 0.7, amplitude=0.5, seed=4)
    d = e.u_valve - 5.0
    assert d.max() <= 1.1 and d.min() >= -1.2 and d.max() > 1.05 and d.min() < -1.15


def test_twin_plant_noise_is_seeded_unbiased_and_independent(thesis):
    def draws(seed, std=0.8):
        plant = ex.TwinPlant(twin.single(thesis), pressure_noise_std=std, seed=seed)
        plant.reset([0.4])
        z = plant.twin.state
        return np.array([plant.pressures() for _ in range(1600)])[:, :, 0] - z[2:4]

    a, b = draws(3), draws(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, draws(4))
    # Zero mean to 4 standard errors (0.08 Pa), the given spread, p_A and p_B noises apart.
    assert np.all(np.abs(a.mean(axis=0)) < 4 * 0.8 / 40) and np.std(a[:, 0]) == pytest.approx(0.8, rel=0.1)
    assert abs(np.corrcoef(a[:, 0], a[:, 1])[0, 1]) < 0.15


def test_shared_supply_pressure_read_from_the_state(thesis):
    tw = twin.platform(thesis)
    assert tw.supply is not None
    plant = ex.TwinPlant(tw)
    plant.reset([0.3, 0.6, 0.9])
    z = tw.state
    z[-1] = 6.5e5
    tw.reset(z)
    assert plant.supply_pressure() == 6.5e5


def test_run_on_a_plant_without_n_sends_one_command():
    class One:
        x = 0.4

        def step(self, u):
            assert len(u) == 1
            self.x += 0.5 * (u[0] - 5.0) * 0.01
            return np.array([self.x])

    assert ex.run(ex.Experiment("e", np.full(3, 7.0), 0.9), One()).x.shape == (3, 1)


def test_stop_guard_only_for_commands_towards_the_stop():
    # Past the upper margin holding 5 V, then retracting: 5 V is not "towards" it, so 4 V follows.
    e = ex.Experiment("hold then back", np.r_[np.full(3, 5.0), np.full(5, 4.0)], 1.17)
    np.testing.assert_array_equal(ex.run(e, Integrator()).u_valve[:, 0], [5, 5, 5, 4, 4, 4, 4, 4])
    e = ex.Experiment("hold then up", np.r_[np.full(3, 5.0), np.full(5, 5.5)], 0.03)
    np.testing.assert_array_equal(ex.run(e, Integrator()).u_valve[:, 0], [5, 5, 5, 5.5, 5.5, 5.5, 5.5, 5.5])
