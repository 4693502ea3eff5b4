"""K_v from step logs (5.25) on logs written here, whose answers are known by construction.

:func:`step_log` holds the valve at each given voltage with rests at 5 V between; during a hold
the piston's velocity approaches v with time constant tau (x = x0 + v (t - tau (1 - e^(-t/tau)))),
read by the encoder (15 pi / 128 mm counts). So each hold's steady velocity is v, K_v per step
is v / u with u the control input of fig. 5.10, and a K_v(u) = a + b u design gives
K_v(0.5 V) = a + b / 2 exactly.
"""

import math

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import curve_fit

from msplab.identification import steps as st
from msplab.identification.logs import Log, LogError
from msplab.twin import ENCODER_STEP

V_HI, V_LOW = 0.6, 0.7


def step_log(holds, rest=0.5, tau=0.05, x0=0.6, quantise=True, source="steps"):
    """``holds``: (u_valve V, seconds, velocity m/s) each, a rest of ``rest`` s at 5 V after each."""
    u, x, pos = [np.full(int(round(rest / 0.01)), 5.0)], [np.full(int(round(rest / 0.01)), x0)], x0
    for u_valve, seconds, v in holds:
        t = np.arange(1, int(round(seconds / 0.01)) + 1) * 0.01
        path = pos + v * (t - tau * (1 - np.exp(-t / tau)))
        u += [np.full(len(t), u_valve), np.full(int(round(rest / 0.01)), 5.0)]
        pos = path[-1]
        x += [path, np.full(int(round(rest / 0.01)), pos)]
    u, x = np.concatenate(u), np.concatenate(x)
    x = np.round(x / ENCODER_STEP) * ENCODER_STEP if quantise else x
    return Log(t=np.arange(len(u)) * 0.01, u_valve=u[:, None], x=x[:, None], source=source)


def kv_design(u, a, b):
    """Velocity of a step of control input ``u`` (V) when K_v(u) = a + b |u|."""
    return (a + b * abs(u)) * u


def _holds(us, a=0.6, b=0.1, seconds=0.8):
    out = []
    for u in us:
        u_valve = 5.0 + u + V_HI if u > 0 else 5.0 + u - V_LOW
        out.append((u_valve, seconds, kv_design(u, a, b)))
    return out


def test_segment_holds_and_their_lengths():
    log = step_log([(6.0, 1.0, 0.05), (4.0, 0.1, -0.05), (6.5, 0.3, 0.05)])
    steps = st.segment_steps(log)
    assert [(s.u_valve, s.stop - s.start) for s in steps] == [(6.0, 100), (4.0, 10), (6.5, 30)]
    assert [s.status for s in steps] == ["", "too short", ""]
    assert steps[0].start == 50 and steps[0].t0 == pytest.approx(0.5)
    assert [s.direction for s in steps] == ["ext", "ret", "ext"]
    # A change of level without a rest between starts a new step; 1 mV apart is one level.
    u = np.r_[np.full(50, 5.0), np.full(30, 6.0), np.full(30, 6.0005), np.full(30, 6.5), np.full(50, 5.0)]
    log = Log(t=np.arange(len(u)) * 0.01, u_valve=u[:, None], x=np.full((len(u), 1), 0.6))
    assert [(s.start, s.stop) for s in st.segment_steps(log)] == [(50, 110), (110, 140)]
    # A 5.0005 V hold is at rest (within LEVEL_TOLERANCE = 1 mV).
    u = np.r_[np.full(50, 5.0005), np.full(30, 6.0), np.full(50, 5.0)]
    log = Log(t=np.arange(len(u)) * 0.01, u_valve=u[:, None], x=np.full((len(u), 1), 0.6))
    assert [(s.start, s.stop) for s in st.segment_steps(log)] == [(50, 80)]


def test_not_a_step_log():
    rng = np.random.default_rng(0)
    u = 5.0 + rng.uniform(-1, 1, 500)
    log = Log(t=np.arange(500) * 0.01, u_valve=u[:, None], x=np.full((500, 1), 0.6), source="rand")
    with pytest.raises(LogError, match=r"rand: not a step log: the valve rests at 5 V in 0\.\d % of the samples"):
        st.segment_steps(log)
    # 5 % at rest is enough to be read; no hold of 0.2 s is not.
    u = np.r_[np.full(25, 5.0), 5.0 + 0.5 * np.sign(np.sin(np.arange(475)))]
    log = Log(t=np.arange(500) * 0.01, u_valve=u[:, None], x=np.full((500, 1), 0.6), source="fast")
    with pytest.raises(LogError, match=r"fast: not a step log: \d+ valve holds away from 5 V, the longest 0.0\d s"):
        st.segment_steps(log)
    u = np.r_[np.full(24, 5.0), np.full(476, 6.0)]
    log = Log(t=np.arange(500) * 0.01, u_valve=u[:, None], x=np.full((500, 1), 0.6), source="few")
    with pytest.raises(LogError, match="rests at 5 V in 4.8 %"):
        st.segment_steps(log)
    u = np.r_[np.full(50, 4.0), np.full(20, 6.0), np.full(430, 4.0)]
    log = Log(t=np.arange(500) * 0.01, u_valve=u[:, None], x=np.full((500, 1), 0.6))
    assert len(st.segment_steps(log, rest=4.0)) == 1
    # A hold of exactly 0.2 s (20 samples) is a step.
    u = np.r_[np.full(50, 5.0), np.full(20, 6.0), np.full(50, 5.0)]
    log = Log(t=np.arange(120) * 0.01, u_valve=u[:, None], x=np.full((120, 1), 0.6))
    assert st.segment_steps(log)[0].status == ""


