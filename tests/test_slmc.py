"""The SLMC of thesis 6.2-6.4 and the controller factory.

Sources: (6.2)-(6.5), the filter cut-offs of 6.2.1, the friction function of fig. 5.10,
reference monitoring of 6.4, Table B.2 / Table 7.1, and an independent scalar
re-derivation of the discretised law written out below.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from msplab.models.linear import linear_model
from msplab.models.parameters import preset
from msplab.platform import ControllerError, controller_names, make_controller
from msplab.platform.controller import Controller
from msplab.platform.slmc import SLMC, derivative_filter


def _independent_slmc(ys, rs, phi=250.0, V=5.0, V_hi=0.59, V_low=0.78):
    """(6.2)-(6.4) + fig. 5.10 re-derived by hand from Table B.2, Tustin at T = 0.01 s.

    k = 4 kappa P_s A^2 / V_T, w_n = sqrt(k/M), zeta = beta / (2 sqrt(M k)).
    Tustin s -> (2/T)(z - 1)/(z + 1) on w s/(s + w):  out = g (in - in_prev) + q out_prev
    with g = 2w/(2 + wT), q = (2 - wT)/(2 + wT): at 50 rad/s g = 40, q = 0.6; at 100 rad/s
    g = 200/3, q = 1/3. No reference monitoring here (the reference keeps changing).
    """
    k = 4 * 1.4 * 700000.0 * 3.1172e-3**2 / 3.7251e-3
    wn = math.sqrt(k / 20.0)
    zeta = 350.0 / (2 * math.sqrt(20.0 * k))
    c1, c2 = wn**2, 2 * zeta * wn
    out, v, a, y_prev, v_prev = [], 0.0, 0.0, ys[0], 0.0
    for y, r in zip(ys, rs):
        v = 40.0 * (y - y_prev) + 0.6 * v
        a = 200.0 / 3.0 * (v - v_prev) + a / 3.0
        y_prev, v_prev = y, v
        sigma = -c1 * (r - y) + c2 * v + a
        u = -V * max(-1.0, min(1.0, sigma / phi))
        uv = 5.0 if u == 0 else (5.0 + V_hi + u if u > 0 else 5.0 - V_low + u)
        out.append(min(max(uv, 0.0), 10.0))
    return np.array(out)


def test_slmc_matches_scalar_rederivation():
    rng = np.random.default_rng(3)
    ys = 0.6 + np.cumsum(rng.normal(0, 1e-3, 40))
    rs = 0.6 + 0.02 * np.sin(0.3 * np.arange(40))
    ctrl = make_controller("slmc")
    got = np.array([ctrl.step(0.01 * k, y, np.array([r])) for k, (y, r) in enumerate(zip(ys, rs))])
    expected = _independent_slmc(ys, rs)
    assert np.any((got > 5.0) & (got < 10.0)) and np.any(got < 5.0)  # both directions, unsaturated
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_coefficients_from_linear_model():
    # c1 = w_n^2, c2 = 2 zeta w_n (6.2); Table B.2: w_n = 22.61 rad/s, zeta = 0.387
    s = make_controller("slmc").settings
    assert s.c1 == pytest.approx(22.61**2, rel=1e-3)
    assert s.c2 == pytest.approx(2 * 0.387 * 22.61, rel=2e-3)
    assert (s.phi, s.V, s.V_hi, s.V_low, s.w1, s.w2) == (250.0, 5.0, 0.59, 0.78, 50.0, 100.0)


def test_tustin_coefficients():
    # hand-derived in _independent_slmc's docstring
    assert derivative_filter(50.0, 0.01) == pytest.approx((40.0, -40.0, -0.6), abs=1e-12)
    assert derivative_filter(100.0, 0.01) == pytest.approx((200 / 3, -200 / 3, -1 / 3), abs=1e-12)
    # ZOH of w s/(s + w) = w - w^2/(s + w):  w (z - 1)/(z - exp(-wT))
    assert derivative_filter(50.0, 0.01, "zoh") == pytest.approx((50.0, -50.0, -math.exp(-0.5)), abs=1e-12)


def test_filters_recover_ramp_slope():
    # final value theorem: w s/(s + w) maps a ramp of slope c to c (and its derivative to 0)
    ctrl = make_controller("slmc")
    for k in range(200):
        ctrl.step(0.01 * k, 0.3 + 0.1 * 0.01 * k, np.array([0.5]))
    assert ctrl.velocity == pytest.approx(0.1, abs=1e-9)
    assert ctrl.acceleration == pytest.approx(0.0, abs=1e-7)


def test_reference_monitoring_closes_after_more_than_ten_steps():
    # 6.4: reference the same for more than 10 steps and |error| < 2 mm -> valve closed
    ctrl = make_controller("slmc")
    r = np.array([0.6])
    out = [ctrl.step(0.01 * k, 0.6015, r) for k in range(14)]
    assert all(u != 5.0 for u in out[:10])  # chatter between the offsets (error 1.5 mm)
    assert out[10:] == [5.0] * 4 and ctrl.held
    assert ctrl.step(0.14, 0.6015, np.array([0.6001])) != 5.0  # reference moved: released
    # the 2 mm band: a 2.5 mm error is acted on even on a constant reference
    ctrl.reset()
    out = [ctrl.step(0.01 * k, 0.6025, r) for k in range(14)]
    assert out[-1] < 5.0 and not ctrl.held


def test_without_friction_function_valve_is_five_plus_u():
    ctrl = make_controller("slmc", friction_function=False, reference_monitoring=False)
    uv = ctrl.step(0.0, 0.6, np.array([0.61]))
    assert uv == pytest.approx(5.0 + ctrl.u) and 5.0 < uv < 10.0


def test_modified_saturation_keeps_small_signal_slope():
    # reconstruction of fig. 8.10: sat_mod(s) = sgn(s) min(1, |s| + g s^2), g = 1
    lin = make_controller("slmc", friction_function=False, reference_monitoring=False)
    mod = make_controller("slmc", friction_function=False, reference_monitoring=False, saturation="modified")
    c1 = lin.settings.c1
    for error, factor in ((1e-5, 1.0), (0.1 * 250 / c1, 1.1), (0.5 * 250 / c1, 1.5)):
        lin.reset(), mod.reset()
        u_lin = lin.step(0.0, 0.6, np.array([0.6 + error])) - 5.0
        u_mod = mod.step(0.0, 0.6, np.array([0.6 + error])) - 5.0
        assert u_mod == pytest.approx(factor * u_lin, rel=1e-3)
    mod.reset()  # full opening at |s| = (sqrt(5) - 1)/2 = 0.618
    assert mod.step(0.0, 0.6, np.array([0.6 + 0.619 * 250 / c1])) == pytest.approx(10.0)


def test_non_finite_input_raises_and_keeps_state():
    ctrl = make_controller("slmc")
    ctrl.step(0.0, 0.60, np.array([0.65]))
    with pytest.raises(ControllerError, match=r"t = 0.01 s: measured position y = nan"):
        ctrl.step(0.01, math.nan, np.array([0.65]))
    with pytest.raises(ControllerError, match=r"reference r\[0\] = inf"):
        ctrl.step(0.01, 0.6, np.array([math.inf]))
    after_fault = ctrl.step(0.01, 0.601, np.array([0.65]))
    clean = make_controller("slmc")
    clean.step(0.0, 0.60, np.array([0.65]))
    assert after_fault == clean.step(0.01, 0.601, np.array([0.65]))


def test_factory_names_options_and_cylinders():
    assert "slmc" in controller_names()
    ctrl = make_controller("slmc", "thesis")
    assert isinstance(ctrl, Controller) and ctrl.preview == 1
    # Table 7.1
    table = [(250.0, 0.74, 0.58), (320.0, 0.5, 0.55), (200.0, 0.55, 0.78)]
    for i, (phi, hi, low) in enumerate(table):
        s = make_controller("slmc", cylinder=i).settings
        assert (s.phi, s.V_hi, s.V_low) == (phi, hi, low)
    with pytest.raises(ControllerError, match="unknown controller 'pid'; allowed: .*slmc"):
        make_controller("pid")
    with pytest.raises(ControllerError, match=r"unknown SLMC options \['gain'\]"):
        make_controller("slmc", gain=2)
    with pytest.raises(ControllerError, match="cylinder = 3"):
        make_controller("slmc", cylinder=3)
    with pytest.raises(ControllerError, match="SLMCSettings.phi = -1"):
        make_controller("slmc", phi=-1)


def test_low_frequency_lag_on_the_linear_model():
    """Inside the boundary layer (6.5) with x' ~ K_v u, x/x_R ~ 1/(1 + s tau) at low
    frequency with tau = phi/(V c1 K_v) + c2/c1 = 184.7 ms (DESIGN.md). The linear model
    (5.23, ZOH at 100 Hz) behind the SLMC, without friction function or monitoring, must
    show that lag on a slow sine (0.2 rad/s, where the phase lag is tau to 0.1 %)."""
    params = preset("thesis")
    model = linear_model(params.linear)
    Ad, Bd, _ = model.discrete()
    ctrl = make_controller("slmc", params, friction_function=False, reference_monitoring=False)
    s = ctrl.settings
    tau = s.phi / (s.V * s.c1 * model.Kv) + s.c2 / s.c1
    assert tau == pytest.approx(0.185, abs=0.001)
    t = np.arange(6000) * 0.01
    r = 0.6 + 0.01 * np.sin(0.2 * t)
    z, y = np.array([0.6, 0.0, 0.0]), np.empty_like(t)
    for k in range(t.size):
        y[k] = z[0]
        u = ctrl.step(t[k], z[0], r[k : k + 1]) - 5.0
        z = Ad @ z + Bd[:, 0] * u
    from msplab.platform.metrics import best_delay

    fit = best_delay(y, r, max_delay=0.4, start=2000)
    assert fit.delay == pytest.approx(tau, abs=0.002)


def test_configure_keeps_filter_state():
    # CAN-updated control variables (thesis 4.1) change the law, not the filter history
    a, b = make_controller("slmc"), make_controller("slmc")
    for k in range(5):
        a.step(0.01 * k, 0.6 + 0.001 * k, np.array([0.62]))
        b.step(0.01 * k, 0.6 + 0.001 * k, np.array([0.62]))
    a.configure(phi=320.0)
    assert a.settings.phi == 320.0
    u_a, u_b = a.step(0.05, 0.605, np.array([0.62])), b.step(0.05, 0.605, np.array([0.62]))
    assert (a.velocity, a.acceleration) == (b.velocity, b.acceleration)  # same history
    assert u_a - 5.0 - a.settings.V_hi == pytest.approx((u_b - 5.0 - b.settings.V_hi) * 250.0 / 320.0)  # V/phi


def test_register_controller(monkeypatch):
    from msplab.platform import controller as registry

    monkeypatch.setattr(registry, "_REGISTERED", {})
    registry.register_controller("closed", lambda params, **opts: SLMC.from_params(params, V=1.0, **opts))
    assert "closed" in controller_names()
    assert make_controller("closed").settings.V == 1.0
    with pytest.raises(ControllerError, match="'slmc' is already registered"):
        registry.register_controller("slmc", SLMC.from_params)


def test_lag_matched_slmc_gives_every_cylinder_the_single_actuators_lag():
    """phi_i = V c1 K_v (lag - c2/c1) inverts the lag phi/(V c1 K_v) + c2/c1 of the chapter-6
    design (phi 250): with one K_v and V = 5 V on every cylinder, phi = 250 on all three,
    where Table 7.1 has 250, 320, 200; the offsets stay Table 7.1's."""
    params = preset("thesis")
    for i, table in enumerate(params.cylinders):
        lag = make_controller("slmc-lag", params, cylinder=i)
        s = lag.settings
        assert s.phi / (s.V * s.c1 * params.linear.Kv) + s.c2 / s.c1 == pytest.approx(0.1847, abs=1e-4)
        assert s.phi == pytest.approx(250.0) and (s.V_hi, s.V_low) == (table.V_hi, table.V_low)
    with pytest.raises(ControllerError, match="chooses phi itself"):
        make_controller("slmc-lag", params, cylinder=0, phi=100.0)

