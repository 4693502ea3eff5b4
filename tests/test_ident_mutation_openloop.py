"""The open-loop identifications of 5.2.2 and (5.25) on records whose answers are known by hand.

Ramps: a piston that starts moving at t0 with constant acceleration c has y = c (t - t0)^2 / 2,
and the centred difference of a quadratic over a window is exactly its velocity at the
window's centre, so the 2.5 cm/s crossing of :func:`mean_velocity` is at t0 + 0.025 / c, known
to the ramp's own step (rate x 10 ms). K_v: a plant written here whose velocity is
K (u_valve - 5 - V_hi) above the offset, so a step of control input u through fig. 5.10 moves at
K u and K_v = K exactly.
"""

import numpy as np
import pytest

from msplab.identification import experiments, openloop
from msplab.identification.logs import Log, LogError
from msplab.models.parameters import preset


def _ramp_log(offsets, rate=0.1, after=3.0, pause=1.0):
    """Up (offset > 0) and down (offset < 0) ramps from 5 V at ``rate`` V/s, ``pause`` s at 5 V
    after each: the piston starts accelerating ``after`` s before the valve is ``|offset|`` V
    open and reaches 2.5 cm/s exactly then."""
    t_all, u_all, y_all, y0, t_start = [], [], [], 0.3, 0.0
    for offset in offsets:
        sign = np.sign(offset)
        t = np.arange(int(round((abs(offset) / rate + after + 2.0) / 0.01))) * 0.01
        t0 = abs(offset) / rate - after
        c = 0.025 / after
        u = 5.0 + sign * rate * t
        y = y0 + sign * 0.5 * c * np.clip(t - t0, 0.0, None) ** 2
        rest = np.arange(int(pause / 0.01)) * 0.01
        t_all += [t_start + t, t_start + t[-1] + 0.01 + rest]
        u_all += [u, np.full(len(rest), 5.0)]
        y_all += [y, np.full(len(rest), y[-1])]
        t_start = t_all[-1][-1] + 0.01
        y0 = y[-1]
    t, u, y = (np.concatenate(a) for a in (t_all, u_all, y_all))
    return Log(t=np.arange(len(t)) * 0.01, u_valve=u[:, None], x=y[:, None], source="hand ramps")


def test_mean_velocity_is_the_centred_difference():
    y = 0.2 + 0.03 * np.arange(200) * 0.01
    v = openloop.mean_velocity(y, window=0.5)
    # 50 samples: 25 NaN before, 25 after; the slope elsewhere.
    assert np.all(np.isnan(v[:25])) and np.all(np.isnan(v[175:]))
    np.testing.assert_allclose(v[25:175], 0.03, rtol=1e-9)
    v = openloop.mean_velocity(y, window=0.05)  # 5 samples: 2 before, 3 after
    assert np.all(np.isnan(v[:2])) and np.isfinite(v[2]) and np.isfinite(v[196]) and np.all(np.isnan(v[197:]))
    v = openloop.mean_velocity(y, window=0.001)  # at least one sample
    assert np.isfinite(v[0]) and np.isnan(v[-1])
    # A quadratic's centred difference is its velocity at the centre.
    q = 0.5 * 0.2 * (np.arange(300) * 0.01) ** 2
    np.testing.assert_allclose(openloop.mean_velocity(q)[25:275], 0.2 * np.arange(25, 275) * 0.01, rtol=1e-9)


def test_ramp_offset_at_the_crossing():
    log = _ramp_log([0.62])
    u, y = log.u_valve[:, 0], log.x[:, 0]
    up = u > 5.0 + 1e-9
    # Crossing at 0.62 V, to one ramp step (0.1 V/s x 10 ms = 1 mV).
    assert openloop.ramp_offset(u[up], y[up], "up") == pytest.approx(0.62, abs=1.01e-3)
    # A lower threshold is crossed earlier: 1.25 cm/s at half the acceleration time, 0.62 - 0.15 V.
    assert openloop.ramp_offset(u[up], y[up], "up", threshold=0.0125) == pytest.approx(0.47, abs=1.01e-3)
    down = _ramp_log([-0.55])
    u, y = down.u_valve[:, 0], down.x[:, 0]
    sel = u < 5.0 - 1e-9
    assert openloop.ramp_offset(u[sel], y[sel], "down") == pytest.approx(0.55, abs=1.01e-3)
    with pytest.raises(ValueError, match=r"never reached a mean velocity of 0.025 m/s \(largest 0.0000 m/s\)"):
        openloop.ramp_offset(u[sel], y[sel], "up")