def test_steady_window_after_the_transient():
    # tau = 0.1 s: the slopes of the thirds agree within 1 % once e^(-t/tau) is well under 1 %.
    log = step_log([(6.0, 2.0, 0.08)], tau=0.1, quantise=False)
    t, y = log.t[50:250], log.x[50:250, 0]
    first, v, s, resid = st.steady_window(t, y, 1.2)
    assert first % 5 == 0 and 0.2 <= first * 0.01 <= 0.8
    # The window's own rule: its thirds agree to STEADY_CHANGE (1 %) of the velocity, so the
    # transient's tail biases v by less than that; the error floor is the encoder's count / sqrt 12.
    assert v == pytest.approx(0.08, rel=st.STEADY_CHANGE) and 0 < s < 1e-3
    assert len(resid) == 200 - first
    # Quantised: the same bound plus 4 of its standard errors.
    log = step_log([(6.0, 2.0, 0.08)], tau=0.1)
    first, v, s, _ = st.steady_window(log.t[50:250], log.x[50:250, 0], 1.2)
    assert abs(v - 0.08) < st.STEADY_CHANGE * 0.08 + 4 * s


def test_steady_window_refusals():
    t = np.arange(100) * 0.01
    # 7 counts of travel: not moving; steady travel but below 8 counts over the window: not moving.
    assert st.steady_window(t, 0.6 + 7 * ENCODER_STEP * t, 1.2) == "not moving"
    assert st.steady_window(t, 0.6 + 8.5 * ENCODER_STEP * t / t[-1], 1.2) != "not moving"
    # Constant acceleration: the thirds' slopes never agree.
    assert st.steady_window(t, 0.6 + 0.5 * t**2, 1.2) == "not steady"
    # Too few samples (under MIN_STEADY = 0.3 s) between the start and the stop margin.
    assert st.steady_window(t[:25], 0.6 + 0.1 * t[:25], 1.2) == "not steady"
    # Running into the end stop: only the samples before 97 % of the stroke are used.
    y = np.minimum(1.1 + 0.1 * t, 1.2)
    out = st.steady_window(t, y, 1.2)
    assert out[1] == pytest.approx(0.1, rel=1e-9) and len(out[3]) == int(np.ceil((0.97 * 1.2 - 1.1) / 0.1 / 0.01)) - out[0]
    y = np.maximum(0.1 - 0.1 * t, 0.0)
    assert st.steady_window(t, y, 1.2)[1] == pytest.approx(-0.1, rel=1e-9)


def test_offset_from_the_slowest_steps():
    # A line through the three slowest: v = 0.2 (du - 0.65), so 2.5 cm/s at du = 0.775 V.
    du = np.array([0.9, 0.7, 1.5, 0.8])
    v = 0.2 * (du - 0.65)
    assert st.offset_from_steps(du, v) == pytest.approx(0.775, abs=1e-12)
    assert st.offset_from_steps(du, v, threshold=0.01) == pytest.approx(0.7, abs=1e-12)
    # Two steps: the line through both.
    assert st.offset_from_steps(du[:2], v[:2]) == pytest.approx(0.775, abs=1e-12)
    with pytest.raises(ValueError, match="1 moving step"):
        st.offset_from_steps(du[:1], v[:1])
    with pytest.raises(ValueError, match="does not grow"):
        st.offset_from_steps(du, 1.0 - v)


def test_kv_curve_at_half_a_volt():
    us = [0.3, -0.3, 0.6, -0.6, 0.9, -0.9, 1.2, -1.2]
    report = st.fit_steps(step_log(_holds(us, a=0.6, b=0.1), x0=0.3), V_HI, V_LOW)
    e, s = report.estimates, report.std
    assert report.method == "step" and report.extra["steps_steady"] == 8 and report.extra["steps_total"] == 8
    assert list(e) == ["Kv", "Kv_ext_mean", "Kv_ext", "Kv_ret_mean", "Kv_ret"]
    # K_v(0.5) = 0.6 + 0.1 x 0.5 = 0.65 each way; the per-step mean over 0.3-1.2 V: 0.6 + 0.1 x 0.75.
    for d in ("ext", "ret"):
        assert abs(e[f"Kv_{d}"] - 0.65) < 4 * s[f"Kv_{d}"] + 1e-3, d
        assert e[f"Kv_{d}_mean"] == pytest.approx(0.675, abs=2e-3)
        assert s[f"Kv_{d}_mean"] == pytest.approx(np.std([0.63, 0.66, 0.69, 0.72], ddof=1), rel=0.05)
        curve = report.extra["Kv_curve"][d]
        assert curve["slope_per_V"] == pytest.approx(0.1, abs=5e-3) and curve["at_0V"] == pytest.approx(0.6, abs=5e-3)
        assert curve["u_range_V"] == pytest.approx([0.3, 1.2], abs=1e-9)
    assert e["Kv"] == pytest.approx(0.5 * (e["Kv_ext"] + e["Kv_ret"]))
    assert s["Kv"] == pytest.approx(0.5 * np.hypot(s["Kv_ext"], s["Kv_ret"]))
    assert report.extra["offsets_used"] == {"V_hi": V_HI, "V_low": V_LOW}
    # straight-line responses fix no slow mode, so a direction may fall back to its window means
    # (steps.approach_fit), and says so; nothing else is warned of
    assert all("is read from the windows' mean velocities" in w for w in report.warnings), report.warnings
    assert report.problems == [] and report.identified
    assert report.fit_percent > 99.0  # straight lines read through whole encoder counts
    first = report.extra["steps"][0]
    assert first["status"] == "steady" and first["u_valve_V"] == pytest.approx(5.9) and first["u"] == pytest.approx(0.3)
    assert first["Kv"] == pytest.approx(0.63, abs=2e-3) and first["duration_s"] == pytest.approx(0.8)
    assert first["t0_s"] == pytest.approx(0.5) and 0.05 <= first["steady_from_s"] <= 1.0
    assert report.extra["steps"][1]["u"] == pytest.approx(-0.3)