# --- what mutation testing showed the tests above left open ---------------------------------


@pytest.mark.parametrize(
    "field, value, message",
    [(name, 0.0, f"SLMCSettings.{name} = 0.0") for name in ("c1", "c2", "phi", "V", "w1", "w2", "dt", "hold_band")]
    + [(name, -0.1, f"SLMCSettings.{name} = -0.1") for name in ("V_hi", "V_low", "hold_tolerance", "modified_gain")]
    + [(name, 5.5, f"SLMCSettings.{name} = 5.5: must be at most 5 V") for name in ("V", "V_hi", "V_low")]
    + [("hold_steps", 0, "hold_steps = 0"), ("hold_steps", 1.5, "hold_steps = 1.5")],
)
def test_every_setting_is_range_checked(field, value, message):
    with pytest.raises(ControllerError, match=message):
        make_controller("slmc", **{field: value})


def test_one_hold_step_is_allowed():
    ctrl = make_controller("slmc", hold_steps=1)
    out = [ctrl.step(0.01 * k, 0.6, np.array([0.6])) for k in range(3)]
    assert out[1:] == [5.0, 5.0]  # constant for more than one step: closed from the second


@pytest.mark.parametrize(
    "method, expected",
    [
        # backward difference s = (z - 1)/(T z): w (z - 1) / ((1 + wT) z - 1)
        ("backward_diff", (50 / 1.5, -50 / 1.5, -1 / 1.5)),
        # forward Euler s = (z - 1)/T: w (z - 1) / (z - 1 + wT)
        ("euler", (50.0, -50.0, -0.5)),
    ],
)
def test_other_discretisations_by_hand(method, expected):
    assert derivative_filter(50.0, 0.01, method) == pytest.approx(expected, abs=1e-12)
    # and the controller uses the method it is given, for both filters
    ctrl = make_controller("slmc", discretisation=method, reference_monitoring=False)
    ctrl.step(0.0, 0.6, 0.6)
    ctrl.step(0.01, 0.601, 0.6)
    b0, b1, _ = derivative_filter(50.0, 0.01, method)
    c0, c1_, _ = derivative_filter(100.0, 0.01, method)
    v = b0 * 0.001  # from rest: v = b0 (y - y_prev)
    assert ctrl.velocity == pytest.approx(v, rel=1e-12)
    assert ctrl.acceleration == pytest.approx(c0 * v, rel=1e-12)


