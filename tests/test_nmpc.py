"""The nonlinear MPC (issue 9): RTI against IPOPT, tracking and constraints on the twin,
fallbacks, errors, and where it beats the linear MPC.

Sources: the NLP's own optimum by IPOPT (an interior-point method, no shared code with the
RTI's Gauss-Newton QP); the SLMC's delay-aligned RMS and the linear MPC's figures measured
in the same test on the same nonlinear twin (implicit Euler, stick-slip friction: neither
the NMPC's RK4 nor its smooth friction law).
"""

import math

import casadi as ca
import numpy as np
import pytest

from msplab import twin
from msplab.mpc.nonlinear_mpc import stage_theta
from msplab.platform.controller import ControllerError, make_controller
from msplab.platform.loop import run
from msplab.platform.metrics import best_delay, rms
from msplab.platform.scenarios import run_scenario

T = np.arange(400) * 0.01
SINE = 0.6 + 0.3 * np.sin(1.2 * T)


@pytest.mark.parametrize("rate_limit", [math.inf, 0.3])
def test_rti_iterated_at_a_fixed_estimate_converges_to_the_ipopt_solution(rate_limit):
    """One RTI step is one Gauss-Newton SQP step; repeated at the same estimate it must reach
    the NLP's optimum, which IPOPT (interior point, exact Hessian) finds on the same NLP
    (``problem.nlp``): from rest at mid-stroke onto a 2 rad/s sine, free and with a rate limit
    that binds on part of the horizon."""
    ctrl = make_controller("nmpc", "thesis", rate_limit=rate_limit)
    P = ctrl.problem
    z = ctrl.observer.z0.copy()
    z[0], z[4] = 0.6, 0.05
    r = 0.6 + 0.3 * np.sin(2.0 * np.arange(ctrl.preview) * 0.01)
    p = ctrl.parameters(z, r, 0.5)
    U = np.full(P.horizon, 0.5)
    first, _ = ctrl.rti(U, p)
    for _ in range(40):
        w, ok = ctrl.rti(U, p)
        assert ok
        U = w[: P.horizon]
    ipopt = ca.nlpsol("ipopt", "ipopt", P.nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-12})
    sol = ipopt(x0=np.append(np.full(P.horizon, 0.5), 0.0), p=p, lbx=P.lbx, ubx=P.ubx, lbg=P.lbg, ubg=P.ubg)
    assert ipopt.stats()["success"]
    w_ipopt = np.asarray(sol["x"]).ravel()
    np.testing.assert_allclose(w[: P.horizon], w_ipopt[: P.horizon], atol=1e-6)
    assert np.max(np.abs(first[: P.horizon] - w_ipopt[: P.horizon])) > 1e-2  # one step alone is not the optimum
    if math.isfinite(rate_limit):
        rate = np.abs(np.diff(np.r_[0.5, w_ipopt[: P.horizon]]))
        assert 3 <= np.sum(rate > rate_limit - 1e-6) < P.horizon  # some rate rows active, not all


def test_nmpc_tracks_sine_12_raw_below_the_slmc_aligned():
    """sine-1.2 on the nonlinear twin, 10 s: the NMPC's raw RMS (no shift) under the SLMC's
    delay-aligned RMS (about 4 mm, its 200 ms lag shifted out), and no lag of its own."""
    nmpc = run_scenario("sine-1.2", "nmpc", duration=10.0).summary
    slmc = run_scenario("sine-1.2", "slmc", duration=10.0).summary
    assert nmpc["axes"]["x"]["rms_mm"] < slmc["axes"]["x"]["rms_aligned_mm"]
    assert nmpc["axes"]["x"]["rms_mm"] < 0.1 * slmc["axes"]["x"]["rms_mm"]
    assert abs(nmpc["axes"]["x"]["delay_s"]) < 0.01 and nmpc["fallbacks"] == {}