@pytest.mark.filterwarnings("error")  # one step in a direction: no spread computed, so no numpy warning of 0 degrees of freedom
def test_few_steps_give_their_mean():
    report = st.fit_steps(step_log(_holds([0.5, -0.5, 0.5], a=0.6, b=0.0)), V_HI, V_LOW)
    e, s = report.estimates, report.std
    assert e["Kv_ext"] == pytest.approx(0.6, abs=2e-3) and e["Kv_ret"] == pytest.approx(0.6, abs=2e-3)
    assert "1 steady ret step(s) over 0.00 V of opening: K_v_ret is their mean, not a curve" in report.warnings
    assert "2 steady ext step(s) over 0.00 V of opening: K_v_ext is their mean, not a curve" in report.warnings
    assert np.isnan(s["Kv_ret_mean"]) and s["Kv_ret"] > 0 and s["Kv_ext"] > 0
    assert report.extra["Kv_curve"] == {}


def test_offsets_read_off_the_steps():
    # v = 0.4 (du - 0.55) extending: 2.5 cm/s at du = 0.55 + 0.025 / 0.4 = 0.6125 V.
    holds = [(5.0 + du, 1.5, 0.4 * (du - 0.55)) for du in (0.62, 0.66, 0.7, 0.9, 1.1)]
    holds += [(5.0 - du, 1.5, -0.3 * (du - 0.6)) for du in (0.66, 0.7, 0.75, 0.9, 1.2)]
    report = st.fit_steps(step_log(holds, x0=0.4))
    e = report.estimates
    assert e["V_hi"] == pytest.approx(0.6125, abs=3e-3) and e["V_low"] == pytest.approx(0.6 + 0.025 / 0.3, abs=3e-3)
    assert np.isnan(report.std["V_hi"]) and report.extra["offsets_used"]["V_hi"] == e["V_hi"]
    assert report.problems == []
    # The slowest steps three times 2.5 cm/s: an extrapolation, reported as a problem.
    fast = [(5.0 + du, 1.0, 0.4 * (du - 0.3)) for du in (0.6, 0.7, 0.8, 1.0)] + [(4.0, 1.0, -0.1), (3.8, 1.0, -0.14)]
    report = st.fit_steps(step_log(fast, x0=0.4), V_low=V_LOW)
    assert len(report.problems) == 1 and report.problems[0].startswith("V_hi = ")
    assert "extrapolated from steps no slower than 0.120 m/s" in report.problems[0] and not report.identified


def test_skipped_steps_and_missing_directions():
    holds = _holds([0.5, 0.8, 1.1], a=0.3)
    holds.insert(1, (5.0 + V_HI + 0.5, 0.8, 0.0))  # inside the dead band: not moving, not warned
    report = st.fit_steps(step_log(holds, x0=0.2), V_HI, V_LOW)
    statuses = [s["status"] for s in report.extra["steps"]]
    assert statuses == ["steady", "not moving", "steady", "steady"]
    assert not any("skipped" in w for w in report.warnings)
    assert "no steady ret step opens the valve 0.15 V past V_low: K_v_ret not identified" in report.warnings
    assert "Kv_ret" not in report.estimates and report.estimates["Kv"] == report.estimates["Kv_ext"]
    assert report.std["Kv"] == pytest.approx(report.std["Kv_ext"])
    # A step too small past its offset (u < 0.15 V) is left out of the curve, with a warning if alone.
    report = st.fit_steps(step_log(_holds([0.5, 0.8, 1.1, -0.1], a=0.3), x0=0.2), V_HI, V_LOW)
    assert "no steady ret step opens the valve 0.15 V past V_low: K_v_ret not identified" in report.warnings
    # Offsets wrong the other way round: the ret steps' u has the wrong sign, K_v NaN.
    with pytest.raises(LogError, match=r"steps: none of 2 steps gave K_v \(steady\): nothing to fit"):
        st.fit_steps(step_log(_holds([0.3, -0.3])), 1.5, 1.5)
    # Too short to be steady: named in the warnings.
    report = st.fit_steps(step_log(_holds([0.5, -0.8, 1.1]) + [(6.5, 0.25, 0.3)]), V_HI, V_LOW)
    assert any(w.startswith("step at t = ") and w.endswith("V skipped: not steady") for w in report.warnings)
    report = st.fit_steps(step_log(_holds([0.5, -0.8, 1.1]) + [(6.5, 0.1, 0.3)]), V_HI, V_LOW)
    assert any(w.endswith("skipped: too short") for w in report.warnings)
    # Reading the offset needs two moving steps in the direction.
    report = st.fit_steps(step_log(_holds([0.5, -0.5, 0.8, 1.1], a=0.3), x0=0.3), V_hi=V_HI)
    assert "V_low not read off the steps: 1 moving step(s): need two to place the 2.5 cm/s offset" in report.warnings


def test_step_dict_and_window_start():
    report = st.fit_steps(step_log(_holds([0.5, -0.5, 0.8, -0.8]) + [(5.0 + V_HI + 0.5, 0.8, 0.0)], x0=0.4), V_HI, V_LOW)
    first, still = report.extra["steps"][0], report.extra["steps"][-1]
    assert first["velocity"] == pytest.approx(0.65 * 0.5, rel=st.STEADY_CHANGE) and 0 < first["velocity_std"] < 1e-3
    # tau = 50 ms: steady well within 10 tau of the switch, long before the hold ends (0.8 s).
    assert first["steady_from_s"] < 0.5
    assert still["status"] == "not moving" and still["velocity"] is None and still["steady_from_s"] is None
    assert still["Kv"] is None and still["u"] is None


def test_offset_line_through_the_three_slowest_only():
    du = np.array([0.9, 0.7, 1.5, 0.8])
    v = 0.2 * (du - 0.65)
    v[2] = 0.3  # the fastest off the line (saturating): not used
    assert st.offset_from_steps(du, v) == pytest.approx(0.775, abs=1e-12)
    with pytest.raises(ValueError, match="does not grow"):
        st.offset_from_steps(du[:3], np.full(3, 0.05))