def test_from_params_uses_the_given_set():
    import dataclasses

    params = preset("thesis")
    other = dataclasses.replace(
        params, linear=dataclasses.replace(params.linear, mass=2 * params.linear.mass),
        control=dataclasses.replace(params.control, V=4.0),
    )
    model = linear_model(other.linear)
    s = SLMC.from_params(other).settings
    assert s.c1 == pytest.approx(model.wn**2, rel=1e-12) and s.V == 4.0
    assert s.c1 == pytest.approx(linear_model(params.linear).wn ** 2 / 2, rel=1e-12)  # w_n^2 = k / M


def test_step_state_and_saturation():
    ctrl = make_controller("slmc", friction_function=False, reference_monitoring=False)
    assert (ctrl.sigma, ctrl.u, ctrl.held) == (0.0, 0.0, False)
    s = ctrl.settings
    ctrl.step(0.0, 0.6, 0.6)
    ctrl.step(0.01, 0.601, np.array([0.6, 0.7, 0.8]))  # a longer preview: only r[0] is read
    assert ctrl.sigma == pytest.approx(-s.c1 * (0.6 - 0.601) + s.c2 * ctrl.velocity + ctrl.acceleration, rel=1e-12)
    assert ctrl.held is False
    # far from the reference the law saturates at -V sat(.) = +-5 V: the valve at 0 and 10 V
    ctrl.reset()
    assert (ctrl.sigma, ctrl.u, ctrl.held) == (0.0, 0.0, False)
    assert ctrl.step(0.0, 1.0, 0.3) == 0.0 and ctrl.u == -5.0  # sigma / phi = 1.43
    ctrl.reset()
    assert ctrl.step(0.0, 0.3, 1.0) == 10.0 and ctrl.u == 5.0