def test_fit_ramps_each_ramp_and_the_mean():
    report = openloop.fit_ramps(_ramp_log([0.62, -0.55, 0.58]))
    assert report.method == "ramp"
    ramps = report.extra["ramps"]
    assert [r["name"] for r in ramps] == ["V_hi", "V_low", "V_hi"]
    assert ramps[0]["t0_s"] == pytest.approx(0.01, abs=1e-9)  # the first sample away from 5 V
    assert ramps[1]["t0_s"] > ramps[0]["t0_s"] + 9.0
    for r, offset in zip(ramps, (0.62, 0.55, 0.58)):
        assert r["offset_V"] == pytest.approx(offset, abs=1.01e-3)
        assert r["rate_V_per_s"] == pytest.approx(0.1, rel=1e-6)
        # Noise-free: the mean velocity is a straight line through the crossing, no scatter.
        assert 0.0 <= r["offset_std_V"] < 1e-6
    assert report.estimates["V_hi"] == pytest.approx(0.60, abs=1.01e-3)
    assert report.estimates["V_low"] == pytest.approx(0.55, abs=1.01e-3)
    # Two ramps 40 mV apart: spread std 0.0283 V over sqrt(2); one ramp: its own (zero) error.
    assert report.std["V_hi"] == pytest.approx(0.04 / np.sqrt(2) / np.sqrt(2), abs=1e-3)
    assert report.std["V_low"] < 1e-6
    assert report.warnings == []


def test_fit_ramps_scatter_over_slope():
    # A ripple of +-2 mm/s on the velocity after the start (stick-slip) scatters the mean velocity:
    # the single-ramp error is that scatter over the slope of the line, 0.025 / (3 s x 0.1 V/s).
    log = _ramp_log([0.62])
    rng = np.random.default_rng(0)
    x = log.x[:, 0].copy()
    moving = np.flatnonzero(np.diff(x) > 0)
    x[moving[0] + 1 :] += np.cumsum(rng.normal(0.0, 2e-3 * 0.01 * np.sqrt(50), len(x) - moving[0] - 1))
    report = openloop.fit_ramps(Log(t=log.t, u_valve=log.u_valve, x=x[:, None]))
    std = report.std["V_hi"]
    slope = 0.025 / 3.0 / 0.1  # m/s per V
    assert 0.3 * 2e-3 / slope < std < 3 * 2e-3 / slope
    assert report.estimates["V_hi"] == pytest.approx(0.62, abs=4 * std)


def test_fit_ramps_reports_the_ramp_it_cannot_read():
    log = _ramp_log([0.62, -0.55])
    x = log.x[:, 0].copy()
    down = np.flatnonzero(log.u_valve[:, 0] < 5.0 - 1e-9)
    x[down[0] :] = x[down[0]]  # the down ramp never moves
    report = openloop.fit_ramps(Log(t=log.t, u_valve=log.u_valve, x=x[:, None]))
    assert list(report.estimates) == ["V_hi"]
    assert len(report.warnings) == 1 and report.warnings[0].startswith("V_low not identified from the down ramp at t = ")
    still = Log(t=log.t, u_valve=log.u_valve, x=np.full_like(log.x, 0.5), source="still")
    with pytest.raises(LogError, match="still: no valve ramp away from 5 V gave an offset .*; V_hi not identified"):
        openloop.fit_ramps(still)


def test_ramp_segments_longer_than_ten_samples():
    u = np.r_[np.full(5, 5.0), 5.0 + 0.01 * np.arange(1, 12), np.full(5, 5.0), 5.0 - 0.01 * np.arange(1, 11), [5.0]]
    segments = openloop._ramp_segments(u)
    # The 11-sample up ramp counts; the 10-sample down ramp does not.
    assert segments == [("up", slice(5, 16))]
    two = np.r_[5.0 - 0.01 * np.arange(1, 13), [5.0], 5.0 + 0.01 * np.arange(1, 13)]
    assert openloop._ramp_segments(two) == [("down", slice(0, 12)), ("up", slice(13, 25))]