def test_fit_steps_options_reach_their_readers():
    # A log resting at 4 V: segmented about 4 V.
    u = np.r_[np.full(50, 4.0), np.full(80, 5.5), np.full(50, 4.0)]
    t = np.arange(len(u)) * 0.01
    x = 0.5 + 0.1 * np.clip(t - 0.5, 0, 0.8)
    x = np.round(x / ENCODER_STEP) * ENCODER_STEP
    report = st.fit_steps(Log(t=t, u_valve=u[:, None], x=x[:, None]), V_hi=0.5, V_low=0.5, rest=4.0)
    assert report.estimates["Kv_ext"] == pytest.approx(0.1 / 1.0, rel=0.02)
    # Default stroke 1.2 m (Table B.1): a step into the extended stop is read before 97 % of it.
    hold = step_log([(6.1, 1.2, 0.3)], x0=0.9, quantise=False)
    x = np.minimum(hold.x[:, 0], 1.2)
    report = st.fit_steps(Log(t=hold.t, u_valve=hold.u_valve, x=x[:, None]), V_HI, V_LOW)
    assert report.estimates["Kv_ext"] == pytest.approx(0.3 / 0.5, rel=st.STEADY_CHANGE)


def test_a_short_step_first_does_not_end_the_reading():
    holds = [(6.5, 0.1, 0.3)] + _holds([0.5, -0.5, 0.8])
    report = st.fit_steps(step_log(holds, x0=0.4), V_HI, V_LOW)
    assert [s["status"] for s in report.extra["steps"]] == ["too short", "steady", "steady", "steady"]


def test_offsets_read_from_moving_steps_only():
    # Two moving extending steps and a too-short one: the line through the two.
    holds = [(5.0 + du, 0.8, 0.4 * (du - 0.55)) for du in (0.62, 0.7)] + [(5.9, 0.1, 0.1)]
    holds += [(5.0 - du, 0.8, -0.3 * (du - 0.6)) for du in (0.7, 0.9)]
    report = st.fit_steps(step_log(holds, x0=0.4))
    assert report.estimates["V_hi"] == pytest.approx(0.6125, abs=3e-3)
    # No offset in one direction does not stop the other.
    holds = [(5.0 + 0.7, 0.8, 0.06)] + [(5.0 - du, 0.8, -0.3 * (du - 0.6)) for du in (0.7, 0.9, 1.1)]
    report = st.fit_steps(step_log(holds, x0=0.4))
    assert "V_hi" not in report.estimates and "Kv_ret" in report.estimates


def test_line_error_with_its_encoder_floor():
    t = np.arange(40) * 0.01
    sxx = np.sum((t - t.mean()) ** 2)
    # Noise-free: the residual variance is floored at one count^2 / 12 (the quantisation's).
    _, se, _ = st._line(t, 0.5 + 0.1 * t)
    assert se == pytest.approx(np.sqrt(ENCODER_STEP**2 / 12 / sxx), rel=1e-9)
    # Noisier than a count: SSR / (n - 2).
    y = 0.5 + 0.1 * t + 2e-3 * (-1.0) ** np.arange(40)
    slope, se, resid = st._line(t, y)
    assert se == pytest.approx(np.sqrt(np.dot(resid, resid) / 38 / sxx), rel=1e-9)


def test_window_rules_at_their_limits():
    t = np.arange(100) * 0.01
    # Exactly MIN_STEADY (30 samples) of steady motion is a window.
    assert st.steady_window(t[:30], 0.5 + 0.1 * t[:30], 1.2)[0] == 0
    # Out and back within 8 counts: not moving (whatever the motion between).
    assert st.steady_window(t, 0.6 + 0.02 * np.sin(np.pi * t / t[-1]), 1.2) == "not moving"
    # A jump of 12 counts then a creep of 12 counts/s for 0.6 s (7 counts): not moving, from
    # any start time (here 10 s into a log).
    tt = 10.0 + np.arange(70) * 0.01
    y = 0.6 + ENCODER_STEP * np.where(tt < 10.1, 120 * (tt - 10.0), 12 + 12 * (tt - 10.1))
    assert st.steady_window(tt, y, 1.2) == "not moving"
    # At 50 Hz the shortest window is 15 samples: a 0.4 s steady hold (20 samples) is read.
    t50 = np.arange(20) * 0.02
    assert st.steady_window(t50, 0.5 + 0.1 * t50, 1.2)[1] == pytest.approx(0.1, rel=1e-9)
    # Retracting into the stop: only the samples above 3 % of the stroke (36 mm).
    y = np.maximum(0.1005 - 0.1 * t, 0.0)  # above 36 mm until t = 0.645 s: samples 0-64
    out = st.steady_window(t, y, 1.2)
    assert len(out[3]) == 65 - out[0]


def test_segments_at_the_ends_of_the_log():
    # A log that starts and ends inside a hold: both holds are steps.
    u = np.r_[np.full(30, 6.0), np.full(50, 5.0), np.full(30, 4.0)]
    log = Log(t=np.arange(110) * 0.01, u_valve=u[:, None], x=np.full((110, 1), 0.6))
    assert [(s.start, s.stop) for s in st.segment_steps(log)] == [(0, 30), (80, 110)]
    # Exactly 5 % at rest is enough to be read as a step log.
    u = np.r_[np.full(25, 5.0), np.full(475, 6.0)]
    assert len(st.segment_steps(Log(t=np.arange(500) * 0.01, u_valve=u[:, None], x=np.full((500, 1), 0.6)))) == 1
    # Resting throughout: no hold at all.
    still = Log(t=np.arange(100) * 0.01, u_valve=np.full((100, 1), 5.0), x=np.full((100, 1), 0.6), source="rest")
    with pytest.raises(LogError, match="rest: not a step log: 0 valve holds away from 5 V, the longest 0.00 s"):
        st.segment_steps(still)


