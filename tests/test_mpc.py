"""The EKF observer and the linear MPC (issue 9): equations, constraints, fallbacks, errors.

Comparisons with the SLMC on the nonlinear twin are in ``tests/test_compare.py``.
"""

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from msplab import twin
from msplab.models.linear import linear_model
from msplab.models.parameters import preset
from msplab.mpc.observer import GAIN_PRIOR, QUANTISATION_VARIANCE, EKF, ObserverTuning, linear_observer_model
from msplab.platform.controller import ControllerError, make_controller
from msplab.platform.loop import run
from msplab.platform.metrics import best_delay, rms

T = np.arange(1500) * 0.01
SINE = 0.6 + 0.3 * np.sin(1.2 * T)


def test_quantisation_variance_is_q_squared_over_twelve():
    # 15 pi / 128 mm = 0.36816 mm; a uniform rounding error has variance q^2 / 12 = 1.1295e-8 m^2
    assert QUANTISATION_VARIANCE == pytest.approx(0.36816e-3**2 / 12, rel=1e-4)
    assert ObserverTuning(noise_std=1e-4).R == pytest.approx(1.1295e-8 + 1e-8, rel=1e-4)


def test_observer_model_is_the_zoh_linear_model_with_an_input_offset_and_gain():
    """One sample of the augmented model with offset d and gain g equals the ZOH model driven by g u + d."""
    model = linear_model(preset("thesis").linear)
    Ad, Bd, _ = model.discrete()
    m = linear_observer_model(model)
    z = np.array([0.6, 0.1, -0.5, 0.2, 1.3])
    np.testing.assert_allclose(np.asarray(m.f(z, 0.3)).ravel()[:3], Ad @ z[:3] + Bd[:, 0] * (1.3 * 0.3 + 0.2), rtol=1e-13)
    # the offset and the gain are random walks: their predictions are themselves
    assert float(m.f(z, 0.3)[3]) == 0.2 and float(m.f(z, 0.3)[4]) == 1.3
    # Q = G diag(sigma_u^2, sigma_d^2, sigma_g^2) G^T: the offset's and the gain's own variances
    assert m.Q[3, 3] == pytest.approx(ObserverTuning().sigma_d ** 2)
    assert m.Q[4, 4] == pytest.approx(ObserverTuning().sigma_g ** 2)
    assert m.Q[2, 2] == pytest.approx((Bd[2, 0] * ObserverTuning().sigma_u) ** 2)
    # it starts at the design's gain; without the gain's random walk the gain stays there
    assert EKF(m).z[4] == 1.0 and EKF(m).P[4, 4] == pytest.approx(GAIN_PRIOR**2)
    fixed = EKF(linear_observer_model(model, ObserverTuning(sigma_g=0.0)))
    assert fixed.P[4, 4] == 0.0 and fixed.model.Q[4, 4] == 0.0