def test_steady_velocity_over_the_middle_half():
    # Accelerating outside [0.3, 0.9] m (a 1.2 m stroke), 0.04 m/s inside: only the inside counts.
    t = np.arange(0, 40, 0.01)
    y = np.clip(0.04 * t, 0, 1.2)
    y = np.where(y < 0.3, y**2 / 0.3 * 0.5 + 0.15, y)
    assert openloop.steady_velocity(t, y) == pytest.approx(0.04, rel=1e-9)
    # 19 samples inside the middle half of a 1.0 m stroke: an error; 20 are enough.
    inside = np.r_[np.full(5, 0.1), 0.25 + 0.01 * np.arange(19), np.full(5, 0.9)]
    with pytest.raises(ValueError, match="in 19 samples: need at least 20"):
        openloop.steady_velocity(np.arange(len(inside)) * 0.01, inside, stroke=1.0)
    edge = np.r_[np.full(5, 0.1), 0.25 + 0.5 / 19 * np.arange(20), np.full(5, 0.9)]
    assert openloop.steady_velocity(np.arange(len(edge)) * 0.01, edge, stroke=1.0) == pytest.approx(0.5 / 19 / 0.01)


def test_slope_standard_error_is_the_textbook_one():
    # se(b) = s / sqrt(sum (t - tbar)^2), s^2 = SSR / (n - 2).
    rng = np.random.default_rng(1)
    t = np.arange(60) * 0.01
    y = 0.4 + 0.05 * t + rng.normal(0, 1e-3, t.shape)
    (b, a), se, resid = openloop._line(t, y)
    ssr = np.sum((y - a - b * t) ** 2)
    assert se == pytest.approx(np.sqrt(ssr / 58) / np.sqrt(np.sum((t - t.mean()) ** 2)), rel=1e-9)
    np.testing.assert_allclose(resid, y - a - b * t, atol=1e-15)
    slope, std = openloop._steady_slope(t, 0.3 + 0.5 * t, 1.2)
    assert slope == pytest.approx(0.5) and std < 1e-12


def test_with_offsets_writes_linear_and_control():
    p = preset("thesis")
    q = openloop.with_offsets(p, V_hi=0.5, V_low=0.9)
    assert (q.linear.V_hi, q.linear.V_low, q.control.V_hi, q.control.V_low) == (0.5, 0.9, 0.5, 0.9)
    r = openloop.with_offsets(p, V_low=0.9)
    assert r.linear.V_hi == p.linear.V_hi and r.control.V_hi == p.control.V_hi and r.control.V_low == 0.9
    assert q.actuator == p.actuator


class OffsetPlant:
    """Velocity K (|u_valve - 5| - offset) in the valve's direction beyond the offsets, else 0."""

    def __init__(self, K, V_hi, V_low):
        self.K, self.V_hi, self.V_low, self.x = K, V_hi, V_low, 0.6
        self.resets, self.steps = [], 0

    def reset(self, positions):
        self.x = float(positions[0])
        self.resets.append(self.x)

    def step(self, u):
        self.steps += 1
        d = u[0] - 5.0
        v = self.K * (d - self.V_hi) if d > self.V_hi else self.K * (d + self.V_low) if d < -self.V_low else 0.0
        self.x += v * 0.01
        return np.array([self.x])


def test_kv_curve_on_a_plant_of_known_gain():
    plant = OffsetPlant(0.7, 0.6, 0.8)
    u, kv = openloop.kv_curve(plant, [0.5, -0.5, 1.0], 0.6, 0.8, duration=4.0)
    np.testing.assert_array_equal(u, [0.5, -0.5, 1.0])
    np.testing.assert_allclose(kv, 0.7, rtol=1e-9)
    # With the design's offsets wrong by 0.1 V the step is 0.1 V more open: K (u + 0.1) / u.
    _, kv = openloop.kv_curve(OffsetPlant(0.7, 0.5, 0.8), [0.5], 0.6, 0.8, duration=4.0, stroke=1.2)
    assert kv[0] == pytest.approx(0.7 * 0.6 / 0.5, rel=1e-9)
    # A shorter stroke: the step starts at 5 % of it and is judged over its middle half.
    _, kv = openloop.kv_curve(OffsetPlant(0.7, 0.6, 0.8), [0.5], 0.6, 0.8, duration=2.0, stroke=0.6)
    assert kv[0] == pytest.approx(0.7, rel=1e-9)