def test_direction_errors_and_curve_error_from_the_steps():
    # Extending steps too small past V_hi (u < 0.15 V), retracting ones fine: the retracting K_v stands.
    holds = _holds([0.1, -0.4, 0.1, -0.7, -1.0])
    report = st.fit_steps(step_log(holds, x0=0.8), V_HI, V_LOW)
    assert "Kv_ret" in report.estimates and "Kv_ext" not in report.estimates
    # Three steps over 0.3 V: a curve; its error at 0.5 V from the per-step K_v (polyfit's covariance).
    holds = _holds([0.3, -0.3, 0.45, -0.45, 0.6, -0.6], a=0.6, b=0.1)
    report = st.fit_steps(step_log(holds, x0=0.4), V_HI, V_LOW)
    steps = [s for s in report.extra["steps"] if s["u"] is not None and s["u"] > 0]
    coef, cov = np.polyfit([s["u"] for s in steps], [s["Kv"] for s in steps], 1, cov=True)
    g = np.array([0.5, 1.0])
    assert "ext" in report.extra["Kv_curve"]
    assert report.std["Kv_ext"] == pytest.approx(np.sqrt(g @ cov @ g), rel=1e-9)
    assert report.estimates["Kv_ext"] == pytest.approx(np.polyval(coef, 0.5), rel=1e-12)
    assert report.residuals["std"] > 0 and report.residuals["max_abs"] < 2 * ENCODER_STEP


def test_mean_of_few_steps_and_its_error():
    # Two steps each way at 0.5 and 0.55 V: their mean; the error the larger of the spread and
    # the steps' own errors (velocity_std / u), over sqrt 2.
    report = st.fit_steps(step_log(_holds([0.5, -0.5, 0.55, -0.55], a=0.6, b=0.2), x0=0.5), V_HI, V_LOW)
    for d, sign in (("ext", 1), ("ret", -1)):
        steps = [s for s in report.extra["steps"] if s["u"] is not None and np.sign(s["u"]) == sign]
        kv = np.array([s["Kv"] for s in steps])
        se = np.array([s["velocity_std"] / abs(s["u"]) for s in steps])
        assert report.estimates[f"Kv_{d}"] == pytest.approx(kv.mean(), rel=1e-12)
        assert report.std[f"Kv_{d}"] == pytest.approx(max(kv.std(ddof=1), np.sqrt(np.mean(se**2))) / np.sqrt(2), rel=1e-9)
        assert report.std[f"Kv_{d}_mean"] == pytest.approx(kv.std(ddof=1), rel=1e-9)
    # One step in a direction: its own error, no spread.
    report = st.fit_steps(step_log(_holds([0.5, -0.5, 0.55]), x0=0.5), V_HI, V_LOW)
    ret = [s for s in report.extra["steps"] if s["u"] is not None and s["u"] < 0][0]
    # the error of the velocity used: the approach fit's steady one, or the window mean's
    used = "velocity_inf_std" if report.extra["approach"]["ret"]["velocity"] == "steady" else "velocity_std"
    assert report.std["Kv_ret"] == pytest.approx(ret[used] / abs(ret["u"]), rel=1e-9)


def test_retracting_steps_alone():
    report = st.fit_steps(step_log(_holds([-0.4, -0.7, -1.0]), x0=1.0), V_HI, V_LOW)
    assert "Kv_ret" in report.estimates and report.estimates["Kv"] == report.estimates["Kv_ret"]


def _approach_position(t, c, v, b, wn, zeta, a, tau, delay):
    """``c + v h(t) + b tau (1 - e^(-t/tau))`` (m) with h the inverse Laplace transform of G(s)/s^2
    (steps.unit_response's G) by scipy.signal.residue's partial fractions, not msplab's."""
    num = np.array([(1 - a) * tau, 1.0]) * wn**2
    den = np.polymul(np.polymul([tau, 1.0], [1.0, 2 * zeta * wn, wn**2]), [1.0, 0.0, 0.0])
    r, p, _ = signal.residue(num, den)
    s = np.maximum(t - delay, 0.0)
    h, power = np.zeros(len(t), complex), 0
    for i in range(len(p)):  # residue lists a repeated pole's terms by increasing power
        power = power + 1 if i and abs(p[i] - p[i - 1]) < 1e-9 else 1
        h += r[i] * s ** (power - 1) / math.factorial(power - 1) * np.exp(p[i] * s)
    return c + v * np.where(s > 0, h.real, 0.0) + b * tau * -np.expm1(-t / tau)


def _approach_model(t_all, *p):
    """Every step's position, one after the other: (c, v, b) per step, then the shared shape."""
    n = (len(p) - len(st.SHAPE)) // 3
    t = t_all.reshape(n, -1)
    return np.concatenate([_approach_position(t[i], *p[3 * i : 3 * i + 3], *p[3 * n :]) for i in range(n)])