def test_ekf_step_function_equals_filterpy():
    """The CasADi predict+update (for generated C) against filterpy's EKF along a run."""
    ekf = EKF(linear_observer_model(linear_model(preset("thesis").linear)))
    step = ekf.step_function()
    rng = np.random.default_rng(3)
    ekf.step(0.6, 0.0)
    for k in range(200):
        z, P = ekf.z, ekf.P
        u, y = rng.uniform(-1, 1), 0.6 + 0.01 * math.sin(0.1 * k) + rng.normal(0, 1e-4)
        z_cg, P_cg = step(z, P, u, y)
        ekf.step(y, u)
        np.testing.assert_allclose(np.asarray(z_cg).ravel(), ekf.z, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(np.asarray(P_cg), ekf.P, rtol=1e-9, atol=1e-16)


class _ReferenceEKF(ExtendedKalmanFilter):
    """The observer as filterpy's docs write an EKF: f, F, h and H through ordinary CasADi calls
    (DM in, fresh arrays out) every sample, P0 and z0 taken from ``ekf``; the code before the
    filter was evaluated into bound arrays."""

    def __init__(self, ekf: EKF) -> None:
        self.m = ekf.model
        super().__init__(dim_x=self.m.n, dim_z=self.m.h.size1_out(0))
        self.Q, self.R, self.P0, self.z0 = self.m.Q, np.atleast_2d(self.m.R), ekf.P0, ekf.z0

    def predict_x(self, u=0.0):
        x_next, F = self.m.fF(self.x[:, 0], u)
        self.x, self.F = np.array(x_next), np.array(F)

    def reset(self, y0=None):
        self.x, self.P, self.started = self.z0.reshape(-1, 1).copy(), self.P0.copy(), False

    def step(self, y, u_prev):
        y = np.asarray(y, float).reshape(-1, 1)
        if self.started:
            self.predict(u=u_prev)
        else:
            self.x[0, 0], self.started = y[0, 0], True
        self.update(y, lambda x: np.array(self.m.hH(x[:, 0])[1]), lambda x: np.array(self.m.hH(x[:, 0])[0]))
        return self.x[:, 0].copy()


class _Recorded:
    """An observer whose estimates are kept (``estimates``), one per step."""

    def __init__(self, observer) -> None:
        self.observer, self.estimates = observer, []

    def reset(self, y0=None):
        self.observer.reset(y0)

    def step(self, y, u_prev):
        self.estimates.append(self.observer.step(y, u_prev))
        return self.estimates[-1]


@pytest.mark.parametrize("scheduled", [True, False])
def test_ekf_equals_plain_filterpy_along_a_closed_loop(scheduled):
    """The EKF (evaluated into bound arrays, its Jacobians read from them) against
    :class:`_ReferenceEKF` in the MPC on the mismatched twin: the same floating-point
    operations, so every estimate and every valve command equal bitwise (F depends on the
    position when scheduled, not otherwise)."""
    runs = []
    for reference in (False, True):
        ctrl = make_controller("mpc", "thesis", deadline=math.inf, scheduled=scheduled)
        ekf = ctrl.observer
        ctrl.observer = _Recorded(_ReferenceEKF(ekf) if reference else ekf)
        log = run(ctrl, twin.single(preset("mismatched")), SINE[:400])
        runs.append((log.u_valve, np.array(ctrl.observer.estimates)))
    (u, z), (u_ref, z_ref) = runs
    assert np.array_equal(z, z_ref) and np.array_equal(u, u_ref)
    assert np.ptp(z[:, 1]) > 0.1 and np.ptp(u) > 1.0  # the loop moved: velocity estimates and commands vary


def test_pressure_ekf_equals_plain_filterpy():
    """The pressure EKF (compiled fF; 3 measurements with the sensors) against
    :class:`_ReferenceEKF` on the same readings: equal bitwise."""
    from msplab.mpc.pressure_observer import measurement, pressure_ekf

    params = preset("thesis")
    rng = np.random.default_rng(4)
    for sensors in (False, True):
        ekf = pressure_ekf(params.actuator, params.control, sensors=sensors)
        ref = _ReferenceEKF(ekf)
        ekf.reset(), ref.reset()
        for k in range(100):
            x = 0.6 + 0.01 * math.sin(0.1 * k)
            y = measurement(x, 3.0e5 + 1e3 * k, 2.5e5) if sensors else x
            u = rng.uniform(-1, 1)
            assert np.array_equal(ekf.step(y, u), ref.step(y, u)), k
        assert np.array_equal(ekf.P, ref.P)


def test_ekf_recovers_an_input_offset_on_the_linear_model():
    """A plant that is the design model with a constant 0.2 V input offset: the offset state
    converges to 0.2 V (it is observable through the velocity it causes)."""
    model = linear_model(preset("thesis").linear)
    Ad, Bd, _ = model.discrete()
    ekf = EKF(linear_observer_model(model))
    s = np.array([0.6, 0.0, 0.0])
    for k in range(400):
        y = round(s[0] / twin.ENCODER_STEP) * twin.ENCODER_STEP
        ekf.step(y, 0.1 * math.sin(2 * k * 0.01))
        s = Ad @ s + Bd[:, 0] * (0.1 * math.sin(2 * k * 0.01) + 0.2)
    assert ekf.z[3] == pytest.approx(0.2, abs=0.01)


@pytest.mark.parametrize("ratio", [0.6, 1.25])
def test_ekf_recovers_a_velocity_gain_on_the_linear_model(ratio):
    """A plant that is the design model with its input gain ``ratio`` times the design's K_v
    (a supply or a valve unlike the design's) and a 0.1 V offset, driven by a control that
    keeps changing: the gain state converges to the ratio and the offset to 0.1 V, each
    within three of its own reported standard deviations and to a tenth of its initial
    error (the states are observable through the velocity the changing control makes)."""
    model = linear_model(preset("thesis").linear)
    Ad, Bd, _ = model.discrete()
    ekf = EKF(linear_observer_model(model))
    s = np.array([0.6, 0.0, 0.0])
    for k in range(1000):
        u = 0.5 * math.sin(3 * k * 0.01) + 0.3 * math.copysign(1.0, math.sin(0.7 * k * 0.01))
        y = round(s[0] / twin.ENCODER_STEP) * twin.ENCODER_STEP
        ekf.step(y, u)
        s = Ad @ s + Bd[:, 0] * (ratio * u + 0.1)
    sd_g, sd_d = math.sqrt(ekf.P[4, 4]), math.sqrt(ekf.P[3, 3])
    assert abs(ekf.z[4] - ratio) < min(3 * sd_g, 0.1 * abs(1.0 - ratio)), (ekf.z[4], sd_g)
    assert abs(ekf.z[3] - 0.1) < min(3 * sd_d, 0.1 * 0.1), (ekf.z[3], sd_d)


def test_mpc_tracks_without_lag_on_its_own_linear_model():
    """On the design model itself (ZOH, quantised encoder), with the preview, the MPC's error
    is at the encoder's scale and its delay under one sample: what the preview buys. The
    SLMC on the same plant lags by phi/(V c1 K_v) + c2/c1 = 185 ms (test_slmc)."""
    params = preset("thesis")
    model = linear_model(params.linear)
    Ad, Bd, _ = model.discrete()
    ctrl = make_controller("mpc", params, reference_monitoring=False, deadline=math.inf, scheduled=False)
    r = np.concatenate([SINE, np.repeat(SINE[-1:], ctrl.preview)])
    s, y = np.array([SINE[0], 0.0, 0.0]), np.empty(T.size)
    for k in range(T.size):
        y[k] = round(s[0] / twin.ENCODER_STEP) * twin.ENCODER_STEP
        uv = ctrl.step(T[k], y[k], r[k : k + ctrl.preview])
        s = Ad @ s + Bd[:, 0] * ctrl.u
        assert uv == pytest.approx(5.0 + ctrl.u + (ctrl.control.V_hi if ctrl.u > 0 else -ctrl.control.V_low if ctrl.u < 0 else 0))
    assert rms(y[300:] - SINE[300:]) < 2 * twin.ENCODER_STEP
    assert best_delay(y, SINE, max_delay=0.3, start=300).delay < 0.01


def _rate_limited_run(rate_limit):
    ctrl = make_controller("mpc", "thesis", rate_limit=rate_limit, deadline=math.inf)
    ref = 0.6 + 0.3 * np.sin(2.0 * T[:800])
    result = run(ctrl, twin.single("thesis"), ref, x0=0.6)
    return ctrl, result


def test_rate_limit_binds_and_holds():
    """sine-2.0 needs about 0.02 V per sample of control change; a 0.01 V limit must hold on
    every sample and change the commands (an unconstrained law clipped to the valve range
    would not respect it)."""
    limited, a = _rate_limited_run(0.01)
    free, b = _rate_limited_run(math.inf)
    assert limited.fallbacks == {} and free.fallbacks == {}
    from msplab.models.friction_function import to_control

    cyl = limited.control
    moving = (a.u_valve[:, 0] != 5.0)
    u = to_control(np.where(moving, a.u_valve[:, 0], 5.0), cyl.V_hi, cyl.V_low)
    du = np.abs(np.diff(u))[moving[1:] & moving[:-1]]
    assert du.max() <= 0.01 + 1e-9
    u_free = to_control(np.where(b.u_valve[:, 0] != 5.0, b.u_valve[:, 0], 5.0), cyl.V_hi, cyl.V_low)
    assert np.abs(np.diff(u_free)).max() > 0.02  # without it the same scenario moves faster
    assert np.max(np.abs(a.u_valve - b.u_valve)) > 0.05


def test_deadline_falls_back_to_the_slmc_sample_for_sample():
    """A budget no solve can meet: every sample's command is the SLMC's, counted."""
    ctrl = make_controller("mpc", "thesis", deadline=1e-12)
    slmc = make_controller("slmc", "thesis")
    a = run(ctrl, twin.single("thesis"), SINE[:400], x0=0.6)
    b = run(slmc, twin.single("thesis"), SINE[:400], x0=0.6)
    np.testing.assert_array_equal(a.u_valve, b.u_valve)
    held = int(np.sum(a.u_valve[:, 0] == 5.0))
    assert ctrl.fallbacks["deadline"] == ctrl.solves and ctrl.solves >= 400 - held - 1


def test_closed_fallback_and_failed_solves():
    """fallback='closed' gives 5 V when the QP solver fails (one allowed iteration cannot
    solve a QP whose active set changes)."""
    ctrl = make_controller("mpc", "thesis", fallback="closed", max_iter=1, deadline=math.inf)
    res = run(ctrl, twin.single("thesis"), SINE[:200], x0=0.6)
    assert ctrl.fallbacks["solver"] > 0
    assert np.sum(res.u_valve[:, 0] == 5.0) >= ctrl.fallbacks["solver"]


def test_bad_input_names_what_and_where():
    ctrl = make_controller("mpc")
    r = np.full(ctrl.preview, 0.6)
    with pytest.raises(ControllerError, match=r"t = 0.5 s: measured position y = nan"):
        ctrl.step(0.5, math.nan, r)
    with pytest.raises(ControllerError, match=r"preview has 3 samples, needs 26"):
        ctrl.step(0.5, 0.6, r[:3])
    bad = r.copy()
    bad[7] = math.inf
    with pytest.raises(ControllerError, match=r"reference r\[7\] = inf"):
        ctrl.step(0.5, 0.6, bad)
    with pytest.raises(ControllerError, match=r"unknown MPC options \['gain'\]"):
        make_controller("mpc", gain=2)
    with pytest.raises(ControllerError, match="MPCSettings.solver = 'ipopt': allowed daqp"):
        make_controller("mpc", solver="ipopt")
    with pytest.raises(ControllerError, match="MPC cylinder = 3"):
        make_controller("mpc", cylinder=3)
    # the failed calls left the controller as it was: its first step still initialises the EKF
    assert ctrl.solves == 0


def test_platform_lockdown_with_mpc_cylinders():
    """4.1's lock-down does not depend on the cylinder controller: with three MPCs, beyond
    30 degrees every valve is 5 V, and tracking resumes inside."""
    from msplab.models import kinematics
    from msplab.platform.platform_controller import PlatformController

    pc = PlatformController.from_params("thesis", "mpc")
    H = kinematics.mid_heave(preset("thesis").geometry)
    ref = np.tile([H + 0.05, 0.0, 0.0], (pc.preview, 1))

    inside = _strokes(H, 0.0, math.radians(29.0))
    outside = _strokes(H, 0.0, math.radians(31.0))
    assert not np.allclose(pc.step(0.0, inside, ref), 5.0)
    for k in range(5):
        np.testing.assert_array_equal(pc.step(0.01 * (k + 1), outside, ref), np.full(3, 5.0))
        assert pc.locked
    assert not np.allclose(pc.step(0.06, inside, ref), 5.0) and pc.lockdowns == 1


def _strokes(heave, pitch, roll):
    """Strokes without the inverse's workspace checks (to reach beyond the lock-down)."""
    from msplab.models import kinematics

    return np.array([float(v) for v in kinematics.inverse_function()(heave, pitch, roll)[:3]])


def test_lqr_limit_of_the_unconstrained_mpc():
    """Without active constraints the MPC is a linear law u = -K z + sum F_j r_j + G u_prev.
    Its QP solution at two states must then differ by exactly K (z_a - z_b): superposition,
    checked at states far from every bound (with the spring fixed at its mid-stroke value and
    the gain at a fixed estimate: the law is not linear in the scheduled position nor in the gain)."""
    ctrl = make_controller("mpc", deadline=math.inf, scheduled=False)
    r = np.full(ctrl.preview, 0.6)
    z0 = np.array([0.6, 0.0, 0.0, 0.0, 0.8])
    dz = np.array([1e-3, 0.01, 0.05, 0.01, 0.0])
    U0, ok0, _ = ctrl.solve(z0, r, 0.0)
    Ua, oka, _ = ctrl.solve(z0 + dz, r, 0.0)
    Ub, okb, _ = ctrl.solve(z0 + 2 * dz, r, 0.0)
    assert ok0 and oka and okb
    np.testing.assert_allclose(Ub - Ua, Ua - U0, atol=1e-9)


def test_the_qp_at_a_gain_is_the_design_qp_in_the_control_the_plant_feels():
    """With the rate and input weights on g u, the QP at gain g is the design's QP in w = g u:
    away from every bound its controls times g equal the controls at g = 1 (to the solver's
    precision). Beyond GAIN_RANGE the gain is clipped: an estimate of 0.1 gives the controls of 0.4."""
    from msplab.mpc.linear_mpc import GAIN_RANGE

    ctrl = make_controller("mpc", deadline=math.inf)
    r = 0.6 + 0.02 * np.sin(np.arange(ctrl.preview) * 0.1)
    z = np.array([0.6, 0.05, 0.2, 0.01, 1.0])
    U1, ok1, _ = ctrl.solve(z, r, 0.05)
    for g in (0.5, 1.5):
        Ug, okg, _ = ctrl.solve(np.append(z[:4], g), r, 0.05 / g)
        lo, hi = ctrl.problem.lbx[:-1], ctrl.problem.ubx[:-1]
        assert ok1 and okg and np.all((Ug[:-1] > lo + 0.5) & (Ug[:-1] < hi - 0.5))  # far from the valve's bounds
        np.testing.assert_allclose(g * Ug[:-1], U1[:-1], atol=1e-9)
    assert GAIN_RANGE == pytest.approx((0.4, 1.6))
    low, _, _ = ctrl.solve(np.append(z[:4], 0.1), r, 0.05)
    floor, _, _ = ctrl.solve(np.append(z[:4], 0.4), r, 0.05)
    np.testing.assert_allclose(low, floor, rtol=0, atol=1e-12)
    assert np.max(np.abs(floor - U1)) > 0.1


def test_stroke_margin_binds_and_holds_on_the_stroke_limit_scenario():
    """``stroke-limit`` asks for the end stops (0.6 +- 0.6 m). The MPC's stroke constraint
    (10 mm margin, kinematics.STROKE_MARGIN) keeps the measured stroke within three encoder
    counts of the margin band; the same MPC with a zero margin tracks into the last
    millimetres, so it is the constraint, not the input bounds, that holds the piston off."""
    from msplab.platform.scenarios import run_scenario

    held = run_scenario("stroke-limit", "mpc", duration=12.0)
    free = run_scenario("stroke-limit", "mpc", duration=12.0, stroke_margin=0.0)
    assert held.summary["margin_violation_mm"] <= 3 * twin.ENCODER_STEP * 1e3
    assert free.summary["margin_violation_mm"] > 8.0
    assert held.summary["fallbacks"] == {}


def test_qp_through_bound_arrays_equals_an_ordinary_call():
    # LinearMPC.solve evaluates the QP into bound arrays (compiled.BufferedCall, CasADi's
    # Function.buffer): the same compiled evaluation as a plain call, so equal bitwise
    import casadi as ca

    ctrl = make_controller("mpc", "thesis")
    P = ctrl.problem
    z = np.array([0.55, 0.3, -1.5, 0.04, 0.8])
    r = 0.6 + 0.1 * np.sin(np.arange(P.horizon + 1) * 0.05)
    U, ok, _ = ctrl.solve(z, r, 0.2)
    p = np.concatenate([z, r[1:], [0.2]])
    zeros_x, zeros_g = ca.DM.zeros(P.lbx.size), ca.DM.zeros(P.lbg.size)
    ref = P.solver.call([zeros_x, ca.DM(p), ca.DM(P.lbx), ca.DM(P.ubx), ca.DM(P.lbg), ca.DM(P.ubg), zeros_x, zeros_g])[0]
    assert ok and ctrl._qp.return_code == 0
    assert np.array_equal(U, ref.full().ravel())