def test_kv_curve_runs_the_step_design():
    # The step of fig. 5.6 through experiments.run: the log the curve reads starts at 5 % of the stroke.
    plant = OffsetPlant(0.7, 0.6, 0.8)
    log = experiments.run(experiments.step(0.5, 1.0, 0.6, 0.8), plant)
    assert log.x[0, 0] == pytest.approx(0.06)


def test_kv_curve_defaults_and_stroke():
    # Default: 4 s steps (1 start reading + 400 commands) from 5 % of a 1.2 m stroke.
    plant = OffsetPlant(0.2, 0.6, 0.8)
    openloop.kv_curve(plant, [0.5], 0.6, 0.8)
    assert plant.steps == 401 and plant.resets == [pytest.approx(0.06)]
    # A 0.6 m stroke: start at 3 cm, and the stop guard ends the step 5 cm from the far end.
    plant = OffsetPlant(0.7, 0.6, 0.8)
    _, kv = openloop.kv_curve(plant, [0.5], 0.6, 0.8, duration=4.0, stroke=0.6)
    assert plant.resets == [pytest.approx(0.03)] and 0.55 < plant.x < 0.6
    assert kv[0] == pytest.approx(0.7, rel=1e-9)


def test_averaging_window_sets_the_crossing():
    # The velocity jumps from 0 to 3 cm/s at t1 = 5 s on a 0.1 V/s ramp: the centred mean over a
    # window W reaches 2.5 cm/s when (t - t1 + W/2) / W = 5/6, i.e. at t1 + W/3: 0.5 V + 0.1 W / 3.
    t = np.arange(1000) * 0.01
    u = 5.0 + 0.1 * t
    y = 0.3 + 0.03 * np.clip(t - 5.0, 0, None)
    assert openloop.ramp_offset(u, y, "up") == pytest.approx(0.5 + 0.1 * 0.5 / 3, abs=1.01e-3)
    assert openloop.ramp_offset(u, y, "up", window=1.5) == pytest.approx(0.5 + 0.1 * 1.5 / 3, abs=1.01e-3)
    log = Log(t=t, u_valve=u[:, None], x=y[:, None])
    assert openloop.fit_ramps(log).estimates["V_hi"] == pytest.approx(0.5 + 0.1 * 0.5 / 3, abs=1.01e-3)
    assert openloop.fit_ramps(log, window=1.5).estimates["V_hi"] == pytest.approx(0.5 + 0.1 * 1.5 / 3, abs=1.01e-3)


def test_a_failed_ramp_does_not_end_the_reading():
    log = _ramp_log([-0.55, 0.62])
    x = log.x[:, 0].copy()
    up = np.flatnonzero(log.u_valve[:, 0] > 5.0 + 1e-9)
    x[: up[0]] = x[0]  # the down ramp (first) never moves
    x[up[0] :] -= x[up[0]] - x[0]
    report = openloop.fit_ramps(Log(t=log.t, u_valve=log.u_valve, x=x[:, None]))
    assert list(report.estimates) == ["V_hi"] and report.estimates["V_hi"] == pytest.approx(0.62, abs=1.01e-3)
    # Down ramps only: V_low alone.
    report = openloop.fit_ramps(_ramp_log([-0.55]))
    assert list(report.estimates) == ["V_low"] and report.estimates["V_low"] == pytest.approx(0.55, abs=1.01e-3)


def test_single_ramp_error_needs_a_line():
    # A fast ramp (5 V/s): 0.12 V around the crossing holds 2 samples, too few for the line: NaN.
    t = np.arange(200) * 0.01
    u = np.minimum(5.0 + 5.0 * t, 10.0)
    y = 0.3 + 0.5 * 0.05 * np.clip(t - 0.1, 0, None) ** 2 * 20
    report = openloop.fit_ramps(Log(t=t, u_valve=u[:, None], x=y[:, None]))
    assert np.isnan(report.extra["ramps"][0]["offset_std_V"]) and np.isnan(report.std["V_hi"])
    # A step, not a ramp (one constant opening): no line either.
    u = np.r_[np.full(50, 5.0), np.full(150, 6.0)]
    y = 0.3 + 0.05 * np.clip(t - 0.5, 0, None)
    report = openloop.fit_ramps(Log(t=t, u_valve=u[:, None], x=y[:, None]))
    assert report.estimates["V_hi"] == pytest.approx(1.0) and np.isnan(report.std["V_hi"])