@pytest.mark.parametrize("noise", [0.0, 3e-4])
def test_approach_fit_is_the_least_squares_of_its_model(noise):
    # Three steps of one response (w_n 25 rad/s, zeta 0.5, a slow fraction 0.15 with tau 0.6 s,
    # 30 ms dead time), each with its start, steady velocity and carried-over slow velocity.
    shape = (25.0, 0.5, 0.15, 0.6, 0.03)
    truth = np.r_[0.3, 0.1, 0.0, 0.5, 0.2, 0.01, 0.7, 0.3, -0.005, shape]
    t = np.tile(np.arange(120) * 0.01, 3)
    y = _approach_model(t, *truth) + noise * np.random.default_rng(4).standard_normal(len(t))
    fit = st.approach_fit([(t[120 * i : 120 * (i + 1)], y[120 * i : 120 * (i + 1)]) for i in range(3)])
    # The answer and its covariance by scipy's curve_fit on the model above: J^T J with the
    # residual variance SSR / (N - 14), floored at the encoder's quantisation (count^2 / 12),
    # which a noise-free record reaches.
    floor = {"sigma": np.full(len(t), ENCODER_STEP / np.sqrt(12.0)), "absolute_sigma": True} if noise == 0 else {}
    popt, pcov = curve_fit(_approach_model, t, y, p0=truth, ftol=1e-14, xtol=1e-14, gtol=1e-14, **floor)
    se = np.sqrt(np.diag(pcov))
    got = np.r_[fit.velocity_inf, [fit.shape[k] for k in st.SHAPE]]
    got_se = np.r_[fit.velocity_inf_std, [fit.shape_std[k] for k in st.SHAPE]]
    want, want_se = np.r_[popt[1:9:3], popt[9:]], np.r_[se[1:9:3], se[9:]]
    assert np.all(np.abs(got - want) < 0.01 * want_se)
    assert got_se == pytest.approx(want_se, rel=3e-4)
    if noise == 0:
        # noise-free: the truth, to where least_squares stops (gtol 1e-8; a millionth of each
        # standard error) and a residual a millionth of the encoder's quantisation
        assert np.all(np.abs(got - np.r_[0.1, 0.2, 0.3, shape]) < 1e-6 * got_se)
        assert fit.rms < 1e-6 * ENCODER_STEP / np.sqrt(12.0)
    else:
        assert fit.rms == pytest.approx(np.sqrt(np.mean((y - _approach_model(t, *popt)) ** 2)), rel=1e-8)


def test_approach_fit_starts_where_its_docstring_says():
    # The fit has other minima (a slow mode nearly as fast as the fast one: tau of seconds traded
    # against the carried velocities b_i), so its start decides where it ends: c_i the first
    # sample, v_i the slope of the hold's second half, b_i = 0, then the shape's start. Two holds
    # that are lines of known slope in their second halves and bend in their first (so the whole
    # hold's, the first half's and an intercept all read otherwise): 0.3 + 0.2 t + 0.1 (0.5 - t)^2
    # before t = 0.5 s (first sample 0.325 m) and 0.8 - 0.15 t - 0.05 (0.3 - t)^2 before 0.3 s
    # (first sample 0.7955 m).
    holds = []
    for n, c, v, bend, knee in ((100, 0.3, 0.2, 0.1, 0.5), (60, 0.8, -0.15, -0.05, 0.3)):
        t = np.arange(n) * 0.01
        holds.append((t, c + v * t + bend * np.clip(knee - t, 0.0, None) ** 2))
    start = st._approach_start(holds)
    assert start[:6] == pytest.approx([0.325, 0.2, 0.0, 0.7955, -0.15, 0.0], abs=1e-12)
    assert np.array_equal(start[6:], st._SHAPE_START)


def _model_steps(velocities, noise, shape=(25.0, 0.5, 0.15, 0.6, 0.03), seed=5):
    """Extending steps (0.5 s rest, 1.2 s hold each) that follow the approach model exactly, with
    Gaussian noise of ``noise`` m and the encoder's counts; each step's window mean (``velocity``)
    set 10 % short of its steady velocity but the first's, set to it. (t, y, steps)."""
    rng = np.random.default_rng(seed)
    t = np.arange(len(velocities) * 170 + 50) * 0.01
    y, mine = np.full(len(t), 0.3), []
    for i, v in enumerate(velocities):
        a, b = 50 + 170 * i, 170 * (i + 1)
        y[a:b] = _approach_position(t[a:b] - t[a], y[a - 1], v, 0.0, *shape)
        y[b:] = y[b - 1]
        mine.append(st.Step(a, b, 5.0 + 0.6 + v, t[a], 0.01, velocity=v if i == 0 else 0.9 * v, velocity_std=1e-4,
                            window=(a + 40, b)))
    y = np.round((y + noise * rng.standard_normal(len(t))) / ENCODER_STEP) * ENCODER_STEP
    return t, y, mine


def test_steady_velocities_from_the_approach_fit_where_it_holds():
    shape = (25.0, 0.5, 0.15, 0.6, 0.03)
    t, y, mine = _model_steps([0.1, 0.2, 0.3], noise=0.0, shape=shape)
    warnings = []
    velocity, velocity_std, summary = st._steady_velocities(t, y, mine, "ext", warnings)
    # The fit of the holds from the switch to the end of the window (approach_fit, checked above).
    fit = st.approach_fit([(t[s.start : s.window[1]] - t[s.start], y[s.start : s.window[1]]) for s in mine])
    assert velocity_std == pytest.approx(fit.velocity_inf_std, rel=1e-12)
    assert [s.velocity_inf_std for s in mine] == pytest.approx(fit.velocity_inf_std, rel=1e-12)
    # Encoder counts only: the residual is the quantisation's (count / sqrt 12), the steady
    # velocities and the shape the model's within three standard errors.
    assert summary["velocity"] == "steady" and summary["rms_m"] < st.RESPONSE_RMS * ENCODER_STEP / np.sqrt(12.0)
    assert np.all(np.abs(velocity - [0.1, 0.2, 0.3]) < 3 * velocity_std) and [s.velocity_inf for s in mine] == list(velocity)
    for name, value in zip(st.SHAPE, shape):
        assert abs(summary["shape"][name] - value) < 3 * summary["shape_std"][name], name
    # The two steps whose window means read 10 % short are named; the first is not.
    form = (f"(slow fraction {summary['shape']['slow_fraction']:+.3f}, tau {summary['shape']['tau']:.3g} "
            f"+- {summary['shape_std']['tau']:.2g} s)")
    assert warnings == [
        f"step at t = {s.t0:.2f} s to {s.u_valve:.3f} V: window mean {s.velocity:.4f} m/s, heading to "
        f"{s.velocity_inf:.4f} +- {s.velocity_inf_std:.4f} m/s {form}: K_v rests on the extrapolation"
        for s in mine[1:]
    ]
    # Named beyond two standard errors: window means 1.5, 2.5 and 1.9 of them off (the fit does
    # not read the window means, so it is the same fit).
    for s, k in zip(mine, (1.5, -2.5, 1.9)):
        s.velocity = s.velocity_inf + k * s.velocity_inf_std
    warnings = []
    st._steady_velocities(t, y, mine, "ext", warnings)
    assert len(warnings) == 1 and warnings[0].startswith(f"step at t = {mine[1].t0:.2f} s to ")