def test_nmpc_beats_the_linear_mpc_at_large_valve_openings():
    """sine-2.0 (0.6 m/s peaks, the valve near full opening) on the nonlinear twin, where the
    linear model is poorest: measured 0.19-0.28 mm raw RMS for the NMPC against 0.97 mm for
    the linear MPC (README); pinned at half the MPC's, both measured here."""
    nmpc = run_scenario("sine-2.0", "nmpc", duration=10.0).summary["axes"]["x"]["rms_mm"]
    mpc = run_scenario("sine-2.0", "mpc", duration=10.0).summary["axes"]["x"]["rms_mm"]
    assert nmpc < 0.5 * mpc, (nmpc, mpc)


@pytest.mark.heavy
def test_nmpc_on_the_mismatched_plant_is_no_worse_than_the_aligned_slmc():
    """Designed on ``thesis``, run on ``mismatched`` (mass +30 %, friction x1.5, 6 bar), full
    length: the NMPC's raw RMS at or below the SLMC's delay-aligned RMS (README table: step
    18.50 against 18.77 mm, sine-1.2 0.45 against 3.58 mm). It no longer beats the linear MPC
    there: that one's EKF estimates the plant's velocity gain (17.6 and 0.54 mm), the NMPC's
    pressure EKF does not."""
    for scenario in ("step", "sine-1.2"):
        nmpc = run_scenario(scenario, "nmpc", plant_params="mismatched").summary
        slmc = run_scenario(scenario, "slmc", plant_params="mismatched").summary
        assert nmpc["axes"]["x"]["rms_mm"] <= slmc["axes"]["x"]["rms_aligned_mm"], scenario
        assert nmpc["fallbacks"] == {}


def test_stroke_margin_binds_no_worse_than_the_linear_mpc():
    """``stroke-limit`` runs the reference into both end stops: the NMPC leaves the 10 mm margin
    band by no more than the linear MPC does (measured 0.25 against 0.61 mm), and without the
    margin it tracks into the last millimetres: the constraint holds it off."""
    held = run_scenario("stroke-limit", "nmpc", duration=12.0).summary
    mpc = run_scenario("stroke-limit", "mpc", duration=12.0).summary
    free = run_scenario("stroke-limit", "nmpc", duration=12.0, stroke_margin=0.0).summary
    assert held["margin_violation_mm"] <= mpc["margin_violation_mm"]
    assert held["margin_violation_mm"] <= 3 * twin.ENCODER_STEP * 1e3
    assert free["margin_violation_mm"] > 8.0
    assert held["fallbacks"] == {} and mpc["fallbacks"] == {}


def test_deadline_falls_back_to_the_slmc_sample_for_sample():
    ctrl = make_controller("nmpc", "thesis", deadline=1e-12)
    a = run(ctrl, twin.single("thesis"), SINE[:200], x0=0.6)
    b = run(make_controller("slmc", "thesis"), twin.single("thesis"), SINE[:200], x0=0.6)
    np.testing.assert_array_equal(a.u_valve, b.u_valve)
    held = int(np.sum(a.u_valve[:, 0] == 5.0))
    assert ctrl.fallbacks["deadline"] == ctrl.solves and ctrl.solves >= 200 - held - 1


def test_failed_solves_fall_back_to_the_closed_valve():
    """One QP iteration cannot solve a QP whose active set changes: counted as ``solver``,
    each such sample's command 5 V; the next sample starts from a fresh guess."""
    ctrl = make_controller("nmpc", "thesis", fallback="closed", max_iter=1)
    res = run(ctrl, twin.single("thesis"), SINE[:150], x0=0.6)
    assert ctrl.fallbacks["solver"] > 0
    assert np.sum(res.u_valve[:, 0] == 5.0) >= ctrl.fallbacks["solver"]


def test_a_model_run_that_leaves_its_domain_is_a_failed_solve():
    """An estimate that had diverged on the mismatched plant during development (1.4 m/s at
    9 cm from the top, p_B below vacuum): the RK4 run under full opening overflows to NaN, and
    ``rti`` reports a failed solve (the controller's fallback) instead of raising in the QP."""
    ctrl = make_controller("nmpc", "thesis")
    z = np.array([1.111, 1.42, 1.06, -2.54, -1.64])
    N = ctrl.problem.horizon
    theta = np.tile(stage_theta(ctrl.actuator, ctrl.control)[:, None], (1, N))
    S = np.asarray(ctrl.problem.stage.mapaccum(N)(z[:4], np.full((1, N), 3.0), np.full((1, N), z[4]), theta))
    assert not np.isfinite(S).all()
    w, ok = ctrl.rti(np.full(N, 3.0), ctrl.parameters(z, np.full(ctrl.preview, 0.6), 0.0))
    assert not ok and np.isnan(w).all()


