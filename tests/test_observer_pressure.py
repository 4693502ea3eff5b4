"""The pressure-state EKF (issue 9): its discretisation, and convergence from wrong chamber
pressures on the twin and on a foreign plant, scored against their true states.

Sources: ``scipy.integrate.solve_ivp`` (an adaptive Runge-Kutta of its own) on the same ODE for
the discretisation; the twin's replayed state (implicit Euler, stick-slip friction: neither the
filter's RK4 nor its smooth friction) and the foreign plant's own RK4 states (ISO 6358 valve,
LuGre friction, polytropic chambers, 5 bar) for the estimates.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import plants
from msplab import twin
from msplab.models.actuator import actuator, equilibrium_pressures
from msplab.models.friction_function import to_control
from msplab.models.parameters import preset
from msplab.mpc.nonlinear_mpc import NMPCSettings
from msplab.mpc.pressure_observer import PRESSURE_SCALE, design_sample, measurement, pressure_ekf, pressures
from msplab.platform.controller import make_controller
from msplab.platform.loop import run

TUNING = NMPCSettings().tuning
WRONG = (1.5e5, -1.0e5)
"""Initial pressure errors given to the filter, Pa (p_A, p_B)."""


def test_design_sample_is_one_10ms_sample_of_the_actuator_ode():
    """RK4 over 4 steps of 2.5 ms against solve_ivp (RK45, rtol 1e-10) on the smooth-friction
    ODE, from a moving state with the valve at 7 V: RK4's error at this step is microns and
    millibar."""
    act = preset("thesis").actuator
    ode = actuator(act, friction="smooth").ode
    s0 = np.array([0.6, 0.2, 4.5e5, 3.5e5])
    ref = solve_ivp(lambda t, s: np.asarray(ode(s, 7.0, act.P_supply, [])[0]).ravel(), (0.0, 0.01), s0,
                    rtol=1e-10, atol=[1e-12, 1e-10, 1e-3, 1e-3]).y[:, -1]
    scale = np.array([1.0, 1.0, PRESSURE_SCALE, PRESSURE_SCALE])
    s1 = np.asarray(design_sample(act)(s0 / scale, 7.0, [])).ravel() * scale
    assert abs(s1[0] - ref[0]) < 1e-6 and abs(s1[1] - ref[1]) < 1e-4
    np.testing.assert_allclose(s1[2:], ref[2:], atol=100.0)  # 1 mbar
    assert abs(ref[1] - s0[1]) > 0.01 and np.max(np.abs(ref[2:] - s0[2:])) > 5e3  # the sample moved


def _filter(act, control, y, u, p_true, sensors, p0, seed=1):
    """Pressure-EKF estimates over readings ``y`` with controls ``u`` (held after each sample);
    with ``sensors`` the true pressures plus 2 kPa white noise are measured too."""
    ekf = pressure_ekf(act, control, TUNING, sensors, p0)
    held = np.concatenate([[0.0], u[:-1]])
    noisy = p_true + np.random.default_rng(seed).normal(0.0, TUNING.pressure_noise, p_true.shape)
    z = [ekf.step(measurement(y[k], *noisy[k]) if sensors else y[k], held[k]) for k in range(y.size)]
    return np.array(z)


def _rms_bar(est, truth, k0):
    return np.sqrt(np.mean((est[k0:] - truth[k0:]) ** 2, axis=0)) / 1e5


@pytest.fixture(scope="module")
def twin_run():
    """8 s of sine-1.2 on the thesis twin with the SLMC, and the replayed true state."""
    th = preset("thesis")
    ref = 0.6 + 0.3 * np.sin(1.2 * np.arange(800) * 0.01)
    res = run(make_controller("slmc", th), twin.single(th), ref, x0=0.6)
    replay = twin.single(th).simulate(res.u_valve[:, 0], 0.6)
    np.testing.assert_allclose(replay.x[:-1, 0], res.x[:, 0], atol=1e-9)
    u = to_control(res.u_valve[:, 0], th.control.V_hi, th.control.V_low)
    p_true = np.column_stack([replay.p_A[:-1, 0], replay.p_B[:-1, 0]])
    return th, res.y[:, 0], u, p_true, replay.xdot[:-1, 0]


def test_pressure_ekf_converges_from_wrong_pressures_on_the_twin_encoder_only(twin_run):
    """Encoder alone, started 1.5 bar high in A and 1 bar low in B: from 2 s on the pressures are
    within 0.06 bar RMS of the twin's (measured 0.034 and 0.038 bar); the force they make
    (p_A A_A - p_B A_B) converges first: within 10 % of its initial error after 0.5 s."""
    th, y, u, p_true, v_true = twin_run
    eq = np.array(equilibrium_pressures(th.actuator))
    z = _filter(th.actuator, th.control, y, u, p_true, False, tuple(eq + WRONG))
    p = pressures(z)
    assert np.all(np.abs(p[0] - p_true[0]) > 0.9e5)
    assert np.all(_rms_bar(p, p_true, 200) < 0.06)
    area = np.array([th.actuator.area_A, -th.actuator.area_B])
    force_error = (p - p_true) @ area
    assert abs(force_error[50]) < 0.1 * abs(force_error[0])
    assert np.sqrt(np.mean((z[200:, 1] - v_true[200:]) ** 2)) < 0.012  # m/s (measured 8.8 mm/s)


def test_pressure_ekf_with_sensors_averages_below_one_sensor_reading(twin_run):
    """With the chamber pressures measured (2 kPa noise), the estimate is better than a single
    reading: RMS error under 0.02 bar per chamber from 0.5 s on (measured 0.014)."""
    th, y, u, p_true, _ = twin_run
    eq = np.array(equilibrium_pressures(th.actuator))
    p = pressures(_filter(th.actuator, th.control, y, u, p_true, True, tuple(eq + WRONG)))
    assert np.all(_rms_bar(p, p_true, 50) < TUNING.pressure_noise / 1e5)


@pytest.fixture(scope="module")
def foreign_run(thesis):
    """The small LuGre rig (5 bar) tracking a sine for 10 s with the SLMC designed from msplab's
    identification of it; the pressure EKF's actuator is that identification's nonlinear start
    (C_v from the identified K_v, the dead band from the identified offsets) with the rig's
    known supply pressure."""
    from test_compare_foreign import _identified

    spec = plants.SMALL
    params = _identified("small", thesis)
    design = plants.nonlinear_design(spec, params, thesis)
    act = design.actuator
    plant = plants.ForeignPlant(spec, noise_std=1e-4, seed=5)
    ref = 0.5 * spec.stroke + 0.25 * spec.stroke * np.sin(1.2 * np.arange(1000) * 0.01)
    plant.reset([ref[0]])
    slmc = make_controller("slmc", params)
    y = np.empty(ref.size)
    u_valve = np.empty(ref.size)
    y_now = float(plant._measure(np.array([ref[0]]))[0])
    for k in range(ref.size):
        y[k] = y_now
        u_valve[k] = slmc.step(0.01 * k, y_now, ref[k : k + 1])
        y_now = float(plant.step([u_valve[k]])[0])
    states = plant.states(u_valve, ref[0])
    u = to_control(u_valve, design.control.V_hi, design.control.V_low)
    return act, design.control, y, u, states[:-1, 2:4]


def test_pressure_ekf_on_a_foreign_plant(foreign_run):
    """With pressure sensors the filter converges from 1.5 / 1 bar off to under one sensor's
    noise (measured 0.014 bar) although its valve, friction and chamber laws are not the rig's.
    Encoder alone it cannot: the pressure level is set by the model's flow law, which is not
    the rig's, and the error stays near 0.3 bar (measured 0.31, 0.32) -- better than the
    1.5 bar it started from, not an estimate to trust."""
    act, control, y, u, p_true = foreign_run
    eq = np.array(equilibrium_pressures(act))
    with_sensors = pressures(_filter(act, control, y, u, p_true, True, tuple(eq + WRONG)))
    assert np.all(_rms_bar(with_sensors, p_true, 50) < TUNING.pressure_noise / 1e5)
    encoder_only = pressures(_filter(act, control, y, u, p_true, False, tuple(eq + WRONG)))
    assert np.all(np.abs(encoder_only[0] - p_true[0]) > 0.7e5)
    rms = _rms_bar(encoder_only, p_true, 200)
    assert np.all(rms < 0.5), rms


def test_observe_command_scores_the_pressure_ekf(capsys):
    """``msplab observe --pressure-ekf --json``: the pressure EKF beside the linear EKF and the
    SLMC's filters, its pressures against the twin's replayed state (from rest at the
    equilibrium pressures, which are the twin's own start: errors near the 0.01 bar measured)."""
    import json

    from msplab.cli import main

    assert main(["observe", "--scenario", "sine-1.2", "--duration", "6", "--pressure-ekf", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["observers"]) == {"ekf", "slmc", "pressure-ekf"}
    assert summary["pressure_sensors"] is False
    for chamber in ("p_A", "p_B"):
        assert summary["pressures"][chamber]["rms_bar"] < 0.05
    # its velocity has no filter lag, as the linear EKF's (the SLMC chain's is about 20 ms)
    assert abs(summary["observers"]["pressure-ekf"]["velocity"]["lag_ms"]) < 5.0