def test_window_means_where_the_approach_fit_fails():
    # 0.5 mm of noise: the residual is about 4.5 encoder quantisations (over RESPONSE_RMS = 2).
    t, y, mine = _model_steps([0.1, 0.2, 0.3], noise=5e-4)
    warnings = []
    velocity, velocity_std, summary = st._steady_velocities(t, y, mine, "ext", warnings)
    assert summary["velocity"] == "window mean" and summary["rms_m"] == pytest.approx(5e-4, rel=0.1)
    assert list(velocity) == [s.velocity for s in mine] and list(velocity_std) == [1e-4] * 3
    assert len(warnings) == 1 and warnings[0].startswith(
        f"the ext steps' responses do not follow one linear response (rms {1e3 * summary['rms_m']:.2f} mm against "
        f"the encoder's {1e3 * ENCODER_STEP / np.sqrt(12.0):.2f} mm) (slow fraction ")
    assert warnings[0].endswith(
        ": K_v_ext is read from the windows' mean velocities, which a slow mode may leave short of steady")
    # Slow steps, encoder counts only: the residual holds, the steady velocities are not fixed
    # to STEADY_SE (2 %: the median relative standard error here is over it).
    t, y, mine = _model_steps([0.004, 0.006, 0.008], noise=0.0)
    warnings = []
    velocity, _, summary = st._steady_velocities(t, y, mine, "ret", warnings)
    relative = np.median([s.velocity_inf_std / abs(s.velocity_inf) for s in mine])
    assert relative > st.STEADY_SE and summary["rms_m"] < st.RESPONSE_RMS * ENCODER_STEP / np.sqrt(12.0)
    assert summary["velocity"] == "window mean" and list(velocity) == [s.velocity for s in mine]
    assert warnings == [
        f"the ret steps' responses do not fix their steady velocities (median standard error {100 * relative:.1f} %) "
        f"(slow fraction {summary['shape']['slow_fraction']:+.3f}, tau {summary['shape']['tau']:.3g} +- "
        f"{summary['shape_std']['tau']:.2g} s): K_v_ret is read from the windows' mean velocities, which a slow mode "
        "may leave short of steady"
    ]
    # Both: named together.
    t, y, mine = _model_steps([0.004, 0.006, 0.008], noise=5e-4)
    warnings = []
    st._steady_velocities(t, y, mine, "ret", warnings)
    assert "mm) and do not fix their steady velocities (median standard error " in warnings[0]


def test_window_floor_and_start_step_at_10_hz():
    # At 10 Hz MIN_STEADY (0.3 s) rounds to 3 samples: the floor of 6 samples holds instead, and
    # the start moves on one sample at a time (50 ms rounds to none).
    t = np.arange(6) * 0.1
    first, v, _, resid = st.steady_window(t, 0.5 + 0.1 * t, 1.2)
    assert first == 0 and v == pytest.approx(0.1, rel=1e-9) and len(resid) == 6
    assert st.steady_window(t[:5], 0.5 + 0.1 * t[:5], 1.2) == "not steady"
    # The first sample 5 cm short of the line: its third's slope is 0.6 m/s against 0.1; from the
    # next sample on the samples are the line, 7 of them.
    t = np.arange(8) * 0.1
    y = 0.5 + 0.1 * t
    y[0] -= 0.05
    first, v, _, resid = st.steady_window(t, y, 1.2)
    assert first == 1 and v == pytest.approx(0.1, rel=1e-9) and len(resid) == 7


def test_travel_and_span_to_the_last_sample():
    # 8.05 encoder counts from the first to the last of 31 samples (0.3 s): moving, and the window
    # is all of it; to the last but one sample, or from the second, it is 7.8 counts.
    t = np.arange(31) * 0.01
    y = 0.6 + 8.05 * ENCODER_STEP * t / t[-1]
    out = st.steady_window(t, y, 1.2)
    assert not isinstance(out, str), out
    first, v, _, resid = out
    assert first == 0 and len(resid) == 31 and v * t[-1] == pytest.approx(8.05 * ENCODER_STEP, rel=1e-9)


