"""The load fit (5.16) on force records whose parameters are known by construction.

:func:`record` writes a piston that moves +-0.1 m by raised-cosine strokes with stops
between them; on the strokes the force is exactly M a + beta v + F_c+/- sgn(v) + offset
(the kinematics are analytic), during each stop it builds linearly to the breakaway force
F_s, plus white noise of 0.5 N. The fit must return the constructor values within a few of
its own standard errors. EMPS: the benchmark's published simulation figures (SOURCE.md).
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from msplab.identification import load, realdata
from msplab.identification.logs import Log, LogError
from msplab.models.parameters import preset

TRUTH = {"mass": 3.0, "viscous": 60.0, "F_coulomb": 12.0, "F_static": 20.0, "offset": 4.0}
DATA = Path("/work/shared/data")


def record(seed=0, noise=0.5, Fc_pos=12.0, Fc_neg=12.0, n=16, dwell=0.6, move=1.2, dt=0.01, directions=(1.0, -1.0), **truth):
    """(t s, x m, force N) of n strokes alternating in ``directions`` (``truth`` overrides TRUTH;
    ``F_static`` may be one breakaway force per stop)."""
    p = {**TRUTH, **truth}
    M, beta, off = p["mass"], p["viscous"], p["offset"]
    Fs = np.broadcast_to(p["F_static"], (n,))
    rng = np.random.default_rng(seed)
    xs, fs, x0 = [], [], 0.3
    for k in range(n):
        sign = directions[k % len(directions)]
        td = np.arange(int(round(dwell / dt))) * dt
        if dwell > 0:
            xs.append(np.full(len(td), x0))
            fs.append(off + sign * Fs[k] * td / td[-1])
        tm = np.arange(int(round(move / dt))) * dt
        w = np.pi / move
        v = sign * 0.05 * w * np.sin(w * tm)
        a = sign * 0.05 * w**2 * np.cos(w * tm)
        coulomb = np.where(v > 0, Fc_pos, np.where(v < 0, -Fc_neg, sign * (Fc_pos if sign > 0 else Fc_neg)))
        xs.append(x0 + sign * 0.05 * (1 - np.cos(w * tm)))
        fs.append(M * a + beta * v + coulomb + off)
        x0 += sign * 0.1
    x, f = np.concatenate(xs), np.concatenate(fs)
    return np.arange(len(x)) * dt, x, f + rng.normal(0, noise, len(f))


def test_fit_recovers_the_constructed_load():
    report = load.fit_load(*record())
    e, s = report.estimates, report.std
    assert report.method == "load" and list(e) == ["mass", "viscous", "F_coulomb", "F_static", "offset"]
    for name in ("mass", "viscous", "F_coulomb", "offset"):
        assert abs(e[name] - TRUTH[name]) < 4 * s[name], name
        assert 0 < s[name] < 0.05 * TRUTH[name], name
    # The breakaway is the peak of the force filtered at 5 Hz, which rounds the corner where
    # the stop's force ramp meets the stroke: measured 9 % low, so within 15 % below.
    assert 0.85 * TRUTH["F_static"] < e["F_static"] < TRUTH["F_static"]
    assert 0 < s["F_static"] < 0.5
    # Every stop but the first (which starts the record) ends in motion: 15 events.
    assert report.extra["breakaway_events"] == 15 and report.extra["cutoff_Hz"] == 5.0
    assert report.warnings == [
        "F_coulomb is the mean of both directions: the direction asymmetry is not separable from the offset without a known offset"
    ]
    # Noise 0.5 N on forces of tens of N: both the fit and the held-out third fit above 95 %.
    assert report.fit_percent > 95 and report.fit_percent_validation > 95
    assert report.residuals["std"] == pytest.approx(0.5, rel=0.3)
    assert report.iterations > 0 and report.solve_time > 0
    # Fit on the first two thirds only: fewer samples than the moving ones.
    moving = report.extra["samples_fit"]
    assert 0.55 * 1680 < moving < 0.68 * 1920


def test_known_offset_splits_coulomb_by_direction():
    report = load.fit_load(*record(Fc_pos=14.0, Fc_neg=10.0), offset=4.0)
    e, s = report.estimates, report.std
    assert list(e) == ["mass", "viscous", "F_coulomb", "F_static", "offset", "F_coulomb_pos", "F_coulomb_neg"]
    assert abs(e["F_coulomb_pos"] - 14.0) < 4 * s["F_coulomb_pos"]
    assert abs(e["F_coulomb_neg"] - 10.0) < 4 * s["F_coulomb_neg"]
    assert e["F_coulomb"] == pytest.approx(0.5 * (e["F_coulomb_pos"] + e["F_coulomb_neg"]), rel=1e-12)
    assert s["F_coulomb"] == pytest.approx(0.5 * np.hypot(s["F_coulomb_pos"], s["F_coulomb_neg"]), rel=1e-12)
    assert e["offset"] == 4.0 and s["offset"] == 0.0
    assert abs(e["mass"] - 3.0) < 4 * s["mass"] and abs(e["viscous"] - 60.0) < 4 * s["viscous"]
    assert not any("mean of both directions" in w for w in report.warnings)
    # Without the offset the asymmetry goes into it: F_c is the mean, offset + (14 - 10) / 2.
    free = load.fit_load(*record(Fc_pos=14.0, Fc_neg=10.0))
    assert abs(free.estimates["F_coulomb"] - 12.0) < 4 * free.std["F_coulomb"]
    assert abs(free.estimates["offset"] - 6.0) < 4 * free.std["offset"]
    # [v > 0] and -[v < 0] span what sgn(v) and 1 span: the known-offset fit predicts the same
    # force (its offset included), so its fit, validation and residuals are the free fit's, and
    # the residuals of either least squares with a constant in its span have mean 0.
    assert report.fit_percent == pytest.approx(free.fit_percent, rel=1e-9)
    assert report.fit_percent_validation == pytest.approx(free.fit_percent_validation, rel=1e-9)
    assert report.residuals["std"] == pytest.approx(free.residuals["std"], rel=1e-9)
    assert abs(report.residuals["mean"]) < 1e-9 and abs(free.residuals["mean"]) < 1e-9


def test_held_out_tail_and_its_size():
    t, x, f = record()
    all_in = load.fit_load(t, x, f, validation_fraction=0.0)
    assert all_in.fit_percent_validation is None
    assert all_in.extra["samples_fit"] > load.fit_load(t, x, f).extra["samples_fit"] * 1.4


def test_too_little_motion_is_an_error():
    t, x, f = record()
    with pytest.raises(LogError, match=r"log: only \d+ samples move faster than 1.0 m/s: need 50"):
        load.fit_load(t, x, f, v_min=1.0)
    # Within 2 cm of the given end stops nothing counts: 0.33 + 0.02 = 0.37 - 0.02.
    with pytest.raises(LogError, match="mine: only 0 samples"):
        load.fit_load(t, x, f, stroke=(0.33, 0.37), source="mine")
    assert load.fit_load(t, x, f, stroke=(0.0, 1.2)).extra["samples_fit"] == load.fit_load(t, x, f).extra["samples_fit"]
    # A 0.29-0.42 m stroke leaves out the samples below 0.31 m: fewer fit samples.
    assert load.fit_load(t, x, f, stroke=(0.29, 0.42)).extra["samples_fit"] < load.fit_load(t, x, f).extra["samples_fit"]


def test_one_direction_and_no_stops_are_warned():
    t, x, f = record(directions=(1.0,), n=6)
    report = load.fit_load(t, x, f)
    assert any(w.startswith("0 samples move in the negative direction: Coulomb friction poorly identified") for w in report.warnings)
    assert not any("positive direction" in w for w in report.warnings)
    t, x, f = record(dwell=0.0)
    report = load.fit_load(t, x, f)
    assert np.isnan(report.estimates["F_static"]) and np.isnan(report.std["F_static"])
    assert any("sticking intervals (|v| < 0.002 m/s for 50 ms) ended in motion: static friction not identified (need 3)" in w
               for w in report.warnings)


def test_stick_threshold_and_shortest_stop():
    t, x, f = record(n=8)
    # A stop shorter than 50 ms is not a sticking interval.
    assert load.STICK_MIN_DURATION == 0.05
    short = load.fit_load(*record(n=8, dwell=0.04))
    assert short.extra["breakaway_events"] == 0
    assert load.fit_load(*record(n=8, dwell=0.2)).extra["breakaway_events"] == 7
    # v_stick defaults to v_min / 5; a larger one still finds the 7 stops that end in motion.
    assert load.fit_load(t, x, f, v_stick=0.01).extra["breakaway_events"] == 7


def test_derivatives_of_a_sine():
    t = np.arange(0, 10, 0.01)
    x = 0.1 * np.sin(2 * np.pi * 0.5 * t)
    tu, dt, xf, v, a, ff = load.derivatives(t, x, 2 * x, cutoff=5.0)
    assert dt == pytest.approx(0.01) and len(tu) == len(t)
    w = 2 * np.pi * 0.5
    mid = slice(100, -100)
    # A 0.5 Hz sine through a 5 Hz zero-phase Butterworth: gain 1 to 1e-8; a central
    # difference scales a sine by sin(w dt) / (w dt), 1 - 1.6e-4 here, each time it is taken.
    np.testing.assert_allclose(xf[mid], x[mid], atol=1e-6)
    err = (w * 0.01) ** 2 / 6
    np.testing.assert_allclose(v[mid], 0.1 * w * np.cos(w * t[mid]), atol=1.1 * err * 0.1 * w)
    np.testing.assert_allclose(a[mid], -0.1 * w**2 * np.sin(w * t[mid]), atol=2.2 * err * 0.1 * w**2)
    np.testing.assert_allclose(ff[mid], 2 * x[mid], atol=2e-6)
    for bad in (0.0, -1.0, 50.5):
        with pytest.raises(ValueError, match=r"must be in \(0, 50\) Hz"):
            load.derivatives(t, x, x, cutoff=bad)
    assert len(load.derivatives(t, x, x, cutoff=49.9)[0]) == len(t)


def test_jittered_samples_resampled_on_the_median_step():
    rng = np.random.default_rng(2)
    t = np.arange(500) * 0.01 + rng.uniform(-0.002, 0.002, 500)
    t[0], t[-1] = 0.0, 4.99
    grid, dt, y = load._uniform(t, 3.0 * t + 1.0)
    assert grid[0] == 0.0 and dt == pytest.approx(np.median(np.diff(t)))
    assert grid[-1] <= 4.99 and grid[-1] > 4.99 - dt
    np.testing.assert_allclose(np.diff(grid), dt, rtol=1e-9)
    np.testing.assert_allclose(y, 3.0 * grid + 1.0, rtol=1e-12)


def test_piston_force_from_a_column_or_the_pressures():
    params = preset("thesis").actuator
    t = np.arange(5) * 0.01
    log = Log(t=t, u_valve=np.full((5, 1), 5.0), x=np.full((5, 1), 0.5), force=np.arange(5.0)[:, None])
    np.testing.assert_array_equal(load.piston_force(log, params), np.arange(5.0))
    pA, pB = np.full((5, 1), 5e5), np.full((5, 1), 3e5)
    log = Log(t=t, u_valve=log.u_valve, x=log.x, p_A=pA, p_B=pB)
    # P_A A_A - P_B A_B - P_a A_r with Table B.1's areas (3.1172, 2.8031, 0.3142 cm^2... x10).
    expected = 5e5 * 3.1172e-3 - 3e5 * 2.8031e-3 - 101300.0 * 0.3142e-3
    np.testing.assert_allclose(load.piston_force(log, params), expected, rtol=1e-12)
    for missing in (dict(p_A=pA), dict(p_B=pB), {}):
        with pytest.raises(LogError, match="needs a force_N column or both pA_Pa and pB_Pa"):
            load.piston_force(Log(t=t, u_valve=log.u_valve, x=log.x, source="s", **missing), params)


def test_fit_load_log_keeps_clear_of_the_stops():
    params = preset("thesis").actuator
    t, x, f = record()
    log = Log(t=t, u_valve=np.full((len(t), 1), 5.0), x=x[:, None], force=f[:, None], source="rec")
    report = load.fit_load_log(log, params)
    direct = load.fit_load(t, x, f, stroke=(0.0, params.stroke))
    assert report.estimates == direct.estimates
    # Its stroke can be overridden: the record's own span leaves nothing.
    with pytest.raises(LogError, match="rec: only 0 samples"):
        load.fit_load_log(log, params, stroke=(0.33, 0.37))


def test_seal_friction_regression_on_pressure():
    # Four tests whose Coulomb force is 5 N + 2e-5 N/Pa x p (the Zillen layout: force = friction + p A).
    tests = []
    for k, p in enumerate((1e5, 3e5, 5e5, 7e5)):
        t, x, f = record(seed=k, Fc_pos=5.0 + 2e-5 * p, Fc_neg=5.0 + 2e-5 * p)
        f = f - TRUTH["offset"]
        tests.append(realdata.ZillenData(t=t, x=x, p=np.full(len(t), p), force=f + p * realdata.ZILLEN_AREA, source=f"p{k}"))
    # v_min 1 cm/s as in the fits above (the default 2 mm/s keeps the reversals, where the
    # filtered force passes between -F_c and +F_c, and biases F_c low in proportion).
    out = load.seal_friction(tests, v_min=0.01)
    assert [row["source"] for row in out["tests"]] == ["p0", "p1", "p2", "p3"]
    assert [row["pressure_Pa"] for row in out["tests"]] == pytest.approx([1e5, 3e5, 5e5, 7e5])
    # Not within the regression's standard errors (2e-3 relative): each fit's F_c carries a
    # bias of the filtered reversals that grows with F_c (measured: k_p 2.5 % low), which the
    # standard errors of a fit do not include. So 5 % on k_p, 0.3 N on F_c0.
    assert out["k_p"] == pytest.approx(2e-5, rel=0.05) and 0 < out["k_p_std"] < 2e-7
    assert out["F_c0"] == pytest.approx(5.0, abs=0.3) and 0 < out["F_c0_std"] < 0.1
    assert out["tests"][0]["viscous"] == pytest.approx(60.0, rel=0.05)
    # Two tests: the line, but no spread to give its errors; one test: no line.
    two = load.seal_friction(tests[:2], v_min=0.01)
    assert np.isnan(two["k_p_std"]) and abs(two["k_p"] - 2e-5) < 1e-6
    assert "k_p" not in load.seal_friction(tests[:1], v_min=0.01)
    # The defaults are the Zillen tests' (5 Hz, 2 mm/s): more samples than at 1 cm/s.
    default = load.seal_friction(tests[:1])["tests"][0]
    assert default["cutoff_Hz"] == 5.0 and default["samples_fit"] > out["tests"][0]["samples_fit"]


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")
def test_emps_simulation_matches_the_benchmark_figures():
    est = realdata.read_emps(DATA / "emps/DATA_EMPS.mat")
    published = {"mass": 95.1089, "viscous": 203.5034, "F_coulomb": 20.3935, "offset": -3.1648, "F_static": float("nan")}
    q, vir = load.simulate_emps(est, published)
    rel = lambda a, b: 100 * np.linalg.norm(a - b) / np.linalg.norm(a)  # noqa: E731
    # SOURCE.md: the benchmark's simulation with these estimates errs by 0.0138 % on position,
    # 0.229 % on velocity and 5.85 % on force; this simulation (exact sticking, 1 ms steps) is
    # measured at 0.0012 %, 0.17 % and 5.30 %.
    assert rel(est.q, q) < 0.0138
    assert rel(np.gradient(est.q, 1e-3), np.gradient(q, 1e-3)) < 0.229
    assert 4.85 < rel(est.vir, vir) < 5.85
    # fit_emps is fit_load on gtau vir with the 20 Hz cut-off and 1 cm/s threshold it documents.
    report = load.fit_emps(est)
    same = load.fit_load(est.t, est.q, est.force, cutoff=20.0, v_min=0.01)
    assert [report.estimates[k] for k in ("mass", "viscous", "F_coulomb", "offset")] == [
        same.estimates[k] for k in ("mass", "viscous", "F_coulomb", "offset")]
    assert report.extra["samples_fit"] == same.extra["samples_fit"]
    assert report.extra["cutoff_Hz"] == 20.0


def test_breakaway_intervals_by_hand():
    # dt = 10 ms: stuck runs of 5 samples (50 ms) count, 4 do not; runs touching either end of
    # the record do not (they may not end in motion); |v| equal to v_stick is moving.
    v = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0], float)
    force = np.arange(len(v), dtype=float)
    force[12] = 100.0
    peaks = load._breakaway(v, force, 1.0, 0.5, 0.01)
    # Runs: 0-5 (start: out), 7-10 (4 samples: out), 13-17 (5: in, peak |17 - 1|), 20-25 (end: out).
    np.testing.assert_array_equal(peaks, [16.0])
    # A run from the second sample (1-5) follows motion at the first: it counts.
    assert load._breakaway(np.r_[1.0, v[1:]], force, 1.0, 0.5, 0.01).tolist() == [4.0, 16.0]
    assert load._breakaway(v, force, 1.0, 0.51, 0.01).tolist() == [99.0]  # 0.5 < 0.51: sample 12 joins
    assert load._breakaway(v, -np.arange(len(v), dtype=float), 30.0, 0.5, 0.01).tolist() == [30.0 + 17.0]


def test_explicit_stick_threshold_is_used():
    t, x, f = record(n=8)
    assert load.fit_load(t, x, f, v_stick=1e-12).extra["breakaway_events"] == 0


def test_filter_start_up_is_left_out():
    # The first 0.5 s (inside the 3 / (5 Hz x 10 ms) = 60-sample guard) moves with a force
    # 100 N off the model: left out, the estimates are those of the clean record.
    t, x, f = record(dwell=0.0)
    f = f.copy()
    f[:50] += 100.0
    for stroke in (None, (0.0, 1.2)):
        report = load.fit_load(t, x, f, stroke=stroke)
        assert abs(report.estimates["mass"] - TRUTH["mass"]) < 4 * report.std["mass"]
        assert abs(report.estimates["offset"] - TRUTH["offset"]) < 4 * report.std["offset"]


def test_negative_only_motion_is_warned():
    t, x, f = record(directions=(-1.0,), n=3)
    x = x + 0.3
    report = load.fit_load(t, x, f)
    assert any(w.startswith("0 samples move in the positive direction: Coulomb friction poorly identified") for w in report.warnings)


def test_log_fits_use_the_stroke_and_the_pressures():
    params = preset("thesis").actuator
    t, x, f = record()
    x = x - 0.29  # strokes within 1-11 cm of the retracted end stop
    log = Log(t=t, u_valve=np.full((len(t), 1), 5.0), x=x[:, None], force=f[:, None], source="near")
    assert load.fit_load_log(log, params).extra["samples_fit"] < load.fit_load(t, x, f).extra["samples_fit"]
    # From chamber pressures: the force is P_A A_A - P_B A_B - P_a A_r (Table B.1 areas).
    p_B = np.full(len(t), 3e5)
    p_A = (f + p_B * params.area_B + params.P_atm * params.area_rod) / params.area_A
    plog = Log(t=t, u_valve=log.u_valve, x=(x + 0.29)[:, None], p_A=p_A[:, None], p_B=p_B[:, None], source="p")
    report = load.fit_load_log(plog, params)
    assert abs(report.estimates["mass"] - TRUTH["mass"]) < 4 * report.std["mass"]


def test_seal_friction_options_reach_each_fit():
    tests = []
    for k, p in enumerate((1e5, 3e5, 5e5)):
        t, x, f = record(seed=k, Fc_pos=5.0 + 2e-5 * p, Fc_neg=5.0 + 2e-5 * p)
        tests.append(realdata.ZillenData(t=t, x=x, p=np.full(len(t), p), force=f - 4.0 + p * realdata.ZILLEN_AREA, source=f"p{k}"))
    out = load.seal_friction(tests, cutoff=8.0, v_min=0.01)
    assert all(row["cutoff_Hz"] == 8.0 for row in out["tests"])
    # Three tests: the line, without numpy's scaled covariance (it needs more points than 4).
    assert out["k_p"] == pytest.approx(2e-5, rel=0.05) and np.isnan(out["k_p_std"]) and np.isnan(out["F_c0_std"])
    still = realdata.ZillenData(t=tests[0].t, x=np.full(len(tests[0].t), 0.3), p=tests[0].p, force=tests[0].force, source="still")
    with pytest.raises(LogError, match="still: only 0 samples"):
        load.seal_friction([still])


class _Emps:
    """An EMPS-like record written here for the closed-loop simulation (SI, 100 ms steps)."""

    @staticmethod
    def data(qg, q0=0.0, pulses=None, n=4):
        t = np.arange(n) * 0.1
        q = np.r_[q0, np.full(n - 1, 0.5)]  # only q[0] (the start) is read by the simulation
        return realdata.EmpsData(t=t, q=q, qg=np.full(n, qg), vir=np.zeros(n), gtau=2.0, kp=3.0, kv=4.0,
                                 pulses=pulses, source="hand")


def test_emps_simulation_by_hand():
    # M = 2 kg, Fv = 1 N s/m, Fc = 1 N, Fs = 3 N, offset 0.5 N; gtau 2 N/V, kp 3 1/s, kv 4 V s/m,
    # 0.1 s steps, reference 1 m from rest at 0, pulses 1 N at k = 0 with gain 0.5.
    # k = 0: u = clip(12) = 10 V; drive 20 + 0.5 - 0.5 = 20 N; v_free = 1.0 > Fs dt / M = 0.15,
    #        so v = 1.0 - 0.05 = 0.95 m/s and q1 = 0.095 m.
    # k = 1: qdot = (0.0475 - 0) / 0.1; u = 12 x 0.905 - 4 x 0.475 = 8.96 V; v = 0.95 + 0.1 (17.42 - 0.95) / 2 - 0.05.
    est = {"mass": 2.0, "viscous": 1.0, "F_coulomb": 1.0, "F_static": 3.0, "offset": 0.5}
    q, vir = load.simulate_emps(_Emps.data(1.0, pulses=np.array([1.0, 0, 0, 0])), est, pulse_gain=0.5)
    np.testing.assert_allclose(q[:3], [0.0, 0.095, 0.26735], atol=1e-12)
    np.testing.assert_allclose(vir[:3], [10.0, 8.96, 3.4448], atol=1e-12)
    # Without pulse gain (the default) the pulses do nothing: drive 19.5 N at k = 0.
    q, _ = load.simulate_emps(_Emps.data(1.0, pulses=np.array([1.0, 0, 0, 0])), est)
    assert q[1] == pytest.approx(0.1 * (0.1 * 19.5 / 2 - 0.05), abs=1e-12)
    # Retracting: clipped at -10 V, drive -20.5 N, v = -1.025 + 0.05.
    q, vir = load.simulate_emps(_Emps.data(-1.0), est)
    assert vir[0] == -10.0 and q[1] == pytest.approx(-0.0975, abs=1e-12)


def test_emps_simulation_sticks_below_the_static_force():
    # Reference 0.2 m: u = 2.4 V, drive 4.3 N, v_free = 0.215 m/s under Fs dt / M = 0.25: stuck
    # for good. With no static force given the Coulomb limit (0.05 m/s) applies and it moves.
    est = {"mass": 2.0, "viscous": 1.0, "F_coulomb": 1.0, "F_static": 5.0, "offset": 0.5}
    q, vir = load.simulate_emps(_Emps.data(0.2, q0=0.0, n=6), est)
    np.testing.assert_array_equal(q, 0.0)
    np.testing.assert_allclose(vir, 2.4, atol=1e-12)
    q, _ = load.simulate_emps(_Emps.data(0.2, q0=0.0, n=6), {**est, "F_static": float("nan")})
    assert q[1] == pytest.approx(0.1 * (0.215 - 0.05), abs=1e-12)
    q, _ = load.simulate_emps(_Emps.data(0.2, q0=0.0, n=6), {k: v for k, v in est.items() if k != "F_static"})
    assert q[1] == pytest.approx(0.1 * (0.215 - 0.05), abs=1e-12)
    # Started at 0.1 m: the first reading is the start.
    assert load.simulate_emps(_Emps.data(0.2, q0=0.1), est)[0][0] == 0.1


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")
def test_emps_fit_options_and_errors():
    est = realdata.read_emps(DATA / "emps/DATA_EMPS.mat")
    with pytest.raises(LogError, match=f"{DATA / 'emps/DATA_EMPS.mat'}: only 0 samples move faster than 10.0 m/s"):
        load.fit_emps(est, v_min=10.0)


def test_small_values_are_not_held_off_zero():
    # The bounds keep mass > 1e-6 kg and the friction >= 0, nothing more: a 0.5 kg piston with
    # 0.5 N s/m and 0.5 N of Coulomb friction (noise 0.05 N) is found within its errors.
    t, x, f = record(noise=0.05, mass=0.5, viscous=0.5, Fc_pos=0.5, Fc_neg=0.5, F_static=2.0)
    report = load.fit_load(t, x, f)
    for name, truth in (("mass", 0.5), ("viscous", 0.5), ("F_coulomb", 0.5)):
        assert abs(report.estimates[name] - truth) < 4 * report.std[name], name
    # Viscous friction under 1 N s/m with a known offset: noise-free and without Coulomb friction or
    # stops the model is exact, so the fit is the constructor's to the central differences' error
    # ((w dt)^2 / 6 = 1.1e-4 on the velocity, twice that on the acceleration).
    exact = load.fit_load(*record(noise=0.0, Fc_pos=0.0, Fc_neg=0.0, viscous=0.3, dwell=0.0), offset=4.0)
    assert exact.estimates["viscous"] == pytest.approx(0.3, rel=2e-3)
    assert exact.estimates["mass"] == pytest.approx(3.0, rel=1e-3)
    known = load.fit_load(*record(noise=0.05, Fc_pos=0.6, Fc_neg=0.4, mass=0.5, viscous=0.5, offset=0.2), offset=0.2)
    assert abs(known.estimates["F_coulomb_neg"] - 0.4) < 4 * known.std["F_coulomb_neg"]
    assert abs(known.estimates["F_coulomb_pos"] - 0.6) < 4 * known.std["F_coulomb_pos"]
    assert abs(known.estimates["mass"] - 0.5) < 4 * known.std["mass"]


def test_three_breakaways_are_enough():
    report = load.fit_load(*record(n=4))
    assert report.extra["breakaway_events"] == 3 and np.isfinite(report.estimates["F_static"])


def test_offset_is_not_judged_for_identifiability():
    # A zero offset has an infinite relative error by construction: the offset is a nuisance
    # term, so no "not identified" warning names it.
    report = load.fit_load(*record(offset=0.0))
    assert abs(report.estimates["offset"]) < 4 * report.std["offset"]
    assert not any(w.startswith("offset is not identified") for w in report.warnings)
    assert not any("is not identified" in w for w in report.warnings)


def test_resampling_from_a_later_start():
    t = 10.0 + np.arange(300) * 0.01
    grid, dt, y = load._uniform(t, 2.0 * t)
    assert len(grid) == 300 and grid[0] == 10.0
    np.testing.assert_allclose(y, 2.0 * grid, rtol=1e-12)


def test_butterworth_order_four():
    # Digital Butterworth of order N: |H|^2 = 1 / (1 + (tan(pi f / fs) / tan(pi fc / fs))^(2N));
    # run forward and backward that is the amplitude gain: 10 Hz through 5 Hz at 100 Hz, N = 4.
    t = np.arange(2000) * 0.01
    gain = 1.0 / (1.0 + (np.tan(np.pi * 0.1) / np.tan(np.pi * 0.05)) ** 8)
    ff = load.derivatives(t, np.zeros_like(t), np.sin(2 * np.pi * 10 * t), cutoff=5.0)[5]
    np.testing.assert_allclose(ff[500:1500], gain * np.sin(2 * np.pi * 10 * t[500:1500]), atol=0.02 * gain)
    # Any cut-off in (0, Nyquist): 0.5 Hz is allowed; the Nyquist frequency itself (64 Hz at
    # 1/128 s steps, exact in binary) is not.
    assert len(load.derivatives(t, t, t, cutoff=0.5)[0]) == 2000
    t2 = np.arange(500) / 128.0
    with pytest.raises(ValueError, match=r"must be in \(0, 64\) Hz"):
        load.derivatives(t2, t2, t2, cutoff=64.0)


def _sine(n, period, seed=0):
    """(t s, x m, force N): n samples at 1/128 s of a 3 cm sine of ``period`` samples whose velocity
    changes sign between samples 63 and 64 (|v| >= 4.7 cm/s at every sample), force
    M a + beta v + offset + 0.05 N noise. At a 6 Hz cut-off the filter guard is 3 / (6 Hz / 128 Hz)
    = 64 samples exactly, so the fit rows are samples 64 to n - 65 (less the validation tail),
    moving forward in 64 ... 64 + period / 2 - 1, backward in the next half period, and so on."""
    dt, k = 1.0 / 128.0, np.arange(n)
    phase, w = 2 * np.pi * (k - 63.5) / period, 2 * np.pi / (period * dt)
    x, v, a = 0.3 - 0.03 * np.cos(phase), 0.03 * w * np.sin(phase), 0.03 * w**2 * np.cos(phase)
    force = TRUTH["mass"] * a + TRUTH["viscous"] * v + TRUTH["offset"]
    return k * dt, x, force + np.random.default_rng(seed).normal(0, 0.05, n)


def test_fit_and_validation_rows_at_the_split():
    # 250 samples, guard 64: rows 64-185. A third of 0.66 keeps round(250 x 0.66) = 165 rows
    # for the fit: 64-164, 101 samples; the validation tail is 165-185, 21 samples (> 20: judged).
    report = load.fit_load(*_sine(250, 40), cutoff=6.0, validation_fraction=0.34)
    assert report.extra["samples_fit"] == 101 and report.fit_percent_validation > 95
    # 0.336 moves the split to 166: 102 fit samples, a 20-sample tail, too short to judge.
    report = load.fit_load(*_sine(250, 40), cutoff=6.0, validation_fraction=0.336)
    assert report.extra["samples_fit"] == 102 and report.fit_percent_validation is None


def test_sample_minimums_at_their_counts():
    # No validation tail: the fit rows are 64 to n - 65. 178 samples: 50 rows, the minimum; with a
    # 40-sample period 20 of them (84-103) move backward, the direction's minimum: no warning.
    report = load.fit_load(*_sine(178, 40), cutoff=6.0, validation_fraction=0.0)
    assert report.extra["samples_fit"] == 50
    assert not any("poorly identified" in w for w in report.warnings)
    with pytest.raises(LogError, match="log: only 49 samples move faster than 0.01 m/s: need 50"):
        load.fit_load(*_sine(177, 40), cutoff=6.0, validation_fraction=0.0)
    # A 38-sample period: 19 backward (83-101), 31 forward.
    report = load.fit_load(*_sine(178, 38), cutoff=6.0, validation_fraction=0.0)
    assert [w for w in report.warnings if "poorly identified" in w] == [
        "19 samples move in the negative direction: Coulomb friction poorly identified"]


def test_static_force_standard_error_is_that_of_a_median():
    # Breakaway forces drawn from a Gaussian (20 N, 2 N) per stop: the median of n samples of a
    # Gaussian has the standard error sqrt(n) se = 1 / (2 pdf(0)) sigma = sqrt(pi / 2) sigma
    # (asymptotically), with sigma estimated by the peaks' own spread.
    drawn = 20.0 + 2.0 * np.random.default_rng(5).standard_normal(16)
    t, x, f = record(F_static=drawn)
    report = load.fit_load(t, x, f)
    _, dt, _, v, _, ff = load.derivatives(t, x, f, 5.0)
    peaks = load._breakaway(v[60:-60], ff[60:-60], report.estimates["offset"], 0.002, dt)
    peaks = peaks[peaks > report.estimates["F_coulomb"]]
    assert len(peaks) == report.extra["breakaway_events"] == 15
    assert report.estimates["F_static"] == np.median(peaks)
    # 1.2533 is sqrt(pi / 2) to its 5 digits.
    expected = 1.0 / (2.0 * norm.pdf(0.0)) * np.std(peaks) / np.sqrt(15)
    assert report.std["F_static"] == pytest.approx(expected, rel=1e-4)


def test_emps_moving_piston_slows_against_coulomb_only():
    # Fc dt / M = 0.05 m/s, Fs dt / M = 0.15 m/s. k = 0 (reference 0.25 m): u = 3 V, drive 5.5 N,
    # v_free 0.275 > 0.15: breaks away, v = 0.225, q1 = 0.0225. k = 1 (reference 0): qdot =
    # 0.01125 / 0.1, u = -0.27 - 0.45 = -0.72 V, drive -1.94 N, v_free = 0.225 + 0.1 (-1.94 -
    # 0.225) / 2 = 0.11675: under the static limit but moving, so only Coulomb's 0.05 is taken.
    est = {"mass": 2.0, "viscous": 1.0, "F_coulomb": 1.0, "F_static": 3.0, "offset": 0.5}
    data = _Emps.data(np.r_[0.25, 0.0, 0.0, 0.0])
    q, vir = load.simulate_emps(data, est)
    np.testing.assert_allclose(q[:3], [0.0, 0.0225, 0.0225 + 0.1 * (0.11675 - 0.05)], atol=1e-12)
    np.testing.assert_allclose(vir[:2], [3.0, -0.72], atol=1e-12)