def _hand_ramp(du, v):
    """A log of one up ramp from 5 V through openings ``du`` (V, one per sample) whose first
    difference (the mean velocity of a 10 ms window) is ``v`` (m/s; the last one unused)."""
    y = 0.3 + 0.01 * np.concatenate([[0.0], np.cumsum(v[:-1])])
    u, y = np.r_[5.0, 5.0 + du, 5.0], np.r_[y[0], y, y[-1]]
    return Log(t=np.arange(len(u)) * 0.01, u_valve=u[:, None], x=y[:, None], source="hand")


def _line(du):
    """0.1 m/s per V through 2.55 cm/s at 0.5 V (0 below 0.245 V): 2.5 cm/s is crossed at 0.5 V."""
    return np.maximum(0.0, 0.0255 + 0.1 * (du - 0.5))


def test_single_ramp_error_from_the_samples_around_the_crossing():
    # Openings 0.41 ... 0.50 V are the 6 samples within (0.5 - 0.1, 0.5 + 0.02] V (the others are
    # 0.01 V or more outside). On them the velocity is the line plus eps (1, -1, -1, 1, 0, 0), which
    # is orthogonal to 1 and to the opening (-9 + 7 + 5 - 3 = 0): the least-squares line is the line
    # itself and the residuals are exactly that, so the error is eps sqrt(4/6) / (0.1 m/s per V).
    below, near, above = 0.01 * np.arange(1, 39), np.array([0.41, 0.43, 0.45, 0.47, 0.49, 0.50]), np.array([0.53, 0.56, 0.59])
    eps = 1e-4 * np.array([1.0, -1.0, -1.0, 1.0, 0.0, 0.0])
    du = np.r_[below, near, above]
    log = _hand_ramp(du, _line(du) + np.r_[np.zeros(38), eps, np.zeros(3)])
    # The 10 ms window (a caller's, not the default 0.5 s) reads the velocities as written.
    (ramp,) = openloop.fit_ramps(log, window=0.01).extra["ramps"]
    assert ramp["offset_V"] == pytest.approx(0.5, abs=1e-12)
    assert ramp["offset_std_V"] == pytest.approx(1e-4 * np.sqrt(4 / 6) / 0.1, rel=1e-6)
    # Without the 0.41 V sample (0.39 V instead, outside) 5 samples are left: no line, NaN.
    du = np.r_[below, 0.39, near[1:], above]
    log = _hand_ramp(du, _line(du) + np.r_[np.zeros(39), eps[1:], np.zeros(3)])
    (ramp,) = openloop.fit_ramps(log, window=0.01).extra["ramps"]
    assert ramp["offset_V"] == pytest.approx(0.5, abs=1e-12) and np.isnan(ramp["offset_std_V"])


def test_line_falling_through_the_crossing_has_no_error():
    # Just under 2.5 cm/s up to 0.49 V, 2.6 cm/s at 0.50 V, then stopped at 0.505-0.515 V: the
    # line through the 9 samples around the crossing falls (slope -0.22 m/s per V), so the
    # single-ramp error, and with it the direction's, is unbounded.
    below, above = 0.01 * np.arange(1, 39), np.array([0.53, 0.56, 0.59])
    near = np.array([0.41, 0.43, 0.45, 0.47, 0.49, 0.50, 0.505, 0.51, 0.515])
    v = np.r_[_line(below), np.full(5, 0.0249), 0.026, np.zeros(3), _line(above)]
    assert np.polyfit(near, v[38:47], 1)[0] < 0
    report = openloop.fit_ramps(_hand_ramp(np.r_[below, near, above], v), window=0.01)
    assert report.extra["ramps"][0]["offset_V"] == pytest.approx(0.5, abs=1e-12)
    assert report.extra["ramps"][0]["offset_std_V"] == np.inf and report.std["V_hi"] == np.inf