def _in_thirds(slopes, n=90, dt=0.01, y0=0.5):
    """(t s, y m) of a piecewise line at 100 Hz: the slope slopes[i] (m/s) over the i-th n/3 samples."""
    rate = np.repeat(slopes, n // 3)
    return np.arange(n) * dt, y0 + np.r_[0.0, np.cumsum(rate[1:] * dt)]


def _thirds_spread(t, y):
    """(spread of the thirds' slopes, allowance) by numpy's polyfit, each third a line to within
    the encoder's quantisation so that its slope's standard error is count / sqrt(12 Sxx)."""
    cut = [0, len(t) // 3, 2 * len(t) // 3, len(t)]
    v = np.array([np.polyfit(t[a:b], y[a:b], 1)[0] for a, b in zip(cut[:-1], cut[1:])])
    se = np.array([ENCODER_STEP / np.sqrt(12 * np.sum((t[a:b] - t[a:b].mean()) ** 2)) for a, b in zip(cut[:-1], cut[1:])])
    return np.ptp(v), st.STEADY_CHANGE * abs(v.mean()) + 2.0 * np.sqrt(np.sum(se**2))


def test_window_thirds_known_by_hand():
    se = ENCODER_STEP / np.sqrt(12 * np.sum((np.arange(30) * 0.01 - 0.145) ** 2))  # a third's slope error
    # The last third 1 % plus 2.5 of the thirds' combined standard errors faster: not steady from
    # the switch (an allowance of 3 would pass it).
    v = 0.05
    t, y = _in_thirds([v, v, v + (0.01 * v + 2.5 * np.sqrt(3) * se) / (1 - 0.01 / 3)])
    spread, allowed = _thirds_spread(t, y)
    assert spread == pytest.approx(0.01 * (v + spread / 3) + 2.5 * np.sqrt(3) * se, rel=1e-6) and spread > 1.1 * allowed
    assert st.steady_window(t, y, 1.2)[0] > 0
    # The last third twice as fast: only the start at it (0.6 s, its 30 samples) is steady; the
    # first two thirds alone would pass from the switch.
    t = np.arange(90) * 0.01
    y = 0.5 + np.where(t < 0.595, 0.1 * t, 0.06 + 0.2 * (t - 0.6))
    first, v_line, _, resid = st.steady_window(t, y, 1.2)
    assert first == 60 and v_line == pytest.approx(0.2, rel=1e-9) and len(resid) == 30
    # The first third slower by the allowance plus 0.2 mm/s, its first sample 0.5 mm low (within
    # the encoder's quantisation of its line): that sample pulls the third's slope within the
    # allowance (the thirds start at the window's first sample), so steady from the switch.
    t, y = _in_thirds([v - (0.01 * v + 2 * np.sqrt(3) * se) - 2e-4, v, v])
    y[0] -= 5e-4
    spread, allowed = _thirds_spread(t, y)
    assert spread < 0.95 * allowed
    assert st.steady_window(t, y, 1.2)[0] == 0
    # Each third the same zigzag (15 samples at 5 cm/s, 15 at 7 cm/s): the thirds' slopes are
    # equal, so steady from the switch (quarters would not be: their slopes differ).
    rate = np.tile(np.r_[np.full(15, 0.05), np.full(15, 0.07)], 3)
    t, y = np.arange(90) * 0.01, 0.5 + np.r_[0.0, np.cumsum(rate[1:] * 0.01)]
    first, v_line, _, _ = st.steady_window(t, y, 1.2)
    assert first == 0 and v_line == pytest.approx(np.polyfit(t, y, 1)[0], rel=1e-12)


STEP_KEYS = ["t0_s", "duration_s", "u_valve_V", "status", "velocity", "velocity_std", "velocity_inf",
             "velocity_inf_std", "steady_from_s", "u", "Kv"]


def test_a_step_moving_against_its_valve_is_in_no_direction():
    # Three extending steps and a retracting valve (4.2 V) whose piston moves out at 0.1 m/s (a
    # load pulling it): steady, but neither an extending step (its valve) nor a retracting one (its
    # motion), so it has no u and no K_v; with no retracting step V_low cannot be read.
    holds = _holds([0.3, 0.5, 0.7]) + [(4.2, 0.8, 0.1)]
    report = st.fit_steps(step_log(holds, x0=0.1), V_hi=V_HI)
    dicts = report.extra["steps"]
    assert [list(s) for s in dicts] == [STEP_KEYS] * 4
    odd = dicts[-1]
    assert odd["status"] == "steady" and odd["velocity"] == pytest.approx(0.1, rel=st.STEADY_CHANGE)
    assert odd["u"] is None and odd["Kv"] is None and odd["velocity_inf"] is None
    assert "V_low not read off the steps: 0 moving step(s): need two to place the 2.5 cm/s offset" in report.warnings
    # The extending steps' K_v: their own (0.6 + 0.1 u), from the steady velocities they head to
    # (each within three of its standard errors of the design) or their window means.
    fit = report.extra["approach"]["ext"]
    for s, u in zip(dicts[:3], (0.3, 0.5, 0.7)):
        assert s["u"] == pytest.approx(u, abs=1e-12)
        assert abs(s["velocity_inf"] - kv_design(u, 0.6, 0.1)) < 3 * s["velocity_inf_std"]
        used = s["velocity_inf"] if fit["velocity"] == "steady" else s["velocity"]
        assert s["Kv"] == pytest.approx(used / u, rel=1e-12)
    named = [w for w in report.warnings if "is read from the windows' mean velocities" in w]
    assert [w.startswith("the ext steps' responses ") and "K_v_ext is read" in w for w in named] == (
        [True] if fit["velocity"] == "window mean" else [])


def test_residual_named_in_millimetres():
    # 2 cm of noise: the residual printed in mm to 0.01 mm, 20 mm (a factor 1.001 would show).
    t, y, mine = _model_steps([0.1, 0.2, 0.3], noise=0.02)
    warnings = []
    _, _, summary = st._steady_velocities(t, y, mine, "ext", warnings)
    assert summary["rms_m"] > 0.01
    assert warnings[0].startswith(f"the ext steps' responses do not follow one linear response (rms "
                                  f"{1e3 * summary['rms_m']:.2f} mm against the encoder's 0.11 mm)")


def test_step_dict_in_the_logs_own_seconds():
    # A 50 Hz log (every second sample of a 100 Hz one): a 0.8 s hold is 40 samples, and its
    # length and steady start are in seconds of the log's own period, 0.02 s, not samples x 0.01.
    full = step_log(_holds([0.6, -0.6]), x0=0.3)
    half = Log(t=full.t[::2], u_valve=full.u_valve[::2], x=full.x[::2], source="50 Hz")
    segments = st.segment_steps(half)
    assert [s.stop - s.start for s in segments] == [40, 40] and all(s.dt == pytest.approx(0.02) for s in segments)
    report = st.fit_steps(half, V_HI, V_LOW)
    for step, seg in zip(report.extra["steps"], segments):
        assert step["duration_s"] == pytest.approx(0.8, abs=1e-12)
        assert step["t0_s"] == pytest.approx(half.t[seg.start])
        if step["status"] == "steady":
            assert 0.0 <= step["steady_from_s"] < 0.8 and step["steady_from_s"] / 0.02 == pytest.approx(round(step["steady_from_s"] / 0.02))