def test_platform_lockdown_with_nmpc_cylinders():
    """4.1's lock-down does not depend on the cylinder controller: beyond 30 degrees every
    valve is 5 V with three NMPCs too."""
    from msplab.models import kinematics
    from msplab.models.parameters import preset
    from msplab.platform.platform_controller import PlatformController

    pc = PlatformController.from_params("thesis", "nmpc")
    H = kinematics.mid_heave(preset("thesis").geometry)
    ref = np.tile([H + 0.05, 0.0, 0.0], (pc.preview, 1))
    inverse = kinematics.inverse_function()
    inside = np.array([float(v) for v in inverse(H, 0.0, math.radians(29.0))[:3]])
    outside = np.array([float(v) for v in inverse(H, 0.0, math.radians(31.0))[:3]])
    assert not np.allclose(pc.step(0.0, inside, ref), 5.0)
    np.testing.assert_array_equal(pc.step(0.01, outside, ref), np.full(3, 5.0))
    assert pc.locked


def test_bad_options_name_what_and_where():
    with pytest.raises(ControllerError, match=r"unknown NMPC options \['gain'\]"):
        make_controller("nmpc", gain=2)
    with pytest.raises(ControllerError, match="NMPCSettings.scheduled: an option of the linear MPC only"):
        make_controller("nmpc", scheduled=False)
    with pytest.raises(ControllerError, match="NMPCSettings.smoothing = 0.0 V: must be finite and > 0"):
        make_controller("nmpc", smoothing=0.0)
    with pytest.raises(ControllerError, match="PressureTuning.sigma_force = -1.0"):
        make_controller("nmpc", sigma_force=-1.0)
    with pytest.raises(ControllerError, match="NMPC cylinder = 3"):
        make_controller("nmpc", cylinder=3)
    ctrl = make_controller("nmpc")
    with pytest.raises(ControllerError, match=r"preview has 3 samples, needs 26"):
        ctrl.step(0.5, 0.6, np.full(3, 0.6))


@pytest.mark.heavy
@pytest.mark.parametrize("name", ["small", "heavy"])
def test_nmpc_on_a_foreign_plant(name, thesis):
    """The rigs of tests/plants.py, identified by msplab's pipeline (tests/test_compare_foreign.py),
    the NMPC on the nonlinear model built from that identification (plants.nonlinear_design):
    a sine of a quarter stroke at 1.2 rad/s. The NMPC's raw RMS is under the SLMC's
    delay-aligned RMS and lag-free, as the issue asks of the model-based controllers. It is
    NOT better than the linear MPC here (measured on the small rig: 1.54 mm against 0.79 mm):
    the nonlinear model's valve, friction and chamber laws are the thesis's, only scaled to
    the identified K_v and offsets, and they are not the rig's; the linear model was fitted."""
    import test_compare_foreign as foreign

    import plants

    spec = foreign.SPECS[name]
    params = foreign._identified(name, thesis)
    t = np.arange(2000) * 0.01
    ref = 0.5 * spec.stroke + 0.25 * spec.stroke * np.sin(1.2 * t)
    out = {}
    for c, design in (("slmc", params), ("nmpc", plants.nonlinear_design(spec, params, thesis))):
        ctrl = make_controller(c, design)
        y = foreign._track(ctrl, spec, ref)
        fit = best_delay(y, ref, max_delay=1.0, start=300)
        out[c] = (rms(y[300:] - ref[300:]) * 1e3, fit.rms * 1e3, fit.delay, dict(getattr(ctrl, "fallbacks", {})))
    assert out["nmpc"][0] < out["slmc"][1] and abs(out["nmpc"][2]) < 0.01, out
    assert out["nmpc"][3] == {}, out