def test_reference_monitoring_band_is_strict_and_tolerance_inclusive():
    # 6.4: |x_R - y| < 2 mm (strict); references within hold_tolerance count as the same
    band = abs(0.6 - 0.6015)
    at_band = make_controller("slmc", hold_band=band)
    out = [at_band.step(0.01 * k, 0.6015, 0.6) for k in range(12)]
    assert 5.0 not in out and at_band.held is False
    exact = make_controller("slmc", hold_tolerance=0.0)
    out = [exact.step(0.01 * k, 0.6015, 0.6) for k in range(12)]
    assert out[-1] == 5.0 and exact.held is True and exact.u == 0.0


def test_reference_error_names_the_sample_time():
    ctrl = make_controller("slmc")
    with pytest.raises(ControllerError, match=r"SLMC.step at t = 0.25 s: reference r\[0\] = nan"):
        ctrl.step(0.25, 0.6, np.array([math.nan]))


def test_lag_matched_phi_on_another_set():
    """The lag phi/(V c1 K_v) + c2/c1 is the single actuator's when phi_i = phi V_i / V
    (c1, c2 and K_v cancel), worked out by hand: on a set with its own single-actuator phi
    (123) and gain (V = 4 V), and cylinder gains 2, 5 and 4 V, phi_i = 61.5, 153.75 and 123.
    The rest of the design is that set's (its linear model's c1), with the overrides given."""
    import dataclasses

    thesis = preset("thesis")
    gains = (2.0, 5.0, 4.0)
    other = dataclasses.replace(
        thesis,
        control=dataclasses.replace(thesis.control, phi=123.0, V=4.0),
        cylinders=tuple(dataclasses.replace(c, V=v) for c, v in zip(thesis.cylinders, gains)),
        linear=dataclasses.replace(thesis.linear, mass=30.0),
    )
    c1 = linear_model(other.linear).wn ** 2
    assert c1 != pytest.approx(linear_model(thesis.linear).wn ** 2)
    for i, v in enumerate(gains):
        s = SLMC.lag_matched(other, cylinder=i, w1=33.0).settings
        assert s.phi == pytest.approx(123.0 * v / 4.0, rel=1e-12)
        assert (s.c1, s.V, s.w1) == (pytest.approx(c1, rel=1e-12), v, 33.0)
    with pytest.raises(ControllerError, match=r"^SLMC cylinder = 3"):
        SLMC.lag_matched(other, cylinder=3)
    with pytest.raises(ControllerError, match=r"^SLMC cylinder = 3"):
        SLMC.from_params(other, cylinder=3)
    with pytest.raises(ControllerError, match=r"^SLMC\.step at t = 0.02 s: measured position y = nan"):
        SLMC.from_params(other).step(0.02, math.nan, np.array([0.6]))
